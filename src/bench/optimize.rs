//! The `optimize` and `scale` workloads (SPEC 4): synthetic raw aortas preprocessed to 30 x 30
//! degree-2 surfaces (aligned to the first), then the MDL correspondence optimization with
//! 12 x 12 degree-2 reparameterizations on 51 x 51 landmarks, tolerance 1e-6.

use super::{BenchError, best_ms, peak_rss_mib};
use crate::preprocess::{PreprocessOptions, Reference, preprocess};
use crate::spline::BSplineSurface;
use crate::ssm::correspond::{CorrespondenceOptions, optimize_correspondence};
use crate::ssm::evaluate::evaluate;
use crate::ssm::optimize::NoCallbacks;
use crate::synth::{self, SynthOptions};
use rayon::prelude::*;
use serde_json::{Value, json};
use std::time::Instant;

/// Seeds skipped because the preprocessing refused them, with the reason.
type Skipped = Vec<(u64, String)>;

/// `n` preprocessed synthetic shapes (seeds 1, 2, ...), the first the alignment reference.
/// `faces` sets the raw size: the scale workload uses smaller raw meshes so that building 100
/// shapes does not dominate the run (the surfaces are the same 30 x 30 size either way).
pub(crate) fn surfaces(
    n: usize,
    faces: usize,
    skip_failures: bool,
) -> Result<(Vec<BSplineSurface>, Skipped), BenchError> {
    let fail = |e: String| BenchError::Failed(e);
    let raw = |seed: u64| {
        synth::generate(&SynthOptions {
            seed,
            target_faces: faces,
            ..SynthOptions::default()
        })
        .map(|a| a.mesh)
        .map_err(|e| fail(e.to_string()))
    };
    let options = PreprocessOptions {
        keep_meshes: false,
        ..PreprocessOptions::default()
    };
    // The reference keeps its stage meshes: the others align to its aligned mesh.
    let first = preprocess(
        &raw(1)?,
        None,
        &PreprocessOptions::default(),
        &mut |_, _| true,
    )
    .map_err(|e| fail(e.to_string()))?;
    let reference_mesh = first
        .meshes
        .iter()
        .find(|(s, _)| *s == crate::preprocess::Stage::Aligned)
        .map(|(_, m)| m.clone())
        .ok_or_else(|| fail("the reference run kept no aligned mesh".into()))?;
    let reference = Reference {
        mesh: reference_mesh,
        anchors: first.report.anchors,
        seed_point: first.report.seed_point,
    };
    // Seeds in order; a seed whose raw mesh the preprocessing refuses is skipped (and
    // reported) when `skip_failures`, else it fails the workload. Spare seeds are tried in
    // the same parallel batch so that n shapes are found.
    let spare = if skip_failures { n / 5 + 5 } else { 0 };
    let tried: Vec<(u64, Result<BSplineSurface, BenchError>)> = (2..=(n + spare) as u64)
        .into_par_iter()
        .map(|seed| {
            let out = raw(seed).and_then(|m| {
                preprocess(&m, Some(&reference), &options, &mut |_, _| true)
                    .map(|p| p.surface)
                    .map_err(|e| fail(format!("seed {seed}: {e}")))
            });
            (seed, out)
        })
        .collect();
    let mut out = vec![first.surface];
    let mut skipped = Vec::new();
    for (seed, r) in tried {
        if out.len() == n {
            break;
        }
        match r {
            Ok(s) => out.push(s),
            Err(e) if skip_failures => skipped.push((seed, e.to_string())),
            Err(e) => return Err(e),
        }
    }
    if out.len() < n {
        return Err(fail(format!(
            "only {} of {n} seeds preprocessed",
            out.len()
        )));
    }
    Ok((out, skipped))
}

fn objective_ms(
    surfaces: &[BSplineSurface],
    options: &CorrespondenceOptions,
) -> Result<(f64, f64), BenchError> {
    let obj = options
        .objective(surfaces, 0)
        .map_err(|e| BenchError::Failed(e.to_string()))?;
    let x = obj.initial_params();
    let mut g = vec![0.0; obj.n_params()];
    let mut once = || {
        obj.value_and_gradient(&x, &mut g)
            .map(|e| e.value)
            .unwrap_or(f64::NAN)
    };
    once();
    // Timed from a pool thread, as the optimizer calls it (see `optimize_correspondence`).
    let (pool_ms, _) = rayon::scope(|_| best_ms(20, &mut once));
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| BenchError::Failed(e.to_string()))?;
    let (single_ms, _) = one.install(|| best_ms(20, &mut once));
    // `AORTA_SSM_PROFILE_EVALS=N` repeats the evaluation N times more, for a profiler.
    if let Some(n) = std::env::var("AORTA_SSM_PROFILE_EVALS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    {
        for _ in 0..n {
            std::hint::black_box(once());
        }
    }
    Ok((pool_ms, single_ms))
}

fn run_one(surfaces: &[BSplineSurface], evaluate_model: bool) -> Result<Value, BenchError> {
    let options = CorrespondenceOptions::default();
    let (objective_gradient_ms, objective_gradient_ms_1_thread) = objective_ms(surfaces, &options)?;
    let t = Instant::now();
    let (result, report) = optimize_correspondence(surfaces, 0, &options, &mut NoCallbacks)
        .map_err(|e| BenchError::Failed(e.to_string()))?;
    let seconds = t.elapsed().as_secs_f64();
    let iterations = report.description_length.iterations.max(1);
    let mut out = json!({
        "shapes": surfaces.len(),
        "seconds": seconds,
        "dl_initial": report.description_length.initial,
        "dl_final": report.description_length.final_,
        "iterations": report.description_length.iterations,
        "evaluations": report.evaluations,
        "ms_per_eval": objective_gradient_ms,
        "ms_per_eval_1_thread": objective_gradient_ms_1_thread,
        "ms_per_evaluation_in_run": 1e3 * seconds / report.evaluations.max(1) as f64,
        "seconds_per_iteration": seconds / iterations as f64,
        "n_params": report.n_params,
        "status": report.status,
        "threads": rayon::current_num_threads(),
        "min_jacobian": report.min_jacobian.iter().map(|c| c.lower_bound).collect::<Vec<_>>(),
        "peak_rss_mib": peak_rss_mib(),
    });
    if evaluate_model {
        // G/S/C at 1..3 modes, identity vs optimized (landmark-to-surface, as training does).
        let grid = options.landmarks;
        let eo = crate::ssm::train::evaluate_options(grid);
        let layout = crate::ssm::reparam::Reparam::identity(&options.reparam)
            .map_err(|e| BenchError::Failed(e.to_string()))?;
        let lg = crate::ssm::landmarks::LandmarkGrid::new(&layout, grid)
            .map_err(|e| BenchError::Failed(e.to_string()))?;
        let initial: Vec<_> = surfaces
            .iter()
            .map(|s| lg.landmarks(s, &layout).x)
            .collect();
        let ev = |lm: &[Vec<crate::mesh::Point3>]| {
            evaluate(surfaces, lm, grid, options.weighting, &eo)
                .map_err(|e| BenchError::Failed(e.to_string()))
        };
        let (e0, e1) = (ev(&initial)?, ev(&result.landmarks)?);
        let ev_share = result.pca.cumulative_variance();
        let pick = |c: &[crate::ssm::evaluate::ModeValue]| {
            c.iter().take(3).map(|p| p.value).collect::<Vec<_>>()
        };
        let obj = out.as_object_mut().expect("an object");
        obj.insert(
            "evaluation".into(),
            json!({
                "modes": [1, 2, 3],
                "generalization_mm": {"initial": pick(&e0.generalization), "optimized": pick(&e1.generalization)},
                "specificity_mm": {"initial": pick(&e0.specificity), "optimized": pick(&e1.specificity)},
                "compactness_mm2": {"initial": pick(&e0.compactness), "optimized": pick(&e1.compactness)},
            }),
        );
        obj.insert("first_two_modes_share".into(), json!(ev_share.get(1)));
    }
    Ok(out)
}

pub fn optimize() -> Result<Vec<Value>, BenchError> {
    let (s, _) = surfaces(6, SynthOptions::default().target_faces, false)?;
    Ok(vec![run_one(&s, true)?])
}

pub fn scale() -> Result<Vec<Value>, BenchError> {
    let (all, skipped) = surfaces(100, 20_000, true)?;
    let skipped: Vec<Value> = skipped
        .into_iter()
        .map(|(seed, reason)| json!({"seed": seed, "reason": reason}))
        .collect();
    [6, 12, 25, 50, 100]
        .iter()
        .map(|&n| {
            let mut line = run_one(&all[..n], false)?;
            line["skipped_seeds"] = json!(skipped);
            Ok(line)
        })
        .collect()
}
