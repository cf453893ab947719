//! Queries of the `sessions` table and its `session_chunks`: the frames, in
//! the [`frame_blob`](crate::store::frame_blob) layout, are stored in chunks
//! of at most [`CHUNK_BYTES`] (migration 0006: SQLite copies a bound value and
//! builds a record of it, per value, so a chunk costs a constant, where a
//! whole blob cost two more copies of the frames); every column of
//! `sessions` is metadata read without them. Records: [`crate::store::sessions`].

use super::{BEGIN_WRITE, Db, StoreError, now_rfc3339};
use crate::store::sessions::{NewSession, SessionRow};
use crate::store::sql_rows::RawSessionRow;

/// The metadata columns, in [`RawSessionRow`] order (a macro: sqlx wants static SQL).
macro_rules! columns {
    () => {
        "id, tracker, tool, kind, format, frame_count, marker_count, frame_rate_hz, seen_fraction, sha256, \
         marker_ids, ignored_labels, stats, created_at"
    };
}

/// The largest chunk of a session's frames.
pub const CHUNK_BYTES: usize = 4 << 20;

fn to_json(v: &impl serde::Serialize) -> Result<String, StoreError> {
    serde_json::to_string(v).map_err(|e| StoreError::Corrupt(format!("cannot serialise: {e}")))
}

/// Stores `new` in one `BEGIN IMMEDIATE` transaction and returns its id;
/// [`StoreError::NotFound`] when the tracker or the tool does not exist.
pub(super) async fn insert(db: &Db, new: NewSession) -> Result<i64, StoreError> {
    let marker_ids = to_json(&new.marker_ids)?;
    let ignored = to_json(&new.ignored_labels)?;
    let stats = to_json(&new.stats)?;
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let tracker: Option<(i64,)> =
        sqlx::query_as("SELECT 1 FROM trackers WHERE name = $1").bind(&new.tracker).fetch_optional(&mut *tx).await?;
    if tracker.is_none() {
        return Err(StoreError::NotFound { what: "tracker", key: new.tracker });
    }
    let tool: Option<(i64,)> =
        sqlx::query_as("SELECT 1 FROM tools WHERE name = $1").bind(&new.tool).fetch_optional(&mut *tx).await?;
    if tool.is_none() {
        return Err(StoreError::NotFound { what: "tool", key: new.tool });
    }
    let (id,): (i64,) = sqlx::query_as(
        "INSERT INTO sessions (tracker, tool, kind, format, frame_count, marker_count, frame_rate_hz, seen_fraction, \
         sha256, marker_ids, ignored_labels, stats, created_at) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13) RETURNING id",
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
    .bind(now_rfc3339())
    .fetch_one(&mut *tx)
    .await?;
    for (seq, chunk) in new.data.chunks(CHUNK_BYTES).enumerate() {
        sqlx::query("INSERT INTO session_chunks (session_id, seq, bytes) VALUES ($1, $2, $3)")
            .bind(id)
            .bind(seq as i64)
            .bind(chunk)
            .execute(&mut *tx)
            .await?;
    }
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
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let done = sqlx::query("DELETE FROM sessions WHERE id = $1").bind(id).execute(&mut *tx).await?;
    tx.commit().await?;
    Ok(done.rows_affected() > 0)
}

/// The metadata and the encoded frames of session `id`, if any (decode the
/// blob with [`frame_blob::decode`], off the async workers for big sessions).
pub(super) async fn get_with_blob(db: &Db, id: i64) -> Result<Option<(SessionRow, Vec<u8>)>, StoreError> {
    use futures::TryStreamExt;
    // One read transaction: the row and its chunks from the same snapshot.
    let mut tx = db.begin().await?;
    let row: Option<RawSessionRow> = sqlx::query_as(concat!("SELECT ", columns!(), " FROM sessions WHERE id = $1"))
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?;
    let Some(row) = row else { return Ok(None) };
    let (size,): (i64,) =
        sqlx::query_as("SELECT coalesce(sum(length(bytes)), 0) FROM session_chunks WHERE session_id = $1")
            .bind(id)
            .fetch_one(&mut *tx)
            .await?;
    let mut blob = Vec::with_capacity(usize::try_from(size).unwrap_or(0));
    let mut chunks =
        sqlx::query_scalar::<_, Vec<u8>>("SELECT bytes FROM session_chunks WHERE session_id = $1 ORDER BY seq")
            .bind(id)
            .fetch(&mut *tx);
    while let Some(chunk) = chunks.try_next().await? {
        blob.extend_from_slice(&chunk);
    }
    drop(chunks);
    tx.commit().await?;
    Ok(Some((SessionRow::try_from(row)?, blob)))
}

#[cfg(test)]
mod tests {
    use crate::store::conformance::{fixture_session, open_sqlite};

    #[tokio::test]
    async fn a_corrupt_blob_is_an_error() {
        let (dir, db) = open_sqlite().await;
        let id = db.insert_session(fixture_session()).await.unwrap();
        let pool = super::super::SqliteStore::open(&dir.path().join("t.db"), false).await.unwrap();
        sqlx::query("UPDATE session_chunks SET bytes = $1 WHERE session_id = $2")
            .bind(vec![1u8, 2, 3])
            .bind(id)
            .execute(&pool.pool)
            .await
            .unwrap();
        assert!(matches!(db.load_session(id).await, Err(crate::store::StoreError::Corrupt(_))));
    }

    /// Frames larger than a chunk are stored in several and read back whole.
    #[tokio::test]
    async fn frames_span_chunks() {
        let (dir, db) = open_sqlite().await;
        let mut new = fixture_session();
        new.data = (0..super::CHUNK_BYTES * 2 + 12_345).map(|k| (k % 251) as u8).collect();
        let id = db.insert_session(new.clone()).await.unwrap();
        let store = super::super::SqliteStore::open(&dir.path().join("t.db"), false).await.unwrap();
        let (chunks,): (i64,) = sqlx::query_as("SELECT count(*) FROM session_chunks WHERE session_id = $1")
            .bind(id)
            .fetch_one(&store.pool)
            .await
            .unwrap();
        assert_eq!(chunks, 3);
        let (_, blob) = db.session_with_blob(id).await.unwrap().unwrap();
        assert!(blob == new.data, "the chunks concatenate to the stored frames");
        assert!(db.delete_session(id).await.unwrap());
        let (left,): (i64,) =
            sqlx::query_as("SELECT count(*) FROM session_chunks").fetch_one(&store.pool).await.unwrap();
        assert_eq!(left, 0, "deleting a session deletes its chunks");
    }

    /// A commit leaves its pages in the write-ahead log (no checkpoint in the
    /// writer), and the background task copies them into the file soon after.
    #[tokio::test]
    async fn frames_reach_the_file_by_the_background_checkpoint() {
        let (dir, db) = open_sqlite().await;
        let mut new = fixture_session();
        new.data = (0..8 << 20).map(|k| (k % 251) as u8).collect();
        db.insert_session(new).await.unwrap();
        let file = dir.path().join("t.db");
        let size = || std::fs::metadata(&file).unwrap().len();
        let deadline = std::time::Instant::now() + super::super::CHECKPOINT_EVERY * 20;
        while size() < 8 << 20 {
            assert!(std::time::Instant::now() < deadline, "the file still holds {} bytes", size());
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
        let store = super::super::SqliteStore::open(&file, false).await.unwrap();
        let (autocheckpoint,): (i64,) =
            sqlx::query_as("PRAGMA wal_autocheckpoint").fetch_one(&store.pool).await.unwrap();
        assert_eq!(autocheckpoint, 0, "writers do not checkpoint");
    }

    /// A database of the layout before chunks (frames in `sessions.data`)
    /// keeps its sessions through migration 0006.
    #[tokio::test]
    async fn sessions_stored_whole_survive_the_chunk_migration() {
        let dir = tempfile::tempdir().unwrap();
        let old = dir.path().join("migrations");
        std::fs::create_dir(&old).unwrap();
        let all = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../migrations/sqlite");
        for version in [
            "0001_init",
            "0002_jobs",
            "0003_sessions_ignored_labels",
            "0004_drop_jobs_lease_index",
            "0005_jobs_submitted_by",
        ] {
            std::fs::copy(all.join(format!("{version}.sql")), old.join(format!("{version}.sql"))).unwrap();
        }
        let path = dir.path().join("t.db");
        let url = format!("sqlite://{}?mode=rwc", path.display());
        let pool = sqlx::SqlitePool::connect(&url).await.unwrap();
        sqlx::migrate::Migrator::new(old.as_path()).await.unwrap().run(&pool).await.unwrap();
        let new = fixture_session();
        for sql in [
            "INSERT INTO trackers (name, created_at) VALUES ('trk', '2026-01-01T00:00:00.000Z')",
            "INSERT INTO tools (name, json, created_at) VALUES ('tri', '{}', '2026-01-01T00:00:00.000Z')",
        ] {
            sqlx::query(sql).execute(&pool).await.unwrap();
        }
        sqlx::query(
            "INSERT INTO sessions (id, tracker, tool, kind, format, frame_count, marker_count, sha256, marker_ids, \
             data, created_at) VALUES (7, 'trk', 'tri', 'markers', 'synthetic', 1, 3, 'x', '[\"A\",\"B\",\"C\"]', $1, \
             '2026-01-01T00:00:00.000Z')",
        )
        .bind(&new.data)
        .execute(&pool)
        .await
        .unwrap();
        pool.close().await;
        let db: crate::store::Db = std::sync::Arc::new(super::super::SqliteStore::open(&path, false).await.unwrap());
        let (_, blob) = db.session_with_blob(7).await.unwrap().unwrap();
        assert!(blob == new.data);
        db.load_session(7).await.unwrap();
    }
}
