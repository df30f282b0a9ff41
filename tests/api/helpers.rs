//! `TestApp`: a spawned server with typed request helpers, and small meshes to upload.
//!
//! The database: SQLite in the test's data directory by default. With
//! `AORTA_SSM_TEST_DATABASE_URL=postgres://...` every data directory gets its own fresh schema
//! of that PostgreSQL database instead (`test_database_url`), so the whole suite runs on either
//! backend unchanged; a restart on the same directory finds the same schema.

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
        let mut config = test_config(data_dir);
        config.bind = "127.0.0.1:0".parse().unwrap();
        config.workers = 0;
        config.poll_interval = Duration::from_millis(50);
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

/// The PostgreSQL database the suite runs on, when `AORTA_SSM_TEST_DATABASE_URL` names one.
pub fn test_postgres() -> Option<String> {
    std::env::var("AORTA_SSM_TEST_DATABASE_URL")
        .ok()
        .filter(|u| !u.trim().is_empty())
}

/// `Config::new(data_dir)` on the suite's database and blob store (see `test_database_url`
/// and `test_blob_url`).
pub fn test_config(data_dir: &Path) -> Config {
    let mut config = Config::new(data_dir);
    config.database_url = test_database_url(data_dir);
    config.blob_url = test_blob_url(data_dir);
    config
}

/// The database URL of the server on `data_dir`: `None` (SQLite in the directory) unless the
/// suite runs on PostgreSQL, where the directory's first use creates a fresh schema
/// `aorta_test_<unix seconds>_<uuid>` and records its URL in the directory, so a restart on the
/// same directory (and every process a test starts on it) uses the same schema. Schemas of
/// earlier runs older than six hours are dropped on first use.
pub fn test_database_url(data_dir: &Path) -> Option<String> {
    let base = test_postgres()?;
    std::fs::create_dir_all(data_dir).expect("data dir");
    let file = data_dir.join("test-database-url");
    if let Ok(url) = std::fs::read_to_string(&file) {
        return Some(url);
    }
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs();
    let schema = format!("aorta_test_{now}_{}", uuid::Uuid::new_v4().simple());
    let (create_base, create_schema) = (base.clone(), schema.clone());
    // On a thread of its own: callers may be inside or outside a runtime.
    std::thread::spawn(move || {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
            .block_on(create_test_schema(&create_base, &create_schema, now))
    })
    .join()
    .expect("schema creation");
    let sep = if base.contains('?') { '&' } else { '?' };
    let url = format!("{base}{sep}options[search_path]={schema}");
    std::fs::write(&file, &url).expect("record the test database");
    Some(url)
}

async fn create_test_schema(base: &str, schema: &str, now: u64) {
    use sqlx::Connection;
    let mut conn = sqlx::postgres::PgConnection::connect(base)
        .await
        .expect("the test PostgreSQL answers (AORTA_SSM_TEST_DATABASE_URL)");
    static CLEANED: std::sync::Once = std::sync::Once::new();
    let mut clean = false;
    CLEANED.call_once(|| clean = true);
    if clean {
        let old: Vec<(String,)> = sqlx::query_as(
            "SELECT nspname::text FROM pg_namespace WHERE nspname LIKE 'aorta\\_test\\_%'",
        )
        .fetch_all(&mut conn)
        .await
        .unwrap_or_default();
        for (name,) in old {
            let born: u64 = name
                .split('_')
                .nth(2)
                .and_then(|t| t.parse().ok())
                .unwrap_or(u64::MAX);
            if born.saturating_add(6 * 3600) < now {
                let _ = sqlx::query(sqlx::AssertSqlSafe(format!(
                    "DROP SCHEMA IF EXISTS \"{name}\" CASCADE"
                )))
                .execute(&mut conn)
                .await;
            }
        }
    }
    sqlx::query(sqlx::AssertSqlSafe(format!("CREATE SCHEMA \"{schema}\"")))
        .execute(&mut conn)
        .await
        .expect("create the test schema");
    let _ = conn.close().await;
}

/// The store flags of a CLI process on `data_dir` in this suite (`--database-url` on
/// PostgreSQL, `--blob-url` on S3; nothing on SQLite and files). The `AWS_*` variables reach
/// the child from this process's environment.
pub fn database_args(data_dir: &Path) -> Vec<String> {
    let mut args = Vec::new();
    if let Some(url) = test_database_url(data_dir) {
        args.extend(["--database-url".to_string(), url]);
    }
    if let Some(url) = test_blob_url(data_dir) {
        args.extend(["--blob-url".to_string(), url]);
    }
    args
}

/// `aorta-ssm keys ARGS` on `data_dir` and the suite's database (see `database_args`).
pub fn keys(data_dir: &Path, args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_aorta-ssm"))
        .arg("keys")
        .args(args)
        .arg("--data-dir")
        .arg(data_dir)
        .args(database_args(data_dir))
        .output()
        .expect("keys runs")
}

/// A free loopback port (for a child process to bind).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Waits until the `serve` process `child` at `base` answers 200 on `path` (`/health` or
/// `/ready`), failing if it exits first or takes over a minute.
pub async fn wait_answering(base: &str, path: &str, child: &mut std::process::Child) {
    let client = reqwest::Client::new();
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    loop {
        if let Ok(r) = client.get(format!("{base}{path}")).send().await
            && r.status() == 200
        {
            return;
        }
        assert!(child.try_wait().unwrap().is_none(), "serve exited early");
        assert!(
            std::time::Instant::now() < deadline,
            "serve did not answer {path}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// A stored model's blob, as its bytes (JSON whose numbers read back exactly).
pub async fn model_blob(app: &TestApp, id: &str) -> Vec<u8> {
    app.state()
        .blobs
        .get(&aorta_ssm::service::store::models::model_key(id))
        .await
        .expect("store answers")
        .expect("the model blob")
        .to_vec()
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
