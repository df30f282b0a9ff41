//! The `train` job: load a model's meshes, run `ssm::train` off the async runtime with progress
//! and cancellation, store the `ShapeModel` blob, then commit the row as `ready`. A failure that
//! will not be retried marks the model `failed` with its reason. Idempotent: the model id is fixed
//! in the payload, so a re-run overwrites the same blob and row.

use bytes::Bytes;
use serde::{Deserialize, Serialize};

use super::{Job, JobContext, JobError, StoredMesh, load_stored_mesh};
use crate::service::mesh_files;
use crate::service::store::models;
use crate::ssm::train::{self, TrainError, TrainOptions};

/// Payload of a `train` job.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrainPayload {
    /// The model row, created at enqueue time.
    pub model_id: String,
    pub mesh_ids: Vec<String>,
    /// Every option with its default filled in; `options.reference` indexes `mesh_ids`.
    pub options: TrainOptions,
}

pub struct TrainJob;

impl Job for TrainJob {
    const KIND: &'static str = "train";
    type Payload = TrainPayload;

    async fn run(
        &self,
        ctx: JobContext,
        payload: TrainPayload,
    ) -> Result<serde_json::Value, JobError> {
        let out = run(&ctx, &payload).await;
        if let Err(e) = &out {
            // A transient error is retried, so the model stays `training` until the last attempt.
            let last = ctx.attempt >= i64::from(ctx.state.config.job_max_attempts);
            let final_failure = match e {
                JobError::Invalid { .. } => true,
                // Released at shutdown: the job runs again on another worker.
                JobError::Cancelled => !ctx.is_released(),
                JobError::Transient { .. } => last,
            };
            if final_failure {
                let reason = match e {
                    JobError::Cancelled => "training was cancelled".to_string(),
                    other => other.to_string(),
                };
                models::set_failed(&ctx.state.db, &ctx.tenant_id, &payload.model_id, &reason)
                    .await?;
            }
        }
        out
    }
}

async fn run(ctx: &JobContext, payload: &TrainPayload) -> Result<serde_json::Value, JobError> {
    let st = ctx.state.clone();
    ctx.progress(0.0, "load");
    let model = models::get(&st.db, &ctx.tenant_id, &payload.model_id)
        .await?
        .ok_or_else(|| {
            JobError::invalid(
                "model_not_found",
                format!("model {} does not exist (deleted?)", payload.model_id),
            )
        })?;
    let limits = st.config.read_limits();
    let mut stored = Vec::with_capacity(payload.mesh_ids.len());
    let mut inputs = Vec::with_capacity(payload.mesh_ids.len());
    for id in &payload.mesh_ids {
        ctx.checkpoint()?;
        let StoredMesh {
            record: mesh,
            bytes,
            format,
            units,
        } = load_stored_mesh(ctx, id).await?;
        inputs.push(serde_json::json!({ "mesh_id": mesh.id, "sha256": mesh.sha256 }));
        stored.push((bytes, format, units));
    }
    let options = payload.options.clone();
    let job_ctx = ctx.clone();
    let trained = super::blocking(ctx, "training", move || {
        let meshes = stored
            .iter()
            .map(|(bytes, format, units)| mesh_files::load_stored(bytes, *format, *units, &limits))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| JobError::invalid(e.code(), e.to_string()))?;
        train::train(&meshes, &options, &|stage, fraction| {
            job_ctx.progress(0.02 + 0.93 * fraction, stage);
            !job_ctx.is_cancelled()
        })
        .map_err(|e| match e {
            TrainError::Cancelled => JobError::Cancelled,
            // Every other training error is about these inputs or options: retrying cannot help.
            other => JobError::invalid(&format!("train.{}", other.code()), other.to_string()),
        })
    })
    .await?;
    ctx.checkpoint()?;
    ctx.progress(0.96, "store");

    let id = payload.model_id.clone();
    let blob = serde_json::to_vec(&trained.model)
        .map_err(|e| JobError::transient("internal", format!("serialising the model: {e}")))?;
    st.blobs
        .put(&models::model_key(&id), Bytes::from(blob))
        .await?;
    let r = &trained.report;
    let shapes: Vec<serde_json::Value> = payload
        .mesh_ids
        .iter()
        .zip(&r.shapes)
        .map(|(mesh_id, s)| {
            serde_json::json!({
                "mesh_id": mesh_id, "fit_rms_mm": s.fit_rms_mm, "fit_max_mm": s.fit_max_mm
            })
        })
        .collect();
    let summary = models::ModelSummary {
        n_shapes: r.n_shapes,
        grid: trained.model.grid,
        eigenvalues: trained.model.eigenvalues.clone(),
        explained_variance: trained.model.explained_variance(),
        description_length: r.description_length.clone(),
        evaluation: serde_json::to_value(&r.evaluation).unwrap_or_default(),
        min_jacobian: r.min_jacobian.clone(),
        timings: r.timings.clone(),
        provenance: serde_json::json!({
            "inputs": inputs,
            "reference_mesh_id": payload.mesh_ids.get(payload.options.reference),
            "options": model.request.get("options").cloned().unwrap_or_default(),
            "lambda_cut": r.lambda_cut,
            "seeds": { "specificity": r.evaluation.seed },
            "software": { "name": env!("CARGO_PKG_NAME"), "version": env!("CARGO_PKG_VERSION") },
        }),
        shapes: serde_json::Value::Array(shapes),
    };
    let summary = serde_json::to_value(&summary)
        .map_err(|e| JobError::transient("internal", format!("serialising the summary: {e}")))?;
    // The commit point: the model turns `ready` only now, with its blob in place.
    if !models::set_ready(&st.db, &ctx.tenant_id, &id, &summary).await? {
        // Deleted meanwhile: the blob written above belongs to no row, so it goes too.
        st.blobs.delete(&models::model_key(&id)).await?;
        return Err(JobError::invalid(
            "model_not_found",
            format!("model {id} was deleted while it trained"),
        ));
    }
    Ok(serde_json::json!({ "model_id": id }))
}
