//! `aorta-ssm synth`: write a synthetic raw aorta (SPEC 5) in any of the four formats.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::mesh::io::{self, Encoding, Format};
use crate::synth::{self, SynthOptions};

#[derive(Debug, Clone, Args)]
pub struct SynthArgs {
    /// Seed: the same seed gives the same mesh, byte for byte.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output file; its format comes from `--format`, else from the extension.
    #[arg(long)]
    pub out: PathBuf,
    /// obj, stl, ply or vtk.
    #[arg(long)]
    pub format: Option<String>,
    /// Write STL or PLY as ASCII instead of binary.
    #[arg(long)]
    pub ascii: bool,
    /// Faces to aim for (the paper's raw size is about 70,000).
    #[arg(long, default_value_t = SynthOptions::default().target_faces)]
    pub faces: usize,
    /// Standard deviation of the surface noise, mm.
    #[arg(long, default_value_t = SynthOptions::default().noise_mm)]
    pub noise_mm: f64,
    /// Small holes to punch.
    #[arg(long, default_value_t = SynthOptions::default().n_holes)]
    pub holes: usize,
    /// Leave out the two coronary stumps.
    #[arg(long)]
    pub no_stumps: bool,
}

pub fn run(args: SynthArgs) -> anyhow::Result<()> {
    let name = match &args.format {
        Some(f) => f.clone(),
        None => args
            .out
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_string(),
    };
    // The CLI may read an extension: it is the user's own file name, not uploaded bytes.
    let format = Format::from_name(&name)
        .with_context(|| format!("unknown format {name:?}: pass --format obj|stl|ply|vtk"))?;
    let options = SynthOptions {
        seed: args.seed,
        target_faces: args.faces,
        noise_mm: args.noise_mm,
        n_holes: args.holes,
        coronary_stumps: !args.no_stumps,
    };
    let aorta = synth::generate(&options)?;
    let encoding = if args.ascii {
        Encoding::Ascii
    } else {
        Encoding::Binary
    };
    let bytes = io::write(&aorta.mesh, format, encoding);
    std::fs::write(&args.out, &bytes).with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!(
        "wrote {} ({} vertices, {} faces, {} bytes)",
        args.out.display(),
        aorta.mesh.n_vertices(),
        aorta.mesh.n_faces(),
        bytes.len()
    );
    Ok(())
}
