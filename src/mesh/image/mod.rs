//! Segmentation label images in, surfaces out: NIfTI-1/2 (`.nii`, `.nii.gz`) and NRRD
//! (`.nrrd`, `.seg.nrrd`; raw, gzip or ASCII data) read from bytes, one label (or every
//! non-zero voxel) taken as a one-bit mask, and its surface extracted in world millimetres with
//! the header's voxel-to-world transform (NIfTI sform, else qform; NRRD space directions and
//! origin), in the frame the file names (RAS, LPS, ...), which is recorded.
//!
//! Pure domain: bytes in, `Mesh` out; no files. Every size is checked against `ImageLimits`
//! before it is allocated or decompressed.

mod decode;
mod error;
mod extract;
pub mod mask;
mod nifti;
mod nrrd;
mod scalar;
mod transform;

#[cfg(test)]
mod tests;

pub use decode::LabelTally;
pub use error::ImageError;
pub use extract::{Extraction, extract};
pub use mask::Mask;
pub use scalar::Scalar;
pub use transform::{Affine, Frame};

use crate::mesh::Mesh;

/// Which header an image has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageKind {
    Nifti1,
    Nifti2,
    Nrrd,
}

impl ImageKind {
    /// `nifti-1`, `nifti-2`, `nrrd`.
    pub fn name(self) -> &'static str {
        match self {
            ImageKind::Nifti1 => "nifti-1",
            ImageKind::Nifti2 => "nifti-2",
            ImageKind::Nrrd => "nrrd",
        }
    }

    /// The family a client names: `nifti` or `nrrd`.
    pub fn format(self) -> ImageFormat {
        match self {
            ImageKind::Nrrd => ImageFormat::Nrrd,
            _ => ImageFormat::Nifti,
        }
    }
}

/// An image format as a client names it (`?format=nifti|nrrd`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFormat {
    Nifti,
    Nrrd,
}

impl ImageFormat {
    /// `nifti` (also `nii`, `nifti1`, `nifti2`, `nifti-1`, `nifti-2`) or `nrrd`.
    pub fn from_name(name: &str) -> Option<ImageFormat> {
        match name.to_ascii_lowercase().as_str() {
            "nifti" | "nii" | "nifti1" | "nifti2" | "nifti-1" | "nifti-2" => {
                Some(ImageFormat::Nifti)
            }
            "nrrd" => Some(ImageFormat::Nrrd),
            _ => None,
        }
    }

    /// `application/x-nifti` (and `application/x-nifti-gz`, `image/x-nifti`), `application/x-nrrd`
    /// (and `image/x-nrrd`, `application/nrrd`); parameters after `;` are ignored.
    pub fn from_content_type(content_type: &str) -> Option<ImageFormat> {
        let essence = content_type.split(';').next()?.trim().to_ascii_lowercase();
        match essence.as_str() {
            "application/x-nifti"
            | "application/x-nifti-gz"
            | "image/x-nifti"
            | "application/nifti" => Some(ImageFormat::Nifti),
            "application/x-nrrd" | "image/x-nrrd" | "application/nrrd" => Some(ImageFormat::Nrrd),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ImageFormat::Nifti => "nifti",
            ImageFormat::Nrrd => "nrrd",
        }
    }
}

/// The gzip magic.
fn is_gzip(bytes: &[u8]) -> bool {
    bytes.len() >= 2 && bytes[0] == 0x1f && bytes[1] == 0x8b
}

/// The image format of `bytes`, from their first bytes (a gzip file is opened just far enough
/// to see its header); `None` for anything else (a mesh, say).
pub fn detect(bytes: &[u8]) -> Option<ImageFormat> {
    if nrrd::sniff(bytes) {
        return Some(ImageFormat::Nrrd);
    }
    if nifti::sniff(bytes).is_some() {
        return Some(ImageFormat::Nifti);
    }
    if is_gzip(bytes) {
        use std::io::Read;
        let mut head = Vec::with_capacity(nifti::NIFTI2_HEADER);
        let mut gz = flate2::read::MultiGzDecoder::new(bytes).take(nifti::NIFTI2_HEADER as u64);
        // A corrupt stream still names its intent by the gzip magic: call it NIfTI and let
        // the reader say what is wrong.
        let _ = gz.read_to_end(&mut head);
        if nrrd::sniff(&head) {
            return None; // a gzipped .nrrd file as a whole is not a format anyone writes
        }
        return Some(ImageFormat::Nifti);
    }
    None
}

/// The header fields surface extraction uses, whatever the format.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    pub kind: ImageKind,
    /// Whether the voxels (NIfTI: the whole file) were gzip-compressed.
    pub compressed: bool,
    /// Voxels along the three spatial axes.
    pub dims: [usize; 3],
    /// Values per voxel (an NRRD layer axis, Slicer's overlapping segments); 1 otherwise.
    pub components: usize,
    pub scalar: Scalar,
    pub big_endian: bool,
    /// Voxel index to world mm.
    pub affine: Affine,
    pub frame: Frame,
    /// NIfTI's `scl_slope`, `scl_inter` when they change the values.
    pub scaling: Option<(f64, f64)>,
}

/// Size limits, checked against the header before anything is allocated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageLimits {
    /// Most voxels (413 beyond, in the service).
    pub max_voxels: u64,
    /// Most bytes of decoded voxel data (voxels x values x bytes per value); the decompressor
    /// stops there, so a gzip bomb never fills memory.
    pub max_bytes: u64,
}

impl ImageLimits {
    /// 512 x 512 x 1024 voxels.
    pub const DEFAULT_MAX_VOXELS: u64 = 512 * 512 * 1024;
}

impl Default for ImageLimits {
    fn default() -> Self {
        Self {
            max_voxels: Self::DEFAULT_MAX_VOXELS,
            max_bytes: 8 * Self::DEFAULT_MAX_VOXELS,
        }
    }
}

/// Which voxels become the surface.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MaskOptions {
    /// Only this label value; `None`: every non-zero voxel.
    pub label: Option<f64>,
    /// Gaussian smoothing of the mask before extraction, standard deviation in mm (0: none).
    pub smooth_mm: f64,
}

/// What the upload report says about the image a surface came from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImageInfo {
    /// `nifti-1`, `nifti-2` or `nrrd`.
    pub format: String,
    /// Whether the file (NIfTI) or its data (NRRD) was gzip-compressed.
    pub compressed: bool,
    /// Voxel value type (`uint8`, `int16`, `float32`, ...).
    pub datatype: String,
    /// Voxels along i, j, k.
    pub dimensions: [usize; 3],
    /// Voxel size along i, j, k, mm.
    pub spacing: [f64; 3],
    /// The label taken; `null`: every non-zero voxel.
    pub label: Option<f64>,
    /// Non-zero label values present (ascending; at most 64).
    pub labels: Vec<f64>,
    /// Voxels with the chosen label (or non-zero).
    pub voxels: u64,
    /// Voxels enclosed by the kept surface (its component, cavities filled, after smoothing).
    pub component_voxels: u64,
    /// Closed surfaces found before the largest was kept.
    pub components: usize,
    /// Gaussian smoothing applied to the mask, mm (0: none).
    pub smooth_mm: f64,
    /// The world frame of the vertices and where the transform came from.
    pub frame: Frame,
    /// Voxel index (i, j, k, 1) to world mm, 3 rows of 4.
    pub affine: [[f64; 4]; 3],
    /// SHA-256 of the image file as uploaded (hex); filled in by the service.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sha256: Option<String>,
    /// Size of the image file as uploaded; filled in by the service.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bytes: Option<u64>,
}

/// A label image decoded into its mask.
#[derive(Debug, Clone)]
pub struct LabelMask {
    pub header: Header,
    pub mask: Mask,
    pub labels: LabelTally,
}

/// Reads `bytes` as `format` (detected when `None`) and selects `label`'s voxels.
pub fn read_mask(
    bytes: &[u8],
    format: Option<ImageFormat>,
    label: Option<f64>,
    limits: &ImageLimits,
) -> Result<LabelMask, ImageError> {
    let format = match format {
        Some(f) => f,
        None => detect(bytes).ok_or(ImageError::NotAnImage)?,
    };
    let select = decode::Select { label };
    let d = match format {
        ImageFormat::Nifti => decode::read_nifti(bytes, is_gzip(bytes), limits, select)?,
        ImageFormat::Nrrd => decode::read_nrrd(bytes, limits, select)?,
    };
    Ok(LabelMask {
        header: d.header,
        mask: d.mask,
        labels: d.labels,
    })
}

/// A surface extracted from a label image, with the report of where it came from.
#[derive(Debug, Clone)]
pub struct ImageSurface {
    pub mesh: Mesh,
    pub info: ImageInfo,
}

/// The whole chain: read, select, smooth, extract (largest component, world mm).
pub fn surface_from_image(
    bytes: &[u8],
    format: Option<ImageFormat>,
    options: &MaskOptions,
    limits: &ImageLimits,
) -> Result<ImageSurface, ImageError> {
    if let Some(l) = options.label
        && !l.is_finite()
    {
        return Err(ImageError::BadOption(format!("label {l} is not a number")));
    }
    if !(options.smooth_mm >= 0.0) {
        return Err(ImageError::BadOption(format!(
            "smooth {} mm must be zero or positive",
            options.smooth_mm
        )));
    }
    let LabelMask {
        header,
        mask,
        labels,
    } = read_mask(bytes, format, options.label, limits)?;
    let voxels = mask.count();
    let empty = || ImageError::EmptyLabel {
        label: options.label,
        labels: labels.sorted(),
    };
    if voxels == 0 {
        return Err(empty());
    }
    let spacing = header.affine.spacing();
    let mask = mask::smooth(&mask, spacing, options.smooth_mm)?;
    let ex = extract(&mask, &header.affine).ok_or_else(empty)?;
    let info = ImageInfo {
        format: header.kind.name().to_string(),
        compressed: header.compressed,
        datatype: header.scalar.name().to_string(),
        dimensions: header.dims,
        spacing,
        label: options.label,
        labels: labels.sorted(),
        voxels,
        component_voxels: ex.kept_voxels,
        components: ex.components,
        smooth_mm: options.smooth_mm,
        frame: header.frame.clone(),
        affine: header.affine.0,
        sha256: None,
        bytes: None,
    };
    Ok(ImageSurface {
        mesh: ex.mesh,
        info,
    })
}
