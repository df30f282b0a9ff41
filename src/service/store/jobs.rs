//! Job rows for the API: enqueue, read, list, cancel, count. Claiming and leases (the worker's
//! side) live in `jobs/queue.rs`.

use super::{Cursor, Db, Page, StoreError, now_ms};

/// Where a job is in its life. Terminal: succeeded, failed, cancelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobState {
    pub const ALL: [JobState; 5] = [
        JobState::Queued,
        JobState::Running,
        JobState::Succeeded,
        JobState::Failed,
        JobState::Cancelled,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Succeeded => "succeeded",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }

    pub fn parse(s: &str) -> Option<JobState> {
        JobState::ALL.into_iter().find(|st| st.as_str() == s)
    }

    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            JobState::Succeeded | JobState::Failed | JobState::Cancelled
        )
    }
}

/// A job as stored. Times in ms since the epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRecord {
    pub id: String,
    pub tenant_id: String,
    pub kind: String,
    pub state: JobState,
    pub progress: f64,
    pub stage: Option<String>,
    pub attempts: i64,
    pub max_attempts: i64,
    pub payload: serde_json::Value,
    pub result: Option<serde_json::Value>,
    pub error_code: Option<String>,
    pub error_message: Option<String>,
    pub cancel_requested: bool,
    pub lease_owner: Option<String>,
    pub lease_expires_at: Option<i64>,
    /// The lease owner of the latest run (`<process incarnation>/<worker>`), kept after it ends.
    pub worker_id: Option<String>,
    pub created_at: i64,
    pub started_at: Option<i64>,
    pub finished_at: Option<i64>,
    pub updated_at: i64,
    /// The delivery of its `callback_url`, when it has one (filled by `get` and `list`).
    pub webhook: Option<super::webhooks::WebhookStatus>,
    /// The jobs it waits for (filled by `get` and `list`): a training's preprocessing.
    pub depends_on: Vec<String>,
}

#[derive(sqlx::FromRow)]
pub(crate) struct JobRow {
    id: String,
    tenant_id: String,
    kind: String,
    state: String,
    progress: f64,
    stage: Option<String>,
    attempts: i64,
    max_attempts: i64,
    payload: String,
    result: Option<String>,
    error_code: Option<String>,
    error_message: Option<String>,
    /// 0/1 (an integer on both backends, so one row type decodes either).
    cancel_requested: i64,
    lease_owner: Option<String>,
    lease_expires_at: Option<i64>,
    worker_id: Option<String>,
    created_at: i64,
    started_at: Option<i64>,
    finished_at: Option<i64>,
    updated_at: i64,
}

pub(crate) const COLUMNS: &str = "id, tenant_id, kind, state, progress, stage, attempts, \
    max_attempts, payload, result, error_code, error_message, cancel_requested, lease_owner, \
    lease_expires_at, worker_id, created_at, started_at, finished_at, updated_at";

impl TryFrom<JobRow> for JobRecord {
    type Error = StoreError;
    fn try_from(r: JobRow) -> Result<Self, StoreError> {
        let corrupt = |what: &str, e: &dyn std::fmt::Display| {
            StoreError::Corrupt(format!("job {} {what}: {e}", r.id))
        };
        let state = JobState::parse(&r.state).ok_or_else(|| corrupt("state", &r.state))?;
        let payload = serde_json::from_str(&r.payload).map_err(|e| corrupt("payload", &e))?;
        let result = match &r.result {
            Some(s) => Some(serde_json::from_str(s).map_err(|e| corrupt("result", &e))?),
            None => None,
        };
        Ok(JobRecord {
            id: r.id,
            tenant_id: r.tenant_id,
            kind: r.kind,
            state,
            progress: r.progress,
            stage: r.stage,
            attempts: r.attempts,
            max_attempts: r.max_attempts,
            payload,
            result,
            error_code: r.error_code,
            error_message: r.error_message,
            cancel_requested: r.cancel_requested != 0,
            lease_owner: r.lease_owner,
            lease_expires_at: r.lease_expires_at,
            worker_id: r.worker_id,
            created_at: r.created_at,
            started_at: r.started_at,
            finished_at: r.finished_at,
            updated_at: r.updated_at,
            webhook: None,
            depends_on: Vec::new(),
        })
    }
}

pub(crate) fn decode_row(row: JobRow) -> Result<JobRecord, StoreError> {
    JobRecord::try_from(row)
}

/// Adds a queued job and returns it.
pub async fn insert(
    db: &Db,
    tenant: &str,
    kind: &str,
    payload: &serde_json::Value,
    max_attempts: u32,
) -> Result<JobRecord, StoreError> {
    let id = uuid::Uuid::new_v4().to_string();
    insert_with_id(db, &id, tenant, kind, payload, max_attempts).await
}

/// As [`insert`], with the job id chosen by the caller (a model row names its training job
/// before the job exists; see `models::settle_orphans`).
pub async fn insert_with_id(
    db: &Db,
    id: &str,
    tenant: &str,
    kind: &str,
    payload: &serde_json::Value,
    max_attempts: u32,
) -> Result<JobRecord, StoreError> {
    insert_in(&db.pool, id, tenant, kind, payload, max_attempts).await
}

/// As [`insert_with_id`], on any executor (a transaction's connection).
async fn insert_in<'c, E>(
    ex: E,
    id: &str,
    tenant: &str,
    kind: &str,
    payload: &serde_json::Value,
    max_attempts: u32,
) -> Result<JobRecord, StoreError>
where
    E: sqlx::Executor<'c, Database = sqlx::Any>,
{
    let now = now_ms();
    let row: JobRow = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "INSERT INTO jobs (id, tenant_id, kind, state, payload, max_attempts, run_after, \
         created_at, updated_at) VALUES ($1, $2, $3, 'queued', $4, $5, $6, $6, $6) \
         RETURNING {COLUMNS}"
    )))
    .bind(id)
    .bind(tenant)
    .bind(kind)
    .bind(payload.to_string())
    .bind(i64::from(max_attempts))
    .bind(now)
    .fetch_one(ex)
    .await?;
    decode_row(row)
}

/// One job of a group that [`insert_group`] stores together.
#[derive(Debug, Clone, PartialEq)]
pub struct NewJob {
    pub id: String,
    pub kind: String,
    pub payload: serde_json::Value,
    /// Jobs that must end (in any state) before this one can be claimed: earlier jobs of the
    /// group, or jobs already stored.
    pub depends_on: Vec<String>,
}

/// Stores `jobs` in order on `conn` (the caller's transaction), each one's dependency rows
/// before its own row, so no worker ever sees a job without its dependencies.
pub async fn insert_group(
    conn: &mut sqlx::AnyConnection,
    tenant: &str,
    jobs: &[NewJob],
    max_attempts: u32,
) -> Result<Vec<JobRecord>, StoreError> {
    let mut out = Vec::with_capacity(jobs.len());
    for j in jobs {
        for dep in &j.depends_on {
            sqlx::query("INSERT INTO job_deps (job_id, depends_on) VALUES ($1, $2)")
                .bind(&j.id)
                .bind(dep)
                .execute(&mut *conn)
                .await?;
        }
        out.push(insert_in(&mut *conn, &j.id, tenant, &j.kind, &j.payload, max_attempts).await?);
    }
    Ok(out)
}

/// The jobs that job `id` of `tenant` waits for, with their states, oldest first.
pub async fn dependencies(
    db: &Db,
    tenant: &str,
    id: &str,
) -> Result<Vec<(String, JobState)>, StoreError> {
    let rows: Vec<(String, String)> = sqlx::query_as(
        "SELECT p.id, p.state FROM job_deps d JOIN jobs p ON p.id = d.depends_on \
         WHERE d.job_id = $1 AND p.tenant_id = $2 ORDER BY p.created_at, p.id",
    )
    .bind(id)
    .bind(tenant)
    .fetch_all(&db.pool)
    .await?;
    rows.into_iter()
        .map(|(id, st)| {
            let state = JobState::parse(&st)
                .ok_or_else(|| StoreError::Corrupt(format!("job {id} state {st}")))?;
            Ok((id, state))
        })
        .collect()
}

/// The dependencies of the jobs `ids` (of one tenant: the caller's page), by job id.
async fn dependencies_of(
    db: &Db,
    tenant: &str,
    ids: &[&str],
) -> Result<std::collections::HashMap<String, Vec<String>>, StoreError> {
    let mut out: std::collections::HashMap<String, Vec<String>> = Default::default();
    if ids.is_empty() {
        return Ok(out);
    }
    // A page holds at most 200 jobs: one bound parameter each stays far below SQLite's limit.
    let marks: Vec<String> = (0..ids.len()).map(|i| format!("${}", i + 2)).collect();
    let sql = format!(
        "SELECT d.job_id, d.depends_on FROM job_deps d JOIN jobs j ON j.id = d.job_id \
         WHERE j.tenant_id = $1 AND d.job_id IN ({}) ORDER BY d.job_id, d.depends_on",
        marks.join(", ")
    );
    let mut q = sqlx::query_as::<_, (String, String)>(sqlx::AssertSqlSafe(sql)).bind(tenant);
    for id in ids {
        q = q.bind(*id);
    }
    for (job, dep) in q.fetch_all(&db.pool).await? {
        out.entry(job).or_default().push(dep);
    }
    Ok(out)
}

/// After job `id` ended: the jobs waiting on it that are still queued show how many of their
/// dependencies have ended (`stage` `waiting`, `progress` up to `share` when all have).
/// Returns whether any job waits on it.
pub async fn note_dependents(db: &Db, id: &str, share: f64) -> Result<bool, StoreError> {
    let waiting: Vec<(String, i64, i64)> = sqlx::query_as(
        "SELECT w.job_id, COUNT(*), \
         SUM(CASE WHEN p.state IN ('succeeded', 'failed', 'cancelled') THEN 1 ELSE 0 END) \
         FROM job_deps w JOIN job_deps d ON d.job_id = w.job_id \
         JOIN jobs p ON p.id = d.depends_on \
         WHERE w.depends_on = $1 GROUP BY w.job_id",
    )
    .bind(id)
    .fetch_all(&db.pool)
    .await?;
    let now = now_ms();
    for (job, total, ended) in &waiting {
        let fraction = share * *ended as f64 / (*total).max(1) as f64;
        sqlx::query(
            "UPDATE jobs SET progress = $1, stage = 'waiting', updated_at = $2 \
             WHERE id = $3 AND state = 'queued'",
        )
        .bind(fraction)
        .bind(now)
        .bind(job)
        .execute(&db.pool)
        .await?;
    }
    Ok(!waiting.is_empty())
}

/// The tenant's job `id`.
pub async fn get(db: &Db, tenant: &str, id: &str) -> Result<Option<JobRecord>, StoreError> {
    let row: Option<JobRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM jobs WHERE tenant_id = $1 AND id = $2"
    )))
    .bind(tenant)
    .bind(id)
    .fetch_optional(&db.pool)
    .await?;
    let Some(mut job) = row.map(decode_row).transpose()? else {
        return Ok(None);
    };
    job.webhook = super::webhooks::for_jobs(db, tenant, &[id])
        .await?
        .remove(id);
    job.depends_on = dependencies(db, tenant, id)
        .await?
        .into_iter()
        .map(|(dep, _)| dep)
        .collect();
    Ok(Some(job))
}

/// Filters of `GET /v1/jobs`.
#[derive(Debug, Clone, Default)]
pub struct JobFilter {
    pub state: Option<JobState>,
    pub kind: Option<String>,
}

/// Newest first, `limit` per page, continuing after `cursor`.
pub async fn list(
    db: &Db,
    tenant: &str,
    filter: &JobFilter,
    limit: u32,
    cursor: Option<&Cursor>,
) -> Result<Page<JobRecord>, StoreError> {
    let (t, id) = match cursor {
        Some(c) => (c.created_at, c.id.clone()),
        None => (i64::MAX, String::new()),
    };
    let rows: Vec<JobRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM jobs WHERE tenant_id = $1 \
         AND (created_at < $2 OR (created_at = $2 AND id < $3) OR $4) \
         AND ($5 IS NULL OR state = $5) AND ($6 IS NULL OR kind = $6) \
         ORDER BY created_at DESC, id DESC LIMIT $7"
    )))
    .bind(tenant)
    .bind(t)
    .bind(id)
    .bind(cursor.is_none())
    .bind(filter.state.map(JobState::as_str))
    .bind(filter.kind.as_deref())
    .bind(i64::from(limit) + 1)
    .fetch_all(&db.pool)
    .await?;
    let mut items = rows
        .into_iter()
        .map(decode_row)
        .collect::<Result<Vec<_>, _>>()?;
    let ids: Vec<&str> = items.iter().map(|j| j.id.as_str()).collect();
    let mut hooks = super::webhooks::for_jobs(db, tenant, &ids).await?;
    let mut deps = dependencies_of(db, tenant, &ids).await?;
    for j in &mut items {
        j.webhook = hooks.remove(&j.id);
        j.depends_on = deps.remove(&j.id).unwrap_or_default();
    }
    Ok(Page::from_rows(items, limit, |x| (x.created_at, &x.id)))
}

/// Cancels a queued job at once, or flags a running one so it stops at its next checkpoint.
/// Returns the job after the change; terminal jobs are returned unchanged.
pub async fn request_cancel(
    db: &Db,
    tenant: &str,
    id: &str,
) -> Result<Option<JobRecord>, StoreError> {
    let now = now_ms();
    let cancelled = sqlx::query(
        "UPDATE jobs SET state = 'cancelled', finished_at = $1, updated_at = $1, \
         lease_owner = NULL, lease_expires_at = NULL \
         WHERE tenant_id = $2 AND id = $3 AND state = 'queued'",
    )
    .bind(now)
    .bind(tenant)
    .bind(id)
    .execute(&db.pool)
    .await?;
    if cancelled.rows_affected() > 0 {
        // A job cancelled before it ran never reaches its own clean-up: end its model here.
        super::models::settle(db, Some(id)).await?;
    }
    sqlx::query(
        "UPDATE jobs SET cancel_requested = 1, updated_at = $1 \
         WHERE tenant_id = $2 AND id = $3 AND state = 'running'",
    )
    .bind(now)
    .bind(tenant)
    .bind(id)
    .execute(&db.pool)
    .await?;
    // What the job was waiting for (a training's fanned-out preprocessing) has no other
    // reader: it stops too.
    for (dep, state) in dependencies(db, tenant, id).await? {
        if !state.is_terminal() {
            Box::pin(request_cancel(db, tenant, &dep)).await?;
        }
    }
    get(db, tenant, id).await
}

/// Jobs per state over all tenants (metrics).
pub async fn count_by_state(db: &Db) -> Result<Vec<(JobState, i64)>, StoreError> {
    let rows: Vec<(String, i64)> =
        sqlx::query_as("SELECT state, COUNT(*) FROM jobs GROUP BY state")
            .fetch_all(&db.pool)
            .await?;
    Ok(JobState::ALL
        .into_iter()
        .map(|st| {
            let n = rows
                .iter()
                .find(|(s, _)| s == st.as_str())
                .map_or(0, |(_, n)| *n);
            (st, n)
        })
        .collect())
}

/// Ended jobs of one kind and state (metrics, over all tenants and processes).
#[derive(Debug, Clone, PartialEq)]
pub struct EndedJobs {
    pub kind: String,
    pub state: String,
    pub count: i64,
    /// Sum over them of the seconds from first start to end.
    pub seconds: f64,
}

/// Ended jobs by kind and state, with their run seconds (metrics).
pub async fn ended_by_kind(db: &Db) -> Result<Vec<EndedJobs>, StoreError> {
    let rows: Vec<(String, String, i64, Option<i64>)> = sqlx::query_as(
        "SELECT kind, state, COUNT(*), CAST(SUM(finished_at - started_at) AS BIGINT) FROM jobs \
         WHERE finished_at IS NOT NULL AND started_at IS NOT NULL \
         GROUP BY kind, state ORDER BY kind, state",
    )
    .fetch_all(&db.pool)
    .await?;
    Ok(rows
        .into_iter()
        .map(|(kind, state, count, ms)| EndedJobs {
            kind,
            state,
            count,
            seconds: ms.unwrap_or(0) as f64 / 1000.0,
        })
        .collect())
}

/// Queued jobs by kind (metrics).
pub async fn queued_by_kind(db: &Db) -> Result<Vec<(String, i64)>, StoreError> {
    Ok(sqlx::query_as(
        "SELECT kind, COUNT(*) FROM jobs WHERE state = 'queued' GROUP BY kind ORDER BY kind",
    )
    .fetch_all(&db.pool)
    .await?)
}

/// Worker processes registered, not stopped, with a heartbeat in the last `within_ms`.
pub async fn live_workers(db: &Db, within_ms: i64) -> Result<i64, StoreError> {
    Ok(sqlx::query_scalar(
        "SELECT COUNT(*) FROM workers WHERE stopped_at IS NULL AND heartbeat_at >= $1",
    )
    .bind(now_ms() - within_ms)
    .fetch_one(&db.pool)
    .await?)
}
