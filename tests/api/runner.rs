//! The runner with job kinds made for the test: transient failures retry up to max_attempts,
//! a panic is a failed attempt (the worker survives), and a running job stops at a checkpoint
//! when cancelled, with its progress visible meanwhile.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use aorta_ssm::service::jobs::{Job, JobContext, JobError, JobRegistry, Runner};
use aorta_ssm::service::store;
use serde_json::{Value, json};

use crate::helpers::TestApp;

/// Fails transiently until it has been called `succeed_on` times.
struct Flaky {
    calls: Arc<AtomicUsize>,
    succeed_on: usize,
}

impl Job for Flaky {
    const KIND: &'static str = "flaky";
    type Payload = Value;
    async fn run(&self, _ctx: JobContext, _payload: Value) -> Result<Value, JobError> {
        let n = self.calls.fetch_add(1, Ordering::SeqCst) + 1;
        if n >= self.succeed_on {
            Ok(json!({ "calls": n }))
        } else {
            Err(JobError::transient("storage", format!("hiccup {n}")))
        }
    }
}

struct Panics;

impl Job for Panics {
    const KIND: &'static str = "panics";
    type Payload = Value;
    async fn run(&self, _ctx: JobContext, _payload: Value) -> Result<Value, JobError> {
        panic!("a bug in a job kind");
    }
}

/// Reports progress and checks for cancellation until cancelled (or 10 s).
struct Sleepy;

impl Job for Sleepy {
    const KIND: &'static str = "sleepy";
    type Payload = Value;
    async fn run(&self, ctx: JobContext, _payload: Value) -> Result<Value, JobError> {
        for i in 0..500 {
            ctx.progress(f64::from(i) / 500.0, "napping");
            ctx.checkpoint()?;
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        Ok(json!({}))
    }
}

fn runner(app: &TestApp, registry: JobRegistry) -> Runner {
    let mut state = app.state().clone();
    state.jobs = Arc::new(registry);
    Runner::new(state)
}

async fn insert(app: &TestApp, kind: &str) -> String {
    store::jobs::insert(&app.state().db, "default", kind, &json!({}), 3)
        .await
        .unwrap()
        .id
}

async fn drain_for(runner: &Runner, total: Duration) {
    let end = Instant::now() + total;
    while Instant::now() < end {
        runner.run_until_idle().await.unwrap();
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test]
async fn transient_failures_retry_until_success() {
    let app = TestApp::spawn_with(|c| c.retry_backoff = Duration::from_millis(20)).await;
    let calls = Arc::new(AtomicUsize::new(0));
    let r = runner(
        &app,
        JobRegistry::default().with(Flaky {
            calls: calls.clone(),
            succeed_on: 3,
        }),
    );
    let id = insert(&app, "flaky").await;
    drain_for(&r, Duration::from_millis(400)).await;
    let job = app.job(&id).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 3);
    assert_eq!(job["result"]["calls"], 3);
    assert!(job["error"].is_null(), "a success clears the last error");
    assert_eq!(calls.load(Ordering::SeqCst), 3);
}

#[tokio::test]
async fn transient_failures_stop_at_max_attempts() {
    let app = TestApp::spawn_with(|c| c.retry_backoff = Duration::from_millis(20)).await;
    let calls = Arc::new(AtomicUsize::new(0));
    let r = runner(
        &app,
        JobRegistry::default().with(Flaky {
            calls: calls.clone(),
            succeed_on: 99,
        }),
    );
    let id = insert(&app, "flaky").await;
    drain_for(&r, Duration::from_millis(400)).await;
    let job = app.job(&id).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert_eq!(job["attempts"], 3);
    assert_eq!(job["error"]["code"], "storage");
    assert_eq!(calls.load(Ordering::SeqCst), 3);
}

#[tokio::test]
async fn a_panicking_job_fails_and_the_worker_survives() {
    let app = TestApp::spawn_with(|c| {
        c.retry_backoff = Duration::from_millis(10);
        c.job_max_attempts = 1;
    })
    .await;
    let r = runner(&app, JobRegistry::standard().with(Panics));
    let id = store::jobs::insert(&app.state().db, "default", "panics", &json!({}), 1)
        .await
        .unwrap()
        .id;
    let unknown = insert(&app, "no-such-kind").await;
    assert_eq!(r.run_until_idle().await.unwrap(), 2);
    let job = app.job(&id).await;
    assert_eq!(job["state"], "failed");
    assert_eq!(job["error"]["code"], "internal");
    let job = app.job(&unknown).await;
    assert_eq!(job["state"], "failed");
    assert_eq!(job["attempts"], 1);
    assert_eq!(job["error"]["code"], "unknown_kind");
    app.assert_alive().await;
}

#[tokio::test]
async fn cancelling_a_running_job_stops_it_at_a_checkpoint() {
    let app = TestApp::spawn_with(|c| c.job_lease = Duration::from_millis(300)).await;
    let r = runner(&app, JobRegistry::default().with(Sleepy));
    let id = insert(&app, "sleepy").await;
    let worker = tokio::spawn(async move { r.run_until_idle().await.unwrap() });
    // Progress becomes visible while it runs.
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let job = app.job(&id).await;
        if job["state"] == "running" && job["progress"].as_f64().unwrap() > 0.0 {
            assert_eq!(job["stage"], "napping");
            break;
        }
        assert!(Instant::now() < deadline, "no progress seen: {job}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Follow it as events while it runs.
    let events = app.get(&format!("/v1/jobs/{id}/events")).await;
    let events = tokio::spawn(async move { events.text().await.unwrap() });
    tokio::time::sleep(Duration::from_millis(400)).await;
    let resp = app.post(&format!("/v1/jobs/{id}/cancel")).await;
    assert_eq!(resp.status(), 200);
    let started = Instant::now();
    tokio::time::timeout(Duration::from_secs(5), worker)
        .await
        .expect("the job stops")
        .unwrap();
    assert!(started.elapsed() < Duration::from_secs(2));
    let job = app.job(&id).await;
    assert_eq!(job["state"], "cancelled", "{job}");
    assert_eq!(job["attempts"], 1);
    let text = tokio::time::timeout(Duration::from_secs(5), events)
        .await
        .expect("the event stream ends with the job")
        .unwrap();
    let jobs: Vec<Value> = text
        .lines()
        .filter_map(|l| l.strip_prefix("data:"))
        .map(|d| serde_json::from_str(d.trim()).unwrap())
        .collect();
    assert!(jobs.len() >= 2, "progress events while running: {text}");
    let progress: Vec<f64> = jobs
        .iter()
        .map(|j| j["progress"].as_f64().unwrap())
        .collect();
    assert!(progress.windows(2).all(|w| w[0] <= w[1]), "{progress:?}");
    assert_eq!(jobs.last().unwrap()["state"], "cancelled");
}

/// Sleeps without a checkpoint: only aborting stops it.
struct Stubborn;

impl Job for Stubborn {
    const KIND: &'static str = "stubborn";
    type Payload = Value;
    async fn run(&self, ctx: JobContext, _payload: Value) -> Result<Value, JobError> {
        ctx.progress(0.5, "napping");
        tokio::time::sleep(Duration::from_secs(20)).await;
        Ok(json!({}))
    }
}

/// A server whose own worker runs `kind`, shut down while the job runs.
async fn shut_down_mid_job(
    dir: &std::path::Path,
    kind: &str,
    lease: Duration,
) -> (String, Duration) {
    let mut config = crate::helpers::test_config(dir);
    config.bind = "127.0.0.1:0".parse().unwrap();
    config.workers = 1;
    config.poll_interval = Duration::from_millis(20);
    config.job_lease = lease;
    config.shutdown_grace = Duration::from_millis(300);
    let registry = JobRegistry::default().with(Sleepy).with(Stubborn);
    let server = aorta_ssm::service::Server::start_with_jobs(config, registry)
        .await
        .unwrap();
    let id = store::jobs::insert(&server.state.db, "default", kind, &json!({}), 3)
        .await
        .unwrap()
        .id;
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let job = store::jobs::get(&server.state.db, "default", &id)
            .await
            .unwrap()
            .unwrap();
        if job.progress > 0.0 {
            break;
        }
        assert!(Instant::now() < deadline, "the job did not start");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let started = Instant::now();
    server.shutdown().await;
    (id, started.elapsed())
}

#[tokio::test]
async fn shutdown_releases_a_running_job_at_its_checkpoint_for_the_next_worker_at_once() {
    let dir = tempfile::tempdir().unwrap();
    // A long lease: nothing below waits for it.
    let (id, took) = shut_down_mid_job(dir.path(), "sleepy", Duration::from_secs(60)).await;
    assert!(took < Duration::from_secs(2), "shutdown took {took:?}");
    let app = TestApp::spawn_in(dir.path(), |_| {}).await;
    let job = app.job(&id).await;
    assert_eq!(job["state"], "queued", "handed back: {job}");
    assert_eq!(
        job["attempts"], 0,
        "the interrupted run is not counted: {job}"
    );
    assert!(job["progress"].as_f64().unwrap() > 0.0);
    let claimed =
        aorta_ssm::service::jobs::queue::claim(&app.state().db, "next", Duration::from_secs(5))
            .await
            .unwrap()
            .expect("claimable at once");
    assert_eq!(claimed.id, id);
    assert_eq!(claimed.attempts, 1);
}

#[tokio::test]
async fn shutdown_past_the_grace_period_aborts_the_job_and_expires_its_lease() {
    let dir = tempfile::tempdir().unwrap();
    let (id, took) = shut_down_mid_job(dir.path(), "stubborn", Duration::from_secs(60)).await;
    assert!(
        took < Duration::from_secs(2),
        "shutdown waits only the grace period: {took:?}"
    );
    let app = TestApp::spawn_in(dir.path(), |_| {}).await;
    let job = app.job(&id).await;
    assert_eq!(job["state"], "running", "aborted, not ended: {job}");
    // The 60 s lease was expired when the job was aborted: the next worker takes it now.
    let claimed =
        aorta_ssm::service::jobs::queue::claim(&app.state().db, "next", Duration::from_secs(5))
            .await
            .unwrap()
            .expect("the aborted job's lease was expired");
    assert_eq!(claimed.id, id);
    assert_eq!(claimed.attempts, 2);
}
