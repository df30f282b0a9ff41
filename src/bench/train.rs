//! The `train` workload (SPEC 4): `n` synthetic raw aortas (seeds 1..=n, the default
//! 70,000-face size) through `ssm::train` end to end with the default options (MDL
//! correspondence, 2,000-iteration cap, tolerance 1e-6, the default evaluation), printing each
//! stage's seconds, the iterations, how the run ended and the peak memory.

use super::{BenchError, peak_rss_mib};
use crate::ssm::train::{TrainOptions, train};
use crate::synth::{self, SynthOptions};
use rayon::prelude::*;
use serde_json::{Value, json};
use std::time::Instant;

/// The cohort sizes run when none is given (1,000 only on request: about an hour).
pub const DEFAULT_SHAPES: &[usize] = &[6, 25, 100];

/// One line per cohort size in `shapes`, with the wall-clock `budget` (seconds) on the
/// optimization if given.
pub fn run(shapes: &[usize], budget: Option<f64>) -> Result<Vec<Value>, BenchError> {
    let sizes = if shapes.is_empty() {
        DEFAULT_SHAPES
    } else {
        shapes
    };
    sizes.iter().map(|&n| run_one(n, budget)).collect()
}

fn run_one(n: usize, budget: Option<f64>) -> Result<Value, BenchError> {
    if n < 3 {
        return Err(BenchError::Failed(format!(
            "--shapes {n}: a model needs at least 3 shapes"
        )));
    }
    reset_peak_rss();
    let load_before = load_average();
    let t = Instant::now();
    let meshes = (1..=n as u64)
        .into_par_iter()
        .map(|seed| {
            synth::generate(&SynthOptions::with_seed(seed))
                .map(|a| a.mesh)
                .map_err(|e| BenchError::Failed(format!("seed {seed}: {e}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let synth_seconds = t.elapsed().as_secs_f64();
    let faces: usize = meshes.iter().map(|m| m.faces().len()).sum::<usize>() / n;
    let mut options = TrainOptions::default();
    options.correspondence.time_budget_seconds = budget;
    let t = Instant::now();
    let trained = train(&meshes, &options, &|_, _| true)
        .map_err(|e| BenchError::Failed(format!("{n} shapes: {e}")))?;
    let seconds = t.elapsed().as_secs_f64();
    drop(meshes);
    let r = &trained.report;
    let stage = |name: &str| {
        r.timings
            .iter()
            .filter(|x| x.stage == name)
            .map(|x| x.seconds)
            .sum::<f64>()
    };
    let (pre, corr, eval) = (
        stage("preprocess"),
        stage("correspondence"),
        stage("evaluate"),
    );
    let d = &r.description_length;
    let pick = |c: &[crate::ssm::evaluate::ModeValue]| {
        c.iter().take(3).map(|p| p.value).collect::<Vec<_>>()
    };
    let (e0, e1) = (&r.evaluation.initial, &r.evaluation.optimized);
    let reference = if n <= REFERENCE_UP_TO {
        Some(reference_evaluation(&trained, &options)?)
    } else {
        None
    };
    Ok(json!({
        "shapes": n,
        "raw_faces_mean": faces,
        "synth_seconds": synth_seconds,
        "seconds": seconds,
        "stages": {"preprocess": pre, "correspondence": corr, "evaluation": eval},
        "evaluation_share": eval / seconds,
        "iterations": d.iterations,
        "status": d.convergence.map(|c| c.as_str()),
        "status_message": d.convergence_message(),
        "optimizer_status": r.correspondence.status,
        "evaluations": r.correspondence.evaluations,
        "n_params": r.correspondence.n_params,
        "dl_initial": d.initial,
        "dl_final": d.final_,
        "evaluation": {
            "modes": [1, 2, 3],
            "generalization_mm": {"initial": pick(&e0.generalization), "optimized": pick(&e1.generalization)},
            "specificity_mm": {"initial": pick(&e0.specificity), "optimized": pick(&e1.specificity)},
            "compactness_mm2": {"initial": pick(&e0.compactness), "optimized": pick(&e1.compactness)},
            "leave_out": r.evaluation.leave_out,
            "left_out_shapes": r.evaluation.left_out_shapes,
            "nearest_candidates": r.evaluation.nearest_candidates,
            "specificity_samples": r.evaluation.specificity_samples,
            "landmark_stride": r.evaluation.landmark_stride,
        },
        "reference_evaluation": reference,
        "min_jacobian_min": r.min_jacobian.iter().copied().fold(f64::INFINITY, f64::min),
        "threads": rayon::current_num_threads(),
        "peak_rss_mib": peak_rss_mib(),
        "load_average": {"before": load_before, "after": load_average()},
    }))
}

/// Cohorts up to this size also time the direct evaluation (`evaluate_reference`) of the
/// same landmarks: the before / after of the evaluation in one run, and its largest difference.
const REFERENCE_UP_TO: usize = 6;

fn reference_evaluation(
    trained: &crate::ssm::train::Trained,
    options: &TrainOptions,
) -> Result<Value, BenchError> {
    use crate::ssm::evaluate::{ModelEvaluation, evaluate_reference};
    let fail = |e: String| BenchError::Failed(e);
    let c = &options.correspondence;
    let grid = [c.landmarks, c.landmarks];
    let layout = crate::ssm::reparam::Reparam::identity(
        &crate::ssm::train::correspondence_options(c, grid).reparam,
    )
    .map_err(|e| fail(e.to_string()))?;
    let lg =
        crate::ssm::landmarks::LandmarkGrid::new(&layout, grid).map_err(|e| fail(e.to_string()))?;
    let initial: Vec<_> = trained
        .surfaces
        .iter()
        .map(|s| lg.landmarks(s, &layout).x)
        .collect();
    let eo = crate::ssm::train::evaluate_options_with(grid, &options.evaluation);
    let t = Instant::now();
    let mut worst: f64 = 0.0;
    let ev = &trained.report.evaluation;
    let mut by_measure = [0.0f64; 3];
    for (lm, fast) in [(&initial, &ev.initial), (&trained.landmarks, &ev.optimized)] {
        let slow: ModelEvaluation =
            evaluate_reference(&trained.surfaces, lm, grid, c.weighting, &eo)
                .map_err(|e| fail(e.to_string()))?;
        for (b, d) in by_measure.iter_mut().zip(fast.largest_difference(&slow)) {
            *b = b.max(d);
            worst = worst.max(d);
        }
    }
    Ok(json!({
        "seconds": t.elapsed().as_secs_f64(),
        "largest_difference_mm": worst,
        "largest_difference_by_measure": {
            "generalization": by_measure[0], "specificity": by_measure[1], "compactness": by_measure[2]
        },
    }))
}

/// Resets the process's peak resident memory (Linux `clear_refs` 5), so each cohort size
/// reports its own peak; elsewhere a no-op (the figure is then the peak so far).
fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The 1-minute load average (how busy the shared machine was), from /proc.
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}
