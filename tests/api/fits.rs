//! `POST /v1/models/{id}/fit` and `/v1/fits`: a fit job by mesh id and by raw scan body, the
//! fit's fields, its meshes, and the Abaqus `.inp` shell (node and element counts, four
//! distinct nodes per element, consistent orientation); bad input answers problem+json.

use std::collections::HashMap;

use aorta_ssm::mesh::io::{self, Encoding, Format, ReadLimits};
use aorta_ssm::synth::{SynthOptions, generate};
use serde_json::{Value, json};

use crate::helpers::{TestApp, problem, tube};
use crate::model_fixture::{import, synth_model};

const GRID: [usize; 2] = [17, 15];

/// A raw synthetic scan (holes, noise, stumps) not among the model's shapes, as binary PLY.
fn scan_ply() -> Vec<u8> {
    let a = generate(&SynthOptions {
        target_faces: 12_000,
        ..SynthOptions::with_seed(21)
    })
    .unwrap();
    io::write(&a.mesh, Format::Ply, Encoding::Binary)
}

async fn post_fit_json(app: &TestApp, model_id: &str, body: Value) -> reqwest::Response {
    app.client
        .post(app.url(&format!("/v1/models/{model_id}/fit")))
        .json(&body)
        .send()
        .await
        .expect("POST fit")
}

/// Runs the queued fit job; returns the fit id from its result.
async fn run_fit(app: &TestApp, accepted: reqwest::Response) -> String {
    assert_eq!(accepted.status(), 202);
    let loc = accepted.headers()["location"].to_str().unwrap().to_string();
    let job: Value = accepted.json().await.unwrap();
    assert_eq!(job["kind"], "fit");
    assert_eq!(loc, format!("/v1/jobs/{}", job["id"].as_str().unwrap()));
    assert_eq!(app.run_pending_jobs().await, 1);
    let done = app.job(job["id"].as_str().unwrap()).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    done["result"]["fit_id"].as_str().unwrap().to_string()
}

/// Parses an Abaqus input: node count, S4 elements (1-based), node sets.
fn parse_inp(inp: &str) -> (usize, Vec<[usize; 4]>, HashMap<String, Vec<usize>>) {
    let mut section = String::new();
    let (mut nodes, mut elems, mut sets) = (0, Vec::new(), HashMap::<String, Vec<usize>>::new());
    for line in inp.lines() {
        if line.starts_with("**") {
            continue;
        }
        if let Some(kw) = line.strip_prefix('*') {
            section = kw.to_string();
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if section.starts_with("NODE") && !section.starts_with("NODE ") {
            assert_eq!(f.len(), 4, "node line {line}");
            assert_eq!(f[0].parse::<usize>().unwrap(), nodes + 1);
            assert!(f[1..].iter().all(|x| x.parse::<f64>().unwrap().is_finite()));
            nodes += 1;
        } else if section.starts_with("ELEMENT, TYPE=S4") {
            let v: Vec<usize> = f.iter().map(|x| x.parse().unwrap()).collect();
            assert_eq!(v.len(), 5, "element line {line}");
            elems.push([v[1], v[2], v[3], v[4]]);
        } else if let Some(name) = section.strip_prefix("NSET, NSET=") {
            sets.entry(name.to_string())
                .or_default()
                .extend(f.iter().map(|x| x.parse::<usize>().unwrap()));
        }
    }
    (nodes, elems, sets)
}

#[tokio::test]
async fn a_fit_by_mesh_id_runs_and_its_shell_parses() {
    let app = TestApp::spawn().await;
    let model = synth_model(5, GRID);
    let model_id = import(&app, &model).await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let (_, scan) = app
        .upload_ok(scan_ply(), Some("application/x-ply"), "name=scan")
        .await;
    let mesh_id = scan["id"].as_str().unwrap();
    let fit_id = run_fit(
        &app,
        post_fit_json(
            &app,
            &model_id,
            json!({"mesh_id": mesh_id, "options": {"max_iterations": 15}}),
        )
        .await,
    )
    .await;

    let fit: Value = app
        .get(&format!("/v1/fits/{fit_id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(fit["id"], fit_id.as_str());
    assert_eq!(fit["model_id"], model_id.as_str());
    assert_eq!(fit["mesh_id"], mesh_id);
    assert_eq!(
        fit["coefficients"].as_array().unwrap().len(),
        model.n_modes()
    );
    let rot: Vec<Vec<f64>> = serde_json::from_value(fit["pose"]["rotation"].clone()).unwrap();
    assert_eq!(rot.len(), 3);
    assert!(fit["pose"]["scale"].as_f64().unwrap() > 0.0);
    assert_eq!(fit["pose"]["translation"].as_array().unwrap().len(), 3);
    for f in ["rms_mm", "p95_mm", "max_mm", "seconds"] {
        assert!(fit[f].as_f64().unwrap() >= 0.0, "{f}: {fit}");
    }
    assert!(fit["rms_mm"].as_f64() <= fit["max_mm"].as_f64());
    let w = fit["within_1mm"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&w));
    assert_eq!(fit["rms_mm"], fit["fit_to_scan"]["rms"]);
    assert!(fit["scan_to_fit"]["n_points"].as_u64().unwrap() > 1000);
    assert!(fit["iterations"].as_u64().unwrap() >= 1);
    assert_eq!(fit["options"]["max_iterations"], 15);
    assert_eq!(fit["grid"], json!(GRID));
    // Coverage by part: the shares add up, the parts' vertices are the whole scan's.
    let parts = &fit["coverage"]["parts"];
    let names = ["wall", "branch_stubs", "lids", "beyond_trim"];
    let share: f64 = names
        .iter()
        .map(|n| parts[n]["area_share"].as_f64().unwrap())
        .sum();
    assert!((share - 1.0).abs() < 1e-9, "{parts}");
    let n: u64 = names
        .iter()
        .map(|n| parts[n]["scan_to_fit"]["n_points"].as_u64().unwrap())
        .sum();
    assert_eq!(
        n,
        fit["scan_to_fit"]["n_points"].as_u64().unwrap(),
        "{parts}"
    );
    assert!(fit["end_to_end"].is_boolean());
    assert_eq!(fit["options"]["end_to_end"], "auto");

    // The fitted triangle mesh in every format.
    let np = model.n_landmarks();
    for (format, ct) in [
        ("ply", "application/x-ply"),
        ("stl", "model/stl"),
        ("obj", "model/obj"),
        ("vtk", "application/vnd.vtk"),
    ] {
        let resp = app
            .get(&format!("/v1/fits/{fit_id}/file?format={format}"))
            .await;
        assert_eq!(resp.status(), 200, "{format}");
        assert_eq!(resp.headers()["content-type"].to_str().unwrap(), ct);
        let bytes = resp.bytes().await.unwrap();
        let mesh = io::read(
            &bytes,
            Format::from_name(format).unwrap(),
            &ReadLimits::default(),
        )
        .unwrap();
        assert_eq!(mesh.n_faces(), model.faces.len(), "{format}");
    }
    let json_mesh: Value = app
        .get(&format!("/v1/fits/{fit_id}/file?format=json"))
        .await
        .json()
        .await
        .unwrap();
    // One seam: the closed tube's rows u = 0 and u = 1 are one row of vertices.
    assert_eq!(
        json_mesh["vertices"].as_array().unwrap().len(),
        np - GRID[1]
    );

    // The Abaqus shell: the landmark grid's seam is closed, so nu - 1 columns of nodes.
    let resp = app.get(&format!("/v1/fits/{fit_id}/file?format=inp")).await;
    assert_eq!(resp.status(), 200);
    let resp_thinned = resp.headers()["x-shell-thinned-elements"]
        .to_str()
        .unwrap()
        .to_string();
    let inp = resp.text().await.unwrap();
    let (nodes, elems, sets) = parse_inp(&inp);
    let [nu, nv] = GRID;
    assert_eq!(nodes, (nu - 1) * nv);
    assert_eq!(elems.len(), (nu - 1) * (nv - 1));
    let mut directed: HashMap<(usize, usize), usize> = HashMap::new();
    for e in &elems {
        let mut d = e.to_vec();
        d.sort_unstable();
        d.dedup();
        assert_eq!(d.len(), 4, "element {e:?} repeats a node");
        assert!(e.iter().all(|&v| (1..=nodes).contains(&v)));
        for k in 0..4 {
            *directed.entry((e[k], e[(k + 1) % 4])).or_default() += 1;
        }
    }
    // Consistent orientation: every directed edge once; every interior edge both ways.
    assert!(directed.values().all(|&c| c == 1));
    let interior = directed
        .keys()
        .filter(|(a, b)| directed.contains_key(&(*b, *a)))
        .count();
    assert_eq!(interior, 2 * ((nu - 1) * (nv - 2) + (nu - 1) * (nv - 1)));
    assert_eq!(sets["END_PROXIMAL"].len(), nu - 1);
    assert_eq!(sets["END_DISTAL"].len(), nu - 1);
    assert!(inp.contains("*SURFACE, NAME=INNER, TYPE=ELEMENT\nWALL, SNEG\n"));
    assert!(inp.contains("*SHELL SECTION, ELSET=WALL"));
    assert!(inp.contains("MATERIAL=WALL_MATERIAL\n2\n"));
    assert!(resp_thinned.starts_with(char::is_numeric), "{resp_thinned}");
    // A thickness option, and a bad one.
    let thin = app
        .get(&format!(
            "/v1/fits/{fit_id}/file?format=inp&thickness_mm=1.5&normals=false"
        ))
        .await;
    assert_eq!(thin.status(), 200);
    let thin = thin.text().await.unwrap();
    assert!(thin.contains("MATERIAL=WALL_MATERIAL\n1.5\n") && !thin.contains("*NORMAL"));
    for bad in ["0", "-1", "NaN", "1000", "abc"] {
        problem(
            app.get(&format!(
                "/v1/fits/{fit_id}/file?format=inp&thickness_mm={bad}"
            ))
            .await,
            400,
        )
        .await;
    }
    let vtk = app
        .get(&format!("/v1/fits/{fit_id}/file?format=vtk-shell"))
        .await
        .text()
        .await
        .unwrap();
    assert!(vtk.contains(&format!("CELL_TYPES {}", (nu - 1) * (nv - 1))));

    let list: Value = app
        .get(&format!("/v1/fits?model_id={model_id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(list["items"][0]["id"], fit_id.as_str());
    let none: Value = app
        .get(&format!("/v1/fits?model_id={}", uuid::Uuid::new_v4()))
        .await
        .json()
        .await
        .unwrap();
    assert!(none["items"].as_array().unwrap().is_empty());
    problem(
        app.get(&format!("/v1/fits/{fit_id}/file?format=step"))
            .await,
        400,
    )
    .await;
    assert_eq!(
        app.delete(&format!("/v1/fits/{fit_id}")).await.status(),
        204
    );
    problem(app.get(&format!("/v1/fits/{fit_id}")).await, 404).await;
    problem(app.delete(&format!("/v1/fits/{fit_id}")).await, 404).await;
}

#[tokio::test]
async fn a_scan_sent_as_the_body_is_stored_and_fitted() {
    let app = TestApp::spawn().await;
    let model = synth_model(4, GRID);
    let model_id = import(&app, &model).await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let resp = app
        .client
        .post(app.url(&format!("/v1/models/{model_id}/fit?name=body-scan")))
        .header("content-type", "application/x-ply")
        .body(scan_ply())
        .send()
        .await
        .unwrap();
    let fit_id = run_fit(&app, resp).await;
    let fit: Value = app
        .get(&format!("/v1/fits/{fit_id}"))
        .await
        .json()
        .await
        .unwrap();
    let mesh: Value = app
        .get(&format!("/v1/meshes/{}", fit["mesh_id"].as_str().unwrap()))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(mesh["name"], "body-scan");
    assert_eq!(mesh["format"], "ply");
}

#[tokio::test]
async fn bad_fit_requests_are_problems() {
    let app = TestApp::spawn().await;
    let model = synth_model(3, [9, 7]);
    let model_id = import(&app, &model).await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let unknown = uuid::Uuid::new_v4().to_string();
    let small = io::write(&tube(12, 4), Format::Ply, Encoding::Binary);
    let (_, mesh) = app.upload_ok(small, Some("application/x-ply"), "").await;
    let mesh_id = mesh["id"].as_str().unwrap().to_string();

    problem(
        post_fit_json(&app, &unknown, json!({ "mesh_id": mesh_id })).await,
        404,
    )
    .await;
    let p = problem(
        post_fit_json(&app, &model_id, json!({ "mesh_id": unknown })).await,
        404,
    )
    .await;
    assert!(p["detail"].as_str().unwrap().contains("mesh"));
    problem(
        post_fit_json(&app, &model_id, json!({"mesh_id": "not-a-uuid"})).await,
        404,
    )
    .await;
    let p = problem(
        post_fit_json(
            &app,
            &model_id,
            json!({"mesh_id": mesh_id, "options": {"max_iterations": "many"}}),
        )
        .await,
        400,
    )
    .await;
    assert_eq!(p["code"], "bad_options");
    let p = problem(
        post_fit_json(
            &app,
            &model_id,
            json!({"mesh_id": mesh_id, "options": {"end_to_end": "sometimes"}}),
        )
        .await,
        400,
    )
    .await;
    assert!(p["detail"].as_str().unwrap().contains("end_to_end"), "{p}");
    // Well-formed but out of range: refused before a job is queued.
    let p = problem(
        post_fit_json(
            &app,
            &model_id,
            json!({"mesh_id": mesh_id, "options": {"noise_mm": -1.0}}),
        )
        .await,
        422,
    )
    .await;
    assert_eq!(p["code"], "bad_options");
    assert!(p["detail"].as_str().unwrap().contains("noise_mm"));
    problem(
        post_fit_json(&app, &model_id, json!({"mesh": mesh_id})).await,
        400,
    )
    .await;
    // Bad mesh bytes as a body.
    let resp = app
        .client
        .post(app.url(&format!("/v1/models/{model_id}/fit")))
        .header("content-type", "model/stl")
        .body(b"solid nothing\nfacet normal oops".to_vec())
        .send()
        .await
        .unwrap();
    assert!(resp.status().is_client_error(), "{}", resp.status());
    problem(resp, 400).await;
    let resp = app
        .client
        .post(app.url(&format!("/v1/models/{model_id}/fit")))
        .body(vec![0u8; 64])
        .send()
        .await
        .unwrap();
    assert!(resp.status().is_client_error(), "{}", resp.status());
    // No job was queued by any of these.
    assert_eq!(app.run_pending_jobs().await, 0);
    // Both forms of `end_to_end` are taken: the boolean and the mode names.
    for e in [
        json!(true),
        json!(false),
        json!("auto"),
        json!("on"),
        json!("off"),
    ] {
        let resp = post_fit_json(
            &app,
            &model_id,
            json!({"mesh_id": mesh_id, "options": {"end_to_end": e}}),
        )
        .await;
        assert_eq!(resp.status(), 202, "end_to_end {e}");
    }
    assert_eq!(app.run_pending_jobs().await, 5);

    // A model still training answers 409.
    let mut ids = Vec::new();
    for n in [10, 11, 13] {
        let bytes = io::write(&tube(n, 3), Format::Ply, Encoding::Binary);
        let (_, m) = app.upload_ok(bytes, Some("application/x-ply"), "").await;
        ids.push(m["id"].as_str().unwrap().to_string());
    }
    let training: Value = app
        .client
        .post(app.url("/v1/models"))
        .json(&json!({"name": "later", "mesh_ids": ids}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let tid = training["model"]["id"].as_str().unwrap();
    let p = problem(
        post_fit_json(&app, tid, json!({ "mesh_id": mesh_id })).await,
        409,
    )
    .await;
    assert_eq!(p["code"], "model_not_ready");
    problem(app.get(&format!("/v1/fits/{unknown}")).await, 404).await;
    problem(app.get(&format!("/v1/fits/{unknown}/file")).await, 404).await;
    problem(app.get("/v1/fits?model_id=nope").await, 400).await;
    app.assert_alive().await;
}
