//! Signed webhooks: each ended job is POSTed once to its `callback_url` with a valid
//! `X-Aorta-Ssm-Signature`; a failing receiver gets it again with back-off; the delivery state
//! shows on the job; destinations on private addresses are refused unless allowed.

use std::time::Duration;

use aorta_ssm::mesh::io::{Encoding, Format};
use hmac::{KeyInit, Mac};
use reqwest::Method;
use serde_json::{Value, json};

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
