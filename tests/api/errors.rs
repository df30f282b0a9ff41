//! Bad input: each gives a 4xx problem+json naming what is wrong (and where), and the server
//! keeps answering afterwards.

use aorta_ssm::mesh::io::{self, Encoding, Format};

use crate::helpers::{TestApp, problem, tube, tube_bytes};

#[tokio::test]
async fn empty_body() {
    let app = TestApp::spawn().await;
    let p = problem(app.upload(Vec::new(), Some("model/stl"), "").await, 400).await;
    assert_eq!(p["code"], "empty");
    app.assert_alive().await;
}

#[tokio::test]
async fn garbage_bytes() {
    let app = TestApp::spawn().await;
    let resp = app
        .upload(b"hello, this is not a mesh".to_vec(), None, "")
        .await;
    let p = problem(resp, 415).await;
    assert_eq!(p["code"], "unknown_format");
    // Declared as OBJ, a malformed face is a syntax error at its line.
    let resp = app
        .upload(
            b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n".to_vec(),
            Some("model/obj"),
            "",
        )
        .await;
    let status = resp.status().as_u16();
    assert!(status == 400 || status == 422, "{status}");
    let p = problem(resp, status).await;
    assert!(p["detail"].as_str().unwrap().len() > 5);
    assert_eq!(p["format"], "obj");
    app.assert_alive().await;
}

#[tokio::test]
async fn truncated_binary_stl() {
    let app = TestApp::spawn().await;
    let mut bytes = tube_bytes(Format::Stl, Encoding::Binary);
    bytes.truncate(bytes.len() - 30);
    let p = problem(app.upload(bytes, Some("model/stl"), "").await, 400).await;
    let code = p["code"].as_str().unwrap();
    assert!(
        code == "truncated" || code == "stl_count_mismatch",
        "{code}"
    );
    assert_eq!(p["format"], "stl");
    app.assert_alive().await;
}

#[tokio::test]
async fn nan_coordinate() {
    let app = TestApp::spawn().await;
    let obj = b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n".to_vec();
    let resp = app.upload(obj, Some("model/obj"), "").await;
    let status = resp.status().as_u16();
    let p = problem(resp, status).await;
    assert!(status == 400 || status == 422, "{status}");
    let code = p["code"].as_str().unwrap();
    assert!(
        code == "non_finite_coordinate" || code == "syntax",
        "{code}"
    );
    app.assert_alive().await;
}

#[tokio::test]
async fn face_index_out_of_range() {
    let app = TestApp::spawn().await;
    let obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n".to_vec();
    let resp = app.upload(obj, Some("model/obj"), "").await;
    let status = resp.status().as_u16();
    let p = problem(resp, status).await;
    assert!(status == 400 || status == 422, "{status}");
    let code = p["code"].as_str().unwrap();
    assert!(code == "index_out_of_range" || code == "syntax", "{code}");
    assert!(
        p["line"].as_u64() == Some(4) || p.get("line").is_none(),
        "{p}"
    );
    app.assert_alive().await;
}

#[tokio::test]
async fn more_faces_than_the_limit() {
    let app = TestApp::spawn_with(|c| c.max_faces = 50).await;
    let bytes = io::write(&tube(12, 4), Format::Stl, Encoding::Binary); // 96 faces
    let p = problem(app.upload(bytes, Some("model/stl"), "").await, 422).await;
    assert_eq!(p["code"], "too_many_faces");
    app.assert_alive().await;
    // Small enough still works.
    let (status, _) = app
        .upload_ok(
            io::write(&tube(6, 2), Format::Stl, Encoding::Binary),
            None,
            "",
        )
        .await;
    assert_eq!(status, 201);
}

#[tokio::test]
async fn over_the_size_limit_is_413() {
    let app = TestApp::spawn_with(|c| c.max_upload_bytes = 2_000).await;
    let bytes = tube_bytes(Format::Obj, Encoding::Ascii);
    assert!(bytes.len() > 2_000);
    let p = problem(app.upload(bytes.clone(), Some("model/obj"), "").await, 413).await;
    assert_eq!(p["code"], "payload_too_large");
    app.assert_alive().await;
    // A stream without Content-Length is cut off while streaming.
    let chunks: Vec<Result<Vec<u8>, std::io::Error>> =
        bytes.chunks(500).map(|c| Ok(c.to_vec())).collect();
    let body = reqwest::Body::wrap_stream(futures::stream::iter(chunks));
    let resp = app
        .client
        .post(app.url("/v1/meshes"))
        .header("content-type", "model/obj")
        .body(body)
        .send()
        .await;
    if let Ok(resp) = resp {
        // The server may answer before reading everything; then the status is 413.
        let p = problem(resp, 413).await;
        assert_eq!(p["code"], "payload_too_large");
    }
    // Nothing half-written stays behind in the spool.
    let spool: Vec<_> = std::fs::read_dir(app.data_dir.join("tmp"))
        .unwrap()
        .collect();
    assert!(spool.is_empty(), "spool not cleaned: {spool:?}");
    app.assert_alive().await;
}

#[tokio::test]
async fn a_restart_clears_half_spooled_uploads() {
    let app = TestApp::spawn().await;
    let leftover = app.data_dir.join("tmp/upload-0123456789abcdef");
    std::fs::write(&leftover, b"half an upload").unwrap();
    let dir = app.stop().await.unwrap();
    let app = TestApp::spawn_in(dir.path(), |_| {}).await;
    assert!(!leftover.exists());
    app.assert_alive().await;
    app.stop().await;
}
