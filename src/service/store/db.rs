//! The SQL connection pool, on either backend through sqlx's `Any` driver: SQLite (the embedded
//! default, WAL mode with foreign keys) or PostgreSQL (`postgres://...`, shared by many
//! processes). Every query in `store` and `jobs` is written once, in the SQL both engines
//! accept (`$1` placeholders, BIGINT milliseconds, TEXT JSON, 0/1 integers for flags); the few
//! statements that must differ ask `Db::backend`. Migrations are embedded per backend:
//! `migrations/*.sql` for SQLite, `migrations/postgres/*.sql` for PostgreSQL, with the same
//! version numbers (a unit test below keeps them paired).

use std::sync::Once;
use std::time::Duration;

use sqlx::any::{AnyConnectOptions, AnyPoolOptions};
use sqlx::{AnyPool, Executor};

use super::StoreError;

/// Which engine a `Db` talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

impl Backend {
    /// The backend of a database URL, or `None` for a scheme this build does not speak.
    pub fn of_url(url: &str) -> Option<Backend> {
        let scheme = url.split(':').next().unwrap_or("");
        match scheme {
            "sqlite" => Some(Backend::Sqlite),
            "postgres" | "postgresql" => Some(Backend::Postgres),
            _ => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Sqlite => "sqlite",
            Backend::Postgres => "postgres",
        }
    }
}

/// The database handle shared by the API and the workers (cheap to clone).
#[derive(Debug, Clone)]
pub struct Db {
    pub pool: AnyPool,
    pub backend: Backend,
}

static DRIVERS: Once = Once::new();

/// The SQLite URL with `mode=rwc` (create the file when missing) unless a mode was given.
fn sqlite_url(url: &str) -> String {
    if url.contains("mode=") {
        url.to_string()
    } else if url.contains('?') {
        format!("{url}&mode=rwc")
    } else {
        format!("{url}?mode=rwc")
    }
}

impl Db {
    /// Opens (creating if missing, for SQLite) the database at `url` and applies pending
    /// migrations. Several processes may start at once on one PostgreSQL database: sqlx's
    /// migrator takes an advisory lock, so each migration runs once.
    pub async fn connect(url: &str) -> Result<Db, StoreError> {
        DRIVERS.call_once(sqlx::any::install_default_drivers);
        let Some(backend) = Backend::of_url(url) else {
            return Err(StoreError::UnsupportedDatabase(
                url.split(':').next().unwrap_or("").to_string(),
            ));
        };
        let pool = match backend {
            Backend::Sqlite => {
                let options: AnyConnectOptions = sqlite_url(url).parse()?;
                AnyPoolOptions::new()
                    .max_connections(8)
                    .after_connect(|conn, _meta| {
                        Box::pin(async move {
                            // WAL lets readers proceed while a writer commits; NORMAL sync is
                            // durable in WAL mode up to the last checkpointed transaction, the
                            // usual trade-off. Workers and requests write concurrently: wait for
                            // the lock instead of failing.
                            conn.execute(
                                "PRAGMA busy_timeout = 10000; PRAGMA journal_mode = WAL; \
                                 PRAGMA synchronous = NORMAL; PRAGMA foreign_keys = ON;",
                            )
                            .await?;
                            Ok(())
                        })
                    })
                    .connect_with(options)
                    .await?
            }
            Backend::Postgres => {
                let options: AnyConnectOptions = url.parse()?;
                AnyPoolOptions::new()
                    .max_connections(16)
                    .acquire_timeout(Duration::from_secs(30))
                    .connect_with(options)
                    .await?
            }
        };
        match backend {
            Backend::Sqlite => sqlx::migrate!("./migrations").run(&pool).await?,
            Backend::Postgres => sqlx::migrate!("./migrations/postgres").run(&pool).await?,
        }
        Ok(Db { pool, backend })
    }

    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// The row-lock suffix of a claim's `SELECT ... LIMIT 1`: on PostgreSQL
    /// `FOR UPDATE [OF table] SKIP LOCKED`, so concurrent claimers in other processes skip each
    /// other's rows instead of claiming the same one; empty on SQLite, which serialises
    /// writers (the whole `UPDATE ... WHERE id = (SELECT ...)` is one atomic write there).
    pub fn skip_locked(&self, of: Option<&str>) -> String {
        match (self.backend, of) {
            (Backend::Sqlite, _) => String::new(),
            (Backend::Postgres, None) => " FOR UPDATE SKIP LOCKED".to_string(),
            (Backend::Postgres, Some(t)) => format!(" FOR UPDATE OF {t} SKIP LOCKED"),
        }
    }

    /// Readiness: one round trip.
    pub async fn ping(&self) -> Result<(), StoreError> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    pub async fn close(&self) {
        self.pool.close().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Version numbers of the `.sql` files directly in `dir`.
    fn versions(dir: &str) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .filter(|e| e.path().is_file())
            .filter_map(|e| {
                let name = e.file_name().to_string_lossy().to_string();
                name.ends_with(".sql")
                    .then(|| name.split('_').next().unwrap_or("").to_string())
            })
            .collect();
        v.sort();
        v
    }

    #[test]
    fn every_sqlite_migration_has_its_postgres_twin() {
        let root = env!("CARGO_MANIFEST_DIR");
        let sqlite = versions(&format!("{root}/migrations"));
        let postgres = versions(&format!("{root}/migrations/postgres"));
        assert!(!sqlite.is_empty());
        assert_eq!(
            sqlite, postgres,
            "a migration added to migrations/ needs its PostgreSQL version in migrations/postgres/"
        );
    }

    #[test]
    fn backends_by_scheme() {
        assert_eq!(Backend::of_url("sqlite://x.db"), Some(Backend::Sqlite));
        assert_eq!(
            Backend::of_url("postgres://u@h/db"),
            Some(Backend::Postgres)
        );
        assert_eq!(
            Backend::of_url("postgresql://h/db"),
            Some(Backend::Postgres)
        );
        assert_eq!(Backend::of_url("mysql://h/db"), None);
        assert_eq!(sqlite_url("sqlite://a.db"), "sqlite://a.db?mode=rwc");
        assert_eq!(sqlite_url("sqlite://a.db?mode=ro"), "sqlite://a.db?mode=ro");
    }
}
