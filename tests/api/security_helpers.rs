//! Helpers of the security tests: keys made directly in the store, requests with or without a
//! bearer key, and a scriptable webhook receiver on loopback.

use std::sync::{Arc, Mutex};

use aorta_ssm::service::auth::Scopes;
use aorta_ssm::service::store::keys;
use axum::body::Bytes;
use axum::http::{HeaderMap, StatusCode};
use reqwest::Method;

use crate::helpers::TestApp;

/// A key of `tenant` with `scopes`: (key id, secret).
pub async fn make_key(app: &TestApp, tenant: &str, scopes: &str) -> (String, String) {
    let (record, secret) = keys::create(&app.state().db, tenant, &Scopes::parse(scopes).unwrap())
        .await
        .expect("key created");
    (record.id, secret)
}

/// A request builder with `Authorization: Bearer key` when a key is given.
pub fn request(
    app: &TestApp,
    method: Method,
    path: &str,
    key: Option<&str>,
) -> reqwest::RequestBuilder {
    let mut b = app.client.request(method, app.url(path));
    if let Some(k) = key {
        b = b.bearer_auth(k);
    }
    b
}

pub async fn get(app: &TestApp, path: &str, key: Option<&str>) -> reqwest::Response {
    request(app, Method::GET, path, key)
        .send()
        .await
        .expect("GET")
}

/// One request the receiver got.
#[derive(Debug, Clone)]
pub struct Received {
    pub headers: HeaderMap,
    pub body: Bytes,
}

/// A webhook receiver on 127.0.0.1 that records every request and answers the scripted
/// statuses in turn (200 once the script is used up).
pub struct Receiver {
    pub url: String,
    pub got: Arc<Mutex<Vec<Received>>>,
    pub script: Arc<Mutex<Vec<u16>>>,
}

impl Receiver {
    pub async fn start(script: Vec<u16>) -> Receiver {
        let got: Arc<Mutex<Vec<Received>>> = Arc::default();
        let script = Arc::new(Mutex::new(script));
        let (g, s) = (got.clone(), script.clone());
        let app = axum::Router::new().route(
            "/hook",
            axum::routing::post(move |headers: HeaderMap, body: Bytes| {
                let (g, s) = (g.clone(), s.clone());
                async move {
                    g.lock().unwrap().push(Received { headers, body });
                    let mut s = s.lock().unwrap();
                    let code = if s.is_empty() { 200 } else { s.remove(0) };
                    StatusCode::from_u16(code).unwrap()
                }
            }),
        );
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        tokio::spawn(async move { axum::serve(listener, app).await });
        Receiver {
            url: format!("http://{addr}/hook"),
            got,
            script,
        }
    }

    pub fn received(&self) -> Vec<Received> {
        self.got.lock().unwrap().clone()
    }

    /// Waits until at least `n` requests arrived (at most `secs` seconds).
    pub async fn wait_for(&self, n: usize, secs: u64) -> Vec<Received> {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(secs);
        loop {
            let got = self.received();
            if got.len() >= n || std::time::Instant::now() > deadline {
                return got;
            }
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
    }
}

/// Every file under `dir`, read whole (the database, its WAL, the blobs).
pub fn files_under(dir: &std::path::Path) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if let Ok(bytes) = std::fs::read(&p) {
                out.push((p, bytes));
            }
        }
    }
    out
}

pub fn contains(hay: &[u8], needle: &[u8]) -> bool {
    !needle.is_empty() && hay.windows(needle.len()).any(|w| w == needle)
}
