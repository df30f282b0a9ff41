//! Models for the HTTP tests without training: a PCA of synthetic aortas' true landmark grids
//! (corresponding by construction), imported as a native file.

use aorta_ssm::export::native::export_native;
use aorta_ssm::mesh::Point3;
use aorta_ssm::ssm::model::ShapeModel;
use aorta_ssm::ssm::pca::pca;
use aorta_ssm::synth::{SynthOptions, TubeShape, generate};
use serde_json::Value;

use crate::helpers::TestApp;

/// Landmarks of a synthetic tube on a `grid` (u around, closed seam; v along the safe length
/// between the highest root cut and the lowest distal cut), u slowest.
pub fn landmarks(shape: &TubeShape, grid: [usize; 2]) -> Vec<Point3> {
    let lo = shape.root_cut.u_bounds().1 + 1.0;
    let hi = shape.distal_cut.u_bounds().0 - 1.0;
    let [nu, nv] = grid;
    let mut out = Vec::with_capacity(nu * nv);
    for i in 0..nu {
        let theta = std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
        for j in 0..nv {
            out.push(shape.point(lo + (hi - lo) * j as f64 / (nv - 1) as f64, theta));
        }
    }
    out
}

/// A uniform-weight model of `n_shapes` synthetic aortas (seeds 1..) on `grid`.
pub fn synth_model(n_shapes: u64, grid: [usize; 2]) -> ShapeModel {
    let shapes: Vec<Vec<Point3>> = (1..=n_shapes)
        .map(|seed| {
            let a = generate(&SynthOptions {
                target_faces: 10_000,
                ..SynthOptions::with_seed(seed)
            })
            .expect("synth");
            landmarks(&a.truth.shape, grid)
        })
        .collect();
    ShapeModel::from_pca(&pca(&shapes, None).expect("pca"), grid).expect("model")
}

/// Imports `model` through `POST /v1/models/import`; returns the model JSON.
pub async fn import(app: &TestApp, model: &ShapeModel) -> Value {
    let bytes = export_native(model, &serde_json::json!({"note": "test fixture"}));
    let resp = app
        .client
        .post(app.url("/v1/models/import?name=fixture"))
        .body(bytes)
        .send()
        .await
        .expect("import");
    assert_eq!(resp.status(), 201);
    resp.json().await.unwrap()
}
