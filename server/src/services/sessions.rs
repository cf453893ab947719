//! Session preparation (docs/api.md, "Sessions"): the statistics of a
//! session's frames and the [`NewSession`] a backend stores. Uploads prepare
//! one off the async workers (parse, statistics, blob: CPU work) and store it
//! with [`Store::insert_session`](crate::store::Store::insert_session); jobs
//! that synthesise frames prepare theirs with [`prepare_frames`].

use crate::import::grid::MarkerGrid;
use crate::store::StoreError;
use crate::store::frame_blob;
use crate::store::sessions::{NewSession, SessionData};
use sha2::{Digest, Sha256};
use std::ops::Range;
use trackerr_api::session::SessionStats;
use trackerr_core::Vec3;
use trackerr_core::geometry::Rigid;
use trackerr_core::session_stats::{
    FrameSource, SessionStats as CoreStats, SessionStatsError, VisitFrame, session_stats,
};
use trackerr_core::tool::Tool;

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
    match data {
        SessionData::Markers { frames, .. } => finite(session_stats(tool, frames)?),
        SessionData::Poses(poses) => pose_stats(tool, &poses.times, &poses.poses),
    }
}

/// [`compute_stats`] of an import's marker grid, read where it lies (no copy
/// of the frames).
pub fn grid_stats(tool: &Tool, grid: &MarkerGrid) -> Result<SessionStats, StatsError> {
    finite(session_stats(tool, grid)?)
}

/// [`compute_stats`] of pose frames: the tool's markers placed by each pose,
/// all seen.
pub fn pose_stats(tool: &Tool, times: &[f64], poses: &[Rigid]) -> Result<SessionStats, StatsError> {
    finite(session_stats(tool, &PlacedMarkers { local: tool.positions(), times, poses })?)
}

/// Pose frames as marker frames: the tool's markers placed by each pose.
struct PlacedMarkers<'a> {
    local: Vec<Vec3>,
    times: &'a [f64],
    poses: &'a [Rigid],
}

impl FrameSource for PlacedMarkers<'_> {
    fn frame_count(&self) -> usize {
        self.times.len().min(self.poses.len())
    }

    fn marker_count(&self) -> usize {
        self.local.len()
    }

    fn visit(&self, range: Range<usize>, f: &mut VisitFrame<'_>) -> Result<(), SessionStatsError> {
        let (mut placed, seen) = (self.local.clone(), vec![true; self.local.len()]);
        for j in range {
            for (out, p) in placed.iter_mut().zip(&self.local) {
                *out = self.poses[j].apply(p);
            }
            f(self.times[j], &placed, &seen)?;
        }
        Ok(())
    }
}

/// The statistics, or the error naming the first that is not finite.
fn finite(stats: CoreStats) -> Result<SessionStats, StatsError> {
    let stats: SessionStats = stats.into();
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

/// Hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// The blob of `data`; poses get the last matrix row `0 0 0 1`.
pub fn encode(data: &SessionData) -> Vec<u8> {
    match data {
        SessionData::Markers { frames, .. } => frame_blob::encode_markers(frames),
        SessionData::Poses(p) => frame_blob::encode_poses(&p.times, p.poses.iter().map(frame_blob::matrix_of)),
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
