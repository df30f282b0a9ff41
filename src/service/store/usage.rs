//! What a tenant uses, for its limits: jobs queued or running, and bytes of stored uploads.

use super::{Db, StoreError};

/// The tenant's jobs that are queued or running.
pub async fn active_jobs(db: &Db, tenant: &str) -> Result<i64, StoreError> {
    let n: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM jobs WHERE tenant_id = $1 AND state IN ('queued', 'running')",
    )
    .bind(tenant)
    .fetch_one(&db.pool)
    .await?;
    Ok(n)
}

/// Bytes of the tenant's stored meshes, as uploaded (a blob shared with another tenant counts
/// for both: each could delete its copy).
pub async fn stored_bytes(db: &Db, tenant: &str) -> Result<i64, StoreError> {
    let n: Option<i64> =
        sqlx::query_scalar("SELECT CAST(SUM(bytes) AS BIGINT) FROM meshes WHERE tenant_id = $1")
            .bind(tenant)
            .fetch_one(&db.pool)
            .await?;
    Ok(n.unwrap_or(0))
}
