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

/// Prometheus text: requests by route and status, latency, jobs by state, queue depth, job
/// seconds.
#[utoipa::path(get, path = "/metrics", tag = "health",
    responses((status = 200, description = "Prometheus text exposition", body = String,
        content_type = "text/plain")))]
async fn metrics(State(st): State<AppState>) -> Result<impl IntoResponse, ApiError> {
    let by_state = store::jobs::count_by_state(&st.db).await?;
    let depth = queue::depth(&st.db).await?;
    let by_state: Vec<(&str, i64)> = by_state.iter().map(|(s, n)| (s.as_str(), *n)).collect();
    Ok((
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        st.metrics.render(&by_state, depth),
    ))
}
