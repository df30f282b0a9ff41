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
}

impl Config {
    pub const DEFAULT_MAX_UPLOAD_BYTES: u64 = 256 * 1024 * 1024;
    pub const DEFAULT_MAX_FACES: usize = 5_000_000;
    pub const DEFAULT_MAX_SHAPES: usize = 200;
    pub const DEFAULT_MODEL_CACHE_BYTES: usize = 512 * 1024 * 1024;
    pub const DEFAULT_MAX_SAMPLES: usize = 100;

    /// Defaults of SPEC 3, rooted at `data_dir`.
    pub fn new(data_dir: impl Into<PathBuf>) -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: data_dir.into(),
            database_url: None,
            workers: 2,
            max_upload_bytes: Self::DEFAULT_MAX_UPLOAD_BYTES,
            max_faces: Self::DEFAULT_MAX_FACES,
            max_vertices: Self::DEFAULT_MAX_FACES,
            max_image_voxels: crate::mesh::image::ImageLimits::DEFAULT_MAX_VOXELS,
            request_timeout: Duration::from_secs(120),
            job_lease: Duration::from_secs(60),
            poll_interval: Duration::from_millis(500),
            job_max_attempts: 3,
            retry_backoff: Duration::from_secs(1),
            shutdown_grace: Duration::from_secs(30),
            max_shapes: Self::DEFAULT_MAX_SHAPES,
            model_cache_bytes: Self::DEFAULT_MODEL_CACHE_BYTES,
            max_samples: Self::DEFAULT_MAX_SAMPLES,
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

    /// Where blobs live (the local object store root).
    pub fn blob_dir(&self) -> PathBuf {
        self.data_dir.join("blobs")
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
