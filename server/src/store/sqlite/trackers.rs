//! Queries of the `trackers` table.

use super::{BEGIN_WRITE, Db, StoreError, is_unique_violation, now_rfc3339};
use crate::store::sql_rows::TrackerRow;
use trackerr_api::tracker::{NewTracker, Tracker};

/// Inserts a tracker (already validated); [`StoreError::Conflict`] when the name is taken.
pub(super) async fn create(db: &Db, new: &NewTracker) -> Result<Tracker, StoreError> {
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let row: TrackerRow = sqlx::query_as(
        "INSERT INTO trackers (name, vendor, model, serial, notes, created_at, active_model_id) \
         VALUES ($1, $2, $3, $4, $5, $6, NULL) \
         RETURNING name, vendor, model, serial, notes, created_at, active_model_id",
    )
    .bind(&new.name)
    .bind(&new.vendor)
    .bind(&new.model)
    .bind(&new.serial)
    .bind(&new.notes)
    .bind(now_rfc3339())
    .fetch_one(&mut *tx)
    .await
    .map_err(|e| {
        if is_unique_violation(&e) { StoreError::Conflict { what: "tracker", key: new.name.clone() } } else { e.into() }
    })?;
    tx.commit().await?;
    Ok(row.into())
}

/// Every tracker, by name.
pub(super) async fn list(db: &Db) -> Result<Vec<Tracker>, StoreError> {
    let rows: Vec<TrackerRow> = sqlx::query_as(
        "SELECT name, vendor, model, serial, notes, created_at, active_model_id FROM trackers ORDER BY name",
    )
    .fetch_all(db)
    .await?;
    Ok(rows.into_iter().map(Tracker::from).collect())
}

/// The tracker named `name`, if any.
pub(super) async fn get(db: &Db, name: &str) -> Result<Option<Tracker>, StoreError> {
    let row: Option<TrackerRow> = sqlx::query_as(
        "SELECT name, vendor, model, serial, notes, created_at, active_model_id FROM trackers WHERE name = $1",
    )
    .bind(name)
    .fetch_optional(db)
    .await?;
    Ok(row.map(Tracker::from))
}

/// Whether a tracker named `name` exists.
pub(super) async fn exists(db: &Db, name: &str) -> Result<bool, StoreError> {
    let row: Option<(i64,)> =
        sqlx::query_as("SELECT 1 FROM trackers WHERE name = $1").bind(name).fetch_optional(db).await?;
    Ok(row.is_some())
}
