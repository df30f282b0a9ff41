//! `/v1/keys` and `/v1/webhooks/secret` (admin scope): the caller's tenant's API keys (the key
//! itself is shown once, at creation; only its hash is kept) and the secret that signs its
//! webhooks.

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

use super::error::{ApiError, Problem};
use super::meshes::{page_params, parse_id};
use super::tenant::Tenant;
use crate::service::app::AppState;
use crate::service::auth::Scopes;
use crate::service::store::keys::{self, KeyRecord};
use crate::service::store::to_datetime;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_keys, create_key))
        .routes(routes!(revoke_key))
        .routes(routes!(get_webhook_secret))
        .routes(routes!(rotate_webhook_secret))
}

/// An API key as listed: never the key itself.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct KeyDto {
    pub id: String,
    pub tenant: String,
    /// Expanded: `["read"]`, `["read", "write"]` or `["read", "write", "admin"]`.
    pub scopes: Vec<String>,
    pub created_at: chrono::DateTime<chrono::Utc>,
    /// Last request made with it (recorded at most once a minute).
    pub last_used_at: Option<chrono::DateTime<chrono::Utc>>,
    /// Set once revoked; a revoked key is refused (401).
    pub revoked_at: Option<chrono::DateTime<chrono::Utc>>,
}

impl From<KeyRecord> for KeyDto {
    fn from(k: KeyRecord) -> KeyDto {
        KeyDto {
            id: k.id,
            tenant: k.tenant_id,
            scopes: k.scopes.names().into_iter().map(str::to_string).collect(),
            created_at: to_datetime(k.created_at),
            last_used_at: k.last_used_at.map(to_datetime),
            revoked_at: k.revoked_at.map(to_datetime),
        }
    }
}

/// A new key: the only time the key is shown.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct CreatedKey {
    /// Send as `Authorization: Bearer <key>`. Not retrievable later.
    pub key: String,
    #[serde(flatten)]
    pub record: KeyDto,
}

/// Body of `POST /v1/keys`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateKey {
    /// The highest scope decides: `["read"]`, `["write"]` (read and write) or `["admin"]`.
    #[schema(min_items = 1)]
    pub scopes: Vec<String>,
}

/// A page of keys.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct KeyList {
    pub items: Vec<KeyDto>,
    pub next_cursor: Option<String>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct KeyListParams {
    /// Items per page, 1..=200 (default 50).
    #[param(minimum = 1, maximum = 200)]
    pub limit: Option<u32>,
    /// `next_cursor` of the previous page.
    #[param(
        pattern = "^-?[0-9]{1,18}_[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$"
    )]
    pub cursor: Option<String>,
}

/// The tenant's webhook signing secret.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct WebhookSecret {
    /// HMAC-SHA256 key of `X-Aorta-Ssm-Signature`.
    pub secret: String,
}

/// List the tenant's API keys, newest first (revoked ones included).
#[utoipa::path(get, path = "/v1/keys", tag = "admin", params(KeyListParams),
    responses(
        (status = 200, description = "A page of keys", body = KeyList),
        (status = 400, description = "Bad limit or cursor", body = Problem, content_type = "application/problem+json")))]
async fn list_keys(
    State(st): State<AppState>,
    tenant: Tenant,
    query: Result<Query<KeyListParams>, QueryRejection>,
) -> Result<Json<KeyList>, ApiError> {
    let Query(q) = query?;
    let (limit, cursor) = page_params(q.limit, q.cursor.as_deref())?;
    let page = keys::list(&st.db, Some(tenant.id()), limit, cursor.as_ref()).await?;
    Ok(Json(KeyList {
        items: page.items.into_iter().map(KeyDto::from).collect(),
        next_cursor: page.next_cursor.map(|c| c.encode()),
    }))
}

/// Create an API key for the caller's tenant; the answer is the only place the key appears.
#[utoipa::path(post, path = "/v1/keys", tag = "admin", request_body = CreateKey,
    responses(
        (status = 201, description = "Created", body = CreatedKey,
            headers(("Location" = String, description = "/v1/keys/{id}"))),
        (status = 400, description = "Bad body or unknown scope", body = Problem, content_type = "application/problem+json")))]
async fn create_key(
    State(st): State<AppState>,
    tenant: Tenant,
    body: Bytes,
) -> Result<Response, ApiError> {
    let req: CreateKey = serde_json::from_slice(&body)
        .map_err(|e| ApiError::bad_request("bad_request", format!("key request: {e}")))?;
    let scopes =
        Scopes::parse(&req.scopes.join(",")).map_err(|e| ApiError::bad_request("bad_scopes", e))?;
    let (record, secret) = keys::create(&st.db, tenant.id(), &scopes).await?;
    let location = HeaderValue::from_str(&format!("/v1/keys/{}", record.id))
        .unwrap_or_else(|_| HeaderValue::from_static("/v1/keys"));
    Ok((
        StatusCode::CREATED,
        [
            (header::LOCATION, location),
            (header::CACHE_CONTROL, HeaderValue::from_static("no-store")),
        ],
        Json(CreatedKey {
            key: secret,
            record: record.into(),
        }),
    )
        .into_response())
}

/// Revoke an API key of the tenant: the next request with it answers 401.
#[utoipa::path(delete, path = "/v1/keys/{id}", tag = "admin",
    params(("id" = String, Path, description = "Key id")),
    responses(
        (status = 204, description = "Revoked (also when it already was)"),
        (status = 404, description = "No such key", body = Problem, content_type = "application/problem+json")))]
async fn revoke_key(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let id = parse_id("key", id)?;
    keys::revoke(&st.db, Some(tenant.id()), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("key", &id))?;
    Ok(StatusCode::NO_CONTENT)
}

/// The secret that signs the tenant's webhooks.
#[utoipa::path(get, path = "/v1/webhooks/secret", tag = "admin",
    responses((status = 200, description = "The secret", body = WebhookSecret)))]
async fn get_webhook_secret(
    State(st): State<AppState>,
    tenant: Tenant,
) -> Result<Response, ApiError> {
    let secret = keys::webhook_secret(&st.db, tenant.id()).await?;
    Ok(no_store(WebhookSecret { secret }))
}

/// Replace the tenant's webhook secret; deliveries from now on are signed with the new one.
#[utoipa::path(post, path = "/v1/webhooks/secret/rotate", tag = "admin",
    responses((status = 200, description = "The new secret", body = WebhookSecret)))]
async fn rotate_webhook_secret(
    State(st): State<AppState>,
    tenant: Tenant,
) -> Result<Response, ApiError> {
    let secret = keys::rotate_webhook_secret(&st.db, tenant.id()).await?;
    Ok(no_store(WebhookSecret { secret }))
}

fn no_store(body: WebhookSecret) -> Response {
    (
        [(header::CACHE_CONTROL, HeaderValue::from_static("no-store"))],
        Json(body),
    )
        .into_response()
}
