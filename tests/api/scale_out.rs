//! Many processes on one database and one blob directory: `worker` processes of the binary
//! beside the test's server, on the suite's backend (SQLite in the data directory, or the
//! PostgreSQL schema of `AORTA_SSM_TEST_DATABASE_URL`).
//!
//! Recovery: a worker killed with SIGKILL in the middle of a preprocess job or a train job has
//! the job completed by another worker process within 15 s of the kill, with the same surface
//! or the same model arrays as an undisturbed run; a worker stopped with SIGTERM hands its job back at once, the interrupted
//! run not counted as an attempt.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use aorta_ssm::mesh::io::{self, Encoding, Format};
use aorta_ssm::synth::{SynthOptions, generate};
use serde_json::Value;
use sha2::{Digest, Sha256};

use crate::helpers::{TestApp, database_args, model_blob};

/// A `worker` process on `data` (one worker), its output appended to `log`.
pub struct WorkerProc {
    child: Child,
}

impl WorkerProc {
    pub fn start(data: &Path, log: &Path, extra: &[&str]) -> WorkerProc {
        let out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_aorta-ssm"))
            .arg("worker")
            .arg("--data-dir")
            .arg(data)
            .args(database_args(data))
            .args(["--workers", "1"])
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .expect("worker starts");
        WorkerProc { child }
    }

    /// A process that has already exited (`true`), standing in for a moved-out worker.
    fn placeholder() -> WorkerProc {
        let mut child = Command::new("true").spawn().expect("true runs");
        let _ = child.wait();
        WorkerProc { child }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGKILL: no clean-up of any kind.
    pub fn kill9(&mut self) {
        self.child.kill().expect("SIGKILL");
        let _ = self.child.wait();
    }

    /// SIGTERM, then waits up to `within` for the process to exit; returns how long it took.
    pub fn term(&mut self, within: Duration) -> Duration {
        let t = Instant::now();
        let ok = Command::new("kill")
            .args(["-TERM", &self.pid().to_string()])
            .status()
            .expect("kill runs")
            .success();
        assert!(ok, "SIGTERM sent");
        loop {
            if self.child.try_wait().unwrap().is_some() {
                return t.elapsed();
            }
            assert!(
                t.elapsed() < within,
                "the worker did not exit after SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for WorkerProc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn synth_stl(seed: u64, faces: usize) -> Vec<u8> {
    let opts = SynthOptions {
        target_faces: faces,
        ..SynthOptions::with_seed(seed)
    };
    io::write(
        &generate(&opts).expect("synth").mesh,
        Format::Stl,
        Encoding::Binary,
    )
}

fn log_of(app: &TestApp, name: &str) -> PathBuf {
    app.data_dir.join(format!("{name}.log"))
}

fn tail(path: &Path) -> String {
    let s = std::fs::read(path).unwrap_or_default();
    let start = s.len().saturating_sub(3000);
    String::from_utf8_lossy(&s[start..]).to_string()
}

/// Polls the job until `pred` holds (or panics after `within`, with the logs).
async fn wait_job(
    app: &TestApp,
    id: &str,
    within: Duration,
    logs: &[&Path],
    pred: impl Fn(&Value) -> bool,
) -> Value {
    let t = Instant::now();
    loop {
        let job = app.job(id).await;
        if pred(&job) {
            return job;
        }
        if t.elapsed() > within {
            let logs: Vec<String> = logs.iter().map(|l| tail(l)).collect();
            panic!("job not as expected within {within:?}: {job}\nlogs:\n{logs:#?}");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn enqueue_preprocess(app: &TestApp, mesh_id: &str) -> String {
    let resp = app.post(&format!("/v1/meshes/{mesh_id}/preprocess")).await;
    assert_eq!(resp.status(), 202);
    let job: Value = resp.json().await.unwrap();
    job["id"].as_str().unwrap().to_string()
}

async fn surface_hash(app: &TestApp, job: &Value) -> String {
    let surface = job["result"]["surface_id"].as_str().expect("a surface");
    let resp = app
        .get(&format!("/v1/surfaces/{surface}/file?format=ply"))
        .await;
    assert_eq!(resp.status(), 200);
    let bytes = resp.bytes().await.unwrap();
    Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn running_with_progress(j: &Value) -> bool {
    j["state"] == "running" && j["progress"].as_f64().unwrap_or(0.0) > 0.0
}

/// Three kills of the worker process running a job, each job queued by `enqueue` once the
/// round's workers are up; returns each round's finished job. Round 0 and 2: the replacement is
/// started after the kill (a restart: it reclaims the dead process's job as it starts). Round 1:
/// two workers side by side and the one holding the job killed (the other notices the death on
/// its next heartbeat). Each job must complete on another worker within 15 s of the kill, on
/// its second attempt.
async fn kill_rounds(app: &TestApp, what: &str, enqueue: impl AsyncFn() -> String) -> Vec<Value> {
    let mut finished = Vec::new();
    for round in 0..3 {
        let victim_log = log_of(app, &format!("{what}-victim{round}"));
        let heir_log = log_of(app, &format!("{what}-heir{round}"));
        let side_by_side = round == 1;
        let mut first = WorkerProc::start(&app.data_dir, &victim_log, &[]);
        let second = side_by_side.then(|| WorkerProc::start(&app.data_dir, &heir_log, &[]));
        if side_by_side {
            // Both up and idle before the job exists.
            tokio::time::sleep(Duration::from_millis(1500)).await;
        }
        let id = enqueue().await;
        let running = wait_job(
            app,
            &id,
            Duration::from_secs(120),
            &[&victim_log, &heir_log],
            |j| {
                assert!(
                    j["state"] == "queued" || j["state"] == "running",
                    "{what} round {round}: the job ended before it could be killed: {j}"
                );
                running_with_progress(j)
            },
        )
        .await;
        let victim_worker = running["worker_id"].as_str().unwrap().to_string();
        let holder_pid: u32 = victim_worker.split('-').next().unwrap().parse().unwrap();
        // The victim is whichever process holds the job; the other one stays.
        let (mut victim, other) = match second {
            Some(s) if s.pid() == holder_pid => (s, Some(first)),
            Some(s) => {
                assert_eq!(first.pid(), holder_pid);
                (first, Some(s))
            }
            None => {
                assert_eq!(first.pid(), holder_pid);
                (
                    std::mem::replace(&mut first, WorkerProc::placeholder()),
                    None,
                )
            }
        };
        victim.kill9();
        let killed = Instant::now();
        let _heir = other.unwrap_or_else(|| WorkerProc::start(&app.data_dir, &heir_log, &[]));
        let done = wait_job(
            app,
            &id,
            Duration::from_secs(120),
            &[&victim_log, &heir_log],
            |j| j["state"] != "running" && j["state"] != "queued",
        )
        .await;
        let took = killed.elapsed();
        assert_eq!(done["state"], "succeeded", "{what} round {round}: {done}");
        assert!(
            took < Duration::from_secs(15),
            "{what} round {round}: completed {took:?} after the kill"
        );
        assert_eq!(done["attempts"], 2, "{what} round {round}: {done}");
        let heir_worker = done["worker_id"].as_str().unwrap();
        assert_ne!(heir_worker, victim_worker, "another worker finished it");
        eprintln!("{what} round {round}: completed {took:?} after the kill by {heir_worker}");
        finished.push(done);
    }
    finished
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_killed_mid_preprocess_is_replaced_within_15_s_with_the_same_surface() {
    let app = TestApp::spawn().await;
    let (_, mesh) = app
        .upload_ok(synth_stl(3, 20_000), Some("model/stl"), "name=k")
        .await;
    let mesh_id = mesh["id"].as_str().unwrap().to_string();
    // The undisturbed run, in the test's own process.
    let first = enqueue_preprocess(&app, &mesh_id).await;
    app.run_pending_jobs().await;
    let undisturbed = app.job(&first).await;
    assert_eq!(undisturbed["state"], "succeeded", "{undisturbed}");
    let expected = surface_hash(&app, &undisturbed).await;

    let done = kill_rounds(&app, "preprocess", async || {
        enqueue_preprocess(&app, &mesh_id).await
    })
    .await;
    for (round, job) in done.iter().enumerate() {
        assert_eq!(
            surface_hash(&app, job).await,
            expected,
            "round {round}: the surface equals the undisturbed run's"
        );
    }
}

/// The training of the kill test: long enough in a test build (MDL correspondence on 4 meshes,
/// then the evaluation) that a kill lands in its middle.
fn kill_training(mesh_ids: &[String]) -> Value {
    serde_json::json!({
        "name": "killed",
        "mesh_ids": mesh_ids,
        "correspondence": {"method": "mdl", "landmarks": 31, "max_iterations": 150},
    })
}

async fn queue_training(app: &TestApp, body: &Value) -> (String, String) {
    let resp = app
        .client
        .post(app.url("/v1/models"))
        .json(body)
        .send()
        .await
        .expect("POST /v1/models");
    let status = resp.status();
    let accepted: Value = resp.json().await.unwrap();
    assert_eq!(status, 202, "{accepted}");
    (
        accepted["model"]["id"].as_str().unwrap().to_string(),
        accepted["job"]["id"].as_str().unwrap().to_string(),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_killed_mid_training_is_replaced_within_15_s_with_the_same_model() {
    let app = TestApp::spawn().await;
    let mut mesh_ids = Vec::new();
    for seed in 1..=4 {
        let (_, mesh) = app
            .upload_ok(synth_stl(seed, 10_000), Some("model/stl"), "name=t")
            .await;
        mesh_ids.push(mesh["id"].as_str().unwrap().to_string());
    }
    let body = kill_training(&mesh_ids);
    // The undisturbed run, in the test's own process: the preprocessing, then the training.
    let (model_id, job_id) = queue_training(&app, &body).await;
    assert_eq!(app.run_pending_jobs().await, 5);
    let undisturbed = app.job(&job_id).await;
    assert_eq!(undisturbed["state"], "succeeded", "{undisturbed}");
    let expected = model_blob(&app, &model_id).await;
    let seconds = |j: &Value, at: &str| {
        chrono::DateTime::parse_from_rfc3339(j[at].as_str().unwrap())
            .unwrap()
            .timestamp_millis() as f64
            / 1e3
    };
    eprintln!(
        "the undisturbed train job ran {:.2} s",
        seconds(&undisturbed, "finished_at") - seconds(&undisturbed, "started_at")
    );

    // Every later training of the same meshes reuses their surfaces: its train job is the
    // only job, and the one killed.
    let models = std::sync::Mutex::new(Vec::new());
    let done = kill_rounds(&app, "train", async || {
        let (model_id, job_id) = queue_training(&app, &body).await;
        models.lock().unwrap().push(model_id);
        job_id
    })
    .await;
    let models = models.into_inner().unwrap();
    for (round, (job, model_id)) in done.iter().zip(&models).enumerate() {
        assert_eq!(job["kind"], "train");
        assert!(
            model_blob(&app, model_id).await == expected,
            "round {round}: the model equals the undisturbed run's, bit for bit"
        );
        let m: Value = app
            .get(&format!("/v1/models/{model_id}"))
            .await
            .json()
            .await
            .unwrap();
        assert_eq!(m["status"], "ready", "round {round}: {m}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_hands_the_running_job_back_without_spending_an_attempt() {
    let app = TestApp::spawn().await;
    let (_, mesh) = app
        .upload_ok(synth_stl(4, 20_000), Some("model/stl"), "name=t")
        .await;
    let mesh_id = mesh["id"].as_str().unwrap().to_string();
    let log = log_of(&app, "stopping");
    let mut stopping = WorkerProc::start(&app.data_dir, &log, &[]);
    let id = enqueue_preprocess(&app, &mesh_id).await;
    let running = wait_job(
        &app,
        &id,
        Duration::from_secs(60),
        &[&log],
        running_with_progress,
    )
    .await;
    let first_worker = running["worker_id"].as_str().unwrap().to_string();
    let took = stopping.term(Duration::from_secs(10));
    let released = app.job(&id).await;
    assert!(
        released["state"] == "queued" || released["state"] == "succeeded",
        "released at the checkpoint (or it had just finished): {released}\n{}",
        tail(&log)
    );
    if released["state"] == "succeeded" {
        eprintln!("the job ended before its next checkpoint; nothing to hand back");
        return;
    }
    assert_eq!(
        released["attempts"], 0,
        "the interrupted run is not counted"
    );
    assert!(took < Duration::from_secs(10), "exit took {took:?}");
    let heir_log = log_of(&app, "heir");
    let _heir = WorkerProc::start(&app.data_dir, &heir_log, &[]);
    let done = wait_job(&app, &id, Duration::from_secs(60), &[&heir_log], |j| {
        j["state"] == "succeeded" || j["state"] == "failed"
    })
    .await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["attempts"], 1);
    assert_ne!(done["worker_id"].as_str().unwrap(), first_worker);
}
