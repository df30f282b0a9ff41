//! The served OpenAPI document equals the committed `openapi/openapi.json`.
//! Regenerate the file with `cargo run -- openapi > openapi/openapi.json`.

use std::path::Path;

use serde_json::Value;

use crate::helpers::TestApp;

#[tokio::test]
async fn served_openapi_matches_committed_file() {
    let app = TestApp::spawn().await;
    let served: Value = app.get("/openapi.json").await.json().await.unwrap();
    assert_eq!(served["openapi"], "3.1.0");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.json");
    let committed = std::fs::read_to_string(&path).expect("openapi/openapi.json is committed");
    let committed: Value = serde_json::from_str(&committed).expect("valid JSON");
    assert!(
        served == committed,
        "openapi/openapi.json is stale: regenerate it with \
         `cargo run -- openapi > openapi/openapi.json`"
    );
    // The spec names every route the API serves.
    for p in [
        "/health",
        "/ready",
        "/metrics",
        "/v1/meshes",
        "/v1/meshes/{id}",
        "/v1/meshes/{id}/file",
        "/v1/meshes/{id}/report",
        "/v1/jobs",
        "/v1/jobs/{id}",
        "/v1/jobs/{id}/cancel",
        "/v1/jobs/{id}/events",
        "/v1/keys",
        "/v1/keys/{id}",
        "/v1/audit",
        "/v1/webhooks/secret",
    ] {
        assert!(served["paths"].get(p).is_some(), "missing {p}");
    }
}
