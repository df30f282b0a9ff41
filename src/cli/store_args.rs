//! Where the data lives: the flags every command that opens the store shares (`serve`,
//! `worker`, `keys`, `audit`), flattened into each command's arguments.

use std::path::PathBuf;

use clap::Args;

#[derive(Debug, Clone, Args)]
pub struct StoreArgs {
    /// Directory of the SQLite database (`aorta-ssm.db`) and the blobs; created on start.
    #[arg(long, env = "AORTA_SSM_DATA_DIR", default_value = "./data")]
    pub data_dir: PathBuf,
    /// Database URL; default `sqlite://<data-dir>/aorta-ssm.db`.
    #[arg(long, env = "AORTA_SSM_DATABASE_URL")]
    pub database_url: Option<String>,
    /// Blob store: `file://DIR` or `s3://BUCKET/PREFIX`; default `file://<data-dir>/blobs`.
    /// For S3 the endpoint, region and credentials come from the flags below, else from the
    /// usual `AWS_*` variables (`AWS_ENDPOINT_URL`, `AWS_REGION`, `AWS_ACCESS_KEY_ID`,
    /// `AWS_SECRET_ACCESS_KEY`, `AWS_SESSION_TOKEN`).
    #[arg(long, env = "AORTA_SSM_BLOB_URL")]
    pub blob_url: Option<String>,
    /// S3-compatible endpoint (`http://127.0.0.1:9000`); default: AWS. A plain http:// endpoint
    /// is allowed.
    #[arg(long)]
    pub s3_endpoint: Option<String>,
    /// S3 region (default `AWS_REGION`, else `us-east-1`).
    #[arg(long)]
    pub s3_region: Option<String>,
    /// S3 access key id (default `AWS_ACCESS_KEY_ID`).
    #[arg(long)]
    pub s3_access_key_id: Option<String>,
    /// S3 secret access key (default `AWS_SECRET_ACCESS_KEY`; prefer the variable, a flag shows
    /// in the process list).
    #[arg(long)]
    pub s3_secret_access_key: Option<String>,
    /// Allow a plain-HTTP S3 endpoint (implied by an http:// --s3-endpoint).
    #[arg(long)]
    pub s3_allow_http: bool,
}

impl StoreArgs {
    /// A default config rooted at these locations.
    pub fn config(&self) -> crate::service::Config {
        let mut c = crate::service::Config::new(&self.data_dir);
        c.database_url = self.database_url.clone();
        c.blob_url = self.blob_url.clone();
        c.s3 = crate::service::config::S3Options {
            endpoint: self.s3_endpoint.clone(),
            region: self.s3_region.clone(),
            access_key_id: self.s3_access_key_id.clone(),
            secret_access_key: self.s3_secret_access_key.clone(),
            allow_http: self.s3_allow_http.then_some(true),
        };
        c
    }
}
