//! API keys and scopes on the HTTP API: keys are enforced once one exists, a revoked key is
//! refused on the next request, scopes give 403, the secret is never stored in clear; the
//! audit log lists exactly the writing requests; per-tenant limits answer 429.

use aorta_ssm::mesh::io::{Encoding, Format};
use reqwest::Method;
use serde_json::{Value, json};

use crate::helpers::{TestApp, problem, tube_bytes};
use crate::security_helpers::{contains, files_under, get, make_key, request};

#[tokio::test]
async fn keys_are_enforced_once_one_exists_and_revocation_is_immediate() {
    let app = TestApp::spawn().await;
    // No key yet, on loopback: the keyless mode serves the default tenant.
    assert_eq!(get(&app, "/v1/meshes", None).await.status(), 200);

    let (admin_id, admin) = make_key(&app, "alpha", "admin").await;
    let resp = get(&app, "/v1/meshes", None).await;
    assert_eq!(
        resp.headers()["www-authenticate"].to_str().unwrap(),
        "Bearer realm=\"aorta-ssm\""
    );
    let p = problem(resp, 401).await;
    assert_eq!(p["code"], "unauthorized");
    // Unknown, malformed and wrong-scheme credentials are all 401.
    for auth in [
        "Bearer assk_0000000000000000000000000000000000000000000000000000000000000000",
        "Bearer nonsense",
        "Basic YWxhZGRpbjpvcGVuc2VzYW1l",
    ] {
        let resp = app
            .client
            .get(app.url("/v1/meshes"))
            .header("authorization", auth)
            .send()
            .await
            .unwrap();
        problem(resp, 401).await;
    }
    // Open routes stay open.
    for open in ["/health", "/ready", "/metrics", "/openapi.json"] {
        assert_eq!(get(&app, open, None).await.status(), 200, "{open}");
    }

    // Create a key over HTTP, use it, list it (never the key), revoke it.
    let resp = request(&app, Method::POST, "/v1/keys", Some(&admin))
        .json(&json!({"scopes": ["write"]}))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 201);
    let created: Value = resp.json().await.unwrap();
    let key = created["key"].as_str().unwrap().to_string();
    let key_id = created["id"].as_str().unwrap().to_string();
    assert_eq!(created["scopes"], json!(["read", "write"]));
    assert_eq!(created["tenant"], "alpha");
    assert_eq!(get(&app, "/v1/meshes", Some(&key)).await.status(), 200);
    let list: Value = get(&app, "/v1/keys", Some(&admin))
        .await
        .json()
        .await
        .unwrap();
    let text = list.to_string();
    assert!(
        !text.contains(&key) && !text.contains(&admin),
        "a list shows a key"
    );
    let ids: Vec<&str> = list["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k["id"].as_str().unwrap())
        .collect();
    assert!(ids.contains(&key_id.as_str()) && ids.contains(&admin_id.as_str()));
    let listed = list["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|k| k["id"] == key_id.as_str())
        .unwrap();
    assert!(
        listed["last_used_at"].is_string(),
        "use is recorded: {listed}"
    );

    // A write key may not manage keys.
    let resp = request(&app, Method::POST, "/v1/keys", Some(&key))
        .json(&json!({"scopes": ["admin"]}))
        .send()
        .await
        .unwrap();
    problem(resp, 403).await;

    let resp = request(
        &app,
        Method::DELETE,
        &format!("/v1/keys/{key_id}"),
        Some(&admin),
    )
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 204);
    problem(get(&app, "/v1/meshes", Some(&key)).await, 401).await;
    // The admin key still works; revoking the last key does not open the API.
    assert_eq!(get(&app, "/v1/meshes", Some(&admin)).await.status(), 200);
    let resp = request(
        &app,
        Method::DELETE,
        &format!("/v1/keys/{admin_id}"),
        Some(&admin),
    )
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 204);
    problem(get(&app, "/v1/meshes", Some(&admin)).await, 401).await;
    problem(get(&app, "/v1/meshes", None).await, 401).await;

    // Neither key is stored anywhere in clear (database, WAL, blobs).
    let dir = app.data_dir.clone();
    app.stop().await;
    for (path, bytes) in files_under(&dir) {
        for k in [&key, &admin] {
            assert!(
                !contains(&bytes, k.as_bytes()),
                "{} holds a key",
                path.display()
            );
            assert!(
                !contains(&bytes, k["assk_".len()..].as_bytes()),
                "{} holds a key's secret part",
                path.display()
            );
        }
    }
}

#[tokio::test]
async fn require_auth_refuses_keyless_requests_before_any_key_exists() {
    let app = TestApp::spawn_with(|c| c.require_auth = true).await;
    problem(get(&app, "/v1/meshes", None).await, 401).await;
    assert_eq!(get(&app, "/health", None).await.status(), 200);
}

#[tokio::test]
async fn scopes_decide_what_a_key_may_do() {
    let app = TestApp::spawn().await;
    let (_, read) = make_key(&app, "alpha", "read").await;
    let (_, write) = make_key(&app, "alpha", "write").await;
    let upload = |key: String| {
        let app = &app;
        async move {
            request(app, Method::POST, "/v1/meshes", Some(&key))
                .header("content-type", "model/obj")
                .body(tube_bytes(Format::Obj, Encoding::Ascii))
                .send()
                .await
                .unwrap()
        }
    };
    let p = problem(upload(read.clone()).await, 403).await;
    assert_eq!(p["code"], "forbidden");
    assert!(p["detail"].as_str().unwrap().contains("write"), "{p}");
    let resp = upload(write.clone()).await;
    assert_eq!(resp.status(), 201);
    let mesh: Value = resp.json().await.unwrap();
    let id = mesh["id"].as_str().unwrap();
    assert_eq!(
        get(&app, &format!("/v1/meshes/{id}"), Some(&read))
            .await
            .status(),
        200
    );
    let resp = request(
        &app,
        Method::DELETE,
        &format!("/v1/meshes/{id}"),
        Some(&read),
    )
    .send()
    .await
    .unwrap();
    problem(resp, 403).await;
    problem(get(&app, "/v1/audit", Some(&write)).await, 403).await;
    problem(get(&app, "/v1/keys", Some(&write)).await, 403).await;
}

#[tokio::test]
async fn audit_lists_exactly_the_writing_requests_without_client_names() {
    let app = TestApp::spawn().await;
    let (admin_id, admin) = make_key(&app, "alpha", "admin").await;
    let (read_id, read) = make_key(&app, "alpha", "read").await;
    let (_, other) = make_key(&app, "beta", "admin").await;
    let secret_name = "Patient-Jane-Doe-1957";

    // The script: (method, path, key, body, expected status), reads mixed in.
    let resp = request(
        &app,
        Method::POST,
        &format!("/v1/meshes?name={secret_name}"),
        Some(&admin),
    )
    .header("content-type", "model/obj")
    .body(tube_bytes(Format::Obj, Encoding::Ascii))
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 201);
    let request_id = resp.headers()["x-request-id"].to_str().unwrap().to_string();
    let mesh: Value = resp.json().await.unwrap();
    let mesh_id = mesh["id"].as_str().unwrap().to_string();
    assert_eq!(
        get(&app, &format!("/v1/meshes/{mesh_id}"), Some(&admin))
            .await
            .status(),
        200
    );
    let resp = request(
        &app,
        Method::POST,
        &format!("/v1/meshes/{mesh_id}/report"),
        Some(&admin),
    )
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 202);
    let job: Value = resp.json().await.unwrap();
    let job_id = job["id"].as_str().unwrap().to_string();
    let resp = request(
        &app,
        Method::POST,
        &format!("/v1/jobs/{job_id}/cancel"),
        Some(&admin),
    )
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 200);
    let resp = request(
        &app,
        Method::DELETE,
        &format!("/v1/meshes/{mesh_id}"),
        Some(&read),
    )
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 403);
    let missing = uuid::Uuid::new_v4().to_string();
    let resp = request(
        &app,
        Method::DELETE,
        &format!("/v1/fits/{missing}"),
        Some(&admin),
    )
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 404);
    // A client-given, non-UUID path segment is never recorded.
    let resp = request(
        &app,
        Method::DELETE,
        &format!("/v1/fits/{secret_name}"),
        Some(&admin),
    )
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 404);
    // Unauthenticated and other tenants' writes are not this tenant's entries.
    assert_eq!(
        request(&app, Method::DELETE, &format!("/v1/meshes/{mesh_id}"), None)
            .send()
            .await
            .unwrap()
            .status(),
        401
    );
    let resp = request(
        &app,
        Method::DELETE,
        &format!("/v1/meshes/{mesh_id}"),
        Some(&other),
    )
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 404);
    let resp = request(
        &app,
        Method::DELETE,
        &format!("/v1/meshes/{mesh_id}"),
        Some(&admin),
    )
    .send()
    .await
    .unwrap();
    assert_eq!(resp.status(), 204);
    assert_eq!(get(&app, "/v1/meshes", Some(&read)).await.status(), 200);

    let expected: Vec<(&str, &str, u16, &str, Option<&str>)> = vec![
        (
            "POST",
            "/v1/meshes",
            201,
            admin_id.as_str(),
            Some(mesh_id.as_str()),
        ),
        (
            "POST",
            "/v1/meshes/{id}/report",
            202,
            admin_id.as_str(),
            Some(mesh_id.as_str()),
        ),
        (
            "POST",
            "/v1/jobs/{id}/cancel",
            200,
            admin_id.as_str(),
            Some(job_id.as_str()),
        ),
        (
            "DELETE",
            "/v1/meshes/{id}",
            403,
            read_id.as_str(),
            Some(mesh_id.as_str()),
        ),
        (
            "DELETE",
            "/v1/fits/{id}",
            404,
            admin_id.as_str(),
            Some(missing.as_str()),
        ),
        ("DELETE", "/v1/fits/{id}", 404, admin_id.as_str(), None),
        (
            "DELETE",
            "/v1/meshes/{id}",
            204,
            admin_id.as_str(),
            Some(mesh_id.as_str()),
        ),
    ];
    let resp = get(&app, "/v1/audit?limit=200", Some(&admin)).await;
    assert_eq!(resp.status(), 200);
    let audit: Value = resp.json().await.unwrap();
    assert!(
        !audit.to_string().contains(secret_name),
        "a client-given name in the audit log"
    );
    let mut items: Vec<Value> = audit["items"].as_array().unwrap().clone();
    items.reverse(); // oldest first
    let got: Vec<(String, String, u16, String, Option<String>)> = items
        .iter()
        .map(|e| {
            assert_eq!(e["tenant"], "alpha");
            assert!(e["request_id"].is_string() && e["time"].is_string());
            (
                e["method"].as_str().unwrap().to_string(),
                e["route"].as_str().unwrap().to_string(),
                e["status"].as_u64().unwrap() as u16,
                e["key_id"].as_str().unwrap().to_string(),
                e["resource_id"].as_str().map(str::to_string),
            )
        })
        .collect();
    let want: Vec<(String, String, u16, String, Option<String>)> = expected
        .iter()
        .map(|(m, r, s, k, id)| {
            (
                m.to_string(),
                r.to_string(),
                *s,
                k.to_string(),
                id.map(str::to_string),
            )
        })
        .collect();
    assert_eq!(got, want);
    assert_eq!(items[0]["request_id"], request_id.as_str());

    // Filters: by resource, by time, paged.
    let by_job: Value = get(
        &app,
        &format!("/v1/audit?resource_id={job_id}"),
        Some(&admin),
    )
    .await
    .json()
    .await
    .unwrap();
    assert_eq!(by_job["items"].as_array().unwrap().len(), 1);
    let future = (chrono::Utc::now() + chrono::Duration::hours(1)).to_rfc3339();
    let none: Value = get(
        &app,
        &format!("/v1/audit?since={}", urlencode(&future)),
        Some(&admin),
    )
    .await
    .json()
    .await
    .unwrap();
    assert_eq!(none["items"].as_array().unwrap().len(), 0);
    let page: Value = get(&app, "/v1/audit?limit=3", Some(&admin))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(page["items"].as_array().unwrap().len(), 3);
    let cursor = page["next_cursor"].as_str().unwrap();
    let rest: Value = get(
        &app,
        &format!("/v1/audit?limit=200&cursor={cursor}"),
        Some(&admin),
    )
    .await
    .json()
    .await
    .unwrap();
    assert_eq!(rest["items"].as_array().unwrap().len(), expected.len() - 3);
    problem(
        get(&app, "/v1/audit?since=yesterday", Some(&admin)).await,
        400,
    )
    .await;
    // The other tenant's log holds only its own request.
    let theirs: Value = get(&app, "/v1/audit", Some(&other))
        .await
        .json()
        .await
        .unwrap();
    let theirs = theirs["items"].as_array().unwrap();
    assert_eq!(theirs.len(), 1);
    assert_eq!(theirs[0]["tenant"], "beta");

    // Append-only, by the database itself.
    let db = &app.state().db.pool;
    assert!(
        sqlx::query("UPDATE audit_log SET status = 200")
            .execute(db)
            .await
            .is_err()
    );
    assert!(
        sqlx::query("DELETE FROM audit_log")
            .execute(db)
            .await
            .is_err()
    );
}

fn urlencode(s: &str) -> String {
    url::form_urlencoded::byte_serialize(s.as_bytes()).collect()
}

#[tokio::test]
async fn tenant_limits_answer_429_with_retry_after() {
    let obj = tube_bytes(Format::Obj, Encoding::Ascii);
    let limit = (obj.len() + obj.len() / 2) as u64;
    let app = TestApp::spawn_with(|c| {
        c.max_tenant_jobs = 1;
        c.max_tenant_bytes = limit;
    })
    .await;
    let (_, a) = make_key(&app, "alpha", "write").await;
    let (_, b) = make_key(&app, "beta", "write").await;
    let up = |key: String, bytes: Vec<u8>| {
        let app = &app;
        async move {
            request(app, Method::POST, "/v1/meshes", Some(&key))
                .header("content-type", "model/obj")
                .body(bytes)
                .send()
                .await
                .unwrap()
        }
    };
    let resp = up(a.clone(), obj.clone()).await;
    assert_eq!(resp.status(), 201);
    let mesh: Value = resp.json().await.unwrap();
    let id = mesh["id"].as_str().unwrap().to_string();
    // A second, different file would pass alpha's byte limit; beta has its own.
    let other = tube_bytes(Format::Obj, Encoding::Ascii)
        .into_iter()
        .chain(b"# 2\n".iter().copied())
        .collect::<Vec<u8>>();
    let resp = up(a.clone(), other.clone()).await;
    assert!(
        resp.headers()["retry-after"]
            .to_str()
            .unwrap()
            .parse::<u64>()
            .unwrap()
            > 0
    );
    let p = problem(resp, 429).await;
    assert_eq!(p["code"], "storage_quota");
    assert_eq!(up(b.clone(), other).await.status(), 201);

    let report = |key: String| {
        let app = &app;
        let id = id.clone();
        async move {
            request(
                app,
                Method::POST,
                &format!("/v1/meshes/{id}/report"),
                Some(&key),
            )
            .send()
            .await
            .unwrap()
        }
    };
    assert_eq!(report(a.clone()).await.status(), 202);
    let resp = report(a.clone()).await;
    assert!(resp.headers().contains_key("retry-after"));
    let p = problem(resp, 429).await;
    assert_eq!(p["code"], "too_many_jobs");
    // Once the job has ended the tenant may queue again.
    app.run_pending_jobs().await;
    assert_eq!(report(a).await.status(), 202);
}

#[tokio::test]
async fn the_document_declares_the_bearer_scheme_and_auth_answers() {
    let app = TestApp::spawn().await;
    let doc: Value = app.get("/openapi.json").await.json().await.unwrap();
    assert_eq!(
        doc["components"]["securitySchemes"]["bearer"]["scheme"],
        "bearer"
    );
    let paths = doc["paths"].as_object().unwrap();
    let mut v1_ops = 0;
    for (path, item) in paths {
        for (method, op) in item.as_object().unwrap() {
            if !path.starts_with("/v1/") {
                assert!(op.get("security").is_none(), "{method} {path} is open");
                continue;
            }
            v1_ops += 1;
            assert_eq!(op["security"], json!([{"bearer": []}]), "{method} {path}");
            for status in ["401", "403"] {
                assert!(
                    op["responses"].get(status).is_some(),
                    "{method} {path} lacks {status}"
                );
            }
            if op["responses"].get("202").is_some() {
                assert!(
                    op["responses"].get("429").is_some(),
                    "{method} {path} lacks 429"
                );
                let names: Vec<&str> = op["parameters"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|p| p["name"].as_str().unwrap())
                    .collect();
                assert!(names.contains(&"callback_url"), "{method} {path}");
            }
        }
    }
    assert!(v1_ops > 20, "{v1_ops}");
}
