//! Fit rows: one per successful fit job, the report kept as JSON; every query takes the tenant
//! and filters by it. The fitted mesh lives in the blob store under `fits/<id>/fit.ply`.

use super::{Cursor, Db, Page, StoreError};

/// A stored fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitRecord {
    pub id: String,
    pub tenant_id: String,
    pub model_id: String,
    pub mesh_id: String,
    pub job_id: String,
    pub summary: serde_json::Value,
    pub created_at: i64,
}

#[derive(sqlx::FromRow)]
struct Row {
    id: String,
    tenant_id: String,
    model_id: String,
    mesh_id: String,
    job_id: String,
    summary: String,
    created_at: i64,
}

impl TryFrom<Row> for FitRecord {
    type Error = StoreError;
    fn try_from(r: Row) -> Result<Self, StoreError> {
        let summary = serde_json::from_str(&r.summary)
            .map_err(|e| StoreError::Corrupt(format!("fit {} summary: {e}", r.id)))?;
        Ok(FitRecord {
            id: r.id,
            tenant_id: r.tenant_id,
            model_id: r.model_id,
            mesh_id: r.mesh_id,
            job_id: r.job_id,
            summary,
            created_at: r.created_at,
        })
    }
}

const COLUMNS: &str = "id, tenant_id, model_id, mesh_id, job_id, summary, created_at";

/// Inserts the row, or replaces it when the same job ran again (its id is fixed in the payload).
pub async fn upsert(db: &Db, r: &FitRecord) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO fits (id, tenant_id, model_id, mesh_id, job_id, summary, created_at) \
         VALUES ($1, $2, $3, $4, $5, $6, $7) \
         ON CONFLICT (id) DO UPDATE SET summary = excluded.summary, job_id = excluded.job_id",
    )
    .bind(&r.id)
    .bind(&r.tenant_id)
    .bind(&r.model_id)
    .bind(&r.mesh_id)
    .bind(&r.job_id)
    .bind(r.summary.to_string())
    .bind(r.created_at)
    .execute(&db.pool)
    .await?;
    Ok(())
}

pub async fn get(db: &Db, tenant: &str, id: &str) -> Result<Option<FitRecord>, StoreError> {
    let row: Option<Row> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM fits WHERE tenant_id = $1 AND id = $2"
    )))
    .bind(tenant)
    .bind(id)
    .fetch_optional(&db.pool)
    .await?;
    row.map(FitRecord::try_from).transpose()
}

/// Deletes the row; `false` when there was none.
pub async fn delete(db: &Db, tenant: &str, id: &str) -> Result<bool, StoreError> {
    let done = sqlx::query("DELETE FROM fits WHERE tenant_id = $1 AND id = $2")
        .bind(tenant)
        .bind(id)
        .execute(&db.pool)
        .await?;
    Ok(done.rows_affected() > 0)
}

/// Newest first, `limit` per page, continuing after `cursor`; optionally one model's fits.
pub async fn list(
    db: &Db,
    tenant: &str,
    model_id: Option<&str>,
    limit: u32,
    cursor: Option<&Cursor>,
) -> Result<Page<FitRecord>, StoreError> {
    super::list_children::<Row, FitRecord>(
        db,
        ["fits", COLUMNS, "model_id"],
        tenant,
        model_id,
        limit,
        cursor,
        |x| (x.created_at, &x.id),
    )
    .await
}

/// What a fit row's `summary` holds: the API's fit fields (SPEC 2) and the whole report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FitSummary {
    pub report: crate::ssm::fit::FitReport,
    /// The model's landmark grid [nu, nv] (the fitted mesh's vertex order; for the shell).
    pub grid: [usize; 2],
    /// Every fit option, defaults filled in.
    pub options: crate::ssm::fit::FitOptions,
}

/// Blob key of a fit's surface (binary PLY of the landmark grid mesh, lossless doubles).
pub fn fit_key(id: &str) -> String {
    format!("fits/{id}/fit.ply")
}
