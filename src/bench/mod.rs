//! `aorta-ssm bench`: workloads that print one JSON object per line (SPEC 4), each with the
//! machine, the inputs and the figures. Sits beside the floors it drives; it only times them.

mod fit;
pub mod image;
mod io;
pub(crate) mod optimize;
mod preprocess;
mod sample;
mod scale_out;
mod train;

use serde_json::{Value, json};
use std::time::Instant;

/// The workloads this build knows, in the order `--workload all` runs them.
pub const WORKLOADS: &[&str] = &[
    "io",
    "preprocess",
    "optimize",
    "scale",
    "fit",
    "sample",
    "image",
    "train",
    "scale-out",
];

/// Settings of the workloads that take any (`train`: cohort sizes and a time budget).
#[derive(Debug, Clone, Default)]
pub struct BenchOptions {
    /// Cohort sizes of `train` (default 6, 25 and 100); the first is the mesh count of
    /// `scale-out` (default 24).
    pub shapes: Vec<usize>,
    /// Wall-clock budget of each `train` optimization (seconds).
    pub time_budget_seconds: Option<f64>,
}

/// Why a benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("unknown workload {0:?}; known: {known}", known = WORKLOADS.join(", "))]
    UnknownWorkload(String),
    #[error("{0}")]
    Failed(String),
}

/// Runs one workload (or `all`: every one but `scale` and `train`, which build 100 shapes and
/// take minutes, and `scale-out`, which starts processes of this binary) and returns its JSON
/// lines.
pub fn run(workload: &str, options: &BenchOptions) -> Result<Vec<Value>, BenchError> {
    let names: Vec<&str> = if workload == "all" {
        WORKLOADS
            .iter()
            .copied()
            .filter(|w| !matches!(*w, "scale" | "train" | "scale-out"))
            .collect()
    } else {
        vec![workload]
    };
    let mut out = Vec::new();
    for name in names {
        let started = Instant::now();
        let mut lines = match name {
            "io" => io::run()?,
            "preprocess" => preprocess::run()?,
            "optimize" => optimize::optimize()?,
            "scale" => optimize::scale()?,
            "fit" => fit::run()?,
            "sample" => sample::run()?,
            "image" => image::run()?,
            "train" => train::run(&options.shapes, options.time_budget_seconds)?,
            "scale-out" => scale_out::run(options.shapes.first().copied())?,
            other => return Err(BenchError::UnknownWorkload(other.to_string())),
        };
        let seconds = started.elapsed().as_secs_f64();
        for line in &mut lines {
            let obj = line.as_object_mut().expect("a workload line is an object");
            obj.entry("workload").or_insert(json!(name));
            obj.entry("seconds").or_insert(json!(seconds));
            obj.insert("machine".into(), machine());
        }
        out.extend(lines);
    }
    Ok(out)
}

/// Milliseconds of the fastest of `repeats` runs of `f` (the least disturbed by a noisy machine).
pub(crate) fn best_ms<T>(repeats: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
        last = Some(r);
    }
    (best, last.expect("at least one repeat"))
}

/// Peak resident memory of this process so far (MiB), from /proc (Linux); None elsewhere.
pub(crate) fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// The machine a figure was measured on: cores, CPU model, the software version.
fn machine() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    json!({
        "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        "cpu": cpu,
        "version": env!("CARGO_PKG_VERSION"),
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
    })
}
