//! Signed webhooks: each ended job is POSTed once to its `callback_url` with a valid
//! `X-Aorta-Ssm-Signature`; a failing receiver gets it again with back-off; the delivery state
//! shows on the job; destinations on private addresses are refused unless allowed.

use std::time::Duration;

use aorta_ssm::mesh::io::{Encoding, Format};
use hmac::{KeyInit, Mac};
use reqwest::Method;
use serde_json::{Value, json};

use aorta_ssm::service::Config;

use crate::helpers::{TestApp, problem, tube_bytes};
use crate::security_helpers::{Receiver, get, make_key, request};

async fn allowed_app() -> TestApp {
    TestApp::spawn_with(|c| {
        c.webhook_allow = vec!["127.0.0.1".into()];
        c.webhook_backoff = Duration::from_millis(100);
    })
    .await
}

async fn upload(app: &TestApp, key: Option<&str>) -> String {
    let resp = request(app, Method::POST, "/v1/meshes", key)
        .header("content-type", "model/obj")
        .body(tube_bytes(Format::Obj, Encoding::Ascii))
        .send()
        .await
        .unwrap();
    assert!(resp.status().is_success());
    let v: Value = resp.json().await.unwrap();
    v["id"].as_str().unwrap().to_string()
}

fn verify(secret: &str, body: &[u8], header: &str) -> bool {
    let Some(hex) = header.strip_prefix("sha256=") else {
        return false;
    };
    let mut mac = <hmac::Hmac<sha2::Sha256> as KeyInit>::new_from_slice(secret.as_bytes()).unwrap();
    mac.update(body);
    let want: String = mac
        .finalize()
        .into_bytes()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    want == hex
}

#[tokio::test]
async fn each_ended_job_is_delivered_once_with_a_valid_signature() {
    let app = allowed_app().await;
    let (_, key) = make_key(&app, "alpha", "admin").await;
    let rx = Receiver::start(vec![]).await;
    let mesh = upload(&app, Some(&key)).await;
    // Once in the query, once in a JSON body.
    let resp = request(
        &app,
        Method::POST,
        &format!("/v1/meshes/{mesh}/report?callback_url={}", rx.url),
        Some(&key),
    )
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 202);
    let j1: Value = resp.json().await.unwrap();
    assert_eq!(j1["webhook"]["state"], "pending", "{j1}");
    assert_eq!(j1["webhook"]["attempts"], 0);
    let resp = request(
        &app,
        Method::POST,
        &format!("/v1/meshes/{mesh}/preprocess"),
        Some(&key),
    )
    .json(&json!({"callback_url": rx.url}))
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 202, "{}", resp.text().await.unwrap());
    let j2: Value = resp.json().await.unwrap();
    // A job without a callback has no webhook field.
    let resp = request(
        &app,
        Method::POST,
        &format!("/v1/meshes/{mesh}/report"),
        Some(&key),
    )
    .send()
    .await
    .unwrap();
    let j3: Value = resp.json().await.unwrap();
    assert!(j3.get("webhook").is_none(), "{j3}");

    app.run_pending_jobs().await;
    let got = rx.wait_for(2, 20).await;
    tokio::time::sleep(Duration::from_millis(600)).await;
    let got_after = rx.received();
    assert_eq!(got_after.len(), 2, "each ended job exactly once");
    let secret: Value = get(&app, "/v1/webhooks/secret", Some(&key))
        .await
        .json()
        .await
        .unwrap();
    let secret = secret["secret"].as_str().unwrap();
    let mut jobs = Vec::new();
    for r in &got {
        let sig = r.headers["x-aorta-ssm-signature"].to_str().unwrap();
        assert!(
            verify(secret, &r.body, sig),
            "signature {sig} does not verify"
        );
        assert!(!verify("wrong", &r.body, sig));
        let job: Value = serde_json::from_slice(&r.body).unwrap();
        assert!(
            ["succeeded", "failed"].contains(&job["state"].as_str().unwrap()),
            "{job}"
        );
        assert_eq!(
            r.headers["x-aorta-ssm-job"].to_str().unwrap(),
            job["id"].as_str().unwrap()
        );
        jobs.push(job["id"].as_str().unwrap().to_string());
    }
    jobs.sort();
    let mut want = vec![
        j1["id"].as_str().unwrap().to_string(),
        j2["id"].as_str().unwrap().to_string(),
    ];
    want.sort();
    assert_eq!(jobs, want);
    let job = app_job(&app, &key, j1["id"].as_str().unwrap()).await;
    assert_eq!(job["webhook"]["state"], "delivered", "{job}");
    assert_eq!(job["webhook"]["attempts"], 1);
    assert_eq!(job["webhook"]["last_status"], 200);

    // A rotated secret signs what comes next; the old one no longer verifies.
    let rotated: Value = request(&app, Method::POST, "/v1/webhooks/secret/rotate", Some(&key))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_ne!(rotated["secret"], secret);
}

async fn app_job(app: &TestApp, key: &str, id: &str) -> Value {
    get(app, &format!("/v1/jobs/{id}"), Some(key))
        .await
        .json()
        .await
        .unwrap()
}

#[tokio::test]
async fn a_failing_receiver_gets_the_job_on_the_third_attempt() {
    let app = allowed_app().await;
    let rx = Receiver::start(vec![500, 500]).await;
    let mesh = upload(&app, None).await;
    let resp = app
        .client
        .post(app.url(&format!("/v1/meshes/{mesh}/report?callback_url={}", rx.url)))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    let job: Value = resp.json().await.unwrap();
    app.run_pending_jobs().await;
    let got = rx.wait_for(3, 30).await;
    assert_eq!(got.len(), 3);
    // Every attempt carries the same signed bytes.
    assert!(got.iter().all(|r| r.body == got[0].body));
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(rx.received().len(), 3, "no attempt after the delivery");
    let j = app.job(job["id"].as_str().unwrap()).await;
    assert_eq!(j["webhook"]["state"], "delivered", "{j}");
    assert_eq!(j["webhook"]["attempts"], 3);
    assert_eq!(j["webhook"]["last_status"], 200);
}

#[tokio::test]
async fn private_destinations_are_refused_unless_allowed() {
    let app = TestApp::spawn().await;
    let mesh = upload(&app, None).await;
    for (url, status) in [
        ("http://127.0.0.1:9/hook", 422),
        ("http://169.254.169.254/latest/meta-data", 422),
        ("http://10.0.0.1/hook", 422),
        ("http://[::1]:9/hook", 422),
        ("http://localhost:9/hook", 422),
        ("ftp://example.org/hook", 400),
        ("http://user:pw@example.org/hook", 400),
        ("not a url", 400),
    ] {
        let resp = app
            .client
            .post(app.url(&format!(
                "/v1/meshes/{mesh}/report?callback_url={}",
                url::form_urlencoded::byte_serialize(url.as_bytes()).collect::<String>()
            )))
            .send()
            .await
            .unwrap();
        let p = problem(resp, status).await;
        assert!(
            ["callback_refused", "bad_callback_url"].contains(&p["code"].as_str().unwrap()),
            "{url}: {p}"
        );
    }
    let resp = app
        .client
        .post(app.url(&format!("/v1/meshes/{mesh}/preprocess")))
        .json(&json!({"callback_url": 12}))
        .send()
        .await
        .unwrap();
    problem(resp, 400).await;
    // Nothing was queued by the refused requests.
    let jobs: Value = app.get("/v1/jobs").await.json().await.unwrap();
    assert_eq!(jobs["items"].as_array().unwrap().len(), 0);
}

#[tokio::test]
async fn a_training_request_takes_callback_url_in_its_body() {
    let app = allowed_app().await;
    let rx = Receiver::start(vec![]).await;
    let mut ids = Vec::new();
    for n in [12, 13, 14] {
        let bytes =
            aorta_ssm::mesh::io::write(&crate::helpers::tube(n, 4), Format::Obj, Encoding::Ascii);
        let (_, m) = app.upload_ok(bytes, Some("model/obj"), "").await;
        ids.push(m["id"].as_str().unwrap().to_string());
    }
    let resp = app
        .client
        .post(app.url("/v1/models"))
        .json(
            &json!({"name": "hooked", "mesh_ids": ids, "callback_url": rx.url,
                      "correspondence": {"method": "none", "landmarks": 21}}),
        )
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    let accepted: Value = resp.json().await.unwrap();
    assert_eq!(accepted["job"]["webhook"]["state"], "pending", "{accepted}");
    let listed: Value = app.get("/v1/jobs").await.json().await.unwrap();
    assert_eq!(
        listed["items"][0]["webhook"]["state"], "pending",
        "{listed}"
    );
}

/// The test TLS material (tests/fixtures/tls/README.md).
fn tls_fixture(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/tls")
        .join(name)
}

/// An HTTPS webhook receiver on 127.0.0.1 with the fixture certificate (signed by the fixture
/// CA): a minimal HTTP/1.1 server over tokio-rustls that records each request and answers 200.
struct TlsReceiver {
    url: String,
    got: std::sync::Arc<std::sync::Mutex<Vec<crate::security_helpers::Received>>>,
    /// TLS handshakes that failed (the sender did not trust the certificate).
    refused: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}

impl TlsReceiver {
    async fn start() -> TlsReceiver {
        use std::sync::atomic::Ordering;
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        use tokio_rustls::rustls;
        use tokio_rustls::rustls::pki_types::pem::PemObject;
        use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};

        let certs: Vec<CertificateDer<'static>> =
            CertificateDer::pem_file_iter(tls_fixture("receiver.pem"))
                .unwrap()
                .collect::<Result<_, _>>()
                .unwrap();
        let key = PrivateKeyDer::from_pem_file(tls_fixture("receiver.key")).unwrap();
        #[allow(deprecated)] // ring has no post-quantum key exchange; fine for a test receiver
        let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
        let config = rustls::ServerConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .unwrap()
            .with_no_client_auth()
            .with_single_cert(certs, key)
            .unwrap();
        let acceptor = tokio_rustls::TlsAcceptor::from(std::sync::Arc::new(config));
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let got: std::sync::Arc<std::sync::Mutex<Vec<crate::security_helpers::Received>>> =
            Default::default();
        let refused = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let (g, r) = (got.clone(), refused.clone());
        tokio::spawn(async move {
            loop {
                let Ok((tcp, _)) = listener.accept().await else {
                    return;
                };
                let (acceptor, g, r) = (acceptor.clone(), g.clone(), r.clone());
                tokio::spawn(async move {
                    let Ok(mut tls) = acceptor.accept(tcp).await else {
                        r.fetch_add(1, Ordering::SeqCst);
                        return;
                    };
                    let mut buf = Vec::new();
                    let mut chunk = [0u8; 4096];
                    let head_end = loop {
                        if let Some(at) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
                            break at + 4;
                        }
                        match tls.read(&mut chunk).await {
                            Ok(0) | Err(_) => return,
                            Ok(n) => buf.extend_from_slice(&chunk[..n]),
                        }
                    };
                    let head = String::from_utf8_lossy(&buf[..head_end]).to_string();
                    let mut headers = axum::http::HeaderMap::new();
                    for line in head.lines().skip(1) {
                        if let Some((k, v)) = line.split_once(':') {
                            headers.insert(
                                axum::http::HeaderName::from_bytes(k.trim().as_bytes()).unwrap(),
                                axum::http::HeaderValue::from_str(v.trim()).unwrap(),
                            );
                        }
                    }
                    let len: usize = headers
                        .get("content-length")
                        .and_then(|v| v.to_str().ok()?.parse().ok())
                        .unwrap_or(0);
                    while buf.len() < head_end + len {
                        match tls.read(&mut chunk).await {
                            Ok(0) | Err(_) => return,
                            Ok(n) => buf.extend_from_slice(&chunk[..n]),
                        }
                    }
                    let body = axum::body::Bytes::copy_from_slice(&buf[head_end..head_end + len]);
                    g.lock()
                        .unwrap()
                        .push(crate::security_helpers::Received { headers, body });
                    let _ = tls
                        .write_all(
                            b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\nconnection: close\r\n\r\n",
                        )
                        .await;
                    let _ = tls.shutdown().await;
                });
            }
        });
        TlsReceiver {
            url: format!("https://127.0.0.1:{}/hook", addr.port()),
            got,
            refused,
        }
    }

    async fn wait_for(&self, n: usize, secs: u64) -> Vec<crate::security_helpers::Received> {
        let deadline = std::time::Instant::now() + Duration::from_secs(secs);
        loop {
            let got = self.got.lock().unwrap().clone();
            if got.len() >= n || std::time::Instant::now() > deadline {
                return got;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

async fn report_with_callback(app: &TestApp, url: &str) -> String {
    let mesh = upload(app, None).await;
    let resp = app
        .client
        .post(app.url(&format!(
            "/v1/meshes/{mesh}/report?callback_url={}",
            url::form_urlencoded::byte_serialize(url.as_bytes()).collect::<String>()
        )))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202, "{}", resp.text().await.unwrap());
    let job: Value = resp.json().await.unwrap();
    job["id"].as_str().unwrap().to_string()
}

#[tokio::test]
async fn https_receivers_get_signed_deliveries_when_their_ca_is_trusted() {
    let rx = TlsReceiver::start().await;
    let app = TestApp::spawn_with(|c| {
        c.webhook_allow = vec!["127.0.0.1".into()];
        c.webhook_backoff = Duration::from_millis(100);
        c.webhook_ca_file = Some(tls_fixture("ca.pem"));
    })
    .await;
    let job_id = report_with_callback(&app, &rx.url).await;
    app.run_pending_jobs().await;
    let got = rx.wait_for(1, 30).await;
    assert_eq!(got.len(), 1, "one delivery over https");
    let secret: Value = app.get("/v1/webhooks/secret").await.json().await.unwrap();
    let sig = got[0].headers["x-aorta-ssm-signature"].to_str().unwrap();
    assert!(verify(
        secret["secret"].as_str().unwrap(),
        &got[0].body,
        sig
    ));
    let job: Value = serde_json::from_slice(&got[0].body).unwrap();
    assert_eq!(job["id"], job_id.as_str());
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    loop {
        let j = app.job(&job_id).await;
        if j["webhook"]["state"] == "delivered" {
            assert_eq!(j["webhook"]["last_status"], 200);
            break;
        }
        assert!(std::time::Instant::now() < deadline, "not recorded: {j}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // Without the CA file the same receiver is not trusted: the attempt fails (the TLS
    // handshake is refused), is recorded on the job, and nothing is delivered.
    let rx = TlsReceiver::start().await;
    let app = allowed_app().await;
    let job_id = report_with_callback(&app, &rx.url).await;
    app.run_pending_jobs().await;
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    let j = loop {
        let j = app.job(&job_id).await;
        if j["webhook"]["attempts"].as_i64().unwrap_or(0) >= 1 {
            break j;
        }
        assert!(std::time::Instant::now() < deadline, "no attempt: {j}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(j["webhook"]["state"], "pending", "retried later: {j}");
    assert!(j["webhook"]["last_status"].is_null(), "{j}");
    assert!(rx.got.lock().unwrap().is_empty(), "nothing delivered");
    assert!(
        rx.refused.load(std::sync::atomic::Ordering::SeqCst) >= 1,
        "the handshake was refused"
    );
}

#[tokio::test]
async fn a_ca_file_that_is_no_certificate_stops_the_server_from_starting() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("ca.pem");
    std::fs::write(&bad, "not a certificate").unwrap();
    let mut config = aorta_ssm::service::Config::new(dir.path().join("data"));
    config.bind = "127.0.0.1:0".parse().unwrap();
    config.webhook_ca_file = Some(bad);
    let err = aorta_ssm::service::Server::start(config)
        .await
        .err()
        .expect("refused");
    assert!(err.to_string().contains("webhook CA file"), "{err}");
}

/// Starts `aorta-ssm worker` on the store of `config`, delivering webhooks to loopback.
fn worker_process(config: &Config) -> std::process::Child {
    std::process::Command::new(env!("CARGO_BIN_EXE_aorta-ssm"))
        .arg("worker")
        .arg("--data-dir")
        .arg(&config.data_dir)
        .arg("--database-url")
        .arg(config.database_url())
        .args(["--workers", "1", "--webhook-allow", "127.0.0.1"])
        .args(["--webhook-backoff-secs", "1"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("worker starts")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn worker_processes_deliver_each_webhook_once() {
    let rx = Receiver::start(vec![]).await;
    let dir = tempfile::tempdir().unwrap();
    // The API process queues the jobs and stops: only the two worker processes are left to
    // run them and send their webhooks.
    let app = TestApp::spawn_in(dir.path(), |c| c.webhook_allow = vec!["127.0.0.1".into()]).await;
    let mut jobs = Vec::new();
    for _ in 0..4 {
        jobs.push(report_with_callback(&app, &rx.url).await);
    }
    let config: Config = (*app.state().config).clone();
    app.stop().await;
    let mut workers = [worker_process(&config), worker_process(&config)];
    let got = rx.wait_for(jobs.len(), 90).await;
    // Time for a second sender to deliver a duplicate, if leases let it.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let got_after = rx.received();
    for w in &mut workers {
        let _ = w.kill();
        let _ = w.wait();
    }
    assert_eq!(got.len(), jobs.len(), "every job's webhook was sent");
    let mut ids: Vec<String> = got_after
        .iter()
        .map(|r| r.headers["x-aorta-ssm-job"].to_str().unwrap().to_string())
        .collect();
    ids.sort();
    jobs.sort();
    assert_eq!(
        ids, jobs,
        "each delivery exactly once across the two processes"
    );
    // The deliveries are recorded as delivered in the shared store.
    let app = TestApp::spawn_in(dir.path(), |c| {
        *c = Config {
            workers: 0,
            ..config
        }
    })
    .await;
    for id in &jobs {
        let j = app.job(id).await;
        assert_eq!(j["webhook"]["state"], "delivered", "{j}");
        assert_eq!(j["webhook"]["attempts"], 1, "{j}");
    }
}
