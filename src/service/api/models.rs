//! `/v1/models`: queue training of a shape model from stored meshes (SPEC 1.3), then read the
//! model (status, eigenvalues, DL record, evaluation, provenance), its mean, its modes and the
//! training shapes' scores; delete it.

use std::sync::Arc;

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::{ApiError, Problem, blocking};
use super::jobs::JobDto;
use super::meshes::{file_response, out_format, page_params, parse_id};
use super::tenant::Tenant;
use super::validate;
use crate::mesh::io::Format;
use crate::preprocess::PreprocessOptions;
use crate::service::app::AppState;
use crate::service::jobs::budget;
use crate::service::jobs::train::{self, TrainPayload};
use crate::service::mesh_files;
use crate::service::model_cache::{self, ModelLoad};
use crate::service::store::models::{self, ModelRecord, ModelStatus, ModelSummary};
use crate::service::store::{self, to_datetime};
use crate::ssm::model::ShapeModel;
use crate::ssm::train::{CorrespondenceOptions, EvaluationRequest, TrainOptions};

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_model, list_models))
        .routes(routes!(get_model, delete_model))
        .routes(routes!(model_mean))
        .routes(routes!(model_mode))
        .routes(routes!(model_scores))
}

/// Body of `POST /v1/models`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateModel {
    #[schema(min_length = 1, max_length = 200, pattern = "\\S")]
    pub name: String,
    /// At least 3 stored meshes of this tenant (at most the configured maximum, default 200).
    /// Each is preprocessed in its own job, spread over every worker, unless it has a current
    /// surface (same options, same reference) from an earlier training. Give `mesh_ids` or
    /// `surface_ids`, not both.
    #[schema(min_items = 3, max_items = 200)]
    #[serde(default)]
    pub mesh_ids: Option<Vec<String>>,
    /// The mesh every other is aligned to; default the first of `mesh_ids`.
    pub reference_mesh_id: Option<String>,
    /// Instead of `mesh_ids`: at least 3 preprocessed surfaces of this tenant, used as they are
    /// (no preprocessing; `preprocess` options are then not allowed). Surfaces made by one
    /// training are aligned to its reference; surfaces preprocessed on their own are each in
    /// their own canonical frame.
    #[schema(min_items = 3, max_items = 200)]
    #[serde(default)]
    pub surface_ids: Option<Vec<String>>,
    /// The surface the correspondence is fixed to; default the first of `surface_ids`.
    pub reference_surface_id: Option<String>,
    /// Preprocessing options of SPEC 1.2 (all defaulted).
    #[schema(value_type = Option<validate::PreprocessOptionsDoc>)]
    pub preprocess: Option<serde_json::Value>,
    /// `{method: "mdl"|"none", reparam_control, reparam_degree, landmarks, tolerance,
    /// max_iterations (2000), time_budget_seconds}`, all defaulted.
    #[schema(value_type = Option<validate::CorrespondenceDoc>)]
    pub correspondence: Option<serde_json::Value>,
    /// `{specificity_samples (100), landmark_stride, max_modes (10), max_left_out (50),
    /// nearest_candidates (100)}`, all defaulted; recorded in the provenance.
    #[schema(value_type = Option<Object>)]
    pub evaluation: Option<serde_json::Value>,
}

/// One point of a quality curve: the measure at `modes` modes (mm; compactness mm^2).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct MeasurePointDto {
    pub modes: usize,
    pub value: f64,
    pub std_error: f64,
}

/// Model quality by number of modes (paper section 4).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct MeasuresDto {
    pub generalization: Vec<MeasurePointDto>,
    pub specificity: Vec<MeasurePointDto>,
    pub compactness: Vec<MeasurePointDto>,
}

/// Quality of the initial (identity) and of the optimized correspondence.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct EvaluationDto {
    pub initial: MeasuresDto,
    pub optimized: MeasuresDto,
    /// Seed of the specificity samples.
    pub seed: u64,
    /// Random samples per mode count behind specificity.
    pub specificity_samples: usize,
    /// Every `landmark_stride`-th landmark enters the distances (absent for models trained
    /// before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub landmark_stride: Option<usize>,
    /// Mode counts evaluated: 1..=min(n_S - 1, max_modes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_modes: Option<usize>,
    /// What generalization and specificity measure: `landmark_to_surface`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance: Option<String>,
    /// `leave_one_out` or `leave_one_out_evenly_spaced_subset` (large cohorts).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub leave_out: Option<String>,
    /// Shapes left out in turn for generalization.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub left_out_shapes: Option<usize>,
    /// Shapes searched for each specificity sample's nearest surface.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nearest_candidates: Option<usize>,
}

/// The description length record of a run (eqs. 10-11).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct DescriptionLengthDto {
    pub initial: f64,
    #[serde(rename = "final")]
    pub final_: f64,
    pub iterations: usize,
    /// DL at every iteration, the initial value first.
    pub history: Vec<f64>,
    /// How the run ended: `converged`, `iteration_cap` or `time_budget` (absent for models
    /// trained before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub convergence: Option<String>,
    /// The same in words, e.g. why a run is not converged and which option goes on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub convergence_message: Option<String>,
}

/// One training stage's wall time.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct TimingDto {
    pub stage: String,
    pub seconds: f64,
}

/// A shape model (SPEC 2). The numeric fields are present once `status` is `ready`.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ModelDto {
    pub id: String,
    pub name: String,
    /// `training`, `ready` or `failed`.
    pub status: String,
    pub job_id: String,
    pub n_shapes: usize,
    pub mesh_ids: Vec<String>,
    /// Landmark grid [nu, nv].
    pub grid: Option<[usize; 2]>,
    /// lambda_k, descending (mm^2).
    pub eigenvalues: Option<Vec<f64>>,
    /// Share of the total variance per mode.
    pub explained_variance: Option<Vec<f64>>,
    pub description_length: Option<DescriptionLengthDto>,
    pub evaluation: Option<EvaluationDto>,
    /// Smallest Jacobian determinant of each shape's reparameterization.
    pub min_jacobian: Option<Vec<f64>>,
    pub timings: Option<Vec<TimingDto>>,
    /// Inputs (mesh id, sha256), every option with defaults, lambda_cut, seeds, software version.
    #[schema(value_type = Option<Object>)]
    pub provenance: Option<serde_json::Value>,
    /// Per training shape: mesh id and its surface fit distances (mm); empty for an imported
    /// model.
    #[schema(value_type = Option<Vec<Object>>)]
    pub shapes: Option<serde_json::Value>,
    /// Why training failed.
    pub error: Option<String>,
    pub created_at: chrono::DateTime<chrono::Utc>,
    pub updated_at: chrono::DateTime<chrono::Utc>,
}

impl TryFrom<ModelRecord> for ModelDto {
    type Error = ApiError;
    fn try_from(r: ModelRecord) -> Result<Self, ApiError> {
        let summary: Option<ModelSummary> = match r.summary {
            Some(s) => Some(
                serde_json::from_value(s)
                    .map_err(|e| ApiError::Internal(format!("model {} summary: {e}", r.id)))?,
            ),
            None => None,
        };
        let mesh_ids: Vec<String> = r
            .request
            .get("mesh_ids")
            .and_then(|v| serde_json::from_value(v.clone()).ok())
            .unwrap_or_default();
        let s = summary.as_ref();
        let evaluation = match s {
            Some(s) => Some(
                serde_json::from_value(s.evaluation.clone())
                    .map_err(|e| ApiError::Internal(format!("model {} evaluation: {e}", r.id)))?,
            ),
            None => None,
        };
        Ok(ModelDto {
            id: r.id,
            name: r.name,
            status: r.status.as_str().to_string(),
            job_id: r.job_id,
            n_shapes: mesh_ids.len(),
            mesh_ids,
            grid: s.map(|s| s.grid),
            eigenvalues: s.map(|s| s.eigenvalues.clone()),
            explained_variance: s.map(|s| s.explained_variance.clone()),
            description_length: s.map(|s| {
                let d = &s.description_length;
                DescriptionLengthDto {
                    initial: d.initial,
                    final_: d.final_,
                    iterations: d.iterations,
                    history: d.history.clone(),
                    convergence: d.convergence.map(|c| c.as_str().to_string()),
                    convergence_message: d.convergence_message(),
                }
            }),
            evaluation,
            min_jacobian: s.map(|s| s.min_jacobian.clone()),
            timings: s.map(|s| {
                s.timings
                    .iter()
                    .map(|t| TimingDto {
                        stage: t.stage.clone(),
                        seconds: t.seconds,
                    })
                    .collect()
            }),
            provenance: s.map(|s| s.provenance.clone()),
            shapes: s.map(|s| s.shapes.clone()),
            error: r.error,
            created_at: to_datetime(r.created_at),
            updated_at: to_datetime(r.updated_at),
        })
    }
}

/// Answer of `POST /v1/models`.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ModelAccepted {
    pub model: ModelDto,
    pub job: JobDto,
}

/// A page of models.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ModelList {
    pub items: Vec<ModelDto>,
    pub next_cursor: Option<String>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ModelListParams {
    /// Items per page, 1..=200 (default 50).
    #[param(minimum = 1, maximum = 200)]
    pub limit: Option<u32>,
    /// `next_cursor` of the previous page.
    #[param(
        pattern = "^-?[0-9]{1,18}_[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$"
    )]
    pub cursor: Option<String>,
}

/// Query of `GET /v1/models/{id}/mean`: a mesh format, no `sd` (SPEC 2).
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct MeanParams {
    /// `obj`, `stl`, `ply`, `vtk` or `json` (default `ply`).
    #[param(value_type = Option<crate::service::api::validate::MeshOutFormat>)]
    pub format: Option<String>,
    /// `binary` (default) or `ascii`, for STL and PLY.
    #[param(value_type = Option<crate::service::api::validate::EncodingParam>)]
    pub encoding: Option<String>,
}

/// Query of `GET /v1/models/{id}/modes/{k}`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ModelMeshParams {
    /// `obj`, `stl`, `ply`, `vtk` or `json` (default `ply`).
    #[param(value_type = Option<crate::service::api::validate::MeshOutFormat>)]
    pub format: Option<String>,
    /// `binary` (default) or `ascii`, for STL and PLY.
    #[param(value_type = Option<crate::service::api::validate::EncodingParam>)]
    pub encoding: Option<String>,
    /// Standard deviations along the mode (default 3, within -10..=10).
    #[param(minimum = -10.0, maximum = 10.0)]
    pub sd: Option<f64>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ScoresParams {
    /// `json` (default) or `csv`.
    #[param(value_type = Option<crate::service::api::validate::ScoresFormat>)]
    pub format: Option<String>,
}

/// Each training shape's mode coefficients (standard deviations).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ScoresDto {
    pub mesh_ids: Vec<String>,
    /// n_shapes rows of n_modes coefficients, in the order of `mesh_ids`.
    pub scores: Vec<Vec<f64>>,
}

/// Queue training of a shape model (SPEC 1.3).
#[utoipa::path(post, path = "/v1/models", tag = "models", request_body = CreateModel,
    responses(
        (status = 202, description = "Queued: the model (status `training`) and its job", body = ModelAccepted,
            headers(("Location" = String, description = "/v1/jobs/{id}"))),
        (status = 400, description = "Bad body or options, too few or too many meshes", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "A mesh does not exist", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "The training's estimated memory is beyond the per-job budget", body = Problem, content_type = "application/problem+json")))]
async fn create_model(
    State(st): State<AppState>,
    tenant: Tenant,
    body: Bytes,
) -> Result<Response, ApiError> {
    let req: CreateModel = serde_json::from_slice(&body)
        .map_err(|e| ApiError::bad_request("bad_request", format!("model request: {e}")))?;
    validate::name(&req.name)?;
    let inputs = match (&req.mesh_ids, &req.surface_ids) {
        (Some(mesh_ids), None) => {
            if req.reference_surface_id.is_some() {
                return Err(ApiError::bad_request(
                    "bad_reference",
                    "reference_surface_id goes with surface_ids; with mesh_ids, give \
                     reference_mesh_id",
                ));
            }
            training_meshes(&st, &tenant, mesh_ids, req.reference_mesh_id.as_deref()).await?
        }
        (None, Some(surface_ids)) => {
            if req.reference_mesh_id.is_some() || req.preprocess.is_some() {
                return Err(ApiError::bad_request(
                    "bad_request",
                    "surface_ids are trained as they are: reference_mesh_id and preprocess \
                     options go with mesh_ids",
                ));
            }
            let reference = req.reference_surface_id.as_deref();
            training_surfaces(&st, &tenant, surface_ids, reference).await?
        }
        _ => {
            return Err(ApiError::bad_request(
                "bad_request",
                "give the training shapes as mesh_ids or as surface_ids (one of the two)",
            ));
        }
    };
    let TrainingInputs {
        mesh_ids: ids,
        sizes,
        reference,
        surfaces: given,
    } = inputs;
    let preprocess: PreprocessOptions = match req.preprocess {
        None => PreprocessOptions::default(),
        Some(v) => serde_json::from_value(v)
            .map_err(|e| ApiError::bad_request("bad_options", format!("preprocess: {e}")))?,
    };
    // The same checks as `POST /v1/meshes/{id}/preprocess`: these options reach the same stages.
    validate::preprocess(&preprocess, st.config.max_faces)?;
    let correspondence: CorrespondenceOptions = match req.correspondence {
        None => CorrespondenceOptions::default(),
        Some(v) => serde_json::from_value(v)
            .map_err(|e| ApiError::bad_request("bad_options", format!("correspondence: {e}")))?,
    };
    validate::correspondence(&correspondence)?;
    let evaluation: EvaluationRequest = match req.evaluation {
        None => EvaluationRequest::default(),
        Some(v) => serde_json::from_value(v)
            .map_err(|e| ApiError::bad_request("bad_options", format!("evaluation: {e}")))?,
    };
    evaluation
        .validate(correspondence.landmarks)
        .map_err(|e| ApiError::bad_request("bad_options", e.to_string()))?;
    if correspondence.method == crate::ssm::train::Method::Mdl && !crate::ssm::train::MDL_AVAILABLE
    {
        return Err(ApiError::bad_request(
            "mdl_unavailable",
            crate::ssm::train::TrainError::MdlUnavailable.to_string(),
        ));
    }
    let options = TrainOptions {
        preprocess,
        correspondence,
        evaluation,
        reference,
    };
    // Each mesh is preprocessed in a job of its own, so one job holds at most one mesh.
    budget::check(
        "this training",
        budget::train_bytes(&sizes, &options, 1),
        st.config.job_memory_bytes,
    )?;
    let model_id = uuid::Uuid::new_v4().to_string();
    let (sources, preprocess_jobs) = match given {
        Some(sources) => (sources, Vec::new()),
        None => train::plan_preprocessing(&st, tenant.id(), &ids, reference, &options.preprocess)
            .await
            .map_err(ApiError::from)?,
    };
    // Time-ordered after the preprocess jobs' ids (they share a millisecond): the training is
    // the newest job of the group in every listing.
    let job_id = uuid::Uuid::now_v7().to_string();
    let now = store::now_ms();
    let record = ModelRecord {
        id: model_id.clone(),
        tenant_id: tenant.id().to_string(),
        name: req.name,
        status: ModelStatus::Training,
        job_id: job_id.clone(),
        request: serde_json::json!({
            "mesh_ids": ids,
            "reference_mesh_id": ids[reference],
            "surface_ids": sources.iter().map(|s| &s.surface_id).collect::<Vec<_>>(),
            "options": options,
        }),
        summary: None,
        error: None,
        created_at: now,
        updated_at: now,
    };
    let payload = TrainPayload {
        model_id: model_id.clone(),
        mesh_ids: ids,
        options,
        surfaces: Some(sources),
    };
    // The model row, the preprocess jobs and the train job waiting on them, all at once: a
    // worker that claims the job always finds its model, and no model waits for a job that was
    // never queued.
    let job = train::queue_training(&st, &record, &payload, preprocess_jobs).await?;
    let location = HeaderValue::from_str(&format!("/v1/jobs/{}", job.id))
        .unwrap_or_else(|_| HeaderValue::from_static("/v1/jobs"));
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        Json(ModelAccepted {
            model: ModelDto::try_from(record)?,
            job: JobDto::from(job),
        }),
    )
        .into_response())
}

/// The shapes of a training request, checked: their mesh ids, sizes, reference index, and the
/// surfaces when they were given.
struct TrainingInputs {
    mesh_ids: Vec<String>,
    sizes: Vec<budget::MeshSize>,
    reference: usize,
    surfaces: Option<Vec<train::ShapeSource>>,
}

/// The shape count within 3..=max_shapes.
fn check_count(st: &AppState, n: usize, what: &str) -> Result<(), ApiError> {
    let max = st.config.max_shapes;
    if n < 3 || n > max {
        return Err(ApiError::bad_request(
            "bad_mesh_count",
            format!("a model needs 3 to {max} {what}, not {n}"),
        ));
    }
    Ok(())
}

/// Canonical ids, each listed once (`what`: `mesh`, `surface`); not a UUID is not found.
fn distinct_ids(raw: &[String], what: &'static str) -> Result<Vec<String>, ApiError> {
    let mut ids: Vec<String> = Vec::with_capacity(raw.len());
    for id in raw {
        let u = uuid::Uuid::parse_str(id).map_err(|_| ApiError::not_found(what, id.clone()))?;
        let id = u.to_string();
        if ids.contains(&id) {
            return Err(ApiError::bad_request(
                if what == "mesh" {
                    "duplicate_mesh"
                } else {
                    "duplicate_surface"
                },
                format!("{what} {id} is listed twice; each shape must be a distinct {what}"),
            ));
        }
        ids.push(id);
    }
    Ok(ids)
}

/// The index of `reference` in `ids` (default 0).
fn reference_index(ids: &[String], reference: Option<&str>, what: &str) -> Result<usize, ApiError> {
    match reference {
        None => Ok(0),
        Some(r) => ids.iter().position(|i| i == r).ok_or_else(|| {
            ApiError::bad_request(
                "bad_reference",
                format!("reference_{what}_id {r} is not one of {what}_ids"),
            )
        }),
    }
}

async fn training_meshes(
    st: &AppState,
    tenant: &Tenant,
    mesh_ids: &[String],
    reference: Option<&str>,
) -> Result<TrainingInputs, ApiError> {
    check_count(st, mesh_ids.len(), "meshes")?;
    let ids = distinct_ids(mesh_ids, "mesh")?;
    let mut sizes = Vec::with_capacity(ids.len());
    for id in &ids {
        let mesh = store::meshes::get(&st.db, tenant.id(), id)
            .await?
            .ok_or_else(|| ApiError::not_found("mesh", id))?;
        sizes.push(budget::MeshSize::of(&mesh));
    }
    let reference = reference_index(&ids, reference, "mesh")?;
    Ok(TrainingInputs {
        mesh_ids: ids,
        sizes,
        reference,
        surfaces: None,
    })
}

async fn training_surfaces(
    st: &AppState,
    tenant: &Tenant,
    surface_ids: &[String],
    reference: Option<&str>,
) -> Result<TrainingInputs, ApiError> {
    check_count(st, surface_ids.len(), "surfaces")?;
    let ids = distinct_ids(surface_ids, "surface")?;
    let mut sources = Vec::with_capacity(ids.len());
    for id in &ids {
        let surface = store::surfaces::get(&st.db, tenant.id(), id)
            .await?
            .ok_or_else(|| ApiError::not_found("surface", id))?;
        sources.push(train::ShapeSource {
            mesh_id: surface.mesh_id,
            surface_id: surface.id,
            job_id: None,
        });
    }
    let reference = reference_index(&ids, reference, "surface")?;
    Ok(TrainingInputs {
        mesh_ids: sources.iter().map(|s| s.mesh_id.clone()).collect(),
        sizes: Vec::new(),
        reference,
        surfaces: Some(sources),
    })
}

/// List models, newest first.
#[utoipa::path(get, path = "/v1/models", tag = "models", params(ModelListParams),
    responses(
        (status = 200, description = "A page of models", body = ModelList),
        (status = 400, description = "Bad limit or cursor", body = Problem, content_type = "application/problem+json")))]
async fn list_models(
    State(st): State<AppState>,
    tenant: Tenant,
    query: Result<Query<ModelListParams>, QueryRejection>,
) -> Result<Json<ModelList>, ApiError> {
    let Query(q) = query?;
    let (limit, cursor) = page_params(q.limit, q.cursor.as_deref())?;
    let page = models::list(&st.db, tenant.id(), limit, cursor.as_ref()).await?;
    Ok(Json(ModelList {
        items: page
            .items
            .into_iter()
            .map(ModelDto::try_from)
            .collect::<Result<_, _>>()?,
        next_cursor: page.next_cursor.map(|c| c.encode()),
    }))
}

/// Show one model.
#[utoipa::path(get, path = "/v1/models/{id}", tag = "models",
    params(("id" = String, Path, description = "Model id")),
    responses(
        (status = 200, description = "The model", body = ModelDto),
        (status = 404, description = "No such model", body = Problem, content_type = "application/problem+json")))]
async fn get_model(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<ModelDto>, ApiError> {
    let id = parse_id("model", id)?;
    let r = models::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("model", &id))?;
    Ok(Json(ModelDto::try_from(r)?))
}

/// Delete a model (its row, then its blob). A model still training stops being visible; its job
/// then fails at the commit point.
#[utoipa::path(delete, path = "/v1/models/{id}", tag = "models",
    params(("id" = String, Path, description = "Model id")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "No such model", body = Problem, content_type = "application/problem+json")))]
async fn delete_model(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let id = parse_id("model", id)?;
    let record = models::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("model", &id))?;
    if !models::delete(&st.db, tenant.id(), &id).await? {
        return Err(ApiError::not_found("model", &id));
    }
    if record.status == ModelStatus::Training && !record.job_id.is_empty() {
        // Its training has no model to finish any more: a queued job ends now, a running one
        // at its next checkpoint (and removes its blob if it gets as far as the commit).
        store::jobs::request_cancel(&st.db, tenant.id(), &record.job_id).await?;
    }
    st.models.remove(tenant.id(), &id);
    st.blobs.delete(&models::model_key(&id)).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// The ready model's arrays (404 unknown, 409 while training or after a failure), cached in
/// memory after the first use.
pub(crate) async fn load_model(
    st: &AppState,
    tenant: &Tenant,
    id: &str,
) -> Result<(ModelRecord, Arc<ShapeModel>), ApiError> {
    match model_cache::load_ready(st, tenant.id(), id).await? {
        ModelLoad::Missing => Err(ApiError::not_found("model", id)),
        ModelLoad::NotReady(r) => Err(ApiError::Conflict {
            code: "model_not_ready",
            detail: format!(
                "model {id} is {}; wait for its job to succeed",
                r.status.as_str()
            ),
        }),
        ModelLoad::Ready(r, model) => Ok((r, model)),
    }
}

/// The mean shape as a mesh of the landmark grid.
#[utoipa::path(get, path = "/v1/models/{id}/mean", tag = "models",
    params(("id" = String, Path, description = "Model id"), MeanParams),
    responses(
        (status = 200, description = "The mesh file, or `{vertices, faces}` for json",
            content((Vec<u8> = "model/obj"), (Vec<u8> = "model/stl"), (Vec<u8> = "application/x-ply"),
                (Vec<u8> = "application/vnd.vtk"), ("application/json"))),
        (status = 400, description = "Unknown format or encoding", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such model", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The model is not ready", body = Problem, content_type = "application/problem+json")))]
async fn model_mean(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
    query: Result<Query<MeanParams>, QueryRejection>,
) -> Result<Response, ApiError> {
    let id = parse_id("model", id)?;
    let Query(q) = query?;
    let out = out_format(q.format.as_deref(), q.encoding.as_deref(), Format::Ply)?;
    let (_, model) = load_model(&st, &tenant, &id).await?;
    let mesh_id = id.clone();
    let (body, content_type) = blocking(&st.cpu_slots, "meshing the mean", move || {
        let mesh = model
            .mesh(model.mean.clone())
            .map_err(|e| ApiError::Internal(format!("meshing the mean of {mesh_id}: {e}")))?;
        Ok(mesh_files::render(&mesh, out))
    })
    .await?;
    Ok(file_response(
        &format!("{id}-mean"),
        body,
        content_type,
        out,
    ))
}

/// Mode k (from 0) at `sd` standard deviations: mean + sd sqrt(lambda_k) phi_k.
#[utoipa::path(get, path = "/v1/models/{id}/modes/{k}", tag = "models",
    params(("id" = String, Path, description = "Model id"),
        ("k" = u32, Path, minimum = 0, description = "Mode index, from 0"), ModelMeshParams),
    responses(
        (status = 200, description = "The mesh file, or `{vertices, faces}` for json",
            content((Vec<u8> = "model/obj"), (Vec<u8> = "model/stl"), (Vec<u8> = "application/x-ply"),
                (Vec<u8> = "application/vnd.vtk"), ("application/json"))),
        (status = 400, description = "Unknown format or encoding, bad sd, or a mode index that is no number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such model, or no mode `k` in it (`k` at or past its number of modes)", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The model is not ready", body = Problem, content_type = "application/problem+json")))]
async fn model_mode(
    State(st): State<AppState>,
    tenant: Tenant,
    path: Result<Path<(String, String)>, PathRejection>,
    query: Result<Query<ModelMeshParams>, QueryRejection>,
) -> Result<Response, ApiError> {
    let Path((id, k)) = path?;
    let id = uuid::Uuid::parse_str(&id)
        .map(|u| u.to_string())
        .map_err(|_| ApiError::not_found("model", id))?;
    let k: usize = k.parse().map_err(|_| {
        ApiError::bad_request(
            "bad_mode",
            format!("mode must be an index from 0, not `{k}`"),
        )
    })?;
    let Query(q) = query?;
    let out = out_format(q.format.as_deref(), q.encoding.as_deref(), Format::Ply)?;
    let sd = q.sd.unwrap_or(3.0);
    validate::sd(sd)?;
    let (_, model) = load_model(&st, &tenant, &id).await?;
    // Mode k of a model with fewer modes is a resource that does not exist: 404, as an
    // unknown model (the document cannot bound k, which depends on the model).
    no_such_mode(&id, k, model.n_modes())?;
    let mesh_id = id.clone();
    let (body, content_type) = blocking(&st.cpu_slots, "meshing a mode", move || {
        let points = model
            .mode(k, sd)
            .map_err(|e| ApiError::Internal(format!("mode {k} of {mesh_id}: {e}")))?;
        let mesh = model
            .mesh(points)
            .map_err(|e| ApiError::Internal(format!("meshing mode {k} of {mesh_id}: {e}")))?;
        Ok(mesh_files::render(&mesh, out))
    })
    .await?;
    Ok(file_response(
        &format!("{id}-mode{k}"),
        body,
        content_type,
        out,
    ))
}

/// 404 for mode `k` of a model with `modes` modes when `k >= modes`.
pub(crate) fn no_such_mode(model_id: &str, k: usize, modes: usize) -> Result<(), ApiError> {
    if k < modes {
        return Ok(());
    }
    Err(ApiError::not_found(
        "mode",
        format!("{k} of model {model_id} (it has {modes} modes, numbered from 0)"),
    ))
}

/// Each training shape's mode coefficients, in standard deviations.
#[utoipa::path(get, path = "/v1/models/{id}/scores", tag = "models",
    params(("id" = String, Path, description = "Model id"), ScoresParams),
    responses(
        (status = 200, description = "`{mesh_ids, scores}`, or CSV with a header row",
            content((ScoresDto = "application/json"), (String = "text/csv"))),
        (status = 400, description = "Unknown format", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such model", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The model is not ready", body = Problem, content_type = "application/problem+json")))]
async fn model_scores(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
    query: Result<Query<ScoresParams>, QueryRejection>,
) -> Result<Response, ApiError> {
    let id = parse_id("model", id)?;
    let Query(q) = query?;
    let csv = match q.format.as_deref() {
        None | Some("json") => false,
        Some("csv") => true,
        Some(f) => {
            return Err(ApiError::bad_request(
                "bad_format",
                format!("format must be json or csv, not `{f}`"),
            ));
        }
    };
    let (record, model) = load_model(&st, &tenant, &id).await?;
    let mesh_ids: Vec<String> = record
        .request
        .get("mesh_ids")
        .and_then(|v| serde_json::from_value(v.clone()).ok())
        .unwrap_or_default();
    if !csv {
        return Ok(Json(ScoresDto {
            mesh_ids,
            scores: model.scores.clone(),
        })
        .into_response());
    }
    let mut text = String::from("mesh_id");
    for k in 0..model.n_modes() {
        text.push_str(&format!(",mode_{k}"));
    }
    text.push('\n');
    for (mesh_id, row) in mesh_ids.iter().zip(&model.scores) {
        text.push_str(mesh_id);
        for b in row {
            // `{:?}` prints the shortest string that parses back to the same f64.
            text.push_str(&format!(",{b:?}"));
        }
        text.push('\n');
    }
    Ok((
        [(header::CONTENT_TYPE, HeaderValue::from_static("text/csv"))],
        text,
    )
        .into_response())
}
