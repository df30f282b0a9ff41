//! Model rows: one per `POST /v1/models`, with the request and (once trained) the summary kept
//! as JSON; every query takes the tenant and filters by it. The model arrays live in the blob
//! store under `models/<id>/model.json`; the row turning `ready` is the commit point.

use super::{Cursor, Db, Page, StoreError, now_ms};

/// A model's life: `training` until its job ends, then `ready` or `failed`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelStatus {
    Training,
    Ready,
    Failed,
}

impl ModelStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            ModelStatus::Training => "training",
            ModelStatus::Ready => "ready",
            ModelStatus::Failed => "failed",
        }
    }

    pub fn parse(s: &str) -> Option<ModelStatus> {
        [
            ModelStatus::Training,
            ModelStatus::Ready,
            ModelStatus::Failed,
        ]
        .into_iter()
        .find(|m| m.as_str() == s)
    }
}

/// A stored model row.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelRecord {
    pub id: String,
    pub tenant_id: String,
    pub name: String,
    pub status: ModelStatus,
    pub job_id: String,
    /// The request with every option filled in (also the provenance's options).
    pub request: serde_json::Value,
    /// The training summary, once ready.
    pub summary: Option<serde_json::Value>,
    pub error: Option<String>,
    pub created_at: i64,
    pub updated_at: i64,
}

#[derive(sqlx::FromRow)]
struct Row {
    id: String,
    tenant_id: String,
    name: String,
    status: String,
    job_id: String,
    request: String,
    summary: Option<String>,
    error: Option<String>,
    created_at: i64,
    updated_at: i64,
}

impl TryFrom<Row> for ModelRecord {
    type Error = StoreError;
    fn try_from(r: Row) -> Result<Self, StoreError> {
        let corrupt = |what: &str, e: serde_json::Error| {
            StoreError::Corrupt(format!("model {} {what}: {e}", r.id))
        };
        let request = serde_json::from_str(&r.request).map_err(|e| corrupt("request", e))?;
        let summary = match &r.summary {
            Some(s) => Some(serde_json::from_str(s).map_err(|e| corrupt("summary", e))?),
            None => None,
        };
        let status = ModelStatus::parse(&r.status)
            .ok_or_else(|| StoreError::Corrupt(format!("model {} status `{}`", r.id, r.status)))?;
        Ok(ModelRecord {
            id: r.id,
            tenant_id: r.tenant_id,
            name: r.name,
            status,
            job_id: r.job_id,
            request,
            summary,
            error: r.error,
            created_at: r.created_at,
            updated_at: r.updated_at,
        })
    }
}

const COLUMNS: &str =
    "id, tenant_id, name, status, job_id, request, summary, error, created_at, updated_at";

/// Inserts a new model in status `training`.
pub async fn insert(db: &Db, r: &ModelRecord) -> Result<(), StoreError> {
    insert_in(&db.pool, r).await
}

/// As [`insert`], on any executor (a transaction's connection).
pub async fn insert_in<'c, E>(ex: E, r: &ModelRecord) -> Result<(), StoreError>
where
    E: sqlx::Executor<'c, Database = sqlx::Any>,
{
    sqlx::query(
        "INSERT INTO models (id, tenant_id, name, status, job_id, request, summary, error, \
         created_at, updated_at) VALUES ($1, $2, $3, $4, $5, $6, NULL, NULL, $7, $7)",
    )
    .bind(&r.id)
    .bind(&r.tenant_id)
    .bind(&r.name)
    .bind(r.status.as_str())
    .bind(&r.job_id)
    .bind(r.request.to_string())
    .bind(r.created_at)
    .execute(ex)
    .await?;
    Ok(())
}

/// Inserts a model that is ready at once (an import): row and summary in one statement, so it
/// is never seen half-made. Its blob must be stored first.
pub async fn insert_ready(
    db: &Db,
    r: &ModelRecord,
    summary: &serde_json::Value,
) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO models (id, tenant_id, name, status, job_id, request, summary, error, \
         created_at, updated_at) VALUES ($1, $2, $3, 'ready', $4, $5, $6, NULL, $7, $7)",
    )
    .bind(&r.id)
    .bind(&r.tenant_id)
    .bind(&r.name)
    .bind(&r.job_id)
    .bind(r.request.to_string())
    .bind(summary.to_string())
    .bind(r.created_at)
    .execute(&db.pool)
    .await?;
    Ok(())
}

/// Records the job that trains the model (known only after enqueueing).
pub async fn set_job(db: &Db, tenant: &str, id: &str, job_id: &str) -> Result<(), StoreError> {
    sqlx::query("UPDATE models SET job_id = $1 WHERE tenant_id = $2 AND id = $3")
        .bind(job_id)
        .bind(tenant)
        .bind(id)
        .execute(&db.pool)
        .await?;
    Ok(())
}

/// Marks the model ready with its summary; `false` when the row is gone (deleted meanwhile).
pub async fn set_ready(
    db: &Db,
    tenant: &str,
    id: &str,
    summary: &serde_json::Value,
) -> Result<bool, StoreError> {
    let done = sqlx::query(
        "UPDATE models SET status = 'ready', summary = $1, error = NULL, updated_at = $2 \
         WHERE tenant_id = $3 AND id = $4",
    )
    .bind(summary.to_string())
    .bind(now_ms())
    .bind(tenant)
    .bind(id)
    .execute(&db.pool)
    .await?;
    Ok(done.rows_affected() > 0)
}

/// Marks the model failed with the reason.
pub async fn set_failed(db: &Db, tenant: &str, id: &str, reason: &str) -> Result<(), StoreError> {
    sqlx::query(
        "UPDATE models SET status = 'failed', error = $1, updated_at = $2 \
         WHERE tenant_id = $3 AND id = $4",
    )
    .bind(reason)
    .bind(now_ms())
    .bind(tenant)
    .bind(id)
    .execute(&db.pool)
    .await?;
    Ok(())
}

/// Ends the models whose training job has ended without making them ready: a job cancelled
/// (even while queued), failed, or failed by lease expiry or a panic marks its model `failed`
/// with the reason, so no model stays `training` without a live job. `job` limits it to one
/// job's model; `None` settles every model (at start-up, after a crash). Returns how many.
pub async fn settle(db: &Db, job: Option<&str>) -> Result<u64, StoreError> {
    let done = sqlx::query(
        "UPDATE models SET status = 'failed', updated_at = $1, error = ( \
             SELECT CASE WHEN j.state = 'cancelled' THEN 'training was cancelled' \
                    ELSE COALESCE(j.error_message, 'the training job failed') END \
             FROM jobs j WHERE j.id = models.job_id) \
         WHERE status = 'training' AND ($2 IS NULL OR job_id = $2) AND EXISTS ( \
             SELECT 1 FROM jobs j WHERE j.id = models.job_id \
             AND j.state IN ('failed', 'cancelled'))",
    )
    .bind(now_ms())
    .bind(job)
    .execute(&db.pool)
    .await?;
    Ok(done.rows_affected())
}

/// Ends the models left `training` with no job at all. Since trainings are queued in one
/// transaction (`jobs::train::queue_training`) this cannot arise any more; earlier builds wrote
/// the model row before its job, and a process that died between the two left a model whose
/// job never existed. Run at start-up.
pub async fn settle_orphans(db: &Db) -> Result<u64, StoreError> {
    let done = sqlx::query(
        "UPDATE models SET status = 'failed', updated_at = $1, error = \
             'training was never queued: the server stopped while the model was being created' \
         WHERE status = 'training' AND NOT EXISTS ( \
             SELECT 1 FROM jobs j WHERE j.id = models.job_id)",
    )
    .bind(now_ms())
    .execute(&db.pool)
    .await?;
    Ok(done.rows_affected())
}

pub async fn get(db: &Db, tenant: &str, id: &str) -> Result<Option<ModelRecord>, StoreError> {
    let row: Option<Row> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM models WHERE tenant_id = $1 AND id = $2"
    )))
    .bind(tenant)
    .bind(id)
    .fetch_optional(&db.pool)
    .await?;
    row.map(ModelRecord::try_from).transpose()
}

/// Deletes the row; `false` when there was none.
pub async fn delete(db: &Db, tenant: &str, id: &str) -> Result<bool, StoreError> {
    let done = sqlx::query("DELETE FROM models WHERE tenant_id = $1 AND id = $2")
        .bind(tenant)
        .bind(id)
        .execute(&db.pool)
        .await?;
    Ok(done.rows_affected() > 0)
}

/// Newest first, `limit` per page, continuing after `cursor`.
pub async fn list(
    db: &Db,
    tenant: &str,
    limit: u32,
    cursor: Option<&Cursor>,
) -> Result<Page<ModelRecord>, StoreError> {
    let (t, id) = match cursor {
        Some(c) => (c.created_at, c.id.clone()),
        None => (i64::MAX, String::new()),
    };
    let rows: Vec<Row> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM models WHERE tenant_id = $1 \
         AND (created_at < $2 OR (created_at = $2 AND id < $3) OR $4) \
         ORDER BY created_at DESC, id DESC LIMIT $5"
    )))
    .bind(tenant)
    .bind(t)
    .bind(id)
    .bind(cursor.is_none())
    .bind(i64::from(limit) + 1)
    .fetch_all(&db.pool)
    .await?;
    let items = rows
        .into_iter()
        .map(ModelRecord::try_from)
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Page::from_rows(items, limit, |x| (x.created_at, &x.id)))
}

/// Blob key of a model's arrays (the `ShapeModel` as JSON).
pub fn model_key(id: &str) -> String {
    format!("models/{id}/model.json")
}

/// What a ready model row's `summary` holds: the API's model fields (SPEC 2).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelSummary {
    pub n_shapes: usize,
    pub grid: [usize; 2],
    pub eigenvalues: Vec<f64>,
    pub explained_variance: Vec<f64>,
    pub description_length: crate::ssm::train::DlRecord,
    /// `{initial, optimized}`, each `{generalization, specificity, compactness}`.
    pub evaluation: serde_json::Value,
    pub min_jacobian: Vec<f64>,
    pub timings: Vec<crate::ssm::train::Timing>,
    pub provenance: serde_json::Value,
    /// Per shape: mesh id and fit distances.
    pub shapes: serde_json::Value,
}
