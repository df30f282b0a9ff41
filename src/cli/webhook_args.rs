//! The webhook flags `serve` and `worker` share: both run the delivery loop (each delivery is
//! claimed with a lease in the database, so several processes send it once).

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use crate::service::Config;

#[derive(Debug, Clone, Args)]
pub struct WebhookArgs {
    /// Webhook destinations allowed although loopback, link-local or private: networks
    /// (`10.0.0.0/8`), addresses or host names, comma-separated.
    #[arg(long, env = "AORTA_SSM_WEBHOOK_ALLOW", value_delimiter = ',')]
    pub webhook_allow: Vec<String>,
    /// Seconds a webhook delivery keeps being retried after its first attempt (at least 600).
    #[arg(long, env = "AORTA_SSM_WEBHOOK_RETRY_SECS", default_value_t = Config::DEFAULT_WEBHOOK_RETRY_SECS)]
    pub webhook_retry_secs: u64,
    /// Seconds before the second webhook attempt; doubled after each failure, up to 300.
    #[arg(long, env = "AORTA_SSM_WEBHOOK_BACKOFF_SECS", default_value_t = 5)]
    pub webhook_backoff_secs: u64,
    /// PEM file of certificates trusted for https webhook receivers, besides the system's
    /// roots (e.g. the hospital's certificate authority).
    #[arg(long, env = "AORTA_SSM_WEBHOOK_CA_FILE")]
    pub webhook_ca_file: Option<PathBuf>,
}

impl WebhookArgs {
    /// Writes these flags into `c`.
    pub fn apply(&self, c: &mut Config) {
        c.webhook_allow = self.webhook_allow.clone();
        c.webhook_retry_window = Duration::from_secs(self.webhook_retry_secs.max(600));
        c.webhook_backoff = Duration::from_secs(self.webhook_backoff_secs.max(1));
        c.webhook_ca_file = self.webhook_ca_file.clone();
    }
}
