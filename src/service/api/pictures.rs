//! Pictures for reports without a browser, rendered on the CPU (`render`): a model's mode at
//! -sd, 0 and +sd from fixed views, and its quality charts, each as PNG or SVG.

use axum::body::Body;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use utoipa::IntoParams;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::{ApiError, Problem, blocking};
use super::models::{MeasurePointDto, ModelDto, load_model};
use super::tenant::Tenant;
use crate::render::{self, PictureFormat, chart};
use crate::service::app::AppState;
use crate::service::store;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(mode_picture))
        .routes(routes!(model_chart))
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ModePictureParams {
    /// Standard deviations either side of the mean (default 3, within 0..=10).
    #[param(minimum = 0.0, maximum = 10.0)]
    pub sd: Option<f64>,
    /// `png` (default) or `svg`.
    #[param(value_type = Option<crate::service::api::validate::PictureFormatParam>)]
    pub format: Option<String>,
    /// Pixels, 160..=4096 (default 960).
    #[param(minimum = 160, maximum = 4096)]
    pub width: Option<u32>,
    /// Pixels, 160..=4096 (default 720).
    #[param(minimum = 160, maximum = 4096)]
    pub height: Option<u32>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ChartParams {
    /// `svg` (default) or `png`.
    #[param(value_type = Option<crate::service::api::validate::PictureFormatParam>)]
    pub format: Option<String>,
    /// Pixels, 160..=4096 (default 640).
    #[param(minimum = 160, maximum = 4096)]
    pub width: Option<u32>,
    /// Pixels, 160..=4096 (default 400).
    #[param(minimum = 160, maximum = 4096)]
    pub height: Option<u32>,
}

fn picture_format(f: Option<&str>, default: PictureFormat) -> Result<PictureFormat, ApiError> {
    match f {
        None => Ok(default),
        Some("png") => Ok(PictureFormat::Png),
        Some("svg") => Ok(PictureFormat::Svg),
        Some(f) => Err(ApiError::bad_request(
            "bad_format",
            format!("format must be png or svg, not `{f}`"),
        )),
    }
}

fn size(
    width: Option<u32>,
    height: Option<u32>,
    default: (u32, u32),
) -> Result<(u32, u32), ApiError> {
    let (w, h) = (width.unwrap_or(default.0), height.unwrap_or(default.1));
    for (name, v) in [("width", w), ("height", h)] {
        if !(160..=4096).contains(&v) {
            return Err(ApiError::bad_request(
                "bad_size",
                format!("{name} must be 160 to 4096 pixels, not {v}"),
            ));
        }
    }
    Ok((w, h))
}

fn picture_response(name: &str, bytes: Vec<u8>, format: PictureFormat) -> Response {
    let disposition = HeaderValue::from_str(&format!(
        "inline; filename=\"{name}.{}\"",
        format.extension()
    ))
    .unwrap_or_else(|_| HeaderValue::from_static("inline"));
    (
        [
            (
                header::CONTENT_TYPE,
                HeaderValue::from_static(format.content_type()),
            ),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        Body::from(bytes),
    )
        .into_response()
}

/// Mode k (from 0) at -sd, the mean and +sd, from the front and the side (the tube's principal
/// axes), coloured by the displacement magnitude in mm, with a colour bar.
#[utoipa::path(get, path = "/v1/models/{id}/modes/{k}/picture", tag = "models",
    params(("id" = String, Path, description = "Model id"),
        ("k" = usize, Path, description = "Mode index, from 0"), ModePictureParams),
    responses(
        (status = 200, description = "The picture",
            content((Vec<u8> = "image/png"), (String = "image/svg+xml"))),
        (status = 400, description = "Unknown format, bad sd or size, or a mode index that is no number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such model, or no mode `k` in it (`k` at or past its number of modes)", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The model is not ready", body = Problem, content_type = "application/problem+json")))]
async fn mode_picture(
    State(st): State<AppState>,
    tenant: Tenant,
    path: Result<Path<(String, String)>, PathRejection>,
    query: Result<Query<ModePictureParams>, QueryRejection>,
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
    let format = picture_format(q.format.as_deref(), PictureFormat::Png)?;
    let (w, h) = size(q.width, q.height, (960, 720))?;
    let sd = q.sd.unwrap_or(3.0);
    if !(sd.is_finite() && (0.0..=10.0).contains(&sd)) {
        return Err(ApiError::bad_request(
            "bad_sd",
            format!("sd must be within 0..=10, not {sd}"),
        ));
    }
    let (_, model) = load_model(&st, &tenant, &id).await?;
    super::models::no_such_mode(&id, k, model.n_modes())?;
    let picture_id = id.clone();
    let bytes = blocking(&st.cpu_slots, "drawing the mode picture", move || {
        render::surface::mode_picture(&model, k, sd, w, h)
            .and_then(|scene| render::encode(&scene, format))
            .map_err(|e| ApiError::Internal(format!("mode picture of {picture_id}: {e}")))
    })
    .await?;
    Ok(picture_response(&format!("{id}-mode{k}"), bytes, format))
}

/// A chart of the model: `variance` (explained variance per mode and cumulative), `dl` (the
/// description length at every iteration), or `generalization`, `specificity`,
/// `compactness` by number of modes, initial against optimized correspondence with standard
/// errors.
#[utoipa::path(get, path = "/v1/models/{id}/charts/{chart}", tag = "models",
    params(("id" = String, Path, description = "Model id"),
        ("chart" = crate::service::api::validate::ChartParam, Path, description = "`variance`, `dl`, `generalization`, `specificity` or `compactness`"),
        ChartParams),
    responses(
        (status = 200, description = "The chart",
            content((String = "image/svg+xml"), (Vec<u8> = "image/png"))),
        (status = 400, description = "Unknown chart, format or size", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such model", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The model is not ready, or has no data for this chart", body = Problem, content_type = "application/problem+json")))]
async fn model_chart(
    State(st): State<AppState>,
    tenant: Tenant,
    path: Result<Path<(String, String)>, PathRejection>,
    query: Result<Query<ChartParams>, QueryRejection>,
) -> Result<Response, ApiError> {
    let Path((id, which)) = path?;
    let id = uuid::Uuid::parse_str(&id)
        .map(|u| u.to_string())
        .map_err(|_| ApiError::not_found("model", id))?;
    let Query(q) = query?;
    let format = picture_format(q.format.as_deref(), PictureFormat::Svg)?;
    let (w, h) = size(q.width, q.height, (640, 400))?;
    if !matches!(
        which.as_str(),
        "variance" | "dl" | "generalization" | "specificity" | "compactness"
    ) {
        return Err(ApiError::bad_request(
            "bad_chart",
            format!(
                "chart must be variance, dl, generalization, specificity or compactness, not `{which}`"
            ),
        ));
    }
    let record = store::models::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::not_found("model", &id))?;
    let m = ModelDto::try_from(record)?;
    let not_ready = || ApiError::Conflict {
        code: "model_not_ready",
        detail: format!("model {id} is {}; wait for its job to succeed", m.status),
    };
    let points = |p: &[MeasurePointDto]| -> Vec<chart::MeasurePoint> {
        p.iter().map(|p| (p.modes, p.value, p.std_error)).collect()
    };
    let spec = match which.as_str() {
        "variance" => chart::variance(m.explained_variance.as_deref().ok_or_else(not_ready)?),
        "dl" => {
            chart::description_length(&m.description_length.as_ref().ok_or_else(not_ready)?.history)
        }
        measure => {
            let e = m.evaluation.as_ref().ok_or_else(not_ready)?;
            let (title, unit, init, opt) = match measure {
                "generalization" => (
                    "Generalization",
                    "error (mm)",
                    &e.initial.generalization,
                    &e.optimized.generalization,
                ),
                "specificity" => (
                    "Specificity",
                    "error (mm)",
                    &e.initial.specificity,
                    &e.optimized.specificity,
                ),
                _ => (
                    "Compactness",
                    "cumulative variance (mm^2)",
                    &e.initial.compactness,
                    &e.optimized.compactness,
                ),
            };
            chart::measure(title, unit, &points(init), &points(opt))
        }
    };
    let chart_id = id.clone();
    let bytes = blocking(&st.cpu_slots, "drawing the chart", move || {
        chart::draw(&spec, w, h)
            .and_then(|scene| render::encode(&scene, format))
            .map_err(|e| match e {
                render::RenderError::Empty(detail) => ApiError::Conflict {
                    code: "no_chart_data",
                    detail,
                },
                e => ApiError::Internal(format!("chart of {chart_id}: {e}")),
            })
    })
    .await?;
    Ok(picture_response(&format!("{id}-{which}"), bytes, format))
}
