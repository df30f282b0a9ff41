//! API key rows (only the hash of a key is stored) and per-tenant settings (the webhook
//! signing secret). Shared by `aorta-ssm keys`, the `/v1/keys` routes and the middleware.

use super::{Cursor, Db, Page, StoreError, now_ms};
use crate::service::auth::{self, Scopes};

/// A stored key, without any form of its secret.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyRecord {
    pub id: String,
    pub tenant_id: String,
    pub scopes: Scopes,
    pub created_at: i64,
    pub last_used_at: Option<i64>,
    pub revoked_at: Option<i64>,
}

#[derive(sqlx::FromRow)]
struct Row {
    id: String,
    tenant_id: String,
    scopes: String,
    created_at: i64,
    last_used_at: Option<i64>,
    revoked_at: Option<i64>,
}

impl TryFrom<Row> for KeyRecord {
    type Error = StoreError;
    fn try_from(r: Row) -> Result<Self, StoreError> {
        let scopes = Scopes::parse(&r.scopes)
            .map_err(|e| StoreError::Corrupt(format!("key {} scopes: {e}", r.id)))?;
        Ok(KeyRecord {
            id: r.id,
            tenant_id: r.tenant_id,
            scopes,
            created_at: r.created_at,
            last_used_at: r.last_used_at,
            revoked_at: r.revoked_at,
        })
    }
}

const COLUMNS: &str = "id, tenant_id, scopes, created_at, last_used_at, revoked_at";

/// Tenant names: what an operator types, never patient data; kept short and plain so they
/// are safe in logs and URLs.
pub fn valid_tenant(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.')
}

/// Creates a key for `tenant`; returns the record and the secret (shown once, never stored).
pub async fn create(
    db: &Db,
    tenant: &str,
    scopes: &Scopes,
) -> Result<(KeyRecord, String), StoreError> {
    let key = auth::generate_key().map_err(|e| StoreError::Corrupt(format!("random: {e}")))?;
    let record = KeyRecord {
        id: uuid::Uuid::new_v4().to_string(),
        tenant_id: tenant.to_string(),
        scopes: scopes.clone(),
        created_at: now_ms(),
        last_used_at: None,
        revoked_at: None,
    };
    sqlx::query(
        "INSERT INTO api_keys (id, tenant_id, key_hash, scopes, created_at) \
         VALUES ($1, $2, $3, $4, $5)",
    )
    .bind(&record.id)
    .bind(tenant)
    .bind(&key.hash)
    .bind(scopes.to_list())
    .bind(record.created_at)
    .execute(&db.pool)
    .await?;
    ensure_tenant(db, tenant).await?;
    Ok((record, key.secret))
}

/// The live (unrevoked) key whose secret is `secret`. The lookup goes by hash, and the stored
/// hash is compared again in constant time, so neither step reveals how much of a guess was
/// right.
pub async fn authenticate(db: &Db, secret: &str) -> Result<Option<KeyRecord>, StoreError> {
    if !auth::looks_like_key(secret) {
        return Ok(None);
    }
    let hash = auth::hash_key(secret);
    let row: Option<(
        String,
        String,
        String,
        i64,
        Option<i64>,
        Option<i64>,
        String,
    )> = sqlx::query_as(
        "SELECT id, tenant_id, scopes, created_at, last_used_at, revoked_at, key_hash \
             FROM api_keys WHERE key_hash = $1",
    )
    .bind(&hash)
    .fetch_optional(&db.pool)
    .await?;
    let Some((id, tenant_id, scopes, created_at, last_used_at, revoked_at, stored)) = row else {
        return Ok(None);
    };
    if !auth::constant_time_eq(stored.as_bytes(), hash.as_bytes()) || revoked_at.is_some() {
        return Ok(None);
    }
    let record = KeyRecord::try_from(Row {
        id,
        tenant_id,
        scopes,
        created_at,
        last_used_at,
        revoked_at,
    })?;
    Ok(Some(record))
}

/// Records a use of the key, at most once a minute (a write per request would contend with
/// the workers for SQLite's one writer).
pub async fn touch(db: &Db, key: &KeyRecord) -> Result<(), StoreError> {
    let now = now_ms();
    if key.last_used_at.is_some_and(|t| now - t < 60_000) {
        return Ok(());
    }
    sqlx::query("UPDATE api_keys SET last_used_at = $1 WHERE id = $2")
        .bind(now)
        .bind(&key.id)
        .execute(&db.pool)
        .await?;
    Ok(())
}

/// Whether any key was ever created: from then on every `/v1` request needs one. Revoked keys
/// count, so revoking the last key locks the API instead of opening it.
pub async fn any_exist(db: &Db) -> Result<bool, StoreError> {
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM (SELECT 1 FROM api_keys LIMIT 1) AS k")
        .fetch_one(&db.pool)
        .await?;
    Ok(n > 0)
}

/// How many unrevoked keys exist (the start-up check).
pub async fn count_live(db: &Db) -> Result<i64, StoreError> {
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM api_keys WHERE revoked_at IS NULL")
        .fetch_one(&db.pool)
        .await?;
    Ok(n)
}

/// Keys newest first; of one tenant, or of all when `tenant` is `None` (the CLI).
pub async fn list(
    db: &Db,
    tenant: Option<&str>,
    limit: u32,
    cursor: Option<&Cursor>,
) -> Result<Page<KeyRecord>, StoreError> {
    let (t, id) = match cursor {
        Some(c) => (c.created_at, c.id.clone()),
        None => (i64::MAX, String::new()),
    };
    let rows: Vec<Row> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM api_keys WHERE ($1 IS NULL OR tenant_id = $1) \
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
        .map(KeyRecord::try_from)
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Page::from_rows(items, limit, |x| (x.created_at, &x.id)))
}

/// Revokes key `id` (of `tenant`, or of any tenant when `None`); the next request with it is
/// refused. Returns the key as it is now; `None` when there is no such key.
pub async fn revoke(
    db: &Db,
    tenant: Option<&str>,
    id: &str,
) -> Result<Option<KeyRecord>, StoreError> {
    sqlx::query(
        "UPDATE api_keys SET revoked_at = $1 \
         WHERE id = $2 AND ($3 IS NULL OR tenant_id = $3) AND revoked_at IS NULL",
    )
    .bind(now_ms())
    .bind(id)
    .bind(tenant)
    .execute(&db.pool)
    .await?;
    let row: Option<Row> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {COLUMNS} FROM api_keys WHERE id = $1 AND ($2 IS NULL OR tenant_id = $2)"
    )))
    .bind(id)
    .bind(tenant)
    .fetch_optional(&db.pool)
    .await?;
    row.map(KeyRecord::try_from).transpose()
}

/// Makes sure the tenant has its settings row (a webhook secret).
async fn ensure_tenant(db: &Db, tenant: &str) -> Result<(), StoreError> {
    let secret =
        auth::generate_secret().map_err(|e| StoreError::Corrupt(format!("random: {e}")))?;
    let now = now_ms();
    sqlx::query(
        "INSERT INTO tenants (id, webhook_secret, created_at, updated_at) VALUES ($1, $2, $3, $3) \
         ON CONFLICT (id) DO NOTHING",
    )
    .bind(tenant)
    .bind(secret)
    .bind(now)
    .execute(&db.pool)
    .await?;
    Ok(())
}

/// The tenant's webhook signing secret (made on first use).
pub async fn webhook_secret(db: &Db, tenant: &str) -> Result<String, StoreError> {
    ensure_tenant(db, tenant).await?;
    let s: String = sqlx::query_scalar("SELECT webhook_secret FROM tenants WHERE id = $1")
        .bind(tenant)
        .fetch_one(&db.pool)
        .await?;
    Ok(s)
}

/// Replaces the tenant's webhook secret; deliveries from now on are signed with the new one.
pub async fn rotate_webhook_secret(db: &Db, tenant: &str) -> Result<String, StoreError> {
    ensure_tenant(db, tenant).await?;
    let secret =
        auth::generate_secret().map_err(|e| StoreError::Corrupt(format!("random: {e}")))?;
    sqlx::query("UPDATE tenants SET webhook_secret = $1, updated_at = $2 WHERE id = $3")
        .bind(&secret)
        .bind(now_ms())
        .bind(tenant)
        .execute(&db.pool)
        .await?;
    Ok(secret)
}
