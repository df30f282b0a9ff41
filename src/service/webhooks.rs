//! Signed webhooks: when a job that asked for a `callback_url` ends, its JSON is POSTed there
//! with `X-Aorta-Ssm-Signature: sha256=<hex HMAC-SHA256 of the body>` under the tenant's
//! secret. Deliveries are rows (`store/webhooks.rs`) claimed with a lease and retried with
//! exponential back-off until the retry window passes, across restarts.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use hmac::{KeyInit, Mac};
use sha2::Sha256;
use tokio::sync::watch;
use tokio::task::JoinHandle;

use super::app::AppState;
use super::auth::destination::{self, AllowList};
use super::store::webhooks::{Attempt, Delivery};
use super::store::{self, StoreError, now_ms};

tokio::task_local! {
    /// The checked `callback_url` of the request being handled: set by the API guard around
    /// the handler, read by `jobs::enqueue` so every job-queuing route takes it without a
    /// per-handler change.
    pub static CALLBACK_URL: String;
}

/// The callback of the request this task is handling, if it gave one.
pub fn current_callback() -> Option<String> {
    CALLBACK_URL.try_with(Clone::clone).ok()
}

/// `sha256=<hex>`: the HMAC-SHA256 of `body` under `secret`, as the signature header carries it.
pub fn sign(secret: &str, body: &[u8]) -> String {
    let mut mac = <hmac::Hmac<Sha256> as KeyInit>::new_from_slice(secret.as_bytes())
        .expect("HMAC takes keys of any length");
    mac.update(body);
    format!("sha256={}", super::auth::hex(&mac.finalize().into_bytes()))
}

/// Longest wait between two attempts.
const MAX_BACKOFF: Duration = Duration::from_secs(300);
/// How long a claimed delivery is ours before another sender may take it.
const LEASE: Duration = Duration::from_secs(30);

/// The wait after the `n`-th failed attempt: `base * 2^(n-1)`, at most `MAX_BACKOFF`.
pub fn backoff(base: Duration, n: u32) -> Duration {
    let factor = 2u32.saturating_pow(n.saturating_sub(1).min(20));
    base.saturating_mul(factor).min(MAX_BACKOFF)
}

/// Resolves webhook host names under the destination rules at connect time, so a name that
/// passed the check when the job was queued cannot be re-pointed at a private address later.
struct GuardedResolver {
    allow: AllowList,
}

impl reqwest::dns::Resolve for GuardedResolver {
    fn resolve(&self, name: reqwest::dns::Name) -> reqwest::dns::Resolving {
        let allow = self.allow.clone();
        let host = name.as_str().to_string();
        Box::pin(async move {
            let url = url::Url::parse(&format!("http://{host}/"))?;
            let addrs: Vec<SocketAddr> = destination::resolve(&url, &allow).await?;
            Ok::<_, Box<dyn std::error::Error + Send + Sync>>(
                Box::new(addrs.into_iter()) as reqwest::dns::Addrs
            )
        })
    }
}

/// The webhook HTTP client: http and https (rustls with the ring provider; the system's roots,
/// plus the certificates of `config.webhook_ca_file`), no redirects, no proxy, names resolved
/// under the destination rules.
pub fn client(config: &super::Config, allow: &AllowList) -> anyhow::Result<reqwest::Client> {
    // The process-wide rustls provider (another part of the process may have installed it).
    // ring's lacks the post-quantum key exchange of aws-lc-rs, which needs a large C build;
    // classical ECDHE is what webhook receivers offer today.
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    let base = || {
        reqwest::Client::builder()
            // A redirect could lead anywhere, past the destination rules.
            .redirect(reqwest::redirect::Policy::none())
            .no_proxy()
            .timeout(config.webhook_timeout)
            .dns_resolver(Arc::new(GuardedResolver {
                allow: allow.clone(),
            }))
            .user_agent(concat!("aorta-ssm/", env!("CARGO_PKG_VERSION")))
    };
    let built = match &config.webhook_ca_file {
        Some(path) => {
            let pem = std::fs::read(path).map_err(|e| {
                anyhow::anyhow!("reading the webhook CA file {}: {e}", path.display())
            })?;
            let certs = reqwest::Certificate::from_pem_bundle(&pem).map_err(|e| {
                anyhow::anyhow!(
                    "the webhook CA file {} is not PEM certificates: {e}",
                    path.display()
                )
            })?;
            if certs.is_empty() {
                anyhow::bail!(
                    "the webhook CA file {} holds no certificate",
                    path.display()
                );
            }
            base().tls_certs_merge(certs).build()
        }
        None => base().build().or_else(|e| {
            // No system roots (a bare container): http webhooks still work, https ones fail
            // at delivery with an unknown issuer until a CA file is given.
            tracing::warn!(
                error = %e,
                "no CA certificates on this system; https webhooks need --webhook-ca-file"
            );
            base().tls_certs_only([]).build()
        }),
    };
    built.map_err(|e| anyhow::anyhow!("building the webhook client: {e}"))
}

/// Sends due deliveries until `shutdown` turns true (in `serve` and in every `worker`
/// process: each delivery is claimed with a lease in the database, so one process sends it).
pub fn spawn(
    state: AppState,
    allow: AllowList,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<JoinHandle<()>> {
    let client = client(&state.config, &allow)?;
    let sender = Sender {
        state,
        client,
        allow,
    };
    Ok(tokio::spawn(async move {
        loop {
            if *shutdown.borrow() {
                return;
            }
            loop {
                match store::webhooks::claim_due(&sender.state.db, LEASE).await {
                    Ok(Some(d)) => sender.deliver(d).await,
                    Ok(None) => break,
                    Err(e) => {
                        tracing::warn!(error = %e, "webhook queue unavailable");
                        break;
                    }
                }
            }
            tokio::select! {
                _ = shutdown.changed() => {}
                _ = tokio::time::sleep(sender.state.config.poll_interval) => {}
            }
        }
    }))
}

struct Sender {
    state: AppState,
    client: reqwest::Client,
    allow: AllowList,
}

impl Sender {
    /// One attempt: the body (fixed at the first attempt), its signature, the POST, and the
    /// record of how it went. Logs carry the delivery and job ids, never the URL.
    async fn deliver(&self, d: Delivery) {
        let attempt = match self.attempt(&d).await {
            Ok(a) => a,
            Err(e) => {
                tracing::warn!(delivery = %d.id, error = %e, "webhook attempt not made");
                return;
            }
        };
        match &attempt {
            Attempt::Delivered { status } => {
                tracing::info!(delivery = %d.id, job = %d.job_id, status, "webhook delivered");
            }
            Attempt::Failed {
                status, retry_at, ..
            } => tracing::info!(
                delivery = %d.id, job = %d.job_id, status = ?status,
                retrying = retry_at.is_some(), "webhook attempt failed"
            ),
        }
        if let Err(e) = store::webhooks::record(&self.state.db, &d.id, &attempt).await {
            tracing::warn!(delivery = %d.id, error = %e, "webhook attempt not recorded");
        }
    }

    async fn attempt(&self, d: &Delivery) -> Result<Attempt, StoreError> {
        let st = &self.state;
        let now = now_ms();
        let body = match &d.body {
            Some(b) => b.clone(),
            None => {
                let Some(mut job) = store::jobs::get(&st.db, &d.tenant_id, &d.job_id).await? else {
                    return Ok(Attempt::Failed {
                        status: None,
                        error: "the job no longer exists".into(),
                        retry_at: None,
                    });
                };
                // The body is the job as it ended; its delivery state is on the job itself.
                job.webhook = None;
                let body = serde_json::to_string(&super::api::jobs::JobDto::from(job))
                    .map_err(|e| StoreError::Corrupt(format!("job JSON: {e}")))?;
                store::webhooks::set_body(&st.db, &d.id, &body, now).await?;
                body
            }
        };
        let first = d.first_attempt_at.unwrap_or(now);
        let retry_at = {
            let n = u32::try_from(d.attempts + 1).unwrap_or(u32::MAX);
            let within = now.saturating_sub(first)
                < i64::try_from(st.config.webhook_retry_window.as_millis()).unwrap_or(i64::MAX);
            within.then(|| {
                now.saturating_add(
                    i64::try_from(backoff(st.config.webhook_backoff, n).as_millis())
                        .unwrap_or(i64::MAX),
                )
            })
        };
        let failed = |status: Option<i64>, error: String| Attempt::Failed {
            status,
            error,
            retry_at,
        };
        // Checked again at each attempt: the allow list may have changed since the job was
        // queued, and literal addresses do not pass through the resolver.
        let url = match destination::parse_url(&d.url) {
            Ok(u) => u,
            Err(e) => return Ok(failed(None, e.to_string())),
        };
        if let Err(e) = destination::resolve(&url, &self.allow).await {
            return Ok(failed(None, e.to_string()));
        }
        let secret = store::keys::webhook_secret(&st.db, &d.tenant_id).await?;
        let signature = sign(&secret, body.as_bytes());
        let sent = self
            .client
            .post(url)
            .header("content-type", "application/json")
            .header("x-aorta-ssm-signature", signature)
            .header("x-aorta-ssm-delivery", &d.id)
            .header("x-aorta-ssm-job", &d.job_id)
            .body(body)
            .send()
            .await;
        Ok(match sent {
            Ok(resp) if resp.status().is_success() => Attempt::Delivered {
                status: i64::from(resp.status().as_u16()),
            },
            Ok(resp) => failed(
                Some(i64::from(resp.status().as_u16())),
                format!("the receiver answered {}", resp.status()),
            ),
            Err(e) => failed(None, describe(&e)),
        })
    }
}

/// A transport error in words that name no URL.
fn describe(e: &reqwest::Error) -> String {
    if e.is_timeout() {
        "the receiver did not answer in time".into()
    } else if e.is_connect() {
        "could not connect to the receiver".into()
    } else {
        "the request to the receiver failed".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signature_is_the_hex_hmac_of_the_body() {
        // RFC 4231 test case 2.
        assert_eq!(
            sign("Jefe", b"what do ya want for nothing?"),
            "sha256=5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
        );
    }

    #[test]
    fn backoff_doubles_up_to_five_minutes() {
        let b = Duration::from_secs(5);
        assert_eq!(backoff(b, 1), Duration::from_secs(5));
        assert_eq!(backoff(b, 2), Duration::from_secs(10));
        assert_eq!(backoff(b, 4), Duration::from_secs(40));
        assert_eq!(backoff(b, 30), MAX_BACKOFF);
        // Attempts in the default hour: enough for a receiver down for ten minutes.
        let total: Duration = (1..=7).map(|n| backoff(b, n)).sum();
        assert!(total >= Duration::from_secs(600), "{total:?}");
    }
}
