//! Portable model files: `GET /v1/models/{id}/export?format=native|statismo|statismo-json` and
//! `POST /v1/models/import` (a native file or a statismo `.h5`; the model is ready at once). The native file
//! carries the model's summary, request and name in its metadata, so an export, import and
//! export again gives the same arrays bit for bit and the same model fields.

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use utoipa::IntoParams;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::{ApiError, Problem, blocking};
use super::meshes::parse_id;
use super::models::{ModelDto, load_model};
use super::tenant::Tenant;
use crate::export::native::{export_native, import_native};
use crate::export::statismo::{StatismoInfo, export_statismo_json};
use crate::export::statismo_h5::{
    StatismoImportError, export_statismo_h5, import_statismo_h5, is_hdf5,
};
use crate::service::app::AppState;
use crate::service::store::models::{self, ModelRecord, ModelStatus, ModelSummary};
use crate::service::store::{self, to_datetime};
use crate::ssm::model::ShapeModel;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(export_model))
        .routes(routes!(import_model))
}

/// `metadata.kind` of a native file written by this service.
const METADATA_KIND: &str = "aorta-ssm model";

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ExportParams {
    /// `native` (default: the binary file of the README, loadable with numpy), `statismo` (a
    /// statismo 0.9 HDF5 file, as Statismo and Scalismo read it) or `statismo-json` (the same
    /// layout as hdf5-json).
    #[param(value_type = Option<crate::service::api::validate::ExportFormat>)]
    pub format: Option<String>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ImportParams {
    /// Name of the imported model; default the name stored in the file, else `imported`.
    #[param(min_length = 1, max_length = 200, pattern = "\\S")]
    pub name: Option<String>,
}

/// Download a ready model as one portable file.
#[utoipa::path(get, path = "/v1/models/{id}/export", tag = "models",
    params(("id" = String, Path, description = "Model id"), ExportParams),
    responses(
        (status = 200, description = "The native file, the statismo HDF5 file (`application/x-hdf5`), or the statismo layout as hdf5-json",
            content((Vec<u8> = "application/octet-stream"), (Vec<u8> = "application/x-hdf5"), ("application/json"))),
        (status = 400, description = "Unknown format", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such model", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The model is not ready", body = Problem, content_type = "application/problem+json")))]
async fn export_model(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
    query: Result<Query<ExportParams>, QueryRejection>,
) -> Result<Response, ApiError> {
    let id = parse_id("model", id)?;
    let Query(q) = query?;
    #[derive(PartialEq)]
    enum Out {
        Native,
        Statismo,
        StatismoJson,
    }
    let format = match q.format.as_deref() {
        None | Some("native") => Out::Native,
        Some("statismo") => Out::Statismo,
        Some("statismo-json") => Out::StatismoJson,
        Some(f) => {
            return Err(ApiError::bad_request(
                "bad_format",
                format!("format must be native, statismo or statismo-json, not `{f}`"),
            ));
        }
    };
    let (record, model) = load_model(&st, &tenant, &id).await?;
    let (body, content_type, ext) = if format != Out::Native {
        let method = record
            .request
            .pointer("/options/correspondence/method")
            .and_then(|v| v.as_str())
            .unwrap_or("unknown")
            .to_string();
        let info = StatismoInfo {
            build_time: to_datetime(record.updated_at).to_rfc3339(),
            builder_name: format!(
                "{} {} (correspondence: {method})",
                env!("CARGO_PKG_NAME"),
                env!("CARGO_PKG_VERSION")
            ),
        };
        let h5 = format == Out::Statismo;
        let export_id = id.clone();
        let doc = blocking(&st.cpu_slots, "exporting the model", move || {
            if h5 {
                export_statismo_h5(&model, &info).map_err(|e| e.to_string())
            } else {
                export_statismo_json(&model, &info)
                    .map_err(|e| e.to_string())
                    .and_then(|d| serde_json::to_vec(&d).map_err(|e| e.to_string()))
            }
            .map_err(|e| ApiError::Internal(format!("statismo export of {export_id}: {e}")))
        })
        .await?;
        if h5 {
            (doc, "application/x-hdf5", "h5")
        } else {
            (doc, "application/json", "statismo.json")
        }
    } else {
        let metadata = serde_json::json!({
            "kind": METADATA_KIND,
            "software": { "name": env!("CARGO_PKG_NAME"), "version": env!("CARGO_PKG_VERSION") },
            "model": {
                "id": record.id,
                "name": record.name,
                "created_at": to_datetime(record.created_at),
            },
            "request": record.request,
            "summary": record.summary,
        });
        let bytes = blocking(&st.cpu_slots, "exporting the model", move || {
            Ok(export_native(&model, &metadata))
        })
        .await?;
        (bytes, "application/octet-stream", "aortassm")
    };
    let disposition = HeaderValue::from_str(&format!("attachment; filename=\"{id}.{ext}\""))
        .unwrap_or_else(|_| HeaderValue::from_static("attachment"));
    Ok((
        [
            (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        body,
    )
        .into_response())
}

/// Import a native model file or a statismo 0.9 `.h5` on a landmark grid (as
/// `GET /v1/models/{id}/export` writes them; told apart by their bytes). The body is the file
/// itself; the model is stored with a new id and is `ready` at once.
#[utoipa::path(post, path = "/v1/models/import", tag = "models", params(ImportParams),
    request_body(description = "A native model file, or a statismo 0.9 HDF5 file", content((Vec<u8> = "application/octet-stream"), (Vec<u8> = "application/x-hdf5"))),
    responses(
        (status = 201, description = "Imported", body = ModelDto,
            headers(("Location" = String, description = "/v1/models/{id}"))),
        (status = 400, description = "Not a native model file, or a damaged one", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Larger than the upload limit", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "The arrays are not a usable model (non-finite, negative variance)", body = Problem, content_type = "application/problem+json")))]
async fn import_model(
    State(st): State<AppState>,
    tenant: Tenant,
    query: Result<Query<ImportParams>, QueryRejection>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = query?;
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::PayloadTooLarge {
                limit: st.config.max_upload_bytes,
            }
        } else {
            ApiError::bad_request("bad_body", e.body_text())
        }
    })?;
    if let Some(name) = &q.name {
        super::validate::name(name)?;
    }
    let (model, metadata, blob) = blocking(&st.cpu_slots, "importing the model", move || {
        let (model, metadata) = if is_hdf5(&body) {
            let model = import_statismo_h5(&body).map_err(|e| match e {
                StatismoImportError::NotAGrid { .. } | StatismoImportError::Unusable(_) => {
                    ApiError::unprocessable("bad_model", e.to_string())
                }
                _ => ApiError::bad_request("bad_model_file", e.to_string()),
            })?;
            (model, serde_json::json!({"kind": "statismo"}))
        } else {
            import_native(&body)
                .map_err(|e| ApiError::bad_request("bad_model_file", e.to_string()))?
        };
        check_usable(&model)?;
        let blob = serde_json::to_vec(&model)
            .map_err(|e| ApiError::Internal(format!("serialising the model: {e}")))?;
        Ok((model, metadata, blob))
    })
    .await?;

    let ours = metadata.get("kind").and_then(|k| k.as_str()) == Some(METADATA_KIND);
    let summary = ours
        .then(|| metadata.get("summary").cloned())
        .flatten()
        .and_then(|s| serde_json::from_value::<ModelSummary>(s).ok())
        // A summary that does not describe these arrays is not reused.
        .filter(|s| {
            s.grid == model.grid
                && s.eigenvalues.len() == model.eigenvalues.len()
                && s.eigenvalues
                    .iter()
                    .zip(&model.eigenvalues)
                    .all(|(a, b)| (a - b).abs() <= 1e-12 * b.abs().max(1e-300))
        })
        .unwrap_or_else(|| bare_summary(&model, &metadata));
    let name = q
        .name
        .or_else(|| {
            ours.then(|| metadata.pointer("/model/name").and_then(|n| n.as_str()))
                .flatten()
                .map(str::to_string)
        })
        .unwrap_or_else(|| "imported".to_string());
    let request = match metadata.get("request") {
        Some(r) if ours && r.is_object() => r.clone(),
        _ => serde_json::json!({ "mesh_ids": [] }),
    };
    let id = uuid::Uuid::new_v4().to_string();
    let now = store::now_ms();
    let record = ModelRecord {
        id: id.clone(),
        tenant_id: tenant.id().to_string(),
        name,
        status: ModelStatus::Ready,
        job_id: String::new(),
        request,
        summary: None,
        error: None,
        created_at: now,
        updated_at: now,
    };
    let summary = serde_json::to_value(&summary)
        .map_err(|e| ApiError::Internal(format!("serialising the summary: {e}")))?;
    // Blob first, then the row that makes it visible.
    st.blobs
        .put(&models::model_key(&id), Bytes::from(blob))
        .await?;
    models::insert_ready(&st.db, &record, &summary).await?;
    let stored = models::get(&st.db, tenant.id(), &id)
        .await?
        .ok_or_else(|| ApiError::Internal(format!("imported model {id} vanished")))?;
    st.models
        .insert(tenant.id(), &id, std::sync::Arc::new(model));
    let location = HeaderValue::from_str(&format!("/v1/models/{id}"))
        .unwrap_or_else(|_| HeaderValue::from_static("/v1/models"));
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, location)],
        Json(ModelDto::try_from(stored)?),
    )
        .into_response())
}

/// Refuses arrays that parse but cannot be used: non-finite numbers, negative variances,
/// modes or scores of the wrong length, a grid too small for a mesh.
fn check_usable(m: &ShapeModel) -> Result<(), ApiError> {
    let bad = |d: String| ApiError::unprocessable("bad_model", d);
    let np = m.n_landmarks();
    if np == 0 || m.faces.is_empty() || m.grid[0] < 2 || m.grid[1] < 2 {
        return Err(bad("the model has no landmarks or faces".into()));
    }
    if m.eigenvalues.len() != m.n_modes() {
        return Err(bad(format!(
            "{} eigenvalues for {} modes",
            m.eigenvalues.len(),
            m.n_modes()
        )));
    }
    if let Some(k) = m
        .eigenvalues
        .iter()
        .position(|l| !(l.is_finite() && *l >= 0.0))
    {
        return Err(bad(format!(
            "eigenvalue {k} is {}, not a finite variance >= 0",
            m.eigenvalues[k]
        )));
    }
    let finite = |pts: &[[f64; 3]]| pts.iter().flatten().all(|x| x.is_finite());
    if !finite(&m.mean) || !m.modes.iter().all(|p| finite(p)) {
        return Err(bad("the mean or a mode has a non-finite coordinate".into()));
    }
    if !m.weights.iter().all(|w| w.is_finite())
        || m.scores
            .iter()
            .any(|s| s.len() != m.n_modes() || s.iter().any(|x| !x.is_finite()))
    {
        return Err(bad(
            "weights or scores are not finite or have the wrong length".into(),
        ));
    }
    Ok(())
}

/// The summary of a model imported without one of ours: what the arrays say, nothing invented
/// (no DL record, no evaluation, no timings).
fn bare_summary(m: &ShapeModel, metadata: &serde_json::Value) -> ModelSummary {
    let empty = serde_json::json!({"generalization": [], "specificity": [], "compactness": []});
    ModelSummary {
        n_shapes: m.scores.len(),
        grid: m.grid,
        eigenvalues: m.eigenvalues.clone(),
        explained_variance: m.explained_variance(),
        description_length: crate::ssm::train::DlRecord {
            initial: 0.0,
            final_: 0.0,
            iterations: 0,
            history: Vec::new(),
            convergence: None,
        },
        evaluation: serde_json::json!({
            "initial": empty, "optimized": empty, "seed": 0, "specificity_samples": 0
        }),
        min_jacobian: Vec::new(),
        timings: Vec::new(),
        provenance: serde_json::json!({ "imported": true, "metadata": metadata }),
        shapes: serde_json::Value::Array(Vec::new()),
    }
}
