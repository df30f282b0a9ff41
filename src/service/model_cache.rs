//! Ready models kept in memory, so that sampling, fitting and the mean or modes do not read and
//! parse the model blob on every request. Bounded by an estimate of their bytes (least recently
//! used out first); deleting a model removes it. Only `ready` models are cached, and a ready
//! model never changes until it is deleted.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::app::AppState;
use super::store::StoreError;
use super::store::models::{self, ModelRecord, ModelStatus};
use crate::ssm::model::ShapeModel;

/// What looking up a model for use found.
#[derive(Debug)]
pub enum ModelLoad {
    Missing,
    /// Training or failed: its row, without arrays.
    NotReady(ModelRecord),
    Ready(ModelRecord, Arc<ShapeModel>),
}

/// The model `id` of `tenant` for use: its row (always read, so a deleted or failed model is
/// never served), and for a ready one its arrays from the cache, or from the blob store parsed
/// off the runtime and then cached. A ready row without a parsable blob is `Corrupt`.
pub async fn load_ready(st: &AppState, tenant: &str, id: &str) -> Result<ModelLoad, StoreError> {
    let Some(r) = models::get(&st.db, tenant, id).await? else {
        return Ok(ModelLoad::Missing);
    };
    if r.status != ModelStatus::Ready {
        return Ok(ModelLoad::NotReady(r));
    }
    if let Some(model) = st.models.get(tenant, id) {
        return Ok(ModelLoad::Ready(r, model));
    }
    let bytes = st
        .blobs
        .get(&models::model_key(id))
        .await?
        .ok_or_else(|| StoreError::Corrupt(format!("the arrays of model {id} are missing")))?;
    let model: ShapeModel = tokio::task::spawn_blocking(move || serde_json::from_slice(&bytes))
        .await
        .map_err(|e| StoreError::Corrupt(format!("parsing task failed: {e}")))?
        .map_err(|e| StoreError::Corrupt(format!("stored model {id} does not parse: {e}")))?;
    let model = Arc::new(model);
    st.models.insert(tenant, id, model.clone());
    Ok(ModelLoad::Ready(r, model))
}

/// A bounded LRU of parsed models by (tenant, model id). Cheap to share behind an `Arc`.
#[derive(Debug)]
pub struct ModelCache {
    max_bytes: usize,
    inner: Mutex<Inner>,
}

#[derive(Debug, Default)]
struct Inner {
    map: HashMap<(String, String), Entry>,
    bytes: usize,
    /// Monotone use counter: the entry with the smallest `used` is the least recently used.
    tick: u64,
}

#[derive(Debug)]
struct Entry {
    model: Arc<ShapeModel>,
    bytes: usize,
    used: u64,
}

/// Heap bytes of a model, roughly: its points, modes, weights, faces and scores.
pub fn model_bytes(m: &ShapeModel) -> usize {
    let np = m.n_landmarks();
    24 * np * (m.n_modes() + 1)
        + 8 * (np + m.eigenvalues.len())
        + 24 * m.faces.len()
        + 8 * m.scores.iter().map(Vec::len).sum::<usize>()
        + 256
}

impl ModelCache {
    /// A cache holding at most `max_bytes` of models (0 disables it).
    pub fn new(max_bytes: usize) -> ModelCache {
        ModelCache {
            max_bytes,
            inner: Mutex::new(Inner::default()),
        }
    }

    pub fn get(&self, tenant: &str, id: &str) -> Option<Arc<ShapeModel>> {
        let mut inner = self.inner.lock().ok()?;
        inner.tick += 1;
        let tick = inner.tick;
        let e = inner.map.get_mut(&(tenant.to_string(), id.to_string()))?;
        e.used = tick;
        Some(e.model.clone())
    }

    /// Keeps `model`, evicting the least recently used until it fits; a model larger than the
    /// whole bound is not kept.
    pub fn insert(&self, tenant: &str, id: &str, model: Arc<ShapeModel>) {
        let bytes = model_bytes(&model);
        if bytes > self.max_bytes {
            return;
        }
        let Ok(mut inner) = self.inner.lock() else {
            return;
        };
        let key = (tenant.to_string(), id.to_string());
        if let Some(old) = inner.map.remove(&key) {
            inner.bytes -= old.bytes;
        }
        while inner.bytes + bytes > self.max_bytes {
            let Some(oldest) = inner
                .map
                .iter()
                .min_by_key(|(_, e)| e.used)
                .map(|(k, _)| k.clone())
            else {
                break;
            };
            if let Some(e) = inner.map.remove(&oldest) {
                inner.bytes -= e.bytes;
            }
        }
        inner.tick += 1;
        let used = inner.tick;
        inner.bytes += bytes;
        inner.map.insert(key, Entry { model, bytes, used });
    }

    pub fn remove(&self, tenant: &str, id: &str) {
        if let Ok(mut inner) = self.inner.lock()
            && let Some(e) = inner.map.remove(&(tenant.to_string(), id.to_string()))
        {
            inner.bytes -= e.bytes;
        }
    }

    /// (models, estimated bytes) held now.
    pub fn usage(&self) -> (usize, usize) {
        self.inner
            .lock()
            .map(|i| (i.map.len(), i.bytes))
            .unwrap_or((0, 0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(np: usize) -> Arc<ShapeModel> {
        Arc::new(ShapeModel {
            grid: [np, 1],
            mean: vec![[0.0; 3]; np],
            modes: vec![vec![[0.0; 3]; np]],
            eigenvalues: vec![1.0],
            weights: vec![1.0; np],
            faces: Vec::new(),
            scores: Vec::new(),
        })
    }

    #[test]
    fn the_least_recently_used_model_leaves_first_and_delete_invalidates() {
        let one = model_bytes(&model(100));
        let cache = ModelCache::new(2 * one + 10);
        cache.insert("t", "a", model(100));
        cache.insert("t", "b", model(100));
        assert!(cache.get("t", "a").is_some()); // a is now more recent than b
        cache.insert("t", "c", model(100));
        assert!(cache.get("t", "b").is_none(), "b was least recently used");
        assert!(cache.get("t", "a").is_some() && cache.get("t", "c").is_some());
        assert!(
            cache.get("other", "a").is_none(),
            "tenants do not share entries"
        );
        cache.remove("t", "a");
        assert!(cache.get("t", "a").is_none());
        assert_eq!(cache.usage(), (1, one));
        // Too big for the bound: not kept, nothing evicted.
        cache.insert("t", "huge", model(10_000));
        assert!(cache.get("t", "huge").is_none() && cache.get("t", "c").is_some());
        let off = ModelCache::new(0);
        off.insert("t", "a", model(1));
        assert!(off.get("t", "a").is_none());
    }
}
