//! The `scale-out` workload (issue 14): the service as an operator deploys it, in processes of
//! this binary on loopback.
//!
//! 1. **Throughput.** 24 synthetic raw aortas (`--shapes N` for another count; 70,000 faces
//!    each, the `preprocess` workload's mesh, seeds 1 to 24) are uploaded to a server without workers; then, for 1, 2 and 4
//!    `worker` processes (one worker each) on the same SQLite database and blob directory, 24
//!    preprocess jobs are queued and the processes started. The clock runs from the start of
//!    the processes (their start-up included) to the last job's end: jobs per minute.
//! 2. **Latency.** A `serve` process with two workers runs 2 preprocess jobs while 50 uploads
//!    of the same meshes arrive at once; `GET /health` is timed every 5 ms from the first upload
//!    until the uploads are in and both jobs have ended: p50, p99 and max in ms (target p99 <
//!    100 ms).
//!
//! Not in `all`: it starts processes and takes minutes.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use super::BenchError;
use crate::mesh::io::{self, Encoding, Format};
use crate::synth::{self, SynthOptions};

/// Meshes of the throughput part unless `--shapes` says otherwise.
const MESHES: usize = 24;
const PROCESS_COUNTS: [usize; 3] = [1, 2, 4];
const UPLOADS: usize = 50;
const JOBS_BESIDE_UPLOADS: usize = 2;
const LATENCY_ROUNDS: usize = 3;

fn failed(what: &str) -> impl Fn(String) -> BenchError + '_ {
    move |e| BenchError::Failed(format!("{what}: {e}"))
}

/// Runs both parts on `meshes` synthetic meshes (24 when `None`).
pub fn run(meshes: Option<usize>) -> Result<Vec<Value>, BenchError> {
    let exe = std::env::current_exe().map_err(|e| failed("this binary")(e.to_string()))?;
    let count = meshes.unwrap_or(MESHES).max(JOBS_BESIDE_UPLOADS) as u64;
    let meshes: Vec<Vec<u8>> = (1..=count)
        .map(|seed| {
            synth::generate(&SynthOptions::with_seed(seed))
                .map(|a| io::write(&a.mesh, Format::Stl, Encoding::Binary))
                .map_err(|e| failed("synth")(e.to_string()))
        })
        .collect::<Result<_, _>>()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| failed("runtime")(e.to_string()))?;
    runtime.block_on(async {
        let mut lines = throughput(&exe, &meshes).await?;
        // The latency is measured in a few rounds and also pooled: one round times a few
        // hundred requests, so its p99 is one of its slowest few answers.
        let mut pooled = Vec::new();
        for round in 1..=LATENCY_ROUNDS {
            let (line, latencies) = health_latency(&exe, &meshes, round).await?;
            lines.push(line);
            pooled.extend(latencies);
        }
        pooled.sort_by(f64::total_cmp);
        lines.push(json!({
            "part": "health_latency_pooled",
            "rounds": LATENCY_ROUNDS,
            "health_requests": pooled.len(),
            "health_p50_ms": quantile(&pooled, 0.5),
            "health_p99_ms": quantile(&pooled, 0.99),
            "health_max_ms": quantile(&pooled, 1.0),
            "target_p99_ms": 100,
        }));
        Ok(lines)
    })
}

/// A child process of this binary, killed when dropped.
struct Proc(Child);

impl Proc {
    fn spawn(exe: &Path, args: &[String]) -> Result<Proc, BenchError> {
        Command::new(exe)
            .args(args)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map(Proc)
            .map_err(|e| failed("starting a process")(e.to_string()))
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> Result<u16, BenchError> {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .map_err(|e| failed("a free port")(e.to_string()))
}

/// A `serve` process on `data` with `workers` workers; returns it and its base URL once it
/// answers `/ready`.
async fn serve(
    exe: &Path,
    data: &Path,
    workers: usize,
    http: &reqwest::Client,
) -> Result<(Proc, String), BenchError> {
    let port = free_port()?;
    let proc = Proc::spawn(
        exe,
        &[
            "serve".into(),
            "--bind".into(),
            format!("127.0.0.1:{port}"),
            "--workers".into(),
            workers.to_string(),
            "--data-dir".into(),
            data.display().to_string(),
        ],
    )?;
    let base = format!("http://127.0.0.1:{port}");
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Ok(r) = http.get(format!("{base}/ready")).send().await
            && r.status() == 200
        {
            return Ok((proc, base));
        }
        if Instant::now() > deadline {
            return Err(BenchError::Failed("serve did not become ready".into()));
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn json_of(resp: reqwest::Response, what: &str) -> Result<Value, BenchError> {
    let status = resp.status();
    let bytes = resp
        .bytes()
        .await
        .map_err(|e| failed(what)(e.to_string()))?;
    if !status.is_success() {
        return Err(BenchError::Failed(format!(
            "{what}: {status} {}",
            String::from_utf8_lossy(&bytes)
        )));
    }
    serde_json::from_slice(&bytes).map_err(|e| failed(what)(e.to_string()))
}

async fn upload(http: &reqwest::Client, base: &str, stl: &[u8]) -> Result<String, BenchError> {
    let resp = http
        .post(format!("{base}/v1/meshes?name=bench"))
        .header("content-type", "model/stl")
        .body(stl.to_vec())
        .send()
        .await
        .map_err(|e| failed("upload")(e.to_string()))?;
    let mesh = json_of(resp, "upload").await?;
    Ok(mesh["id"].as_str().unwrap_or_default().to_string())
}

async fn queue_preprocess(
    http: &reqwest::Client,
    base: &str,
    mesh: &str,
) -> Result<String, BenchError> {
    let resp = http
        .post(format!("{base}/v1/meshes/{mesh}/preprocess"))
        .send()
        .await
        .map_err(|e| failed("queue")(e.to_string()))?;
    let job = json_of(resp, "queue").await?;
    Ok(job["id"].as_str().unwrap_or_default().to_string())
}

/// Whether every job in `ids` has ended (one look).
async fn jobs_ended(
    http: &reqwest::Client,
    base: &str,
    ids: &[String],
) -> Result<bool, BenchError> {
    for id in ids {
        let job = json_of(
            http.get(format!("{base}/v1/jobs/{id}"))
                .send()
                .await
                .map_err(|e| failed("job")(e.to_string()))?,
            "job",
        )
        .await?;
        if job["state"] == "queued" || job["state"] == "running" {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Waits until every job in `ids` has ended; returns their JSON.
async fn wait_ended(
    http: &reqwest::Client,
    base: &str,
    ids: &[String],
) -> Result<Vec<Value>, BenchError> {
    let deadline = Instant::now() + Duration::from_secs(1800);
    loop {
        let list = json_of(
            http.get(format!("{base}/v1/jobs?kind=preprocess&limit=200"))
                .send()
                .await
                .map_err(|e| failed("jobs")(e.to_string()))?,
            "jobs",
        )
        .await?;
        let mine: Vec<Value> = list["items"]
            .as_array()
            .into_iter()
            .flatten()
            .filter(|j| ids.iter().any(|id| j["id"] == id.as_str()))
            .cloned()
            .collect();
        if mine.len() == ids.len()
            && mine
                .iter()
                .all(|j| j["state"] != "queued" && j["state"] != "running")
        {
            return Ok(mine);
        }
        if Instant::now() > deadline {
            return Err(BenchError::Failed("jobs did not end in 30 min".into()));
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn throughput(exe: &Path, meshes: &[Vec<u8>]) -> Result<Vec<Value>, BenchError> {
    let dir = tempfile_dir()?;
    let data = dir.join("data");
    let http = reqwest::Client::new();
    // The server only takes requests; the worker processes do the work.
    let (_server, base) = serve(exe, &data, 0, &http).await?;
    let mut ids = Vec::new();
    for stl in meshes {
        ids.push(upload(&http, &base, stl).await?);
    }
    let mut lines = Vec::new();
    for processes in PROCESS_COUNTS {
        let mut jobs = Vec::new();
        for mesh in &ids {
            jobs.push(queue_preprocess(&http, &base, mesh).await?);
        }
        let started = Instant::now();
        let _workers: Vec<Proc> = (0..processes)
            .map(|_| {
                Proc::spawn(
                    exe,
                    &[
                        "worker".into(),
                        "--workers".into(),
                        "1".into(),
                        "--data-dir".into(),
                        data.display().to_string(),
                    ],
                )
            })
            .collect::<Result<_, _>>()?;
        let done = wait_ended(&http, &base, &jobs).await?;
        let seconds = started.elapsed().as_secs_f64();
        let succeeded = done.iter().filter(|j| j["state"] == "succeeded").count();
        let mut ran_in: Vec<String> = done
            .iter()
            .filter_map(|j| j["worker_id"].as_str())
            .map(|w| w.split('/').next().unwrap_or(w).to_string())
            .collect();
        ran_in.sort();
        ran_in.dedup();
        lines.push(json!({
            "part": "throughput",
            "worker_processes": processes,
            "jobs": jobs.len(),
            "succeeded": succeeded,
            "processes_that_ran_jobs": ran_in.len(),
            "seconds": seconds,
            "jobs_per_minute": jobs.len() as f64 * 60.0 / seconds,
            "mesh_faces": 70_000,
        }));
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(lines)
}

/// One latency round: its line and its sorted latencies (ms).
async fn health_latency(
    exe: &Path,
    meshes: &[Vec<u8>],
    round: usize,
) -> Result<(Value, Vec<f64>), BenchError> {
    let dir = tempfile_dir()?;
    let data = dir.join("data");
    let http = reqwest::Client::new();
    let (_server, base) = serve(exe, &data, JOBS_BESIDE_UPLOADS, &http).await?;
    let mut jobs = Vec::new();
    for stl in &meshes[..JOBS_BESIDE_UPLOADS] {
        let mesh = upload(&http, &base, stl).await?;
        jobs.push(queue_preprocess(&http, &base, &mesh).await?);
    }
    // The probe has a thread and a runtime of its own, so what it times is the server's answer,
    // not this process's scheduling of the 50 upload tasks beside it. One request first, so
    // its connection is open before the load starts.
    let uploading = Arc::new(AtomicBool::new(true));
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let probe = {
        let (url, uploading, stop) = (format!("{base}/health"), uploading.clone(), stop.clone());
        std::thread::spawn(move || -> Result<(Vec<f64>, usize), String> {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .map_err(|e| e.to_string())?;
            runtime.block_on(async {
                let client = reqwest::Client::new();
                let health = async || {
                    client
                        .get(&url)
                        .send()
                        .await
                        .is_ok_and(|r| r.status() == 200)
                };
                let first = health().await;
                let _ = ready_tx.send(first);
                if !first {
                    return Err("/health did not answer 200".to_string());
                }
                let (mut latencies, mut during_uploads) = (Vec::new(), 0);
                // Back to back, every 5 ms, until told to stop.
                while !stop.load(Ordering::Acquire) {
                    let was_uploading = uploading.load(Ordering::Acquire);
                    let t = Instant::now();
                    if !health().await {
                        return Err("/health did not answer 200".to_string());
                    }
                    latencies.push(t.elapsed().as_secs_f64() * 1e3);
                    during_uploads += usize::from(was_uploading);
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
                Ok((latencies, during_uploads))
            })
        })
    };
    if ready_rx.recv() != Ok(true) {
        let why = probe.join().ok().and_then(Result::err);
        return Err(BenchError::Failed(
            why.unwrap_or_else(|| "the /health probe did not start".into()),
        ));
    }
    let uploads: Vec<_> = (0..UPLOADS)
        .map(|i| {
            let (http, base, stl) = (http.clone(), base.clone(), meshes[i % meshes.len()].clone());
            tokio::spawn(async move { upload(&http, &base, &stl).await })
        })
        .collect();
    let started = Instant::now();
    let mut upload_seconds = None;
    // Until the uploads are in and both jobs have ended.
    loop {
        let still_uploading = uploads.iter().any(|u| !u.is_finished());
        if !still_uploading && upload_seconds.is_none() {
            upload_seconds = Some(started.elapsed().as_secs_f64());
            uploading.store(false, Ordering::Release);
        }
        if !still_uploading && jobs_ended(&http, &base, &jobs).await? {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    stop.store(true, Ordering::Release);
    let load_seconds = started.elapsed().as_secs_f64();
    let (mut latencies, during_uploads) = probe
        .join()
        .map_err(|_| BenchError::Failed("the /health probe panicked".into()))?
        .map_err(BenchError::Failed)?;
    let mut uploaded = 0;
    for u in uploads {
        if u.await
            .map_err(|e| failed("upload task")(e.to_string()))?
            .is_ok()
        {
            uploaded += 1;
        }
    }
    latencies.sort_by(f64::total_cmp);
    let at = |q: f64| quantile(&latencies, q);
    let _ = std::fs::remove_dir_all(&dir);
    let line = json!({
        "part": "health_latency",
        "round": round,
        "concurrent_uploads": UPLOADS,
        "uploads_succeeded": uploaded,
        "jobs": JOBS_BESIDE_UPLOADS,
        "upload_seconds": upload_seconds,
        "load_seconds": load_seconds,
        "health_requests": latencies.len(),
        "health_requests_during_uploads": during_uploads,
        "health_p50_ms": at(0.5),
        "health_p99_ms": at(0.99),
        "health_max_ms": at(1.0),
        "target_p99_ms": 100,
    });
    Ok((line, latencies))
}

/// The `q` quantile of sorted values (nearest rank); NaN when there are none.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        n => sorted[((n - 1) as f64 * q).round() as usize],
    }
}

/// A fresh directory under the system's temp directory (removed by the caller).
fn tempfile_dir() -> Result<std::path::PathBuf, BenchError> {
    let dir = std::env::temp_dir().join(format!("aorta-ssm-bench-{}", uuid::Uuid::new_v4()));
    std::fs::create_dir_all(&dir).map_err(|e| failed("temp dir")(e.to_string()))?;
    Ok(dir)
}
