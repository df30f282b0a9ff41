//! Persistence: the SQL database (rows, always filtered by tenant) and the blob store
//! (content-addressed files). No HTTP here; the API maps `StoreError` in `api/error.rs`.

pub mod blobs;
pub mod db;
pub mod fits;
pub mod jobs;
pub mod meshes;
pub mod models;
pub mod surfaces;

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
    #[error("database URL scheme `{0}` is not supported by this build; use sqlite://PATH")]
    UnsupportedDatabase(String),
    #[error("io: {0}")]
    Io(#[from] std::io::Error),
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
        let created_at = t.parse().ok()?;
        uuid::Uuid::parse_str(id).ok()?;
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
