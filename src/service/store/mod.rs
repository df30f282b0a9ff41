//! Persistence: the SQL database (rows, always filtered by tenant) and the blob store
//! (content-addressed files). No HTTP here; the API maps `StoreError` in `api/error.rs`.

pub mod audit;
pub mod blobs;
pub mod db;
pub mod fits;
pub mod jobs;
pub mod keys;
pub mod meshes;
pub mod models;
pub mod surfaces;
pub mod usage;
pub mod webhooks;

pub use blobs::BlobStore;
pub use db::Db;

/// What can go wrong below the API. Not-found is not an error here: lookups return `Option`.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    #[error("database migration: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("blob store: {0}")]
    Blob(#[from] object_store::Error),
    #[error("stored data is corrupt: {0}")]
    Corrupt(String),
    #[error(
        "database URL scheme `{0}` is not supported by this build; use sqlite://PATH or postgres://..."
    )]
    UnsupportedDatabase(String),
    #[error("io: {0}")]
    Io(#[from] std::io::Error),
    #[error("blob store URL {0}")]
    BadBlobUrl(String),
}

/// Milliseconds since the Unix epoch, the time unit of every stored timestamp.
pub fn now_ms() -> i64 {
    chrono::Utc::now().timestamp_millis()
}

/// A stored timestamp as a UTC date-time (RFC 3339 when serialised).
pub fn to_datetime(ms: i64) -> chrono::DateTime<chrono::Utc> {
    chrono::DateTime::from_timestamp_millis(ms).unwrap_or_default()
}

/// An opaque list cursor: the sort key (created_at, id) of the last item returned.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cursor {
    pub created_at: i64,
    pub id: String,
}

impl Cursor {
    pub fn encode(&self) -> String {
        format!("{}_{}", self.created_at, self.id)
    }

    /// `None` for a string this service did not produce.
    pub fn decode(s: &str) -> Option<Cursor> {
        let (t, id) = s.split_once('_')?;
        // Exactly what `encode` writes (the OpenAPI document's pattern): digits, and the
        // canonical hyphenated lower-case id.
        if t.is_empty()
            || !t
                .trim_start_matches('-')
                .bytes()
                .all(|b| b.is_ascii_digit())
        {
            return None;
        }
        let created_at = t.parse().ok()?;
        if uuid::Uuid::parse_str(id).ok()?.to_string() != id {
            return None;
        }
        Some(Cursor {
            created_at,
            id: id.to_string(),
        })
    }
}

/// One page of a listing.
#[derive(Debug, Clone)]
pub struct Page<T> {
    pub items: Vec<T>,
    pub next_cursor: Option<Cursor>,
}

impl<T> Page<T> {
    /// A page from up to `limit + 1` rows fetched in order: the extra row, when present, only
    /// says that another page exists, and the cursor is the sort key of the last item kept.
    pub fn from_rows(mut items: Vec<T>, limit: u32, key: impl Fn(&T) -> (i64, &str)) -> Page<T> {
        let next_cursor = if items.len() > limit as usize {
            items.truncate(limit as usize);
            items.last().map(|x| {
                let (created_at, id) = key(x);
                Cursor {
                    created_at,
                    id: id.to_string(),
                }
            })
        } else {
            None
        };
        Page { items, next_cursor }
    }
}

/// One page of a tenant's rows of `table`, newest first, only those whose `parent_column`
/// equals `parent` when one is given: the keyset query that the surface and fit listings share.
/// `table`, `columns` and `parent_column` are the callers' constants, never request input.
pub(crate) async fn list_children<Row, R>(
    db: &Db,
    [table, columns, parent_column]: [&'static str; 3],
    tenant: &str,
    parent: Option<&str>,
    limit: u32,
    cursor: Option<&Cursor>,
    key: impl Fn(&R) -> (i64, &str),
) -> Result<Page<R>, StoreError>
where
    Row: for<'r> sqlx::FromRow<'r, sqlx::any::AnyRow> + Send + Unpin,
    R: TryFrom<Row, Error = StoreError>,
{
    let (t, id) = match cursor {
        Some(c) => (c.created_at, c.id.clone()),
        None => (i64::MAX, String::new()),
    };
    let rows: Vec<Row> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {columns} FROM {table} WHERE tenant_id = $1 \
         AND ($2 IS NULL OR {parent_column} = $2) \
         AND (created_at < $3 OR (created_at = $3 AND id < $4) OR $5) \
         ORDER BY created_at DESC, id DESC LIMIT $6"
    )))
    .bind(tenant)
    .bind(parent)
    .bind(t)
    .bind(id)
    .bind(cursor.is_none())
    .bind(i64::from(limit) + 1)
    .fetch_all(&db.pool)
    .await?;
    let items = rows
        .into_iter()
        .map(R::try_from)
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Page::from_rows(items, limit, key))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cursor_round_trips_and_rejects_foreign_strings() {
        let c = Cursor {
            created_at: 1_700_000_000_123,
            id: uuid::Uuid::new_v4().to_string(),
        };
        assert_eq!(Cursor::decode(&c.encode()), Some(c));
        assert_eq!(Cursor::decode("nonsense"), None);
        assert_eq!(Cursor::decode("12_notauuid"), None);
    }
}
