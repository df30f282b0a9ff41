//! The `optimize` and `scale` workloads (SPEC 4): synthetic raw aortas preprocessed to 30 x 30
//! degree-2 surfaces (aligned to the first), then the MDL correspondence optimization with
//! 12 x 12 degree-2 reparameterizations on 51 x 51 landmarks, tolerance 1e-6.

use super::{BenchError, peak_rss_mib};
use crate::preprocess::{PreprocessOptions, Reference, preprocess};
use crate::spline::BSplineSurface;
use crate::ssm::correspond::{CorrespondenceOptions, optimize_correspondence};
use crate::ssm::optimize::NoCallbacks;
use crate::synth::{self, SynthOptions};
use rayon::prelude::*;
use serde_json::{Value, json};
use std::time::Instant;

/// `n` preprocessed synthetic shapes (seeds 1..=n), the first the alignment reference.
/// `faces` sets the raw size: the scale workload uses smaller raw meshes so that building 100
/// shapes does not dominate the run (the surfaces are the same 30 x 30 size either way).
pub(crate) fn surfaces(n: usize, faces: usize) -> Result<Vec<BSplineSurface>, BenchError> {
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
    let rest: Result<Vec<BSplineSurface>, BenchError> = (2..=n as u64)
        .into_par_iter()
        .map(|seed| {
            preprocess(&raw(seed)?, Some(&reference), &options, &mut |_, _| true)
                .map(|p| p.surface)
                .map_err(|e| fail(format!("seed {seed}: {e}")))
        })
        .collect();
    let mut out = vec![first.surface];
    out.extend(rest?);
    Ok(out)
}

fn run_one(surfaces: &[BSplineSurface]) -> Result<Value, BenchError> {
    let options = CorrespondenceOptions::default();
    let t = Instant::now();
    let (_, report) = optimize_correspondence(surfaces, 0, &options, &mut NoCallbacks)
        .map_err(|e| BenchError::Failed(e.to_string()))?;
    let seconds = t.elapsed().as_secs_f64();
    let iterations = report.description_length.iterations.max(1);
    Ok(json!({
        "shapes": surfaces.len(),
        "seconds": seconds,
        "dl_initial": report.description_length.initial,
        "dl_final": report.description_length.final_,
        "iterations": report.description_length.iterations,
        "evaluations": report.evaluations,
        "ms_per_eval": 1e3 * seconds / report.evaluations.max(1) as f64,
        "seconds_per_iteration": seconds / iterations as f64,
        "n_params": report.n_params,
        "status": report.status,
        "min_jacobian": report.min_jacobian.iter().map(|c| c.lower_bound).collect::<Vec<_>>(),
        "peak_rss_mib": peak_rss_mib(),
    }))
}

pub fn optimize() -> Result<Vec<Value>, BenchError> {
    let s = surfaces(6, SynthOptions::default().target_faces)?;
    Ok(vec![run_one(&s)?])
}

pub fn scale() -> Result<Vec<Value>, BenchError> {
    let all = surfaces(100, 20_000)?;
    [6, 12, 25, 50, 100]
        .iter()
        .map(|&n| run_one(&all[..n]))
        .collect()
}
