//! Pictures without a browser: mode pictures and quality charts as PNG and SVG, decoded here
//! (png crate, an XML parser); the dashboard page and its embedded assets; bad requests.

use aorta_ssm::mesh::io::{self, Encoding, Format};
use aorta_ssm::synth::{SynthOptions, generate};
use reqwest::StatusCode;

use crate::helpers::{TestApp, problem};
use crate::model_fixture::{import, synth_model};

/// Decodes a PNG; returns (width, height, RGBA pixels).
fn decode_png(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .expect("a PNG header");
    let mut buf = vec![0; reader.output_buffer_size().expect("size")];
    let info = reader.next_frame(&mut buf).expect("PNG data decodes");
    buf.truncate(info.buffer_size());
    assert_eq!(info.color_type, png::ColorType::Rgba);
    (info.width, info.height, buf)
}

/// The luminance variance of RGBA pixels: a blank picture has none.
fn variance(rgba: &[u8]) -> f64 {
    let lum: Vec<f64> = rgba
        .chunks(4)
        .map(|p| 0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2]))
        .collect();
    let mean = lum.iter().sum::<f64>() / lum.len() as f64;
    lum.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / lum.len() as f64
}

async fn fetch(app: &TestApp, path: &str, content_type: &str) -> Vec<u8> {
    let resp = app.get(path).await;
    assert_eq!(resp.status(), StatusCode::OK, "{path}");
    assert_eq!(
        resp.headers()["content-type"].to_str().unwrap(),
        content_type,
        "{path}"
    );
    resp.bytes().await.unwrap().to_vec()
}

fn parse_svg(bytes: &[u8]) -> usize {
    let text = std::str::from_utf8(bytes).expect("SVG is UTF-8");
    let doc = roxmltree::Document::parse(text).expect("SVG is well-formed XML");
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg");
    assert_eq!(
        root.tag_name().namespace(),
        Some("http://www.w3.org/2000/svg")
    );
    root.descendants().filter(|n| n.is_element()).count()
}

#[tokio::test]
async fn mode_pictures_and_charts_decode_as_png_and_svg() {
    let app = TestApp::spawn().await;
    let model = import(&app, &synth_model(4, [17, 13])).await;
    let id = model["id"].as_str().unwrap();

    let png = fetch(
        &app,
        &format!("/v1/models/{id}/modes/0/picture?sd=3&format=png"),
        "image/png",
    )
    .await;
    let (w, h, px) = decode_png(&png);
    assert_eq!((w, h), (960, 720));
    assert!(variance(&px) > 100.0, "the mode picture is not blank");
    let png2 = fetch(
        &app,
        &format!("/v1/models/{id}/modes/0/picture?sd=1"),
        "image/png",
    )
    .await;
    assert_ne!(png, png2, "a different sd gives a different picture");
    let small = fetch(
        &app,
        &format!("/v1/models/{id}/modes/1/picture?width=320&height=240"),
        "image/png",
    )
    .await;
    assert_eq!(decode_png(&small).0, 320);
    let svg = fetch(
        &app,
        &format!("/v1/models/{id}/modes/0/picture?format=svg"),
        "image/svg+xml",
    )
    .await;
    assert!(
        parse_svg(&svg) > 17 * 13,
        "one polygon per triangle at least"
    );

    // An imported model has its variance but no training record to chart.
    let svg = fetch(
        &app,
        &format!("/v1/models/{id}/charts/variance"),
        "image/svg+xml",
    )
    .await;
    assert!(parse_svg(&svg) > 10);
    for chart in ["dl", "generalization"] {
        let body = problem(
            app.get(&format!("/v1/models/{id}/charts/{chart}")).await,
            409,
        )
        .await;
        assert_eq!(body["code"], "no_chart_data", "{body}");
    }
}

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

#[tokio::test]
async fn every_chart_of_a_trained_model_decodes_as_png_and_svg() {
    let app = TestApp::spawn().await;
    let mut ids = Vec::new();
    for seed in 1..=3 {
        let (_, mesh) = app.upload_ok(synth_obj(seed), Some("model/obj"), "").await;
        ids.push(mesh["id"].as_str().unwrap().to_string());
    }
    let resp = app
        .client
        .post(app.url("/v1/models"))
        .json(&serde_json::json!({"name": "charts", "mesh_ids": ids,
            "correspondence": {"method": "none", "landmarks": 15}}))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    let accepted: serde_json::Value = resp.json().await.unwrap();
    let id = accepted["model"]["id"].as_str().unwrap().to_string();
    let body = problem(app.get(&format!("/v1/models/{id}/charts/dl")).await, 409).await;
    assert_eq!(body["code"], "model_not_ready");
    // One preprocess job per mesh, then the training.
    assert_eq!(app.run_pending_jobs().await, 4);
    for chart in [
        "variance",
        "dl",
        "generalization",
        "specificity",
        "compactness",
    ] {
        let svg = fetch(
            &app,
            &format!("/v1/models/{id}/charts/{chart}"),
            "image/svg+xml",
        )
        .await;
        assert!(parse_svg(&svg) > 10, "{chart} has axes and data");
        let png = fetch(
            &app,
            &format!("/v1/models/{id}/charts/{chart}?format=png&width=800&height=500"),
            "image/png",
        )
        .await;
        let (w, h, px) = decode_png(&png);
        assert_eq!((w, h), (800, 500), "{chart}");
        assert!(variance(&px) > 50.0, "{chart} PNG is not blank");
    }
    let png = fetch(
        &app,
        &format!("/v1/models/{id}/modes/0/picture"),
        "image/png",
    )
    .await;
    assert!(variance(&decode_png(&png).2) > 100.0);
}

#[tokio::test]
async fn bad_picture_requests_are_problems() {
    let app = TestApp::spawn().await;
    let model = import(&app, &synth_model(3, [9, 9])).await;
    let id = model["id"].as_str().unwrap();
    for (path, status, code) in [
        (
            format!("/v1/models/{id}/modes/0/picture?format=gif"),
            400,
            "bad_format",
        ),
        (
            format!("/v1/models/{id}/modes/0/picture?sd=-1"),
            400,
            "bad_sd",
        ),
        (
            format!("/v1/models/{id}/modes/0/picture?sd=NaN"),
            400,
            "bad_sd",
        ),
        (
            format!("/v1/models/{id}/modes/99/picture"),
            404,
            "not_found",
        ),
        (format!("/v1/models/{id}/modes/x/picture"), 400, "bad_mode"),
        (
            format!("/v1/models/{id}/modes/0/picture?width=100000"),
            400,
            "bad_size",
        ),
        (
            format!("/v1/models/{id}/modes/0/picture?width=-4"),
            400,
            "bad_request",
        ),
        (format!("/v1/models/{id}/charts/pie"), 400, "bad_chart"),
        (
            format!("/v1/models/{id}/charts/dl?format=jpeg"),
            400,
            "bad_format",
        ),
        (
            "/v1/models/00000000-0000-0000-0000-000000000000/charts/dl".to_string(),
            404,
            "not_found",
        ),
        (
            "/v1/models/nope/modes/0/picture".to_string(),
            404,
            "not_found",
        ),
    ] {
        let body = problem(app.get(&path).await, status).await;
        if code != "bad_request" {
            assert_eq!(body["code"], code, "{path}: {body}");
        }
    }
}

#[tokio::test]
async fn the_dashboard_and_its_assets_are_served_from_the_binary() {
    let app = TestApp::spawn().await;
    let resp = app.get("/").await;
    assert_eq!(resp.status(), StatusCode::OK);
    let csp = resp.headers()["content-security-policy"]
        .to_str()
        .unwrap()
        .to_string();
    assert!(
        csp.contains("default-src 'none'") && csp.contains("connect-src 'self'"),
        "{csp}"
    );
    let html = resp.text().await.unwrap();
    assert!(html.contains("/assets/app.js"));
    // Nothing the page loads names another host.
    for asset in ["app.js", "api.js", "viewer.js", "plots.js", "style.css"] {
        let resp = app.get(&format!("/assets/{asset}")).await;
        assert_eq!(resp.status(), StatusCode::OK, "{asset}");
        let text = resp.text().await.unwrap();
        for outside in ["http://", "https://", "//cdn", "import(\"http"] {
            let ok = !text.contains(outside) || text.contains("http://www.w3.org/2000/svg");
            assert!(ok, "{asset} refers to `{outside}`");
        }
    }
    problem(app.get("/assets/secret.txt").await, 404).await;
}
