//! Real aorta meshes from `../shared/data/aorta/` through the upload endpoint (skipped with a
//! printed reason when the folder is absent). Counts are those in the data README.

use std::path::Path;

use serde_json::Value;

use crate::helpers::TestApp;

fn data(rel: &str) -> Option<Vec<u8>> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/aorta")
        .join(rel);
    match std::fs::read(&path) {
        Ok(b) => Some(b),
        Err(e) => {
            eprintln!("skipping: {} not readable ({e})", path.display());
            None
        }
    }
}

#[tokio::test]
async fn vmtk_abdominal_aorta_uploads_with_its_three_open_ends() {
    let Some(bytes) = data("vmtk/aorta-surface-open-ends.stl") else {
        return;
    };
    let app = TestApp::spawn().await;
    let (status, m) = app.upload_ok(bytes, None, "name=vmtk").await;
    assert_eq!(status, 201);
    assert_eq!(m["format"], "stl");
    assert_eq!(m["vertices"], 6068);
    assert_eq!(m["faces"], 11887);
    assert_eq!(m["components"], 1);
    assert_eq!(m["boundary_loops"].as_array().unwrap().len(), 3);
    assert_eq!(m["boundary_loops"][0]["vertices"], 113);
    // Round trip through another format keeps the counts.
    let id = m["id"].as_str().unwrap();
    let j: Value = app
        .get(&format!("/v1/meshes/{id}/file?format=json"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(j["faces"].as_array().unwrap().len(), 11887);
}

#[tokio::test]
async fn synthetic_obj_case_uploads_and_reports() {
    let Some(bytes) = data("synthaorta/synthaorta_case001.obj") else {
        return;
    };
    let app = TestApp::spawn().await;
    let (_, m) = app.upload_ok(bytes, Some("model/obj"), "").await;
    assert_eq!(m["format"], "obj");
    assert!(m["faces"].as_u64().unwrap() > 1000);
    assert!(m["area"].as_f64().unwrap() > 0.0);
    let resp = app
        .post(&format!("/v1/meshes/{}/report", m["id"].as_str().unwrap()))
        .await;
    let job: Value = resp.json().await.unwrap();
    app.run_pending_jobs().await;
    assert_eq!(
        app.job(job["id"].as_str().unwrap()).await["state"],
        "succeeded"
    );
}
