//! The `report` job: recompute a stored mesh's report from its blob and store it (after a
//! reader or report fix, for example). Idempotent: it overwrites the report with the same value.

use serde::{Deserialize, Serialize};

use super::{Job, JobContext, JobError, StoredMesh, load_stored_mesh};
use crate::service::mesh_files;
use crate::service::store;

/// Payload of a `report` job.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ReportPayload {
    pub mesh_id: String,
}

pub struct ReportJob;

impl Job for ReportJob {
    const KIND: &'static str = "report";
    type Payload = ReportPayload;

    async fn run(
        &self,
        ctx: JobContext,
        payload: ReportPayload,
    ) -> Result<serde_json::Value, JobError> {
        let st = &ctx.state;
        ctx.progress(0.0, "load");
        let StoredMesh {
            record: mesh,
            bytes,
            format,
            units,
        } = load_stored_mesh(&ctx, &payload.mesh_id).await?;
        let limits = st.config.read_limits();
        ctx.checkpoint()?;
        ctx.progress(0.2, "measure");
        let report = super::blocking(&ctx, "measuring the mesh", move || {
            mesh_files::load_stored(&bytes, format, units, &limits)
                .map(|m| crate::mesh::report::measure(&m))
                .map_err(|e| JobError::invalid(e.code(), e.to_string()))
        })
        .await?;
        ctx.checkpoint()?;
        ctx.progress(0.9, "store");
        if !store::meshes::update_report(&st.db, &ctx.tenant_id, &mesh.id, &report).await? {
            return Err(JobError::invalid(
                "mesh_not_found",
                format!("mesh {} was deleted while its report was computed", mesh.id),
            ));
        }
        Ok(serde_json::json!({ "mesh_id": mesh.id }))
    }
}
