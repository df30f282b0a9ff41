//! `aorta-ssm serve`: flags and `AORTA_SSM_*` variables -> `Config`, then run the server until
//! Ctrl-C or SIGTERM, shutting down gracefully.

use std::net::SocketAddr;
use std::time::Duration;

use clap::Args;

use super::store_args::StoreArgs;
use super::webhook_args::WebhookArgs;
use crate::service::{Config, Server};

#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "AORTA_SSM_BIND", default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    #[command(flatten)]
    pub store: StoreArgs,
    /// Job workers in this process (0: serve the API only).
    #[arg(long, env = "AORTA_SSM_WORKERS", default_value_t = 2)]
    pub workers: usize,
    /// Largest upload in bytes (413 beyond).
    #[arg(long, env = "AORTA_SSM_MAX_UPLOAD_BYTES", default_value_t = Config::DEFAULT_MAX_UPLOAD_BYTES)]
    pub max_upload_bytes: u64,
    /// Largest mesh in faces (422 beyond).
    #[arg(long, env = "AORTA_SSM_MAX_FACES", default_value_t = Config::DEFAULT_MAX_FACES)]
    pub max_faces: usize,
    /// Largest label image in voxels (413 beyond).
    #[arg(long, env = "AORTA_SSM_MAX_IMAGE_VOXELS", default_value_t = crate::mesh::image::ImageLimits::DEFAULT_MAX_VOXELS)]
    pub max_image_voxels: u64,
    /// Whole-request timeout in seconds.
    #[arg(long, env = "AORTA_SSM_REQUEST_TIMEOUT_SECS", default_value_t = 120)]
    pub request_timeout_secs: u64,
    /// Seconds a job lease lasts without renewal before another worker may take the job.
    #[arg(long, env = "AORTA_SSM_JOB_LEASE_SECS", default_value_t = 10)]
    pub job_lease_secs: u64,
    /// Estimated peak memory one job may use, in bytes (422 beyond; 0: no check).
    #[arg(long, env = "AORTA_SSM_JOB_MEMORY_BYTES", default_value_t = Config::DEFAULT_JOB_MEMORY_BYTES)]
    pub job_memory_bytes: u64,
    /// Require an API key on every /v1 request even before the first key exists (keys are
    /// enforced anyway as soon as one exists).
    #[arg(long, env = "AORTA_SSM_REQUIRE_AUTH")]
    pub require_auth: bool,
    /// Most queued + running jobs per tenant (429 beyond; 0: no limit).
    #[arg(long, env = "AORTA_SSM_MAX_TENANT_JOBS", default_value_t = Config::DEFAULT_MAX_TENANT_JOBS)]
    pub max_tenant_jobs: u64,
    /// Most bytes of stored uploads per tenant (429 beyond; 0: no limit).
    #[arg(long, env = "AORTA_SSM_MAX_TENANT_BYTES", default_value_t = Config::DEFAULT_MAX_TENANT_BYTES)]
    pub max_tenant_bytes: u64,
    #[command(flatten)]
    pub webhooks: WebhookArgs,
}

impl ServeArgs {
    pub fn config(&self) -> Config {
        let mut c = self.store.config();
        c.bind = self.bind;
        c.workers = self.workers;
        c.max_upload_bytes = self.max_upload_bytes;
        c.max_faces = self.max_faces;
        c.max_image_voxels = self.max_image_voxels;
        c.max_vertices = self.max_faces.max(c.max_vertices);
        c.request_timeout = Duration::from_secs(self.request_timeout_secs.max(1));
        c.job_lease = Duration::from_secs(self.job_lease_secs.max(1));
        c.job_memory_bytes = self.job_memory_bytes;
        c.require_auth = self.require_auth;
        c.max_tenant_jobs = self.max_tenant_jobs;
        c.max_tenant_bytes = self.max_tenant_bytes;
        self.webhooks.apply(&mut c);
        c
    }
}

/// Runs the server until a shutdown signal.
pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .init();
    background_compute_pool();
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(async move {
        let server = Server::start(args.config()).await?;
        println!("aorta-ssm listening on http://{}", server.addr);
        shutdown_signal().await;
        tracing::info!("shutting down");
        server.shutdown().await;
        Ok(())
    })
}

/// The process's rayon pool (the jobs' parallel numerics) at the background priority of
/// `jobs::background_priority`, below the HTTP runtime's threads.
pub fn background_compute_pool() {
    // Fails only when the pool exists already, which then keeps its priority.
    let _ = rayon::ThreadPoolBuilder::new()
        .start_handler(|_| crate::service::jobs::background_priority())
        .build_global();
}

/// Logs to stderr, filtered by `RUST_LOG` (default `info`).
pub fn init_tracing() {
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .try_init();
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}
