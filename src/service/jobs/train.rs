//! The `train` job: load a model's surfaces, run the training off the async
//! runtime with progress and cancellation, store the `ShapeModel` blob, then commit the row as
//! `ready`. A failure that will not be retried marks the model `failed` with its reason.
//! Idempotent: the model id is fixed in the payload, so a re-run overwrites the same blob and row.
//!
//! `POST /v1/models` fans the preprocessing out over the pool: one `preprocess` job for the
//! reference mesh, one per other mesh aligned to it (depending on the reference's job), and
//! this job depending on all of them (`job_deps`), so it runs once they have all ended. It then
//! reads their surfaces (`surfaces`) and fails with each failed mesh's reason, or trains from
//! them with `ssm::train::train_surfaces`: the model is the one `ssm::train::train` makes in
//! one process. A payload without `surfaces` (queued by a build before the fan-out) fails with
//! a reason that says to queue it again.

use bytes::Bytes;
use serde::{Deserialize, Serialize};

use sha2::{Digest, Sha256};

use super::preprocess::{PreprocessJob, PreprocessPayload, TrainingRole};
use super::{Job, JobContext, JobError};
use crate::preprocess::PreprocessOptions;
use crate::service::app::AppState;
use crate::service::store::StoreError;
use crate::service::store::jobs::NewJob;
use crate::service::store::{self, models, surfaces};
use crate::spline::surface::BSplineSurface;
use crate::ssm::train::{self, ShapeFit, Timing, TrainError, TrainOptions, Trained};

/// The share of a fanned-out training's progress that its preprocessing jobs stand for (the
/// share `ssm::train::train` gives preprocessing, in this job's 0.02..0.95 span).
pub const PREPROCESS_SHARE: f64 = 0.02 + 0.93 * 0.8;

/// Payload of a `train` job.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrainPayload {
    /// The model row, created at enqueue time.
    pub model_id: String,
    pub mesh_ids: Vec<String>,
    /// Every option with its default filled in; `options.reference` indexes `mesh_ids`.
    pub options: TrainOptions,
    /// Each shape's surface, in the order of `mesh_ids`: made by the preprocess jobs this
    /// training queued, reused from an earlier training, or given as `surface_ids`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surfaces: Option<Vec<ShapeSource>>,
}

/// Where one training shape's surface comes from.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ShapeSource {
    pub mesh_id: String,
    pub surface_id: String,
    /// The preprocess job that makes it, when this training queued one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job_id: Option<String>,
}

/// Plans the preprocessing of a training on `mesh_ids` (reference `reference`): each shape's
/// surface, and the preprocess jobs to queue for those with no current surface. A mesh's
/// current surface is the newest one made with the same software version and options in the
/// same role: the reference's, or aligned to the same reference surface (so a reused reference
/// lets the other meshes' surfaces be reused too). Jobs come in queue order: the reference's
/// first, the others depending on it.
pub async fn plan_preprocessing(
    state: &AppState,
    tenant: &str,
    mesh_ids: &[String],
    reference: usize,
    options: &PreprocessOptions,
) -> Result<(Vec<ShapeSource>, Vec<NewJob>), StoreError> {
    let options_json = serde_json::to_string(options)
        .map_err(|e| StoreError::Corrupt(format!("preprocess options: {e}")))?;
    let key = |role: &str| {
        let text = format!(
            "{}\n{}\n{role}\n{options_json}",
            env!("CARGO_PKG_NAME"),
            env!("CARGO_PKG_VERSION")
        );
        crate::service::auth::hex(&Sha256::digest(text.as_bytes()))
    };
    let mut sources: Vec<Option<ShapeSource>> = vec![None; mesh_ids.len()];
    let mut jobs = Vec::new();
    let reference_key = key("reference");
    let ref_mesh = &mesh_ids[reference];
    let reused = surfaces::find_reusable(&state.db, tenant, ref_mesh, &reference_key).await?;
    let (ref_surface, ref_job) = match reused {
        Some(s) => (s.id, None),
        None => {
            let job = preprocess_job(
                ref_mesh,
                options,
                TrainingRole::Reference {
                    reuse_key: reference_key,
                },
                Vec::new(),
            )?;
            (job.1, Some(job.0))
        }
    };
    sources[reference] = Some(ShapeSource {
        mesh_id: ref_mesh.clone(),
        surface_id: ref_surface.clone(),
        job_id: ref_job.as_ref().map(|j| j.id.clone()),
    });
    let depends: Vec<String> = ref_job.iter().map(|j| j.id.clone()).collect();
    jobs.extend(ref_job);
    let aligned_key = key(&format!("aligned to {ref_surface}"));
    for (i, mesh_id) in mesh_ids.iter().enumerate() {
        if i == reference {
            continue;
        }
        // A new reference surface has no aligned surfaces yet.
        let reused = if depends.is_empty() {
            surfaces::find_reusable(&state.db, tenant, mesh_id, &aligned_key).await?
        } else {
            None
        };
        sources[i] = Some(match reused {
            Some(s) => ShapeSource {
                mesh_id: mesh_id.clone(),
                surface_id: s.id,
                job_id: None,
            },
            None => {
                let role = TrainingRole::Aligned {
                    reference_surface_id: ref_surface.clone(),
                    reuse_key: aligned_key.clone(),
                };
                let (job, surface_id) = preprocess_job(mesh_id, options, role, depends.clone())?;
                let source = ShapeSource {
                    mesh_id: mesh_id.clone(),
                    surface_id,
                    job_id: Some(job.id.clone()),
                };
                jobs.push(job);
                source
            }
        });
    }
    Ok((sources.into_iter().flatten().collect(), jobs))
}

/// A preprocess job of a training, and the id of the surface it makes.
fn preprocess_job(
    mesh_id: &str,
    options: &PreprocessOptions,
    role: TrainingRole,
    depends_on: Vec<String>,
) -> Result<(NewJob, String), StoreError> {
    let surface_id = uuid::Uuid::new_v4().to_string();
    let payload = PreprocessPayload {
        mesh_id: mesh_id.to_string(),
        surface_id: surface_id.clone(),
        options: options.clone(),
        training: Some(role),
    };
    let payload = serde_json::to_value(&payload)
        .map_err(|e| StoreError::Corrupt(format!("preprocess payload: {e}")))?;
    let job = NewJob {
        // Time-ordered, so the group lists in the order it was queued.
        id: uuid::Uuid::now_v7().to_string(),
        kind: PreprocessJob::KIND.to_string(),
        payload,
        depends_on,
    };
    Ok((job, surface_id))
}

/// Queues a training in one transaction: the model row, then `preprocess` (the jobs of
/// [`plan_preprocessing`]), then the `train` job `job_id` depending on all of them, with the
/// request's webhook delivery. Nothing of it is visible until all of it is. Returns the train
/// job.
pub async fn queue_training(
    state: &AppState,
    record: &models::ModelRecord,
    payload: &TrainPayload,
    preprocess: Vec<NewJob>,
) -> Result<store::jobs::JobRecord, StoreError> {
    let tenant = &record.tenant_id;
    let train_payload = serde_json::to_value(payload)
        .map_err(|e| StoreError::Corrupt(format!("train payload: {e}")))?;
    let depends_on = preprocess.iter().map(|j| j.id.clone()).collect();
    let mut group = preprocess;
    group.push(NewJob {
        id: record.job_id.clone(),
        kind: TrainJob::KIND.to_string(),
        payload: train_payload,
        depends_on,
    });
    let mut tx = state.db.pool.begin().await?;
    models::insert_in(&mut *tx, record).await?;
    let mut jobs =
        store::jobs::insert_group(&mut tx, tenant, &group, state.config.job_max_attempts).await?;
    let mut job = jobs
        .pop()
        .ok_or_else(|| StoreError::Corrupt("no train job".into()))?;
    job.depends_on = group
        .last()
        .map(|j| j.depends_on.clone())
        .unwrap_or_default();
    if let Some(url) = crate::service::webhooks::current_callback() {
        job.webhook = Some(store::webhooks::insert_in(&mut *tx, tenant, &job.id, &url).await?);
    }
    tx.commit().await?;
    // Several jobs may be claimable at once (all of them when the reference was reused).
    state.wake.notify_waiters();
    state.wake.notify_one();
    Ok(job)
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
    let Some(sources) = &payload.surfaces else {
        return Err(JobError::invalid(
            "bad_payload",
            "this training was queued by an earlier version, before trainings queued their \
             preprocessing as jobs of their own; queue it again",
        ));
    };
    let (trained, inputs, extra) = train_from_surfaces(ctx, payload, sources).await?;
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
    let mut provenance = serde_json::json!({
        "inputs": inputs,
        "reference_mesh_id": payload.mesh_ids.get(payload.options.reference),
        "options": model.request.get("options").cloned().unwrap_or_default(),
        "lambda_cut": r.lambda_cut,
        "seeds": { "specificity": r.evaluation.seed },
        "software": { "name": env!("CARGO_PKG_NAME"), "version": env!("CARGO_PKG_VERSION") },
    });
    if let (Some(p), serde_json::Value::Object(extra)) = (provenance.as_object_mut(), extra) {
        p.extend(extra);
    }
    let summary = models::ModelSummary {
        n_shapes: r.n_shapes,
        grid: trained.model.grid,
        eigenvalues: trained.model.eigenvalues.clone(),
        explained_variance: trained.model.explained_variance(),
        description_length: r.description_length.clone(),
        evaluation: serde_json::to_value(&r.evaluation).unwrap_or_default(),
        min_jacobian: r.min_jacobian.clone(),
        timings: r.timings.clone(),
        provenance,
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

/// What a training run gives the storing step: the model and report, the provenance inputs
/// (mesh id, sha256), and further provenance fields.
type TrainOutput = (Trained, Vec<serde_json::Value>, serde_json::Value);

/// Every training error is about these inputs or options: retrying cannot help.
fn train_error(e: TrainError) -> JobError {
    match e {
        TrainError::Cancelled => JobError::Cancelled,
        other => JobError::invalid(&format!("train.{}", other.code()), other.to_string()),
    }
}

/// The fanned-out training: every surface is made (or failed) by now; read them and train.
async fn train_from_surfaces(
    ctx: &JobContext,
    payload: &TrainPayload,
    sources: &[ShapeSource],
) -> Result<TrainOutput, JobError> {
    let st = &ctx.state;
    let mut failures = Vec::new();
    let mut shapes = Vec::with_capacity(sources.len());
    let mut fits = Vec::with_capacity(sources.len());
    let mut inputs = Vec::with_capacity(sources.len());
    for src in sources {
        ctx.checkpoint()?;
        let Some(record) = surfaces::get(&st.db, &ctx.tenant_id, &src.surface_id).await? else {
            failures.push(why_missing(ctx, src).await?);
            continue;
        };
        let bytes = st
            .blobs
            .get(&surfaces::surface_key(&src.surface_id))
            .await?
            .ok_or_else(|| {
                JobError::invalid(
                    "blob_missing",
                    format!("the stored surface {} is missing", src.surface_id),
                )
            })?;
        let surface: BSplineSurface = serde_json::from_slice(&bytes).map_err(|e| {
            JobError::invalid("corrupt", format!("surface {}: {e}", src.surface_id))
        })?;
        let summary: surfaces::SurfaceSummary =
            serde_json::from_value(record.summary).map_err(|e| {
                JobError::invalid(
                    "corrupt",
                    format!("surface {} summary: {e}", src.surface_id),
                )
            })?;
        let sha256 = store::meshes::get(&st.db, &ctx.tenant_id, &src.mesh_id)
            .await?
            .map(|m| m.sha256);
        inputs.push(serde_json::json!({
            "mesh_id": src.mesh_id, "sha256": sha256, "surface_id": src.surface_id
        }));
        shapes.push(surface);
        fits.push(ShapeFit {
            fit_rms_mm: summary.fit_rms_mm,
            fit_max_mm: summary.fit_max_mm,
        });
    }
    if !failures.is_empty() {
        return Err(JobError::invalid(
            "preprocess_failed",
            format!(
                "preprocessing failed for {} of {} meshes: {}",
                failures.len(),
                sources.len(),
                failures.join("; ")
            ),
        ));
    }
    let jobs: Vec<&str> = sources.iter().filter_map(|s| s.job_id.as_deref()).collect();
    let (seconds, workers) = preprocess_wall(ctx, &jobs).await?;
    let timings = vec![Timing {
        stage: "preprocess".into(),
        seconds,
    }];
    let options = payload.options.clone();
    let job_ctx = ctx.clone();
    let trained = super::blocking(ctx, "training", move || {
        train::train_surfaces(shapes, fits, timings, &options, &|stage, fraction| {
            job_ctx.progress(0.02 + 0.93 * fraction, stage);
            !job_ctx.is_cancelled()
        })
        .map_err(train_error)
    })
    .await?;
    let extra = serde_json::json!({
        "preprocessing": {
            "jobs": jobs.len(),
            "reused_or_given": sources.len() - jobs.len(),
            "workers": workers.len(),
            "processes": workers
                .iter()
                .filter_map(|w| w.split('/').next())
                .collect::<std::collections::BTreeSet<_>>()
                .len(),
        }
    });
    Ok((trained, inputs, extra))
}

/// Why a shape's surface is not there: its preprocess job's failure, in words.
async fn why_missing(ctx: &JobContext, src: &ShapeSource) -> Result<String, JobError> {
    let job = match &src.job_id {
        Some(id) => store::jobs::get(&ctx.state.db, &ctx.tenant_id, id).await?,
        None => None,
    };
    let mesh = &src.mesh_id;
    Ok(match job {
        Some(j) if j.state == store::jobs::JobState::Cancelled => {
            format!("mesh {mesh}: its preprocessing was cancelled")
        }
        Some(j) => format!(
            "mesh {mesh}: {} ({})",
            j.error_message
                .unwrap_or_else(|| format!("preprocessing ended {}", j.state.as_str())),
            j.error_code.unwrap_or_else(|| "unknown".into())
        ),
        None => format!("mesh {mesh}: surface {} does not exist", src.surface_id),
    })
}

/// The wall time of the preprocessing jobs, first start to last end (s), and the distinct
/// workers (`<process>/<n>`) that ran them.
async fn preprocess_wall(
    ctx: &JobContext,
    jobs: &[&str],
) -> Result<(f64, std::collections::BTreeSet<String>), JobError> {
    let (mut first, mut last) = (i64::MAX, i64::MIN);
    let mut workers = std::collections::BTreeSet::new();
    for id in jobs {
        if let Some(j) = store::jobs::get(&ctx.state.db, &ctx.tenant_id, id).await? {
            if let (Some(a), Some(b)) = (j.started_at, j.finished_at) {
                first = first.min(a);
                last = last.max(b);
            }
            workers.extend(j.worker_id);
        }
    }
    let seconds = if last >= first {
        (last - first) as f64 / 1000.0
    } else {
        0.0
    };
    Ok((seconds, workers))
}
