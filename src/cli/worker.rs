//! `aorta-ssm worker`: job workers without the HTTP API, on the same data directory or database
//! as `serve` (scale-out: several worker processes share one queue through leases), and the
//! webhook delivery loop (deliveries are leased too, so each is sent by one process). SIGTERM
//! hands running jobs back to the queue at their next checkpoint.

use clap::Args;
use tokio::sync::watch;

use super::serve::shutdown_signal;
use super::store_args::StoreArgs;
use super::webhook_args::WebhookArgs;
use crate::service::AppState;
use crate::service::auth::destination::AllowList;
use crate::service::jobs::Runner;

#[derive(Debug, Clone, Args)]
pub struct WorkerArgs {
    #[command(flatten)]
    pub store: StoreArgs,
    /// Job workers in this process.
    #[arg(long, env = "AORTA_SSM_WORKERS", default_value_t = 2)]
    pub workers: usize,
    /// Largest mesh in faces a job will read.
    #[arg(long, env = "AORTA_SSM_MAX_FACES", default_value_t = crate::service::Config::DEFAULT_MAX_FACES)]
    pub max_faces: usize,
    /// Seconds a job lease lasts without renewal before another worker may take the job.
    #[arg(long, env = "AORTA_SSM_JOB_LEASE_SECS", default_value_t = 10)]
    pub job_lease_secs: u64,
    #[command(flatten)]
    pub webhooks: WebhookArgs,
}

/// Runs workers until a shutdown signal; running jobs finish first.
pub fn run(args: WorkerArgs) -> anyhow::Result<()> {
    super::serve::init_tracing();
    super::serve::background_compute_pool();
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(async move {
        let mut config = args.store.config();
        config.workers = args.workers;
        config.max_faces = args.max_faces;
        config.max_vertices = args.max_faces.max(config.max_vertices);
        config.job_lease = std::time::Duration::from_secs(args.job_lease_secs.max(1));
        args.webhooks.apply(&mut config);
        let allow =
            AllowList::parse(config.webhook_allow.as_slice()).map_err(anyhow::Error::msg)?;
        let n = config.workers.max(1);
        let state = AppState::open(config).await?;
        let (tx, rx) = watch::channel(false);
        let runner = Runner::new(state.clone());
        let mut workers = runner.spawn(n, rx.clone());
        workers.push(crate::service::webhooks::spawn(state.clone(), allow, rx)?);
        println!("aorta-ssm worker {} running {n} workers", runner.id());
        shutdown_signal().await;
        // Running jobs stop at their next checkpoint and go back to the queue; one that
        // reaches none within the grace period is aborted and handed back all the same.
        tracing::info!("stopping workers: releasing running jobs");
        let _ = tx.send(true);
        runner.stop(workers, state.config.shutdown_grace).await;
        state.db.close().await;
        Ok(())
    })
}
