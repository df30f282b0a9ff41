//! `/v1/models`: train a model from three small synthetic meshes end to end (identity and MDL
//! correspondence), read it, its mean, modes and scores, delete it; bad requests answer
//! problem+json.

use aorta_ssm::mesh::io::{self, Encoding, Format};
use aorta_ssm::synth::{SynthOptions, generate};
use serde_json::{Value, json};

use crate::helpers::{TestApp, problem};

fn synth_obj(seed: u64) -> Vec<u8> {
    let opts = SynthOptions {
        target_faces: 20_000,
        ..SynthOptions::with_seed(seed)
    };
    io::write(
        &generate(&opts).expect("synth").mesh,
        Format::Obj,
        Encoding::Ascii,
    )
}

async fn post_model(app: &TestApp, body: Value) -> reqwest::Response {
    app.client
        .post(app.url("/v1/models"))
        .json(&body)
        .send()
        .await
        .expect("POST /v1/models")
}

#[tokio::test]
async fn identity_model_trains_end_to_end() {
    let app = TestApp::spawn().await;
    let mut ids = Vec::new();
    for seed in 1..=3 {
        let (_, mesh) = app.upload_ok(synth_obj(seed), Some("model/obj"), "").await;
        ids.push(mesh["id"].as_str().unwrap().to_string());
    }
    let resp = post_model(
        &app,
        json!({"name": "three", "mesh_ids": ids, "reference_mesh_id": ids[1],
               "correspondence": {"method": "none", "landmarks": 21}}),
    )
    .await;
    assert_eq!(resp.status(), 202);
    let accepted: Value = resp.json().await.unwrap();
    assert_eq!(accepted["model"]["status"], "training");
    assert_eq!(accepted["job"]["kind"], "train");
    let id = accepted["model"]["id"].as_str().unwrap().to_string();
    let resp = app.get(&format!("/v1/models/{id}/mean")).await;
    assert_eq!(resp.status(), 409, "not ready yet");

    // One preprocess job per mesh, then the training.
    assert_eq!(app.run_pending_jobs().await, 4);
    let job = app.job(accepted["job"]["id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["result"]["model_id"], id.as_str());

    let m: Value = app
        .get(&format!("/v1/models/{id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(m["status"], "ready", "{m}");
    assert_eq!(m["n_shapes"], 3);
    assert_eq!(m["grid"], json!([21, 21]));
    assert_eq!(m["eigenvalues"].as_array().unwrap().len(), 2);
    assert_eq!(m["min_jacobian"], json!([1.0, 1.0, 1.0]));
    let dl = &m["description_length"];
    assert_eq!(dl["initial"], dl["final"]);
    assert_eq!(dl["convergence"], "converged", "{dl}");
    assert!(
        dl["convergence_message"]
            .as_str()
            .unwrap()
            .contains("converged")
    );
    for side in ["initial", "optimized"] {
        for measure in ["generalization", "specificity", "compactness"] {
            let pts = m["evaluation"][side][measure].as_array().unwrap();
            assert!(!pts.is_empty(), "{side}.{measure}");
            assert!(pts[0]["value"].as_f64().unwrap() >= 0.0);
            assert!(pts[0]["std_error"].as_f64().unwrap().is_finite());
        }
    }
    let ev = &m["evaluation"];
    assert_eq!(ev["distance"], "landmark_to_surface", "{ev}");
    assert_eq!(ev["leave_out"], "leave_one_out", "{ev}");
    assert_eq!(ev["left_out_shapes"], 3, "{ev}");
    assert_eq!(ev["nearest_candidates"], 3, "{ev}");
    assert!(ev["landmark_stride"].as_u64().unwrap() >= 1);
    assert!(ev["max_modes"].as_u64().unwrap() >= 1);
    let prov = &m["provenance"];
    assert_eq!(prov["inputs"].as_array().unwrap().len(), 3);
    assert_eq!(prov["reference_mesh_id"], ids[1].as_str());
    assert_eq!(prov["options"]["correspondence"]["reparam_control"], 12);
    assert_eq!(prov["options"]["evaluation"]["specificity_samples"], 100);
    assert_eq!(prov["options"]["evaluation"]["max_left_out"], 50);
    assert!(prov["lambda_cut"].as_f64().unwrap() > 0.0);

    let mean: Value = app
        .get(&format!("/v1/models/{id}/mean?format=json"))
        .await
        .json()
        .await
        .unwrap();
    // A trained model is a closed tube: its mesh has one seam row, 20 x 21 of the 21 x 21.
    assert_eq!(mean["vertices"].as_array().unwrap().len(), 420);
    let resp = app
        .get(&format!("/v1/models/{id}/modes/0?sd=2&format=json"))
        .await;
    assert_eq!(resp.status(), 200);
    let mode: Value = resp.json().await.unwrap();
    assert_ne!(mode["vertices"], mean["vertices"]);
    // A mode past the model's modes does not exist: 404, not a bad request.
    let p = problem(app.get(&format!("/v1/models/{id}/modes/7")).await, 404).await;
    assert_eq!(p["code"], "not_found");
    problem(app.get(&format!("/v1/models/{id}/modes/x")).await, 400).await;
    problem(
        app.get(&format!("/v1/models/{id}/modes/0?sd=99")).await,
        400,
    )
    .await;

    let scores: Value = app
        .get(&format!("/v1/models/{id}/scores"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(scores["scores"].as_array().unwrap().len(), 3);
    let csv = app
        .get(&format!("/v1/models/{id}/scores?format=csv"))
        .await
        .text()
        .await
        .unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    assert!(csv.starts_with("mesh_id,mode_0,mode_1"));

    let list: Value = app.get("/v1/models?limit=1").await.json().await.unwrap();
    assert_eq!(list["items"][0]["id"], id.as_str());
    assert_eq!(app.delete(&format!("/v1/models/{id}")).await.status(), 204);
    problem(app.get(&format!("/v1/models/{id}")).await, 404).await;
}

#[tokio::test]
async fn bad_model_requests_are_problems() {
    let app = TestApp::spawn().await;
    let (_, mesh) = app.upload_ok(synth_obj(4), Some("model/obj"), "").await;
    let a = mesh["id"].as_str().unwrap().to_string();
    let unknown = uuid::Uuid::new_v4().to_string();
    let p = problem(
        post_model(&app, json!({"name": "x", "mesh_ids": [a, a]})).await,
        400,
    )
    .await;
    assert!(p["detail"].as_str().unwrap().contains("3 to 200"), "{p}");
    problem(
        post_model(
            &app,
            json!({"name": "x", "mesh_ids": [a, unknown, uuid::Uuid::new_v4()]}),
        )
        .await,
        404,
    )
    .await;
    problem(
        post_model(&app, json!({"name": "x", "mesh_ids": [a, a, a]})).await,
        400,
    )
    .await;
    problem(
        post_model(
            &app,
            json!({"name": "x", "mesh_ids": [a], "correspondence": {"landmarks": 1}}),
        )
        .await,
        400,
    )
    .await;
    problem(post_model(&app, json!({"mesh_ids": []})).await, 400).await;
    problem(app.get(&format!("/v1/models/{unknown}")).await, 404).await;
}

#[tokio::test]
async fn bad_evaluation_and_budget_options_are_problems() {
    let app = TestApp::spawn().await;
    let mut ids = Vec::new();
    for seed in 4..=6 {
        let (_, mesh) = app.upload_ok(synth_obj(seed), Some("model/obj"), "").await;
        ids.push(mesh["id"].as_str().unwrap().to_string());
    }
    for (field, value) in [
        ("evaluation", json!({"specificity_samples": 0})),
        ("evaluation", json!({"max_left_out": 0})),
        ("evaluation", json!({"landmark_stride": 1_000_000})),
        ("evaluation", json!({"leave_out": "all"})),
        ("evaluation", json!("fast")),
        ("correspondence", json!({"time_budget_seconds": -1.0})),
        ("correspondence", json!({"time_budget_seconds": 0})),
    ] {
        let mut body = json!({"name": "x", "mesh_ids": ids});
        body[field] = value.clone();
        let p = problem(post_model(&app, body).await, 400).await;
        assert_eq!(p["code"], "bad_options", "{field} {value}: {p}");
    }
    // Nothing was queued.
    assert_eq!(app.run_pending_jobs().await, 0);
}

#[tokio::test]
async fn mdl_model_lowers_dl_with_positive_jacobians_and_is_evaluated() {
    let app = TestApp::spawn().await;
    let mut ids = Vec::new();
    for seed in 1..=3 {
        let (_, mesh) = app.upload_ok(synth_obj(seed), Some("model/obj"), "").await;
        ids.push(mesh["id"].as_str().unwrap().to_string());
    }
    let resp = post_model(
        &app,
        json!({"name": "mdl", "mesh_ids": ids,
               "correspondence": {"method": "mdl", "landmarks": 15, "reparam_control": 6,
                                  "max_iterations": 20}}),
    )
    .await;
    assert_eq!(resp.status(), 202);
    let accepted: Value = resp.json().await.unwrap();
    let id = accepted["model"]["id"].as_str().unwrap().to_string();
    // One preprocess job per mesh, then the training.
    assert_eq!(app.run_pending_jobs().await, 4);
    let job = app.job(accepted["job"]["id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");

    let m: Value = app
        .get(&format!("/v1/models/{id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(m["status"], "ready", "{m}");
    assert_eq!(m["grid"], json!([15, 15]));
    let dl = &m["description_length"];
    let history: Vec<f64> = dl["history"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let iterations = dl["iterations"].as_u64().unwrap() as usize;
    assert!(iterations > 0, "{dl}");
    assert_eq!(history.len(), iterations + 1);
    assert_eq!(history[0], dl["initial"].as_f64().unwrap());
    assert!(
        (history[iterations] - dl["final"].as_f64().unwrap()).abs() < 1e-9,
        "{dl}"
    );
    // The line search lowers DL + barrier at every step; DL alone may rise by what the barrier
    // falls where a map is near its det J bound (the barrier weight is 0.01 DL units at most),
    // so a step may raise it a little, never by much.
    for w in history.windows(2) {
        assert!(w[1] <= w[0] + 1e-3 * history[0].abs(), "{history:?}");
    }
    assert!(history[iterations] < history[0], "{history:?}");
    // 20 iterations do not converge this run: the model says so, in words too.
    assert_eq!(dl["convergence"], "iteration_cap", "{dl}");
    assert!(
        dl["convergence_message"]
            .as_str()
            .unwrap()
            .contains("max_iterations"),
        "{dl}"
    );
    let mj = m["min_jacobian"].as_array().unwrap();
    assert_eq!(mj.len(), 3);
    assert!(mj.iter().all(|j| j.as_f64().unwrap() > 0.0), "{mj:?}");
    assert_eq!(mj[0], json!(1.0), "the reference keeps the identity");
    for side in ["initial", "optimized"] {
        for measure in ["generalization", "specificity", "compactness"] {
            let pts = m["evaluation"][side][measure].as_array().unwrap();
            assert!(!pts.is_empty(), "{side}.{measure}");
            assert_eq!(pts[0]["modes"], 1);
            assert!(pts[0]["value"].as_f64().unwrap() >= 0.0);
            assert!(pts[0]["std_error"].as_f64().unwrap().is_finite());
        }
    }
    assert_ne!(
        m["evaluation"]["initial"]["compactness"],
        m["evaluation"]["optimized"]["compactness"]
    );
    assert_eq!(
        m["provenance"]["options"]["correspondence"]["method"],
        "mdl"
    );
}
