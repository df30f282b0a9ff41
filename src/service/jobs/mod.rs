//! Durable background jobs: the `Job` trait every kind implements, the context a running job
//! reports through, and the registry the runner dispatches on. One file per job kind.
//!
//! A job kind decodes its payload, calls the domain (CPU work off the async runtime), stores
//! its result, and returns a small JSON result (`{mesh_id}`, later `{surface_id}`, ...). Kinds
//! must be idempotent: a lease can expire and the same job run again.

pub mod budget;
pub mod fit;
pub mod incarnation;
pub mod preprocess;
pub mod queue;
pub mod report;
pub mod runner;
pub mod train;

use std::collections::BTreeMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::app::AppState;
use super::store::{self, StoreError};

pub use runner::Runner;

/// Why a job did not succeed. The variant decides whether it is tried again.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JobError {
    /// The input can never work (bad payload, unreadable mesh, missing resource): fail once,
    /// with this reason, and do not retry.
    #[error("{message}")]
    Invalid { code: String, message: String },
    /// Cancellation was requested and the job stopped at a checkpoint.
    #[error("cancelled")]
    Cancelled,
    /// Anything else (storage hiccup): retried until `max_attempts`. A panic is not transient:
    /// the same input panics again, so it fails at once as `Invalid` with code `internal`.
    #[error("{message}")]
    Transient { code: String, message: String },
}

impl JobError {
    pub fn invalid(code: &str, message: impl Into<String>) -> JobError {
        JobError::Invalid {
            code: code.to_string(),
            message: message.into(),
        }
    }

    pub fn transient(code: &str, message: impl Into<String>) -> JobError {
        JobError::Transient {
            code: code.to_string(),
            message: message.into(),
        }
    }
}

/// The message of a panicked task's payload.
pub(crate) fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".to_string())
}

/// A final failure for a job whose work panicked: code `internal`, the panic message logged.
/// Deterministic code panics the same way on every attempt, so retrying only hides the cause.
pub(crate) fn panicked(ctx_job: &str, what: &str, e: tokio::task::JoinError) -> JobError {
    let message = if e.is_panic() {
        panic_message(&*e.into_panic())
    } else {
        "the task was cancelled".to_string()
    };
    tracing::error!(job = %ctx_job, panic = %message, "{what} panicked");
    JobError::invalid(
        "internal",
        format!("{what} failed: internal error ({message})"),
    )
}

/// Runs a job's CPU work on a blocking thread; a panic is a final `internal` failure.
pub async fn blocking<T: Send + 'static>(
    ctx: &JobContext,
    what: &str,
    work: impl FnOnce() -> Result<T, JobError> + Send + 'static,
) -> Result<T, JobError> {
    tokio::task::spawn_blocking(move || {
        background_priority();
        work()
    })
    .await
    .map_err(|e| panicked(&ctx.job_id, what, e))?
}

/// The scheduling priority of CPU-heavy work: nice 10 for the calling thread, so that on a
/// busy machine the HTTP runtime's threads (nice 0) are scheduled first and `/health` and the
/// reads keep answering while jobs and upload parses take the cores. Linux keeps a nice value
/// per thread; an unprivileged thread cannot lower it again, so a blocking-pool thread stays
/// at 10 for whatever CPU work it takes next, which is all it is used for. Elsewhere, or when
/// the call fails, nothing changes. One system call, so no crate beyond `libc`.
pub fn background_priority() {
    #[cfg(target_os = "linux")]
    {
        const BACKGROUND_NICE: libc::c_int = 10;
        // SAFETY: gettid and setpriority take and return plain integers; no memory is shared.
        unsafe {
            let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
            // Only ever raised: a thread already at 10 or above (or a failed read, -1, which
            // then just tries the set) is left as it is.
            if libc::getpriority(libc::PRIO_PROCESS, tid) < BACKGROUND_NICE {
                libc::setpriority(libc::PRIO_PROCESS, tid, BACKGROUND_NICE);
            }
        }
    }
}

impl From<StoreError> for JobError {
    fn from(e: StoreError) -> JobError {
        JobError::transient("storage", e.to_string())
    }
}

/// A kind of background work. `run` must be idempotent.
pub trait Job: Send + Sync + 'static {
    /// The stored `kind` (`report`, `preprocess`, ...).
    const KIND: &'static str;
    /// What `POST` stores in the row and `run` receives.
    type Payload: Serialize + DeserializeOwned + Send + 'static;

    /// Does the work; returns the job's `result` JSON.
    fn run(
        &self,
        ctx: JobContext,
        payload: Self::Payload,
    ) -> impl Future<Output = Result<serde_json::Value, JobError>> + Send;
}

type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// `Job` with its payload type erased, so the registry can hold every kind.
trait ErasedJob: Send + Sync {
    fn run_json(
        &self,
        ctx: JobContext,
        payload: serde_json::Value,
    ) -> BoxFuture<'_, Result<serde_json::Value, JobError>>;
}

impl<J: Job> ErasedJob for J {
    fn run_json(
        &self,
        ctx: JobContext,
        payload: serde_json::Value,
    ) -> BoxFuture<'_, Result<serde_json::Value, JobError>> {
        Box::pin(async move {
            let payload: J::Payload = serde_json::from_value(payload).map_err(|e| {
                JobError::invalid("bad_payload", format!("{} payload: {e}", J::KIND))
            })?;
            self.run(ctx, payload).await
        })
    }
}

/// Every job kind this binary can run, by name.
#[derive(Clone, Default)]
pub struct JobRegistry {
    kinds: BTreeMap<&'static str, Arc<dyn ErasedJob>>,
}

impl JobRegistry {
    /// The kinds of this build. Later kinds (`preprocess`, `train`, `fit`) register here.
    pub fn standard() -> JobRegistry {
        JobRegistry::default()
            .with(report::ReportJob)
            .with(preprocess::PreprocessJob)
            .with(train::TrainJob)
            .with(fit::FitJob)
    }

    pub fn with<J: Job>(mut self, job: J) -> JobRegistry {
        self.kinds.insert(J::KIND, Arc::new(job));
        self
    }

    pub fn kinds(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.kinds.keys().copied()
    }

    pub(crate) async fn run(
        &self,
        kind: &str,
        ctx: JobContext,
        payload: serde_json::Value,
    ) -> Result<serde_json::Value, JobError> {
        match self.kinds.get(kind) {
            Some(job) => job.run_json(ctx, payload).await,
            None => Err(JobError::invalid(
                "unknown_kind",
                format!("no job kind `{kind}` in this build"),
            )),
        }
    }
}

/// Enqueues a job of kind `J` for `tenant`, typed so the payload matches the kind, with the
/// webhook delivery of the current request's `callback_url` when it gave one.
pub async fn enqueue<J: Job>(
    state: &AppState,
    tenant: &str,
    payload: &J::Payload,
) -> Result<store::jobs::JobRecord, StoreError> {
    enqueue_as::<J>(state, tenant, &uuid::Uuid::new_v4().to_string(), payload).await
}

/// As [`enqueue`], under the job id `id` chosen beforehand (a training's model row names its
/// job before the job is queued).
pub async fn enqueue_as<J: Job>(
    state: &AppState,
    tenant: &str,
    id: &str,
    payload: &J::Payload,
) -> Result<store::jobs::JobRecord, StoreError> {
    let payload = serde_json::to_value(payload)
        .map_err(|e| StoreError::Corrupt(format!("payload of {}: {e}", J::KIND)))?;
    let mut job = store::jobs::insert_with_id(
        &state.db,
        id,
        tenant,
        J::KIND,
        &payload,
        state.config.job_max_attempts,
    )
    .await?;
    // The request's checked `callback_url` (set by the API guard): its delivery row is made
    // before any worker can end the job.
    if let Some(url) = super::webhooks::current_callback() {
        job.webhook = Some(store::webhooks::insert(&state.db, tenant, &job.id, &url).await?);
    }
    state.wake.notify_one();
    Ok(job)
}

/// A stored mesh as a job reads it: its row, the original bytes, their format and units.
pub(crate) struct StoredMesh {
    pub record: store::meshes::MeshRecord,
    pub bytes: bytes::Bytes,
    pub format: crate::mesh::io::Format,
    pub units: crate::service::mesh_files::Units,
}

/// Loads mesh `mesh_id` of the job's tenant; a missing row, blob or format is bad input
/// (`Invalid`: the job fails once with the reason), a storage error is `Transient`.
pub(crate) async fn load_stored_mesh(
    ctx: &JobContext,
    mesh_id: &str,
) -> Result<StoredMesh, JobError> {
    let st = &ctx.state;
    let record = store::meshes::get(&st.db, &ctx.tenant_id, mesh_id)
        .await?
        .ok_or_else(|| {
            JobError::invalid(
                "mesh_not_found",
                format!("mesh {mesh_id} does not exist (deleted?)"),
            )
        })?;
    let bytes = st.blobs.get_mesh(&record.sha256).await?.ok_or_else(|| {
        JobError::invalid(
            "blob_missing",
            format!("the stored file of mesh {mesh_id} is missing"),
        )
    })?;
    let format = crate::mesh::io::Format::from_name(&record.format).ok_or_else(|| {
        JobError::invalid("bad_format", format!("stored format `{}`", record.format))
    })?;
    let units = crate::service::mesh_files::Units::parse(&record.units).unwrap_or_default();
    Ok(StoredMesh {
        record,
        bytes,
        format,
        units,
    })
}

/// Progress as last reported by the job (fraction 0..1, stage name).
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Progress {
    pub fraction: f64,
    pub stage: Option<String>,
    /// Set on every report; the lease task clears it when it writes the row.
    pub dirty: bool,
}

/// What a running job sees: its identity, the shared services, a progress sink and the cancel
/// flag. Cheap to clone and usable from blocking threads (progress and cancel are synchronous;
/// the runner's lease task writes them to the database).
#[derive(Clone)]
pub struct JobContext {
    pub job_id: String,
    pub tenant_id: String,
    /// 1 on the first run.
    pub attempt: i64,
    pub state: AppState,
    pub(crate) progress: Arc<Mutex<Progress>>,
    pub(crate) progress_changed: Arc<tokio::sync::Notify>,
    pub(crate) cancel: Arc<AtomicBool>,
    /// Set with `cancel` when the worker's process shuts down: the job stops at its next
    /// checkpoint and goes back to the queue instead of ending as cancelled.
    pub(crate) released: Arc<AtomicBool>,
}

impl JobContext {
    /// Reports progress (clamped to 0..1) and the current stage.
    pub fn progress(&self, fraction: f64, stage: &str) {
        let fraction = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
        if let Ok(mut p) = self.progress.lock() {
            p.fraction = fraction;
            p.stage = Some(stage.to_string());
            p.dirty = true;
        }
        self.progress_changed.notify_one();
    }

    /// Whether cancellation was requested (or the lease was lost to another worker).
    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }

    /// Whether the stop asked for is the process shutting down (the job will run again
    /// elsewhere), not a cancellation: a job must then leave its outputs as they are.
    pub fn is_released(&self) -> bool {
        self.released.load(Ordering::Relaxed)
    }

    /// A checkpoint: `Err(Cancelled)` when the job should stop here.
    pub fn checkpoint(&self) -> Result<(), JobError> {
        if self.is_cancelled() {
            Err(JobError::Cancelled)
        } else {
            Ok(())
        }
    }
}
