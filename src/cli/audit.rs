//! `aorta-ssm audit`: the audit log from the database `serve` uses, newest first, one JSON
//! object per line (the fields of `GET /v1/audit`).

use clap::Args;

use super::store_args::StoreArgs;
use crate::service::store::audit::{self, AuditFilter};
use crate::service::store::to_datetime;

#[derive(Debug, Clone, Args)]
pub struct AuditArgs {
    /// Only this tenant's entries (default: every tenant's).
    #[arg(long)]
    pub tenant: Option<String>,
    /// Entries at or after this time (RFC 3339).
    #[arg(long)]
    pub since: Option<String>,
    /// Entries before this time (RFC 3339).
    #[arg(long)]
    pub until: Option<String>,
    /// Only entries about this resource id.
    #[arg(long)]
    pub resource: Option<String>,
    /// Most entries to print.
    #[arg(long, default_value_t = 1000)]
    pub limit: usize,
    #[command(flatten)]
    pub store: StoreArgs,
}

fn parse_time(s: Option<&str>) -> anyhow::Result<Option<i64>> {
    s.map(|s| {
        chrono::DateTime::parse_from_rfc3339(s)
            .map(|t| t.timestamp_millis())
            .map_err(|e| anyhow::anyhow!("`{s}` is not an RFC 3339 time: {e}"))
    })
    .transpose()
}

pub fn run(args: AuditArgs) -> anyhow::Result<()> {
    let filter = AuditFilter {
        since: parse_time(args.since.as_deref())?,
        until: parse_time(args.until.as_deref())?,
        resource_id: args.resource.clone(),
    };
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(async move {
        let db = super::keys::open(&args.store).await?;
        let mut cursor = None;
        let mut printed = 0;
        while printed < args.limit {
            let page =
                audit::list(&db, args.tenant.as_deref(), &filter, 200, cursor.as_ref()).await?;
            for r in page.items.iter().take(args.limit - printed) {
                let line = serde_json::json!({
                    "id": r.id,
                    "time": to_datetime(r.created_at),
                    "key_id": r.key_id,
                    "tenant": r.tenant_id,
                    "method": r.method,
                    "route": r.route,
                    "resource_id": r.resource_id,
                    "status": r.status,
                    "request_id": r.request_id,
                });
                println!("{line}");
                printed += 1;
            }
            match page.next_cursor {
                Some(c) => cursor = Some(c),
                None => break,
            }
        }
        db.close().await;
        Ok(())
    })
}
