//! `POST /v1/models/{id}/samples`: zero coefficients give the mean exactly, mode k at +/- 3 sd
//! moves the landmarks by 3 sqrt(lambda_k) in RMS, a seeded count is reproducible; mesh
//! formats; bad input (unknown model, training model, too many coefficients or samples).

use aorta_ssm::mesh::io::{self, Format, ReadLimits};
use serde_json::{Value, json};

use crate::helpers::{TestApp, problem, tube};
use crate::model_fixture::{import, synth_model};

async fn sample(app: &TestApp, id: &str, query: &str, body: Value) -> reqwest::Response {
    app.client
        .post(app.url(&format!("/v1/models/{id}/samples{query}")))
        .json(&body)
        .send()
        .await
        .expect("POST samples")
}

fn points(v: &Value) -> Vec<[f64; 3]> {
    serde_json::from_value(v.clone()).unwrap()
}

#[tokio::test]
async fn zero_coefficients_give_the_mean_and_modes_move_by_three_sqrt_lambda() {
    let app = TestApp::spawn().await;
    let model = synth_model(5, [13, 11]);
    let m = import(&app, &model).await;
    let id = m["id"].as_str().unwrap();
    assert_eq!(m["status"], "ready");

    let resp = sample(&app, id, "", json!({"coefficients": [0.0, 0.0]})).await;
    assert_eq!(resp.status(), 200);
    let s: Value = resp.json().await.unwrap();
    assert_eq!(s["model_id"], id);
    assert!(s["seed"].is_null());
    let samples = s["samples"].as_array().unwrap();
    assert_eq!(samples.len(), 1);
    // Missing coefficients are reported as the zeros they are, one per mode.
    assert_eq!(
        samples[0]["coefficients"],
        json!(vec![0.0; model.n_modes()])
    );
    let mean: Value = app
        .get(&format!("/v1/models/{id}/mean?format=json"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(samples[0]["vertices"], mean["vertices"], "the mean exactly");
    assert_eq!(s["faces"], mean["faces"]);
    for (got, want) in points(&samples[0]["vertices"]).iter().zip(&model.mean) {
        for d in 0..3 {
            assert!((got[d] - want[d]).abs() <= 1e-12 * want[d].abs().max(1.0));
        }
    }

    for k in 0..model.n_modes() {
        for sd in [-3.0, 3.0] {
            let mut beta = vec![0.0; k + 1];
            beta[k] = sd;
            let s: Value = sample(&app, id, "", json!({ "coefficients": beta }))
                .await
                .json()
                .await
                .unwrap();
            // The closed tube's sample has one seam row; the mode's RMS counts the grid's
            // rows u = 0 and u = 1 both, so row 0 is counted again.
            let mut p = points(&s["samples"][0]["vertices"]);
            assert_eq!(p.len(), (model.grid[0] - 1) * model.grid[1]);
            p.extend(p[..model.grid[1]].to_vec());
            let ms = p
                .iter()
                .zip(&model.mean)
                .map(|(a, b)| (0..3).map(|d| (a[d] - b[d]).powi(2)).sum::<f64>())
                .sum::<f64>()
                / p.len() as f64;
            let want = 3.0 * model.eigenvalues[k].sqrt();
            assert!(
                (ms.sqrt() - want).abs() < 1e-9 * want.max(1.0),
                "mode {k} at {sd}: RMS {} vs {want}",
                ms.sqrt()
            );
            let mode: Value = app
                .get(&format!("/v1/models/{id}/modes/{k}?sd={sd}&format=json"))
                .await
                .json()
                .await
                .unwrap();
            assert_eq!(s["samples"][0]["vertices"], mode["vertices"]);
        }
    }

    // One sample as a mesh file.
    let resp = sample(&app, id, "?format=ply", json!({"coefficients": [1.0]})).await;
    assert_eq!(resp.status(), 200);
    assert_eq!(
        resp.headers()["content-type"].to_str().unwrap(),
        "application/x-ply"
    );
    let ply = resp.bytes().await.unwrap();
    let mesh = io::read(&ply, Format::Ply, &ReadLimits::default()).unwrap();
    // A closed tube's seam rows are one row of vertices in every mesh file.
    assert!(model.is_closed_tube());
    assert_eq!(mesh.n_vertices(), (model.grid[0] - 1) * model.grid[1]);
    assert_eq!(mesh.n_faces(), model.faces.len());
    let resp = sample(&app, id, "?format=obj", json!({"count": 1, "seed": 5})).await;
    assert_eq!(resp.status(), 200);
    assert_eq!(resp.headers()["x-sample-seed"].to_str().unwrap(), "5");
}

#[tokio::test]
async fn a_seeded_count_is_reproducible() {
    let app = TestApp::spawn().await;
    let model = synth_model(4, [9, 7]);
    let id = import(&app, &model).await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let body = json!({"count": 7, "seed": 42});
    let a = sample(&app, &id, "", body.clone())
        .await
        .bytes()
        .await
        .unwrap();
    let b = sample(&app, &id, "", body).await.bytes().await.unwrap();
    assert_eq!(a, b, "same seed, same bytes");
    let a: Value = serde_json::from_slice(&a).unwrap();
    assert_eq!(a["seed"], 42);
    let samples = a["samples"].as_array().unwrap();
    assert_eq!(samples.len(), 7);
    assert_ne!(samples[0]["coefficients"], samples[1]["coefficients"]);
    // Each random sample is exactly the sample of its reported coefficients.
    let c = samples[3]["coefficients"].clone();
    let again: Value = sample(&app, &id, "", json!({ "coefficients": c }))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(again["samples"][0]["vertices"], samples[3]["vertices"]);
    let other: Value = sample(&app, &id, "", json!({"count": 7, "seed": 43}))
        .await
        .json()
        .await
        .unwrap();
    assert_ne!(
        other["samples"][0]["coefficients"],
        samples[0]["coefficients"]
    );
    // Without a seed one is chosen and reported.
    let fresh: Value = sample(&app, &id, "", json!({"count": 1}))
        .await
        .json()
        .await
        .unwrap();
    assert!(fresh["seed"].is_u64(), "{}", fresh["seed"]);
}

#[tokio::test]
async fn bad_sample_requests_are_problems() {
    let app = TestApp::spawn_with(|c| c.max_samples = 10).await;
    let model = synth_model(4, [9, 7]);
    let id = import(&app, &model).await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let unknown = uuid::Uuid::new_v4().to_string();
    problem(
        sample(&app, &unknown, "", json!({"coefficients": [1.0]})).await,
        404,
    )
    .await;
    let too_many = vec![0.5; model.n_modes() + 1];
    let p = problem(
        sample(&app, &id, "", json!({ "coefficients": too_many })).await,
        422,
    )
    .await;
    assert_eq!(p["code"], "too_many_coefficients");
    let p = problem(sample(&app, &id, "", json!({"count": 11})).await, 422).await;
    assert_eq!(p["code"], "too_many_samples");
    problem(sample(&app, &id, "", json!({"count": 0})).await, 422).await;
    problem(
        sample(&app, &id, "", json!({"count": 2, "coefficients": [1.0]})).await,
        400,
    )
    .await;
    problem(sample(&app, &id, "", json!({})).await, 400).await;
    problem(
        sample(&app, &id, "", json!({"coefficients": ["x"]})).await,
        400,
    )
    .await;
    problem(
        sample(&app, &id, "", json!({"count": 2, "colour": 1})).await,
        400,
    )
    .await;
    let p = problem(
        sample(&app, &id, "?format=stl", json!({"count": 2})).await,
        422,
    )
    .await;
    assert_eq!(p["code"], "one_sample_per_file");
    problem(
        sample(&app, &id, "?format=step", json!({"count": 1})).await,
        400,
    )
    .await;
    let resp = app
        .client
        .post(app.url(&format!("/v1/models/{id}/samples")))
        .body("{not json")
        .send()
        .await
        .unwrap();
    problem(resp, 400).await;

    // A model still training answers 409.
    let mut ids = Vec::new();
    for n in [10, 11, 12] {
        let bytes = io::write(&tube(n, 3), Format::Ply, io::Encoding::Binary);
        let (_, mesh) = app.upload_ok(bytes, Some("application/x-ply"), "").await;
        ids.push(mesh["id"].as_str().unwrap().to_string());
    }
    let resp = app
        .client
        .post(app.url("/v1/models"))
        .json(&json!({"name": "later", "mesh_ids": ids}))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    let training: Value = resp.json().await.unwrap();
    let tid = training["model"]["id"].as_str().unwrap();
    let p = problem(
        sample(&app, tid, "", json!({"coefficients": [0.0]})).await,
        409,
    )
    .await;
    assert_eq!(p["code"], "model_not_ready");

    // Deleting a model drops it from the cache too.
    assert_eq!(
        sample(&app, &id, "", json!({"count": 1, "seed": 1}))
            .await
            .status(),
        200
    );
    assert_eq!(app.delete(&format!("/v1/models/{id}")).await.status(), 204);
    problem(sample(&app, &id, "", json!({"count": 1})).await, 404).await;
    app.assert_alive().await;
}
