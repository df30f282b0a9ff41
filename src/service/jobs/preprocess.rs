//! The `preprocess` job: load a stored mesh, run the SPEC 1.2 chain off the async runtime with
//! progress and cancellation, store the surface and its stage meshes, then commit the row.
//! Idempotent: the surface id is fixed in the payload, so a re-run overwrites the same blobs.

use bytes::Bytes;
use serde::{Deserialize, Serialize};

use super::{Job, JobContext, JobError, StoredMesh, load_stored_mesh};
use crate::mesh::io::{self, Encoding, Format};
use crate::preprocess::{self, PreprocessError, PreprocessOptions};
use crate::service::mesh_files;
use crate::service::store::{self, surfaces};

/// Payload of a `preprocess` job.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PreprocessPayload {
    pub mesh_id: String,
    /// Chosen at enqueue time, so every attempt writes the same surface.
    pub surface_id: String,
    pub options: PreprocessOptions,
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
        let limits = st.config.read_limits();
        let options = payload.options.clone();
        let job_ctx = ctx.clone();
        let result = super::blocking(&ctx, "preprocessing", move || {
            let raw = mesh_files::load_stored(&bytes, format, units, &limits)
                .map_err(|e| JobError::invalid(e.code(), e.to_string()))?;
            preprocess::preprocess(&raw, None, &options, &mut |stage, fraction| {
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
        };
        // The commit point: the surface becomes visible only now, with every blob in place.
        surfaces::upsert(&st.db, &record).await?;
        Ok(serde_json::json!({ "surface_id": id }))
    }
}
