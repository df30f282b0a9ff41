//! The `preprocess` workload (SPEC 4): one 70,000-face synthetic raw aorta, holes and stumps
//! included, through every stage; seconds per stage and in all, and the process's peak memory.

use super::{BenchError, peak_rss_mib};
use crate::preprocess::{PreprocessOptions, preprocess};
use crate::synth::{self, SynthOptions};
use serde_json::{Value, json};
use std::time::Instant;

pub fn run() -> Result<Vec<Value>, BenchError> {
    let aorta = synth::generate(&SynthOptions {
        seed: 1,
        ..SynthOptions::default()
    })
    .map_err(|e| BenchError::Failed(e.to_string()))?;
    let options = PreprocessOptions {
        keep_meshes: false,
        ..PreprocessOptions::default()
    };
    // One warm-up run (page faults, thread pool start), then the best of three.
    let mut best: Option<(f64, crate::preprocess::Preprocessed)> = None;
    for _ in 0..4 {
        let t = Instant::now();
        let p = preprocess(&aorta.mesh, None, &options, &mut |_, _| true)
            .map_err(|e| BenchError::Failed(e.to_string()))?;
        let s = t.elapsed().as_secs_f64();
        if best.as_ref().is_none_or(|(b, _)| s < *b) {
            best = Some((s, p));
        }
    }
    let (seconds, p) = best.expect("ran at least once");
    let stages: Vec<Value> = p
        .stages
        .iter()
        .map(|s| json!({"name": s.name, "vertices": s.vertices, "faces": s.faces, "seconds": s.seconds}))
        .collect();
    Ok(vec![json!({
        "seconds": seconds,
        "input": {"seed": 1, "vertices": aorta.mesh.n_vertices(), "faces": aorta.mesh.n_faces()},
        "stages": stages,
        "fit_rms_mm": p.report.surface_to_mesh.rms,
        "fit_max_mm": p.report.surface_to_mesh.max,
        "flipped_triangles": p.report.param.flipped_triangles,
        "peak_rss_mib": peak_rss_mib(),
    })])
}
