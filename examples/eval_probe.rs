//! The evaluation alone, repeated (`cargo run --release --example eval_probe`): the `train`
//! bench's six synthetic aortas (seeds 1..=6) trained once with the default options, then both
//! evaluations (identity and optimized landmarks) run `REPS` times (default 5). Prints each
//! run's seconds, the best, and the largest difference of any figure from the first run and
//! from `evaluate_reference`, for profiling and before / after timings of `ssm::evaluate`.
//! Env: REPS, SHAPES (default 6), NO_REFERENCE (skip the reference).

use aorta_ssm::ssm::evaluate::{ModelEvaluation, evaluate_on, evaluate_reference, prepare};
use aorta_ssm::ssm::landmarks::LandmarkGrid;
use aorta_ssm::ssm::reparam::Reparam;
use aorta_ssm::ssm::train::{self, TrainOptions};
use aorta_ssm::synth::{self, SynthOptions};
use std::time::Instant;

fn largest_difference(a: &ModelEvaluation, b: &ModelEvaluation) -> f64 {
    assert_eq!(a.generalization.len(), b.generalization.len());
    assert_eq!(a.specificity.len(), b.specificity.len());
    assert_eq!(a.compactness.len(), b.compactness.len());
    a.largest_difference(b).into_iter().fold(0.0, f64::max)
}

/// CPU seconds of the whole process so far (user + system, every thread): what the
/// evaluation costs whatever else the machine runs.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn main() {
    let env = |k: &str, d: usize| {
        std::env::var(k)
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let reps = env("REPS", 5).max(1);
    let n = env("SHAPES", 6);
    let meshes: Vec<_> = (1..=n as u64)
        .map(|seed| {
            synth::generate(&SynthOptions::with_seed(seed))
                .expect("synth")
                .mesh
        })
        .collect();
    let options = TrainOptions::default();
    let trained = train::train(&meshes, &options, &|_, _| true).expect("train");
    let c = &options.correspondence;
    let grid = [c.landmarks, c.landmarks];
    let layout = Reparam::identity(&train::correspondence_options(c, grid).reparam).expect("D");
    let lg = LandmarkGrid::new(&layout, grid).expect("grid");
    let initial: Vec<_> = trained
        .surfaces
        .iter()
        .map(|s| lg.landmarks(s, &layout).x)
        .collect();
    let eo = train::evaluate_options_with(grid, &options.evaluation);
    let sets = [&initial, &trained.landmarks];
    let mut first: Vec<ModelEvaluation> = Vec::new();
    let mut best = f64::INFINITY;
    let mut best_cpu = f64::INFINITY;
    let mut drift: f64 = 0.0;
    for rep in 0..reps {
        let t = Instant::now();
        let cpu = cpu_seconds();
        // As training runs them: one preparation of the surfaces for both.
        let prepared = prepare(&trained.surfaces, &eo).expect("prepare");
        let evs: Vec<ModelEvaluation> = sets
            .iter()
            .map(|lm| evaluate_on(&prepared, lm, grid, c.weighting, &eo).expect("evaluate"))
            .collect();
        let s = t.elapsed().as_secs_f64();
        let cpu = cpu_seconds() - cpu;
        best = best.min(s);
        best_cpu = best_cpu.min(cpu);
        if first.is_empty() {
            first = evs;
        } else {
            for (a, b) in first.iter().zip(&evs) {
                drift = drift.max(largest_difference(a, b));
            }
        }
        println!("run {rep}: {s:.4} s, CPU {cpu:.4} s");
    }
    let reference = if std::env::var_os("NO_REFERENCE").is_some() {
        None
    } else {
        let t = Instant::now();
        let worst = sets
            .iter()
            .zip(&first)
            .map(|(lm, fast)| {
                let slow = evaluate_reference(&trained.surfaces, lm, grid, c.weighting, &eo)
                    .expect("reference");
                largest_difference(fast, &slow)
            })
            .fold(0.0, f64::max);
        Some((t.elapsed().as_secs_f64(), worst))
    };
    let g = |e: &ModelEvaluation| {
        (
            e.generalization
                .iter()
                .take(3)
                .map(|m| m.value)
                .collect::<Vec<_>>(),
            e.specificity
                .iter()
                .take(3)
                .map(|m| m.value)
                .collect::<Vec<_>>(),
        )
    };
    println!(
        "best {best:.4} s (CPU {best_cpu:.4} s) over {reps}; between runs {drift:e}; reference (s, largest difference) {reference:?}"
    );
    println!("identity G, S at 1-3 modes {:?}", g(&first[0]));
    println!("optimized G, S at 1-3 modes {:?}", g(&first[1]));
    println!(
        "preprocess / correspondence / evaluate (s) of the training: {:?}",
        trained
            .report
            .timings
            .iter()
            .map(|t| (t.stage.clone(), t.seconds))
            .collect::<Vec<_>>()
    );
}
