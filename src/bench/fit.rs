//! The `fit` workload (SPEC 4): a 6-shape model (synthetic seeds 1..6, correspondence method
//! `none`) fitted to a held-out corrupted 70,000-face synthetic scan (seed 7); seconds, and the
//! distances to the held-out case's noise-free whole surface (`rms_mm`, `p95_mm`), to its clean
//! preprocessed surface, and both ways to the scan.

use std::time::Instant;

use serde_json::{Value, json};

use super::BenchError;
use crate::mesh::Point3;
use crate::mesh::closest::{DistanceStats, MeshLocator, distance_stats, stats_of};
use crate::preprocess::{PreprocessOptions, Reference, Stage, preprocess};
use crate::spline::surface::grid_mesh_from_points;
use crate::ssm::fit::{FitOptions, fit};
use crate::ssm::model::ShapeModel;
use crate::ssm::train::{CorrespondenceOptions, Method, TrainOptions, train};
use crate::synth::{self, CorruptOptions, SynthOptions};

fn failed(e: impl std::fmt::Display) -> BenchError {
    BenchError::Failed(e.to_string())
}

fn stats(s: &DistanceStats) -> Value {
    json!({"rms_mm": s.rms, "p95_mm": s.p95, "max_mm": s.max, "within_1mm": s.within_1mm})
}

pub fn run() -> Result<Vec<Value>, BenchError> {
    let raw = |seed: u64| {
        synth::generate(&SynthOptions::with_seed(seed))
            .map(|a| a.mesh)
            .map_err(failed)
    };
    let meshes: Vec<_> = (1..=6).map(raw).collect::<Result<_, _>>()?;
    let options = TrainOptions {
        correspondence: CorrespondenceOptions {
            method: Method::None,
            ..CorrespondenceOptions::default()
        },
        ..TrainOptions::default()
    };
    let t = Instant::now();
    let trained = train(&meshes, &options, &|_, _| true).map_err(failed)?;
    let train_seconds = t.elapsed().as_secs_f64();
    let model = trained.model;

    let held_out_case = synth::generate(&SynthOptions::with_seed(7)).map_err(failed)?;
    let held_out = held_out_case.mesh.clone();
    // The truth: the held-out case before noise and holes, whole length (what a perfect fit
    // would lie on, also where the scan has no data).
    let truth_loc = MeshLocator::new(&held_out_case.truth.clean);
    let scan = synth::corrupt(
        &held_out,
        &CorruptOptions {
            seed: 7,
            drop_share: 0.15,
            n_patches: 4,
            noise_mm: 0.3,
            cut_end: true,
            ..CorruptOptions::default()
        },
    )
    .map_err(failed)?;
    // The held-out shape's clean preprocessed surface, mapped back to its raw frame.
    let pre = preprocess(
        &held_out,
        None,
        &PreprocessOptions {
            keep_meshes: false,
            ..PreprocessOptions::default()
        },
        &mut |_, _| true,
    )
    .map_err(failed)?;
    let n = 101;
    let clean = grid_mesh_from_points(
        pre.report
            .transform
            .inverse()
            .apply_all(&pre.surface.sample_grid(n, n)),
        n,
        n,
    )
    .map_err(failed)?;
    let clean_loc = MeshLocator::new(&clean);
    // The held-out shape as training would have seen it: preprocessed against the model's
    // reference (seed 1, aligned), its landmarks in the model frame and the similarity that
    // takes them to the raw frame. Their least-squares reconstruction by the model's modes is
    // the best any model fit can do (the model's own error on this shape).
    let ref_pre = preprocess(
        &meshes[0],
        None,
        &PreprocessOptions {
            keep_meshes: true,
            ..PreprocessOptions::default()
        },
        &mut |_, _| true,
    )
    .map_err(failed)?;
    let reference = Reference {
        mesh: ref_pre
            .meshes
            .iter()
            .find(|(s, _)| *s == Stage::Aligned)
            .map(|(_, m)| m.clone())
            .ok_or_else(|| failed("the reference's aligned mesh was not kept"))?,
        anchors: ref_pre.report.anchors,
        seed_point: ref_pre.report.seed_point,
    };
    let aligned = preprocess(
        &held_out,
        Some(&reference),
        &PreprocessOptions::default(),
        &mut |_, _| true,
    )
    .map_err(failed)?;
    let [nu, nv] = model.grid;
    let true_landmarks = aligned.surface.sample_grid(nu, nv);
    let true_pose = aligned.report.transform.inverse();
    let beta_best = project(&model, &true_landmarks);
    let best_model = true_pose.apply_all(&model.sample(&beta_best).map_err(failed)?);
    let floor = distance_stats(&best_model, &truth_loc);

    // One warm-up (page faults, thread pool), then the best of five.
    let opts = FitOptions::default();
    let mut best: Option<(f64, crate::ssm::fit::Fit)> = None;
    for _ in 0..6 {
        let t = Instant::now();
        let f = fit(&model, &scan, &opts).map_err(failed)?;
        let s = t.elapsed().as_secs_f64();
        if best.as_ref().is_none_or(|(b, _)| s < *b) {
            best = Some((s, f));
        }
    }
    let (seconds, f) = best.expect("ran at least once");
    let to_truth = distance_stats(&f.points, &truth_loc);
    let to_clean = distance_stats(&f.points, &clean_loc);
    let model_to_clean = distance_stats(&f.model_points, &clean_loc);
    let r = &f.report;
    // What a Python ICP fit reports (Open3D's inlier RMSE): the scan's own points against the
    // fitted surface, over the scan points the fitted surface covers (closest point not on an
    // end ring; the scan runs on past the model's ends) and within the fit's 2 mm outlier
    // bound. It includes the scan's 0.3 mm noise.
    let fitted_loc = MeshLocator::new(&model.mesh(f.points.clone()).map_err(failed)?);
    let inliers: Vec<f64> = scan
        .vertices()
        .iter()
        .map(|&q| fitted_loc.closest(q))
        .filter(|c| {
            let face = model.faces[c.face];
            let rows = (0..3).filter(|&a| c.bary[a] > 1e-9).map(|a| face[a] % nv);
            let on_end = rows.clone().all(|j| j == 0) || rows.clone().all(|j| j == nv - 1);
            !on_end && c.distance <= 2.0
        })
        .map(|c| c.distance)
        .collect();
    let n_scan = scan.n_vertices() as f64;
    let inlier = stats_of(inliers);
    Ok(vec![json!({
        "seconds": seconds,
        "input": {
            "model": {"shapes": 6, "seeds": "1..6", "method": "none", "grid": model.grid,
                      "modes": model.n_modes(), "train_seconds": train_seconds},
            "scan": {"seed": 7, "vertices": scan.n_vertices(), "faces": scan.n_faces(),
                     "drop_share": 0.15, "noise_mm": 0.3, "cut_end": true},
        },
        "rms_mm": to_truth.rms,
        "p95_mm": to_truth.p95,
        "scan_inlier_rms_mm": inlier.rms,
        "scan_inlier_share": inlier.n_points as f64 / n_scan,
        "model_floor_to_truth": stats(&floor),
        "true_scale": true_pose.scale,
        "to_truth": stats(&to_truth),
        "to_clean_preprocessed": stats(&to_clean),
        "model_only_to_clean": stats(&model_to_clean),
        "fit_to_scan": stats(&r.fit_to_scan),
        "scan_to_fit": stats(&r.scan_to_fit),
        "iterations": r.iterations,
        "converged": r.converged,
        "starts": r.start_scores.len(),
        "scale": r.pose.scale,
        "stage_seconds": r.stage_seconds,
    })])
}

/// Coefficients (standard deviations) of the least-squares reconstruction of `x` (model frame)
/// by the model's modes: the modes are orthogonal in the weighted inner product of the PCA.
fn project(model: &ShapeModel, x: &[Point3]) -> Vec<f64> {
    (0..model.n_modes())
        .map(|m| {
            let (mut num, mut den) = (0.0, 0.0);
            for (k, w) in model.weights.iter().enumerate() {
                for a in 0..3 {
                    let phi = model.modes[m][k][a];
                    num += w * phi * (x[k][a] - model.mean[k][a]);
                    den += w * phi * phi;
                }
            }
            let sd = model.eigenvalues[m].max(0.0).sqrt();
            if den > 0.0 && sd > 0.0 {
                num / den / sd
            } else {
                0.0
            }
        })
        .collect()
}
