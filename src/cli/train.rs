//! `aorta-ssm train`: a folder or list of meshes in, a native model file out (plus a JSON
//! report beside it), with progress bars; the same `ssm::train` the training job runs.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::mesh::Mesh;
use crate::mesh::io::{self, Format, ReadLimits};
use crate::ssm::pca::Weighting;
use crate::ssm::train::{self, Method, TrainOptions};

#[derive(Debug, Clone, Args)]
pub struct TrainArgs {
    /// Mesh files, or folders whose OBJ, STL, PLY and VTK files are all taken (sorted by name).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The native model file to write; the report (DL, evaluation, min det J, the final D_i)
    /// goes beside it as `<out>.report.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// Correspondence: `mdl` (optimize the reparameterizations) or `none` (identity).
    #[arg(long, default_value = "mdl")]
    pub method: String,
    /// Index (in input order) of the reference mesh every other is aligned to.
    #[arg(long, default_value_t = 0)]
    pub reference: usize,
    /// Landmarks per direction (a `landmarks x landmarks` grid).
    #[arg(long, default_value_t = 51)]
    pub landmarks: usize,
    /// Coefficients per direction of each reparameterization D_i.
    #[arg(long, default_value_t = 12)]
    pub reparam_control: usize,
    /// Optimizer iteration cap.
    #[arg(long, default_value_t = 2000)]
    pub max_iterations: usize,
    /// Wall-clock budget of the optimization (seconds); the report says when it ended the run.
    #[arg(long)]
    pub time_budget: Option<f64>,
    /// Seeded random model samples behind specificity.
    #[arg(long, default_value_t = train::SPECIFICITY_SAMPLES)]
    pub specificity_samples: usize,
    /// Generalization leaves out every shape up to this many shapes, else this many evenly
    /// spaced ones.
    #[arg(long, default_value_t = train::MAX_LEFT_OUT)]
    pub max_left_out: usize,
    /// Stop when |DL_k - DL_(k-1)| / DL_0 falls below this.
    #[arg(long, default_value_t = 1e-6)]
    pub tolerance: f64,
    /// Covariance weighting: `area` (eq. 4) or `uniform` (eq. 5).
    #[arg(long, default_value = "area")]
    pub weighting: String,
    /// Units of the input coordinates: mm, cm or m (converted to mm).
    #[arg(long, default_value = "mm")]
    pub units: String,
    /// No progress bar (for logs).
    #[arg(long)]
    pub quiet: bool,
}

/// The mesh files named by `inputs`: files as given, folders expanded to their mesh files.
fn mesh_files(inputs: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("reading folder {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.is_file() && format_of(f).is_some())
                .collect();
            found.sort();
            if found.is_empty() {
                bail!(
                    "folder {} holds no .obj, .stl, .ply or .vtk file",
                    p.display()
                );
            }
            out.extend(found);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

/// The format from the user's own file name (the CLI may trust extensions; uploads may not).
fn format_of(path: &Path) -> Option<Format> {
    path.extension()
        .and_then(|e| e.to_str())
        .and_then(Format::from_name)
}

fn load(path: &Path, scale: f64) -> anyhow::Result<Mesh> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let format = format_of(path)
        .or_else(|| io::detect(&bytes))
        .with_context(|| format!("{}: unknown mesh format", path.display()))?;
    let mesh = io::read(&bytes, format, &ReadLimits::default())
        .with_context(|| format!("parsing {}", path.display()))?;
    if scale == 1.0 {
        return Ok(mesh);
    }
    let v: Vec<_> = mesh
        .vertices()
        .iter()
        .map(|p| p.map(|c| c * scale))
        .collect();
    Ok(mesh.with_vertices(v)?)
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let method = match args.method.as_str() {
        "mdl" => Method::Mdl,
        "none" => Method::None,
        m => bail!("unknown method {m:?}: use mdl or none"),
    };
    let weighting = match args.weighting.as_str() {
        "area" => Weighting::Area,
        "uniform" => Weighting::Uniform,
        w => bail!("unknown weighting {w:?}: use area or uniform"),
    };
    let scale = match args.units.as_str() {
        "mm" => 1.0,
        "cm" => 10.0,
        "m" => 1000.0,
        u => bail!("unknown units {u:?}: use mm, cm or m"),
    };
    let files = mesh_files(&args.inputs)?;
    if files.len() < 3 {
        bail!("{} meshes given; a model needs at least 3", files.len());
    }
    let meshes = files
        .iter()
        .map(|f| load(f, scale))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut options = TrainOptions {
        reference: args.reference,
        ..TrainOptions::default()
    };
    let c = &mut options.correspondence;
    c.method = method;
    c.landmarks = args.landmarks;
    c.reparam_control = args.reparam_control;
    c.max_iterations = args.max_iterations;
    c.time_budget_seconds = args.time_budget;
    c.tolerance = args.tolerance;
    c.weighting = weighting;
    options.evaluation.specificity_samples = args.specificity_samples;
    options.evaluation.max_left_out = args.max_left_out;

    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1000)
    };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {percent:>3}% {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    let last = Mutex::new(String::new());
    let progress = |stage: &str, f: f64| {
        bar.set_position((f.clamp(0.0, 1.0) * 1000.0) as u64);
        let mut l = last.lock().unwrap_or_else(|e| e.into_inner());
        if *l != stage {
            bar.set_message(stage.to_string());
            *l = stage.to_string();
        }
        true
    };
    let trained = train::train(&meshes, &options, &progress)?;
    bar.finish_and_clear();

    let r = &trained.report;
    let inputs: Vec<serde_json::Value> = files
        .iter()
        .map(|f| serde_json::json!({ "file": f.display().to_string() }))
        .collect();
    let metadata = serde_json::json!({
        "inputs": inputs,
        "options": options,
        "lambda_cut": r.lambda_cut,
        "description_length": r.description_length,
        "min_jacobian": r.min_jacobian,
        "software": { "name": env!("CARGO_PKG_NAME"), "version": env!("CARGO_PKG_VERSION") },
    });
    let bytes = crate::export::native::export_native(&trained.model, &metadata);
    std::fs::write(&args.out, &bytes).with_context(|| format!("writing {}", args.out.display()))?;
    let report_path = PathBuf::from(format!("{}.report.json", args.out.display()));
    let report = serde_json::json!({
        "inputs": inputs,
        "options": options,
        "n_shapes": r.n_shapes,
        "convergence": r.description_length.convergence.map(|c| c.as_str()),
        "convergence_message": r.description_length.convergence_message(),
        "explained_variance": trained.model.explained_variance(),
        "eigenvalues": trained.model.eigenvalues,
        "report": r,
        // The final D_i of every shape (`{ku, kv, coef}`; the reference's is the identity).
        "reparams": trained.reparams,
    });
    std::fs::write(&report_path, serde_json::to_vec_pretty(&report)?)
        .with_context(|| format!("writing {}", report_path.display()))?;
    let ev = trained.model.explained_variance();
    eprintln!(
        "wrote {} ({} shapes, {} modes, first two {:.1} % of the variance) and {}; DL {:.4} -> \
         {:.4} in {} iterations; min det J {:?}",
        args.out.display(),
        r.n_shapes,
        trained.model.n_modes(),
        100.0 * ev.iter().take(2).sum::<f64>(),
        report_path.display(),
        r.description_length.initial,
        r.description_length.final_,
        r.description_length.iterations,
        r.min_jacobian
    );
    if let Some(m) = r.description_length.convergence_message() {
        eprintln!("correspondence: {m}");
    }
    let times: Vec<String> = r
        .timings
        .iter()
        .map(|t| format!("{} {:.2} s", t.stage, t.seconds))
        .collect();
    eprintln!("timings: {}", times.join(", "));
    Ok(())
}
