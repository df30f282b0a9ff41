//! `TestApp`: a spawned server with typed request helpers, and small meshes to upload.

use std::path::{Path, PathBuf};
use std::time::Duration;

use aorta_ssm::mesh::Mesh;
use aorta_ssm::mesh::io::{self, Encoding, Format};
use aorta_ssm::service::jobs::Runner;
use aorta_ssm::service::{AppState, Config, Server};
use reqwest::StatusCode;
use serde_json::Value;

/// A running server on a free loopback port.
pub struct TestApp {
    pub base: String,
    pub client: reqwest::Client,
    pub data_dir: PathBuf,
    server: Option<Server>,
    /// Keeps the temp dir alive; `None` when the caller owns the directory.
    _dir: Option<tempfile::TempDir>,
}

impl TestApp {
    /// Defaults, no background workers (jobs run when the test says so).
    pub async fn spawn() -> TestApp {
        Self::spawn_with(|_| {}).await
    }

    /// Like `spawn`, with the config adjusted first.
    pub async fn spawn_with(adjust: impl FnOnce(&mut Config)) -> TestApp {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut app = Self::spawn_in(dir.path(), adjust).await;
        app._dir = Some(dir);
        app
    }

    /// A server on an existing data directory (restart tests).
    pub async fn spawn_in(data_dir: &Path, adjust: impl FnOnce(&mut Config)) -> TestApp {
        let mut config = Config::new(data_dir);
        config.bind = "127.0.0.1:0".parse().unwrap();
        config.workers = 0;
        config.poll_interval = Duration::from_millis(50);
        config.blob_url = test_blob_url(data_dir);
        adjust(&mut config);
        let server = Server::start(config).await.expect("server starts");
        TestApp {
            base: format!("http://{}", server.addr),
            client: reqwest::Client::new(),
            data_dir: data_dir.to_path_buf(),
            server: Some(server),
            _dir: None,
        }
    }

    pub fn state(&self) -> &AppState {
        &self.server.as_ref().expect("running").state
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    pub async fn get(&self, path: &str) -> reqwest::Response {
        self.client.get(self.url(path)).send().await.expect("GET")
    }

    pub async fn post(&self, path: &str) -> reqwest::Response {
        self.client.post(self.url(path)).send().await.expect("POST")
    }

    pub async fn delete(&self, path: &str) -> reqwest::Response {
        self.client
            .delete(self.url(path))
            .send()
            .await
            .expect("DELETE")
    }

    /// Raw upload with an optional Content-Type and a query string (`name=a&units=cm`).
    pub async fn upload(
        &self,
        bytes: Vec<u8>,
        content_type: Option<&str>,
        query: &str,
    ) -> reqwest::Response {
        let mut req = self
            .client
            .post(self.url(&format!("/v1/meshes?{query}")))
            .body(bytes);
        if let Some(ct) = content_type {
            req = req.header("content-type", ct);
        }
        req.send().await.expect("upload")
    }

    /// Uploads and expects success (201 or 200); returns status and the mesh JSON.
    pub async fn upload_ok(
        &self,
        bytes: Vec<u8>,
        content_type: Option<&str>,
        query: &str,
    ) -> (StatusCode, Value) {
        let resp = self.upload(bytes, content_type, query).await;
        let status = resp.status();
        let body: Value = resp.json().await.expect("json body");
        assert!(
            status == StatusCode::CREATED || status == StatusCode::OK,
            "upload failed: {status} {body}"
        );
        (status, body)
    }

    /// Runs every claimable job to its outcome, as a worker would; returns how many ran.
    pub async fn run_pending_jobs(&self) -> usize {
        Runner::new(self.state().clone())
            .run_until_idle()
            .await
            .expect("queue works")
    }

    /// GET a job as JSON.
    pub async fn job(&self, id: &str) -> Value {
        let resp = self.get(&format!("/v1/jobs/{id}")).await;
        assert_eq!(resp.status(), StatusCode::OK);
        resp.json().await.unwrap()
    }

    /// Asserts the server still answers.
    pub async fn assert_alive(&self) {
        let resp = self.get("/health").await;
        assert_eq!(resp.status(), StatusCode::OK, "server stopped answering");
    }

    /// Stops the server (graceful) and keeps the data directory.
    pub async fn stop(mut self) -> Option<tempfile::TempDir> {
        if let Some(s) = self.server.take() {
            s.shutdown().await;
        }
        self._dir.take()
    }
}

/// The blob store of a test server: `AORTA_SSM_TEST_BLOB_URL` (`s3://BUCKET/PREFIX`, with the
/// endpoint and credentials in the `AWS_*` variables) plus a prefix of its own per data
/// directory, so a restart on the same directory finds its blobs and no two tests share any;
/// unset, the default `file://` store under the data directory.
pub fn test_blob_url(data_dir: &Path) -> Option<String> {
    let base = std::env::var("AORTA_SSM_TEST_BLOB_URL").ok()?;
    let name: String = data_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
        .chars()
        .filter(char::is_ascii_alphanumeric)
        .collect();
    Some(format!(
        "{}/{}-{name}",
        base.trim_end_matches('/'),
        std::process::id()
    ))
}

/// Reads a problem+json response, checking its content type and status.
pub async fn problem(resp: reqwest::Response, status: u16) -> Value {
    assert_eq!(resp.status().as_u16(), status, "unexpected status");
    let ct = resp
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    assert_eq!(ct, "application/problem+json");
    let body: Value = resp.json().await.expect("problem json");
    assert_eq!(body["status"].as_u64(), Some(u64::from(status)));
    for field in ["type", "title", "detail", "code"] {
        assert!(body[field].is_string(), "problem lacks `{field}`: {body}");
    }
    body
}

/// An open, consistently oriented tube: `n_around` x `n_along` quads split into triangles,
/// radius 10 mm, length 40 mm (two boundary loops, one component).
pub fn tube(n_around: usize, n_along: usize) -> Mesh {
    let mut vertices = Vec::new();
    for j in 0..=n_along {
        let z = 40.0 * j as f64 / n_along as f64;
        for i in 0..n_around {
            let t = std::f64::consts::TAU * i as f64 / n_around as f64;
            vertices.push([10.0 * t.cos(), 10.0 * t.sin(), z]);
        }
    }
    let mut faces = Vec::new();
    for j in 0..n_along {
        for i in 0..n_around {
            let a = j * n_around + i;
            let b = j * n_around + (i + 1) % n_around;
            let c = a + n_around;
            let d = b + n_around;
            faces.push([a, b, d]);
            faces.push([a, d, c]);
        }
    }
    Mesh::new(vertices, faces).unwrap()
}

/// A small tube written in `format`.
pub fn tube_bytes(format: Format, encoding: Encoding) -> Vec<u8> {
    io::write(&tube(12, 4), format, encoding)
}
