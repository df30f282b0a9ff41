//! Tenant isolation over every operation of the served OpenAPI document, so that a route added
//! later cannot escape it: two tenants each make one of every resource; then for each
//! operation the other tenant's key gets 404 on an id (and sees nothing of the owner's in a
//! list), no key gets 401, a read-only key on a writing operation 403, and the owner success.
//! An operation neither exercised here nor exempted with a reason fails the test.

use std::collections::BTreeSet;

use aorta_ssm::export::native::export_native;
use aorta_ssm::mesh::io::{self, Encoding, Format};
use aorta_ssm::synth::{SynthOptions, generate};
use reqwest::Method;
use serde_json::{Value, json};

use crate::helpers::{TestApp, tube};
use crate::model_fixture::synth_model;
use crate::security_helpers::{get, make_key, request};

/// Operations this walk does not exercise, each with the reason. Empty: every operation is
/// exercised. Add here only what cannot be (and say why).
const EXEMPT: &[(&str, &str, &str)] = &[];

/// Routes outside `/v1/` that are open by design (README: "Keys").
const OPEN: &[&str] = &["/health", "/ready", "/metrics", "/"];

/// Templated routes outside `/v1/` that are open by design, with the path a test requests: the
/// dashboard's embedded files.
const OPEN_TEMPLATES: &[(&str, &str)] = &[("/assets/{name}", "/assets/app.js")];

/// One tenant's keys and resources.
struct Tenant {
    name: &'static str,
    admin: String,
    read: String,
    /// A key for `DELETE /v1/keys/{id}` to revoke.
    spare_key: String,
    /// A small tube, byte-identical in both tenants (shared blob).
    mesh: String,
    mesh_sha: String,
    three: Vec<String>,
    scan: String,
    surface: String,
    model: String,
    fit: String,
    done_job: String,
    queued_job: String,
    model_file: Vec<u8>,
}

impl Tenant {
    fn ids(&self) -> Vec<&str> {
        let mut v = vec![
            self.spare_key.as_str(),
            &self.mesh,
            &self.scan,
            &self.surface,
            &self.model,
            &self.fit,
            &self.done_job,
            &self.queued_job,
        ];
        v.extend(self.three.iter().map(String::as_str));
        v
    }
}

fn tube_obj() -> Vec<u8> {
    io::write(&tube(12, 4), Format::Obj, Encoding::Ascii)
}

async fn json_of(resp: reqwest::Response, what: &str) -> Value {
    let status = resp.status();
    let body: Value = resp.json().await.unwrap_or(Value::Null);
    assert!(status.is_success(), "{what}: {status} {body}");
    body
}

async fn upload(app: &TestApp, key: &str, bytes: Vec<u8>, ct: &str) -> Value {
    let resp = request(app, Method::POST, "/v1/meshes", Some(key))
        .header("content-type", ct)
        .body(bytes)
        .send()
        .await
        .unwrap();
    json_of(resp, "upload").await
}

/// Makes one of every resource for `name`; jobs are queued, to be run by the caller.
async fn setup(
    app: &TestApp,
    name: &'static str,
    scan_ply: &[u8],
    model_file: &[u8],
) -> (Tenant, String, String) {
    let (_, admin) = make_key(app, name, "admin").await;
    let (_, read) = make_key(app, name, "read").await;
    let (spare_key, _) = make_key(app, name, "read").await;
    let mesh = upload(app, &admin, tube_obj(), "model/obj").await;
    let mut three = Vec::new();
    for n in [13, 14, 15] {
        let m = upload(
            app,
            &admin,
            io::write(&tube(n, 4), Format::Obj, Encoding::Ascii),
            "model/obj",
        )
        .await;
        three.push(m["id"].as_str().unwrap().to_string());
    }
    let scan = upload(app, &admin, scan_ply.to_vec(), "application/x-ply").await;
    let scan_id = scan["id"].as_str().unwrap().to_string();
    let resp = request(app, Method::POST, "/v1/models/import", Some(&admin))
        .body(model_file.to_vec())
        .send()
        .await
        .unwrap();
    let model = json_of(resp, "import").await;
    let model_id = model["id"].as_str().unwrap().to_string();
    let resp = request(
        app,
        Method::POST,
        &format!("/v1/meshes/{scan_id}/preprocess"),
        Some(&admin),
    )
    .send()
    .await
    .unwrap();
    let pre = json_of(resp, "preprocess").await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let resp = request(
        app,
        Method::POST,
        &format!("/v1/models/{model_id}/fit"),
        Some(&admin),
    )
    .json(&json!({"mesh_id": scan_id}))
    .send()
    .await
    .unwrap();
    let fit = json_of(resp, "fit").await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let t = Tenant {
        name,
        admin,
        read,
        spare_key,
        mesh: mesh["id"].as_str().unwrap().to_string(),
        mesh_sha: mesh["sha256"].as_str().unwrap().to_string(),
        three,
        scan: scan_id,
        surface: String::new(),
        model: model_id,
        fit: String::new(),
        done_job: String::new(),
        queued_job: String::new(),
        model_file: model_file.to_vec(),
    };
    (t, pre, fit)
}

/// The job's result field once it has run.
async fn result_of(app: &TestApp, key: &str, job: &str, field: &str) -> String {
    let j = json_of(get(app, &format!("/v1/jobs/{job}"), Some(key)).await, "job").await;
    assert_eq!(j["state"], "succeeded", "{j}");
    j["result"][field].as_str().unwrap().to_string()
}

enum Body {
    None,
    Json(Value),
    Bytes(&'static str, Vec<u8>),
}

/// A concrete request for an operation, built from the owner's resources.
struct Call {
    method: Method,
    path: String,
    body: Body,
    /// The operation names one of the owner's resources (in its path or body).
    names_resource: bool,
}

impl Call {
    fn send(&self, app: &TestApp, key: Option<&str>) -> reqwest::RequestBuilder {
        let b = request(app, self.method.clone(), &self.path, key);
        match &self.body {
            Body::None => b,
            Body::Json(v) => b.json(v),
            Body::Bytes(ct, bytes) => b.header("content-type", *ct).body(bytes.clone()),
        }
    }
}

/// The request that exercises `method path` for `t`; `None` when this walk does not know how.
fn call_for(method: &str, path: &str, t: &Tenant) -> Option<Call> {
    let id = if path.starts_with("/v1/meshes/{id}") {
        Some(t.mesh.as_str())
    } else if path.starts_with("/v1/models/{id}") {
        Some(t.model.as_str())
    } else if path.starts_with("/v1/surfaces/{id}") {
        Some(t.surface.as_str())
    } else if path.starts_with("/v1/fits/{id}") {
        Some(t.fit.as_str())
    } else if path == "/v1/jobs/{id}/cancel" {
        Some(t.queued_job.as_str())
    } else if path.starts_with("/v1/jobs/{id}") {
        Some(t.done_job.as_str())
    } else if path.starts_with("/v1/keys/{id}") {
        Some(t.spare_key.as_str())
    } else {
        None
    };
    let mut concrete = path.to_string();
    if let Some(id) = id {
        concrete = concrete.replace("{id}", id);
    }
    concrete = concrete.replace("{k}", "0");
    // The dashboard's charts: any one of them reads the same model.
    concrete = concrete.replace("{chart}", "variance");
    if concrete.contains('{') {
        return None;
    }
    let (body, body_names) = match (method, path) {
        ("GET", _) | ("DELETE", _) => (Body::None, false),
        ("POST", "/v1/meshes") => (Body::Bytes("model/obj", tube_obj()), false),
        (
            "POST",
            "/v1/meshes/{id}/preprocess"
            | "/v1/meshes/{id}/report"
            | "/v1/jobs/{id}/cancel"
            | "/v1/webhooks/secret/rotate",
        ) => (Body::None, false),
        ("POST", "/v1/models") => (
            Body::Json(json!({"name": "walk", "mesh_ids": t.three,
                "correspondence": {"method": "none", "landmarks": 21}})),
            true,
        ),
        ("POST", "/v1/models/{id}/fit") => (Body::Json(json!({"mesh_id": t.scan})), true),
        ("POST", "/v1/models/{id}/samples") => (Body::Json(json!({"count": 1, "seed": 1})), false),
        ("POST", "/v1/models/import") => (
            Body::Bytes("application/octet-stream", t.model_file.clone()),
            false,
        ),
        ("POST", "/v1/keys") => (Body::Json(json!({"scopes": ["read"]})), false),
        _ => return None,
    };
    Some(Call {
        method: Method::from_bytes(method.as_bytes()).ok()?,
        path: concrete,
        body,
        names_resource: id.is_some() || body_names,
    })
}

/// Walks every operation for `owner`, with `intruder` as the other tenant.
async fn walk(
    app: &TestApp,
    ops: &[(String, String)],
    owner: &Tenant,
    intruder: &Tenant,
) -> Vec<String> {
    let mut unhandled = Vec::new();
    let mut exercised = 0;
    let owner_ids = owner.ids();
    for (method, path) in ops {
        let op = format!("{method} {path}");
        if EXEMPT.iter().any(|(m, p, _)| m == method && p == path) {
            continue;
        }
        if !path.starts_with("/v1/") {
            let concrete = OPEN_TEMPLATES
                .iter()
                .find(|(template, _)| *template == path.as_str())
                .map(|(_, concrete)| *concrete)
                .or(OPEN.contains(&path.as_str()).then_some(path.as_str()));
            if let (Some(concrete), "GET") = (concrete, method.as_str()) {
                let resp = get(app, concrete, None).await;
                assert!(
                    resp.status().is_success(),
                    "{op} is open: {}",
                    resp.status()
                );
            } else {
                unhandled.push(format!("{op} (outside /v1 but not in OPEN)"));
            }
            continue;
        }
        let Some(call) = call_for(method, path, owner) else {
            unhandled.push(op);
            continue;
        };
        exercised += 1;
        // No key.
        let resp = call.send(app, None).send().await.unwrap();
        assert_eq!(resp.status(), 401, "{op} without a key");
        assert!(resp.headers().contains_key("www-authenticate"), "{op}");
        // A read-only key on anything beyond reading.
        let admin_route = ["/v1/keys", "/v1/audit", "/v1/webhooks"]
            .iter()
            .any(|a| path.starts_with(a));
        if method != "GET" || admin_route {
            let resp = call.send(app, Some(&owner.read)).send().await.unwrap();
            assert_eq!(resp.status(), 403, "{op} with a read-only key");
        }
        // The other tenant's (admin) key: the owner's resource does not exist for it.
        let resp = call.send(app, Some(&intruder.admin)).send().await.unwrap();
        let status = resp.status();
        if call.names_resource {
            let body = resp.text().await.unwrap_or_default();
            assert_eq!(status, 404, "{op} by another tenant: {body}");
        } else {
            let body = if path.ends_with("/events") {
                String::new()
            } else {
                resp.text().await.unwrap_or_default()
            };
            assert!(
                status.is_success(),
                "{op} by another tenant on its own: {status} {body}"
            );
            if path == "/v1/audit" {
                // Its log may hold ids it sent itself (its own 404s); every entry is its own.
                let v: Value = serde_json::from_str(&body).unwrap();
                for e in v["items"].as_array().unwrap() {
                    assert_eq!(e["tenant"], intruder.name, "{op}: {e}");
                }
                continue_owner(app, &call, owner, &op).await;
                continue;
            }
            for id in &owner_ids {
                assert!(
                    !body.contains(id),
                    "{op} shows {} another tenant's id {id}",
                    intruder.name
                );
            }
        }
        continue_owner(app, &call, owner, &op).await;
    }
    let v1 = ops.iter().filter(|(_, p)| p.starts_with("/v1/")).count();
    assert_eq!(exercised + unhandled.len() + EXEMPT.len(), v1);
    assert!(exercised >= 30, "only {exercised} operations exercised");
    unhandled
}

/// The owner's own request succeeds.
async fn continue_owner(app: &TestApp, call: &Call, owner: &Tenant, op: &str) {
    let resp = call.send(app, Some(&owner.admin)).send().await.unwrap();
    let status = resp.status();
    let body = if op.ends_with("/events") {
        String::new()
    } else {
        resp.text().await.unwrap_or_default()
    };
    assert!(
        status.is_success(),
        "{op} by its owner {}: {status} {body}",
        owner.name
    );
}

#[tokio::test]
async fn every_operation_keeps_tenants_apart() {
    let app = TestApp::spawn().await;
    let scan = generate(&SynthOptions {
        target_faces: 12_000,
        ..SynthOptions::with_seed(21)
    })
    .unwrap();
    let scan_ply = io::write(&scan.mesh, Format::Ply, Encoding::Binary);
    let model_file = export_native(&synth_model(4, [17, 15]), &json!({"note": "isolation"}));
    let (mut a, a_pre, a_fit) = setup(&app, "alpha", &scan_ply, &model_file).await;
    let (mut b, b_pre, b_fit) = setup(&app, "beta", &scan_ply, &model_file).await;
    assert_eq!(a.mesh_sha, b.mesh_sha, "identical uploads");
    assert_ne!(a.mesh, b.mesh, "but one mesh per tenant");
    assert_eq!(app.run_pending_jobs().await, 4);
    for (t, pre, fit) in [(&mut a, a_pre, a_fit), (&mut b, b_pre, b_fit)] {
        t.surface = result_of(&app, &t.admin, &pre, "surface_id").await;
        t.fit = result_of(&app, &t.admin, &fit, "fit_id").await;
        t.done_job = fit;
        let resp = request(
            &app,
            Method::POST,
            &format!("/v1/meshes/{}/report", t.mesh),
            Some(&t.admin),
        )
        .send()
        .await
        .unwrap();
        t.queued_job = json_of(resp, "report").await["id"]
            .as_str()
            .unwrap()
            .to_string();
    }

    let doc: Value = app.get("/openapi.json").await.json().await.unwrap();
    let mut ops: Vec<(String, String)> = Vec::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in item
            .as_object()
            .unwrap()
            .keys()
            .filter(|m| aorta_ssm::service::api::middleware::is_method(m))
        {
            ops.push((method.to_ascii_uppercase(), path.clone()));
        }
    }
    // Destructive operations last, so every other one still finds its resource.
    ops.sort_by_key(|(m, p)| (m == "DELETE", p.clone(), m.clone()));
    let exempt: BTreeSet<_> = EXEMPT.iter().map(|(m, p, _)| format!("{m} {p}")).collect();
    let known: BTreeSet<_> = ops.iter().map(|(m, p)| format!("{m} {p}")).collect();
    assert!(
        exempt.is_subset(&known),
        "EXEMPT names operations that no longer exist"
    );

    let mut unhandled = walk(&app, &ops, &a, &b).await;
    // Deleting alpha's mesh left beta's identical one (and the shared blob) intact.
    let resp = get(&app, &format!("/v1/meshes/{}/file", b.mesh), Some(&b.admin)).await;
    assert_eq!(resp.status(), 200);
    assert_eq!(resp.bytes().await.unwrap().len(), tube_obj().len());
    assert!(app.state().blobs.has_mesh(&b.mesh_sha).await.unwrap());
    unhandled.extend(walk(&app, &ops, &b, &a).await);
    assert!(
        unhandled.is_empty(),
        "operations neither exercised nor exempted (teach `call_for` about them, or add them \
         to EXEMPT with a reason): {unhandled:#?}"
    );
    // Alpha uploaded the tube again during the second walk (as the other tenant); once that
    // copy is deleted too, no mesh refers to the bytes and the shared blob is gone.
    let list = json_of(
        get(&app, "/v1/meshes?limit=200", Some(&a.admin)).await,
        "list",
    )
    .await;
    for m in list["items"].as_array().unwrap() {
        if m["sha256"] == b.mesh_sha.as_str() {
            let path = format!("/v1/meshes/{}", m["id"].as_str().unwrap());
            let resp = request(&app, Method::DELETE, &path, Some(&a.admin))
                .send()
                .await
                .unwrap();
            assert_eq!(resp.status(), 204);
        }
    }
    assert!(!app.state().blobs.has_mesh(&b.mesh_sha).await.unwrap());
}
