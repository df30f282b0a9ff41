//! The worker's side of the queue: claim a job atomically, renew its lease while it runs, and
//! record how it ended. Every write after the claim is conditional on still holding the lease,
//! so a worker that lost its lease (paused, partitioned) cannot overwrite the new owner's work.
//!
//! One statement claims: `UPDATE jobs SET ... WHERE id = (SELECT id FROM jobs WHERE
//! <claimable> ORDER BY created_at, id LIMIT 1 [FOR UPDATE SKIP LOCKED]) RETURNING ...`. A job
//! with dependencies (`job_deps`: a training waits for its meshes' preprocessing) is claimable
//! only once all of them have ended. SQLite
//! serialises writers, so the statement is atomic as it is; on PostgreSQL the subquery takes
//! the row lock with `SKIP LOCKED`, so concurrent claimers in any number of processes skip each
//! other's rows instead of queueing behind them or claiming the same one.
//!
//! The lease rule: a running job whose lease expired (its worker died or hangs) is claimable
//! again while attempts remain, and fails with `lease_expired` once they are used up. A worker
//! process that is known dead (`incarnation.rs`: same host, its pid gone) has its leases
//! expired at once, so a restarted process does not wait them out; a process stopped by
//! SIGTERM hands its running jobs back (`release`) without spending an attempt.

use std::time::Duration;

use crate::service::store::jobs::{COLUMNS, JobRecord, JobRow, decode_row};
use crate::service::store::{Db, StoreError, now_ms};

fn ms(d: Duration) -> i64 {
    i64::try_from(d.as_millis()).unwrap_or(i64::MAX)
}

/// Claims the oldest claimable job for `owner` with a lease of `lease`: a queued job whose
/// back-off has passed, or a running one whose lease expired (its worker died). Increments
/// `attempts`. `None` when there is nothing to do.
pub async fn claim(db: &Db, owner: &str, lease: Duration) -> Result<Option<JobRecord>, StoreError> {
    let now = now_ms();
    // A job whose worker keeps dying must not loop forever: once its attempts are used up, an
    // expired lease fails it instead of handing it out again.
    let expired = sqlx::query(
        "UPDATE jobs SET state = 'failed', error_code = 'lease_expired', \
         error_message = 'the worker running this job stopped responding on every attempt', \
         finished_at = $1, updated_at = $1, lease_owner = NULL, lease_expires_at = NULL \
         WHERE state = 'running' AND lease_expires_at < $1 AND attempts >= max_attempts",
    )
    .bind(now)
    .execute(&db.pool)
    .await?;
    if expired.rows_affected() > 0 {
        crate::service::store::models::settle(db, None).await?;
    }
    // The outer conditions repeat the claimable test, so a claimer that waited on the row (it
    // cannot with SKIP LOCKED, but an operator's own UPDATE may hold it) re-checks the
    // committed version and never takes a job another worker just claimed.
    let lock = db.skip_locked(None);
    let row: Option<JobRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "UPDATE jobs SET state = 'running', lease_owner = $1, worker_id = $1, \
         lease_expires_at = $2, attempts = attempts + 1, started_at = COALESCE(started_at, $3), \
         updated_at = $3 \
         WHERE id = (SELECT id FROM jobs WHERE {CLAIMABLE} \
           ORDER BY created_at, id LIMIT 1{lock}) \
         AND {CLAIMABLE} \
         RETURNING {COLUMNS}"
    )))
    .bind(owner)
    .bind(now.saturating_add(ms(lease)))
    .bind(now)
    .fetch_optional(&db.pool)
    .await?;
    row.map(decode_row).transpose()
}

/// A job a worker may take at time `$3`: queued with its back-off passed and every job it
/// depends on ended (`job_deps`; `jobs.id` is the candidate row, the inner table is aliased),
/// or running on an expired lease with attempts left.
const CLAIMABLE: &str = "((state = 'queued' AND run_after <= $3 AND NOT EXISTS (\
      SELECT 1 FROM job_deps d JOIN jobs p ON p.id = d.depends_on \
      WHERE d.job_id = jobs.id AND p.state IN ('queued', 'running'))) \
    OR (state = 'running' AND lease_expires_at < $3 AND attempts < max_attempts))";

/// What a lease renewal learned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Renewal {
    /// Still ours; `cancel_requested` as stored.
    Held { cancel_requested: bool },
    /// Another worker holds it now, or it was finished or cancelled elsewhere.
    Lost,
}

/// Extends the lease and writes the latest progress.
pub async fn renew(
    db: &Db,
    id: &str,
    owner: &str,
    lease: Duration,
    progress: f64,
    stage: Option<&str>,
) -> Result<Renewal, StoreError> {
    let now = now_ms();
    let row: Option<(i64,)> = sqlx::query_as(
        "UPDATE jobs SET lease_expires_at = $1, progress = $2, stage = COALESCE($3, stage), \
         updated_at = $4 WHERE id = $5 AND lease_owner = $6 AND state = 'running' \
         RETURNING cancel_requested",
    )
    .bind(now.saturating_add(ms(lease)))
    .bind(progress)
    .bind(stage)
    .bind(now)
    .bind(id)
    .bind(owner)
    .fetch_optional(&db.pool)
    .await?;
    Ok(match row {
        Some((flag,)) => Renewal::Held {
            cancel_requested: flag != 0,
        },
        None => Renewal::Lost,
    })
}

/// How a run ended, as the queue records it.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Succeeded(serde_json::Value),
    /// Terminal failure: bad input, or attempts used up.
    Failed {
        code: String,
        message: String,
    },
    /// Back to the queue, claimable again after `retry_in`.
    Retry {
        code: String,
        message: String,
        retry_in: Duration,
    },
    Cancelled,
    /// Interrupted by the worker's shutdown: back to the queue at once, the run not counted
    /// (`release`); recorded as `Cancelled` when a cancel request arrived meanwhile.
    Released,
}

/// Records the outcome if `owner` still holds the lease; returns whether it did.
pub async fn finish(db: &Db, id: &str, owner: &str, outcome: &Outcome) -> Result<bool, StoreError> {
    let now = now_ms();
    let q = match outcome {
        Outcome::Succeeded(result) => sqlx::query(
            "UPDATE jobs SET state = 'succeeded', progress = 1, result = $1, error_code = NULL, \
             error_message = NULL, finished_at = $2, updated_at = $2, lease_owner = NULL, \
             lease_expires_at = NULL WHERE id = $3 AND lease_owner = $4 AND state = 'running'",
        )
        .bind(result.to_string())
        .bind(now)
        .bind(id)
        .bind(owner),
        Outcome::Failed { code, message } => sqlx::query(
            "UPDATE jobs SET state = 'failed', error_code = $1, error_message = $2, \
             finished_at = $3, updated_at = $3, lease_owner = NULL, lease_expires_at = NULL \
             WHERE id = $4 AND lease_owner = $5 AND state = 'running'",
        )
        .bind(code)
        .bind(message)
        .bind(now)
        .bind(id)
        .bind(owner),
        Outcome::Retry {
            code,
            message,
            retry_in,
        } => sqlx::query(
            "UPDATE jobs SET state = 'queued', error_code = $1, error_message = $2, \
             run_after = $3, updated_at = $4, lease_owner = NULL, lease_expires_at = NULL \
             WHERE id = $5 AND lease_owner = $6 AND state = 'running'",
        )
        .bind(code)
        .bind(message)
        .bind(now.saturating_add(ms(*retry_in)))
        .bind(now)
        .bind(id)
        .bind(owner),
        Outcome::Released => {
            if release(db, id, owner).await? {
                return Ok(true);
            }
            return Box::pin(finish(db, id, owner, &Outcome::Cancelled)).await;
        }
        Outcome::Cancelled => sqlx::query(
            "UPDATE jobs SET state = 'cancelled', finished_at = $1, updated_at = $1, \
             lease_owner = NULL, lease_expires_at = NULL \
             WHERE id = $2 AND lease_owner = $3 AND state = 'running'",
        )
        .bind(now)
        .bind(id)
        .bind(owner),
    };
    Ok(q.execute(&db.pool).await?.rows_affected() == 1)
}

/// Hands a running job back to the queue, claimable at once by any worker, when `owner` still
/// holds it and no cancellation was asked for (SIGTERM: the process stops, the job does not).
/// The interrupted run does not count as an attempt. Returns whether it was released; `false`
/// when the lease was lost or a cancel request is pending (the caller records the cancel).
pub async fn release(db: &Db, id: &str, owner: &str) -> Result<bool, StoreError> {
    let now = now_ms();
    let done = sqlx::query(
        "UPDATE jobs SET state = 'queued', run_after = $1, updated_at = $1, \
         attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END, \
         lease_owner = NULL, lease_expires_at = NULL \
         WHERE id = $2 AND lease_owner = $3 AND state = 'running' AND cancel_requested = 0",
    )
    .bind(now)
    .bind(id)
    .bind(owner)
    .execute(&db.pool)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// Expires at once every lease held by the workers of process incarnation `incarnation`
/// (owners `<incarnation>/<n>`), known dead: its jobs become claimable now instead of when
/// their leases run out (or fail, by the lease rule, when their attempts are used up).
/// Returns how many leases were expired.
pub async fn expire_incarnation(db: &Db, incarnation: &str) -> Result<u64, StoreError> {
    let now = now_ms();
    let done = sqlx::query(
        "UPDATE jobs SET lease_expires_at = $1, updated_at = $2 \
         WHERE state = 'running' AND lease_owner LIKE $3 AND lease_expires_at >= $2",
    )
    .bind(now - 1)
    .bind(now)
    .bind(format!("{incarnation}/%"))
    .execute(&db.pool)
    .await?;
    Ok(done.rows_affected())
}

/// Jobs waiting to be claimed (metrics).
pub async fn depth(db: &Db) -> Result<i64, StoreError> {
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE state = 'queued'")
        .fetch_one(&db.pool)
        .await?;
    Ok(n)
}
