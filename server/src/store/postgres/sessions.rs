//! Queries of the `sessions` table. The frames are stored whole in the `data`
//! column (`BYTEA`) in the [`frame_blob`](crate::store::frame_blob) layout;
//! every other column is metadata read without the blob. Records: [`crate::store::sessions`].

use super::{Db, StoreError, ts};
use crate::store::sessions::{NewSession, SessionRow};
use trackerr_api::session::{SessionKind, SessionStats};

/// The metadata columns, in [`RawRow`] order (a macro: sqlx wants static SQL).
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

/// One row of the metadata columns, as PostgreSQL returns it.
#[derive(Debug, sqlx::FromRow)]
struct RawRow {
    id: i64,
    tracker: String,
    tool: String,
    kind: String,
    format: String,
    frame_count: i64,
    marker_count: i64,
    frame_rate_hz: Option<f64>,
    seen_fraction: Option<f64>,
    sha256: String,
    marker_ids: String,
    ignored_labels: String,
    stats: Option<String>,
    created_at: String,
}

impl TryFrom<RawRow> for SessionRow {
    type Error = StoreError;

    fn try_from(r: RawRow) -> Result<Self, StoreError> {
        let bad = |what: &str, e: &dyn std::fmt::Display| StoreError::Corrupt(format!("session {}: {what}: {e}", r.id));
        let kind = SessionKind::parse(&r.kind).ok_or_else(|| bad("kind", &r.kind))?;
        let marker_ids = serde_json::from_str(&r.marker_ids).map_err(|e| bad("marker_ids", &e))?;
        let ignored_labels = serde_json::from_str(&r.ignored_labels).map_err(|e| bad("ignored_labels", &e))?;
        let stats = match &r.stats {
            Some(s) => serde_json::from_str(s).map_err(|e| bad("stats", &e))?,
            None => SessionStats::default(),
        };
        let count = |v: i64, what: &str| usize::try_from(v).map_err(|e| bad(what, &e));
        Ok(SessionRow {
            id: r.id,
            frame_count: count(r.frame_count, "frame_count")?,
            marker_count: count(r.marker_count, "marker_count")?,
            tracker: r.tracker,
            tool: r.tool,
            kind,
            format: r.format,
            frame_rate_hz: r.frame_rate_hz,
            seen_fraction: r.seen_fraction,
            sha256: r.sha256,
            marker_ids,
            ignored_labels,
            stats,
            created_at: r.created_at,
        })
    }
}

/// The metadata of session `id`, if any.
pub(super) async fn get(db: &Db, id: i64) -> Result<Option<SessionRow>, StoreError> {
    let row: Option<RawRow> = sqlx::query_as(concat!("SELECT ", columns!(), " FROM sessions WHERE id = $1"))
        .bind(id)
        .fetch_optional(db)
        .await?;
    row.map(SessionRow::try_from).transpose()
}

/// The sessions of `tracker`, oldest first.
pub(super) async fn list_for_tracker(db: &Db, tracker: &str) -> Result<Vec<SessionRow>, StoreError> {
    let rows: Vec<RawRow> =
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
        row: RawRow,
        data: Vec<u8>,
    }
    let row: Option<WithBlob> = sqlx::query_as(concat!("SELECT ", columns!(), ", data FROM sessions WHERE id = $1"))
        .bind(id)
        .fetch_optional(db)
        .await?;
    row.map(|r| Ok((SessionRow::try_from(r.row)?, r.data))).transpose()
}
