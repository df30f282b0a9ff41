//! The `preprocess` job: load a stored mesh, run the SPEC 1.2 chain off the async runtime with
//! progress and cancellation, store the surface and its stage meshes, then commit the row.
//! Idempotent: the surface id is fixed in the payload, so a re-run overwrites the same blobs.

use bytes::Bytes;
use serde::{Deserialize, Serialize};

use super::{Job, JobContext, JobError, StoredMesh, load_stored_mesh};
use crate::mesh::io::{self, Encoding, Format};
use crate::preprocess::{self, PreprocessError, PreprocessOptions, Reference};
use crate::service::mesh_files;
use crate::service::store::{self, surfaces};

/// Payload of a `preprocess` job.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PreprocessPayload {
    pub mesh_id: String,
    /// Chosen at enqueue time, so every attempt writes the same surface.
    pub surface_id: String,
    pub options: PreprocessOptions,
    /// Its part in a training fanned out over the pool (absent for
    /// `POST /v1/meshes/{id}/preprocess`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<TrainingRole>,
}

/// What a preprocess job does for a training (SPEC 1.3: the reference first, every other mesh
/// aligned to it).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "role", rename_all = "snake_case")]
pub enum TrainingRole {
    /// The training's reference: aligned to nothing; its aligned mesh, end anchors and seed
    /// point are stored for the others (`surfaces::reference_key`).
    Reference { reuse_key: String },
    /// Aligned to the reference that surface `reference_surface_id` stored.
    Aligned {
        reference_surface_id: String,
        reuse_key: String,
    },
}

impl TrainingRole {
    pub fn reuse_key(&self) -> &str {
        match self {
            TrainingRole::Reference { reuse_key } | TrainingRole::Aligned { reuse_key, .. } => {
                reuse_key
            }
        }
    }
}

pub struct PreprocessJob;

impl Job for PreprocessJob {
    const KIND: &'static str = "preprocess";
    type Payload = PreprocessPayload;

    async fn run(
        &self,
        ctx: JobContext,
        payload: PreprocessPayload,
    ) -> Result<serde_json::Value, JobError> {
        let st = ctx.state.clone();
        ctx.progress(0.0, "load");
        let StoredMesh {
            record: mesh,
            bytes,
            format,
            units,
        } = load_stored_mesh(&ctx, &payload.mesh_id).await?;
        let reference = match &payload.training {
            Some(TrainingRole::Aligned {
                reference_surface_id,
                ..
            }) => Some(load_reference(&ctx, reference_surface_id).await?),
            _ => None,
        };
        let limits = st.config.read_limits();
        let mut options = payload.options.clone();
        if matches!(payload.training, Some(TrainingRole::Reference { .. })) {
            // The aligned mesh is the reference geometry, so the reference run must keep it.
            options.keep_meshes = true;
        }
        let job_ctx = ctx.clone();
        let result = super::blocking(&ctx, "preprocessing", move || {
            let raw = mesh_files::load_stored(&bytes, format, units, &limits)
                .map_err(|e| JobError::invalid(e.code(), e.to_string()))?;
            let reference = reference.as_ref();
            preprocess::preprocess(&raw, reference, &options, &mut |stage, fraction| {
                job_ctx.progress(0.05 + 0.85 * fraction, stage.name());
                !job_ctx.is_cancelled()
            })
            .map_err(|e| match e {
                PreprocessError::Cancelled => JobError::Cancelled,
                // Every other stage error is about this input: retrying cannot help.
                other => {
                    JobError::invalid(&format!("preprocess.{}", other.code()), other.to_string())
                }
            })
        })
        .await?;
        ctx.checkpoint()?;
        ctx.progress(0.92, "store");

        let id = payload.surface_id.clone();
        let surface_json = serde_json::to_vec(&result.surface).map_err(|e| {
            JobError::transient("internal", format!("serialising the surface: {e}"))
        })?;
        st.blobs
            .put(&surfaces::surface_key(&id), Bytes::from(surface_json))
            .await?;
        if matches!(payload.training, Some(TrainingRole::Reference { .. })) {
            let reference = Reference::of(&result).ok_or_else(|| {
                JobError::invalid("internal", "the reference run kept no aligned mesh")
            })?;
            st.blobs
                .put(
                    &surfaces::reference_key(&id),
                    Bytes::from(reference.to_json()),
                )
                .await?;
        }
        let mut stage_meshes = Vec::new();
        for (stage, m) in &result.meshes {
            let ply = io::write(m, Format::Ply, Encoding::Binary);
            st.blobs
                .put(&surfaces::stage_key(&id, stage.name()), Bytes::from(ply))
                .await?;
            stage_meshes.push(stage.name().to_string());
        }
        let r = &result.report;
        let summary = surfaces::SurfaceSummary {
            stages: result.stages.clone(),
            fit_rms_mm: r.surface_to_mesh.rms,
            fit_max_mm: r.surface_to_mesh.max,
            stretch: r.param.stretch.stretch,
            flipped_triangles: r.param.flipped_triangles,
            generatrix: surfaces::GeneratrixSummary {
                seed_vertex: r.param.seed_vertex,
                seed_point: r.seed_point,
                vertices: r.param.generatrix_vertices,
                length_mm: r.param.generatrix_length_mm,
            },
            control_points: result.surface.size(),
            degree: result.surface.degree(),
            grid: payload.options.grid,
            stage_meshes,
            options: serde_json::to_value(&payload.options).unwrap_or_default(),
            report: serde_json::to_value(r).unwrap_or_default(),
        };
        let record = surfaces::SurfaceRecord {
            id: id.clone(),
            tenant_id: ctx.tenant_id.clone(),
            mesh_id: mesh.id.clone(),
            job_id: ctx.job_id.clone(),
            summary: serde_json::to_value(&summary).map_err(|e| {
                JobError::transient("internal", format!("serialising the summary: {e}"))
            })?,
            created_at: store::now_ms(),
            reuse_key: payload.training.as_ref().map(|t| t.reuse_key().to_string()),
        };
        // The commit point: the surface becomes visible only now, with every blob in place.
        surfaces::upsert(&st.db, &record).await?;
        Ok(serde_json::json!({ "surface_id": id }))
    }
}

/// The reference that training's reference surface `surface_id` stored. Missing means its
/// preprocessing did not succeed (this job ran because it ended): this mesh cannot be aligned.
async fn load_reference(ctx: &JobContext, surface_id: &str) -> Result<Reference, JobError> {
    let bytes = ctx
        .state
        .blobs
        .get(&surfaces::reference_key(surface_id))
        .await?
        .ok_or_else(|| {
            JobError::invalid(
                "reference_unavailable",
                "the training's reference mesh was not preprocessed, so this mesh cannot be \
                 aligned to it",
            )
        })?;
    Reference::from_json(&bytes).map_err(|e| JobError::invalid("reference_unavailable", e))
}
