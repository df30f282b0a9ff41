//! States always end (issue 12 item 3), as a property: random sequences of create, cancel,
//! delete, run, panic, lost lease and restart against one server and its store. After every
//! step a model is `training` only while its job is queued or running, a ready model has its
//! blob and a deleted one none, no job is left `running` without a lease, and `/ready` is 200.

use std::sync::Arc;
use std::time::Duration;

use aorta_ssm::mesh::io::{self, Encoding, Format};
use aorta_ssm::service::jobs::{self, Job, JobContext, JobError, JobRegistry, Runner};
use aorta_ssm::service::store::{self, jobs::JobState, models::ModelStatus};
use proptest::prelude::*;
use serde_json::{Value, json};

use crate::helpers::TestApp;

#[derive(Debug, Clone)]
enum Op {
    Create,
    Cancel(usize),
    Delete(usize),
    /// One job to its end with the real job kinds.
    Run,
    /// One job with a `train` that panics.
    Panic,
    /// A worker claims the next job and dies: its lease lapses at once.
    LoseLease,
    Restart,
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        3 => Just(Op::Create),
        2 => (0usize..8).prop_map(Op::Cancel),
        2 => (0usize..8).prop_map(Op::Delete),
        2 => Just(Op::Run),
        1 => Just(Op::Panic),
        1 => Just(Op::LoseLease),
        1 => Just(Op::Restart),
    ]
}

struct PanickingTrain;

impl Job for PanickingTrain {
    const KIND: &'static str = "train";
    type Payload = Value;
    async fn run(&self, ctx: JobContext, _payload: Value) -> Result<Value, JobError> {
        jobs::blocking(&ctx, "training", || -> Result<Value, JobError> {
            panic!("a bug in training")
        })
        .await
    }
}

/// Every model created so far: (model id, job id, deleted).
type Created = Vec<(String, String, bool)>;

async fn spawn(dir: &std::path::Path) -> TestApp {
    TestApp::spawn_in(dir, |c| {
        c.retry_backoff = Duration::from_millis(1);
        c.job_lease = Duration::from_millis(200);
    })
    .await
}

async fn check_invariants(app: &TestApp, created: &Created) {
    assert_eq!(app.get("/ready").await.status(), 200);
    let st = app.state();
    let page = store::models::list(&st.db, "default", 200, None)
        .await
        .unwrap();
    for m in &page.items {
        let job = store::jobs::get(&st.db, "default", &m.job_id)
            .await
            .unwrap();
        let job_state = job.as_ref().map(|j| j.state);
        match m.status {
            ModelStatus::Training => assert!(
                matches!(job_state, Some(JobState::Queued | JobState::Running)),
                "model {} training with its job {job_state:?}",
                m.id
            ),
            ModelStatus::Ready => assert!(
                st.blobs
                    .get(&store::models::model_key(&m.id))
                    .await
                    .unwrap()
                    .is_some(),
                "ready model {} without its blob",
                m.id
            ),
            ModelStatus::Failed => assert!(m.error.is_some(), "failed without a reason"),
        }
    }
    for (id, _, deleted) in created {
        if *deleted {
            assert!(
                store::models::get(&st.db, "default", id)
                    .await
                    .unwrap()
                    .is_none()
            );
            assert!(
                st.blobs
                    .get(&store::models::model_key(id))
                    .await
                    .unwrap()
                    .is_none(),
                "deleted model {id} left its blob"
            );
        }
    }
    let jobs = store::jobs::list(&st.db, "default", &Default::default(), 200, None)
        .await
        .unwrap();
    for j in &jobs.items {
        if j.state == JobState::Running {
            assert!(
                j.lease_owner.is_some(),
                "job {} running without a lease",
                j.id
            );
        }
    }
}

#[test]
fn random_create_cancel_delete_restart_sequences_keep_the_store_consistent() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let config = ProptestConfig {
        cases: 12,
        ..ProptestConfig::default()
    };
    proptest!(config, |(ops in proptest::collection::vec(op(), 1..14))| {
        rt.block_on(async {
            let dir = tempfile::tempdir().unwrap();
            let mut app = spawn(dir.path()).await;
            let mut meshes = Vec::new();
            for n in [10, 11, 12] {
                let bytes = io::write(&crate::helpers::tube(n, 4), Format::Obj, Encoding::Ascii);
                let (_, m) = app.upload_ok(bytes, Some("model/obj"), "").await;
                meshes.push(m["id"].as_str().unwrap().to_string());
            }
            let mut created: Created = Vec::new();
            for op in &ops {
                match op {
                    Op::Create => {
                        let resp = app
                            .client
                            .post(app.url("/v1/models"))
                            .json(&json!({"name": "p", "mesh_ids": meshes,
                                          "correspondence": {"method": "none", "landmarks": 9}}))
                            .send()
                            .await
                            .unwrap();
                        assert_eq!(resp.status(), 202);
                        let v: Value = resp.json().await.unwrap();
                        created.push((
                            v["model"]["id"].as_str().unwrap().to_string(),
                            v["job"]["id"].as_str().unwrap().to_string(),
                            false,
                        ));
                    }
                    Op::Cancel(i) if !created.is_empty() => {
                        let (_, job, _) = &created[i % created.len()];
                        let s = app.post(&format!("/v1/jobs/{job}/cancel")).await.status();
                        assert!(s.is_success() || s == 409, "{s}");
                    }
                    Op::Delete(i) if !created.is_empty() => {
                        let k = i % created.len();
                        let s = app.delete(&format!("/v1/models/{}", created[k].0)).await.status();
                        assert!(s == 204 || (s == 404 && created[k].2), "{s}");
                        created[k].2 = true;
                    }
                    Op::Cancel(_) | Op::Delete(_) => {}
                    Op::Run => {
                        Runner::new(app.state().clone()).run_one("prop").await.unwrap();
                    }
                    Op::Panic => {
                        let mut state = app.state().clone();
                        state.jobs = Arc::new(JobRegistry::standard().with(PanickingTrain));
                        Runner::new(state).run_one("prop-panic").await.unwrap();
                    }
                    Op::LoseLease => {
                        jobs::queue::claim(&app.state().db, "ghost", Duration::from_millis(1))
                            .await
                            .unwrap();
                        tokio::time::sleep(Duration::from_millis(5)).await;
                    }
                    Op::Restart => {
                        app.stop().await;
                        app = spawn(dir.path()).await;
                    }
                }
                check_invariants(&app, &created).await;
            }
            // Drained, everything has ended: no model is left training.
            let runner = Runner::new(app.state().clone());
            for _ in 0..20 {
                tokio::time::sleep(Duration::from_millis(5)).await;
                runner.run_until_idle().await.unwrap();
            }
            check_invariants(&app, &created).await;
            let page = store::models::list(&app.state().db, "default", 200, None).await.unwrap();
            for m in &page.items {
                assert_ne!(m.status, ModelStatus::Training, "{} never ended", m.id);
            }
            app.stop().await;
        });
    });
}
