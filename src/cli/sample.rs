//! `aorta-ssm sample`: shapes from a model file without the server (SPEC 1.4): given
//! coefficients, or `--count` seeded random ones, written as meshes or FE shells.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use indicatif::ProgressBar;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::fit::{OutFormat, ShellArgs, read_model, write_landmarks};

#[derive(Debug, Clone, Args)]
pub struct SampleArgs {
    /// The model, as a native `.aortassm` file.
    #[arg(long)]
    pub model: PathBuf,
    /// Coefficients in standard deviations, comma-separated (missing modes are 0).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        conflicts_with = "count"
    )]
    pub coefficients: Option<Vec<f64>>,
    /// Number of random samples (each coefficient standard normal).
    #[arg(long)]
    pub count: Option<usize>,
    /// Seed of the random coefficients.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A file for `--coefficients`; a directory for `--count` (one `sample_NNNN.<ext>` each, and
    /// `coefficients.json`).
    #[arg(long)]
    pub out: PathBuf,
    /// inp (Abaqus S4 shell), vtk, stl, obj or ply; default from the extension of a file
    /// `--out`, else obj.
    #[arg(long)]
    pub format: Option<String>,
    #[command(flatten)]
    pub shell: ShellArgs,
}

/// Random samples at most, so a typo cannot fill the disk.
const MAX_COUNT: usize = 100_000;

pub fn run(args: SampleArgs) -> anyhow::Result<()> {
    let shell = args.shell.options()?;
    let model = read_model(&args.model)?;
    match (&args.coefficients, args.count) {
        (Some(beta), None) => {
            let format = OutFormat::pick(args.format.as_deref(), &args.out)?;
            let points = model.sample(beta)?;
            write_landmarks(
                &model,
                points,
                format,
                &args.out,
                "aorta-ssm sample",
                &shell,
            )?;
            eprintln!("wrote {}", args.out.display());
            Ok(())
        }
        (None, Some(count)) => {
            if count == 0 || count > MAX_COUNT {
                bail!("--count must be in 1..={MAX_COUNT}");
            }
            let format = OutFormat::from_name(args.format.as_deref().unwrap_or("obj"))?;
            std::fs::create_dir_all(&args.out)
                .with_context(|| format!("creating {}", args.out.display()))?;
            let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
            let bar = ProgressBar::new(count as u64);
            let mut all = Vec::with_capacity(count);
            for k in 0..count {
                let beta: Vec<f64> = (0..model.n_modes())
                    .map(|_| StandardNormal.sample(&mut rng))
                    .collect();
                let path = args
                    .out
                    .join(format!("sample_{k:04}.{}", format.extension()));
                write_landmarks(
                    &model,
                    model.sample(&beta)?,
                    format,
                    &path,
                    "aorta-ssm sample",
                    &shell,
                )?;
                all.push(beta);
                bar.inc(1);
            }
            bar.finish_and_clear();
            let json = serde_json::json!({"seed": args.seed, "coefficients": all});
            let path = args.out.join("coefficients.json");
            std::fs::write(&path, serde_json::to_string_pretty(&json)?)
                .with_context(|| format!("writing {}", path.display()))?;
            eprintln!("wrote {count} samples to {}", args.out.display());
            Ok(())
        }
        _ => bail!("give either --coefficients 1,0,-2 or --count N (with --seed S)"),
    }
}
