//! HTTP API v1 (SPEC 2): one file per resource, each with its `router()`, registered through
//! utoipa-axum's `OpenApiRouter` so that routes and the OpenAPI document cannot drift.

pub mod audit;
pub mod dashboard;
pub mod error;
pub mod fits;
pub mod health;
mod image_upload;
pub mod jobs;
pub mod keys;
pub mod meshes;
pub mod middleware;
pub mod model_files;
pub mod models;
pub mod pictures;
pub mod samples;
mod security;
pub mod surfaces;
pub mod tenant;
mod upload;
pub mod validate;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_swagger_ui::SwaggerUi;

use std::sync::Arc;

use crate::service::app::AppState;
use crate::service::auth::destination::AllowList;
use error::ApiError;

#[derive(OpenApi)]
#[openapi(
    info(
        title = "aorta-ssm",
        description = "Statistical shape models of the aorta from CT triangle meshes.",
        license(name = "Apache-2.0", identifier = "Apache-2.0")
    ),
    tags(
        (name = "health", description = "Liveness, readiness and metrics"),
        (name = "meshes", description = "Uploaded triangle meshes and their reports"),
        (name = "surfaces", description = "Preprocessing: meshes to fitted B-spline surfaces"),
        (name = "models", description = "Statistical shape models: training, mean, modes, scores, samples, export and import"),
        (name = "fits", description = "Fits of a model to patient scans: coefficients, pose, distances, meshes"),
        (name = "jobs", description = "Durable background jobs"),
        (name = "admin", description = "API keys, the webhook secret and the audit log (admin scope)"),
        (name = "dashboard", description = "The web page at `/` and its embedded files")
    ),
    // The enums of query parameters (`value_type` does not register them on its own).
    components(schemas(
        validate::MeshOutFormat,
        validate::MeshInFormat,
        validate::FitOutFormat,
        validate::EncodingParam,
        validate::PictureFormatParam,
        validate::ChartParam,
        validate::UnitsParam,
        validate::ScoresFormat,
        validate::ExportFormat,
        validate::JobStateParam,
        validate::StageParam
    ))
)]
struct ApiDoc;

/// All routes with their OpenAPI operations, before state is attached.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .merge(health::router())
        .merge(meshes::router())
        .merge(surfaces::router())
        .merge(models::router())
        .merge(samples::router())
        .merge(model_files::router())
        .merge(fits::router())
        .merge(jobs::router())
        .merge(keys::router())
        .merge(audit::router())
        .merge(pictures::router())
        .merge(dashboard::router())
}

/// All routes with the security model written into their document: the bearer scheme on
/// every `/v1` operation, and the 401/403/429 answers the guard gives.
fn secured() -> (Router<AppState>, utoipa::openapi::OpenApi) {
    let (routes, mut doc) = router().split_for_parts();
    let table = middleware::RouteTable::new(&doc, Default::default());
    security::document(&mut doc, &table);
    (routes, doc)
}

/// The OpenAPI 3.1 document (what `/openapi.json` serves and `aorta-ssm openapi` prints).
pub fn openapi() -> utoipa::openapi::OpenApi {
    secured().1
}

/// The complete application: routes, docs, metrics, timeout, limits and the 404 fallback.
pub fn app(state: AppState) -> Router {
    let (routes, doc) = secured();
    let allow = AllowList::parse(state.config.webhook_allow.as_slice()).unwrap_or_default();
    let table = Arc::new(middleware::RouteTable::new(&doc, allow));
    // Uploads enforce their own limit while streaming (413); this bounds every other body and
    // leaves room for multipart framing around an upload of the maximum size.
    let body_limit = usize::try_from(state.config.max_upload_bytes)
        .unwrap_or(usize::MAX)
        .saturating_add(64 * 1024);
    routes
        .route_layer(axum::middleware::from_fn_with_state(
            (state.clone(), table),
            middleware::guard,
        ))
        .route_layer(axum::middleware::from_fn_with_state(
            state.clone(),
            middleware::track,
        ))
        .merge(SwaggerUi::new("/docs").url("/openapi.json", doc))
        .fallback(|uri: axum::http::Uri| async move { ApiError::NoRoute(uri.path().to_string()) })
        .layer(DefaultBodyLimit::max(body_limit))
        .with_state(state)
}
