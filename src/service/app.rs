//! Wiring: the shared state handlers and jobs see, and the running server (HTTP listener plus
//! job workers) with graceful shutdown.

use std::net::SocketAddr;
use std::sync::Arc;

use tokio::sync::{Notify, Semaphore, watch};
use tokio::task::JoinHandle;

use super::auth::destination::AllowList;
use super::config::Config;
use super::jobs::{JobRegistry, Runner};
use super::metrics::Metrics;
use super::model_cache::ModelCache;
use super::store::{self, BlobStore, Db, StoreError};

/// What every handler and job can reach. Cheap to clone.
#[derive(Clone)]
pub struct AppState {
    pub db: Db,
    pub blobs: BlobStore,
    pub config: Arc<Config>,
    pub metrics: Arc<Metrics>,
    pub jobs: Arc<JobRegistry>,
    /// Wakes an idle in-process worker when a job is enqueued.
    pub wake: Arc<Notify>,
    /// Parsed ready models, bounded by `config.model_cache_bytes`.
    pub models: Arc<ModelCache>,
    /// One permit per core for the handlers' CPU work (upload parses, image extraction, mesh
    /// conversions, exports, pictures; see `api::error::blocking`): 50 uploads at once parse
    /// two at a time here instead of 50 threads taking the cores from the HTTP runtime, and
    /// the rest wait as futures, holding no thread.
    pub cpu_slots: Arc<Semaphore>,
}

impl AppState {
    /// Creates the data directory, opens (and migrates) the database and the blob store.
    pub async fn open(config: Config) -> Result<AppState, StoreError> {
        std::fs::create_dir_all(&config.data_dir)?;
        std::fs::create_dir_all(config.spool_dir())?;
        clear_spool(&config.spool_dir());
        let db = Db::connect(&config.database_url()).await?;
        // A crash between a job's end and its model's update leaves a model `training`.
        super::store::models::settle(&db, None).await?;
        // A crash between a model's row and its job's insert leaves a model with no job.
        super::store::models::settle_orphans(&db).await?;
        let blobs = BlobStore::open(&config.blob_url(), &config.s3)?;
        let models = Arc::new(ModelCache::new(config.model_cache_bytes));
        Ok(AppState {
            db,
            blobs,
            models,
            config: Arc::new(config),
            metrics: Arc::new(Metrics::new()),
            jobs: Arc::new(JobRegistry::standard()),
            wake: Arc::new(Notify::new()),
            cpu_slots: Arc::new(Semaphore::new(
                std::thread::available_parallelism().map_or(1, |n| n.get()),
            )),
        })
    }
}

/// Removes uploads a killed process left half-spooled (they were never referenced).
fn clear_spool(dir: &std::path::Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        if entry.file_name().to_string_lossy().starts_with("upload-") {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// Bound beyond loopback, the API must not run keyless: anyone reaching the port could read and
/// delete every patient's geometry. Refuses to start when no live key exists.
async fn refuse_open_exposure(state: &AppState, bind: SocketAddr) -> anyhow::Result<()> {
    if bind.ip().is_loopback() || store::keys::count_live(&state.db).await? > 0 {
        return Ok(());
    }
    anyhow::bail!(
        "refusing to serve on {bind} without an API key: bound beyond loopback, anyone who \
         reaches the port could read and delete every tenant's data. Create the first key with \
         `aorta-ssm keys create --tenant NAME --scopes read,write,admin` (with the same \
         --data-dir or --database-url as serve; it prints the key once), then start serve \
         again; or bind to 127.0.0.1"
    )
}

/// A running service: listener and workers.
pub struct Server {
    /// The bound address (the real port when the config asked for port 0).
    pub addr: SocketAddr,
    pub state: AppState,
    shutdown: watch::Sender<bool>,
    http: JoinHandle<std::io::Result<()>>,
    workers: Vec<JoinHandle<()>>,
    runner: Runner,
}

impl Server {
    /// Opens the stores, binds, and starts serving and working.
    pub async fn start(config: Config) -> anyhow::Result<Server> {
        Self::start_with_jobs(config, JobRegistry::standard()).await
    }

    /// Like `start`, with the job kinds given (tests register kinds of their own).
    pub async fn start_with_jobs(config: Config, jobs: JobRegistry) -> anyhow::Result<Server> {
        let bind = config.bind;
        let workers = config.workers;
        let allow =
            AllowList::parse(config.webhook_allow.as_slice()).map_err(anyhow::Error::msg)?;
        let mut state = AppState::open(config).await?;
        state.jobs = Arc::new(jobs);
        refuse_open_exposure(&state, bind).await?;
        let listener = tokio::net::TcpListener::bind(bind).await?;
        let addr = listener.local_addr()?;
        let (shutdown, rx) = watch::channel(false);
        let app = super::api::app(state.clone());
        let mut http_rx = rx.clone();
        let http = tokio::spawn(async move {
            axum::serve(listener, app)
                .with_graceful_shutdown(async move {
                    let _ = http_rx.wait_for(|stop| *stop).await;
                })
                .await
        });
        let runner = Runner::new(state.clone());
        let mut workers = runner.spawn(workers, rx.clone());
        workers.push(super::webhooks::spawn(state.clone(), allow, rx)?);
        tracing::info!(%addr, workers = workers.len(), "aorta-ssm serving");
        Ok(Server {
            addr,
            state,
            shutdown,
            http,
            workers,
            runner,
        })
    }

    /// Stops accepting requests and claiming jobs, waits for in-flight requests and (up to
    /// `shutdown_grace`) for the workers, which release their running jobs to the queue at the
    /// next checkpoint, and closes the database. A job still running after the grace period
    /// (no checkpoint reached) is aborted and its lease expired, so the next worker runs it
    /// again at once.
    pub async fn shutdown(self) {
        let _ = self.shutdown.send(true);
        let _ = self.http.await;
        self.runner
            .stop(self.workers, self.state.config.shutdown_grace)
            .await;
        self.state.db.close().await;
    }
}
