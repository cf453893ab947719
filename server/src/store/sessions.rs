//! Queries of the `sessions` table. The frames are stored whole in the `data`
//! column in the [`frame_blob`](super::frame_blob) layout; every other
//! column is metadata read without the blob.
//!
//! Uploads prepare a [`NewSession`] (parse, statistics, blob: CPU work, done
//! off the async workers) and store it with [`insert`] in one transaction;
//! jobs that synthesise frames prepare them with [`prepare_frames`]; jobs read
//! sessions back with [`load`].

use super::frame_blob::{self, BlobFrames};
use super::{BEGIN_WRITE, Db, StoreError, now_rfc3339};
use sha2::{Digest, Sha256};
use sqlx::SqlitePool;
use trackerr_api::session::{Session, SessionKind, SessionStats};
use trackerr_core::frames::{MarkerFrames, PoseFrames};
use trackerr_core::session_stats::{SessionStatsError, session_stats};
use trackerr_core::tool::Tool;

/// The metadata columns, in [`RawRow`] order (a macro: sqlx wants static SQL).
macro_rules! columns {
    () => {
        "id, tracker, tool, kind, format, frame_count, marker_count, frame_rate_hz, seen_fraction, sha256, \
         marker_ids, ignored_labels, stats, created_at"
    };
}

/// A session ready to be stored.
#[derive(Debug, Clone, PartialEq)]
pub struct NewSession {
    /// Tracker name (must exist).
    pub tracker: String,
    /// Tool name (must exist).
    pub tool: String,
    /// Markers or poses.
    pub kind: SessionKind,
    /// Upload format name (`json`, `csv-wide`, …, `synthetic`).
    pub format: String,
    /// Number of frames.
    pub frame_count: usize,
    /// Number of marker columns (0 for poses).
    pub marker_count: usize,
    /// Frame rate, Hz, when known.
    pub frame_rate_hz: Option<f64>,
    /// Fraction of marker samples seen (`None` for poses).
    pub seen_fraction: Option<f64>,
    /// Hex SHA-256 of the uploaded body (or of `data` for synthesised sessions).
    pub sha256: String,
    /// Marker ids of the columns, in order.
    pub marker_ids: Vec<String>,
    /// File labels that match no tool marker.
    pub ignored_labels: Vec<String>,
    /// Table 1/2 statistics.
    pub stats: SessionStats,
    /// The frames, encoded by [`frame_blob`].
    pub data: Vec<u8>,
}

/// The metadata of a stored session (everything but the frames).
#[derive(Debug, Clone, PartialEq)]
pub struct SessionRow {
    /// Identifier.
    pub id: i64,
    /// Tracker name.
    pub tracker: String,
    /// Tool name.
    pub tool: String,
    /// Markers or poses.
    pub kind: SessionKind,
    /// Upload format name.
    pub format: String,
    /// Number of frames.
    pub frame_count: usize,
    /// Number of marker columns (0 for poses).
    pub marker_count: usize,
    /// Frame rate, Hz, when known.
    pub frame_rate_hz: Option<f64>,
    /// Fraction of marker samples seen (`None` for poses).
    pub seen_fraction: Option<f64>,
    /// Hex SHA-256 of the uploaded body.
    pub sha256: String,
    /// Marker ids of the columns, in order.
    pub marker_ids: Vec<String>,
    /// File labels that match no tool marker.
    pub ignored_labels: Vec<String>,
    /// Table 1/2 statistics.
    pub stats: SessionStats,
    /// Creation time, RFC 3339 UTC.
    pub created_at: String,
}

impl SessionRow {
    /// The wire form of docs/api.md.
    pub fn to_api(&self) -> Session {
        Session {
            id: self.id,
            tracker: self.tracker.clone(),
            tool: self.tool.clone(),
            kind: self.kind,
            format: self.format.clone(),
            frames: self.frame_count,
            markers: self.marker_count,
            frame_rate_hz: self.frame_rate_hz,
            seen_fraction: self.seen_fraction,
            sha256: self.sha256.clone(),
            created_at: self.created_at.clone(),
            marker_ids: self.marker_ids.clone(),
            ignored_labels: self.ignored_labels.clone(),
            stats: self.stats,
        }
    }
}

/// A session with its frames, for the job runner.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedSession {
    /// The metadata.
    pub meta: SessionRow,
    /// The frames.
    pub data: SessionData,
}

/// The frames of a session.
#[derive(Debug, Clone, PartialEq)]
pub enum SessionData {
    /// Raw marker positions, columns in the order of `marker_ids` (the tool's order).
    Markers {
        /// Marker ids of the columns.
        marker_ids: Vec<String>,
        /// The frames.
        frames: MarkerFrames,
    },
    /// Tool poses.
    Poses(PoseFrames),
}

impl SessionData {
    /// Number of frames.
    pub fn len(&self) -> usize {
        match self {
            SessionData::Markers { frames, .. } => frames.len(),
            SessionData::Poses(p) => p.times.len(),
        }
    }

    /// Whether there is no frame.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Markers or poses.
    pub fn kind(&self) -> SessionKind {
        match self {
            SessionData::Markers { .. } => SessionKind::Markers,
            SessionData::Poses(_) => SessionKind::Poses,
        }
    }
}

/// Why the statistics of a session cannot be computed or kept.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsError {
    /// The frames do not fit the tool, or hold non-finite values.
    #[error(transparent)]
    Frames(#[from] SessionStatsError),
    /// A statistic overflows (JSON has no infinity, and it could not be read back).
    #[error("the {0} statistics are not finite numbers: coordinates too large, or time stamps too close together")]
    NotFinite(&'static str),
}

/// The paper's Table 1/2 statistics of `data` recorded with `tool`
/// (`core::session_stats`). Pose sessions are summarised over the tool's
/// markers placed by each pose (all seen), so that x, y, z, θ, φ and speed
/// mean the same for both kinds. Every statistic is a finite number.
pub fn compute_stats(tool: &Tool, data: &SessionData) -> Result<SessionStats, StatsError> {
    let stats: SessionStats = match data {
        SessionData::Markers { frames, .. } => session_stats(tool, frames)?,
        SessionData::Poses(poses) => session_stats(tool, &markers_of_poses(tool, poses))?,
    }
    .into();
    let all = [
        ("x", &stats.x),
        ("y", &stats.y),
        ("z", &stats.z),
        ("theta", &stats.theta),
        ("phi", &stats.phi),
        ("speed", &stats.speed),
    ];
    for (name, stat) in all {
        if let Some(s) = stat
            && ![s.min, s.max, s.mean, s.sd.unwrap_or(0.0)].iter().all(|v| v.is_finite())
        {
            return Err(StatsError::NotFinite(name));
        }
    }
    Ok(stats)
}

/// The tool's markers placed by each pose, all seen.
fn markers_of_poses(tool: &Tool, poses: &PoseFrames) -> MarkerFrames {
    let local = tool.positions();
    let mut frames = MarkerFrames::new(local.len());
    frames.times.reserve(poses.times.len());
    frames.positions.reserve(poses.times.len() * local.len());
    frames.seen.reserve(poses.times.len() * local.len());
    for (t, pose) in poses.times.iter().zip(&poses.poses) {
        frames.push(*t, local.iter().map(|p| Some(pose.apply(p))));
    }
    frames
}

/// Hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// The blob of `data`; poses get the last matrix row `0 0 0 1`.
pub fn encode(data: &SessionData) -> Vec<u8> {
    match data {
        SessionData::Markers { frames, .. } => frame_blob::encode_markers(frames),
        SessionData::Poses(p) => {
            let matrices: Vec<[f64; 16]> = p.poses.iter().map(frame_blob::matrix_of).collect();
            frame_blob::encode_poses(&p.times, &matrices)
        }
    }
}

/// Prepares a session made by a job (no uploaded body: `sha256` is that of
/// the blob). CPU work in proportion to the frames.
pub fn prepare_frames(
    tracker: &str,
    tool: &str,
    format: &str,
    frame_rate_hz: Option<f64>,
    data: &SessionData,
    tool_core: &Tool,
) -> Result<NewSession, StoreError> {
    if let SessionData::Markers { marker_ids, frames } = data
        && (marker_ids.len() != frames.n_markers || marker_ids.len() != tool_core.markers.len())
    {
        return Err(StoreError::Corrupt(format!(
            "{} marker ids for {} columns and a tool of {} markers",
            marker_ids.len(),
            frames.n_markers,
            tool_core.markers.len()
        )));
    }
    let stats = compute_stats(tool_core, data).map_err(|e| StoreError::Corrupt(format!("session frames: {e}")))?;
    let blob = encode(data);
    let (marker_count, seen_fraction, marker_ids) = match data {
        SessionData::Markers { marker_ids, frames } => {
            (frames.n_markers, Some(frames.seen_fraction()), marker_ids.clone())
        }
        SessionData::Poses(_) => (0, None, Vec::new()),
    };
    Ok(NewSession {
        tracker: tracker.to_string(),
        tool: tool.to_string(),
        kind: data.kind(),
        format: format.to_string(),
        frame_count: data.len(),
        marker_count,
        frame_rate_hz,
        seen_fraction,
        sha256: sha256_hex(&blob),
        marker_ids,
        ignored_labels: Vec::new(),
        stats,
        data: blob,
    })
}

fn to_json(v: &impl serde::Serialize) -> Result<String, StoreError> {
    serde_json::to_string(v).map_err(|e| StoreError::Corrupt(format!("cannot serialise: {e}")))
}

/// Stores `new` in one `BEGIN IMMEDIATE` transaction and returns its id;
/// [`StoreError::NotFound`] when the tracker or the tool does not exist.
pub async fn insert(db: &Db, new: NewSession) -> Result<i64, StoreError> {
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
         sha256, marker_ids, ignored_labels, stats, data, created_at) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14) RETURNING id",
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
    .bind(now_rfc3339())
    .fetch_one(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(id)
}

/// One row of the metadata columns, as SQLite returns it.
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
pub async fn get(db: &Db, id: i64) -> Result<Option<SessionRow>, StoreError> {
    let row: Option<RawRow> = sqlx::query_as(concat!("SELECT ", columns!(), " FROM sessions WHERE id = $1"))
        .bind(id)
        .fetch_optional(db)
        .await?;
    row.map(SessionRow::try_from).transpose()
}

/// The sessions of `tracker`, oldest first.
pub async fn list_for_tracker(db: &Db, tracker: &str) -> Result<Vec<SessionRow>, StoreError> {
    let rows: Vec<RawRow> =
        sqlx::query_as(concat!("SELECT ", columns!(), " FROM sessions WHERE tracker = $1 ORDER BY id"))
            .bind(tracker)
            .fetch_all(db)
            .await?;
    rows.into_iter().map(SessionRow::try_from).collect()
}

/// Deletes session `id`; `false` when there was none.
pub async fn delete(db: &Db, id: i64) -> Result<bool, StoreError> {
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let done = sqlx::query("DELETE FROM sessions WHERE id = $1").bind(id).execute(&mut *tx).await?;
    tx.commit().await?;
    Ok(done.rows_affected() > 0)
}

/// The metadata and the encoded frames of session `id`, if any (decode the
/// blob with [`frame_blob::decode`], off the async workers for big sessions).
pub async fn get_with_blob(db: &Db, id: i64) -> Result<Option<(SessionRow, Vec<u8>)>, StoreError> {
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

/// The decoded frames of a stored session whose metadata is `meta`.
pub fn session_data(meta: &SessionRow, blob: &[u8]) -> Result<SessionData, StoreError> {
    let data = match frame_blob::decode(blob)? {
        BlobFrames::Markers(frames) => {
            if meta.kind != SessionKind::Markers || frames.n_markers != meta.marker_ids.len() {
                return Err(StoreError::Corrupt(format!("session {}: frames do not match the metadata", meta.id)));
            }
            SessionData::Markers { marker_ids: meta.marker_ids.clone(), frames }
        }
        BlobFrames::Poses { times, matrices } => {
            if meta.kind != SessionKind::Poses {
                return Err(StoreError::Corrupt(format!("session {}: frames do not match the metadata", meta.id)));
            }
            SessionData::Poses(frame_blob::pose_frames(&times, &matrices))
        }
    };
    Ok(data)
}

/// Session `id` with its frames, for jobs; [`StoreError::NotFound`] when absent.
pub async fn load(db: &SqlitePool, id: i64) -> Result<LoadedSession, StoreError> {
    let (meta, blob) =
        get_with_blob(db, id).await?.ok_or_else(|| StoreError::NotFound { what: "session", key: id.to_string() })?;
    let data = session_data(&meta, &blob)?;
    Ok(LoadedSession { meta, data })
}

#[cfg(test)]
#[allow(clippy::excessive_precision)] // decimals that do not round-trip short, on purpose
mod tests {
    use super::*;
    use crate::store::connect;
    use std::collections::BTreeMap;
    use trackerr_api::tracker::NewTracker;
    use trackerr_core::Vec3;
    use trackerr_core::geometry::{Rigid, rot_y};
    use trackerr_core::tool::Marker;

    fn tool() -> Tool {
        let markers = [(0.0, 0.0), (50.0, 0.0), (0.0, 50.0)]
            .iter()
            .zip(["A", "B", "C"])
            .map(|((x, y), id)| Marker { id: id.into(), position: Vec3::new(*x, *y, 0.0), normal: Some(Vec3::z()) })
            .collect();
        Tool::new("tri", markers, None, BTreeMap::new()).unwrap()
    }

    async fn db() -> (tempfile::TempDir, Db) {
        let dir = tempfile::tempdir().unwrap();
        let db = connect(&dir.path().join("t.db")).await.unwrap();
        crate::store::trackers::create(&db, &NewTracker { name: "trk".into(), ..NewTracker::default() }).await.unwrap();
        let json = r#"{"name":"tri","markers":[{"id":"A","position":[0,0,0]},{"id":"B","position":[50,0,0]},{"id":"C","position":[0,50,0]}]}"#;
        crate::store::tools::create(&db, "tri", json).await.unwrap();
        (dir, db)
    }

    #[tokio::test]
    async fn markers_insert_load_list_delete() {
        let (_dir, db) = db().await;
        let t = tool();
        let mut frames = MarkerFrames::new(3);
        for j in 0..4 {
            let pose =
                Rigid { rotation: rot_y(10.0 * j as f64), translation: Vec3::new(0.1 * j as f64, 1e-300, -2200.0) };
            let seen = [true, j != 2, true];
            frames.push(j as f64 / 30.0, t.markers.iter().zip(seen).map(|(m, s)| s.then(|| pose.apply(&m.position))));
        }
        let data = SessionData::Markers { marker_ids: vec!["A".into(), "B".into(), "C".into()], frames };
        let id = insert(&db, prepare_frames("trk", "tri", "synthetic", Some(30.0), &data, &t).unwrap()).await.unwrap();
        let loaded = load(&db, id).await.unwrap();
        assert_eq!(loaded.data, data);
        let meta = &loaded.meta;
        assert_eq!((meta.kind, meta.frame_count, meta.marker_count), (SessionKind::Markers, 4, 3));
        assert_eq!(meta.seen_fraction, Some(11.0 / 12.0));
        assert_eq!(meta.sha256, sha256_hex(&encode(&data)));
        assert_eq!(meta.stats.x.unwrap().count, 11);
        assert!(meta.stats.theta.is_some() && meta.stats.speed.is_some());
        assert_eq!(get(&db, id).await.unwrap().as_ref(), Some(meta));
        assert_eq!(list_for_tracker(&db, "trk").await.unwrap(), vec![meta.clone()]);
        assert!(list_for_tracker(&db, "other").await.unwrap().is_empty());
        assert!(delete(&db, id).await.unwrap());
        assert!(!delete(&db, id).await.unwrap());
        assert!(matches!(load(&db, id).await, Err(StoreError::NotFound { .. })));
        assert_eq!(get(&db, id).await.unwrap(), None);
    }

    #[tokio::test]
    async fn poses_round_trip_and_missing_references() {
        let (_dir, db) = db().await;
        let t = tool();
        let poses = PoseFrames {
            times: vec![0.0, 0.5],
            poses: vec![
                Rigid { rotation: rot_y(20.0), translation: Vec3::new(0.1, 2.0, 123456.789012345678) },
                Rigid::identity(),
            ],
        };
        let data = SessionData::Poses(poses);
        let id = insert(&db, prepare_frames("trk", "tri", "synthetic", None, &data, &t).unwrap()).await.unwrap();
        let loaded = load(&db, id).await.unwrap();
        assert_eq!(loaded.data, data);
        assert_eq!((loaded.meta.marker_count, loaded.meta.seen_fraction), (0, None));
        assert_eq!(loaded.meta.stats.x.unwrap().count, 6);
        for (tracker, tool, what) in [("nope", "tri", "tracker"), ("trk", "nope", "tool")] {
            let e =
                insert(&db, prepare_frames(tracker, tool, "synthetic", None, &data, &t).unwrap()).await.unwrap_err();
            assert!(matches!(e, StoreError::NotFound { what: w, .. } if w == what), "{e}");
        }
        assert_eq!(list_for_tracker(&db, "trk").await.unwrap().len(), 1);
    }

    #[tokio::test]
    async fn corrupt_blob_is_an_error() {
        let (_dir, db) = db().await;
        let t = tool();
        let mut frames = MarkerFrames::new(3);
        frames.push(0.0, t.markers.iter().map(|m| Some(m.position)));
        let data = SessionData::Markers { marker_ids: vec!["A".into(), "B".into(), "C".into()], frames };
        let id = insert(&db, prepare_frames("trk", "tri", "synthetic", None, &data, &t).unwrap()).await.unwrap();
        sqlx::query("UPDATE sessions SET data = $1 WHERE id = $2")
            .bind(vec![1u8, 2, 3])
            .bind(id)
            .execute(&db)
            .await
            .unwrap();
        assert!(matches!(load(&db, id).await, Err(StoreError::Corrupt(_))));
    }
}
