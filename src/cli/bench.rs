//! `aorta-ssm bench`: run benchmark workloads and print one JSON object per line (SPEC 4).

use clap::Args;

#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Workload name, or `all`.
    #[arg(long, default_value = "all")]
    pub workload: String,
    /// Cohort sizes of the `train` workload, comma separated (default 6,25,100); for
    /// `scale-out`, the number of meshes (default 24).
    #[arg(long, value_delimiter = ',')]
    pub shapes: Vec<usize>,
    /// Wall-clock budget (seconds) of each `train` optimization.
    #[arg(long)]
    pub time_budget: Option<f64>,
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("note: a debug build; figures are only meaningful with --release");
    }
    let options = crate::bench::BenchOptions {
        shapes: args.shapes,
        time_budget_seconds: args.time_budget,
    };
    for line in crate::bench::run(&args.workload, &options)? {
        println!("{line}");
    }
    Ok(())
}
