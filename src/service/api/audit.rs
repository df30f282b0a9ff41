//! `GET /v1/audit` (admin scope): the tenant's audit log, newest first, filtered by time and
//! resource, paged like every other list.

use axum::Json;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::{ApiError, Problem};
use super::meshes::page_params;
use super::tenant::Tenant;
use crate::service::app::AppState;
use crate::service::store::audit::{self, AuditFilter, AuditRecord};
use crate::service::store::to_datetime;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(list_audit))
}

/// One audited (writing) request. No client-given names: the route is a template, the
/// resource a service-issued id.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct AuditDto {
    pub id: String,
    pub time: chrono::DateTime<chrono::Utc>,
    /// The key that made the request; absent in the keyless loopback mode.
    pub key_id: Option<String>,
    pub tenant: String,
    pub method: String,
    /// The route template, e.g. `/v1/meshes/{id}`.
    pub route: String,
    /// The resource acted on, or the one created (from `Location`).
    pub resource_id: Option<String>,
    /// The HTTP status answered.
    pub status: i64,
    /// Also in the response's `X-Request-Id` and the server log.
    pub request_id: String,
}

impl From<AuditRecord> for AuditDto {
    fn from(r: AuditRecord) -> AuditDto {
        AuditDto {
            id: r.id,
            time: to_datetime(r.created_at),
            key_id: r.key_id,
            tenant: r.tenant_id,
            method: r.method,
            route: r.route,
            resource_id: r.resource_id,
            status: r.status,
            request_id: r.request_id,
        }
    }
}

/// A page of audit entries.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct AuditList {
    pub items: Vec<AuditDto>,
    pub next_cursor: Option<String>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct AuditParams {
    /// Entries at or after this time (RFC 3339).
    #[param(format = DateTime)]
    pub since: Option<String>,
    /// Entries before this time (RFC 3339).
    #[param(format = DateTime)]
    pub until: Option<String>,
    /// Only entries about this resource id.
    pub resource_id: Option<String>,
    /// Items per page, 1..=200 (default 50).
    #[param(minimum = 1, maximum = 200)]
    pub limit: Option<u32>,
    /// `next_cursor` of the previous page.
    #[param(
        pattern = "^-?[0-9]{1,18}_[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$"
    )]
    pub cursor: Option<String>,
}

fn parse_time(what: &str, s: Option<&str>) -> Result<Option<i64>, ApiError> {
    s.map(|s| {
        chrono::DateTime::parse_from_rfc3339(s)
            .map(|t| t.timestamp_millis())
            .map_err(|_| {
                ApiError::bad_request("bad_time", format!("{what} must be an RFC 3339 time"))
            })
    })
    .transpose()
}

/// The tenant's audit log, newest first.
#[utoipa::path(get, path = "/v1/audit", tag = "admin", params(AuditParams),
    responses(
        (status = 200, description = "A page of audit entries", body = AuditList),
        (status = 400, description = "Bad time, limit or cursor", body = Problem, content_type = "application/problem+json")))]
async fn list_audit(
    State(st): State<AppState>,
    tenant: Tenant,
    query: Result<Query<AuditParams>, QueryRejection>,
) -> Result<Json<AuditList>, ApiError> {
    let Query(q) = query?;
    let (limit, cursor) = page_params(q.limit, q.cursor.as_deref())?;
    let filter = AuditFilter {
        since: parse_time("since", q.since.as_deref())?,
        until: parse_time("until", q.until.as_deref())?,
        resource_id: q.resource_id,
    };
    let page = audit::list(&st.db, Some(tenant.id()), &filter, limit, cursor.as_ref()).await?;
    Ok(Json(AuditList {
        items: page.items.into_iter().map(AuditDto::from).collect(),
        next_cursor: page.next_cursor.map(|c| c.encode()),
    }))
}
