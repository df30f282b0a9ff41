//! Upload (raw, multipart, `?format=`, detection), dedupe, list and pagination, show, delete,
//! and download in every format.

use aorta_ssm::mesh::io::{self, Encoding, Format, ReadLimits};
use reqwest::multipart::{Form, Part};
use serde_json::Value;

use crate::helpers::{TestApp, problem, tube, tube_bytes};

const MESH_FIELDS: [&str; 17] = [
    "id",
    "name",
    "format",
    "sha256",
    "bytes",
    "units",
    "vertices",
    "faces",
    "components",
    "boundary_loops",
    "non_manifold_edges",
    "non_manifold_vertices",
    "degenerate_faces",
    "duplicate_vertices",
    "bbox",
    "area",
    "created_at",
];

fn check_tube_report(m: &Value) {
    for f in MESH_FIELDS {
        assert!(m.get(f).is_some(), "mesh lacks `{f}`: {m}");
    }
    assert_eq!(m["vertices"], 12 * 5);
    assert_eq!(m["faces"], 12 * 4 * 2);
    assert_eq!(m["components"], 1);
    assert_eq!(m["boundary_loops"].as_array().unwrap().len(), 2);
    assert_eq!(m["boundary_loops"][0]["vertices"], 12);
    assert_eq!(m["non_manifold_edges"], 0);
    let zmax = m["bbox"]["max"][2].as_f64().unwrap();
    assert!((zmax - 40.0).abs() < 1e-9, "bbox {}", m["bbox"]);
}

#[tokio::test]
async fn upload_raw_with_each_content_type() {
    let app = TestApp::spawn().await;
    for (format, ct) in [
        (Format::Obj, "model/obj"),
        (Format::Stl, "model/stl"),
        (Format::Ply, "application/x-ply"),
        (Format::Vtk, "application/vnd.vtk"),
    ] {
        let bytes = tube_bytes(format, Encoding::Binary);
        let len = bytes.len();
        let resp = app.upload(bytes, Some(ct), "name=tube").await;
        assert_eq!(resp.status(), 201, "{ct}");
        let location = resp.headers()["location"].to_str().unwrap().to_string();
        let m: Value = resp.json().await.unwrap();
        assert_eq!(
            location,
            format!("/v1/meshes/{}", m["id"].as_str().unwrap())
        );
        assert_eq!(m["format"], format.name());
        assert_eq!(m["bytes"], len);
        assert_eq!(m["name"], "tube");
        assert_eq!(m["units"], "mm");
        assert_eq!(m["sha256"].as_str().unwrap().len(), 64);
        check_tube_report(&m);
    }
}

#[tokio::test]
async fn upload_with_format_query_and_detection() {
    let app = TestApp::spawn().await;
    // ?format= wins over a useless Content-Type.
    let (status, m) = app
        .upload_ok(
            tube_bytes(Format::Ply, Encoding::Ascii),
            Some("application/octet-stream"),
            "format=ply",
        )
        .await;
    assert_eq!(status, 201);
    assert_eq!(m["format"], "ply");
    // No hint at all: recognised from the bytes.
    for format in Format::ALL {
        let (_, m) = app
            .upload_ok(tube_bytes(format, Encoding::Ascii), None, "units=mm&name=x")
            .await;
        assert_eq!(m["format"], format.name(), "detected");
        check_tube_report(&m);
    }
}

#[tokio::test]
async fn upload_multipart_field_file() {
    let app = TestApp::spawn().await;
    let part = Part::bytes(tube_bytes(Format::Stl, Encoding::Binary))
        .file_name("aorta.stl")
        .mime_str("model/stl")
        .unwrap();
    let form = Form::new().text("note", "ignored").part("file", part);
    let resp = app
        .client
        .post(app.url("/v1/meshes?name=multi"))
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 201);
    let m: Value = resp.json().await.unwrap();
    assert_eq!(m["format"], "stl");
    assert_eq!(m["name"], "multi");
    check_tube_report(&m);

    let form = Form::new().text("other", "no file here");
    let resp = app
        .client
        .post(app.url("/v1/meshes"))
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(problem(resp, 400).await["code"], "missing_file");
}

#[tokio::test]
async fn same_bytes_again_give_200_and_the_same_mesh() {
    let app = TestApp::spawn().await;
    let bytes = tube_bytes(Format::Obj, Encoding::Ascii);
    let (s1, m1) = app.upload_ok(bytes.clone(), Some("model/obj"), "").await;
    let (s2, m2) = app.upload_ok(bytes.clone(), Some("model/obj"), "").await;
    assert_eq!((s1.as_u16(), s2.as_u16()), (201, 200));
    assert_eq!(m1["id"], m2["id"]);
    // Other units are another mesh (its report is scaled).
    let (s3, m3) = app.upload_ok(bytes, Some("model/obj"), "units=cm").await;
    assert_eq!(s3, 201);
    assert_ne!(m3["id"], m1["id"]);
    let zmax = m3["bbox"]["max"][2].as_f64().unwrap();
    assert!((zmax - 400.0).abs() < 1e-9, "cm converted to mm");
    let ratio = m3["area"].as_f64().unwrap() / m1["area"].as_f64().unwrap();
    assert!((ratio - 100.0).abs() < 1e-9);
    let list: Value = app.get("/v1/meshes").await.json().await.unwrap();
    assert_eq!(list["items"].as_array().unwrap().len(), 2);
}

#[tokio::test]
async fn bad_units_and_format_are_400() {
    let app = TestApp::spawn().await;
    let bytes = tube_bytes(Format::Obj, Encoding::Ascii);
    let p = problem(app.upload(bytes.clone(), None, "units=inch").await, 400).await;
    assert_eq!(p["code"], "bad_units");
    let p = problem(app.upload(bytes, None, "format=dxf").await, 400).await;
    assert_eq!(p["code"], "bad_format");
}

#[tokio::test]
async fn list_paginates_newest_first() {
    let app = TestApp::spawn().await;
    let mut ids = Vec::new();
    for k in 0..5 {
        // Different bytes each time: a translated tube.
        let m = tube(8 + k, 3);
        let (_, body) = app
            .upload_ok(io::write(&m, Format::Obj, Encoding::Ascii), None, "")
            .await;
        ids.push(body["id"].as_str().unwrap().to_string());
        // Creation times have millisecond resolution; ties are ordered by id, not by arrival.
        tokio::time::sleep(std::time::Duration::from_millis(3)).await;
    }
    let mut seen = Vec::new();
    let mut cursor: Option<String> = None;
    let mut pages = 0;
    loop {
        let path = match &cursor {
            Some(c) => format!("/v1/meshes?limit=2&cursor={c}"),
            None => "/v1/meshes?limit=2".to_string(),
        };
        let page: Value = app.get(&path).await.json().await.unwrap();
        pages += 1;
        let items = page["items"].as_array().unwrap();
        assert!(items.len() <= 2);
        seen.extend(items.iter().map(|m| m["id"].as_str().unwrap().to_string()));
        match page["next_cursor"].as_str() {
            Some(c) => cursor = Some(c.to_string()),
            None => break,
        }
    }
    assert_eq!(pages, 3);
    ids.reverse();
    assert_eq!(seen, ids, "every mesh once, newest first");
    let p = problem(app.get("/v1/meshes?limit=0").await, 400).await;
    assert_eq!(p["code"], "bad_limit");
    let p = problem(app.get("/v1/meshes?cursor=bogus").await, 400).await;
    assert_eq!(p["code"], "bad_cursor");
}

#[tokio::test]
async fn get_and_delete_and_404() {
    let app = TestApp::spawn().await;
    let (_, m) = app
        .upload_ok(
            tube_bytes(Format::Stl, Encoding::Ascii),
            Some("model/stl"),
            "",
        )
        .await;
    let id = m["id"].as_str().unwrap();
    let got: Value = app
        .get(&format!("/v1/meshes/{id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(got, m);
    assert_eq!(app.delete(&format!("/v1/meshes/{id}")).await.status(), 204);
    let p = problem(app.get(&format!("/v1/meshes/{id}")).await, 404).await;
    assert_eq!(p["code"], "not_found");
    problem(app.delete(&format!("/v1/meshes/{id}")).await, 404).await;
    problem(app.get("/v1/meshes/not-a-uuid").await, 404).await;
    problem(app.get(&format!("/v1/meshes/{id}/file")).await, 404).await;
    // The blob went with the last mesh that used it.
    let sha = m["sha256"].as_str().unwrap();
    assert!(!app.state().blobs.has_mesh(sha).await.unwrap());
}

#[tokio::test]
async fn download_converts_to_every_format_and_json() {
    let app = TestApp::spawn().await;
    let (_, m) = app
        .upload_ok(
            tube_bytes(Format::Obj, Encoding::Ascii),
            Some("model/obj"),
            "units=cm",
        )
        .await;
    let id = m["id"].as_str().unwrap();
    let original = tube(12, 4);
    for format in Format::ALL {
        for encoding in ["ascii", "binary"] {
            let resp = app
                .get(&format!(
                    "/v1/meshes/{id}/file?format={}&encoding={encoding}",
                    format.name()
                ))
                .await;
            assert_eq!(resp.status(), 200);
            assert_eq!(resp.headers()["content-type"], format.content_type());
            let bytes = resp.bytes().await.unwrap();
            let back = io::read(&bytes, format, &ReadLimits::default()).expect("re-reads");
            assert_eq!(back.n_faces(), original.n_faces(), "{format:?} {encoding}");
            assert_eq!(
                back.n_vertices(),
                original.n_vertices(),
                "{format:?} {encoding}"
            );
            // Stored in cm, served in mm.
            let zmax = back
                .vertices()
                .iter()
                .map(|p| p[2])
                .fold(f64::MIN, f64::max);
            assert!((zmax - 400.0).abs() < 1e-3, "{format:?} {encoding}: {zmax}");
        }
    }
    let resp = app.get(&format!("/v1/meshes/{id}/file?format=json")).await;
    assert_eq!(resp.status(), 200);
    assert_eq!(resp.headers()["content-type"], "application/json");
    let j: Value = resp.json().await.unwrap();
    assert_eq!(j["faces"].as_array().unwrap().len(), original.n_faces());
    assert_eq!(
        j["vertices"].as_array().unwrap().len(),
        original.n_vertices()
    );
    assert_eq!(j["faces"][0].as_array().unwrap().len(), 3);
    assert_eq!(j["vertices"][0][0].as_f64(), Some(100.0));
    // Default: the uploaded format.
    let resp = app.get(&format!("/v1/meshes/{id}/file")).await;
    assert_eq!(resp.headers()["content-type"], "model/obj");
    let p = problem(
        app.get(&format!("/v1/meshes/{id}/file?format=dwg")).await,
        400,
    )
    .await;
    assert_eq!(p["code"], "bad_format");
    let p = problem(
        app.get(&format!("/v1/meshes/{id}/file?encoding=utf8"))
            .await,
        400,
    )
    .await;
    assert_eq!(p["code"], "bad_encoding");
}

#[tokio::test]
async fn rows_of_another_tenant_are_invisible() {
    use aorta_ssm::service::store;
    let app = TestApp::spawn().await;
    let (_, m) = app
        .upload_ok(tube_bytes(Format::Obj, Encoding::Ascii), None, "")
        .await;
    let id = m["id"].as_str().unwrap();
    let db = &app.state().db;
    assert!(
        store::meshes::get(db, "default", id)
            .await
            .unwrap()
            .is_some()
    );
    assert!(store::meshes::get(db, "other", id).await.unwrap().is_none());
    let page = store::meshes::list(db, "other", 10, None).await.unwrap();
    assert!(page.items.is_empty());
    assert!(
        store::meshes::delete(db, "other", id)
            .await
            .unwrap()
            .is_none()
    );
    let job = store::jobs::insert(
        db,
        "default",
        "report",
        &serde_json::json!({"mesh_id": id}),
        3,
    )
    .await
    .unwrap();
    assert!(
        store::jobs::get(db, "other", &job.id)
            .await
            .unwrap()
            .is_none()
    );
    let cancelled = store::jobs::request_cancel(db, "other", &job.id)
        .await
        .unwrap();
    assert!(cancelled.is_none());
    assert_eq!(
        app.job(&job.id).await["state"],
        "queued",
        "untouched by the other tenant"
    );
}
