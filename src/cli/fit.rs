//! `aorta-ssm fit`: fit a model file to a raw scan without the server (SPEC 1.4 and 3), writing
//! the fitted surface and, on request, the report as JSON.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::export::native::import_native;
use crate::export::shell::{ShellOptions, quad_shell, to_inp};
use crate::mesh::Point3;
use crate::mesh::io::{self, Encoding, Format, ReadLimits};
use crate::ssm::fit::{EndToEnd, FitOptions, fit};
use crate::ssm::model::ShapeModel;

#[derive(Debug, Clone, Args)]
pub struct FitArgs {
    /// The model, as a native `.aortassm` file (`GET /v1/models/{id}/export`).
    #[arg(long)]
    pub model: PathBuf,
    /// The raw scan (OBJ, STL, PLY or VTK, recognised from its bytes), in mm.
    #[arg(long)]
    pub scan: PathBuf,
    /// Where to write the fitted surface.
    #[arg(long)]
    pub out: PathBuf,
    /// inp (Abaqus S4 shell), vtk, stl, obj or ply; default from the extension of `--out`.
    #[arg(long)]
    pub format: Option<String>,
    /// Also write the fit report (coefficients, pose, distances both ways) as JSON here.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Weight of the Mahalanobis prior on the coefficients.
    #[arg(long, default_value_t = FitOptions::default().regularization)]
    pub regularization: f64,
    /// Skip the non-rigid refinement: the pure model fit.
    #[arg(long)]
    pub no_refine: bool,
    /// Fit a rigid pose (no scale).
    #[arg(long)]
    pub no_scale: bool,
    /// Pull the fitted end rings onto the scan's ends: `auto` when the scan holds both of the
    /// model's ends (two end loops once its flat caps are opened), `on` or `off`.
    #[arg(long, value_enum, default_value_t = EndToEndArg::Auto)]
    pub end_to_end: EndToEndArg,
    #[command(flatten)]
    pub shell: ShellArgs,
}

/// `--end-to-end`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EndToEndArg {
    Auto,
    On,
    Off,
}

impl From<EndToEndArg> for EndToEnd {
    fn from(a: EndToEndArg) -> Self {
        match a {
            EndToEndArg::Auto => EndToEnd::Auto,
            EndToEndArg::On => EndToEnd::On,
            EndToEndArg::Off => EndToEnd::Off,
        }
    }
}

/// Options of the FE shell (`--format inp`).
#[derive(Debug, Clone, Args)]
pub struct ShellArgs {
    /// Wall thickness of the shell's `*SHELL SECTION` (mm, in (0, 50]).
    #[arg(long, default_value_t = ShellOptions::default().thickness_mm)]
    pub thickness_mm: f64,
    /// Leave out the outward nodal normals (`*NORMAL`).
    #[arg(long)]
    pub no_normals: bool,
}

impl ShellArgs {
    pub(crate) fn options(&self) -> anyhow::Result<ShellOptions> {
        let o = ShellOptions {
            thickness_mm: self.thickness_mm,
            normals: !self.no_normals,
        };
        o.validate()?;
        Ok(o)
    }
}

/// An output format: a triangle mesh format, or the FE shell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum OutFormat {
    Mesh(Format),
    Inp,
}

impl OutFormat {
    /// From `--format`, else from the extension of `out`.
    pub(crate) fn pick(explicit: Option<&str>, out: &Path) -> anyhow::Result<Self> {
        let name = match explicit {
            Some(f) => f.to_string(),
            // The CLI may read an extension: it is the user's own file name, not uploaded bytes.
            None => out
                .extension()
                .and_then(|e| e.to_str())
                .unwrap_or("")
                .to_string(),
        };
        Self::from_name(&name)
    }

    pub(crate) fn from_name(name: &str) -> anyhow::Result<Self> {
        if name.eq_ignore_ascii_case("inp") {
            return Ok(Self::Inp);
        }
        Format::from_name(name)
            .map(Self::Mesh)
            .with_context(|| format!("unknown format {name:?}: pass --format inp|vtk|stl|obj|ply"))
    }

    pub(crate) fn extension(self) -> &'static str {
        match self {
            Self::Mesh(f) => f.name(),
            Self::Inp => "inp",
        }
    }
}

/// Writes landmarks on the model's grid as `format` to `path` (a closed tube with one seam);
/// says on stderr which shell elements were thinned.
pub(crate) fn write_landmarks(
    model: &ShapeModel,
    points: Vec<Point3>,
    format: OutFormat,
    path: &Path,
    title: &str,
    shell: &ShellOptions,
) -> anyhow::Result<()> {
    let bytes = match format {
        OutFormat::Mesh(f) => io::write(&model.mesh(points)?, f, Encoding::Binary),
        OutFormat::Inp => {
            let q = quad_shell(&points, model.grid, model.is_closed_tube())?;
            let deck = to_inp(&q, title, shell)?;
            if !deck.thinned.is_empty() {
                let ids: Vec<String> = deck
                    .thinned
                    .iter()
                    .map(|e| format!("{}:{}", e.element, e.thickness_mm))
                    .collect();
                eprintln!(
                    "{}: {} elements would invert at {} mm and were thinned (element:mm): {}",
                    path.display(),
                    ids.len(),
                    shell.thickness_mm,
                    ids.join(" ")
                );
            }
            deck.text.into_bytes()
        }
    };
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// Reads a native model file.
pub(crate) fn read_model(path: &Path) -> anyhow::Result<ShapeModel> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let (model, _) =
        import_native(&bytes).with_context(|| format!("{} is not a model file", path.display()))?;
    Ok(model)
}

pub fn run(args: FitArgs) -> anyhow::Result<()> {
    let format = OutFormat::pick(args.format.as_deref(), &args.out)?;
    let shell = args.shell.options()?;
    let model = read_model(&args.model)?;
    let bytes =
        std::fs::read(&args.scan).with_context(|| format!("reading {}", args.scan.display()))?;
    let (scan, _) = io::read_any(&bytes, None, None, &ReadLimits::default())
        .with_context(|| format!("{} is not a mesh", args.scan.display()))?;
    if !(args.regularization.is_finite() && args.regularization >= 0.0) {
        bail!("--regularization must be finite and >= 0");
    }
    let opts = FitOptions {
        regularization: args.regularization,
        allow_scale: !args.no_scale,
        end_to_end: args.end_to_end.into(),
        refine: if args.no_refine {
            None
        } else {
            FitOptions::default().refine
        },
        ..FitOptions::default()
    };
    let bar = ProgressBar::new_spinner();
    bar.set_style(ProgressStyle::with_template("{spinner} {msg} {elapsed}").expect("template"));
    bar.set_message(format!(
        "fitting {} ({} faces) to a {}-mode model",
        args.scan.display(),
        scan.n_faces(),
        model.n_modes()
    ));
    bar.enable_steady_tick(Duration::from_millis(100));
    let fitted = fit(&model, &scan, &opts);
    bar.finish_and_clear();
    let fitted = fitted?;
    let r = &fitted.report;
    write_landmarks(
        &model,
        fitted.points.clone(),
        format,
        &args.out,
        "aorta-ssm fit",
        &shell,
    )?;
    if let Some(path) = &args.report {
        let json = serde_json::to_string_pretty(r)?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
    }
    let c = &r.coverage;
    eprintln!(
        "coverage: {:.1} % of the scan's area within 2 mm of the fit; scan beyond the fitted \
         ends {:.1} mm (proximal) and {:.1} mm (distal); scan->fit rms {:.3} mm on the covered \
         part ({} vertices), {:.3} mm on the whole scan ({} vertices)",
        100.0 * c.area_within_2mm,
        c.beyond_proximal_mm,
        c.beyond_distal_mm,
        c.scan_to_fit_covered.rms,
        c.scan_to_fit_covered.n_points,
        c.scan_to_fit_whole.rms,
        c.scan_to_fit_whole.n_points
    );
    if let Some(p) = &c.parts {
        let part = |name: &str, q: &crate::ssm::fit::coverage::PartCoverage| {
            format!(
                "{name} {:.1} % of the area, rms {:.3} mm (p95 {:.3}, max {:.3})",
                100.0 * q.area_share,
                q.scan_to_fit.rms,
                q.scan_to_fit.p95,
                q.scan_to_fit.max
            )
        };
        eprintln!(
            "scan->fit by part: {}; {}; {}; {}",
            part("aorta wall", &p.wall),
            part("branch stubs", &p.branch_stubs),
            part("lids", &p.lids),
            part("beyond the trim", &p.beyond_trim)
        );
    }
    eprintln!(
        "end-to-end term: {} ({}{})",
        if r.end_to_end { "on" } else { "off" },
        opts.end_to_end.name(),
        match r.end_rms_mm {
            Some(e) => format!(", end rings {e:.2} mm rms from the scan's ends"),
            None => String::new(),
        }
    );
    eprintln!(
        "wrote {}: fit->scan rms {:.3} mm (p95 {:.3}, max {:.3}, within 1 mm {:.1} %); \
         scan->fit rms {:.3} mm (p95 {:.3}, within 1 mm {:.1} %); {} iterations, {:.2} s",
        args.out.display(),
        r.fit_to_scan.rms,
        r.fit_to_scan.p95,
        r.fit_to_scan.max,
        100.0 * r.fit_to_scan.within_1mm,
        r.scan_to_fit.rms,
        r.scan_to_fit.p95,
        100.0 * r.scan_to_fit.within_1mm,
        r.iterations,
        r.seconds
    );
    Ok(())
}
