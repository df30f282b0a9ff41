//! Streaming an upload to disk: bytes are written to a spool file as they arrive, hashed with
//! SHA-256 on the way, and the size limit is enforced while streaming (not after buffering).
//! The spool file is removed when the guard drops, whatever happened.

use std::path::{Path, PathBuf};

use bytes::Bytes;
use futures::{Stream, StreamExt};
use sha2::{Digest, Sha256};
use tokio::io::AsyncWriteExt;

use super::error::ApiError;

/// A finished spool: where the bytes are, their hash and size.
pub struct Spooled {
    path: SpoolPath,
    pub sha256: String,
    pub len: u64,
}

impl Spooled {
    /// Reads the spooled bytes back (the readers parse from memory).
    pub async fn read(&self) -> Result<Bytes, ApiError> {
        tokio::fs::read(&self.path.0)
            .await
            .map(Bytes::from)
            .map_err(|e| ApiError::Internal(format!("reading spooled upload: {e}")))
    }
}

/// Removes the spool file on drop.
struct SpoolPath(PathBuf);

impl Drop for SpoolPath {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Writes `stream` into a new file under `dir`, hashing as it goes; 413 past `limit` bytes.
/// `stream_error` classifies a broken client stream (plain body or multipart framing).
pub async fn spool<S, E>(
    dir: &Path,
    limit: u64,
    mut stream: S,
    stream_error: impl Fn(E) -> ApiError,
) -> Result<Spooled, ApiError>
where
    S: Stream<Item = Result<Bytes, E>> + Unpin,
{
    let internal = |what: &str, e: std::io::Error| ApiError::Internal(format!("{what}: {e}"));
    let path = SpoolPath(dir.join(format!("upload-{}", uuid::Uuid::new_v4().simple())));
    let mut file = tokio::fs::File::create(&path.0)
        .await
        .map_err(|e| internal("creating spool file", e))?;
    let mut hasher = Sha256::new();
    let mut len: u64 = 0;
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(&stream_error)?;
        len += chunk.len() as u64;
        if len > limit {
            return Err(ApiError::PayloadTooLarge { limit });
        }
        hasher.update(&chunk);
        file.write_all(&chunk)
            .await
            .map_err(|e| internal("writing spool file", e))?;
    }
    file.flush()
        .await
        .map_err(|e| internal("flushing spool file", e))?;
    let sha256 = hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    Ok(Spooled { path, sha256, len })
}
