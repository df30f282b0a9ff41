//! Issue 12 item by item, with the inputs it quotes: options refused on every route that
//! carries them, bounded coefficients and fit work, model states that end when their job ends
//! (cancelled while queued, deleted, panicked), a panic as one final `internal` failure, the
//! per-job memory budget, and the preprocess and surfaces routes of the README walk-through.

use std::sync::Arc;

use aorta_ssm::mesh::io::{self, Encoding, Format};
use aorta_ssm::service::jobs::{self, Job, JobContext, JobError, JobRegistry, Runner};
use aorta_ssm::synth::{SynthOptions, generate};
use serde_json::{Value, json};

use crate::helpers::{TestApp, problem, tube_bytes};
use crate::model_fixture::{import, synth_model};
use crate::robustness::assert_settled;

async fn post_json(app: &TestApp, path: &str, body: Value) -> reqwest::Response {
    app.client
        .post(app.url(path))
        .json(&body)
        .send()
        .await
        .expect("POST")
}

/// Three distinct small meshes; their ids.
async fn three_meshes(app: &TestApp) -> Vec<String> {
    let mut ids = Vec::new();
    for n in [10, 11, 12] {
        let bytes = io::write(&crate::helpers::tube(n, 4), Format::Obj, Encoding::Ascii);
        let (_, m) = app.upload_ok(bytes, Some("model/obj"), "").await;
        ids.push(m["id"].as_str().unwrap().to_string());
    }
    ids
}

async fn count(app: &TestApp, path: &str) -> usize {
    let v: Value = app.get(path).await.json().await.unwrap();
    v["items"].as_array().unwrap().len()
}

#[tokio::test]
async fn r12_2_model_preprocess_options_are_checked_as_on_the_preprocess_route() {
    let app = TestApp::spawn().await;
    let ids = three_meshes(&app).await;
    let grid = json!({"grid": [100000, 100000]});
    let p = problem(
        post_json(
            &app,
            "/v1/models",
            json!({"name": "x", "mesh_ids": ids, "preprocess": grid,
                   "correspondence": {"method": "none"}}),
        )
        .await,
        400,
    )
    .await;
    assert_eq!(p["code"], "bad_options");
    assert!(p["detail"].as_str().unwrap().contains("grid"), "{p}");
    let q = problem(
        post_json(&app, &format!("/v1/meshes/{}/preprocess", ids[0]), grid).await,
        400,
    )
    .await;
    assert_eq!(q["code"], p["code"]);
    assert_eq!(q["detail"], p["detail"], "one check, one message");
    for options in [
        json!({"smooth": {"iterations": 100000000}}),
        json!({"align": {"samples": 1000000000}}),
        json!({"holes": {"max_dp_vertices": 1000000}}),
        json!({"param": {"stretch": {"max_iterations": 1000000000}}}),
        json!({"trim": {"sections": 1000000000}}),
        json!({"decimate": {"target_faces": 1000000000}}),
    ] {
        for resp in [
            post_json(
                &app,
                &format!("/v1/meshes/{}/preprocess", ids[0]),
                options.clone(),
            )
            .await,
            post_json(
                &app,
                "/v1/models",
                json!({"name": "x", "mesh_ids": ids, "preprocess": options,
                       "correspondence": {"method": "none"}}),
            )
            .await,
        ] {
            assert_eq!(problem(resp, 400).await["code"], "bad_options");
        }
    }
    for name in ["", "   ", &"n".repeat(201)] {
        let resp = post_json(
            &app,
            "/v1/models",
            json!({"name": name, "mesh_ids": ids, "correspondence": {"method": "none"}}),
        )
        .await;
        assert_eq!(problem(resp, 400).await["code"], "bad_name");
    }
    assert_eq!(count(&app, "/v1/jobs").await, 0, "nothing was queued");
    assert_eq!(count(&app, "/v1/models").await, 0);
    assert_settled(&app).await;
}

#[tokio::test]
async fn r12_3_coefficients_sd_and_fit_work_are_bounded() {
    let app = TestApp::spawn().await;
    let model = synth_model(4, [9, 7]);
    let id = import(&app, &model).await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let samples = format!("/v1/models/{id}/samples");
    for query in ["", "?format=obj", "?format=json"] {
        for c in [json!([1e308]), json!([0.0, -10.5]), json!([1e-300, 11])] {
            let resp = post_json(
                &app,
                &format!("{samples}{query}"),
                json!({"coefficients": c}),
            )
            .await;
            let p = problem(resp, 422).await;
            assert_eq!(p["code"], "bad_coefficients", "{query} {c}");
        }
    }
    let resp = post_json(&app, &samples, json!({"coefficients": [10.0, -10.0]})).await;
    assert_eq!(resp.status(), 200);
    let body: Value = resp.json().await.unwrap();
    assert!(
        body["samples"][0]["vertices"][0][0].is_f64(),
        "finite coordinates, no nulls: {}",
        body["samples"][0]["vertices"][0]
    );
    for sd in ["10.5", "-11", "1e308", "NaN", "inf"] {
        let p = problem(
            app.get(&format!("/v1/models/{id}/modes/0?sd={sd}")).await,
            400,
        )
        .await;
        assert!(
            p["code"] == "bad_sd" || p["code"] == "bad_query",
            "{sd}: {p}"
        );
    }
    assert_eq!(
        app.get(&format!("/v1/models/{id}/modes/0?sd=-10"))
            .await
            .status(),
        200
    );

    let (_, scan) = app
        .upload_ok(tube_bytes(Format::Ply, Encoding::Binary), None, "")
        .await;
    let mesh_id = scan["id"].as_str().unwrap();
    for options in [
        json!({"max_iterations": 1000000000}),
        json!({"samples": 1000000000}),
        json!({"refine": {"rounds": 1000000}}),
    ] {
        let p = problem(
            post_json(
                &app,
                &format!("/v1/models/{id}/fit"),
                json!({"mesh_id": mesh_id, "options": options}),
            )
            .await,
            422,
        )
        .await;
        assert_eq!(p["code"], "bad_options", "{options}");
    }
    assert_eq!(count(&app, "/v1/jobs").await, 0);
    assert_settled(&app).await;
}

#[tokio::test]
async fn r12_4_a_train_job_cancelled_while_queued_fails_its_model() {
    let app = TestApp::spawn().await;
    let ids = three_meshes(&app).await;
    let body = json!({"name": "x", "mesh_ids": ids, "correspondence": {"method": "none"}});
    let accepted: Value = post_json(&app, "/v1/models", body.clone())
        .await
        .json()
        .await
        .unwrap();
    let model_id = accepted["model"]["id"].as_str().unwrap();
    let job_id = accepted["job"]["id"].as_str().unwrap();
    let resp = app.post(&format!("/v1/jobs/{job_id}/cancel")).await;
    assert!(resp.status().is_success(), "{}", resp.status());
    assert_eq!(app.job(job_id).await["state"], "cancelled");
    let m: Value = app
        .get(&format!("/v1/models/{model_id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(m["status"], "failed", "{m}");
    assert_eq!(m["error"], "training was cancelled");

    // Deleting a model whose training is still queued ends its job too.
    let accepted: Value = post_json(&app, "/v1/models", body)
        .await
        .json()
        .await
        .unwrap();
    let model_id = accepted["model"]["id"].as_str().unwrap();
    let job_id = accepted["job"]["id"].as_str().unwrap();
    assert_eq!(
        app.delete(&format!("/v1/models/{model_id}")).await.status(),
        204
    );
    assert_eq!(app.job(job_id).await["state"], "cancelled");
    assert_eq!(app.run_pending_jobs().await, 0);
    assert_settled(&app).await;
}

/// A job kind that stands in for `train` and panics on a blocking thread, deterministically.
struct PanickingTrain;

impl Job for PanickingTrain {
    const KIND: &'static str = "train";
    type Payload = Value;
    async fn run(&self, ctx: JobContext, _payload: Value) -> Result<Value, JobError> {
        jobs::blocking(&ctx, "training", || -> Result<Value, JobError> {
            panic!("deterministic bug in training")
        })
        .await
    }
}

#[tokio::test]
async fn r12_5_a_panic_in_a_job_is_one_final_internal_failure_and_ends_its_model() {
    let app = TestApp::spawn().await;
    assert_eq!(app.state().config.job_max_attempts, 3);
    let ids = three_meshes(&app).await;
    let accepted: Value = post_json(
        &app,
        "/v1/models",
        json!({"name": "x", "mesh_ids": ids, "correspondence": {"method": "none"}}),
    )
    .await
    .json()
    .await
    .unwrap();
    let mut state = app.state().clone();
    state.jobs = Arc::new(JobRegistry::standard().with(PanickingTrain));
    let ran = Runner::new(state).run_until_idle().await.unwrap();
    assert_eq!(
        ran, 4,
        "three preprocess jobs, then the training once: not retried"
    );
    let job = app.job(accepted["job"]["id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert_eq!(job["attempts"], 1);
    assert_eq!(job["error"]["code"], "internal");
    assert!(
        job["error"]["message"]
            .as_str()
            .unwrap()
            .contains("deterministic bug in training"),
        "{job}"
    );
    let m: Value = app
        .get(&format!(
            "/v1/models/{}",
            accepted["model"]["id"].as_str().unwrap()
        ))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(m["status"], "failed", "{m}");
    assert!(
        m["error"].as_str().unwrap().contains("deterministic bug"),
        "{m}"
    );
    assert_settled(&app).await;
}

#[tokio::test]
async fn r12_jobs_estimated_beyond_the_memory_budget_are_refused_before_queueing() {
    let app = TestApp::spawn_with(|c| c.job_memory_bytes = 1 << 20).await;
    let ids = three_meshes(&app).await;
    let p = problem(
        app.post(&format!("/v1/meshes/{}/preprocess", ids[0])).await,
        422,
    )
    .await;
    assert_eq!(p["code"], "over_memory_budget");
    assert!(p["detail"].as_str().unwrap().contains("MiB"), "{p}");
    let p = problem(
        post_json(
            &app,
            "/v1/models",
            json!({"name": "x", "mesh_ids": ids, "correspondence": {"method": "none"}}),
        )
        .await,
        422,
    )
    .await;
    assert_eq!(p["code"], "over_memory_budget");
    let model = synth_model(4, [9, 7]);
    let id = import(&app, &model).await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let p = problem(
        post_json(
            &app,
            &format!("/v1/models/{id}/fit"),
            json!({"mesh_id": ids[0]}),
        )
        .await,
        422,
    )
    .await;
    assert_eq!(p["code"], "over_memory_budget");
    // A scan sent as the body is refused before it is stored: no mesh row, no blob.
    let scan = io::write(&crate::helpers::tube(13, 4), Format::Stl, Encoding::Binary);
    let sha = {
        use sha2::Digest;
        let d = sha2::Sha256::digest(&scan);
        d.iter().map(|b| format!("{b:02x}")).collect::<String>()
    };
    let resp = app
        .client
        .post(app.url(&format!("/v1/models/{id}/fit")))
        .header("content-type", "model/stl")
        .body(scan)
        .send()
        .await
        .unwrap();
    let p = problem(resp, 422).await;
    assert_eq!(p["code"], "over_memory_budget");
    assert_eq!(
        count(&app, "/v1/meshes").await,
        3,
        "the scan was not stored"
    );
    let blob = app.state().config.blob_dir().join("meshes").join(&sha);
    assert!(
        !blob.exists(),
        "no blob for the refused scan: {}",
        blob.display()
    );
    assert_eq!(count(&app, "/v1/jobs").await, 0);
    assert_eq!(count(&app, "/v1/models").await, 1, "only the import");

    // The default budget takes the same requests.
    let app = TestApp::spawn().await;
    let ids = three_meshes(&app).await;
    assert_eq!(
        app.post(&format!("/v1/meshes/{}/preprocess", ids[0]))
            .await
            .status(),
        202
    );
}

fn synth_stl(seed: u64) -> Vec<u8> {
    let opts = SynthOptions {
        target_faces: 20_000,
        ..SynthOptions::with_seed(seed)
    };
    io::write(
        &generate(&opts).expect("synth").mesh,
        Format::Stl,
        Encoding::Binary,
    )
}

#[tokio::test]
async fn r12_6_readme_walk_through_preprocess_and_surfaces() {
    let app = TestApp::spawn().await;
    let (_, mesh) = app
        .upload_ok(synth_stl(1), Some("model/stl"), "name=seed1&units=mm")
        .await;
    let mesh_id = mesh["id"].as_str().unwrap();
    let resp = app.post(&format!("/v1/meshes/{mesh_id}/preprocess")).await;
    assert_eq!(resp.status(), 202);
    assert!(
        resp.headers()["location"]
            .to_str()
            .unwrap()
            .starts_with("/v1/jobs/")
    );
    let job: Value = resp.json().await.unwrap();
    assert_eq!(job["kind"], "preprocess");
    assert_eq!(app.run_pending_jobs().await, 1);
    let job = app.job(job["id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let surface_id = job["result"]["surface_id"].as_str().unwrap();

    let s: Value = app
        .get(&format!("/v1/surfaces/{surface_id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(s["mesh_id"], mesh_id);
    assert!(s["fit_rms_mm"].as_f64().unwrap() < 1.0, "{s}");
    assert_eq!(s["flipped_triangles"], 0);
    assert!(!s["stages"].as_array().unwrap().is_empty());
    let list: Value = app
        .get(&format!("/v1/surfaces?mesh_id={mesh_id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(list["items"][0]["id"], surface_id);

    let resp = app
        .get(&format!("/v1/surfaces/{surface_id}/file?format=stl"))
        .await;
    assert_eq!(resp.status(), 200);
    let stl = resp.bytes().await.unwrap();
    let fitted = io::read(&stl, Format::Stl, &Default::default()).expect("a valid STL");
    assert!(fitted.n_faces() > 100);
    let resp = app
        .get(&format!(
            "/v1/surfaces/{surface_id}/file?format=vtk&stage=filled"
        ))
        .await;
    assert_eq!(resp.status(), 200);
    let vtk = resp.bytes().await.unwrap();
    io::read(&vtk, Format::Vtk, &Default::default()).expect("a valid VTK");
    let resp = app
        .get(&format!(
            "/v1/surfaces/{surface_id}/file?format=json&resolution=11"
        ))
        .await;
    let j: Value = resp.json().await.unwrap();
    assert_eq!(j["vertices"].as_array().unwrap().len(), 121);
    for bad in [
        "?stage=nope",
        "?resolution=1000",
        "?resolution=1",
        "?format=step",
    ] {
        problem(
            app.get(&format!("/v1/surfaces/{surface_id}/file{bad}"))
                .await,
            400,
        )
        .await;
    }
    let unknown = uuid::Uuid::new_v4();
    problem(app.get(&format!("/v1/surfaces/{unknown}")).await, 404).await;
    problem(app.get(&format!("/v1/surfaces/{unknown}/file")).await, 404).await;
    problem(app.get("/v1/surfaces?limit=0").await, 400).await;

    // The bad file of the walk-through: a problem naming what is wrong, the server serving.
    let p = problem(
        app.upload(
            b"solid x\nfacet normal 0 0 1\n".to_vec(),
            Some("model/stl"),
            "",
        )
        .await,
        400,
    )
    .await;
    assert_eq!(p["format"], "stl");
    assert_settled(&app).await;
}
