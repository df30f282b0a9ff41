//! The deployment of the README's "Scale-out" section, in one test: two `serve` processes (HTTP
//! and one worker each) and two `worker` processes on one database and one blob store (the
//! suite's backend: SQLite and files, or PostgreSQL and S3 in the second pass of `.ci/run`).
//! Two tenants queue 40 jobs of the three kinds through both servers: preprocessing, trainings
//! (which fan out into preprocessing of their own) and fits. Every job runs to `succeeded`
//! exactly once (one attempt, one worker), its result reads back the same through either
//! server, and neither tenant sees the other's jobs.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use sha2::{Digest, Sha256};

use crate::helpers::{database_args, free_port, keys, wait_answering};
use crate::scale_out::{WorkerProc, synth_stl};

/// A `serve` process with one worker, its output in `log`; killed when dropped.
struct ServeProc {
    child: Child,
    base: String,
}

impl ServeProc {
    fn start(data: &Path, log: &Path) -> ServeProc {
        let out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .unwrap();
        let port = free_port();
        let child = Command::new(env!("CARGO_BIN_EXE_aorta-ssm"))
            .arg("serve")
            .args(["--bind", &format!("127.0.0.1:{port}"), "--workers", "1"])
            .arg("--data-dir")
            .arg(data)
            .args(database_args(data))
            .env("RUST_LOG", "info")
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .expect("serve starts");
        ServeProc {
            child,
            base: format!("http://127.0.0.1:{port}"),
        }
    }

    async fn wait_ready(&mut self) {
        wait_answering(&self.base, "/ready", &mut self.child).await;
    }
}

impl Drop for ServeProc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A tenant's key, made with the CLI before any server runs.
fn make_key(data: &Path, tenant: &str) -> String {
    let out = keys(
        data,
        &["create", "--tenant", tenant, "--scopes", "read,write"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

/// One tenant's view of the deployment: its key and both servers' addresses.
struct Client<'a> {
    http: &'a reqwest::Client,
    key: String,
    bases: [&'a str; 2],
}

impl Client<'_> {
    async fn send(&self, req: reqwest::RequestBuilder) -> (u16, Value) {
        let resp = req.bearer_auth(&self.key).send().await.expect("request");
        let status = resp.status().as_u16();
        let body = resp.json().await.unwrap_or(Value::Null);
        (status, body)
    }

    /// `server` picks one of the two (any number; taken modulo 2).
    fn url(&self, server: usize, path: &str) -> String {
        format!("{}{path}", self.bases[server % 2])
    }

    async fn get(&self, server: usize, path: &str) -> (u16, Value) {
        self.send(self.http.get(self.url(server, path))).await
    }

    async fn bytes(&self, server: usize, path: &str) -> Vec<u8> {
        let resp = self
            .http
            .get(self.url(server, path))
            .bearer_auth(&self.key)
            .send()
            .await
            .expect("GET");
        assert_eq!(resp.status(), 200, "{path}");
        resp.bytes().await.unwrap().to_vec()
    }

    async fn post_json(&self, server: usize, path: &str, body: &Value) -> Value {
        let (status, body) = self
            .send(self.http.post(self.url(server, path)).json(body))
            .await;
        assert_eq!(status, 202, "{path}: {body}");
        body
    }

    async fn upload(&self, server: usize, bytes: Vec<u8>, name: &str) -> String {
        let req = self
            .http
            .post(self.url(server, &format!("/v1/meshes?name={name}")))
            .header("content-type", "model/stl")
            .body(bytes);
        let (status, body) = self.send(req).await;
        assert!(status == 201 || status == 200, "upload: {status} {body}");
        body["id"].as_str().unwrap().to_string()
    }

    async fn jobs(&self, server: usize) -> Vec<Value> {
        let (status, list) = self.get(server, "/v1/jobs?limit=200").await;
        assert_eq!(status, 200, "{list}");
        list["items"].as_array().unwrap().clone()
    }

    /// Waits until every job of the tenant has ended; returns them.
    async fn wait_all_ended(&self, within: Duration, logs: &[&Path]) -> Vec<Value> {
        let t = Instant::now();
        loop {
            let jobs = self.jobs(0).await;
            if jobs
                .iter()
                .all(|j| j["state"] != "queued" && j["state"] != "running")
            {
                return jobs;
            }
            if t.elapsed() > within {
                let tails: Vec<String> = logs
                    .iter()
                    .map(|l| {
                        let s = std::fs::read(l).unwrap_or_default();
                        let start = s.len().saturating_sub(2000);
                        String::from_utf8_lossy(&s[start..]).to_string()
                    })
                    .collect();
                panic!("jobs still open after {within:?}: {jobs:#?}\n{tails:#?}");
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    }
}

fn sha(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn training(name: &str, mesh_ids: &[String], landmarks: usize) -> Value {
    json!({"name": name, "mesh_ids": mesh_ids,
           "correspondence": {"method": "none", "landmarks": landmarks}})
}

/// Queues one tenant's first 18 jobs through both servers, alternating: 8 preprocess jobs (each
/// of its 4 meshes twice) and two trainings of the 4 meshes (4 preprocess jobs and the train
/// job each). Returns the mesh ids and the model ids.
async fn queue_first_wave(c: &Client<'_>, seed: u64) -> (Vec<String>, Vec<String>) {
    let mut meshes = Vec::new();
    for i in 0..4 {
        meshes.push(
            c.upload(i, synth_stl(seed + i as u64, 10_000), &format!("m{i}"))
                .await,
        );
    }
    for (i, m) in meshes.iter().chain(&meshes).enumerate() {
        c.post_json(i, &format!("/v1/meshes/{m}/preprocess"), &json!({}))
            .await;
    }
    let mut models = Vec::new();
    for (i, landmarks) in [21, 25].into_iter().enumerate() {
        let accepted = c
            .post_json(
                i,
                "/v1/models",
                &training(&format!("t{i}"), &meshes, landmarks),
            )
            .await;
        assert_eq!(
            accepted["job"]["depends_on"].as_array().map(Vec::len),
            Some(4),
            "{accepted}"
        );
        models.push(accepted["model"]["id"].as_str().unwrap().to_string());
    }
    (meshes, models)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_serve_and_two_worker_processes_run_40_jobs_of_two_tenants_exactly_once() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let keys = [make_key(&data, "alpha"), make_key(&data, "beta")];
    let logs: Vec<_> = ["serve-a", "serve-b", "worker-a", "worker-b"]
        .iter()
        .map(|n| dir.path().join(format!("{n}.log")))
        .collect();
    let log_refs: Vec<&Path> = logs.iter().map(|p| p.as_path()).collect();
    let mut serves = [
        ServeProc::start(&data, &logs[0]),
        ServeProc::start(&data, &logs[1]),
    ];
    let _workers = [
        WorkerProc::start(&data, &logs[2], &[]),
        WorkerProc::start(&data, &logs[3], &[]),
    ];
    let http = reqwest::Client::new();
    for s in &mut serves {
        s.wait_ready().await;
    }
    let bases = [serves[0].base.as_str(), serves[1].base.as_str()];
    let tenants: Vec<Client> = keys
        .iter()
        .map(|key| Client {
            http: &http,
            key: key.clone(),
            bases,
        })
        .collect();

    // The first wave: 18 jobs per tenant, queued before any has ended.
    let mut waves = Vec::new();
    for (t, c) in tenants.iter().enumerate() {
        waves.push(queue_first_wave(c, 10 * t as u64 + 1).await);
    }
    for c in &tenants {
        c.wait_all_ended(Duration::from_secs(900), &log_refs).await;
    }
    // The second wave: a fit to each model, through the other server than the training's.
    for (c, (meshes, models)) in tenants.iter().zip(&waves) {
        for (i, model) in models.iter().enumerate() {
            c.post_json(
                i + 1,
                &format!("/v1/models/{model}/fit"),
                &json!({"mesh_id": meshes[i], "options": {"max_iterations": 15}}),
            )
            .await;
        }
    }
    let mut processes = BTreeMap::<String, usize>::new();
    let mut all_ids = Vec::new();
    for (t, c) in tenants.iter().enumerate() {
        let jobs = c.wait_all_ended(Duration::from_secs(600), &log_refs).await;
        assert_eq!(jobs.len(), 20, "tenant {t}: {jobs:#?}");
        let mut kinds = BTreeMap::<String, usize>::new();
        for j in &jobs {
            assert_eq!(j["state"], "succeeded", "tenant {t}: {j}");
            assert_eq!(j["attempts"], 1, "run exactly once: {j}");
            *kinds.entry(j["kind"].as_str().unwrap().into()).or_default() += 1;
            let worker = j["worker_id"].as_str().expect("a worker ran it");
            *processes
                .entry(worker.split('/').next().unwrap().to_string())
                .or_default() += 1;
            all_ids.push((t, j["id"].as_str().unwrap().to_string()));
        }
        assert_eq!(
            kinds,
            BTreeMap::from([
                ("fit".to_string(), 2),
                ("preprocess".to_string(), 16),
                ("train".to_string(), 2)
            ]),
            "tenant {t}"
        );
        // Every result reads back the same through either server.
        for j in &jobs {
            let id = j["id"].as_str().unwrap();
            let (s0, j0) = c.get(0, &format!("/v1/jobs/{id}")).await;
            let (s1, j1) = c.get(1, &format!("/v1/jobs/{id}")).await;
            assert_eq!((s0, s1), (200, 200));
            assert_eq!(j0, j1, "one job, two servers");
            let r = &j["result"];
            let paths: Vec<String> = match j["kind"].as_str().unwrap() {
                "preprocess" => vec![format!(
                    "/v1/surfaces/{}/file?format=ply",
                    r["surface_id"].as_str().unwrap()
                )],
                "train" => {
                    let model = r["model_id"].as_str().expect("model_id");
                    let (_, m) = c.get(1, &format!("/v1/models/{model}")).await;
                    assert_eq!(m["status"], "ready", "{m}");
                    vec![format!("/v1/models/{model}/mean?format=ply")]
                }
                "fit" => vec![format!(
                    "/v1/fits/{}/file?format=ply",
                    r["fit_id"].as_str().unwrap()
                )],
                other => panic!("unexpected kind {other}"),
            };
            for path in paths {
                assert_eq!(
                    sha(&c.bytes(0, &path).await),
                    sha(&c.bytes(1, &path).await),
                    "{path} through either server"
                );
            }
        }
    }
    assert_eq!(all_ids.len(), 40);
    // Neither tenant sees the other's jobs, on either server.
    for (t, id) in &all_ids {
        let other = &tenants[1 - t];
        for server in 0..2 {
            let (status, _) = other.get(server, &format!("/v1/jobs/{id}")).await;
            assert_eq!(status, 404, "tenant {} sees job {id}", 1 - t);
        }
    }
    eprintln!("jobs per process: {processes:?}");
    assert!(
        processes.len() >= 3,
        "the jobs spread over the processes: {processes:?}"
    );
}
