//! Label images on `POST /v1/meshes`: recognising one (`?format=nifti|nrrd`, the Content-Type,
//! or the bytes), extracting its surface off the runtime, and storing that surface as a mesh.
//!
//! The stored blob is the extracted surface as binary PLY (double coordinates, exact), so jobs
//! and downloads read it like any uploaded mesh; the row's `sha256` is that PLY's, which also
//! makes the same image with the same label and smoothing the same mesh. The image's own hash
//! and size are in the report's `image` object, and the mesh DTO shows them.

use bytes::Bytes;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use utoipa::ToSchema;

use super::error::{ApiError, blocking};
use super::tenant::Tenant;
use crate::mesh::image::{self, ImageFormat, ImageInfo, MaskOptions};
use crate::mesh::io::{self as mesh_io, Encoding, Format};
use crate::mesh::report::measure;
use crate::service::app::AppState;
use crate::service::auth::hex;
use crate::service::store::meshes::MeshRecord;
use crate::service::store::{self, now_ms};

/// The label image a mesh was extracted from (absent for uploaded meshes).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ImageDto {
    /// `nifti-1`, `nifti-2` or `nrrd`.
    pub format: String,
    /// Whether the file (NIfTI) or its data (NRRD) was gzip-compressed.
    pub compressed: bool,
    /// Voxel value type (`uint8`, `int16`, `float32`, ...).
    pub datatype: String,
    /// Voxels along i, j, k.
    pub dimensions: [usize; 3],
    /// Voxel size along i, j, k (mm).
    pub spacing: [f64; 3],
    /// The label taken; absent: every non-zero voxel.
    pub label: Option<f64>,
    /// Non-zero label values in the image (ascending, at most 64).
    pub labels: Vec<f64>,
    /// Voxels with the chosen label (or non-zero).
    pub voxels: u64,
    /// Voxels enclosed by the kept surface (its component, cavities filled, after smoothing).
    pub component_voxels: u64,
    /// Closed surfaces found; the largest is kept.
    pub components: usize,
    /// Gaussian smoothing of the mask (mm; 0: none).
    pub smooth_mm: f64,
    /// The world frame of the vertices: `space` (`RAS`, `LPS`, another NRRD space, or
    /// `unknown`), `source` (`sform`, `qform`, `pixdim`, `space directions`, `spacings`) and,
    /// for NIfTI, the xform `code`.
    pub frame: FrameDto,
    /// Voxel index (i, j, k, 1) to world mm: 3 rows of 4.
    pub affine: [[f64; 4]; 3],
}

/// See `ImageDto::frame`.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct FrameDto {
    pub space: String,
    pub source: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub code: Option<String>,
}

impl From<ImageInfo> for ImageDto {
    fn from(i: ImageInfo) -> ImageDto {
        ImageDto {
            format: i.format,
            compressed: i.compressed,
            datatype: i.datatype,
            dimensions: i.dimensions,
            spacing: i.spacing,
            label: i.label,
            labels: i.labels,
            voxels: i.voxels,
            component_voxels: i.component_voxels,
            components: i.components,
            smooth_mm: i.smooth_mm,
            frame: FrameDto {
                space: i.frame.space,
                source: i.frame.source,
                code: i.frame.code,
            },
            affine: i.affine,
        }
    }
}

/// The image format an upload names or has: `?format=` first, then the Content-Type, then the
/// bytes. `None`: not an image (a mesh reader takes it).
pub(crate) fn image_format(
    format: Option<&str>,
    content_type: Option<&str>,
    bytes: &[u8],
) -> Option<ImageFormat> {
    if let Some(f) = format {
        return ImageFormat::from_name(f);
    }
    if let Some(ct) = content_type {
        if let Some(f) = ImageFormat::from_content_type(ct) {
            return Some(f);
        }
        if Format::from_content_type(ct).is_some() {
            return None;
        }
    }
    image::detect(bytes)
}

/// The upload's mask options from `?label=&smooth=`.
pub(crate) fn mask_options(label: Option<f64>, smooth: Option<f64>) -> MaskOptions {
    MaskOptions {
        label,
        smooth_mm: smooth.unwrap_or(0.0),
    }
}

/// Extracts the surface of an uploaded label image and stores it as a mesh of `tenant`: the
/// row and whether it is new.
pub(crate) async fn ingest_image(
    st: &AppState,
    tenant: &Tenant,
    name: Option<String>,
    format: ImageFormat,
    options: MaskOptions,
    bytes: Bytes,
    image_sha256: String,
    image_bytes: u64,
    check: super::meshes::PreStoreCheck<'_>,
) -> Result<(MeshRecord, bool), ApiError> {
    let limits = st.config.image_limits();
    let max_faces = st.config.max_faces;
    let (ply, report) = blocking(&st.cpu_slots, "extracting the surface", move || {
        let surface = image::surface_from_image(&bytes, Some(format), &options, &limits)?;
        if surface.mesh.n_faces() > max_faces {
            return Err(ApiError::unprocessable(
                "too_many_faces",
                format!(
                    "the extracted surface has {} faces, more than the limit of {max_faces}; \
                     choose a label or smooth the mask",
                    surface.mesh.n_faces()
                ),
            ));
        }
        let ply = mesh_io::write(&surface.mesh, Format::Ply, Encoding::Binary);
        let mut report = measure(&surface.mesh);
        let mut info = surface.info;
        info.sha256 = Some(image_sha256);
        info.bytes = Some(image_bytes);
        report.image = Some(info);
        Ok((Bytes::from(ply), report))
    })
    .await?;
    check(&report)?;

    let sha256 = hex(&Sha256::digest(&ply));
    if let Some(existing) = store::meshes::find_by_hash(&st.db, tenant.id(), &sha256, "mm").await? {
        return Ok((existing, false));
    }
    let len = ply.len();
    let _shared = st.blobs.lock_mesh(&sha256).await;
    st.blobs.put_mesh(&sha256, ply.clone()).await?;
    let record = MeshRecord {
        id: uuid::Uuid::new_v4().to_string(),
        tenant_id: tenant.id().to_string(),
        name,
        format: Format::Ply.name().to_string(),
        sha256,
        bytes: len as i64,
        units: "mm".to_string(),
        report,
        created_at: now_ms(),
    };
    let stored = store::meshes::insert_or_get(&st.db, &record).await?;
    // Another process may have removed the blob between the put and the insert.
    let sha256 = stored.0.sha256.clone();
    st.blobs.ensure_mesh(&sha256, ply).await?;
    Ok(stored)
}
