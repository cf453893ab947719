//! The session records a backend's [`Store`](super::Store) keeps: the
//! metadata columns, and the frames stored whole in the
//! [`frame_blob`](super::frame_blob) layout.

use super::StoreError;
use super::frame_blob::{self, BlobFrames};
use trackerr_api::session::{Session, SessionKind, SessionStats};
use trackerr_core::frames::{MarkerFrames, PoseFrames};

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
