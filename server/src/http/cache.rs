//! What the real-time routes and the model poll read on every request,
//! cached in memory (docs/design.md, "Storage", caches): parsed tools by name and
//! stored models by id (both immutable once created; a model keeps its JSON
//! body and `ETag` too), and the active model id of each tracker.
//!
//! An active model id is dropped whenever
//! [`Store::activation_generation`](crate::store::Store::activation_generation)
//! changes: at once for an activation through this instance, and, on
//! PostgreSQL, when another instance's activation arrives by `NOTIFY`
//! (milliseconds). It is also re-read after [`ACTIVE_MAX_AGE`], the bound
//! when a notification is lost.

use super::error::ApiError;
use crate::store::Db;
use std::collections::{HashMap, HashSet};
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};
use trackerr_api::model::{ModelRecord, ModelRef, ModelSource};
use trackerr_core::model::ErrorModel;
use trackerr_core::tool::Tool;

/// Most entries per cache before it is emptied (tools and models are few).
const CACHE_CAPACITY: usize = 4096;
/// Longest time a cached active model id is used without reading the database.
pub const ACTIVE_MAX_AGE: Duration = Duration::from_secs(1);

/// A stored tool, parsed and validated once.
pub struct CachedTool {
    /// The tool.
    pub tool: Tool,
    /// Index of each active marker id in `tool.markers`.
    pub index: HashMap<String, usize>,
    faulty: HashSet<String>,
}

impl CachedTool {
    /// `tool`, with the ids of its faulty markers.
    pub fn new(tool: Tool, faulty: HashSet<String>) -> Self {
        let index = tool.markers.iter().enumerate().map(|(i, m)| (m.id.clone(), i)).collect();
        Self { tool, index, faulty }
    }

    /// The refusal of a marker id that is not an active marker of the tool.
    pub fn unknown(&self, id: &str) -> String {
        if self.faulty.contains(id) {
            format!("marker {id:?} is a faulty marker of tool {:?} (never seen)", self.tool.name)
        } else {
            format!("tool {:?} has no marker {id:?}", self.tool.name)
        }
    }
}

/// A stored model, parsed once, with its JSON body and `ETag`.
pub struct CachedModel {
    /// The tracker that owns it.
    pub tracker: String,
    /// The model.
    pub model: Arc<ErrorModel>,
    /// The [`ModelRecord`] as JSON, what `GET /models/{id}` answers.
    pub body: axum::body::Bytes,
    /// The strong entity tag of `body` ([`etag`]).
    pub etag: String,
}

/// Parsed tools by name and models by id (both immutable once stored).
#[derive(Default)]
pub struct Cache {
    tools: RwLock<HashMap<String, Arc<CachedTool>>>,
    models: RwLock<HashMap<i64, Arc<CachedModel>>>,
    /// Active model id per tracker, with the activation generation read
    /// before the database and the time it was read.
    active: RwLock<HashMap<String, (i64, u64, Instant)>>,
}

fn insert_bounded<K: std::hash::Hash + Eq, V>(map: &RwLock<HashMap<K, V>>, key: K, value: V) {
    let mut map = map.write().unwrap_or_else(|e| e.into_inner());
    if map.len() >= CACHE_CAPACITY {
        map.clear();
    }
    map.insert(key, value);
}

impl Cache {
    /// The stored tool `name`; 404 when unknown, 422 when it no longer converts.
    pub async fn tool(&self, db: &Db, name: &str) -> Result<Arc<CachedTool>, ApiError> {
        if let Some(t) = self.tools.read().unwrap_or_else(|e| e.into_inner()).get(name) {
            return Ok(t.clone());
        }
        let (spec, tool) = crate::services::tools::load(db, name).await?;
        let faulty = spec.faulty_markers.iter().map(|m| m.id.clone()).collect();
        let cached = Arc::new(CachedTool::new(tool, faulty));
        insert_bounded(&self.tools, name.to_string(), cached.clone());
        Ok(cached)
    }

    /// The stored model `id`; 404 when unknown.
    pub async fn model(&self, db: &Db, id: i64) -> Result<Arc<CachedModel>, ApiError> {
        if let Some(m) = self.models.read().unwrap_or_else(|e| e.into_inner()).get(&id) {
            return Ok(m.clone());
        }
        let record = db.model(id).await?.ok_or_else(|| ApiError::not_found("model", &id.to_string()))?;
        let body = serde_json::to_vec(&record).map_err(ApiError::internal)?;
        let etag = etag(id, &body);
        let ModelRecord { tracker, model, .. } = record;
        let cached = Arc::new(CachedModel { tracker, model: Arc::new(model), body: body.into(), etag });
        insert_bounded(&self.models, id, cached.clone());
        Ok(cached)
    }

    /// The id of `tracker`'s active model: 404 for an unknown tracker or
    /// when none is active.
    pub async fn active_id(&self, db: &Db, tracker: &str) -> Result<i64, ApiError> {
        let generation = db.activation_generation();
        if let Some(&(id, g, at)) = self.active.read().unwrap_or_else(|e| e.into_inner()).get(tracker)
            && g == generation
            && at.elapsed() < ACTIVE_MAX_AGE
        {
            return Ok(id);
        }
        let read_at = Instant::now();
        let id = db
            .active_model_id(tracker)
            .await?
            .ok_or_else(|| ApiError::NotFound(format!("tracker {tracker:?} has no active model")))?;
        insert_bounded(&self.active, tracker.to_string(), (id, generation, read_at));
        Ok(id)
    }

    /// A model reference resolved like [`crate::services::models::resolve`] (label,
    /// validation, fields prefixed `model.`), stored models from the cache.
    pub async fn resolve(&self, db: &Db, reference: &ModelRef) -> Result<(String, Arc<ErrorModel>), ApiError> {
        if let ModelSource::ModelId(id) = reference.source {
            if let Some(e) = reference.check_label() {
                return Err(ApiError::field(format!("model.{}", e.field), e.message));
            }
            let cached = self.model(db, id).await?;
            return Ok((reference.label_or_default(0), cached.model.clone()));
        }
        let (label, model) = crate::services::models::resolve(db, None, reference, 0)
            .await
            .map_err(|e| ApiError::from(e.prefixed("model")))?;
        Ok((label, Arc::new(model)))
    }
}

/// The strong entity tag of a model's body: `"m<id>-<sha256 prefix>"`, the
/// same on every instance since the body is the stored row.
fn etag(id: i64, body: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    let digest = Sha256::digest(body);
    format!("\"m{id}-{}\"", hex::encode(&digest[..12]))
}
