//! `/v1/meshes`: upload (raw or multipart, streamed to disk, deduplicated by content), list,
//! show, delete, download converted, and the `report` job. Handlers validate, read or
//! enqueue, and map; parsing and measuring run on blocking threads in `mesh_files`.

use axum::Json;
use axum::body::Body;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{FromRequest, Multipart, Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::{ApiError, Problem, blocking};
use super::image_upload::ImageDto;
use super::jobs::JobDto;
use super::tenant::Tenant;
use super::upload::spool;
use crate::mesh::io::{Encoding, Format};
use crate::service::app::AppState;
use crate::service::jobs::report::{ReportJob, ReportPayload};
use crate::service::mesh_files::{self, OutFormat, Units};
use crate::service::store::meshes::MeshRecord;
use crate::service::store::{self, Cursor, now_ms, to_datetime};

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(upload_mesh, list_meshes))
        .routes(routes!(get_mesh, delete_mesh))
        .routes(routes!(mesh_file))
        .routes(routes!(mesh_report))
}

/// One boundary loop: vertex count and length (mm).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct BoundaryLoop {
    pub vertices: usize,
    pub length: f64,
}

/// Axis-aligned bounding box (mm).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct Bbox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// A stored mesh and its report (SPEC 1.1); lengths in mm, area in mm^2.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct MeshDto {
    pub id: String,
    pub name: Option<String>,
    /// The format the upload was read as: `obj`, `stl`, `ply` or `vtk`; for a label image
    /// `nifti-1`, `nifti-2` or `nrrd`.
    pub format: String,
    /// SHA-256 of the uploaded bytes (hex).
    pub sha256: String,
    /// Size of the uploaded file.
    pub bytes: i64,
    /// Units of the uploaded file; the report is in mm.
    pub units: String,
    pub vertices: usize,
    pub faces: usize,
    pub components: usize,
    /// Longest first.
    pub boundary_loops: Vec<BoundaryLoop>,
    pub non_manifold_edges: usize,
    pub non_manifold_vertices: usize,
    pub degenerate_faces: usize,
    pub duplicate_vertices: usize,
    pub bbox: Bbox,
    pub area: f64,
    pub created_at: chrono::DateTime<chrono::Utc>,
    /// For a mesh extracted from a label image: the image (its `format`, `sha256` and `bytes`
    /// are then those of the image file; the surface downloads as PLY by default).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub image: Option<ImageDto>,
}

impl From<MeshRecord> for MeshDto {
    fn from(m: MeshRecord) -> MeshDto {
        let r = m.report;
        // An extracted surface shows the image it came from, as uploaded.
        let (format, sha256, bytes) = match &r.image {
            Some(i) => (
                i.format.clone(),
                i.sha256.clone().unwrap_or(m.sha256),
                i.bytes
                    .map_or(m.bytes, |b| i64::try_from(b).unwrap_or(i64::MAX)),
            ),
            None => (m.format, m.sha256, m.bytes),
        };
        MeshDto {
            id: m.id,
            name: m.name,
            format,
            sha256,
            bytes,
            units: m.units,
            vertices: r.vertices,
            faces: r.faces,
            components: r.components,
            boundary_loops: r
                .boundary_loops
                .into_iter()
                .map(|l| BoundaryLoop {
                    vertices: l.vertices,
                    length: l.length,
                })
                .collect(),
            non_manifold_edges: r.non_manifold_edges,
            non_manifold_vertices: r.non_manifold_vertices,
            degenerate_faces: r.degenerate_faces,
            duplicate_vertices: r.duplicate_vertices,
            bbox: Bbox {
                min: r.bbox.min,
                max: r.bbox.max,
            },
            area: r.area,
            created_at: to_datetime(m.created_at),
            image: r.image.map(ImageDto::from),
        }
    }
}

/// A page of meshes.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct MeshList {
    pub items: Vec<MeshDto>,
    /// Pass as `cursor` for the next page; absent on the last page.
    pub next_cursor: Option<String>,
}

/// Query of an upload.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct UploadParams {
    /// A name to show with the mesh (1 to 200 characters).
    #[param(min_length = 1, max_length = 200, pattern = "\\S")]
    pub name: Option<String>,
    /// Units of the file: `mm` (default), `cm` or `m`; stored reports are in mm.
    #[param(value_type = Option<crate::service::api::validate::UnitsParam>)]
    pub units: Option<String>,
    /// `obj`, `stl`, `ply` or `vtk`, or a label image's `nifti` or `nrrd`; overrides the
    /// Content-Type and byte detection.
    #[param(value_type = Option<crate::service::api::validate::MeshInFormat>)]
    pub format: Option<String>,
    /// Label images: the label value whose surface to extract (default: every non-zero voxel).
    pub label: Option<f64>,
    /// Label images: Gaussian smoothing of the mask before extraction, standard deviation in
    /// mm (default 0: none; at most 8 voxels).
    pub smooth: Option<f64>,
}

/// Pagination of a list.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ListParams {
    /// Items per page, 1..=200 (default 50).
    #[param(minimum = 1, maximum = 200)]
    pub limit: Option<u32>,
    /// `next_cursor` of the previous page.
    #[param(
        pattern = "^-?[0-9]{1,18}_[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$"
    )]
    pub cursor: Option<String>,
}

/// Query of a download.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct FileParams {
    /// `obj`, `stl`, `ply`, `vtk` or `json`; default: the format uploaded.
    #[param(value_type = Option<crate::service::api::validate::MeshOutFormat>)]
    pub format: Option<String>,
    /// `binary` (default) or `ascii`, for STL and PLY.
    #[param(value_type = Option<crate::service::api::validate::EncodingParam>)]
    pub encoding: Option<String>,
}

/// The output of a download from its `format` and `encoding` query values; `default` when no
/// format is given.
pub(crate) fn out_format(
    format: Option<&str>,
    encoding: Option<&str>,
    default: Format,
) -> Result<OutFormat, ApiError> {
    let encoding = match encoding {
        None | Some("binary") => Encoding::Binary,
        Some("ascii") => Encoding::Ascii,
        Some(e) => {
            return Err(ApiError::bad_request(
                "bad_encoding",
                format!("encoding must be ascii or binary, not `{e}`"),
            ));
        }
    };
    match format {
        None => Ok(OutFormat::File(default, encoding)),
        Some("json") => Ok(OutFormat::Json),
        Some(f) => super::validate::mesh_format(f)
            .map(|f| OutFormat::File(f, encoding))
            .ok_or_else(|| {
                ApiError::bad_request(
                    "bad_format",
                    format!("format must be obj, stl, ply, vtk or json, not `{f}`"),
                )
            }),
    }
}

/// A converted mesh download: the body with its Content-Type and a file name.
pub(crate) fn file_response(
    name: &str,
    body: Vec<u8>,
    content_type: &'static str,
    out: OutFormat,
) -> Response {
    let ext = match out {
        OutFormat::File(f, _) => f.name(),
        OutFormat::Json => "json",
    };
    let disposition = HeaderValue::from_str(&format!("attachment; filename=\"{name}.{ext}\""))
        .unwrap_or_else(|_| HeaderValue::from_static("attachment"));
    (
        [
            (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        Body::from(body),
    )
        .into_response()
}

/// Checks `limit` and decodes `cursor` of a list query.
pub(crate) fn page_params(
    limit: Option<u32>,
    cursor: Option<&str>,
) -> Result<(u32, Option<Cursor>), ApiError> {
    let limit = limit.unwrap_or(50);
    if !(1..=200).contains(&limit) {
        return Err(ApiError::bad_request(
            "bad_limit",
            format!("limit must be between 1 and 200, not {limit}"),
        ));
    }
    let cursor = match cursor {
        Some(c) => Some(Cursor::decode(c).ok_or_else(|| {
            ApiError::bad_request("bad_cursor", "cursor is not one this server returned")
        })?),
        None => None,
    };
    Ok((limit, cursor))
}

/// Ids are UUIDs; anything else cannot name a resource.
pub(crate) fn parse_id(
    what: &'static str,
    id: Result<Path<String>, PathRejection>,
) -> Result<String, ApiError> {
    let Path(id) = id?;
    uuid::Uuid::parse_str(&id)
        .map(|u| u.to_string())
        .map_err(|_| ApiError::not_found(what, id))
}

/// Upload a mesh.
///
/// The body is the file itself (Content-Type `model/stl`, `model/obj`, `application/x-ply`,
/// `application/vnd.vtk`, or anything with `?format=`, or bytes detection), or multipart form
/// data with the file in field `file`. The same bytes in the same units again answer 200 with
/// the existing mesh.
///
/// A segmentation label image (NIfTI-1/2 `.nii` or `.nii.gz`, `application/x-nifti`; NRRD
/// with raw, gzip or ASCII data, `application/x-nrrd`; or `?format=nifti|nrrd`) is turned into
/// the surface of `?label=` (default: every non-zero voxel), the largest component, in world mm
/// of the frame the header names (`image.frame`); the report carries an `image` object.
#[utoipa::path(post, path = "/v1/meshes", tag = "meshes", params(UploadParams),
    request_body(description = "The mesh file, or multipart with field `file`",
        content(
            (Vec<u8> = "model/stl"), (Vec<u8> = "model/obj"), (Vec<u8> = "application/x-ply"),
            (Vec<u8> = "application/vnd.vtk"), (Vec<u8> = "application/x-nifti"),
            (Vec<u8> = "application/x-nrrd"), (Vec<u8> = "application/octet-stream"),
            ("multipart/form-data"))),
    responses(
        (status = 201, description = "Stored", body = MeshDto),
        (status = 200, description = "These bytes were stored before", body = MeshDto),
        (status = 400, description = "Unreadable file", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Larger than the upload limit (or the image voxel limit)", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Format not recognised", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Not a usable mesh (no faces, NaN, bad index, over the face limit), or an image with an unsupported datatype, zero size, unusable transform or empty label", body = Problem, content_type = "application/problem+json")))]
async fn upload_mesh(
    State(st): State<AppState>,
    tenant: Tenant,
    query: Result<Query<UploadParams>, QueryRejection>,
    headers: HeaderMap,
    request: Request,
) -> Result<Response, ApiError> {
    let Query(q) = query?;
    let (stored, created) = ingest(&st, &tenant, q, &headers, request).await?;
    let status = if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, location(&stored.id), Json(MeshDto::from(stored))).into_response())
}

/// Stores an upload as a mesh of `tenant` (raw body or multipart field `file`, streamed with the
/// size limit, parsed and measured off the runtime): the stored row and whether it is new (the
/// same bytes in the same units give the existing mesh). Shared by upload and raw-body fits.
pub(crate) async fn ingest(
    st: &AppState,
    tenant: &Tenant,
    q: UploadParams,
    headers: &HeaderMap,
    request: Request,
) -> Result<(MeshRecord, bool), ApiError> {
    ingest_checked(st, tenant, q, headers, request, &|_| Ok(())).await
}

/// A check of a parsed upload's report that runs before anything is stored (a raw-body fit's
/// memory budget): refused, the upload leaves no blob and no row.
pub(crate) type PreStoreCheck<'a> =
    &'a (dyn Fn(&crate::mesh::report::MeshReport) -> Result<(), ApiError> + Sync);

/// As [`ingest`], with `check` run on the parsed mesh's report before the blob and the row are
/// written (and on an existing mesh's report when the bytes are already stored).
pub(crate) async fn ingest_checked(
    st: &AppState,
    tenant: &Tenant,
    q: UploadParams,
    headers: &HeaderMap,
    request: Request,
    check: PreStoreCheck<'_>,
) -> Result<(MeshRecord, bool), ApiError> {
    if let Some(name) = &q.name {
        super::validate::name(name)?;
    }
    let units = match q.units.as_deref() {
        None => Units::Mm,
        Some(u) => Some(u)
            .filter(|u| ["mm", "cm", "m"].contains(u))
            .and_then(Units::parse)
            .ok_or_else(|| {
                ApiError::bad_request("bad_units", format!("units must be mm, cm or m, not `{u}`"))
            })?,
    };
    let named_image = q
        .format
        .as_deref()
        .and_then(crate::mesh::image::ImageFormat::from_name);
    let format = match q.format.as_deref() {
        None => None,
        Some(_) if named_image.is_some() => None,
        Some(f) => Some(super::validate::mesh_format(f).ok_or_else(|| {
            ApiError::bad_request(
                "bad_format",
                format!("format must be obj, stl, ply, vtk, nifti or nrrd, not `{f}`"),
            )
        })?),
    };
    let limit = st.config.max_upload_bytes;
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    let is_multipart = content_type.as_deref().is_some_and(|c| {
        c.trim_start()
            .to_ascii_lowercase()
            .starts_with("multipart/form-data")
    });
    // Refuse early what announces itself as too big, before reading a byte; multipart framing
    // gets a little room above the limit, the file inside is still held to it.
    let framing = if is_multipart { 64 * 1024 } else { 0 };
    if declared.is_some_and(|n| n > limit + framing) {
        return Err(ApiError::PayloadTooLarge { limit });
    }
    let spool_dir = st.config.spool_dir();
    let (spooled, hint) = if is_multipart {
        let mut form = Multipart::from_request(request, st).await?;
        let mut found = None;
        while let Some(field) = form.next_field().await.map_err(multipart_error(limit))? {
            if field.name() != Some("file") {
                continue;
            }
            let hint = field.content_type().map(str::to_string);
            let s = spool(&spool_dir, limit, Box::pin(field), multipart_error(limit)).await?;
            found = Some((s, hint));
            break;
        }
        found.ok_or_else(|| {
            ApiError::bad_request("missing_file", "multipart upload has no field named `file`")
        })?
    } else {
        let stream = Box::pin(request.into_body().into_data_stream());
        let s = spool(&spool_dir, limit, stream, |e| {
            ApiError::bad_request("bad_body", format!("reading the body failed: {e}"))
        })
        .await?;
        (s, content_type)
    };

    if let Some(existing) =
        store::meshes::find_by_hash(&st.db, tenant.id(), &spooled.sha256, units.name()).await?
    {
        check(&existing.report)?;
        return Ok((existing, false));
    }
    let bytes = spooled.read().await?;
    // A label image (named, by Content-Type, or by its bytes) becomes its extracted surface.
    if format.is_none()
        && let Some(image) =
            super::image_upload::image_format(q.format.as_deref(), hint.as_deref(), &bytes)
    {
        let options = super::image_upload::mask_options(q.label, q.smooth);
        let (sha, len) = (spooled.sha256.clone(), spooled.len);
        return super::image_upload::ingest_image(
            st, tenant, q.name, image, options, bytes, sha, len, check,
        )
        .await;
    }
    let limits = st.config.read_limits();
    let parse_bytes = bytes.clone();
    let parsed = blocking(&st.cpu_slots, "parsing the upload", move || {
        mesh_files::parse_upload(&parse_bytes, format, hint.as_deref(), units, &limits)
            .map_err(ApiError::from)
    })
    .await?;
    check(&parsed.report)?;

    // Blob first, then the row that refers to it: a crash in between leaves an unreferenced
    // blob (harmless, content-addressed), never a row without its file.
    let _shared = st.blobs.lock_mesh(&spooled.sha256).await;
    st.blobs.put_mesh(&spooled.sha256, bytes.clone()).await?;
    let record = MeshRecord {
        id: uuid::Uuid::new_v4().to_string(),
        tenant_id: tenant.id().to_string(),
        name: q.name,
        format: parsed.format.name().to_string(),
        sha256: spooled.sha256.clone(),
        bytes: i64::try_from(spooled.len).unwrap_or(i64::MAX),
        units: units.name().to_string(),
        report: parsed.report,
        created_at: now_ms(),
    };
    let stored = store::meshes::insert_or_get(&st.db, &record).await?;
    // Another process may have removed the blob between the put and the insert.
    st.blobs.ensure_mesh(&spooled.sha256, bytes).await?;
    Ok(stored)
}

fn location(id: &str) -> [(header::HeaderName, HeaderValue); 1] {
    let value = HeaderValue::from_str(&format!("/v1/meshes/{id}"))
        .unwrap_or_else(|_| HeaderValue::from_static("/v1/meshes"));
    [(header::LOCATION, value)]
}

/// A multipart error is either the body limit (413) or broken framing (400).
fn multipart_error(
    limit: u64,
) -> impl Fn(axum::extract::multipart::MultipartError) -> ApiError + Copy {
    move |e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::PayloadTooLarge { limit }
        } else {
            ApiError::from(e)
        }
    }
}

/// List meshes, newest first.
#[utoipa::path(get, path = "/v1/meshes", tag = "meshes", params(ListParams),
    responses(
        (status = 200, description = "A page of meshes", body = MeshList),
        (status = 400, description = "Bad limit or cursor", body = Problem, content_type = "application/problem+json")))]
async fn list_meshes(
    State(st): State<AppState>,
    tenant: Tenant,
    query: Result<Query<ListParams>, QueryRejection>,
) -> Result<Json<MeshList>, ApiError> {
    let Query(q) = query?;
    let (limit, cursor) = page_params(q.limit, q.cursor.as_deref())?;
    let page = store::meshes::list(&st.db, tenant.id(), limit, cursor.as_ref()).await?;
    Ok(Json(MeshList {
        items: page.items.into_iter().map(MeshDto::from).collect(),
        next_cursor: page.next_cursor.map(|c| c.encode()),
    }))
}

/// Show one mesh.
#[utoipa::path(get, path = "/v1/meshes/{id}", tag = "meshes",
    params(("id" = String, Path, description = "Mesh id")),
    responses(
        (status = 200, description = "The mesh", body = MeshDto),
        (status = 404, description = "No such mesh", body = Problem, content_type = "application/problem+json")))]
async fn get_mesh(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<MeshDto>, ApiError> {
    let id = parse_id("mesh", id)?;
    let mesh = store::meshes::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("mesh", &id))?;
    Ok(Json(mesh.into()))
}

/// Delete a mesh (and its file, once no mesh refers to those bytes).
#[utoipa::path(delete, path = "/v1/meshes/{id}", tag = "meshes",
    params(("id" = String, Path, description = "Mesh id")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "No such mesh", body = Problem, content_type = "application/problem+json")))]
async fn delete_mesh(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let id = parse_id("mesh", id)?;
    let deleted = store::meshes::delete(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("mesh", &id))?;
    let _shared = st.blobs.lock_mesh(&deleted.sha256).await;
    st.blobs
        .delete_mesh_unreferenced(&deleted.sha256, || {
            store::meshes::count_by_hash(&st.db, &deleted.sha256)
        })
        .await?;
    Ok(StatusCode::NO_CONTENT)
}

/// Download a mesh, converted on the fly (in mm).
#[utoipa::path(get, path = "/v1/meshes/{id}/file", tag = "meshes",
    params(("id" = String, Path, description = "Mesh id"), FileParams),
    responses(
        (status = 200, description = "The mesh file, or `{vertices, faces}` for json",
            content((Vec<u8> = "model/obj"), (Vec<u8> = "model/stl"), (Vec<u8> = "application/x-ply"),
                (Vec<u8> = "application/vnd.vtk"), ("application/json"))),
        (status = 400, description = "Unknown format or encoding", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such mesh", body = Problem, content_type = "application/problem+json")))]
async fn mesh_file(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
    query: Result<Query<FileParams>, QueryRejection>,
) -> Result<Response, ApiError> {
    let id = parse_id("mesh", id)?;
    let Query(q) = query?;
    let mesh = store::meshes::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("mesh", &id))?;
    let stored_format = Format::from_name(&mesh.format)
        .ok_or_else(|| ApiError::Internal(format!("mesh {id} has format `{}`", mesh.format)))?;
    let out = out_format(q.format.as_deref(), q.encoding.as_deref(), stored_format)?;
    let bytes = st
        .blobs
        .get_mesh(&mesh.sha256)
        .await?
        .ok_or_else(|| ApiError::Internal(format!("the file of mesh {id} is missing")))?;
    let units = Units::parse(&mesh.units).unwrap_or_default();
    let limits = st.config.read_limits();
    let stored_id = id.clone();
    let (body, content_type) = blocking(&st.cpu_slots, "converting the mesh", move || {
        mesh_files::load_stored(&bytes, stored_format, units, &limits)
            .map(|m| mesh_files::render(&m, out))
            // The bytes parsed on upload; failing now means the stored data changed under us.
            .map_err(|e| {
                ApiError::Internal(format!("stored mesh {stored_id} no longer parses: {e}"))
            })
    })
    .await?;
    Ok(file_response(&id, body, content_type, out))
}

/// Recompute the mesh's report in the background.
#[utoipa::path(post, path = "/v1/meshes/{id}/report", tag = "meshes",
    params(("id" = String, Path, description = "Mesh id")),
    responses(
        (status = 202, description = "Queued; follow `Location`", body = JobDto,
            headers(("Location" = String, description = "/v1/jobs/{id}"))),
        (status = 404, description = "No such mesh", body = Problem, content_type = "application/problem+json")))]
async fn mesh_report(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    let id = parse_id("mesh", id)?;
    store::meshes::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("mesh", &id))?;
    let job = crate::service::jobs::enqueue::<ReportJob>(
        &st,
        tenant.id(),
        &ReportPayload { mesh_id: id },
    )
    .await?;
    Ok(super::jobs::accepted(job))
}
