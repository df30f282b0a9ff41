//! The `fit` job: load a ready model (through the model cache) and a stored scan, run
//! `ssm::fit` off the async runtime, store the fitted landmark-grid mesh, then commit the row.
//! Idempotent: the fit id is fixed in the payload, so a re-run overwrites the same blob and row.

use bytes::Bytes;
use serde::{Deserialize, Serialize};

use super::{Job, JobContext, JobError, StoredMesh, load_stored_mesh};
use crate::mesh::io::{self, Encoding, Format};
use crate::service::mesh_files;
use crate::service::model_cache::{self, ModelLoad};
use crate::service::store::{self, fits};
use crate::ssm::fit::{self, FitError, FitOptions};

/// Payload of a `fit` job.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FitPayload {
    /// Chosen at enqueue time, so every attempt writes the same fit.
    pub fit_id: String,
    pub model_id: String,
    /// The scan, a stored mesh.
    pub mesh_id: String,
    /// Every option, defaults filled in.
    pub options: FitOptions,
}

pub struct FitJob;

impl Job for FitJob {
    const KIND: &'static str = "fit";
    type Payload = FitPayload;

    async fn run(
        &self,
        ctx: JobContext,
        payload: FitPayload,
    ) -> Result<serde_json::Value, JobError> {
        let st = ctx.state.clone();
        ctx.progress(0.0, "load");
        let model = match model_cache::load_ready(&st, &ctx.tenant_id, &payload.model_id).await {
            Ok(ModelLoad::Ready(_, model)) => model,
            Ok(ModelLoad::Missing) => {
                return Err(JobError::invalid(
                    "model_not_found",
                    format!("model {} does not exist (deleted?)", payload.model_id),
                ));
            }
            Ok(ModelLoad::NotReady(r)) => {
                return Err(JobError::invalid(
                    "model_not_ready",
                    format!("model {} is {}", payload.model_id, r.status.as_str()),
                ));
            }
            // A ready row whose blob is gone or unreadable will not heal by retrying.
            Err(store::StoreError::Corrupt(m)) => {
                return Err(JobError::invalid("model_corrupt", m));
            }
            Err(e) => return Err(e.into()),
        };
        let StoredMesh {
            record: mesh,
            bytes,
            format,
            units,
        } = load_stored_mesh(&ctx, &payload.mesh_id).await?;
        let limits = st.config.read_limits();
        let options = payload.options.clone();
        let job_model = model.clone();
        ctx.checkpoint()?;
        ctx.progress(0.1, "fit");
        let (fitted, mesh_bytes) = super::blocking(&ctx, "fitting", move || {
            let scan = mesh_files::load_stored(&bytes, format, units, &limits)
                .map_err(|e| JobError::invalid(e.code(), e.to_string()))?;
            let fitted = fit::fit(&job_model, &scan, &options).map_err(|e| {
                // Every fit error is about this scan, model or options: retrying cannot help.
                JobError::invalid(&format!("fit.{}", fit_code(&e)), e.to_string())
            })?;
            let surface = job_model
                .mesh(fitted.points.clone())
                .map_err(|e| JobError::invalid("fit.mesh", e.to_string()))?;
            let ply = io::write(&surface, Format::Ply, Encoding::Binary);
            Ok::<_, JobError>((fitted, ply))
        })
        .await?;
        ctx.checkpoint()?;
        ctx.progress(0.95, "store");

        let id = payload.fit_id.clone();
        st.blobs
            .put(&fits::fit_key(&id), Bytes::from(mesh_bytes))
            .await?;
        let summary = fits::FitSummary {
            report: fitted.report,
            grid: model.grid,
            options: payload.options.clone(),
        };
        let record = fits::FitRecord {
            id: id.clone(),
            tenant_id: ctx.tenant_id.clone(),
            model_id: payload.model_id.clone(),
            mesh_id: mesh.id.clone(),
            job_id: ctx.job_id.clone(),
            summary: serde_json::to_value(&summary).map_err(|e| {
                JobError::transient("internal", format!("serialising the fit: {e}"))
            })?,
            created_at: store::now_ms(),
        };
        // The commit point: the fit becomes visible only now, with its mesh in place.
        fits::upsert(&st.db, &record).await?;
        Ok(serde_json::json!({ "fit_id": id }))
    }
}

/// A stable code per fit error (the job's `error.code` is `fit.<code>`): the variant's name in
/// snake case (`NoPairs` -> `no_pairs`), so variants added to `FitError` get one too.
fn fit_code(e: &FitError) -> String {
    let debug = format!("{e:?}");
    let name = debug
        .split(|c: char| !c.is_ascii_alphanumeric())
        .next()
        .unwrap_or("error");
    let mut out = String::new();
    for (i, c) in name.chars().enumerate() {
        if c.is_ascii_uppercase() {
            if i > 0 {
                out.push('_');
            }
            out.push(c.to_ascii_lowercase());
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_error_codes_are_snake_case_variant_names() {
        assert_eq!(fit_code(&FitError::NoPairs), "no_pairs");
        assert_eq!(fit_code(&FitError::ScanTooSmall(3)), "scan_too_small");
        assert_eq!(fit_code(&FitError::BadOption("x")), "bad_option");
    }
}
