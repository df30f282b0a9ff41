//! The runner: N workers that claim jobs, run them with a lease kept alive in the background,
//! and record the outcome. The process registers an incarnation (`incarnation.rs`) and beats
//! it; at start and on every beat it expires the leases of dead processes of its host, so their
//! jobs are taken up at once. Shutdown (SIGTERM) stops claiming and releases running jobs at
//! their next checkpoint: they go back to the queue without spending an attempt and another
//! worker takes them at once. A job cut off by a process killed on another host is picked up
//! when its (short) lease expires.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::{Notify, watch};
use tokio::task::JoinHandle;

use super::incarnation::Incarnation;
use super::queue::{self, Outcome, Renewal};
use super::{JobContext, JobError, Progress};
use crate::service::app::AppState;
use crate::service::store::StoreError;
use crate::service::store::jobs::JobRecord;

/// Claims and runs jobs against one `AppState`.
#[derive(Clone)]
pub struct Runner {
    state: AppState,
    /// This process's registration; lease owners are `<incarnation id>/<worker>`.
    incarnation: Arc<Incarnation>,
}

impl Runner {
    pub fn new(state: AppState) -> Runner {
        Runner {
            state,
            incarnation: Arc::new(Incarnation::new()),
        }
    }

    /// The incarnation id: the prefix of this runner's lease owners and `worker_id`s.
    pub fn id(&self) -> &str {
        &self.incarnation.id
    }

    /// Starts `n` workers under one supervisor task (the handle returned; none when `n` is 0):
    /// it registers the incarnation, reaps dead ones, beats, and when `shutdown` turns true
    /// waits for the workers (each releases its running job at the next checkpoint) and marks
    /// the incarnation stopped. Aborting the handle aborts the workers.
    pub fn spawn(&self, n: usize, shutdown: watch::Receiver<bool>) -> Vec<JoinHandle<()>> {
        if n == 0 {
            return Vec::new();
        }
        let runner = self.clone();
        vec![tokio::spawn(
            async move { runner.supervise(n, shutdown).await },
        )]
    }

    async fn supervise(self, n: usize, shutdown: watch::Receiver<bool>) {
        let db = self.state.db.clone();
        let me = self.incarnation.clone();
        if let Err(e) = me.register(&db).await {
            tracing::warn!(error = %e, "could not register the worker process");
        }
        if let Err(e) = me.reap(&db).await {
            tracing::warn!(error = %e, "could not look for dead worker processes");
        }
        let mut workers: Vec<AbortOnDrop<()>> = (0..n)
            .map(|i| {
                let runner = self.clone();
                let owner = format!("{}/{i}", me.id);
                let shutdown = shutdown.clone();
                AbortOnDrop(tokio::spawn(async move {
                    runner.worker_loop(owner, shutdown).await
                }))
            })
            .collect();
        let beat = {
            let (db, me, mut shutdown) = (db.clone(), me.clone(), shutdown.clone());
            AbortOnDrop(tokio::spawn(async move {
                loop {
                    tokio::select! {
                        _ = shutdown.wait_for(|stop| *stop) => return,
                        _ = tokio::time::sleep(super::incarnation::HEARTBEAT) => {}
                    }
                    if let Err(e) = me.beat(&db).await {
                        tracing::warn!(error = %e, "worker heartbeat failed");
                    }
                    if let Err(e) = me.reap(&db).await {
                        tracing::warn!(error = %e, "could not look for dead worker processes");
                    }
                }
            }))
        };
        for w in &mut workers {
            let _ = (&mut w.0).await;
        }
        drop(beat);
        if let Err(e) = me.stop(&db).await {
            tracing::warn!(error = %e, "could not mark the worker process stopped");
        }
    }

    /// After the workers were aborted (shutdown past its grace period): their jobs are not
    /// running any more, so their leases are expired now for another worker to take them.
    pub async fn abandon(&self) -> Result<u64, StoreError> {
        let n = super::queue::expire_incarnation(&self.state.db, &self.incarnation.id).await?;
        self.incarnation.stop(&self.state.db).await?;
        Ok(n)
    }

    /// Waits up to `grace` for `workers` (already told to stop), whose running jobs go back to
    /// the queue at their next checkpoint; past it, aborts those still running and expires
    /// their leases (`abandon`), so the next worker runs them again at once. Shared by
    /// `Server::shutdown` and the `worker` command.
    pub async fn stop(&self, mut workers: Vec<JoinHandle<()>>, grace: Duration) {
        if tokio::time::timeout(grace, futures::future::join_all(workers.iter_mut()))
            .await
            .is_err()
        {
            tracing::warn!("jobs still running after the grace period; aborting them");
            workers.iter().for_each(|w| w.abort());
            // Those that ended within the grace period were polled to completion already.
            futures::future::join_all(workers.iter_mut().filter(|w| !w.is_finished())).await;
            match self.abandon().await {
                Ok(n) => tracing::info!(jobs = n, "aborted jobs handed back to the queue"),
                Err(e) => tracing::warn!(error = %e, "aborted jobs left to their leases"),
            }
        }
    }

    async fn worker_loop(&self, owner: String, mut shutdown: watch::Receiver<bool>) {
        loop {
            if *shutdown.borrow() {
                return;
            }
            match self.run_claimed(&owner, Some(shutdown.clone())).await {
                Ok(Some(_)) => continue,
                Ok(None) => {}
                Err(e) => tracing::warn!(error = %e, "job queue unavailable"),
            }
            // Idle: wake on an in-process enqueue, on shutdown, or after the poll interval
            // (jobs enqueued by other processes and expired leases are found by polling).
            tokio::select! {
                _ = self.state.wake.notified() => {}
                _ = shutdown.changed() => {}
                _ = tokio::time::sleep(self.state.config.poll_interval) => {}
            }
        }
    }

    /// Claims one job and runs it to its outcome; `None` when nothing was claimable.
    pub async fn run_one(&self, owner: &str) -> Result<Option<JobRecord>, StoreError> {
        self.run_claimed(owner, None).await
    }

    /// `run_one`; when `shutdown` turns true meanwhile, the job is asked to stop at its next
    /// checkpoint and is released to the queue.
    async fn run_claimed(
        &self,
        owner: &str,
        mut shutdown: Option<watch::Receiver<bool>>,
    ) -> Result<Option<JobRecord>, StoreError> {
        let lease = self.state.config.job_lease;
        let Some(job) = queue::claim(&self.state.db, owner, lease).await? else {
            return Ok(None);
        };
        tracing::info!(job = %job.id, kind = %job.kind, attempt = job.attempts, "job started");
        let started = Instant::now();
        let ctx = JobContext {
            job_id: job.id.clone(),
            tenant_id: job.tenant_id.clone(),
            attempt: job.attempts,
            state: self.state.clone(),
            progress: Arc::new(Mutex::new(Progress {
                fraction: job.progress,
                stage: job.stage.clone(),
                dirty: false,
            })),
            progress_changed: Arc::new(Notify::new()),
            cancel: Arc::new(AtomicBool::new(job.cancel_requested)),
            released: Arc::new(AtomicBool::new(false)),
        };
        let (done_tx, done_rx) = watch::channel(false);
        let mut lease_task = AbortOnDrop(tokio::spawn(keep_lease(
            self.state.clone(),
            job.id.clone(),
            owner.to_string(),
            ctx.clone(),
            done_rx,
        )));

        // The job runs in its own task so that a panic is caught as a failed attempt instead
        // of taking the worker down.
        let registry = self.state.jobs.clone();
        let (kind, payload) = (job.kind.clone(), job.payload.clone());
        let run_ctx = ctx.clone();
        let mut job_task = AbortOnDrop(tokio::spawn(async move {
            registry.run(&kind, run_ctx, payload).await
        }));
        // A panic is a final failure (the same input panics again), logged with its message.
        let joined = loop {
            tokio::select! {
                joined = &mut job_task.0 => break joined,
                _ = stopping(&mut shutdown) => {
                    // Stop at the next checkpoint; the outcome below hands the job back.
                    shutdown = None;
                    tracing::info!(job = %job.id, "shutting down: releasing the job at its next checkpoint");
                    ctx.released.store(true, Ordering::Relaxed);
                    ctx.cancel.store(true, Ordering::Relaxed);
                }
            }
        };
        let result = joined.unwrap_or_else(|e| {
            Err(super::panicked(
                &job.id,
                &format!("the {} job", job.kind),
                e,
            ))
        });
        let _ = done_tx.send(true);
        let _ = (&mut lease_task.0).await;

        let outcome = match result {
            Ok(value) => Outcome::Succeeded(value),
            Err(JobError::Cancelled) if ctx.is_released() => Outcome::Released,
            Err(JobError::Cancelled) => Outcome::Cancelled,
            Err(JobError::Invalid { code, message }) => Outcome::Failed { code, message },
            Err(JobError::Transient { code, message }) if job.attempts >= job.max_attempts => {
                Outcome::Failed { code, message }
            }
            Err(JobError::Transient { code, message }) => Outcome::Retry {
                code,
                message,
                // Linear back-off: enough to ride out a storage hiccup without stalling.
                retry_in: self.state.config.retry_backoff
                    * u32::try_from(job.attempts).unwrap_or(1).max(1),
            },
        };
        let seconds = started.elapsed().as_secs_f64();
        let recorded = queue::finish(&self.state.db, &job.id, owner, &outcome).await?;
        if recorded && !matches!(outcome, Outcome::Retry { .. } | Outcome::Released) {
            // Whatever ended the job (its own code, a panic, a cancel), a model it trained does
            // not stay `training`.
            crate::service::store::models::settle(&self.state.db, Some(&job.id)).await?;
            // A training waiting for this preprocessing shows how far its inputs are, and may
            // be claimable now: wake this process's workers rather than wait for their poll.
            let share = crate::service::jobs::train::PREPROCESS_SHARE;
            if crate::service::store::jobs::note_dependents(&self.state.db, &job.id, share).await? {
                self.state.wake.notify_one();
            }
        }
        let label = match &outcome {
            Outcome::Succeeded(_) => "succeeded",
            Outcome::Failed { .. } => "failed",
            Outcome::Retry { .. } => "retry",
            Outcome::Cancelled => "cancelled",
            Outcome::Released => "released",
        };
        self.state.metrics.observe_job(&job.kind, label, seconds);
        if recorded {
            tracing::info!(job = %job.id, outcome = label, seconds, "job ended");
        } else {
            tracing::warn!(job = %job.id, "lease lost before the outcome was recorded");
        }
        let stored =
            crate::service::store::jobs::get(&self.state.db, &job.tenant_id, &job.id).await?;
        Ok(stored)
    }

    /// Runs claimable jobs one after another until none is left (tests, one-shot CLI use).
    /// Returns how many ran.
    pub async fn run_until_idle(&self) -> Result<usize, StoreError> {
        let owner = format!("{}/drain", self.incarnation.id);
        let mut n = 0;
        while self.run_one(&owner).await?.is_some() {
            n += 1;
        }
        Ok(n)
    }
}

/// Resolves when `shutdown` turns true (or its sender is gone); never without a receiver.
async fn stopping(shutdown: &mut Option<watch::Receiver<bool>>) {
    match shutdown {
        Some(rx) => {
            let _ = rx.wait_for(|stop| *stop).await;
        }
        None => std::future::pending::<()>().await,
    }
}

/// Aborts the task when dropped: if a worker is aborted (shutdown past its grace period), the
/// job and its lease renewal stop with it, and the lease is left to expire.
struct AbortOnDrop<T>(JoinHandle<T>);

impl<T> Drop for AbortOnDrop<T> {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Renews the lease every third of its length (sooner when progress changes, so events are
/// live), and raises the cancel flag when cancellation is requested or the lease is lost.
async fn keep_lease(
    state: AppState,
    id: String,
    owner: String,
    ctx: JobContext,
    mut done: watch::Receiver<bool>,
) {
    let lease = state.config.job_lease;
    let period = (lease / 3).max(Duration::from_millis(50));
    // Progress writes are rate-limited so a chatty job cannot flood the database.
    let min_gap = Duration::from_millis(100).min(period);
    let mut last_write = Instant::now();
    loop {
        tokio::select! {
            changed = done.changed() => {
                // The runner is gone without a word: stop renewing, let the lease expire.
                if changed.is_err() && !*done.borrow() {
                    return;
                }
            }
            _ = ctx.progress_changed.notified() => {
                let since = last_write.elapsed();
                if since < min_gap {
                    tokio::time::sleep(min_gap - since).await;
                }
            }
            _ = tokio::time::sleep(period) => {}
        }
        let (fraction, stage) = match ctx.progress.lock() {
            Ok(mut p) => {
                p.dirty = false;
                (p.fraction, p.stage.clone())
            }
            Err(_) => (0.0, None),
        };
        match queue::renew(&state.db, &id, &owner, lease, fraction, stage.as_deref()).await {
            Ok(Renewal::Held { cancel_requested }) => {
                if cancel_requested {
                    ctx.cancel.store(true, Ordering::Relaxed);
                }
            }
            Ok(Renewal::Lost) => {
                ctx.cancel.store(true, Ordering::Relaxed);
                return;
            }
            Err(e) => tracing::warn!(job = %id, error = %e, "lease renewal failed"),
        }
        last_write = Instant::now();
        if *done.borrow() {
            return;
        }
    }
}
