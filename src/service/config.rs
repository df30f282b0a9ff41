//! Service configuration: where data lives, limits and worker settings. Built by the CLI from
//! flags and `AORTA_SSM_*` environment variables; tests build it directly.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// Everything `serve` needs to know. `Config::new(data_dir)` gives the documented defaults.
#[derive(Debug, Clone)]
pub struct Config {
    /// Address to bind; port 0 picks a free port (tests).
    pub bind: SocketAddr,
    /// Root of the SQLite file and the blob store.
    pub data_dir: PathBuf,
    /// `sqlite://...`; `None` means `<data_dir>/aorta-ssm.db`.
    pub database_url: Option<String>,
    /// Where blobs live: `file:///DIR` or `s3://BUCKET/PREFIX`; `None` means `<data_dir>/blobs`.
    pub blob_url: Option<String>,
    /// S3 connection settings that override the `AWS_*` environment variables.
    pub s3: S3Options,
    /// Job workers in this process (0: the API only; jobs wait for another process).
    pub workers: usize,
    /// Largest accepted upload body (bytes); 413 beyond.
    pub max_upload_bytes: u64,
    /// Largest accepted mesh (faces); 422 beyond.
    pub max_faces: usize,
    /// Largest accepted mesh (vertices).
    pub max_vertices: usize,
    /// Largest accepted label image (voxels); 413 beyond. Decoded voxel data may be at most
    /// 8 bytes per voxel of this.
    pub max_image_voxels: u64,
    /// Whole-request timeout.
    pub request_timeout: Duration,
    /// How long a claimed job stays leased without renewal before another worker may take it.
    pub job_lease: Duration,
    /// How often an idle worker looks for new jobs (it is also woken on enqueue in-process).
    pub poll_interval: Duration,
    /// Attempts before a job that keeps failing transiently is marked failed.
    pub job_max_attempts: u32,
    /// A transiently failed job waits `attempts x retry_backoff` before it is claimable again.
    pub retry_backoff: Duration,
    /// How long shutdown waits for running jobs before leaving them to lease expiry.
    pub shutdown_grace: Duration,
    /// Most meshes one model may be trained from (400 beyond).
    pub max_shapes: usize,
    /// Memory for parsed ready models kept between requests (bytes, estimated; 0 disables).
    pub model_cache_bytes: usize,
    /// Most samples one `POST /v1/models/{id}/samples` may ask for (422 beyond).
    pub max_samples: usize,
    /// Estimated peak memory one job may need (bytes); a training, preprocessing or fit
    /// estimated beyond it is refused with 422 before it is queued (`jobs/budget.rs`). 0 turns
    /// the check off.
    pub job_memory_bytes: u64,
    /// Require an API key on every `/v1` request even before the first key exists.
    pub require_auth: bool,
    /// Most queued + running jobs per tenant (429 beyond; 0: no limit).
    pub max_tenant_jobs: u64,
    /// Most bytes of stored uploads per tenant (429 beyond; 0: no limit).
    pub max_tenant_bytes: u64,
    /// Non-public webhook destinations the operator allows (networks, addresses, host names).
    pub webhook_allow: Vec<String>,
    /// Wait before the second webhook attempt; doubled after each failure up to 5 minutes.
    pub webhook_backoff: Duration,
    /// How long a delivery keeps being retried after its first attempt (at least 10 minutes
    /// by default), then it is `failed`.
    pub webhook_retry_window: Duration,
    /// Time limit of one webhook attempt.
    pub webhook_timeout: Duration,
    /// PEM certificates (one or more) trusted for `https` webhook receivers besides the
    /// system's roots: a hospital's own certificate authority.
    pub webhook_ca_file: Option<PathBuf>,
}

/// S3 settings given as flags; each one left `None` falls back to the usual `AWS_*`
/// environment variable (`AWS_ENDPOINT_URL`, `AWS_REGION`, `AWS_ACCESS_KEY_ID`,
/// `AWS_SECRET_ACCESS_KEY`, `AWS_SESSION_TOKEN`, `AWS_ALLOW_HTTP`), then to the AWS default.
#[derive(Clone, Default)]
pub struct S3Options {
    /// Endpoint of an S3-compatible server (`http://127.0.0.1:9000`); `None`: AWS itself.
    pub endpoint: Option<String>,
    pub region: Option<String>,
    pub access_key_id: Option<String>,
    pub secret_access_key: Option<String>,
    /// Allow a plain-HTTP endpoint (a server on the same host or private network).
    pub allow_http: Option<bool>,
}

impl std::fmt::Debug for S3Options {
    /// Never prints the secret.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("S3Options")
            .field("endpoint", &self.endpoint)
            .field("region", &self.region)
            .field("access_key_id", &self.access_key_id)
            .field(
                "secret_access_key",
                &self.secret_access_key.as_ref().map(|_| "<set>"),
            )
            .field("allow_http", &self.allow_http)
            .finish()
    }
}

impl Config {
    pub const DEFAULT_MAX_UPLOAD_BYTES: u64 = 256 * 1024 * 1024;
    pub const DEFAULT_MAX_FACES: usize = 5_000_000;
    pub const DEFAULT_MAX_SHAPES: usize = 200;
    pub const DEFAULT_MODEL_CACHE_BYTES: usize = 512 * 1024 * 1024;
    pub const DEFAULT_MAX_SAMPLES: usize = 100;
    pub const DEFAULT_JOB_MEMORY_BYTES: u64 = 8 << 30;
    pub const DEFAULT_MAX_TENANT_JOBS: u64 = 100;
    pub const DEFAULT_MAX_TENANT_BYTES: u64 = 50 * 1024 * 1024 * 1024;
    pub const DEFAULT_WEBHOOK_RETRY_SECS: u64 = 3600;

    /// Defaults of SPEC 3, rooted at `data_dir`.
    pub fn new(data_dir: impl Into<PathBuf>) -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: data_dir.into(),
            database_url: None,
            blob_url: None,
            s3: S3Options::default(),
            workers: 2,
            max_upload_bytes: Self::DEFAULT_MAX_UPLOAD_BYTES,
            max_faces: Self::DEFAULT_MAX_FACES,
            max_vertices: Self::DEFAULT_MAX_FACES,
            max_image_voxels: crate::mesh::image::ImageLimits::DEFAULT_MAX_VOXELS,
            request_timeout: Duration::from_secs(120),
            job_lease: Duration::from_secs(10),
            poll_interval: Duration::from_millis(500),
            job_max_attempts: 3,
            retry_backoff: Duration::from_secs(1),
            shutdown_grace: Duration::from_secs(30),
            max_shapes: Self::DEFAULT_MAX_SHAPES,
            model_cache_bytes: Self::DEFAULT_MODEL_CACHE_BYTES,
            max_samples: Self::DEFAULT_MAX_SAMPLES,
            job_memory_bytes: Self::DEFAULT_JOB_MEMORY_BYTES,
            require_auth: false,
            max_tenant_jobs: Self::DEFAULT_MAX_TENANT_JOBS,
            max_tenant_bytes: Self::DEFAULT_MAX_TENANT_BYTES,
            webhook_allow: Vec::new(),
            webhook_backoff: Duration::from_secs(5),
            webhook_retry_window: Duration::from_secs(Self::DEFAULT_WEBHOOK_RETRY_SECS),
            webhook_timeout: Duration::from_secs(10),
            webhook_ca_file: None,
        }
    }

    /// The database URL in effect.
    pub fn database_url(&self) -> String {
        match &self.database_url {
            Some(url) => url.clone(),
            None => format!(
                "sqlite://{}",
                self.data_dir.join("aorta-ssm.db").to_string_lossy()
            ),
        }
    }

    /// Where blobs live (the local object store root when `blob_url` is unset).
    pub fn blob_dir(&self) -> PathBuf {
        self.data_dir.join("blobs")
    }

    /// The blob store URL in effect (`file://` URL of `blob_dir()` by default).
    pub fn blob_url(&self) -> String {
        match &self.blob_url {
            Some(url) => url.clone(),
            None => format!("file://{}", self.blob_dir().to_string_lossy()),
        }
    }

    /// Where uploads are spooled while they stream in.
    pub fn spool_dir(&self) -> PathBuf {
        self.data_dir.join("tmp")
    }

    /// Label image limits derived from the configured maxima.
    pub fn image_limits(&self) -> crate::mesh::image::ImageLimits {
        crate::mesh::image::ImageLimits {
            max_voxels: self.max_image_voxels,
            max_bytes: self.max_image_voxels.saturating_mul(8),
        }
    }

    /// Reader limits derived from the configured maxima.
    pub fn read_limits(&self) -> crate::mesh::io::ReadLimits {
        crate::mesh::io::ReadLimits {
            max_faces: self.max_faces,
            max_vertices: self.max_vertices,
        }
    }
}
