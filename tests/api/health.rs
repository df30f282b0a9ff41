//! Liveness, readiness, metrics and the 404 fallback.

use crate::helpers::{TestApp, problem, tube_bytes};
use aorta_ssm::mesh::io::{Encoding, Format};

#[tokio::test]
async fn health_and_ready_answer() {
    let app = TestApp::spawn().await;
    let h: serde_json::Value = app.get("/health").await.json().await.unwrap();
    assert_eq!(h["status"], "ok");
    let resp = app.get("/ready").await;
    assert_eq!(resp.status(), 200);
    let r: serde_json::Value = resp.json().await.unwrap();
    assert_eq!(r["status"], "ready");
}

#[tokio::test]
async fn unknown_route_is_problem_json() {
    let app = TestApp::spawn().await;
    let p = problem(app.get("/v2/nothing").await, 404).await;
    assert_eq!(p["code"], "no_route");
}

#[tokio::test]
async fn metrics_count_requests_jobs_and_queue_depth() {
    let app = TestApp::spawn().await;
    app.assert_alive().await;
    let (_, mesh) = app
        .upload_ok(
            tube_bytes(Format::Obj, Encoding::Ascii),
            Some("model/obj"),
            "",
        )
        .await;
    let id = mesh["id"].as_str().unwrap();
    assert_eq!(
        app.post(&format!("/v1/meshes/{id}/report")).await.status(),
        202
    );
    let text = app.get("/metrics").await.text().await.unwrap();
    assert!(text.contains(
        "aorta_ssm_http_requests_total{method=\"GET\",route=\"/health\",status=\"200\"} 1"
    ));
    assert!(text.contains("route=\"/v1/meshes/{id}/report\",status=\"202\"} 1"));
    assert!(text.contains("aorta_ssm_http_request_duration_seconds_bucket{route=\"/v1/meshes\""));
    assert!(text.contains("aorta_ssm_jobs{state=\"queued\"} 1"));
    assert!(text.contains("aorta_ssm_queue_depth 1"));
    app.run_pending_jobs().await;
    let text = app.get("/metrics").await.text().await.unwrap();
    assert!(text.contains("aorta_ssm_jobs{state=\"succeeded\"} 1"));
    assert!(text.contains("aorta_ssm_queue_depth 0"));
    assert!(
        text.contains(
            "aorta_ssm_job_duration_seconds_count{kind=\"report\",outcome=\"succeeded\"} 1"
        )
    );
}

#[tokio::test]
async fn swagger_ui_is_served() {
    let app = TestApp::spawn().await;
    let resp = app.get("/docs/").await;
    assert_eq!(resp.status(), 200);
    let html = resp.text().await.unwrap();
    assert!(html.to_lowercase().contains("swagger"));
}
