//! The audit log: one row per writing request, appended and never changed (the database
//! refuses UPDATE and DELETE on the table). Rows carry ids and route templates only, never a
//! client-given name.

use super::{Cursor, Db, Page, StoreError};

/// One audited request.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct AuditRecord {
    pub id: String,
    /// Milliseconds since the epoch.
    pub created_at: i64,
    /// `None` in the keyless loopback mode.
    pub key_id: Option<String>,
    pub tenant_id: String,
    pub method: String,
    /// The route template (`/v1/meshes/{id}`), never the request's path or query.
    pub route: String,
    /// The resource acted on or created, when it has a service-issued id.
    pub resource_id: Option<String>,
    pub status: i64,
    pub request_id: String,
}

const COLUMNS: &str =
    "id, created_at, key_id, tenant_id, method, route, resource_id, status, request_id";

pub async fn append(db: &Db, r: &AuditRecord) -> Result<(), StoreError> {
    sqlx::query(sqlx::AssertSqlSafe(format!(
        "INSERT INTO audit_log ({COLUMNS}) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)"
    )))
    .bind(&r.id)
    .bind(r.created_at)
    .bind(&r.key_id)
    .bind(&r.tenant_id)
    .bind(&r.method)
    .bind(&r.route)
    .bind(&r.resource_id)
    .bind(r.status)
    .bind(&r.request_id)
    .execute(&db.pool)
    .await?;
    Ok(())
}

/// Filters of `GET /v1/audit` and `aorta-ssm audit`: a time window (ms, `since` inclusive,
/// `until` exclusive) and one resource.
#[derive(Debug, Clone, Default)]
pub struct AuditFilter {
    pub since: Option<i64>,
    pub until: Option<i64>,
    pub resource_id: Option<String>,
}

/// Newest first, `limit` per page, continuing after `cursor`; one tenant's, or every
/// tenant's when `tenant` is `None` (the CLI).
pub async fn list(
    db: &Db,
    tenant: Option<&str>,
    filter: &AuditFilter,
    limit: u32,
    cursor: Option<&Cursor>,
) -> Result<Page<AuditRecord>, StoreError> {
    let (t, id) = match cursor {
        Some(c) => (c.created_at, c.id.clone()),
        None => (i64::MAX, String::new()),
    };
    let rows: Vec<AuditRecord> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM audit_log WHERE ($1 IS NULL OR tenant_id = $1) \
         AND (created_at < $2 OR (created_at = $2 AND id < $3) OR $4) \
         AND ($5 IS NULL OR created_at >= $5) AND ($6 IS NULL OR created_at < $6) \
         AND ($7 IS NULL OR resource_id = $7) \
         ORDER BY created_at DESC, id DESC LIMIT $8"
    )))
    .bind(tenant)
    .bind(t)
    .bind(id)
    .bind(cursor.is_none())
    .bind(filter.since)
    .bind(filter.until)
    .bind(filter.resource_id.as_deref())
    .bind(i64::from(limit) + 1)
    .fetch_all(&db.pool)
    .await?;
    Ok(Page::from_rows(rows, limit, |x| (x.created_at, &x.id)))
}
