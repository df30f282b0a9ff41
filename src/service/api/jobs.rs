//! `/v1/jobs`: list, show, cancel, and follow a job as Server-Sent Events.

use std::convert::Infallible;
use std::time::Duration;

use axum::Json;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures::Stream;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::{ApiError, Problem};
use super::meshes::{page_params, parse_id};
use super::tenant::Tenant;
use crate::service::app::AppState;
use crate::service::store::jobs::{JobFilter, JobRecord, JobState};
use crate::service::store::{self, to_datetime};

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_jobs))
        .routes(routes!(get_job))
        .routes(routes!(cancel_job))
        .routes(routes!(job_events))
}

/// Why a job failed.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct JobErrorDto {
    /// Stable code (`truncated`, `mesh_not_found`, `lease_expired`, ...).
    pub code: String,
    pub message: String,
}

/// Where the delivery of the job's `callback_url` is.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct WebhookDto {
    /// `pending` (the job runs, or a retry is due), `delivered` or `failed` (retries gave up).
    pub state: String,
    /// Attempts made so far.
    pub attempts: i64,
    /// HTTP status of the last attempt, when the receiver answered.
    pub last_status: Option<i64>,
    /// Why the last attempt failed.
    pub last_error: Option<String>,
}

/// A background job (SPEC 2).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct JobDto {
    pub id: String,
    /// `report`, later `preprocess`, `train`, `fit`.
    pub kind: String,
    /// `queued`, `running`, `succeeded`, `failed` or `cancelled`.
    pub state: String,
    /// Fraction done, 0..1.
    pub progress: f64,
    /// What the job is doing now.
    pub stage: Option<String>,
    /// Runs started so far (a retry or a taken-over lease adds one).
    pub attempts: i64,
    pub max_attempts: i64,
    /// Cancellation was asked for; a running job stops at its next checkpoint.
    pub cancel_requested: bool,
    /// The worker that ran (or runs) the latest attempt: `<process incarnation>/<worker>`.
    /// Absent before the first run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worker_id: Option<String>,
    pub created_at: chrono::DateTime<chrono::Utc>,
    pub started_at: Option<chrono::DateTime<chrono::Utc>>,
    pub finished_at: Option<chrono::DateTime<chrono::Utc>>,
    pub updated_at: chrono::DateTime<chrono::Utc>,
    /// Set when the job failed (and kept while a retry is queued).
    pub error: Option<JobErrorDto>,
    /// Ids of what the job made (`{mesh_id}`, `{surface_id}`, `{model_id}`, `{fit_id}`).
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    /// The delivery of `callback_url`; absent when the job was queued without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub webhook: Option<WebhookDto>,
    /// The jobs this one waits for: a training's `preprocess` jobs, one per mesh. It stays
    /// `queued` (stage `waiting`, progress rising as they end) until all of them have ended.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub depends_on: Vec<String>,
}

impl From<JobRecord> for JobDto {
    fn from(j: JobRecord) -> JobDto {
        let error = match (j.error_code, j.error_message) {
            (Some(code), message) => Some(JobErrorDto {
                code,
                message: message.unwrap_or_default(),
            }),
            _ => None,
        };
        JobDto {
            id: j.id,
            kind: j.kind,
            state: j.state.as_str().to_string(),
            progress: j.progress,
            stage: j.stage,
            attempts: j.attempts,
            max_attempts: j.max_attempts,
            cancel_requested: j.cancel_requested,
            worker_id: j.worker_id,
            created_at: to_datetime(j.created_at),
            started_at: j.started_at.map(to_datetime),
            finished_at: j.finished_at.map(to_datetime),
            updated_at: to_datetime(j.updated_at),
            error,
            result: j.result,
            webhook: j.webhook.map(|w| WebhookDto {
                state: w.state,
                attempts: w.attempts,
                last_status: w.last_status,
                last_error: w.last_error,
            }),
            depends_on: j.depends_on,
        }
    }
}

/// 202 with the job and `Location: /v1/jobs/{id}`: the answer of every enqueuing POST.
pub fn accepted(job: JobRecord) -> Response {
    let location = HeaderValue::from_str(&format!("/v1/jobs/{}", job.id))
        .unwrap_or_else(|_| HeaderValue::from_static("/v1/jobs"));
    (
        StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        Json(JobDto::from(job)),
    )
        .into_response()
}

/// A page of jobs.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct JobList {
    pub items: Vec<JobDto>,
    pub next_cursor: Option<String>,
}

/// Filters and pagination of `GET /v1/jobs`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct JobListParams {
    /// Only jobs in this state.
    #[param(value_type = Option<crate::service::api::validate::JobStateParam>)]
    pub state: Option<String>,
    /// Only jobs of this kind.
    pub kind: Option<String>,
    /// Items per page, 1..=200 (default 50).
    #[param(minimum = 1, maximum = 200)]
    pub limit: Option<u32>,
    /// `next_cursor` of the previous page.
    #[param(
        pattern = "^-?[0-9]{1,18}_[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$"
    )]
    pub cursor: Option<String>,
}

/// List jobs, newest first.
#[utoipa::path(get, path = "/v1/jobs", tag = "jobs", params(JobListParams),
    responses(
        (status = 200, description = "A page of jobs", body = JobList),
        (status = 400, description = "Bad filter, limit or cursor", body = Problem, content_type = "application/problem+json")))]
async fn list_jobs(
    State(st): State<AppState>,
    tenant: Tenant,
    query: Result<Query<JobListParams>, QueryRejection>,
) -> Result<Json<JobList>, ApiError> {
    let Query(q) = query?;
    let (limit, cursor) = page_params(q.limit, q.cursor.as_deref())?;
    let state = match q.state.as_deref() {
        None => None,
        Some(s) => Some(JobState::parse(s).ok_or_else(|| {
            ApiError::bad_request(
                "bad_state",
                format!("state must be queued, running, succeeded, failed or cancelled, not `{s}`"),
            )
        })?),
    };
    let filter = JobFilter {
        state,
        kind: q.kind,
    };
    let page = store::jobs::list(&st.db, tenant.id(), &filter, limit, cursor.as_ref()).await?;
    Ok(Json(JobList {
        items: page.items.into_iter().map(JobDto::from).collect(),
        next_cursor: page.next_cursor.map(|c| c.encode()),
    }))
}

/// Show one job.
#[utoipa::path(get, path = "/v1/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "The job", body = JobDto),
        (status = 404, description = "No such job", body = Problem, content_type = "application/problem+json")))]
async fn get_job(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<JobDto>, ApiError> {
    let id = parse_id("job", id)?;
    let job = store::jobs::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("job", &id))?;
    Ok(Json(job.into()))
}

/// Cancel a job: a queued job is cancelled at once, a running one stops at its next
/// checkpoint. A job that already ended answers 409.
#[utoipa::path(post, path = "/v1/jobs/{id}/cancel", tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "Cancelled, or cancellation requested", body = JobDto),
        (status = 404, description = "No such job", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The job already succeeded or failed", body = Problem, content_type = "application/problem+json")))]
async fn cancel_job(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<JobDto>, ApiError> {
    let id = parse_id("job", id)?;
    let job = store::jobs::request_cancel(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("job", &id))?;
    if matches!(job.state, JobState::Succeeded | JobState::Failed) {
        return Err(ApiError::Conflict {
            code: "job_finished",
            detail: format!("job {id} already {}", job.state.as_str()),
        });
    }
    Ok(Json(job.into()))
}

/// Follow a job: Server-Sent Events named `job`, each with the job as JSON, sent whenever its
/// state, progress or stage changes, ending after the job ends.
///
/// The stream polls the database rather than an in-process channel, so it sees jobs run by any
/// worker process sharing the database.
#[utoipa::path(get, path = "/v1/jobs/{id}/events", tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "`text/event-stream` of `job` events (JobDto JSON)",
            content_type = "text/event-stream", body = String),
        (status = 404, description = "No such job", body = Problem, content_type = "application/problem+json")))]
async fn job_events(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let id = parse_id("job", id)?;
    let first = store::jobs::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("job", &id))?;
    struct Follow {
        st: AppState,
        tenant: String,
        id: String,
        /// A record already read and not yet looked at (the first one).
        pending: Option<JobRecord>,
        /// What the last event showed.
        last: Option<(JobState, u64, Option<String>)>,
        done: bool,
    }
    let init = Follow {
        st,
        tenant: tenant.0,
        id,
        pending: Some(first),
        last: None,
        done: false,
    };
    let stream = futures::stream::unfold(init, |mut f| async move {
        loop {
            if f.done {
                return None;
            }
            let job = match f.pending.take() {
                Some(j) => j,
                None => {
                    tokio::time::sleep(Duration::from_millis(200)).await;
                    match store::jobs::get(&f.st.db, &f.tenant, &f.id).await {
                        Ok(Some(j)) => j,
                        // Deleted or unreadable: end the stream rather than spin.
                        Ok(None) | Err(_) => return None,
                    }
                }
            };
            let key = (job.state, job.progress.to_bits(), job.stage.clone());
            let changed = f.last.as_ref() != Some(&key);
            f.last = Some(key);
            f.done = job.state.is_terminal();
            if changed {
                let data = serde_json::to_string(&JobDto::from(job)).unwrap_or_default();
                return Some((Ok(Event::default().event("job").data(data)), f));
            }
        }
    });
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()))
}
