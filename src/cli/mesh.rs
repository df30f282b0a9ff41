//! `aorta-ssm mesh --from-image mask.nii.gz --out aorta.stl`: the surface of a segmentation
//! label image (NIfTI-1/2, NRRD), the same extraction as an image upload, written as a mesh.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::mesh::image::{self, ImageFormat, ImageLimits, MaskOptions};
use crate::mesh::io::{self, Encoding, Format};

#[derive(Debug, Clone, Args)]
pub struct MeshArgs {
    /// The label image (`.nii`, `.nii.gz`, `.nrrd`, `.seg.nrrd`); its format is read from
    /// its bytes unless `--image-format` says.
    #[arg(long)]
    pub from_image: PathBuf,
    /// `nifti` or `nrrd`, overriding detection.
    #[arg(long)]
    pub image_format: Option<String>,
    /// The label whose surface to extract (default: every non-zero voxel).
    #[arg(long)]
    pub label: Option<f64>,
    /// Gaussian smoothing of the mask, standard deviation in mm (0: none).
    #[arg(long, default_value_t = 0.0)]
    pub smooth: f64,
    /// Output mesh; its format from `--format`, else from the extension.
    #[arg(long)]
    pub out: PathBuf,
    /// obj, stl, ply or vtk.
    #[arg(long)]
    pub format: Option<String>,
    /// Write STL or PLY as ASCII instead of binary.
    #[arg(long)]
    pub ascii: bool,
    /// Largest image in voxels.
    #[arg(long, default_value_t = ImageLimits::DEFAULT_MAX_VOXELS)]
    pub max_voxels: u64,
    /// Also write the image report (dimensions, spacing, label, voxels, frame) as JSON here.
    #[arg(long)]
    pub report: Option<PathBuf>,
}

pub fn run(args: MeshArgs) -> anyhow::Result<()> {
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
    let image_format = match &args.image_format {
        None => None,
        Some(f) => Some(
            ImageFormat::from_name(f)
                .with_context(|| format!("unknown image format {f:?}: pass nifti or nrrd"))?,
        ),
    };
    let bytes = std::fs::read(&args.from_image)
        .with_context(|| format!("reading {}", args.from_image.display()))?;
    let limits = ImageLimits {
        max_voxels: args.max_voxels,
        max_bytes: args.max_voxels.saturating_mul(8),
    };
    let options = MaskOptions {
        label: args.label,
        smooth_mm: args.smooth,
    };
    let surface = image::surface_from_image(&bytes, image_format, &options, &limits)
        .with_context(|| format!("extracting the surface of {}", args.from_image.display()))?;
    let encoding = if args.ascii {
        Encoding::Ascii
    } else {
        Encoding::Binary
    };
    std::fs::write(&args.out, io::write(&surface.mesh, format, encoding))
        .with_context(|| format!("writing {}", args.out.display()))?;
    let info = &surface.info;
    eprintln!(
        "{}: {} x {} x {} voxels of {:?} mm ({}), label {}: {} voxels -> {} vertices, {} faces in {} ({})",
        args.from_image.display(),
        info.dimensions[0],
        info.dimensions[1],
        info.dimensions[2],
        info.spacing,
        info.format,
        info.label
            .map_or("any non-zero".to_string(), |l| l.to_string()),
        info.voxels,
        surface.mesh.n_vertices(),
        surface.mesh.n_faces(),
        info.frame.space,
        info.frame.source,
    );
    if let Some(path) = &args.report {
        std::fs::write(path, serde_json::to_vec_pretty(info)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
