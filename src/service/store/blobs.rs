//! The blob store: original upload bytes, content-addressed as `meshes/<sha256>`, behind
//! `object_store` so a local directory and an S3 bucket are the same code.

use std::collections::HashMap;
use std::sync::Arc;

use bytes::Bytes;
use object_store::local::LocalFileSystem;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStore, ObjectStoreExt, PutPayload};

use super::StoreError;

/// Blob store handle (cheap to clone).
#[derive(Debug, Clone)]
pub struct BlobStore {
    inner: Arc<dyn ObjectStore>,
    /// One lock per mesh hash in use (see `lock_mesh`).
    mesh_locks: Arc<std::sync::Mutex<HashMap<String, Arc<tokio::sync::Mutex<()>>>>>,
}

impl BlobStore {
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
    /// of the same bytes by another tenant has just put and is about to refer to. (Within one
    /// process; processes sharing a store would need the database to arbitrate.)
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

    /// The bytes of a stored mesh; `None` when absent.
    pub async fn get_mesh(&self, sha256: &str) -> Result<Option<Bytes>, StoreError> {
        match self.inner.get(&Self::mesh_path(sha256)).await {
            Ok(result) => Ok(Some(result.bytes().await?)),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(e.into()),
        }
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

    /// Readiness: a listing round trip (an empty store is fine).
    pub async fn ping(&self) -> Result<(), StoreError> {
        self.inner
            .list_with_delimiter(Some(&ObjectPath::from("meshes")))
            .await?;
        Ok(())
    }
}
