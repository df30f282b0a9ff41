//! `aorta-ssm bench`: run benchmark workloads and print one JSON object per line (SPEC 4).

use clap::Args;

#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Workload name, or `all`.
    #[arg(long, default_value = "all")]
    pub workload: String,
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("note: a debug build; figures are only meaningful with --release");
    }
    for line in crate::bench::run(&args.workload)? {
        println!("{line}");
    }
    Ok(())
}
