//! `aorta-ssm keys`: create, list and revoke API keys, and show or rotate a tenant's webhook
//! secret, directly on the database `serve` uses (same `--data-dir` / `--database-url`).

use clap::{Args, Subcommand};

use super::store_args::StoreArgs;
use crate::service::auth::Scopes;
use crate::service::store::{Db, keys, to_datetime};

#[derive(Debug, Clone, Args)]
pub struct KeysArgs {
    #[command(subcommand)]
    pub command: KeysCommand,
}

#[derive(Debug, Clone, Subcommand)]
pub enum KeysCommand {
    /// Create a key; prints the key alone on stdout (it is shown only this once).
    Create {
        /// The tenant the key acts for (letters, digits, `-`, `_`, `.`; at most 64).
        #[arg(long)]
        tenant: String,
        /// Comma-separated scopes: `read`, `write`, `admin` (the highest named decides).
        #[arg(long, default_value = "read")]
        scopes: String,
        #[command(flatten)]
        store: StoreArgs,
    },
    /// List keys (id, tenant, scopes, created, last used, revoked); never the keys themselves.
    List {
        /// Only this tenant's keys.
        #[arg(long)]
        tenant: Option<String>,
        #[command(flatten)]
        store: StoreArgs,
    },
    /// Revoke a key by id; the next request with it is refused.
    Revoke {
        id: String,
        #[command(flatten)]
        store: StoreArgs,
    },
    /// Print a tenant's webhook signing secret, or replace it with `--rotate`.
    WebhookSecret {
        #[arg(long)]
        tenant: String,
        #[arg(long)]
        rotate: bool,
        #[command(flatten)]
        store: StoreArgs,
    },
}

/// Opens the database of `store` (creating the data directory, applying migrations).
pub(crate) async fn open(store: &StoreArgs) -> anyhow::Result<Db> {
    let config = store.config();
    std::fs::create_dir_all(&config.data_dir)?;
    Ok(Db::connect(&config.database_url()).await?)
}

fn time(ms: Option<i64>) -> String {
    ms.map_or_else(|| "-".to_string(), |t| to_datetime(t).to_rfc3339())
}

pub fn run(args: KeysArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(async move {
        match args.command {
            KeysCommand::Create {
                tenant,
                scopes,
                store,
            } => {
                anyhow::ensure!(
                    keys::valid_tenant(&tenant),
                    "tenant `{tenant}` is not a valid name: 1 to 64 letters, digits, `-`, `_` or `.`"
                );
                let scopes = Scopes::parse(&scopes).map_err(anyhow::Error::msg)?;
                let db = open(&store).await?;
                let (record, secret) = keys::create(&db, &tenant, &scopes).await?;
                db.close().await;
                eprintln!(
                    "created key {} for tenant {tenant} with scopes {}; it is shown only now",
                    record.id,
                    scopes.to_list()
                );
                println!("{secret}");
            }
            KeysCommand::List { tenant, store } => {
                let db = open(&store).await?;
                println!("id\ttenant\tscopes\tcreated\tlast_used\trevoked");
                let mut cursor = None;
                loop {
                    let page = keys::list(&db, tenant.as_deref(), 200, cursor.as_ref()).await?;
                    for k in &page.items {
                        println!(
                            "{}\t{}\t{}\t{}\t{}\t{}",
                            k.id,
                            k.tenant_id,
                            k.scopes.to_list(),
                            time(Some(k.created_at)),
                            time(k.last_used_at),
                            time(k.revoked_at)
                        );
                    }
                    match page.next_cursor {
                        Some(c) => cursor = Some(c),
                        None => break,
                    }
                }
                db.close().await;
            }
            KeysCommand::Revoke { id, store } => {
                let db = open(&store).await?;
                let found = keys::revoke(&db, None, &id).await?;
                db.close().await;
                let k = found.ok_or_else(|| anyhow::anyhow!("no key with id {id}"))?;
                eprintln!("key {} of tenant {} is revoked", k.id, k.tenant_id);
            }
            KeysCommand::WebhookSecret {
                tenant,
                rotate,
                store,
            } => {
                anyhow::ensure!(keys::valid_tenant(&tenant), "tenant `{tenant}` is not valid");
                let db = open(&store).await?;
                let secret = if rotate {
                    keys::rotate_webhook_secret(&db, &tenant).await?
                } else {
                    keys::webhook_secret(&db, &tenant).await?
                };
                db.close().await;
                println!("{secret}");
            }
        }
        Ok(())
    })
}
