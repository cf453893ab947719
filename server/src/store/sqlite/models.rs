//! Queries of the `models` table (versioned error models of a tracker) and
//! the tracker's active model (docs/api.md, "Error models").

use super::{BEGIN_WRITE, Db, StoreError, now_rfc3339};
use trackerr_api::model::ModelRecord;
use trackerr_core::model::ErrorModel;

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
pub(super) async fn insert(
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
pub(super) async fn get(db: &Db, id: i64) -> Result<Option<ModelRecord>, StoreError> {
    let row: Option<ModelRow> =
        sqlx::query_as("SELECT id, tracker, version, source, json, created_at FROM models WHERE id = $1")
            .bind(id)
            .fetch_optional(db)
            .await?;
    row.map(ModelRow::into_record).transpose()
}

/// Every model of `tracker`, by version. [`StoreError::NotFound`] for an unknown tracker.
pub(super) async fn list_for_tracker(db: &Db, tracker: &str) -> Result<Vec<ModelRecord>, StoreError> {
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

/// Makes model `model_id` the active model of `tracker` and returns it
/// (see [`crate::store::Store::activate_model`]).
pub(super) async fn activate(db: &Db, tracker: &str, model_id: i64) -> Result<ModelRecord, StoreError> {
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let known: Option<(i64,)> =
        sqlx::query_as("SELECT 1 FROM trackers WHERE name = $1").bind(tracker).fetch_optional(&mut *tx).await?;
    if known.is_none() {
        return Err(StoreError::NotFound { what: "tracker", key: tracker.to_string() });
    }
    let row: Option<ModelRow> =
        sqlx::query_as("SELECT id, tracker, version, source, json, created_at FROM models WHERE id = $1")
            .bind(model_id)
            .fetch_optional(&mut *tx)
            .await?;
    let row = row.ok_or_else(|| StoreError::NotFound { what: "model", key: model_id.to_string() })?;
    if row.tracker != tracker {
        return Err(StoreError::Invalid {
            field: "model_id",
            message: format!("model {model_id} belongs to tracker {:?}, not {tracker:?}", row.tracker),
        });
    }
    sqlx::query("UPDATE trackers SET active_model_id = $1 WHERE name = $2")
        .bind(model_id)
        .bind(tracker)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    row.into_record()
}

/// The id of `tracker`'s active model (`None` when none is active), without
/// reading the model. [`StoreError::NotFound`] for an unknown tracker.
pub(super) async fn active_id(db: &Db, tracker: &str) -> Result<Option<i64>, StoreError> {
    let row: Option<(Option<i64>,)> =
        sqlx::query_as("SELECT active_model_id FROM trackers WHERE name = $1").bind(tracker).fetch_optional(db).await?;
    row.map(|(id,)| id).ok_or_else(|| StoreError::NotFound { what: "tracker", key: tracker.to_string() })
}
