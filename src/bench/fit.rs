//! The `fit` workload (SPEC 4): a 6-shape model (synthetic seeds 1..6, correspondence method
//! `none`) fitted to a held-out corrupted 70,000-face synthetic scan (seed 7); seconds, and the
//! distances to the held-out case's noise-free whole surface (`rms_mm`, `p95_mm`), to its clean
//! preprocessed surface, and both ways to the scan.

use std::time::Instant;

use serde_json::{Value, json};

use super::BenchError;
use crate::mesh::closest::{DistanceStats, MeshLocator, distance_stats};
use crate::preprocess::{PreprocessOptions, preprocess};
use crate::spline::surface::grid_mesh_from_points;
use crate::ssm::fit::{FitOptions, fit};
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
