//! Mesh rows: one per (tenant, content hash, units), the report kept as JSON. Every query
//! takes the tenant and filters by it.

use crate::mesh::report::MeshReport;

use super::{Cursor, Db, Page, StoreError};

/// A stored mesh: identity, provenance and its report (SPEC 1.1).
#[derive(Debug, Clone, PartialEq)]
pub struct MeshRecord {
    pub id: String,
    pub tenant_id: String,
    pub name: Option<String>,
    /// `obj`, `stl`, `ply` or `vtk`: how the stored bytes parse.
    pub format: String,
    pub sha256: String,
    pub bytes: i64,
    /// `mm`, `cm` or `m`: the units of the stored bytes (the report is in mm).
    pub units: String,
    pub report: MeshReport,
    pub created_at: i64,
}

#[derive(sqlx::FromRow)]
struct MeshRow {
    id: String,
    tenant_id: String,
    name: Option<String>,
    format: String,
    sha256: String,
    bytes: i64,
    units: String,
    report: String,
    created_at: i64,
}

impl TryFrom<MeshRow> for MeshRecord {
    type Error = StoreError;
    fn try_from(r: MeshRow) -> Result<Self, StoreError> {
        let report = serde_json::from_str(&r.report)
            .map_err(|e| StoreError::Corrupt(format!("mesh {} report: {e}", r.id)))?;
        Ok(MeshRecord {
            id: r.id,
            tenant_id: r.tenant_id,
            name: r.name,
            format: r.format,
            sha256: r.sha256,
            bytes: r.bytes,
            units: r.units,
            report,
            created_at: r.created_at,
        })
    }
}

const COLUMNS: &str = "id, tenant_id, name, format, sha256, bytes, units, report, created_at";

/// Inserts `record` unless the tenant already has the same bytes in the same units; returns the
/// stored record and whether it was created now (`false`: the existing one).
pub async fn insert_or_get(db: &Db, record: &MeshRecord) -> Result<(MeshRecord, bool), StoreError> {
    let report = serde_json::to_string(&record.report)
        .map_err(|e| StoreError::Corrupt(format!("report: {e}")))?;
    // ON CONFLICT DO NOTHING is valid in both SQLite and PostgreSQL; a concurrent identical
    // upload then sees the winner's row below.
    let inserted = sqlx::query(
        "INSERT INTO meshes (id, tenant_id, name, format, sha256, bytes, units, report, created_at) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9) \
         ON CONFLICT (tenant_id, sha256, units) DO NOTHING",
    )
    .bind(&record.id)
    .bind(&record.tenant_id)
    .bind(&record.name)
    .bind(&record.format)
    .bind(&record.sha256)
    .bind(record.bytes)
    .bind(&record.units)
    .bind(&report)
    .bind(record.created_at)
    .execute(&db.pool)
    .await?
    .rows_affected()
        == 1;
    let stored = find_by_hash(db, &record.tenant_id, &record.sha256, &record.units)
        .await?
        .ok_or_else(|| StoreError::Corrupt("mesh vanished right after insert".into()))?;
    Ok((stored, inserted))
}

/// The tenant's mesh with these bytes and units.
pub async fn find_by_hash(
    db: &Db,
    tenant: &str,
    sha256: &str,
    units: &str,
) -> Result<Option<MeshRecord>, StoreError> {
    let row: Option<MeshRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM meshes WHERE tenant_id = $1 AND sha256 = $2 AND units = $3"
    )))
    .bind(tenant)
    .bind(sha256)
    .bind(units)
    .fetch_optional(&db.pool)
    .await?;
    row.map(MeshRecord::try_from).transpose()
}

/// The tenant's mesh `id`.
pub async fn get(db: &Db, tenant: &str, id: &str) -> Result<Option<MeshRecord>, StoreError> {
    let row: Option<MeshRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM meshes WHERE tenant_id = $1 AND id = $2"
    )))
    .bind(tenant)
    .bind(id)
    .fetch_optional(&db.pool)
    .await?;
    row.map(MeshRecord::try_from).transpose()
}

/// Newest first, `limit` per page, continuing after `cursor`.
pub async fn list(
    db: &Db,
    tenant: &str,
    limit: u32,
    cursor: Option<&Cursor>,
) -> Result<Page<MeshRecord>, StoreError> {
    let (t, id) = match cursor {
        Some(c) => (c.created_at, c.id.clone()),
        None => (i64::MAX, String::new()),
    };
    // Fetch one extra row to know whether another page exists.
    let rows: Vec<MeshRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM meshes WHERE tenant_id = $1 \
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
        .map(MeshRecord::try_from)
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Page::from_rows(items, limit, |x| (x.created_at, &x.id)))
}

/// Replaces the stored report (the `report` job).
pub async fn update_report(
    db: &Db,
    tenant: &str,
    id: &str,
    report: &MeshReport,
) -> Result<bool, StoreError> {
    let json =
        serde_json::to_string(report).map_err(|e| StoreError::Corrupt(format!("report: {e}")))?;
    let n = sqlx::query("UPDATE meshes SET report = $1 WHERE tenant_id = $2 AND id = $3")
        .bind(json)
        .bind(tenant)
        .bind(id)
        .execute(&db.pool)
        .await?
        .rows_affected();
    Ok(n == 1)
}

/// Deletes the row; returns the deleted record so the caller can drop an unreferenced blob.
pub async fn delete(db: &Db, tenant: &str, id: &str) -> Result<Option<MeshRecord>, StoreError> {
    let row: Option<MeshRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "DELETE FROM meshes WHERE tenant_id = $1 AND id = $2 RETURNING {COLUMNS}"
    )))
    .bind(tenant)
    .bind(id)
    .fetch_optional(&db.pool)
    .await?;
    row.map(MeshRecord::try_from).transpose()
}

/// How many rows (of any tenant) still refer to a blob: the blob is shared by content.
pub async fn count_by_hash(db: &Db, sha256: &str) -> Result<i64, StoreError> {
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM meshes WHERE sha256 = $1")
        .bind(sha256)
        .fetch_one(&db.pool)
        .await?;
    Ok(n)
}
