//! What every kind needs: params parsing, bounds, and loading sessions, tools
//! and models. Each loader answers the domain [`Error`]: a refusal at
//! validation, a failed job (with the same class and message) at run time.

use crate::jobs::Failure;
use crate::services::Error;
use crate::services::models;
use crate::store::sessions::{LoadedSession, SessionData, SessionRow};
use crate::store::{Db, StoreError};
use trackerr_api::model::ModelRef;
use trackerr_api::session::SessionKind;
use trackerr_api::tool::ToolSpec;
use trackerr_core::frames::MarkerFrames;
use trackerr_core::geometry::Rigid;
use trackerr_core::model::ErrorModel;
use trackerr_core::pivot::register_frames;
use trackerr_core::tool::Tool;

/// Largest `repeats` (docs/api.md, "Jobs").
pub const MAX_REPEATS: u64 = 1_000_000;
/// Largest `poses`.
pub const MAX_POSES: u64 = 1_000_000;
/// Largest `frames`.
pub const MAX_FRAMES: u64 = 10_000_000;
/// Largest `n_poses`.
pub const MAX_N_POSES: u64 = 100_000;

/// 422 on `field` unless `lo <= value <= hi`.
pub fn bound(field: &str, value: u64, lo: u64, hi: u64) -> Result<(), Error> {
    if value < lo || value > hi {
        return Err(Error::field(field, format!("must be between {lo} and {hi}, got {value}")));
    }
    Ok(())
}

/// 422 on `field` unless `value` is finite and in `(lo, hi]`.
pub fn positive_finite(field: &str, value: f64, hi: f64) -> Result<(), Error> {
    if !(value.is_finite() && value > 0.0 && value <= hi) {
        return Err(Error::field(field, format!("must be a finite number in (0, {hi}], got {value}")));
    }
    Ok(())
}

/// 404 unless the tracker exists.
pub async fn require_tracker(db: &Db, name: &str) -> Result<(), Error> {
    if db.tracker_exists(name).await? { Ok(()) } else { Err(Error::not_found("tracker", name)) }
}

/// The stored tool `name` (404 when unknown, 422 when it no longer
/// converts), parsed and converted: the same answer at validation and at run
/// time, where it fails the job ([`crate::services::tools::load`]).
pub async fn tool(db: &Db, name: &str) -> Result<(ToolSpec, Tool), Error> {
    crate::services::tools::load(db, name).await
}

/// The session `id`'s metadata (404 when unknown).
pub async fn session(db: &Db, id: i64) -> Result<SessionRow, Error> {
    db.session(id).await?.ok_or_else(|| Error::not_found("session", &id.to_string()))
}

/// 422 on `field` unless the session holds raw markers.
pub fn require_markers(field: &str, session: &SessionRow) -> Result<(), Error> {
    if session.kind != SessionKind::Markers {
        return Err(Error::field(
            field,
            format!("session {} holds tool poses; this job needs raw marker positions", session.id),
        ));
    }
    Ok(())
}

/// 422 on `field` unless every marker of `session` is a marker of `tool`
/// (when the job uses another tool than the session's).
pub fn check_marker_ids(field: &str, session: &SessionRow, tool: &Tool) -> Result<(), Error> {
    if let Some(id) = session.marker_ids.iter().find(|id| tool.index_of(id).is_none()) {
        return Err(Error::field(
            field,
            format!("session {} has marker {id:?}, which tool {:?} does not have", session.id, tool.name),
        ));
    }
    Ok(())
}

/// Resolves a model reference: 404 unknown, 422 unusable (field
/// `<field>.<inner field>`), at validation and, failing the job, at run time.
pub async fn resolve_model(
    db: &Db,
    tracker: Option<&str>,
    reference: &ModelRef,
    position: usize,
    field: &str,
) -> Result<(String, ErrorModel), Error> {
    models::resolve(db, tracker, reference, position).await.map_err(|e| Error::from(e.prefixed(field)))
}

/// Session `id` with its frames (404 when unknown).
pub async fn load_session(db: &Db, id: i64) -> Result<LoadedSession, Error> {
    match db.load_session(id).await {
        Err(StoreError::NotFound { .. }) => Err(Error::not_found("session", &id.to_string())),
        other => Ok(other?),
    }
}

/// The marker frames of `data` with their columns in `tool`'s marker order:
/// a session column whose id the tool lacks is refused, a tool marker the
/// session lacks is never seen. (Plain data plumbing: the session's own tool
/// gives the columns unchanged.)
pub fn frames_for_tool(data: SessionData, tool: &Tool) -> Result<MarkerFrames, Failure> {
    let SessionData::Markers { marker_ids, frames } = data else {
        return Err(Failure::failed("not a marker session", "this job needs raw marker positions, not poses"));
    };
    let ids: Vec<&str> = tool.markers.iter().map(|m| m.id.as_str()).collect();
    if marker_ids.iter().map(String::as_str).eq(ids.iter().copied()) {
        return Ok(frames);
    }
    let mut column = Vec::with_capacity(marker_ids.len());
    for id in &marker_ids {
        let k = tool
            .index_of(id)
            .ok_or_else(|| Failure::failed("marker ids", format!("tool {:?} has no marker {id:?}", tool.name)))?;
        column.push(k);
    }
    let n = tool.markers.len();
    let mut out = MarkerFrames::new(n);
    for j in 0..frames.len() {
        let (positions, seen) = frames.frame(j);
        let mut row = vec![None; n];
        for (i, &k) in column.iter().enumerate() {
            if seen[i] {
                row[k] = Some(positions[i]);
            }
        }
        out.push(frames.times[j], row);
    }
    Ok(out)
}

/// A session's poses for a pivot or spin calibration.
pub struct SessionPoses {
    /// Tool-to-tracker poses.
    pub poses: Vec<Rigid>,
    /// For a marker session, the frame each pose came from.
    pub pose_frames: Option<Vec<usize>>,
    /// For a marker session, the tool markers seen in each pose's frame (tool order).
    pub visible: Option<Vec<Vec<bool>>>,
}

/// The poses of a session for a pivot or spin calibration: a pose session's poses as
/// stored, a marker session's frames registered to `tool` (docs/method.md
/// §3.1), with the frame and seen markers of each pose.
pub fn session_poses(data: SessionData, tool: &Tool) -> Result<SessionPoses, Failure> {
    match data {
        SessionData::Poses(p) => Ok(SessionPoses { poses: p.poses, pose_frames: None, visible: None }),
        data @ SessionData::Markers { .. } => {
            let frames = frames_for_tool(data, tool)?;
            let (poses, used) = register_frames(&tool.positions(), &frames);
            if poses.is_empty() {
                return Err(Failure::failed(
                    "cannot calibrate",
                    "no frame has 3 or more seen, non-collinear markers of the tool",
                ));
            }
            let visible = used.iter().map(|&j| frames.frame(j).1.to_vec()).collect();
            Ok(SessionPoses { poses, pose_frames: Some(used), visible: Some(visible) })
        }
    }
}
