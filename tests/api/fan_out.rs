//! Training fanned out over the pool (issue 14): `POST /v1/models` queues one `preprocess` job
//! per mesh (the reference's first, the others depending on it) and the `train` job depending
//! on them all. The model equals the one `ssm::train::train` makes in one process, bit for bit;
//! a failed mesh fails the training with its reason; a current surface is reused; surfaces can
//! be trained from directly; cancelling the training cancels its preprocessing; and two
//! `worker` processes share the preprocessing of 12 meshes.

use std::time::{Duration, Instant};

use aorta_ssm::mesh::Mesh;
use aorta_ssm::mesh::io::{self, Encoding, Format, ReadLimits};
use aorta_ssm::ssm::train::{CorrespondenceOptions, Method, TrainOptions, train};
use aorta_ssm::synth::{SynthOptions, generate};
use serde_json::{Value, json};

use crate::helpers::{TestApp, model_blob};
use crate::scale_out::WorkerProc;

fn synth_mesh(seed: u64) -> Mesh {
    let opts = SynthOptions {
        target_faces: 10_000,
        ..SynthOptions::with_seed(seed)
    };
    generate(&opts).expect("synth").mesh
}

fn stl(mesh: &Mesh) -> Vec<u8> {
    io::write(mesh, Format::Stl, Encoding::Binary)
}

/// Uploads the meshes; returns their ids and the meshes as the service reads them back.
async fn upload_all(app: &TestApp, meshes: &[Mesh]) -> (Vec<String>, Vec<Mesh>) {
    let mut ids = Vec::new();
    let mut read = Vec::new();
    for (i, m) in meshes.iter().enumerate() {
        let bytes = stl(m);
        read.push(io::read(&bytes, Format::Stl, &ReadLimits::default()).expect("reads"));
        let (_, mesh) = app
            .upload_ok(bytes, Some("model/stl"), &format!("name=m{i}"))
            .await;
        ids.push(mesh["id"].as_str().unwrap().to_string());
    }
    (ids, read)
}

fn correspondence() -> Value {
    json!({"method": "none", "landmarks": 21})
}

async fn post_model(app: &TestApp, body: Value) -> Value {
    let resp = app
        .client
        .post(app.url("/v1/models"))
        .json(&body)
        .send()
        .await
        .expect("POST /v1/models");
    let status = resp.status();
    let body: Value = resp.json().await.unwrap();
    assert_eq!(status, 202, "{body}");
    body
}

async fn model(app: &TestApp, id: &str) -> Value {
    app.get(&format!("/v1/models/{id}"))
        .await
        .json()
        .await
        .unwrap()
}

/// The model `ssm::train::train` makes in this process, with the service's default options
/// and the test's correspondence options.
fn one_process_model(meshes: &[Mesh]) -> Vec<u8> {
    let options = TrainOptions {
        correspondence: CorrespondenceOptions {
            method: Method::None,
            landmarks: 21,
            ..Default::default()
        },
        ..Default::default()
    };
    let trained = train(meshes, &options, &|_, _| true).expect("trains");
    serde_json::to_vec(&trained.model).unwrap()
}

async fn jobs_of_kind(app: &TestApp, kind: &str) -> Vec<Value> {
    let list: Value = app
        .get(&format!("/v1/jobs?kind={kind}&limit=200"))
        .await
        .json()
        .await
        .unwrap();
    list["items"].as_array().unwrap().clone()
}

#[tokio::test]
async fn a_training_fans_out_reuses_surfaces_and_equals_the_one_process_model() {
    let app = TestApp::spawn().await;
    let meshes: Vec<Mesh> = (1..=4).map(synth_mesh).collect();
    let (ids, read) = upload_all(&app, &meshes).await;
    let accepted = post_model(
        &app,
        json!({"name": "fan", "mesh_ids": ids, "correspondence": correspondence()}),
    )
    .await;
    let train_job = &accepted["job"];
    assert_eq!(train_job["kind"], "train");
    let deps = train_job["depends_on"].as_array().expect("depends_on");
    assert_eq!(deps.len(), 4, "{train_job}");
    let pre = jobs_of_kind(&app, "preprocess").await;
    assert_eq!(pre.len(), 4);
    // The others wait for the reference's preprocessing; the reference waits for nothing.
    let waiting: Vec<usize> = pre
        .iter()
        .map(|j| j["depends_on"].as_array().map_or(0, Vec::len))
        .collect();
    assert_eq!(waiting.iter().filter(|&&n| n == 0).count(), 1, "{pre:?}");
    assert_eq!(waiting.iter().filter(|&&n| n == 1).count(), 3, "{pre:?}");

    assert_eq!(
        app.run_pending_jobs().await,
        5,
        "4 preprocess jobs, then training"
    );
    let id = accepted["model"]["id"].as_str().unwrap();
    let m = model(&app, id).await;
    assert_eq!(m["status"], "ready", "{m}");
    let train_job = app.job(train_job["id"].as_str().unwrap()).await;
    assert_eq!(train_job["state"], "succeeded", "{train_job}");
    for j in jobs_of_kind(&app, "preprocess").await {
        assert_eq!(j["state"], "succeeded", "{j}");
    }
    let prov = &m["provenance"];
    assert_eq!(prov["preprocessing"]["jobs"], 4, "{prov}");
    assert_eq!(m["timings"][0]["stage"], "preprocess", "{m}");
    let fanned = model_blob(&app, id).await;
    assert!(
        fanned == one_process_model(&read),
        "the fanned-out model equals the one-process model bit for bit"
    );

    // Trained again with other correspondence options: every surface is current, so no
    // preprocessing is queued and the training is claimable at once.
    let again = post_model(
        &app,
        json!({"name": "again", "mesh_ids": ids,
               "correspondence": {"method": "none", "landmarks": 21, "tolerance": 1e-6}}),
    )
    .await;
    assert!(again["job"].get("depends_on").is_none(), "{again}");
    assert_eq!(app.run_pending_jobs().await, 1);
    let again_id = again["model"]["id"].as_str().unwrap();
    assert_eq!(model(&app, again_id).await["status"], "ready");
    assert!(model_blob(&app, again_id).await == fanned);

    // Trained from the surfaces as they are.
    let surfaces: Vec<Value> = prov["inputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["surface_id"].clone())
        .collect();
    assert!(surfaces.iter().all(Value::is_string), "{prov}");
    let given = post_model(
        &app,
        json!({"name": "given", "surface_ids": surfaces, "correspondence": correspondence()}),
    )
    .await;
    assert_eq!(given["model"]["mesh_ids"], json!(ids));
    assert_eq!(app.run_pending_jobs().await, 1);
    let given_id = given["model"]["id"].as_str().unwrap();
    assert_eq!(model(&app, given_id).await["status"], "ready");
    assert!(model_blob(&app, given_id).await == fanned);

    // Mixing the two, or a surface that does not exist, is refused up front.
    for body in [
        json!({"name": "x", "mesh_ids": ids, "surface_ids": surfaces}),
        json!({"name": "x"}),
        json!({"name": "x", "surface_ids": surfaces, "preprocess": {}}),
    ] {
        let resp = app
            .client
            .post(app.url("/v1/models"))
            .json(&body)
            .send()
            .await
            .unwrap();
        assert_eq!(resp.status(), 400, "{body}");
    }
    let mut missing = surfaces.clone();
    missing[0] = json!(uuid::Uuid::new_v4().to_string());
    let resp = app
        .client
        .post(app.url("/v1/models"))
        .json(&json!({"name": "x", "surface_ids": missing}))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 404);
}

#[tokio::test]
async fn a_mesh_that_fails_preprocessing_fails_the_training_with_its_reason() {
    let app = TestApp::spawn().await;
    let mut meshes: Vec<Mesh> = (1..=3).map(synth_mesh).collect();
    // Two aortas in one file: preprocessing refuses it (`not_a_tube`).
    let one = synth_mesh(4);
    let n = one.vertices().len();
    let mut vertices = one.vertices().to_vec();
    vertices.extend(one.vertices().iter().map(|p| [p[0] + 300.0, p[1], p[2]]));
    let mut faces = one.faces().to_vec();
    faces.extend(one.faces().iter().map(|f| f.map(|v| v + n)));
    meshes.push(Mesh::new(vertices, faces).unwrap());
    let (ids, _) = upload_all(&app, &meshes).await;
    let accepted = post_model(
        &app,
        json!({"name": "bad", "mesh_ids": ids, "correspondence": correspondence()}),
    )
    .await;
    assert_eq!(app.run_pending_jobs().await, 5);
    let id = accepted["model"]["id"].as_str().unwrap();
    let m = model(&app, id).await;
    assert_eq!(m["status"], "failed", "{m}");
    let error = m["error"].as_str().unwrap();
    assert!(
        error.contains("1 of 4 meshes") && error.contains(&ids[3]) && error.contains("tube"),
        "the reason names the mesh and why: {error}"
    );
    let job = app.job(accepted["job"]["id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "failed");
    assert_eq!(job["error"]["code"], "preprocess_failed", "{job}");
    let states: Vec<Value> = jobs_of_kind(&app, "preprocess")
        .await
        .iter()
        .map(|j| j["state"].clone())
        .collect();
    assert_eq!(states.iter().filter(|s| *s == "succeeded").count(), 3);

    // The reference failing: every other mesh says it could not be aligned.
    let accepted = post_model(
        &app,
        json!({"name": "bad ref", "mesh_ids": ids, "reference_mesh_id": ids[3],
               "correspondence": correspondence()}),
    )
    .await;
    app.run_pending_jobs().await;
    let m = model(&app, accepted["model"]["id"].as_str().unwrap()).await;
    assert_eq!(m["status"], "failed", "{m}");
    let error = m["error"].as_str().unwrap();
    assert!(
        error.contains("4 of 4 meshes") && error.contains("reference_unavailable"),
        "{error}"
    );
}

#[tokio::test]
async fn cancelling_a_training_cancels_its_preprocessing() {
    let app = TestApp::spawn().await;
    let meshes: Vec<Mesh> = (1..=3).map(synth_mesh).collect();
    let (ids, _) = upload_all(&app, &meshes).await;
    let accepted = post_model(
        &app,
        json!({"name": "stop", "mesh_ids": ids, "correspondence": correspondence()}),
    )
    .await;
    let job_id = accepted["job"]["id"].as_str().unwrap();
    let resp = app.post(&format!("/v1/jobs/{job_id}/cancel")).await;
    assert!(resp.status().is_success(), "{}", resp.status());
    for j in jobs_of_kind(&app, "preprocess").await {
        assert_eq!(j["state"], "cancelled", "{j}");
    }
    assert_eq!(app.run_pending_jobs().await, 0);
    let m = model(&app, accepted["model"]["id"].as_str().unwrap()).await;
    assert_eq!(m["status"], "failed");
    assert_eq!(m["error"], "training was cancelled");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_worker_processes_share_the_preprocessing_of_12_meshes() {
    let app = TestApp::spawn().await;
    let meshes: Vec<Mesh> = (1..=12).map(synth_mesh).collect();
    let (ids, read) = upload_all(&app, &meshes).await;
    let logs = [
        app.data_dir.join("worker-a.log"),
        app.data_dir.join("worker-b.log"),
    ];
    let _workers: Vec<WorkerProc> = logs
        .iter()
        .map(|log| WorkerProc::start(&app.data_dir, log, &[]))
        .collect();
    let accepted = post_model(
        &app,
        json!({"name": "twelve", "mesh_ids": ids, "correspondence": correspondence()}),
    )
    .await;
    let id = accepted["model"]["id"].as_str().unwrap();
    let t = Instant::now();
    let m = loop {
        let m = model(&app, id).await;
        if m["status"] != "training" {
            break m;
        }
        if t.elapsed() > Duration::from_secs(600) {
            let tails: Vec<String> = logs
                .iter()
                .map(|l| std::fs::read_to_string(l).unwrap_or_default())
                .collect();
            panic!("not trained in 10 min: {m}\n{tails:#?}");
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    assert_eq!(m["status"], "ready", "{m}");
    // Worker ids are `<pid>-<...>/<n>`: the process is the part before the slash.
    let processes: std::collections::BTreeSet<String> = jobs_of_kind(&app, "preprocess")
        .await
        .iter()
        .map(|j| {
            assert_eq!(j["state"], "succeeded", "{j}");
            let w = j["worker_id"].as_str().unwrap();
            w.split('/').next().unwrap().to_string()
        })
        .collect();
    assert_eq!(
        processes.len(),
        2,
        "the preprocessing ran in both worker processes: {processes:?}"
    );
    assert!(
        model_blob(&app, id).await == one_process_model(&read),
        "the model equals the one-process model bit for bit"
    );
}
