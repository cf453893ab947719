//! Queries of the `models` table (versioned error models of a tracker), the
//! tracker's active model, the builtin models, and the resolution of model
//! references (docs/api.md, "Error models" and "Jobs").

use super::{BEGIN_WRITE, Db, StoreError, now_rfc3339};
use std::sync::LazyLock;
use std::sync::atomic::{AtomicU64, Ordering};
use trackerr_api::model::{ModelRecord, ModelRef, ModelSource, validate_model};
use trackerr_core::model::ErrorModel;

/// The models compiled into the server, by name: read-only, usable in every
/// model reference as `{"builtin": NAME}`.
pub static BUILTINS: LazyLock<Vec<(&'static str, ErrorModel)>> =
    LazyLock::new(|| vec![("paper-table3", ErrorModel::paper_table3())]);

/// The builtin model named `name`, if any.
pub fn builtin(name: &str) -> Option<&'static ErrorModel> {
    BUILTINS.iter().find(|(n, _)| *n == name).map(|(_, m)| m)
}

/// Counts committed changes of any tracker's active model made through this
/// module ([`insert`] with `activate`, [`activate`]) in this process.
static ACTIVATIONS: AtomicU64 = AtomicU64::new(0);

/// The current activation generation: it changes after every activation
/// committed in this process. A cache of active model ids that read the
/// generation *before* reading the database stays valid while it is unchanged.
pub fn activation_generation() -> u64 {
    ACTIVATIONS.load(Ordering::Acquire)
}

fn activated() {
    ACTIVATIONS.fetch_add(1, Ordering::AcqRel);
}

/// One row of `models`.
#[derive(Debug, Clone, sqlx::FromRow)]
struct ModelRow {
    id: i64,
    tracker: String,
    version: i64,
    source: String,
    json: String,
    created_at: String,
}

impl ModelRow {
    fn into_record(self) -> Result<ModelRecord, StoreError> {
        let model =
            serde_json::from_str(&self.json).map_err(|e| StoreError::Corrupt(format!("model {}: {e}", self.id)))?;
        let source = serde_json::from_str(&self.source)
            .map_err(|e| StoreError::Corrupt(format!("source of model {}: {e}", self.id)))?;
        Ok(ModelRecord {
            id: self.id,
            version: self.version,
            tracker: self.tracker,
            created_at: self.created_at,
            source,
            model,
        })
    }
}

/// Stores `model` (already validated) as the next version of `tracker`'s
/// models (`max(version) + 1`), made as `source` describes; with `activate`
/// it also becomes the tracker's active model. One `BEGIN IMMEDIATE`
/// transaction. [`StoreError::NotFound`] for an unknown tracker.
pub async fn insert(
    db: &Db,
    tracker: &str,
    source: serde_json::Value,
    model: &ErrorModel,
    activate: bool,
) -> Result<ModelRecord, StoreError> {
    let json =
        serde_json::to_string(model).map_err(|e| StoreError::Corrupt(format!("model does not serialise: {e}")))?;
    let source_text = source.to_string();
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let known: Option<(i64,)> =
        sqlx::query_as("SELECT 1 FROM trackers WHERE name = $1").bind(tracker).fetch_optional(&mut *tx).await?;
    if known.is_none() {
        return Err(StoreError::NotFound { what: "tracker", key: tracker.to_string() });
    }
    let (version,): (i64,) = sqlx::query_as("SELECT COALESCE(MAX(version), 0) + 1 FROM models WHERE tracker = $1")
        .bind(tracker)
        .fetch_one(&mut *tx)
        .await?;
    let row: ModelRow = sqlx::query_as("INSERT INTO models (tracker, version, source, json, created_at) VALUES ($1, $2, $3, $4, $5) RETURNING id, tracker, version, source, json, created_at")
    .bind(tracker)
    .bind(version)
    .bind(&source_text)
    .bind(&json)
    .bind(now_rfc3339())
    .fetch_one(&mut *tx)
    .await?;
    if activate {
        sqlx::query("UPDATE trackers SET active_model_id = $1 WHERE name = $2")
            .bind(row.id)
            .bind(tracker)
            .execute(&mut *tx)
            .await?;
    }
    tx.commit().await?;
    if activate {
        activated();
    }
    Ok(ModelRecord {
        id: row.id,
        version: row.version,
        tracker: row.tracker,
        created_at: row.created_at,
        source,
        model: model.clone(),
    })
}

/// The model with this id, if any.
pub async fn get(db: &Db, id: i64) -> Result<Option<ModelRecord>, StoreError> {
    let row: Option<ModelRow> =
        sqlx::query_as("SELECT id, tracker, version, source, json, created_at FROM models WHERE id = $1")
            .bind(id)
            .fetch_optional(db)
            .await?;
    row.map(ModelRow::into_record).transpose()
}

/// Every model of `tracker`, by version. [`StoreError::NotFound`] for an unknown tracker.
pub async fn list_for_tracker(db: &Db, tracker: &str) -> Result<Vec<ModelRecord>, StoreError> {
    if !super::trackers::exists(db, tracker).await? {
        return Err(StoreError::NotFound { what: "tracker", key: tracker.to_string() });
    }
    let rows: Vec<ModelRow> = sqlx::query_as(
        "SELECT id, tracker, version, source, json, created_at FROM models WHERE tracker = $1 ORDER BY version",
    )
    .bind(tracker)
    .fetch_all(db)
    .await?;
    rows.into_iter().map(ModelRow::into_record).collect()
}

/// Makes model `model_id` the active model of `tracker` and returns it.
/// [`ResolveError::NotFound`] for an unknown tracker or model,
/// [`ResolveError::Invalid`] (field `model_id`) for a model of another tracker.
pub async fn activate(db: &Db, tracker: &str, model_id: i64) -> Result<ModelRecord, ResolveError> {
    let mut tx = db.begin_with(BEGIN_WRITE).await.map_err(StoreError::from)?;
    let known: Option<(i64,)> = sqlx::query_as("SELECT 1 FROM trackers WHERE name = $1")
        .bind(tracker)
        .fetch_optional(&mut *tx)
        .await
        .map_err(StoreError::from)?;
    if known.is_none() {
        return Err(ResolveError::NotFound { what: "tracker", key: tracker.to_string() });
    }
    let row: Option<ModelRow> =
        sqlx::query_as("SELECT id, tracker, version, source, json, created_at FROM models WHERE id = $1")
            .bind(model_id)
            .fetch_optional(&mut *tx)
            .await
            .map_err(StoreError::from)?;
    let row = row.ok_or_else(|| ResolveError::NotFound { what: "model", key: model_id.to_string() })?;
    if row.tracker != tracker {
        return Err(ResolveError::invalid(
            "model_id",
            format!("model {model_id} belongs to tracker {:?}, not {tracker:?}", row.tracker),
        ));
    }
    sqlx::query("UPDATE trackers SET active_model_id = $1 WHERE name = $2")
        .bind(model_id)
        .bind(tracker)
        .execute(&mut *tx)
        .await
        .map_err(StoreError::from)?;
    tx.commit().await.map_err(StoreError::from)?;
    activated();
    row.into_record().map_err(ResolveError::from)
}

/// The active model of `tracker`, `None` when none is active.
/// [`StoreError::NotFound`] for an unknown tracker.
pub async fn active(db: &Db, tracker: &str) -> Result<Option<ModelRecord>, StoreError> {
    /// The tracker joined with its active model (all `NULL` when none).
    #[derive(sqlx::FromRow)]
    struct ActiveRow {
        id: Option<i64>,
        tracker: Option<String>,
        version: Option<i64>,
        source: Option<String>,
        json: Option<String>,
        created_at: Option<String>,
    }
    let row: Option<ActiveRow> = sqlx::query_as(
        "SELECT m.id, m.tracker, m.version, m.source, m.json, m.created_at \
         FROM trackers t LEFT JOIN models m ON m.id = t.active_model_id WHERE t.name = $1",
    )
    .bind(tracker)
    .fetch_optional(db)
    .await?;
    let Some(row) = row else {
        return Err(StoreError::NotFound { what: "tracker", key: tracker.to_string() });
    };
    match row {
        ActiveRow {
            id: Some(id),
            tracker: Some(tracker),
            version: Some(version),
            source: Some(source),
            json: Some(json),
            created_at: Some(created_at),
        } => Ok(Some(ModelRow { id, tracker, version, source, json, created_at }.into_record()?)),
        _ => Ok(None),
    }
}

/// The id of `tracker`'s active model (`None` when none is active), without
/// reading the model. [`StoreError::NotFound`] for an unknown tracker.
pub async fn active_id(db: &Db, tracker: &str) -> Result<Option<i64>, StoreError> {
    let row: Option<(Option<i64>,)> =
        sqlx::query_as("SELECT active_model_id FROM trackers WHERE name = $1").bind(tracker).fetch_optional(db).await?;
    row.map(|(id,)| id).ok_or_else(|| StoreError::NotFound { what: "tracker", key: tracker.to_string() })
}

/// Why a model reference (or an activation) cannot be resolved.
#[derive(Debug, thiserror::Error)]
pub enum ResolveError {
    /// 404: an unknown tracker, model id or builtin name.
    #[error("{what} {key:?} not found")]
    NotFound {
        /// `tracker`, `model` or `builtin model`.
        what: &'static str,
        /// Its key.
        key: String,
    },
    /// 422: the reference is unusable; `field` is relative to the reference
    /// (e.g. `inline.systematic.coefficients.x[3]`, `model_id`, `label`).
    #[error("{field}: {message}")]
    Invalid {
        /// Path of the field at fault, relative to the reference.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// The database failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl ResolveError {
    fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid { field: field.into(), message: message.into() }
    }

    /// The same error with `prefix.` before the field (e.g. `params.models[2]`),
    /// for callers that embed the reference in a larger body.
    pub fn prefixed(self, prefix: &str) -> Self {
        match self {
            Self::Invalid { field, message } if !prefix.is_empty() => {
                Self::Invalid { field: format!("{prefix}.{field}"), message }
            }
            other => other,
        }
    }
}

/// Resolves a model reference to its label and model (docs/api.md, "Jobs").
/// Labels default to the builtin's name, `model-<id>`, or `inline-<position>`.
/// With `tracker`, a stored model must belong to it (else 422 on `model_id`).
/// An inline model is validated (422 naming `inline.<field>`); an unknown
/// builtin or model id is [`ResolveError::NotFound`].
pub async fn resolve(
    db: &Db,
    tracker: Option<&str>,
    reference: &ModelRef,
    position: usize,
) -> Result<(String, ErrorModel), ResolveError> {
    if let Some(e) = reference.check_label() {
        return Err(ResolveError::invalid(e.field, e.message));
    }
    let label = reference.label_or_default(position);
    let model = match &reference.source {
        ModelSource::Builtin(name) => {
            builtin(name).cloned().ok_or_else(|| ResolveError::NotFound { what: "builtin model", key: name.clone() })?
        }
        ModelSource::ModelId(id) => {
            let record =
                get(db, *id).await?.ok_or_else(|| ResolveError::NotFound { what: "model", key: id.to_string() })?;
            check_owner(tracker, &record)?;
            record.model
        }
        ModelSource::Inline(model) => {
            if let Some(e) = validate_model(model).into_iter().next() {
                return Err(ResolveError::invalid(format!("inline.{}", e.field), e.message));
            }
            (**model).clone()
        }
    };
    Ok((label, model))
}

/// 422 on `model_id` when `record` does not belong to `tracker` (if given).
pub fn check_owner(tracker: Option<&str>, record: &ModelRecord) -> Result<(), ResolveError> {
    match tracker {
        Some(t) if t != record.tracker => Err(ResolveError::invalid(
            "model_id",
            format!("model {} belongs to tracker {:?}, not {t:?}", record.id, record.tracker),
        )),
        _ => Ok(()),
    }
}
