//! Webhook delivery rows: one per job that asked for a `callback_url`. Durable, so a delivery
//! pending when the process dies is sent after the restart; claimed with a short lease, so
//! several processes sharing the database never send the same attempt twice.

use std::collections::HashMap;
use std::time::Duration;

use super::{Db, StoreError, now_ms};

/// Where a delivery is: `pending` (the job has not ended, or a retry is due), `delivered`
/// (a 2xx answer) or `failed` (the retry window passed).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct WebhookStatus {
    pub state: String,
    pub attempts: i64,
    pub last_status: Option<i64>,
    pub last_error: Option<String>,
}

/// A claimed delivery, as the sender needs it.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct Delivery {
    pub id: String,
    pub tenant_id: String,
    pub job_id: String,
    pub url: String,
    pub attempts: i64,
    pub first_attempt_at: Option<i64>,
    pub body: Option<String>,
}

fn ms(d: Duration) -> i64 {
    i64::try_from(d.as_millis()).unwrap_or(i64::MAX)
}

/// Adds the delivery of job `job_id` to `url` (a URL already checked against the SSRF rules).
pub async fn insert(
    db: &Db,
    tenant: &str,
    job_id: &str,
    url: &str,
) -> Result<WebhookStatus, StoreError> {
    insert_in(&db.pool, tenant, job_id, url).await
}

/// As [`insert`], on any executor (a transaction's connection).
pub async fn insert_in<'c, E>(
    ex: E,
    tenant: &str,
    job_id: &str,
    url: &str,
) -> Result<WebhookStatus, StoreError>
where
    E: sqlx::Executor<'c, Database = sqlx::Any>,
{
    let now = now_ms();
    sqlx::query(
        "INSERT INTO webhook_deliveries (id, tenant_id, job_id, url, state, next_attempt_at, \
         created_at, updated_at) VALUES ($1, $2, $3, $4, 'pending', $5, $5, $5)",
    )
    .bind(uuid::Uuid::new_v4().to_string())
    .bind(tenant)
    .bind(job_id)
    .bind(url)
    .bind(now)
    .execute(ex)
    .await?;
    Ok(WebhookStatus {
        state: "pending".into(),
        attempts: 0,
        last_status: None,
        last_error: None,
    })
}

/// The deliveries of the tenant's jobs `ids`, by job id.
pub async fn for_jobs(
    db: &Db,
    tenant: &str,
    ids: &[&str],
) -> Result<HashMap<String, WebhookStatus>, StoreError> {
    let mut out = HashMap::new();
    if ids.is_empty() {
        return Ok(out);
    }
    // A page holds at most 200 jobs: one bound parameter each stays far below SQLite's limit.
    let marks: Vec<String> = (0..ids.len()).map(|i| format!("${}", i + 2)).collect();
    let sql = format!(
        "SELECT job_id, state, attempts, last_status, last_error FROM webhook_deliveries \
         WHERE tenant_id = $1 AND job_id IN ({})",
        marks.join(", ")
    );
    let mut q = sqlx::query_as::<_, (String, String, i64, Option<i64>, Option<String>)>(
        sqlx::AssertSqlSafe(sql),
    )
    .bind(tenant);
    for id in ids {
        q = q.bind(*id);
    }
    for (job_id, state, attempts, last_status, last_error) in q.fetch_all(&db.pool).await? {
        out.insert(
            job_id,
            WebhookStatus {
                state,
                attempts,
                last_status,
                last_error,
            },
        );
    }
    Ok(out)
}

/// Claims one due delivery of an ended job for `lease`: pending, its next attempt due, and not
/// leased by another sender. `None` when nothing is due.
pub async fn claim_due(db: &Db, lease: Duration) -> Result<Option<Delivery>, StoreError> {
    let now = now_ms();
    // The outer conditions repeat the lease test: a claimer that waited on the row re-checks
    // it against the committed version (PostgreSQL), so two senders never both win it.
    let lock = db.skip_locked(Some("d"));
    let row: Option<Delivery> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "UPDATE webhook_deliveries SET lease_expires_at = $1, updated_at = $2 \
         WHERE id = (SELECT d.id FROM webhook_deliveries d \
             JOIN jobs j ON j.id = d.job_id AND j.tenant_id = d.tenant_id \
             WHERE d.state = 'pending' AND d.next_attempt_at <= $2 \
               AND (d.lease_expires_at IS NULL OR d.lease_expires_at < $2) \
               AND j.state IN ('succeeded', 'failed', 'cancelled') \
             ORDER BY d.next_attempt_at, d.id LIMIT 1{lock}) \
           AND state = 'pending' AND (lease_expires_at IS NULL OR lease_expires_at < $2) \
         RETURNING id, tenant_id, job_id, url, attempts, first_attempt_at, body"
    )))
    .bind(now.saturating_add(ms(lease)))
    .bind(now)
    .fetch_optional(&db.pool)
    .await?;
    Ok(row)
}

/// Fixes the body (and the time of the first attempt) before the first attempt, so every retry
/// sends, and signs, the same bytes.
pub async fn set_body(db: &Db, id: &str, body: &str, at: i64) -> Result<(), StoreError> {
    sqlx::query(
        "UPDATE webhook_deliveries SET body = $1, first_attempt_at = $2 WHERE id = $3 \
         AND body IS NULL",
    )
    .bind(body)
    .bind(at)
    .bind(id)
    .execute(&db.pool)
    .await?;
    Ok(())
}

/// What one attempt gave.
#[derive(Debug, Clone, PartialEq)]
pub enum Attempt {
    Delivered {
        status: i64,
    },
    /// Not delivered; `retry_at` is the next attempt, or `None` when the window is over.
    Failed {
        status: Option<i64>,
        error: String,
        retry_at: Option<i64>,
    },
}

/// Records an attempt and releases the lease.
pub async fn record(db: &Db, id: &str, attempt: &Attempt) -> Result<(), StoreError> {
    let now = now_ms();
    let (state, status, error, next) = match attempt {
        Attempt::Delivered { status } => ("delivered", Some(*status), None, now),
        Attempt::Failed {
            status,
            error,
            retry_at,
        } => (
            if retry_at.is_some() {
                "pending"
            } else {
                "failed"
            },
            *status,
            Some(error.as_str()),
            retry_at.unwrap_or(now),
        ),
    };
    sqlx::query(
        "UPDATE webhook_deliveries SET state = $1, attempts = attempts + 1, last_status = $2, \
         last_error = $3, next_attempt_at = $4, lease_expires_at = NULL, updated_at = $5 \
         WHERE id = $6",
    )
    .bind(state)
    .bind(status)
    .bind(error)
    .bind(next)
    .bind(now)
    .bind(id)
    .execute(&db.pool)
    .await?;
    Ok(())
}
