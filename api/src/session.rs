//! Sessions on the wire (docs/api.md, "Sessions"): the session resource with its
//! Table 1/2 statistics, and the `json` upload/download documents of marker
//! and pose sessions.

use crate::doc::{Matrix4, Point3};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// A stored session, as answered by `POST /trackers/{tracker}/sessions`,
/// `GET /sessions/{id}` and `GET /trackers/{tracker}/sessions`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Session {
    /// Identifier.
    #[schema(example = 7)]
    pub id: i64,
    /// Tracker that recorded the session.
    #[schema(example = "certus-1")]
    pub tracker: String,
    /// Tool (rigid body) that was tracked.
    #[schema(example = "composite")]
    pub tool: String,
    /// `markers` (raw marker positions) or `poses` (tool-to-tracker transforms).
    pub kind: SessionKind,
    /// Upload format: `json`, `csv-long`, `csv-wide`, `csv-poses`, `c3d`, `n3d`, or `synthetic`.
    #[schema(example = "csv-wide")]
    pub format: String,
    /// Number of frames.
    #[schema(example = 5530)]
    pub frames: usize,
    /// Number of marker columns (the tool's markers); 0 for pose sessions.
    #[schema(example = 22)]
    pub markers: usize,
    /// Frame rate: the `frame_rate_hz` query parameter, else the one the file states; `null` when unknown.
    #[schema(example = 30.0)]
    pub frame_rate_hz: Option<f64>,
    /// Fraction of all marker samples that were seen; `null` for pose sessions.
    #[schema(example = 0.72)]
    pub seen_fraction: Option<f64>,
    /// Hex SHA-256 of the uploaded body (of the stored frames for synthesised sessions).
    pub sha256: String,
    /// Creation time, RFC 3339 UTC.
    pub created_at: String,
    /// The marker ids of the columns, in the tool's order (empty for pose sessions).
    #[serde(default)]
    pub marker_ids: Vec<String>,
    /// Labels of the file that match no tool marker and were skipped (C3D).
    #[serde(default)]
    pub ignored_labels: Vec<String>,
    /// The paper's Table 1/2 statistics.
    pub stats: SessionStats,
}

/// The kind of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SessionKind {
    /// Raw marker positions.
    Markers,
    /// Tool poses.
    Poses,
}

impl SessionKind {
    /// The name stored and sent: `markers` or `poses`.
    pub fn as_str(self) -> &'static str {
        match self {
            SessionKind::Markers => "markers",
            SessionKind::Poses => "poses",
        }
    }

    /// The kind named `s`, if any.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "markers" => Some(SessionKind::Markers),
            "poses" => Some(SessionKind::Poses),
            _ => None,
        }
    }
}

/// The paper's Table 1/2 statistics of a session (docs/method.md §2): over every
/// seen marker (for pose sessions: over the tool's markers placed by each pose).
/// A quantity without any sample is `null`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ToSchema)]
pub struct SessionStats {
    /// Tracker x of the markers, mm.
    pub x: Option<Stat>,
    /// Tracker y of the markers, mm.
    pub y: Option<Stat>,
    /// Tracker z of the markers, mm.
    pub z: Option<Stat>,
    /// θ = atan2(n_x, n_z) of the marker normals, degrees; absent when the tool has no normals.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta: Option<Stat>,
    /// φ = atan2(n_y, n_z) of the marker normals, degrees; absent when the tool has no normals.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phi: Option<Stat>,
    /// Marker speed between consecutive frames, mm/s.
    pub speed: Option<Stat>,
    /// The RMS fit error the tracker itself reported for each frame, mm (NDI CSV `Error`);
    /// absent for formats without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tracker_rms: Option<Stat>,
}

/// Min, max, mean and sample standard deviation of one quantity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Stat {
    /// Smallest sample.
    pub min: f64,
    /// Largest sample.
    pub max: f64,
    /// Arithmetic mean.
    pub mean: f64,
    /// Sample standard deviation (`n − 1` denominator); `null` for a single sample.
    pub sd: Option<f64>,
    /// Number of samples.
    pub count: usize,
}

impl From<trackerr_core::session_stats::Stat> for Stat {
    fn from(s: trackerr_core::session_stats::Stat) -> Self {
        Stat { min: s.min, max: s.max, mean: s.mean, sd: s.sd, count: s.count }
    }
}

impl From<trackerr_core::session_stats::SessionStats> for SessionStats {
    fn from(s: trackerr_core::session_stats::SessionStats) -> Self {
        SessionStats {
            x: s.x.map(Stat::from),
            y: s.y.map(Stat::from),
            z: s.z.map(Stat::from),
            theta: s.theta.map(Stat::from),
            phi: s.phi.map(Stat::from),
            speed: s.speed.map(Stat::from),
            tracker_rms: None,
        }
    }
}

/// The `json` session document (upload with `format=json`, answer of
/// `GET /sessions/{id}/frames`), tagged by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum FramesDocument {
    /// Raw marker positions.
    Markers(MarkerFramesDocument),
    /// Tool poses.
    Poses(PoseFramesDocument),
}

/// `{"kind": "markers", "frame_rate_hz", "markers": [ids], "frames": [...]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct MarkerFramesDocument {
    /// Frame rate, Hz, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(example = 30.0, exclusive_minimum = 0)]
    pub frame_rate_hz: Option<f64>,
    /// Marker ids of the position columns (ids of the tool).
    #[schema(example = json!(["P1", "P2", "P3"]))]
    pub markers: Vec<String>,
    /// The frames.
    pub frames: Vec<MarkerFrame>,
}

/// One frame of marker positions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct MarkerFrame {
    /// Time stamp, s.
    pub t: f64,
    /// One entry per marker column: `[x, y, z]` in mm, or `null` when the marker was not seen.
    #[schema(value_type = Vec<Option<Point3>>)]
    pub positions: Vec<Option<[f64; 3]>>,
}

/// `{"kind": "poses", "frame_rate_hz"?, "frames": [{"t", "matrix"}]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct PoseFramesDocument {
    /// Frame rate, Hz, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0)]
    pub frame_rate_hz: Option<f64>,
    /// The frames.
    pub frames: Vec<PoseFrame>,
}

/// One tool pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct PoseFrame {
    /// Time stamp, s.
    pub t: f64,
    /// Tool-to-tracker homogeneous transform, 4 rows of 4, translation in mm;
    /// the upper left 3×3 a proper rotation.
    #[schema(value_type = Matrix4)]
    pub matrix: [[f64; 4]; 4],
}
