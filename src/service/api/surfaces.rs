//! `/v1/surfaces` and `POST /v1/meshes/{id}/preprocess`: queue the SPEC 1.2 chain for a mesh,
//! then read the surface (stage table, fit figures, generatrix) and download it or any stage's
//! mesh, converted on the fly.

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::response::Response;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::{ApiError, Problem, blocking};
use super::jobs::JobDto;
use super::meshes::{file_response, out_format, page_params, parse_id};
use super::tenant::Tenant;
use crate::mesh::Mesh;
use crate::mesh::io::{self, Format, ReadLimits};
use crate::preprocess::{PreprocessOptions, Stage};
use crate::service::app::AppState;
use crate::service::jobs::budget;
use crate::service::jobs::preprocess::{PreprocessJob, PreprocessPayload};
use crate::service::mesh_files;
use crate::service::store::surfaces::{self, SurfaceRecord, SurfaceSummary};
use crate::service::store::{self, to_datetime};
use crate::spline::BSplineSurface;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(preprocess_mesh))
        .routes(routes!(list_surfaces))
        .routes(routes!(get_surface))
        .routes(routes!(surface_file))
}

/// One row of the stages table (the paper's Table 1, measured).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct StageDto {
    pub name: String,
    pub vertices: usize,
    pub faces: usize,
    pub seconds: f64,
}

/// The cut line of the tube (paper 3.2.2).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct GeneratrixDto {
    /// Index of the seed vertex A in the aligned mesh.
    pub seed_vertex: usize,
    /// Seed point A in the aligned frame (mm).
    pub seed_point: [f64; 3],
    pub vertices: usize,
    pub length_mm: f64,
}

/// A preprocessed surface (SPEC 2): stage table, fit distances (mm), parametrization quality.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct SurfaceDto {
    pub id: String,
    pub mesh_id: String,
    pub job_id: String,
    pub stages: Vec<StageDto>,
    /// RMS distance from the fitted surface to the preprocessed (aligned) mesh, mm.
    pub fit_rms_mm: f64,
    /// Largest distance from the fitted surface to the preprocessed mesh, mm.
    pub fit_max_mm: f64,
    /// L2 stretch of the parametrization (1 is isometric up to scale).
    pub stretch: f64,
    /// Parameter triangles with non-positive area (always 0 for a stored surface).
    pub flipped_triangles: usize,
    pub generatrix: GeneratrixDto,
    /// B-spline control net size [nu, nv].
    pub control_points: [usize; 2],
    /// B-spline degrees [pu, pv].
    pub degree: [usize; 2],
    /// Regular sampling grid [nu, nv] the surface was fitted to.
    pub grid: [usize; 2],
    /// Stage meshes available as `?stage=`.
    pub stage_meshes: Vec<String>,
    /// Every preprocessing option, defaults filled in.
    #[schema(value_type = Object)]
    pub options: serde_json::Value,
    /// Each stage's full report (repair, holes, trim, smooth, decimate, align, param, fit).
    #[schema(value_type = Object)]
    pub report: serde_json::Value,
    pub created_at: chrono::DateTime<chrono::Utc>,
}

impl TryFrom<SurfaceRecord> for SurfaceDto {
    type Error = ApiError;
    fn try_from(r: SurfaceRecord) -> Result<Self, ApiError> {
        let s: SurfaceSummary = serde_json::from_value(r.summary)
            .map_err(|e| ApiError::Internal(format!("surface {} summary: {e}", r.id)))?;
        Ok(SurfaceDto {
            id: r.id,
            mesh_id: r.mesh_id,
            job_id: r.job_id,
            stages: s
                .stages
                .into_iter()
                .map(|x| StageDto {
                    name: x.name,
                    vertices: x.vertices,
                    faces: x.faces,
                    seconds: x.seconds,
                })
                .collect(),
            fit_rms_mm: s.fit_rms_mm,
            fit_max_mm: s.fit_max_mm,
            stretch: s.stretch,
            flipped_triangles: s.flipped_triangles,
            generatrix: GeneratrixDto {
                seed_vertex: s.generatrix.seed_vertex,
                seed_point: s.generatrix.seed_point,
                vertices: s.generatrix.vertices,
                length_mm: s.generatrix.length_mm,
            },
            control_points: s.control_points,
            degree: s.degree,
            grid: s.grid,
            stage_meshes: s.stage_meshes,
            options: s.options,
            report: s.report,
            created_at: to_datetime(r.created_at),
        })
    }
}

/// A page of surfaces.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct SurfaceList {
    pub items: Vec<SurfaceDto>,
    pub next_cursor: Option<String>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct SurfaceListParams {
    /// Only the surfaces of this mesh.
    pub mesh_id: Option<String>,
    /// Items per page, 1..=200 (default 50).
    #[param(minimum = 1, maximum = 200)]
    pub limit: Option<u32>,
    /// `next_cursor` of the previous page.
    #[param(
        pattern = "^-?[0-9]{1,18}_[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$"
    )]
    pub cursor: Option<String>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct SurfaceFileParams {
    /// `obj`, `stl`, `ply`, `vtk` or `json` (default `ply`).
    #[param(value_type = Option<crate::service::api::validate::MeshOutFormat>)]
    pub format: Option<String>,
    /// `binary` (default) or `ascii`, for STL and PLY.
    #[param(value_type = Option<crate::service::api::validate::EncodingParam>)]
    pub encoding: Option<String>,
    /// A stage's mesh instead of the fitted surface: `repaired`, `filled`, `trimmed`, `smoothed`,
    /// `decimated`, `aligned`, `parametrization`, `sampled`, `fitted`.
    #[param(value_type = Option<crate::service::api::validate::StageParam>)]
    pub stage: Option<String>,
    /// Samples per direction of the fitted surface's triangle mesh (default: the grid, 2..=401).
    #[param(value_type = Option<u32>, minimum = 2, maximum = 401)]
    pub resolution: Option<usize>,
}

/// Queue preprocessing of a mesh (SPEC 1.2). The body is the options object, every field
/// optional; an empty body takes every default.
#[utoipa::path(post, path = "/v1/meshes/{id}/preprocess", tag = "surfaces",
    params(("id" = String, Path, description = "Mesh id")),
    request_body(content = super::validate::PreprocessOptionsDoc, description = "Preprocessing options (repair, holes, trim, smooth, decimate, align, param, grid, fit); all defaulted", content_type = "application/json"),
    responses(
        (status = 202, description = "Queued; follow `Location`. The job's result is `{surface_id}`", body = JobDto,
            headers(("Location" = String, description = "/v1/jobs/{id}"))),
        (status = 400, description = "Options are not valid JSON or name an unknown field", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such mesh", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "The job's estimated memory is beyond the per-job budget", body = Problem, content_type = "application/problem+json")))]
async fn preprocess_mesh(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
    body: Bytes,
) -> Result<Response, ApiError> {
    let id = parse_id("mesh", id)?;
    let options: PreprocessOptions = if body.iter().all(|b| b.is_ascii_whitespace()) {
        PreprocessOptions::default()
    } else {
        serde_json::from_slice(&body)
            .map_err(|e| ApiError::bad_request("bad_options", format!("preprocess options: {e}")))?
    };
    let mesh = store::meshes::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("mesh", &id))?;
    super::validate::preprocess(&options, st.config.max_faces)?;
    budget::check(
        "this preprocessing",
        budget::preprocess_bytes(budget::MeshSize::of(&mesh), &options),
        st.config.job_memory_bytes,
    )?;
    let payload = PreprocessPayload {
        mesh_id: id,
        surface_id: uuid::Uuid::new_v4().to_string(),
        options,
        training: None,
    };
    let job = crate::service::jobs::enqueue::<PreprocessJob>(&st, tenant.id(), &payload).await?;
    Ok(super::jobs::accepted(job))
}

/// List surfaces, newest first.
#[utoipa::path(get, path = "/v1/surfaces", tag = "surfaces", params(SurfaceListParams),
    responses(
        (status = 200, description = "A page of surfaces", body = SurfaceList),
        (status = 400, description = "Bad limit or cursor", body = Problem, content_type = "application/problem+json")))]
async fn list_surfaces(
    State(st): State<AppState>,
    tenant: Tenant,
    query: Result<Query<SurfaceListParams>, QueryRejection>,
) -> Result<Json<SurfaceList>, ApiError> {
    let Query(q) = query?;
    let (limit, cursor) = page_params(q.limit, q.cursor.as_deref())?;
    let page = surfaces::list(
        &st.db,
        tenant.id(),
        q.mesh_id.as_deref(),
        limit,
        cursor.as_ref(),
    )
    .await?;
    Ok(Json(SurfaceList {
        items: page
            .items
            .into_iter()
            .map(SurfaceDto::try_from)
            .collect::<Result<_, _>>()?,
        next_cursor: page.next_cursor.map(|c| c.encode()),
    }))
}

/// Show one surface.
#[utoipa::path(get, path = "/v1/surfaces/{id}", tag = "surfaces",
    params(("id" = String, Path, description = "Surface id")),
    responses(
        (status = 200, description = "The surface", body = SurfaceDto),
        (status = 404, description = "No such surface", body = Problem, content_type = "application/problem+json")))]
async fn get_surface(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<SurfaceDto>, ApiError> {
    let id = parse_id("surface", id)?;
    let r = surfaces::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("surface", &id))?;
    Ok(Json(SurfaceDto::try_from(r)?))
}

/// Download the fitted surface as a triangle mesh, or a stage's intermediate mesh.
#[utoipa::path(get, path = "/v1/surfaces/{id}/file", tag = "surfaces",
    params(("id" = String, Path, description = "Surface id"), SurfaceFileParams),
    responses(
        (status = 200, description = "The mesh file, or `{vertices, faces}` for json",
            content((Vec<u8> = "model/obj"), (Vec<u8> = "model/stl"), (Vec<u8> = "application/x-ply"),
                (Vec<u8> = "application/vnd.vtk"), ("application/json"))),
        (status = 400, description = "Unknown format, encoding, stage or resolution", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such surface, or the stage was not kept", body = Problem, content_type = "application/problem+json")))]
async fn surface_file(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
    query: Result<Query<SurfaceFileParams>, QueryRejection>,
) -> Result<Response, ApiError> {
    let id = parse_id("surface", id)?;
    let Query(q) = query?;
    let out = out_format(q.format.as_deref(), q.encoding.as_deref(), Format::Ply)?;
    let record = surfaces::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("surface", &id))?;
    // What to mesh, decided here; reading, meshing and rendering run on a blocking thread.
    enum Source {
        Stage(Bytes),
        Fitted(Bytes, usize),
    }
    let source = match q.stage.as_deref() {
        Some(name) => {
            let stage = Stage::from_name(name).ok_or_else(|| {
                ApiError::bad_request(
                    "bad_stage",
                    format!(
                        "stage must be one of {}, not `{name}`",
                        Stage::ALL.map(|s| s.name()).join(", ")
                    ),
                )
            })?;
            let bytes = st
                .blobs
                .get(&surfaces::stage_key(&id, stage.name()))
                .await?
                .ok_or_else(|| ApiError::not_found("stage mesh", format!("{id}/{name}")))?;
            Source::Stage(bytes)
        }
        None => {
            let grid = record
                .summary
                .get("grid")
                .and_then(|g| g.get(0))
                .and_then(|g| g.as_u64())
                .unwrap_or(51) as usize;
            let resolution = q.resolution.unwrap_or(grid);
            if !(2..=401).contains(&resolution) {
                return Err(ApiError::bad_request(
                    "bad_resolution",
                    format!("resolution must be 2..=401, not {resolution}"),
                ));
            }
            let bytes = st
                .blobs
                .get(&surfaces::surface_key(&id))
                .await?
                .ok_or_else(|| {
                    ApiError::Internal(format!("the control net of surface {id} is missing"))
                })?;
            Source::Fitted(bytes, resolution)
        }
    };
    let surface_id = id.clone();
    let (body, content_type) = blocking(&st.cpu_slots, "meshing the surface", move || {
        let id = surface_id;
        let mesh: Mesh = match source {
            Source::Stage(bytes) => {
                io::read(&bytes, Format::Ply, &ReadLimits::default()).map_err(|e| {
                    ApiError::Internal(format!("stored stage mesh of {id} does not parse: {e}"))
                })?
            }
            Source::Fitted(bytes, resolution) => {
                let surface: BSplineSurface = serde_json::from_slice(&bytes).map_err(|e| {
                    ApiError::Internal(format!("stored surface {id} does not parse: {e}"))
                })?;
                surface
                    .grid_mesh(resolution, resolution)
                    .map_err(|e| ApiError::Internal(format!("meshing surface {id}: {e}")))?
            }
        };
        Ok(mesh_files::render(&mesh, out))
    })
    .await?;
    Ok(file_response(&id, body, content_type, out))
}
