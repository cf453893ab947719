//! Queries of the `trackers` table.

use super::{Db, StoreError, is_unique_violation, ts};
use crate::store::sql_rows::TrackerRow;
use trackerr_api::tracker::{NewTracker, Tracker};

/// The columns of [`TrackerRow`].
macro_rules! columns {
    () => {
        concat!("name, vendor, model, serial, notes, ", ts!("created_at"), ", active_model_id")
    };
}

/// Inserts a tracker (already validated); [`StoreError::Conflict`] when the
/// name is taken (SQLSTATE 23505).
pub(super) async fn create(db: &Db, new: &NewTracker) -> Result<Tracker, StoreError> {
    let row: TrackerRow = sqlx::query_as(concat!(
        "INSERT INTO trackers (name, vendor, model, serial, notes, created_at, active_model_id) \
         VALUES ($1, $2, $3, $4, $5, now(), NULL) RETURNING ",
        columns!()
    ))
    .bind(&new.name)
    .bind(&new.vendor)
    .bind(&new.model)
    .bind(&new.serial)
    .bind(&new.notes)
    .fetch_one(db)
    .await
    .map_err(|e| {
        if is_unique_violation(&e) { StoreError::Conflict { what: "tracker", key: new.name.clone() } } else { e.into() }
    })?;
    Ok(row.into())
}

/// Every tracker, by name (byte order, as SQLite).
pub(super) async fn list(db: &Db) -> Result<Vec<Tracker>, StoreError> {
    let rows: Vec<TrackerRow> =
        sqlx::query_as(concat!("SELECT ", columns!(), " FROM trackers ORDER BY name COLLATE \"C\""))
            .fetch_all(db)
            .await?;
    Ok(rows.into_iter().map(Tracker::from).collect())
}

/// The tracker named `name`, if any.
pub(super) async fn get(db: &Db, name: &str) -> Result<Option<Tracker>, StoreError> {
    let row: Option<TrackerRow> = sqlx::query_as(concat!("SELECT ", columns!(), " FROM trackers WHERE name = $1"))
        .bind(name)
        .fetch_optional(db)
        .await?;
    Ok(row.map(Tracker::from))
}

/// Whether a tracker named `name` exists.
pub(super) async fn exists(db: &Db, name: &str) -> Result<bool, StoreError> {
    let (exists,): (bool,) =
        sqlx::query_as("SELECT EXISTS (SELECT 1 FROM trackers WHERE name = $1)").bind(name).fetch_one(db).await?;
    Ok(exists)
}
