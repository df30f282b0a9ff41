//! The blob store: original upload bytes, content-addressed as `meshes/<sha256>`, behind
//! `object_store` so a local directory (`file://DIR`) and an S3 bucket (`s3://BUCKET/PREFIX`)
//! are the same code.
//!
//! Mesh blobs are shared by every row (of any tenant) with the same bytes, and several
//! processes may share one store. An upload puts the blob, inserts its row, then makes sure the
//! blob is still there (`ensure_mesh`); a removal that finds no row left parks a copy under
//! `trash/meshes/<sha256>/<uuid>`, deletes the blob, counts again and puts the copy back when a
//! row appeared meanwhile (`delete_mesh_unreferenced`). Readers fall back to a parked copy. See
//! ARCHITECTURE.md, "The blob store across processes", for why no interleaving loses a blob.

use std::collections::HashMap;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use futures::TryStreamExt;
use object_store::aws::{AmazonS3Builder, AmazonS3ConfigKey};
use object_store::local::LocalFileSystem;
use object_store::path::Path as ObjectPath;
use object_store::prefix::PrefixStore;
use object_store::{
    BackoffConfig, ClientConfigKey, ObjectStore, ObjectStoreExt, PutPayload, RetryConfig,
};

use super::StoreError;
use crate::service::config::S3Options;

/// How long `/ready`'s round trip to the store may take before the store counts as down.
const PING_TIMEOUT: Duration = Duration::from_secs(5);

/// Where a `--blob-url` points.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BlobLocation {
    /// `file://DIR`: a local directory (created if missing).
    Dir(std::path::PathBuf),
    /// `s3://BUCKET/PREFIX`: keys live under `PREFIX/` in `BUCKET` (no prefix: the bucket root).
    S3 { bucket: String, prefix: String },
}

impl BlobLocation {
    /// Parses `file://DIR` or `s3://BUCKET[/PREFIX]`; anything else is a clear error.
    pub fn parse(url: &str) -> Result<BlobLocation, StoreError> {
        let bad = |why: &str| StoreError::BadBlobUrl(format!("`{url}`: {why}"));
        if let Some(dir) = url.strip_prefix("file://") {
            if dir.is_empty() {
                return Err(bad(
                    "file:// needs a directory, e.g. file:///var/lib/aorta-ssm/blobs",
                ));
            }
            return Ok(BlobLocation::Dir(dir.into()));
        }
        if let Some(rest) = url.strip_prefix("s3://") {
            let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
            let valid_bucket = (3..=63).contains(&bucket.len())
                && bucket.bytes().all(|b| {
                    b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'.' || b == b'-'
                })
                && !bucket.starts_with(['.', '-'])
                && !bucket.ends_with(['.', '-']);
            if !valid_bucket {
                return Err(bad(
                    "the bucket name must be 3 to 63 lowercase letters, digits, dots or hyphens",
                ));
            }
            let prefix = prefix.trim_matches('/');
            if prefix.split('/').any(|p| p == "." || p == "..")
                || prefix.contains("//")
                || prefix.chars().any(|c| c.is_control())
            {
                return Err(bad("the prefix must be plain path segments"));
            }
            return Ok(BlobLocation::S3 {
                bucket: bucket.to_string(),
                prefix: prefix.to_string(),
            });
        }
        Err(bad("use file://DIR or s3://BUCKET/PREFIX"))
    }
}

/// Blob store handle (cheap to clone).
#[derive(Debug, Clone)]
pub struct BlobStore {
    inner: Arc<dyn ObjectStore>,
    /// One lock per mesh hash in use (see `lock_mesh`).
    mesh_locks: Arc<std::sync::Mutex<HashMap<String, Arc<tokio::sync::Mutex<()>>>>>,
}

impl BlobStore {
    /// The store a `--blob-url` names, with `s3` overriding the `AWS_*` environment.
    pub fn open(url: &str, s3: &S3Options) -> Result<BlobStore, StoreError> {
        match BlobLocation::parse(url)? {
            BlobLocation::Dir(dir) => Self::local(&dir),
            BlobLocation::S3 { bucket, prefix } => Self::s3(&bucket, &prefix, s3),
        }
    }

    /// An S3 (or S3-compatible) bucket; keys live under `prefix`. Settings: `s3`, else the
    /// `AWS_*` environment variables, else AWS's defaults (region `us-east-1`). A plain
    /// `http://` endpoint is allowed (a server on the same host or network).
    pub fn s3(bucket: &str, prefix: &str, s3: &S3Options) -> Result<BlobStore, StoreError> {
        let mut builder = AmazonS3Builder::new()
            .with_config(
                AmazonS3ConfigKey::Client(ClientConfigKey::ConnectTimeout),
                "5s",
            )
            // Uploads are single PUTs of up to --max-upload-bytes.
            .with_config(AmazonS3ConfigKey::Client(ClientConfigKey::Timeout), "300s");
        // As `AmazonS3Builder::from_env`, after the defaults above so the environment wins.
        for (key, value) in std::env::vars() {
            if key.starts_with("AWS_")
                && let Ok(config_key) = key.to_ascii_lowercase().parse::<AmazonS3ConfigKey>()
            {
                builder = builder.with_config(config_key, value);
            }
        }
        builder = builder.with_bucket_name(bucket).with_retry(RetryConfig {
            backoff: BackoffConfig::default(),
            max_retries: 3,
            retry_timeout: Duration::from_secs(60),
        });
        let endpoint = s3.endpoint.clone().or_else(|| {
            builder
                .get_config_value(&AmazonS3ConfigKey::Endpoint)
                .filter(|e| !e.is_empty())
        });
        if let Some(endpoint) = &s3.endpoint {
            builder = builder.with_endpoint(endpoint);
        }
        if let Some(region) = &s3.region {
            builder = builder.with_region(region);
        }
        if let Some(id) = &s3.access_key_id {
            builder = builder.with_access_key_id(id);
        }
        if let Some(secret) = &s3.secret_access_key {
            builder = builder.with_secret_access_key(secret);
        }
        let http_endpoint = endpoint.is_some_and(|e| e.starts_with("http://"));
        if let Some(allow) = s3.allow_http.or(http_endpoint.then_some(true)) {
            builder = builder.with_allow_http(allow);
        }
        let s3 = builder.build()?;
        let inner: Arc<dyn ObjectStore> = if prefix.is_empty() {
            Arc::new(s3)
        } else {
            Arc::new(PrefixStore::new(s3, prefix))
        };
        Ok(Self::from_store(inner))
    }

    /// A local store rooted at `dir` (created if missing).
    pub fn local(dir: &std::path::Path) -> Result<BlobStore, StoreError> {
        std::fs::create_dir_all(dir)?;
        // LocalFileSystem writes each put to a staging file beside the target and renames it
        // into place, so a crash mid-write never leaves a half-written blob under its name.
        let fs = LocalFileSystem::new_with_prefix(dir)?.with_automatic_cleanup(true);
        Ok(BlobStore {
            inner: Arc::new(fs),
            mesh_locks: Arc::default(),
        })
    }

    /// Any `object_store` implementation (tests, future S3).
    pub fn from_store(inner: Arc<dyn ObjectStore>) -> BlobStore {
        BlobStore {
            inner,
            mesh_locks: Arc::default(),
        }
    }

    /// Serialises, per content hash, an upload's put-then-insert against a removal's
    /// count-then-delete: mesh blobs are shared by every tenant's meshes of the same bytes, and
    /// without it a removal could count no rows, then delete the blob that a concurrent upload
    /// of the same bytes by another tenant has just put and is about to refer to. Within one
    /// process; across processes `ensure_mesh` and `delete_mesh_unreferenced` keep the blob.
    pub async fn lock_mesh(&self, sha256: &str) -> tokio::sync::OwnedMutexGuard<()> {
        let lock = {
            let mut map = self.mesh_locks.lock().unwrap_or_else(|e| e.into_inner());
            map.retain(|_, l| Arc::strong_count(l) > 1);
            map.entry(sha256.to_string()).or_default().clone()
        };
        lock.lock_owned().await
    }

    fn mesh_path(sha256: &str) -> ObjectPath {
        ObjectPath::from(format!("meshes/{sha256}"))
    }

    /// Stores the bytes of a mesh under its hash; storing the same hash again is harmless.
    pub async fn put_mesh(&self, sha256: &str, bytes: Bytes) -> Result<(), StoreError> {
        self.inner
            .put(&Self::mesh_path(sha256), PutPayload::from(bytes))
            .await?;
        Ok(())
    }

    fn parked_dir(sha256: &str) -> ObjectPath {
        ObjectPath::from(format!("trash/meshes/{sha256}"))
    }

    /// After the row that refers to `sha256` is committed: puts the bytes again if a removal
    /// in another process deleted the blob between this upload's put and its insert.
    pub async fn ensure_mesh(&self, sha256: &str, bytes: Bytes) -> Result<(), StoreError> {
        if !self.has_mesh(sha256).await? {
            tracing::info!(
                sha256,
                "mesh blob removed by a concurrent delete; putting it back"
            );
            self.put_mesh(sha256, bytes).await?;
        }
        Ok(())
    }

    /// Removes the blob of `sha256` when `count_refs` (the rows that refer to it) is 0, without
    /// losing it to an upload of the same bytes that commits its row meanwhile, in this process
    /// or another: the blob is first parked under `trash/`, deleted, the rows counted again, and
    /// put back from the parked copy when one appeared. Returns whether the blob is gone.
    pub async fn delete_mesh_unreferenced<F, Fut>(
        &self,
        sha256: &str,
        count_refs: F,
    ) -> Result<bool, StoreError>
    where
        F: Fn() -> Fut,
        Fut: Future<Output = Result<i64, StoreError>>,
    {
        if count_refs().await? > 0 {
            return Ok(false);
        }
        let live = Self::mesh_path(sha256);
        let parked = Self::parked_dir(sha256).join(uuid::Uuid::new_v4().to_string());
        match self.inner.copy(&live, &parked).await {
            Ok(()) => {}
            // Already gone: whoever deleted it watches for late rows itself.
            Err(object_store::Error::NotFound { .. }) => return Ok(true),
            Err(e) => return Err(e.into()),
        }
        self.delete_mesh(sha256).await?;
        let gone = match count_refs().await {
            Ok(0) => true,
            Ok(_) => {
                self.inner.copy(&parked, &live).await?;
                false
            }
            Err(e) => {
                // Unsure: keep the bytes.
                self.inner.copy(&parked, &live).await?;
                return Err(e);
            }
        };
        self.delete(parked.as_ref()).await?;
        Ok(gone)
    }

    /// How many parked copies of `sha256` are left (0 unless a removal is running or died).
    pub async fn parked_copies(&self, sha256: &str) -> Result<usize, StoreError> {
        let parked: Vec<_> = self
            .inner
            .list(Some(&Self::parked_dir(sha256)))
            .try_collect()
            .await?;
        Ok(parked.len())
    }

    /// The bytes of a stored mesh; `None` when absent. Falls back to a copy parked by a
    /// removal that is putting the blob back (or that died before it could).
    pub async fn get_mesh(&self, sha256: &str) -> Result<Option<Bytes>, StoreError> {
        match self.inner.get(&Self::mesh_path(sha256)).await {
            Ok(result) => return Ok(Some(result.bytes().await?)),
            Err(object_store::Error::NotFound { .. }) => {}
            Err(e) => return Err(e.into()),
        }
        let parked: Vec<_> = self
            .inner
            .list(Some(&Self::parked_dir(sha256)))
            .try_collect()
            .await?;
        for meta in parked {
            match self.inner.get(&meta.location).await {
                Ok(result) => return Ok(Some(result.bytes().await?)),
                Err(object_store::Error::NotFound { .. }) => continue,
                Err(e) => return Err(e.into()),
            }
        }
        Ok(None)
    }

    /// Whether a mesh blob is stored.
    pub async fn has_mesh(&self, sha256: &str) -> Result<bool, StoreError> {
        match self.inner.head(&Self::mesh_path(sha256)).await {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(e.into()),
        }
    }

    /// Removes a mesh blob; absent is fine.
    pub async fn delete_mesh(&self, sha256: &str) -> Result<(), StoreError> {
        match self.inner.delete(&Self::mesh_path(sha256)).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(e.into()),
        }
    }

    /// Stores a derived artifact (surface, stage mesh, model array) under `key`; the write is
    /// atomic (staged, then renamed), and storing it again overwrites it.
    pub async fn put(&self, key: &str, bytes: Bytes) -> Result<(), StoreError> {
        self.inner
            .put(&ObjectPath::from(key), PutPayload::from(bytes))
            .await?;
        Ok(())
    }

    /// The bytes of an artifact; `None` when absent.
    pub async fn get(&self, key: &str) -> Result<Option<Bytes>, StoreError> {
        match self.inner.get(&ObjectPath::from(key)).await {
            Ok(result) => Ok(Some(result.bytes().await?)),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }

    /// Removes an artifact; absent is fine.
    pub async fn delete(&self, key: &str) -> Result<(), StoreError> {
        match self.inner.delete(&ObjectPath::from(key)).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(e.into()),
        }
    }

    /// Readiness: a listing round trip (an empty store is fine), within `PING_TIMEOUT`.
    pub async fn ping(&self) -> Result<(), StoreError> {
        let meshes = ObjectPath::from("meshes");
        let list = self.inner.list_with_delimiter(Some(&meshes));
        match tokio::time::timeout(PING_TIMEOUT, list).await {
            Ok(result) => {
                result?;
                Ok(())
            }
            Err(_) => Err(StoreError::Io(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                format!("no answer within {} s", PING_TIMEOUT.as_secs()),
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blob_urls_parse_or_say_why_not() {
        assert_eq!(
            BlobLocation::parse("file:///var/lib/blobs").unwrap(),
            BlobLocation::Dir("/var/lib/blobs".into())
        );
        assert_eq!(
            BlobLocation::parse("s3://my-bucket/a/b/").unwrap(),
            BlobLocation::S3 {
                bucket: "my-bucket".into(),
                prefix: "a/b".into()
            }
        );
        assert_eq!(
            BlobLocation::parse("s3://my.bucket").unwrap(),
            BlobLocation::S3 {
                bucket: "my.bucket".into(),
                prefix: String::new()
            }
        );
        for bad in [
            "file://",
            "s3://",
            "s3://UPPER/x",
            "s3://ab/x",
            "s3://-bucket/x",
            "s3://bucket/a/../b",
            "s3://bucket/a//b",
            "gs://bucket/x",
            "/var/lib/blobs",
        ] {
            let err = BlobLocation::parse(bad).unwrap_err();
            assert!(matches!(err, StoreError::BadBlobUrl(_)), "{bad}: {err}");
            assert!(err.to_string().contains(bad), "{err}");
        }
    }

    #[tokio::test]
    async fn a_local_store_parks_and_restores_like_s3() {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("file://{}", dir.path().join("blobs").display());
        let store = BlobStore::open(&url, &S3Options::default()).unwrap();
        let sha = "ef".repeat(32);
        store
            .put_mesh(&sha, Bytes::from_static(b"mesh bytes"))
            .await
            .unwrap();
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let gone = store
            .delete_mesh_unreferenced(&sha, || {
                let n = calls.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                async move { Ok(i64::from(n > 0)) }
            })
            .await
            .unwrap();
        assert!(!gone);
        assert_eq!(
            store.get_mesh(&sha).await.unwrap().as_deref(),
            Some(&b"mesh bytes"[..])
        );
        assert_eq!(store.parked_copies(&sha).await.unwrap(), 0);
        assert!(
            store
                .delete_mesh_unreferenced(&sha, || async { Ok(0) })
                .await
                .unwrap()
        );
        assert!(!store.has_mesh(&sha).await.unwrap());
        assert!(dir.path().join("blobs").is_dir());
    }
}
