//! The worker's side of the queue: claim a job atomically, renew its lease while it runs, and
//! record how it ended. Every write after the claim is conditional on still holding the lease,
//! so a worker that lost its lease (paused, partitioned) cannot overwrite the new owner's work.
//!
//! SQLite serialises writers, so one `UPDATE ... WHERE id = (SELECT ... LIMIT 1) RETURNING`
//! claims atomically. The PostgreSQL variant, to sit beside it, is the same statement with
//! `FOR UPDATE SKIP LOCKED` in the subquery so concurrent claimers skip each other's rows:
//! `UPDATE jobs SET ... WHERE id = (SELECT id FROM jobs WHERE <claimable> ORDER BY created_at,
//! id LIMIT 1 FOR UPDATE SKIP LOCKED) RETURNING ...`.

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
    let row: Option<JobRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "UPDATE jobs SET state = 'running', lease_owner = $1, lease_expires_at = $2, \
         attempts = attempts + 1, started_at = COALESCE(started_at, $3), updated_at = $3 \
         WHERE id = (SELECT id FROM jobs WHERE \
             (state = 'queued' AND run_after <= $3) \
             OR (state = 'running' AND lease_expires_at < $3 AND attempts < max_attempts) \
           ORDER BY created_at, id LIMIT 1) \
         RETURNING {COLUMNS}"
    )))
    .bind(owner)
    .bind(now.saturating_add(ms(lease)))
    .bind(now)
    .fetch_optional(&db.pool)
    .await?;
    row.map(decode_row).transpose()
}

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
    let row: Option<(bool,)> = sqlx::query_as(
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
        Some((cancel_requested,)) => Renewal::Held { cancel_requested },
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

/// Jobs waiting to be claimed (metrics).
pub async fn depth(db: &Db) -> Result<i64, StoreError> {
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE state = 'queued'")
        .fetch_one(&db.pool)
        .await?;
    Ok(n)
}
