//! Liveness, readiness (database and blob store reachable) and Prometheus metrics.

use axum::Json;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use serde::Serialize;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::{ApiError, Problem};
use crate::service::app::AppState;
use crate::service::jobs::queue;
use crate::service::store;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(health))
        .routes(routes!(ready))
        .routes(routes!(metrics))
}

/// Health or readiness status.
#[derive(Debug, Serialize, ToSchema)]
pub struct Status {
    /// `ok` or `ready`.
    pub status: String,
    pub version: String,
}

/// Liveness: the process answers.
#[utoipa::path(get, path = "/health", tag = "health",
    responses((status = 200, description = "Alive", body = Status)))]
async fn health() -> Json<Status> {
    Json(Status {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
    })
}

/// Readiness: the database and the blob store answer.
#[utoipa::path(get, path = "/ready", tag = "health",
    responses(
        (status = 200, description = "Ready", body = Status),
        (status = 503, description = "A dependency is unreachable", body = Problem,
            content_type = "application/problem+json")))]
async fn ready(State(st): State<AppState>) -> Result<Json<Status>, ApiError> {
    st.db
        .ping()
        .await
        .map_err(|e| ApiError::Unavailable(format!("database: {e}")))?;
    st.blobs
        .ping()
        .await
        .map_err(|e| ApiError::Unavailable(format!("blob store: {e}")))?;
    Ok(Json(Status {
        status: "ready".into(),
        version: env!("CARGO_PKG_VERSION").into(),
    }))
}

/// Prometheus text: requests by route and status, latency, job run seconds of this process;
/// and from the database, so the same for every process sharing it: jobs by state, queue depth
/// (in all and by kind), ended jobs and their seconds by kind and state, live worker processes.
#[utoipa::path(get, path = "/metrics", tag = "health",
    responses((status = 200, description = "Prometheus text exposition", body = String,
        content_type = "text/plain")))]
async fn metrics(State(st): State<AppState>) -> Result<impl IntoResponse, ApiError> {
    let by_state = store::jobs::count_by_state(&st.db).await?;
    let depth = queue::depth(&st.db).await?;
    let by_state: Vec<(&str, i64)> = by_state.iter().map(|(s, n)| (s.as_str(), *n)).collect();
    let cluster = crate::service::metrics::ClusterGauges {
        queued_by_kind: store::jobs::queued_by_kind(&st.db).await?,
        ended: store::jobs::ended_by_kind(&st.db).await?,
        live_workers: store::jobs::live_workers(&st.db, 10_000).await?,
    };
    let mut text = st.metrics.render(&by_state, depth);
    text.push_str(&cluster.render());
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text))
}
