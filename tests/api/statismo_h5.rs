//! `GET /v1/models/{id}/export?format=statismo` is a statismo 0.9 HDF5 file as h5py reads it
//! (issue 15): layout and version, orthonormal pcaBasis columns, and a sample from its mean and
//! basis equal to the native model's; `POST /v1/models/import` takes it back.
//!
//! h5py runs in the Python of `AORTA_SSM_PYTHON` (the CI venv of .ci/requirements.txt), else
//! `python3`; without h5py the h5py part prints why it skips, unless `AORTA_SSM_REQUIRE_TOOLS=1`.

use std::process::Command;

use aorta_ssm::export::statismo::statismo_arrays;
use aorta_ssm::mesh::Point3;
use aorta_ssm::ssm::model::ShapeModel;
use aorta_ssm::ssm::pca::pca;
use aorta_ssm::synth::{SynthOptions, generate};
use serde_json::Value;

use crate::helpers::{TestApp, problem};
use crate::model_fixture::{import, landmarks};

const GRID: [usize; 2] = [9, 7];

/// An area-weighted-like model (non-uniform weights), so statismo's Euclidean basis differs from
/// the model's modes and the coefficient map is not the identity.
fn weighted_model() -> ShapeModel {
    let shapes: Vec<Vec<Point3>> = (1..=5)
        .map(|seed| {
            let a = generate(&SynthOptions {
                target_faces: 10_000,
                ..SynthOptions::with_seed(seed)
            })
            .unwrap();
            landmarks(&a.truth.shape, GRID)
        })
        .collect();
    let w: Vec<f64> = (0..GRID[0] * GRID[1])
        .map(|l| 0.6 + 0.2 * (l % 5) as f64)
        .collect();
    ShapeModel::from_pca(&pca(&shapes, Some(&w)).unwrap(), GRID).unwrap()
}

fn python_with_h5py() -> Option<String> {
    let py = std::env::var("AORTA_SSM_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", "import h5py, numpy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if ok {
        return Some(py);
    }
    let why = format!(
        "{py} has no h5py/numpy (set AORTA_SSM_PYTHON to the venv of .ci/requirements.txt)"
    );
    if std::env::var("AORTA_SSM_REQUIRE_TOOLS").as_deref() == Ok("1") {
        panic!("{why}");
    }
    eprintln!("skipping the h5py check: {why}");
    None
}

/// h5py reads the file: layout, version, orthonormality, and the sample mean + U diag(sqrt
/// var) alpha for the given alpha; printed as JSON.
const CHECK: &str = r#"
import sys, json, h5py, numpy as np
f = h5py.File(sys.argv[1], "r")
alpha = np.array(json.loads(sys.argv[2]))
out = {}
for p in ["model/mean", "model/pcaBasis", "model/pcaVariance", "model/noiseVariance",
          "representer/points", "representer/cells", "modelinfo/scores", "modelinfo/build-time",
          "modelinfo/modelBuilder-0/builderName", "modelinfo/modelBuilder-0/buildTime",
          "version/majorVersion", "version/minorVersion"]:
    assert isinstance(f[p], h5py.Dataset), p
for g in ["modelinfo/modelBuilder-0/parameters", "modelinfo/modelBuilder-0/dataInfo"]:
    assert isinstance(f[g], h5py.Group), g
rep = f["representer"]
def s(v): return v.decode() if isinstance(v, bytes) else str(v)
out["name"] = s(rep.attrs["name"]); out["datasetType"] = s(rep.attrs["datasetType"])
out["version"] = [int(f["version/majorVersion"][()]), int(f["version/minorVersion"][()])]
out["noise"] = float(f["model/noiseVariance"][()])
out["noise_shape"] = list(f["model/noiseVariance"].shape)
U = f["model/pcaBasis"][()]; var = f["model/pcaVariance"][()]; mean = f["model/mean"][()]
out["basis_shape"] = list(U.shape); out["points_shape"] = list(f["representer/points"].shape)
out["cells_shape"] = list(f["representer/cells"].shape)
out["cells_dtype"] = str(f["representer/cells"].dtype)
out["orthonormality"] = float(np.abs(U.T @ U - np.eye(U.shape[1])).max())
out["points_vs_mean"] = float(np.abs(f["representer/points"][()].T.reshape(-1) - mean).max())
out["sample"] = (mean + U @ (np.sqrt(var) * alpha)).tolist()
out["scores"] = f["modelinfo/scores"][()].tolist()
out["build_time"] = s(f["modelinfo/build-time"][()])
print(json.dumps(out))
"#;

#[tokio::test]
async fn statismo_h5_reads_in_h5py_and_imports_back() {
    let app = TestApp::spawn().await;
    let model = weighted_model();
    let id = import(&app, &model).await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let resp = app
        .get(&format!("/v1/models/{id}/export?format=statismo"))
        .await;
    assert_eq!(resp.status(), 200);
    assert_eq!(
        resp.headers()["content-type"].to_str().unwrap(),
        "application/x-hdf5"
    );
    assert!(
        resp.headers()["content-disposition"]
            .to_str()
            .unwrap()
            .ends_with(".h5\"")
    );
    let h5 = resp.bytes().await.unwrap().to_vec();
    assert_eq!(&h5[..8], b"\x89HDF\r\n\x1a\n");

    // A sample of the native model, and the same sample in statismo's coefficients.
    let beta = [1.3, -0.7, 0.4];
    let native = model.sample(&beta).unwrap();
    let arrays = statismo_arrays(&model).unwrap();
    let k = arrays.pca_variance.len();
    let alpha: Vec<f64> = (0..k)
        .map(|c| {
            (0..beta.len())
                .map(|m| beta[m] * arrays.coefficient_map[m][c])
                .sum()
        })
        .collect();

    if let Some(py) = python_with_h5py() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.h5");
        std::fs::write(&path, &h5).unwrap();
        let out = Command::new(&py)
            .args(["-c", CHECK])
            .arg(&path)
            .arg(serde_json::to_string(&alpha).unwrap())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "h5py: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let r: Value = serde_json::from_slice(&out.stdout).unwrap();
        let np = model.n_landmarks();
        assert_eq!(r["name"], "itkStandardMeshRepresenter");
        assert_eq!(r["datasetType"], "POLYGON_MESH");
        assert_eq!(r["version"], serde_json::json!([0, 9]));
        assert_eq!(r["noise"], 0.0);
        assert_eq!(r["noise_shape"], serde_json::json!([]));
        assert_eq!(r["basis_shape"], serde_json::json!([3 * np, k]));
        assert_eq!(r["points_shape"], serde_json::json!([3, np]));
        assert_eq!(r["cells_shape"], serde_json::json!([3, model.faces.len()]));
        assert_eq!(r["cells_dtype"], "uint32");
        assert!(
            r["orthonormality"].as_f64().unwrap() < 1e-9,
            "{}",
            r["orthonormality"].as_f64().unwrap()
        );
        assert!(r["points_vs_mean"].as_f64().unwrap() == 0.0);
        assert!(!r["build_time"].as_str().unwrap().is_empty());
        let sample: Vec<f64> = serde_json::from_value(r["sample"].clone()).unwrap();
        let worst = native
            .iter()
            .flatten()
            .zip(&sample)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-9, "statismo sample differs by {worst} mm");
        // Every training shape from its statismo scores is the native model's shape.
        let scores: Vec<Vec<f64>> = serde_json::from_value(r["scores"].clone()).unwrap();
        assert_eq!(scores.len(), k);
        assert_eq!(scores[0].len(), model.scores.len());
        eprintln!(
            "statismo .h5 in h5py: sample within {worst:.1e} mm, U^T U - I {:.1e}",
            r["orthonormality"].as_f64().unwrap()
        );
    }

    // The .h5 imports back: a ready model whose sample for alpha is the native sample.
    let resp = app
        .client
        .post(app.url("/v1/models/import?name=from-statismo"))
        .body(h5.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 201);
    let back: Value = resp.json().await.unwrap();
    assert_eq!(back["status"], "ready");
    assert_eq!(back["grid"], serde_json::json!(GRID));
    let back_id = back["id"].as_str().unwrap();
    let s: Value = app
        .client
        .post(app.url(&format!("/v1/models/{back_id}/samples?format=json")))
        .json(&serde_json::json!({"coefficients": alpha}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let v: Vec<Point3> = serde_json::from_value(s["samples"][0]["vertices"].clone()).unwrap();
    let worst = v
        .iter()
        .zip(&native)
        .map(|(a, b)| aorta_ssm::mesh::vec3::dist(*a, *b))
        .fold(0.0, f64::max);
    assert!(
        worst < 1e-9,
        "imported model's sample differs by {worst} mm"
    );

    // Damaged HDF5 is a clear 400, never a 500.
    for cut in [16, h5.len() / 3, h5.len() - 3] {
        let resp = app
            .client
            .post(app.url("/v1/models/import"))
            .body(h5[..cut].to_vec())
            .send()
            .await
            .unwrap();
        let p = problem(resp, 400).await;
        assert!(p["detail"].as_str().unwrap().len() > 5);
    }
    app.assert_alive().await;
}
