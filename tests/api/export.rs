//! `GET /v1/models/{id}/export` and `POST /v1/models/import`: the native file round-trips
//! exactly (arrays bit for bit, model fields equal), the statismo export has the statismo
//! layout; damaged or unusable files and unknown formats are problems.

use aorta_ssm::export::native::{export_native, import_native};
use serde_json::Value;

use crate::helpers::{TestApp, problem};
use crate::model_fixture::{import, synth_model};

async fn export(app: &TestApp, id: &str, format: &str) -> reqwest::Response {
    app.get(&format!("/v1/models/{id}/export?format={format}"))
        .await
}

async fn import_bytes(app: &TestApp, bytes: Vec<u8>) -> reqwest::Response {
    app.client
        .post(app.url("/v1/models/import"))
        .body(bytes)
        .send()
        .await
        .expect("import")
}

/// Follows links from the root of an hdf5-json document to the object at `path`.
fn resolve<'a>(doc: &'a Value, path: &str) -> &'a Value {
    let mut node = &doc["groups"][doc["root"].as_str().unwrap()];
    for part in path.split('/').filter(|p| !p.is_empty()) {
        let link = node["links"]
            .as_array()
            .unwrap()
            .iter()
            .find(|l| l["title"] == part)
            .unwrap_or_else(|| panic!("no {part} on the way to {path}"));
        node = &doc[link["collection"].as_str().unwrap()][link["id"].as_str().unwrap()];
    }
    node
}

#[tokio::test]
async fn native_export_and_import_round_trip_exactly() {
    let app = TestApp::spawn().await;
    let model = synth_model(4, [11, 9]);
    let first = import(&app, &model).await;
    let id = first["id"].as_str().unwrap();
    assert_eq!(first["name"], "fixture");
    assert_eq!(first["grid"], serde_json::json!([11, 9]));
    assert_eq!(
        first["eigenvalues"].as_array().unwrap().len(),
        model.n_modes()
    );

    let resp = export(&app, id, "native").await;
    assert_eq!(resp.status(), 200);
    assert_eq!(
        resp.headers()["content-type"].to_str().unwrap(),
        "application/octet-stream"
    );
    let a = resp.bytes().await.unwrap().to_vec();
    let (back, meta) = import_native(&a).unwrap();
    assert_eq!(back, model, "arrays bit for bit");
    assert_eq!(meta["model"]["name"], "fixture");

    let resp = import_bytes(&app, a.clone()).await;
    assert_eq!(resp.status(), 201);
    let loc = resp.headers()["location"].to_str().unwrap().to_string();
    let second: Value = resp.json().await.unwrap();
    let id2 = second["id"].as_str().unwrap();
    assert_ne!(id2, id);
    assert_eq!(loc, format!("/v1/models/{id2}"));
    assert_eq!(second["status"], "ready");
    assert_eq!(second["name"], "fixture", "the name travels in the file");
    for field in [
        "grid",
        "eigenvalues",
        "explained_variance",
        "description_length",
        "evaluation",
        "min_jacobian",
    ] {
        assert_eq!(second[field], first[field], "{field}");
    }
    let b = export(&app, id2, "native").await.bytes().await.unwrap();
    assert_eq!(import_native(&b).unwrap().0, model);
    // The mean of the re-imported model is the same mesh.
    let m1 = app
        .get(&format!("/v1/models/{id}/mean?format=json"))
        .await
        .text()
        .await
        .unwrap();
    let m2 = app
        .get(&format!("/v1/models/{id2}/mean?format=json"))
        .await
        .text()
        .await
        .unwrap();
    assert_eq!(m1, m2);
    let listed: Value = app.get("/v1/models").await.json().await.unwrap();
    assert_eq!(listed["items"].as_array().unwrap().len(), 2);
}

#[tokio::test]
async fn statismo_export_has_the_statismo_layout() {
    let app = TestApp::spawn().await;
    let model = synth_model(4, [9, 7]);
    let id = import(&app, &model).await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let resp = export(&app, &id, "statismo-json").await;
    assert_eq!(resp.status(), 200);
    assert_eq!(
        resp.headers()["content-type"].to_str().unwrap(),
        "application/json"
    );
    let doc: Value = resp.json().await.unwrap();
    assert_eq!(doc["apiVersion"], "1.0.0");
    let np = model.n_landmarks();
    let dims = |p: &str| resolve(&doc, p)["shape"]["dims"].clone();
    assert_eq!(dims("/model/mean"), serde_json::json!([3 * np]));
    assert_eq!(
        dims("/model/pcaBasis"),
        serde_json::json!([3 * np, model.n_modes()])
    );
    assert_eq!(
        dims("/model/pcaVariance"),
        serde_json::json!([model.n_modes()])
    );
    assert_eq!(dims("/representer/points"), serde_json::json!([3, np]));
    assert_eq!(
        dims("/representer/cells"),
        serde_json::json!([3, model.faces.len()])
    );
    assert_eq!(
        resolve(&doc, "/model/noiseVariance")["shape"]["class"],
        "H5S_SCALAR"
    );
    assert_eq!(resolve(&doc, "/version/majorVersion")["value"], 0);
    assert_eq!(resolve(&doc, "/version/minorVersion")["value"], 9);
    let attrs = resolve(&doc, "/representer")["attributes"].clone();
    assert!(
        attrs
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a["name"] == "datasetType" && a["value"] == "POLYGON_MESH")
    );
    // Uniform weights: pcaVariance = n_P lambda.
    let var = resolve(&doc, "/model/pcaVariance")["value"][0]
        .as_f64()
        .unwrap();
    let want = np as f64 * model.eigenvalues[0];
    assert!((var - want).abs() < 1e-9 * want);
}

#[tokio::test]
async fn bad_files_and_formats_are_problems() {
    let app = TestApp::spawn().await;
    let model = synth_model(3, [5, 4]);
    let id = import(&app, &model).await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let unknown = uuid::Uuid::new_v4().to_string();
    problem(export(&app, &unknown, "native").await, 404).await;
    problem(export(&app, &id, "h5").await, 400).await;
    let p = problem(
        import_bytes(&app, b"definitely not a model".to_vec()).await,
        400,
    )
    .await;
    assert_eq!(p["code"], "bad_model_file");
    let good = export_native(&model, &Value::Null);
    problem(
        import_bytes(&app, good[..good.len() / 2].to_vec()).await,
        400,
    )
    .await;
    problem(import_bytes(&app, Vec::new()).await, 400).await;
    let mut broken = model.clone();
    broken.eigenvalues[0] = f64::NAN;
    let p = problem(
        import_bytes(&app, export_native(&broken, &Value::Null)).await,
        422,
    )
    .await;
    assert_eq!(p["code"], "bad_model");
    let mut negative = model.clone();
    negative.eigenvalues[0] = -1.0;
    problem(
        import_bytes(&app, export_native(&negative, &Value::Null)).await,
        422,
    )
    .await;
    // A foreign file without our metadata still imports, with a bare summary.
    let resp = import_bytes(&app, good).await;
    assert_eq!(resp.status(), 201);
    let m: Value = resp.json().await.unwrap();
    assert_eq!(m["name"], "imported");
    assert_eq!(m["description_length"]["iterations"], 0);
    let resp = app
        .client
        .post(app.url("/v1/models/import?name="))
        .body(export_native(&model, &Value::Null))
        .send()
        .await
        .unwrap();
    problem(resp, 400).await;
    app.assert_alive().await;
}
