//! Process incarnations: every process that runs workers registers one row in `workers` (its
//! id, host key, pid and the kernel's start time of that pid) and beats it every few seconds.
//! Leases name their owner as `<incarnation>/<n>`, so when an incarnation is known dead its
//! leases can be expired at once (`queue::expire_incarnation`) instead of being waited out.
//!
//! "Known dead" is decided only where it can be decided: by a process on the same host (same
//! host name, kernel boot and pid namespace, so the pid means the same process) that finds the
//! pid gone, or reused by a process started at another time. A restarted process therefore
//! reclaims its dead predecessor's jobs the moment it starts, and any live process on the host
//! does so within a heartbeat. Across hosts nothing is guessed: the short lease (10 s by
//! default, renewed every third of it) bounds the wait. A clean stop marks the row stopped.

use std::time::Duration;

use crate::service::store::{Db, StoreError, now_ms};

/// Identifies "this machine, this kernel boot, this pid namespace": pids compare only within it.
pub fn host_key() -> String {
    let read = |p: &str| {
        std::fs::read_to_string(p)
            .map(|s| s.trim().to_string())
            .unwrap_or_default()
    };
    let host = read("/proc/sys/kernel/hostname");
    let boot = read("/proc/sys/kernel/random/boot_id");
    let pidns = std::fs::read_link("/proc/self/ns/pid")
        .map(|p| p.to_string_lossy().to_string())
        .unwrap_or_default();
    if boot.is_empty() || pidns.is_empty() {
        // No procfs (not Linux): no pid can be checked; an empty key is never matched.
        return String::new();
    }
    format!("{host}|{boot}|{pidns}")
}

/// The kernel's start time of process `pid` (clock ticks since boot, field 22 of
/// `/proc/<pid>/stat`), or `None` when there is no such process.
pub fn process_start(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may contain spaces: count after it.
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

/// Whether the process recorded as (`pid`, `start`) on this host is still running.
fn alive(pid: i64, start: Option<i64>) -> bool {
    let Ok(pid) = u32::try_from(pid) else {
        return false;
    };
    match (process_start(pid), start) {
        (None, _) => false,
        (Some(now), Some(then)) => i64::try_from(now).ok() == Some(then),
        // Start time unknown when it registered: a live pid is taken as the same process.
        (Some(_), None) => true,
    }
}

/// This process's registration.
#[derive(Debug, Clone)]
pub struct Incarnation {
    pub id: String,
    pub host: String,
}

impl Incarnation {
    /// A fresh id for this process (`<pid>-<uuid>`), not yet registered.
    pub fn new() -> Incarnation {
        Incarnation {
            id: format!("{}-{}", std::process::id(), uuid::Uuid::new_v4().simple()),
            host: host_key(),
        }
    }

    /// Registers the row.
    pub async fn register(&self, db: &Db) -> Result<(), StoreError> {
        let pid = std::process::id();
        let start = process_start(pid).and_then(|s| i64::try_from(s).ok());
        let now = now_ms();
        sqlx::query(
            "INSERT INTO workers (id, host, pid, proc_start, started_at, heartbeat_at) \
             VALUES ($1, $2, $3, $4, $5, $5) ON CONFLICT (id) DO NOTHING",
        )
        .bind(&self.id)
        .bind(&self.host)
        .bind(i64::from(pid))
        .bind(start)
        .bind(now)
        .execute(&db.pool)
        .await?;
        Ok(())
    }

    /// Beats the row.
    pub async fn beat(&self, db: &Db) -> Result<(), StoreError> {
        sqlx::query("UPDATE workers SET heartbeat_at = $1 WHERE id = $2")
            .bind(now_ms())
            .bind(&self.id)
            .execute(&db.pool)
            .await?;
        Ok(())
    }

    /// Marks the row stopped (clean shutdown).
    pub async fn stop(&self, db: &Db) -> Result<(), StoreError> {
        sqlx::query("UPDATE workers SET stopped_at = $1 WHERE id = $2 AND stopped_at IS NULL")
            .bind(now_ms())
            .bind(&self.id)
            .execute(&db.pool)
            .await?;
        Ok(())
    }

    /// Finds the incarnations of this host that died without stopping, marks them stopped and
    /// expires their leases. Returns the leases expired.
    pub async fn reap(&self, db: &Db) -> Result<u64, StoreError> {
        if self.host.is_empty() {
            return Ok(0);
        }
        let rows: Vec<(String, i64, Option<i64>)> = sqlx::query_as(
            "SELECT id, pid, proc_start FROM workers \
             WHERE host = $1 AND stopped_at IS NULL AND id <> $2",
        )
        .bind(&self.host)
        .bind(&self.id)
        .fetch_all(&db.pool)
        .await?;
        let mut expired = 0;
        for (id, pid, start) in rows {
            if alive(pid, start) {
                continue;
            }
            let n = super::queue::expire_incarnation(db, &id).await?;
            sqlx::query("UPDATE workers SET stopped_at = $1 WHERE id = $2 AND stopped_at IS NULL")
                .bind(now_ms())
                .bind(&id)
                .execute(&db.pool)
                .await?;
            if n > 0 {
                tracing::warn!(incarnation = %id, leases = n, "worker process died; its jobs are claimable now");
            }
            expired += n;
        }
        // Rows of processes stopped a week ago tell nothing any more.
        sqlx::query("DELETE FROM workers WHERE stopped_at IS NOT NULL AND stopped_at < $1")
            .bind(now_ms() - 7 * 24 * 3600 * 1000)
            .execute(&db.pool)
            .await?;
        Ok(expired)
    }
}

impl Default for Incarnation {
    fn default() -> Self {
        Self::new()
    }
}

/// How often a registered process beats and looks for dead neighbours.
pub const HEARTBEAT: Duration = Duration::from_secs(2);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_is_alive_and_a_wrong_start_time_is_not() {
        let pid = std::process::id();
        let start = process_start(pid).expect("procfs") as i64;
        assert!(alive(i64::from(pid), Some(start)));
        assert!(!alive(i64::from(pid), Some(start + 1)), "a reused pid");
        assert!(!alive(i64::from(u32::MAX), Some(1)));
        assert!(!host_key().is_empty());
    }
}
