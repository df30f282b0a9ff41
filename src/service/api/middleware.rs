//! Cross-cutting request handling, in one place so no handler has to remember it:
//! - `track`: metrics per matched route and the whole-request timeout (answered as
//!   problem+json, unlike a bare tower timeout);
//! - `guard`: the request id, the API key (401/403), the tenant's limits (429), the
//!   `callback_url` of job-queuing requests, the audit row of every writing request and one
//!   log line per request. Logs and audit rows carry route templates and service-issued ids,
//!   never a key, a path, a query or any other client-given text.

use std::collections::HashSet;
use std::sync::Arc;
use std::time::Instant;

use axum::body::Body;
use axum::extract::{MatchedPath, RawPathParams, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, Uri, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use super::tenant::Tenant;
use crate::service::app::AppState;
use crate::service::auth::destination::{self, AllowList, DestinationError};
use crate::service::auth::{Principal, Scope, Scopes};
use crate::service::store::{self, audit::AuditRecord, keys, usage};
use crate::service::webhooks;

/// Counts and times every routed request by its route template.
pub async fn track(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let start = Instant::now();
    let method = req.method().to_string();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let timeout = state.config.request_timeout;
    let response = match tokio::time::timeout(timeout, next.run(req)).await {
        Ok(r) => r,
        Err(_) => ApiError::Timeout {
            seconds: timeout.as_secs(),
        }
        .into_response(),
    };
    state.metrics.observe_request(
        &method,
        &route,
        response.status().as_u16(),
        start.elapsed().as_secs_f64(),
    );
    response
}

/// What the guard knows about the routes, read once from the OpenAPI document so that a route
/// added later is classified by what it declares.
#[derive(Debug, Default)]
pub struct RouteTable {
    /// (method, template) of operations that answer 202 with a job: they take `callback_url`
    /// and count against the tenant's job limit.
    queuing: HashSet<(String, String)>,
    /// (method, template) of operations that take a mesh file as the body: they count against
    /// the tenant's byte limit.
    uploads: HashSet<(String, String)>,
    /// Non-public webhook destinations the operator allows.
    allow: AllowList,
}

impl RouteTable {
    pub fn new(doc: &utoipa::openapi::OpenApi, allow: AllowList) -> RouteTable {
        let mut t = RouteTable {
            allow,
            ..RouteTable::default()
        };
        let Ok(json) = serde_json::to_value(doc) else {
            return t;
        };
        let Some(paths) = json.get("paths").and_then(|p| p.as_object()) else {
            return t;
        };
        for (path, item) in paths {
            let Some(ops) = item.as_object() else {
                continue;
            };
            for (method, op) in ops.iter().filter(|(m, _)| is_method(m)) {
                let key = (method.to_ascii_uppercase(), path.clone());
                if op.pointer("/responses/202").is_some() {
                    t.queuing.insert(key.clone());
                }
                if op.pointer("/requestBody/content/model~1stl").is_some() {
                    t.uploads.insert(key);
                }
            }
        }
        t
    }

    pub fn is_queuing(&self, method: &Method, route: &str) -> bool {
        self.queuing
            .contains(&(method.as_str().to_string(), route.to_string()))
    }

    pub fn is_upload(&self, method: &Method, route: &str) -> bool {
        self.uploads
            .contains(&(method.as_str().to_string(), route.to_string()))
    }

    /// The queuing operations (for the OpenAPI document).
    pub fn queuing(&self) -> impl Iterator<Item = &(String, String)> {
        self.queuing.iter()
    }
}

/// Whether a key of an OpenAPI path item names an operation (not `parameters`, `summary`).
pub fn is_method(key: &str) -> bool {
    matches!(
        key,
        "get" | "put" | "post" | "delete" | "options" | "head" | "patch" | "trace"
    )
}

/// Routes outside `/v1/` (health, readiness, metrics, the dashboard page) need no key.
pub fn is_open(route: &str) -> bool {
    !route.starts_with("/v1/")
}

/// The scope an operation needs: `admin` for keys, the webhook secret and the audit log,
/// `read` for every other GET, `write` for everything else. `None` for open routes.
pub fn required_scope(method: &Method, route: &str) -> Option<Scope> {
    if is_open(route) {
        return None;
    }
    let admin = ["/v1/keys", "/v1/audit", "/v1/webhooks"];
    if admin
        .iter()
        .any(|a| route == *a || route.starts_with(&format!("{a}/")))
    {
        return Some(Scope::Admin);
    }
    if is_reading(method) {
        Some(Scope::Read)
    } else {
        Some(Scope::Write)
    }
}

fn is_reading(method: &Method) -> bool {
    matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS)
}

/// The API key, the limits, the callback, the audit row and the log line of one request.
pub async fn guard(
    State((st, routes)): State<(AppState, Arc<RouteTable>)>,
    params: Result<RawPathParams, axum::extract::rejection::RawPathParamsRejection>,
    req: Request,
    next: Next,
) -> Response {
    let start = Instant::now();
    let request_id = uuid::Uuid::new_v4().to_string();
    let method = req.method().clone();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    // Only a service-issued id (a UUID) is ever recorded; anything else in the path is
    // client-given text.
    let path_id = params.ok().and_then(|p| {
        p.iter()
            .find(|(k, _)| *k == "id")
            .and_then(|(_, v)| uuid::Uuid::parse_str(v).ok())
            .map(|u| u.to_string())
    });

    let mut principal = None;
    let mut response = match required_scope(&method, &route) {
        None => next.run(req).await,
        Some(scope) => match authenticate(&st, req.headers()).await {
            Err(e) => e.into_response(),
            Ok(p) => {
                principal = Some(p.clone());
                match admit(&st, &routes, &p, scope, &method, &route, req).await {
                    Err(e) => e.into_response(),
                    Ok((mut req, callback)) => {
                        req.extensions_mut().insert(p);
                        match callback {
                            Some(url) => webhooks::CALLBACK_URL.scope(url, next.run(req)).await,
                            None => next.run(req).await,
                        }
                    }
                }
            }
        },
    };
    let status = response.status().as_u16();
    if let Ok(v) = HeaderValue::from_str(&request_id) {
        response.headers_mut().insert("x-request-id", v);
    }

    if let Some(p) = &principal
        && !is_reading(&method)
    {
        let resource_id = path_id.or_else(|| created_id(response.headers()));
        let record = AuditRecord {
            // Time-ordered (v7, monotonic within the process): rows written in the same
            // millisecond still list in the order they were written.
            id: uuid::Uuid::now_v7().to_string(),
            created_at: store::now_ms(),
            key_id: p.key_id.clone(),
            tenant_id: p.tenant.clone(),
            method: method.to_string(),
            route: route.clone(),
            resource_id,
            status: i64::from(status),
            request_id: request_id.clone(),
        };
        if let Err(e) = store::audit::append(&st.db, &record).await {
            tracing::error!(request_id = %request_id, error = %e, "audit row not written");
        }
    }
    let ms = start.elapsed().as_secs_f64() * 1e3;
    let (tenant, key_id) = principal.as_ref().map_or(("-", "-"), |p| {
        (p.tenant.as_str(), p.key_id.as_deref().unwrap_or("-"))
    });
    if is_open(&route) {
        tracing::debug!(%request_id, %method, %route, status, ms, "request");
    } else {
        tracing::info!(%request_id, %method, %route, status, tenant, key_id, ms, "request");
    }
    response
}

/// The id a creation answered with, from its `Location` (`/v1/meshes/{id}`, `/v1/jobs/{id}`).
fn created_id(headers: &HeaderMap) -> Option<String> {
    let loc = headers.get(header::LOCATION)?.to_str().ok()?;
    let last = loc.rsplit('/').next()?;
    uuid::Uuid::parse_str(last).ok().map(|u| u.to_string())
}

/// The principal of a request: the tenant and scopes of its bearer key, or the keyless
/// loopback mode when no key exists yet and none is required.
async fn authenticate(st: &AppState, headers: &HeaderMap) -> Result<Principal, ApiError> {
    let Some(value) = headers.get(header::AUTHORIZATION) else {
        if st.config.require_auth || keys::any_exist(&st.db).await? {
            return Err(ApiError::Unauthorized(
                "an API key is required: send `Authorization: Bearer <key>` (an administrator \
                 creates keys with `aorta-ssm keys create`)"
                    .into(),
            ));
        }
        return Ok(Principal {
            tenant: Tenant::DEFAULT.to_string(),
            key_id: None,
            scopes: Scopes::all(),
        });
    };
    let invalid = || ApiError::Unauthorized("the API key is not valid (unknown or revoked)".into());
    let text = value.to_str().map_err(|_| invalid())?;
    let (scheme, token) = text.split_once(' ').ok_or_else(invalid)?;
    if !scheme.eq_ignore_ascii_case("bearer") {
        return Err(ApiError::Unauthorized(
            "the Authorization header must use the Bearer scheme".into(),
        ));
    }
    let key = keys::authenticate(&st.db, token.trim())
        .await?
        .ok_or_else(invalid)?;
    if let Err(e) = keys::touch(&st.db, &key).await {
        tracing::warn!(key_id = %key.id, error = %e, "could not record the key's last use");
    }
    Ok(Principal {
        tenant: key.tenant_id,
        key_id: Some(key.id),
        scopes: key.scopes,
    })
}

/// Scope, limits and callback of an authenticated request; returns the request to run (its
/// `callback_url` taken out) and the checked callback.
async fn admit(
    st: &AppState,
    routes: &RouteTable,
    p: &Principal,
    scope: Scope,
    method: &Method,
    route: &str,
    req: Request,
) -> Result<(Request, Option<String>), ApiError> {
    if !p.scopes.allows(scope) {
        return Err(ApiError::Forbidden(format!(
            "this key lacks the `{}` scope that {method} {route} needs",
            scope.as_str()
        )));
    }
    let queuing = routes.is_queuing(method, route);
    if queuing && st.config.max_tenant_jobs > 0 {
        let active = usage::active_jobs(&st.db, &p.tenant).await?;
        if active >= i64::try_from(st.config.max_tenant_jobs).unwrap_or(i64::MAX) {
            return Err(ApiError::TooManyRequests {
                code: "too_many_jobs",
                detail: format!(
                    "this tenant has {active} queued or running jobs, the limit is {}; retry \
                     when some have ended",
                    st.config.max_tenant_jobs
                ),
                retry_after: 30,
            });
        }
    }
    if routes.is_upload(method, route) && st.config.max_tenant_bytes > 0 {
        let used = u64::try_from(usage::stored_bytes(&st.db, &p.tenant).await?).unwrap_or(0);
        let incoming = req
            .headers()
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse::<u64>().ok())
            .unwrap_or(0);
        if used.saturating_add(incoming) > st.config.max_tenant_bytes {
            return Err(ApiError::TooManyRequests {
                code: "storage_quota",
                detail: format!(
                    "this tenant stores {used} bytes of uploads; {incoming} more would pass its \
                     limit of {} bytes; delete meshes or retry later",
                    st.config.max_tenant_bytes
                ),
                retry_after: 3600,
            });
        }
    }
    if !queuing {
        return Ok((req, None));
    }
    take_callback(routes, req).await
}

/// Takes `callback_url` out of the query or the top level of a JSON body (so the handler sees
/// the request it declares), and checks it against the destination rules.
async fn take_callback(
    routes: &RouteTable,
    req: Request,
) -> Result<(Request, Option<String>), ApiError> {
    let (mut parts, body) = req.into_parts();
    let mut found: Option<String> = None;
    if let Some(q) = parts.uri.query() {
        let pairs: Vec<(String, String)> = url::form_urlencoded::parse(q.as_bytes())
            .map(|(k, v)| (k.into_owned(), v.into_owned()))
            .collect();
        if pairs.iter().any(|(k, _)| k == "callback_url") {
            let mut rest = url::form_urlencoded::Serializer::new(String::new());
            for (k, v) in &pairs {
                if k == "callback_url" {
                    found = Some(v.clone());
                } else {
                    rest.append_pair(k, v);
                }
            }
            let rest = rest.finish();
            let pq = if rest.is_empty() {
                parts.uri.path().to_string()
            } else {
                format!("{}?{rest}", parts.uri.path())
            };
            let mut uri = parts.uri.clone().into_parts();
            uri.path_and_query = pq.parse().ok();
            parts.uri = Uri::from_parts(uri).map_err(|e| ApiError::Internal(e.to_string()))?;
        }
    }
    let is_json = parts
        .headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|c| {
            c.trim_start()
                .to_ascii_lowercase()
                .starts_with("application/json")
        });
    let body = if is_json {
        // Job requests' JSON bodies are options objects: small. The limit keeps a hostile one
        // from being buffered whole.
        const LIMIT: usize = 4 * 1024 * 1024;
        let bytes =
            axum::body::to_bytes(body, LIMIT)
                .await
                .map_err(|_| ApiError::PayloadTooLarge {
                    limit: LIMIT as u64,
                })?;
        match serde_json::from_slice::<serde_json::Value>(&bytes) {
            Ok(serde_json::Value::Object(mut map)) if map.contains_key("callback_url") => {
                let v = map.remove("callback_url");
                match v {
                    Some(serde_json::Value::String(s)) => {
                        if found.is_some() {
                            return Err(ApiError::bad_request(
                                "bad_callback_url",
                                "give callback_url once: in the query or in the body",
                            ));
                        }
                        found = Some(s);
                    }
                    Some(serde_json::Value::Null) => {}
                    _ => {
                        return Err(ApiError::bad_request(
                            "bad_callback_url",
                            "callback_url must be a string",
                        ));
                    }
                }
                let rewritten = serde_json::to_vec(&map).unwrap_or_default();
                parts.headers.remove(header::CONTENT_LENGTH);
                parts
                    .headers
                    .insert(header::CONTENT_LENGTH, HeaderValue::from(rewritten.len()));
                Body::from(rewritten)
            }
            // Not an object, or no callback: the handler judges the original bytes.
            _ => Body::from(bytes),
        }
    } else {
        body
    };
    let req = Request::from_parts(parts, body);
    let Some(raw) = found else {
        return Ok((req, None));
    };
    let url = destination::parse_url(&raw)
        .map_err(|e| ApiError::bad_request("bad_callback_url", e.to_string()))?;
    destination::resolve(&url, &routes.allow)
        .await
        .map_err(|e| match e {
            DestinationError::Refused(_) | DestinationError::Unresolvable(_) => {
                ApiError::unprocessable("callback_refused", e.to_string())
            }
            other => ApiError::bad_request("bad_callback_url", other.to_string()),
        })?;
    Ok((req, Some(url.to_string())))
}
