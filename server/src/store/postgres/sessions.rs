//! Queries of the `sessions` table. The frames are stored whole in the `data`
//! column (`BYTEA`) in the [`frame_blob`](crate::store::frame_blob) layout;
//! every other column is metadata read without the blob. Records: [`crate::store::sessions`].

use super::{Db, StoreError, ts};
use crate::store::sessions::{NewSession, SessionRow};
use crate::store::sql_rows::RawSessionRow;

/// The metadata columns, in [`RawSessionRow`] order (a macro: sqlx wants static SQL).
macro_rules! columns {
    () => {
        concat!(
            "id, tracker, tool, kind, format, frame_count, marker_count, frame_rate_hz, seen_fraction, sha256, \
             marker_ids, ignored_labels, stats, ",
            ts!("created_at")
        )
    };
}

fn to_json(v: &impl serde::Serialize) -> Result<String, StoreError> {
    serde_json::to_string(v).map_err(|e| StoreError::Corrupt(format!("cannot serialise: {e}")))
}

/// Stores `new` in one transaction and returns its id;
/// [`StoreError::NotFound`] when the tracker or the tool does not exist.
pub(super) async fn insert(db: &Db, new: NewSession) -> Result<i64, StoreError> {
    let marker_ids = to_json(&new.marker_ids)?;
    let ignored = to_json(&new.ignored_labels)?;
    let stats = to_json(&new.stats)?;
    let mut tx = db.begin().await?;
    // FOR SHARE: neither parent can go away before the commit.
    let tracker: Option<(String,)> = sqlx::query_as("SELECT name FROM trackers WHERE name = $1 FOR SHARE")
        .bind(&new.tracker)
        .fetch_optional(&mut *tx)
        .await?;
    if tracker.is_none() {
        return Err(StoreError::NotFound { what: "tracker", key: new.tracker });
    }
    let tool: Option<(String,)> = sqlx::query_as("SELECT name FROM tools WHERE name = $1 FOR SHARE")
        .bind(&new.tool)
        .fetch_optional(&mut *tx)
        .await?;
    if tool.is_none() {
        return Err(StoreError::NotFound { what: "tool", key: new.tool });
    }
    let (id,): (i64,) = sqlx::query_as(
        "INSERT INTO sessions (tracker, tool, kind, format, frame_count, marker_count, frame_rate_hz, seen_fraction, \
         sha256, marker_ids, ignored_labels, stats, data, created_at) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, now()) RETURNING id",
    )
    .bind(&new.tracker)
    .bind(&new.tool)
    .bind(new.kind.as_str())
    .bind(&new.format)
    .bind(new.frame_count as i64)
    .bind(new.marker_count as i64)
    .bind(new.frame_rate_hz)
    .bind(new.seen_fraction)
    .bind(&new.sha256)
    .bind(marker_ids)
    .bind(ignored)
    .bind(stats)
    .bind(new.data)
    .fetch_one(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(id)
}

/// The metadata of session `id`, if any.
pub(super) async fn get(db: &Db, id: i64) -> Result<Option<SessionRow>, StoreError> {
    let row: Option<RawSessionRow> = sqlx::query_as(concat!("SELECT ", columns!(), " FROM sessions WHERE id = $1"))
        .bind(id)
        .fetch_optional(db)
        .await?;
    row.map(SessionRow::try_from).transpose()
}

/// The sessions of `tracker`, oldest first.
pub(super) async fn list_for_tracker(db: &Db, tracker: &str) -> Result<Vec<SessionRow>, StoreError> {
    let rows: Vec<RawSessionRow> =
        sqlx::query_as(concat!("SELECT ", columns!(), " FROM sessions WHERE tracker = $1 ORDER BY id"))
            .bind(tracker)
            .fetch_all(db)
            .await?;
    rows.into_iter().map(SessionRow::try_from).collect()
}

/// Deletes session `id`; `false` when there was none.
pub(super) async fn delete(db: &Db, id: i64) -> Result<bool, StoreError> {
    let done = sqlx::query("DELETE FROM sessions WHERE id = $1").bind(id).execute(db).await?;
    Ok(done.rows_affected() > 0)
}

/// The metadata and the encoded frames of session `id`, if any.
pub(super) async fn get_with_blob(db: &Db, id: i64) -> Result<Option<(SessionRow, Vec<u8>)>, StoreError> {
    #[derive(sqlx::FromRow)]
    struct WithBlob {
        #[sqlx(flatten)]
        row: RawSessionRow,
        data: Vec<u8>,
    }
    let row: Option<WithBlob> = sqlx::query_as(concat!("SELECT ", columns!(), ", data FROM sessions WHERE id = $1"))
        .bind(id)
        .fetch_optional(db)
        .await?;
    row.map(|r| Ok((SessionRow::try_from(r.row)?, r.data))).transpose()
}
