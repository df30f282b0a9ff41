//! Fits of a model to patient scans (SPEC 1.4): `POST /v1/models/{id}/fit` queues a `fit` job
//! for a stored mesh or a scan sent as the body; `/v1/fits` lists, shows and deletes the
//! results and serves the fitted surface as a triangle mesh or an FE shell (`inp`, `vtk-shell`).

use axum::Json;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::{ApiError, Problem, blocking};
use super::jobs::JobDto;
use super::meshes::{
    UploadParams, file_response, ingest_checked, out_format, page_params, parse_id,
};
use super::models::load_model;
use super::tenant::Tenant;
use crate::export::shell;
use crate::mesh::io::{self, Format};
use crate::service::app::AppState;
use crate::service::jobs::budget;
use crate::service::jobs::fit::{FitJob, FitPayload};
use crate::service::mesh_files;
use crate::service::store::fits::{self, FitRecord, FitSummary};
use crate::service::store::{self, to_datetime};
use crate::ssm::fit::FitOptions;
use crate::ssm::model::seam_is_closed;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_fit))
        .routes(routes!(list_fits))
        .routes(routes!(get_fit, delete_fit))
        .routes(routes!(fit_file))
}

/// JSON body of `POST /v1/models/{id}/fit`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateFit {
    /// A stored mesh of this tenant: the raw scan (holes, noise, stumps allowed), in mm.
    pub mesh_id: String,
    /// `{regularization, noise_mm, max_iterations, tolerance_mm, outlier_factor,
    /// min_outlier_mm, max_normal_angle_deg, samples, allow_scale, scale_sd, refine:
    /// {smoothness, stay, rounds} | null, end_to_end: auto | on | off | true | false,
    /// end_trim}`, all defaulted.
    #[schema(value_type = Option<super::validate::FitOptionsDoc>)]
    pub options: Option<serde_json::Value>,
}

/// Model frame -> scan frame: x_scan = scale * rotation * x_model + translation.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct PoseDto {
    /// Row-major proper rotation.
    pub rotation: [[f64; 3]; 3],
    /// mm.
    pub translation: [f64; 3],
    pub scale: f64,
}

/// Distances from one point set to a surface (mm).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct DistancesDto {
    pub n_points: usize,
    pub rms: f64,
    pub p95: f64,
    pub max: f64,
    pub mean: f64,
    /// Share of the points (0..1) within 1 mm.
    pub within_1mm: f64,
}

impl From<&crate::mesh::closest::DistanceStats> for DistancesDto {
    fn from(d: &crate::mesh::closest::DistanceStats) -> Self {
        DistancesDto {
            n_points: d.n_points,
            rms: d.rms,
            p95: d.p95,
            max: d.max,
            mean: d.mean,
            within_1mm: d.within_1mm,
        }
    }
}

/// How much of the scan the fit covers (SPEC 1.4).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct CoverageDto {
    /// Share (0..1) of the scan's area within 2 mm of the fitted surface.
    pub area_within_2mm: f64,
    /// Scan length (mm) beyond the fitted proximal end (grid ring v = 0), along the tube's
    /// axis there; 0 when the fit reaches the scan's end.
    pub beyond_proximal_mm: f64,
    /// Scan length (mm) beyond the fitted distal end (grid ring v = 1).
    pub beyond_distal_mm: f64,
    /// Scan-to-fit distances on the covered part: scan vertices whose closest fitted point
    /// lies between the fit's end rings.
    pub covered: DistancesDto,
    /// Scan-to-fit distances on the whole scan (every vertex; equal to `scan_to_fit`).
    pub whole: DistancesDto,
    /// The scan split as preprocessing splits it (caps opened, branch stubs cut, the model's
    /// trim), with each part's share of the scan's area and its scan-to-fit distances; `null`
    /// for fits stored before it was reported.
    pub parts: Option<CoveragePartsDto>,
}

/// The coverage by part of the scan; the area shares add up to 1.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct CoveragePartsDto {
    /// The aorta wall the model describes: what the fit should cover.
    pub wall: PartCoverageDto,
    /// Branch stubs, as hole filling would cut them off (a branchless model does not reach
    /// into them).
    pub branch_stubs: PartCoverageDto,
    /// Flat caps of the ends and branches.
    pub lids: PartCoverageDto,
    /// Scan beyond the model's training trim (`end_trim`) at either end.
    pub beyond_trim: PartCoverageDto,
}

/// One part of the scan.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct PartCoverageDto {
    /// Share (0..1) of the scan's area in this part.
    pub area_share: f64,
    /// Scan-to-fit distances over the part's vertices (a vertex on a part's border with the
    /// wall counts for the part).
    pub scan_to_fit: DistancesDto,
}

impl From<&crate::ssm::fit::coverage::PartCoverage> for PartCoverageDto {
    fn from(p: &crate::ssm::fit::coverage::PartCoverage) -> Self {
        PartCoverageDto {
            area_share: p.area_share,
            scan_to_fit: (&p.scan_to_fit).into(),
        }
    }
}

/// A fit (SPEC 2). `rms_mm`, `p95_mm`, `max_mm` and `within_1mm` are the fitted surface's
/// landmarks to the scan (`fit_to_scan`); `scan_to_fit` is the other way, over every scan
/// vertex (it includes scan parts beyond the model's ends that no fit can reach).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct FitDto {
    pub id: String,
    pub model_id: String,
    /// The scan.
    pub mesh_id: String,
    pub job_id: String,
    /// Mode coefficients in standard deviations, one per model mode.
    pub coefficients: Vec<f64>,
    pub pose: PoseDto,
    pub rms_mm: f64,
    pub p95_mm: f64,
    pub max_mm: f64,
    pub within_1mm: f64,
    pub fit_to_scan: DistancesDto,
    pub scan_to_fit: DistancesDto,
    /// How much of the scan the fit covers (zeros for fits stored before it was reported).
    pub coverage: CoverageDto,
    /// Whether the end-to-end term was on (`end_to_end` on, or `auto` and the scan holds both
    /// of the model's ends; false for fits stored before `auto`).
    pub end_to_end: bool,
    pub iterations: usize,
    pub converged: bool,
    /// Closest-point pairs kept in the last model iteration.
    pub pairs: usize,
    /// Whether the non-rigid refinement ran, and how far it moved the model fit (RMS, mm).
    pub refined: bool,
    pub refinement_rms_mm: f64,
    pub seconds: f64,
    /// The landmark grid [nu, nv] of the fitted surface.
    pub grid: [usize; 2],
    /// Every option used, defaults filled in.
    #[schema(value_type = Object)]
    pub options: serde_json::Value,
    pub created_at: chrono::DateTime<chrono::Utc>,
}

impl TryFrom<FitRecord> for FitDto {
    type Error = ApiError;
    fn try_from(r: FitRecord) -> Result<Self, ApiError> {
        let s: FitSummary = serde_json::from_value(r.summary)
            .map_err(|e| ApiError::Internal(format!("fit {} summary: {e}", r.id)))?;
        let rep = s.report;
        Ok(FitDto {
            id: r.id,
            model_id: r.model_id,
            mesh_id: r.mesh_id,
            job_id: r.job_id,
            coefficients: rep.coefficients,
            pose: PoseDto {
                rotation: rep.pose.rotation,
                translation: rep.pose.translation,
                scale: rep.pose.scale,
            },
            rms_mm: rep.fit_to_scan.rms,
            p95_mm: rep.fit_to_scan.p95,
            max_mm: rep.fit_to_scan.max,
            within_1mm: rep.fit_to_scan.within_1mm,
            fit_to_scan: (&rep.fit_to_scan).into(),
            scan_to_fit: (&rep.scan_to_fit).into(),
            coverage: CoverageDto {
                area_within_2mm: rep.coverage.area_within_2mm,
                beyond_proximal_mm: rep.coverage.beyond_proximal_mm,
                beyond_distal_mm: rep.coverage.beyond_distal_mm,
                covered: (&rep.coverage.scan_to_fit_covered).into(),
                whole: (&rep.coverage.scan_to_fit_whole).into(),
                parts: rep.coverage.parts.as_ref().map(|p| CoveragePartsDto {
                    wall: (&p.wall).into(),
                    branch_stubs: (&p.branch_stubs).into(),
                    lids: (&p.lids).into(),
                    beyond_trim: (&p.beyond_trim).into(),
                }),
            },
            end_to_end: rep.end_to_end,
            iterations: rep.iterations,
            converged: rep.converged,
            pairs: rep.pairs,
            refined: rep.refined,
            refinement_rms_mm: rep.refinement_rms_mm,
            seconds: rep.seconds,
            grid: s.grid,
            options: serde_json::to_value(&s.options).unwrap_or_default(),
            created_at: to_datetime(r.created_at),
        })
    }
}

/// A page of fits.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct FitList {
    pub items: Vec<FitDto>,
    pub next_cursor: Option<String>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct FitListParams {
    /// Only this model's fits.
    #[param(format = Uuid)]
    pub model_id: Option<String>,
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
pub struct FitFileParams {
    /// The fitted surface as `obj`, `stl`, `ply` (default), `vtk` or `json` (triangles of the
    /// landmark grid); or the quadrilateral FE shell of the same grid as `inp` (Abaqus, S4
    /// elements, node sets END_PROXIMAL / END_DISTAL) or `vtk-shell` (VTK_QUAD cells).
    #[param(value_type = Option<crate::service::api::validate::FitOutFormat>)]
    pub format: Option<String>,
    /// `binary` (default) or `ascii`, for STL and PLY.
    #[param(value_type = Option<crate::service::api::validate::EncodingParam>)]
    pub encoding: Option<String>,
    /// For `inp`: the wall thickness of `*SHELL SECTION` in mm, in (0, 50] (default 2).
    /// Elements that would invert at it are thinned and listed in the deck's comments and the
    /// `X-Shell-Thinned-Elements` header.
    pub thickness_mm: Option<f64>,
    /// For `inp`: write the outward nodal normals (`*NORMAL`; default true).
    pub normals: Option<bool>,
}

/// Fit a model to a scan.
///
/// The scan is a stored mesh (`{mesh_id, options?}` as JSON), or the mesh file itself as the
/// body, exactly as `POST /v1/meshes` takes it (raw with its Content-Type or `?format=`, or
/// multipart field `file`; `?name=&units=`); it is stored as a mesh first. A body fit uses the
/// default options. Answers 202 with the `fit` job; its result is `{fit_id}`.
#[utoipa::path(post, path = "/v1/models/{id}/fit", tag = "fits",
    params(("id" = String, Path, description = "Model id"), UploadParams),
    request_body(description = "`{mesh_id, options?}`, or a mesh file",
        content((CreateFit = "application/json"), (Vec<u8> = "model/stl"), (Vec<u8> = "model/obj"),
            (Vec<u8> = "application/x-ply"), (Vec<u8> = "application/vnd.vtk"),
            (Vec<u8> = "application/octet-stream"), ("multipart/form-data"))),
    responses(
        (status = 202, description = "Queued; follow `Location`", body = JobDto,
            headers(("Location" = String, description = "/v1/jobs/{id}"))),
        (status = 400, description = "Bad body or options, unreadable mesh", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such model or mesh", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The model is not ready", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Larger than the upload limit", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Mesh format not recognised", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Not a usable mesh, or options out of range", body = Problem, content_type = "application/problem+json")))]
async fn create_fit(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
    query: Result<Query<UploadParams>, QueryRejection>,
    headers: HeaderMap,
    request: Request,
) -> Result<Response, ApiError> {
    let model_id = parse_id("model", id)?;
    let Query(q) = query?;
    // The model first: a scan is not stored for a request that cannot run.
    let (_, model) = load_model(&st, &tenant, &model_id).await?;
    let is_json = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|c| {
            c.trim_start()
                .to_ascii_lowercase()
                .starts_with("application/json")
        });
    let (n_landmarks, n_modes) = (model.n_landmarks(), model.n_modes());
    let budget_of = |size: budget::MeshSize, options: &FitOptions| {
        budget::check(
            "this fit",
            budget::fit_bytes(size, n_landmarks, n_modes, options),
            st.config.job_memory_bytes,
        )
        .map_err(ApiError::from)
    };
    let (mesh, options) = if is_json {
        let body = axum::body::to_bytes(request.into_body(), 1024 * 1024)
            .await
            .map_err(|e| ApiError::bad_request("bad_body", format!("reading the body: {e}")))?;
        let req: CreateFit = serde_json::from_slice(&body)
            .map_err(|e| ApiError::bad_request("bad_request", format!("fit request: {e}")))?;
        let mesh_id = uuid::Uuid::parse_str(&req.mesh_id)
            .map(|u| u.to_string())
            .map_err(|_| ApiError::not_found("mesh", req.mesh_id.clone()))?;
        let mesh = store::meshes::get(&st.db, tenant.id(), &mesh_id)
            .await?
            .ok_or_else(|| ApiError::not_found("mesh", &mesh_id))?;
        let options: FitOptions = match req.options {
            None => FitOptions::default(),
            Some(v) => serde_json::from_value(v)
                .map_err(|e| ApiError::bad_request("bad_options", format!("options: {e}")))?,
        };
        super::validate::fit(&options)?;
        budget_of(budget::MeshSize::of(&mesh), &options)?;
        (mesh, options)
    } else {
        // The budget is checked on the parsed scan before it is stored: a fit that cannot run
        // leaves no mesh behind.
        let options = FitOptions::default();
        let check = |report: &crate::mesh::report::MeshReport| {
            budget_of(
                budget::MeshSize {
                    vertices: report.vertices,
                    faces: report.faces,
                },
                &options,
            )
        };
        let (mesh, _) = ingest_checked(&st, &tenant, q, &headers, request, &check).await?;
        (mesh, options)
    };
    let mesh_id = mesh.id;
    let payload = FitPayload {
        fit_id: uuid::Uuid::new_v4().to_string(),
        model_id,
        mesh_id,
        options,
    };
    let job = crate::service::jobs::enqueue::<FitJob>(&st, tenant.id(), &payload).await?;
    Ok(super::jobs::accepted(job))
}

/// List fits, newest first.
#[utoipa::path(get, path = "/v1/fits", tag = "fits", params(FitListParams),
    responses(
        (status = 200, description = "A page of fits", body = FitList),
        (status = 400, description = "Bad limit or cursor", body = Problem, content_type = "application/problem+json")))]
async fn list_fits(
    State(st): State<AppState>,
    tenant: Tenant,
    query: Result<Query<FitListParams>, QueryRejection>,
) -> Result<Json<FitList>, ApiError> {
    let Query(q) = query?;
    let (limit, cursor) = page_params(q.limit, q.cursor.as_deref())?;
    let model_id = match q.model_id.as_deref() {
        None => None,
        Some(m) => Some(
            uuid::Uuid::parse_str(m)
                .map(|u| u.to_string())
                .map_err(|_| {
                    ApiError::bad_request("bad_model_id", format!("model_id `{m}` is not a UUID"))
                })?,
        ),
    };
    let page = fits::list(
        &st.db,
        tenant.id(),
        model_id.as_deref(),
        limit,
        cursor.as_ref(),
    )
    .await?;
    Ok(Json(FitList {
        items: page
            .items
            .into_iter()
            .map(FitDto::try_from)
            .collect::<Result<_, _>>()?,
        next_cursor: page.next_cursor.map(|c| c.encode()),
    }))
}

/// Show one fit: coefficients, pose and distance statistics both ways.
#[utoipa::path(get, path = "/v1/fits/{id}", tag = "fits",
    params(("id" = String, Path, description = "Fit id")),
    responses(
        (status = 200, description = "The fit", body = FitDto),
        (status = 404, description = "No such fit", body = Problem, content_type = "application/problem+json")))]
async fn get_fit(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<FitDto>, ApiError> {
    let id = parse_id("fit", id)?;
    let r = fits::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("fit", &id))?;
    Ok(Json(FitDto::try_from(r)?))
}

/// Delete a fit (its row, then its mesh). The scan mesh stays.
#[utoipa::path(delete, path = "/v1/fits/{id}", tag = "fits",
    params(("id" = String, Path, description = "Fit id")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "No such fit", body = Problem, content_type = "application/problem+json")))]
async fn delete_fit(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let id = parse_id("fit", id)?;
    if !fits::delete(&st.db, tenant.id(), &id).await? {
        return Err(ApiError::not_found("fit", &id));
    }
    st.blobs.delete(&fits::fit_key(&id)).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// What a fit download is.
#[derive(Debug, Clone, Copy)]
enum FitOut {
    Mesh(mesh_files::OutFormat),
    Inp,
    VtkShell,
}

/// The fitted surface as a mesh, or as the FE shell of its landmark grid.
#[utoipa::path(get, path = "/v1/fits/{id}/file", tag = "fits",
    params(("id" = String, Path, description = "Fit id"), FitFileParams),
    responses(
        (status = 200, description = "The mesh or shell file, or `{vertices, faces}` for json",
            content((Vec<u8> = "model/obj"), (Vec<u8> = "model/stl"), (Vec<u8> = "application/x-ply"),
                (Vec<u8> = "application/vnd.vtk"), ("application/json"), (String = "text/plain")),
            headers(("X-Shell-Thinned-Elements" = String, description = "For `inp`: how many elements were thinned so they do not invert at `thickness_mm`, then up to 200 of them as `element:mm` (1-based ids; the deck's comments list all)"))),
        (status = 400, description = "Unknown format or encoding, or a thickness out of range", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such fit", body = Problem, content_type = "application/problem+json")))]
async fn fit_file(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
    query: Result<Query<FitFileParams>, QueryRejection>,
) -> Result<Response, ApiError> {
    let id = parse_id("fit", id)?;
    let Query(q) = query?;
    let out = match q.format.as_deref() {
        Some("inp") => FitOut::Inp,
        Some("vtk-shell") => FitOut::VtkShell,
        f => FitOut::Mesh(
            out_format(f, q.encoding.as_deref(), Format::Ply).map_err(|_| {
                ApiError::bad_request(
                    "bad_format",
                    format!(
                        "format must be obj, stl, ply, vtk, json, inp or vtk-shell (encoding \
                         ascii or binary), not `{}`",
                        f.unwrap_or("")
                    ),
                )
            })?,
        ),
    };
    let r = fits::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("fit", &id))?;
    let summary: FitSummary = serde_json::from_value(r.summary)
        .map_err(|e| ApiError::Internal(format!("fit {id} summary: {e}")))?;
    let bytes = st
        .blobs
        .get(&fits::fit_key(&id))
        .await?
        .ok_or_else(|| ApiError::Internal(format!("the mesh of fit {id} is missing")))?;
    let shell_opts = shell::ShellOptions {
        thickness_mm: q
            .thickness_mm
            .unwrap_or(shell::ShellOptions::default().thickness_mm),
        normals: q.normals.unwrap_or(true),
    };
    shell_opts
        .validate()
        .map_err(|e| ApiError::bad_request("bad_thickness", e.to_string()))?;
    let limits = st.config.read_limits();
    let title = format!("aorta-ssm fit {id} of model {}", r.model_id);
    let (body, content_type, thinned) = blocking(&st.cpu_slots, "converting the fit", move || {
        let mesh = io::read(&bytes, Format::Ply, &limits)
            .map_err(|e| ApiError::Internal(format!("stored fit {id} no longer parses: {e}")))?;
        let shell_of = || {
            let [nu, nv] = summary.grid;
            // A closed model's fit is stored welded ((nu - 1) nv vertices); a fit stored before
            // the seam rule has the whole grid, judged by the model's rule on its own points.
            let v = mesh.vertices();
            let closed = v.len() == (nu.max(1) - 1) * nv || seam_is_closed(v, summary.grid);
            shell::quad_shell(v, summary.grid, closed)
                .map_err(|e| ApiError::Internal(format!("shell of fit {id}: {e}")))
        };
        Ok(match out {
            FitOut::Mesh(o) => {
                let (b, ct) = mesh_files::render(&mesh, o);
                (b, ct, Vec::new())
            }
            FitOut::Inp => {
                let deck = shell::to_inp(&shell_of()?, &title, &shell_opts)
                    .map_err(|e| ApiError::bad_request("bad_thickness", e.to_string()))?;
                (deck.text.into_bytes(), "text/plain", deck.thinned)
            }
            FitOut::VtkShell => (
                shell::to_vtk(&shell_of()?, &title).into_bytes(),
                "application/vnd.vtk",
                Vec::new(),
            ),
        })
    })
    .await?;
    Ok(match out {
        FitOut::Mesh(o) => file_response(&format!("fit-{}", r.id), body, content_type, o),
        FitOut::Inp | FitOut::VtkShell => {
            let ext = if matches!(out, FitOut::Inp) {
                "inp"
            } else {
                "vtk"
            };
            let disposition = HeaderValue::from_str(&format!(
                "attachment; filename=\"fit-{}-shell.{ext}\"",
                r.id
            ))
            .unwrap_or_else(|_| HeaderValue::from_static("attachment"));
            let mut resp = (
                [
                    (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
                    (header::CONTENT_DISPOSITION, disposition),
                ],
                body,
            )
                .into_response();
            if matches!(out, FitOut::Inp) {
                resp.headers_mut()
                    .insert("x-shell-thinned-elements", thinned_header(&thinned));
            }
            resp
        }
    })
}

/// `X-Shell-Thinned-Elements`: the count, then up to 200 `element:mm` (the deck lists all).
fn thinned_header(thinned: &[shell::ThinnedElement]) -> HeaderValue {
    let mut v = thinned.len().to_string();
    for e in thinned.iter().take(200) {
        v.push_str(&format!(" {}:{}", e.element, e.thickness_mm));
    }
    HeaderValue::from_str(&v).unwrap_or_else(|_| HeaderValue::from_static("0"))
}
