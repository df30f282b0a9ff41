//! The durable queue through the API: claim and success, bad-input failure without retry,
//! cancel, events, and a job left running by a dead process finished after a restart.

use std::time::{Duration, Instant};

use aorta_ssm::mesh::io::{Encoding, Format};
use aorta_ssm::service::jobs::queue;
use serde_json::Value;

use crate::helpers::{TestApp, problem, tube_bytes};

/// Uploads the test tube and queues a report job; returns (mesh id, job).
async fn queue_report(app: &TestApp) -> (String, Value) {
    let (_, mesh) = app
        .upload_ok(tube_bytes(Format::Ply, Encoding::Binary), None, "")
        .await;
    let id = mesh["id"].as_str().unwrap().to_string();
    let resp = app.post(&format!("/v1/meshes/{id}/report")).await;
    assert_eq!(resp.status(), 202);
    let job: Value = resp.json().await.unwrap();
    (id, job)
}

#[tokio::test]
async fn report_job_is_claimed_and_succeeds() {
    let app = TestApp::spawn().await;
    let (_, mesh) = app
        .upload_ok(tube_bytes(Format::Obj, Encoding::Ascii), None, "")
        .await;
    let mesh_id = mesh["id"].as_str().unwrap();
    let resp = app.post(&format!("/v1/meshes/{mesh_id}/report")).await;
    assert_eq!(resp.status(), 202);
    let location = resp.headers()["location"].to_str().unwrap().to_string();
    let job: Value = resp.json().await.unwrap();
    let job_id = job["id"].as_str().unwrap();
    assert_eq!(location, format!("/v1/jobs/{job_id}"));
    assert_eq!(job["state"], "queued");
    assert_eq!(job["kind"], "report");
    assert_eq!(job["attempts"], 0);
    for f in [
        "id",
        "kind",
        "state",
        "progress",
        "stage",
        "attempts",
        "created_at",
        "started_at",
        "finished_at",
        "error",
        "result",
    ] {
        assert!(job.get(f).is_some(), "job lacks `{f}`");
    }

    assert_eq!(app.run_pending_jobs().await, 1);
    let done = app.job(job_id).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["progress"], 1.0);
    assert_eq!(done["attempts"], 1);
    assert_eq!(done["result"]["mesh_id"], mesh_id);
    assert!(done["started_at"].is_string() && done["finished_at"].is_string());
    assert!(done["error"].is_null());
    // The recomputed report is the upload's.
    let again: Value = app
        .get(&format!("/v1/meshes/{mesh_id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(again, mesh);
    // Nothing left to run.
    assert_eq!(app.run_pending_jobs().await, 0);

    let list: Value = app
        .get("/v1/jobs?state=succeeded&kind=report")
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(list["items"].as_array().unwrap().len(), 1);
    let list: Value = app.get("/v1/jobs?state=queued").await.json().await.unwrap();
    assert_eq!(list["items"].as_array().unwrap().len(), 0);
    let p = problem(app.get("/v1/jobs?state=sleeping").await, 400).await;
    assert_eq!(p["code"], "bad_state");
    problem(
        app.post("/v1/meshes/00000000-0000-0000-0000-000000000000/report")
            .await,
        404,
    )
    .await;
    problem(
        app.get("/v1/jobs/00000000-0000-0000-0000-000000000000")
            .await,
        404,
    )
    .await;
}

#[tokio::test]
async fn bad_input_fails_once_and_is_not_retried() {
    let app = TestApp::spawn().await;
    let (mesh_id, job) = queue_report(&app).await;
    // The mesh disappears before the job runs: its input can never work.
    assert_eq!(
        app.delete(&format!("/v1/meshes/{mesh_id}")).await.status(),
        204
    );
    assert_eq!(app.run_pending_jobs().await, 1);
    let done = app.job(job["id"].as_str().unwrap()).await;
    assert_eq!(done["state"], "failed");
    assert_eq!(done["attempts"], 1);
    assert_eq!(done["error"]["code"], "mesh_not_found");
    assert!(
        done["error"]["message"]
            .as_str()
            .unwrap()
            .contains(&mesh_id)
    );
    assert_eq!(app.run_pending_jobs().await, 0, "not retried");
    let p = problem(
        app.post(&format!("/v1/jobs/{}/cancel", job["id"].as_str().unwrap()))
            .await,
        409,
    )
    .await;
    assert_eq!(p["code"], "job_finished");
}

#[tokio::test]
async fn jobs_paginate() {
    let app = TestApp::spawn().await;
    let (mesh_id, _) = queue_report(&app).await;
    for _ in 0..4 {
        app.post(&format!("/v1/meshes/{mesh_id}/report")).await;
    }
    let first: Value = app.get("/v1/jobs?limit=3").await.json().await.unwrap();
    assert_eq!(first["items"].as_array().unwrap().len(), 3);
    let c = first["next_cursor"].as_str().unwrap();
    let second: Value = app
        .get(&format!("/v1/jobs?limit=3&cursor={c}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(second["items"].as_array().unwrap().len(), 2);
    assert!(second["next_cursor"].is_null());
}

#[tokio::test]
async fn cancel_a_queued_job_and_flag_a_running_one() {
    let app = TestApp::spawn().await;
    let (mesh_id, job) = queue_report(&app).await;
    let id = job["id"].as_str().unwrap();
    let resp = app.post(&format!("/v1/jobs/{id}/cancel")).await;
    assert_eq!(resp.status(), 200);
    let cancelled: Value = resp.json().await.unwrap();
    assert_eq!(cancelled["state"], "cancelled");
    assert!(cancelled["finished_at"].is_string());
    assert_eq!(
        app.run_pending_jobs().await,
        0,
        "a cancelled job is not run"
    );
    // Cancelling again is harmless.
    assert_eq!(
        app.post(&format!("/v1/jobs/{id}/cancel")).await.status(),
        200
    );

    // A running job (claimed by some worker) is flagged; the worker stops at a checkpoint.
    let resp = app.post(&format!("/v1/meshes/{mesh_id}/report")).await;
    let job2: Value = resp.json().await.unwrap();
    let claimed = queue::claim(&app.state().db, "other-worker", Duration::from_secs(60))
        .await
        .unwrap()
        .expect("claimable");
    assert_eq!(claimed.id, job2["id"].as_str().unwrap());
    let flagged: Value = app
        .post(&format!("/v1/jobs/{}/cancel", claimed.id))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(flagged["state"], "running");
    assert_eq!(flagged["cancel_requested"], true);
    let renewal = queue::renew(
        &app.state().db,
        &claimed.id,
        "other-worker",
        Duration::from_secs(60),
        0.5,
        Some("x"),
    )
    .await
    .unwrap();
    assert_eq!(
        renewal,
        queue::Renewal::Held {
            cancel_requested: true
        }
    );
    // Another owner cannot renew or finish it.
    let foreign = queue::renew(
        &app.state().db,
        &claimed.id,
        "intruder",
        Duration::from_secs(60),
        0.9,
        None,
    )
    .await
    .unwrap();
    assert_eq!(foreign, queue::Renewal::Lost);
    assert!(
        queue::finish(
            &app.state().db,
            &claimed.id,
            "other-worker",
            &queue::Outcome::Cancelled
        )
        .await
        .unwrap()
    );
    assert_eq!(app.job(&claimed.id).await["state"], "cancelled");
}

#[tokio::test]
async fn events_stream_until_the_job_ends() {
    let app = TestApp::spawn().await;
    let (_, job) = queue_report(&app).await;
    let id = job["id"].as_str().unwrap().to_string();
    let resp = app.get(&format!("/v1/jobs/{id}/events")).await;
    assert_eq!(resp.status(), 200);
    assert!(
        resp.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/event-stream")
    );
    let reader = tokio::spawn(async move { resp.text().await.unwrap() });
    tokio::time::sleep(Duration::from_millis(300)).await;
    app.run_pending_jobs().await;
    let text = tokio::time::timeout(Duration::from_secs(10), reader)
        .await
        .expect("stream ends after the job ends")
        .unwrap();
    let states: Vec<String> = text
        .lines()
        .filter_map(|l| l.strip_prefix("data:"))
        .map(|d| {
            serde_json::from_str::<Value>(d.trim()).unwrap()["state"]
                .as_str()
                .unwrap()
                .to_string()
        })
        .collect();
    assert_eq!(states.first().map(String::as_str), Some("queued"), "{text}");
    assert_eq!(
        states.last().map(String::as_str),
        Some("succeeded"),
        "{text}"
    );
    assert!(text.contains("event: job"));
    problem(
        app.get("/v1/jobs/00000000-0000-0000-0000-000000000000/events")
            .await,
        404,
    )
    .await;
}

#[tokio::test]
async fn a_job_left_running_by_a_dead_process_is_finished_after_restart() {
    let app = TestApp::spawn_with(|c| c.job_lease = Duration::from_secs(1)).await;
    let (mesh_id, job) = queue_report(&app).await;
    let id = job["id"].as_str().unwrap().to_string();
    // A worker claims it and dies without finishing: its lease runs out.
    let claimed = queue::claim(&app.state().db, "dead-process/0", Duration::from_millis(1))
        .await
        .unwrap()
        .expect("claimable");
    assert_eq!(claimed.id, id);
    assert_eq!(app.job(&id).await["state"], "running");
    let dir = app.stop().await.expect("owns the temp dir");

    // A new server on the same data directory, with a worker of its own.
    tokio::time::sleep(Duration::from_millis(20)).await;
    let app = TestApp::spawn_in(dir.path(), |c| c.workers = 1).await;
    let deadline = Instant::now() + Duration::from_secs(20);
    let done = loop {
        let j = app.job(&id).await;
        if j["state"] == "succeeded" || j["state"] == "failed" || Instant::now() > deadline {
            break j;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["attempts"], 2, "taken over once");
    assert_eq!(done["result"]["mesh_id"], mesh_id.as_str());
    app.stop().await;
    drop(dir);
}
