//! What the two SQL backends (`store/sqlite`, `store/postgres`) share: the
//! mapping of their rows to the store's records. The records themselves
//! (`store::jobs`, `store::sessions`) name no database library, so the
//! mappings live here, once, for either backend's row type.

use super::StoreError;
use super::sessions::SessionRow;
use trackerr_api::session::{SessionKind, SessionStats};
use trackerr_api::tracker::Tracker;

/// Implements `sqlx::FromRow` for [`JobRow`](super::jobs::JobRow) and
/// [`Claimed`](super::jobs::Claimed) on the row type `$row` of one backend
/// (the columns are read by name, so both backends' queries name them alike).
macro_rules! job_rows {
    ($row:ty) => {
        impl FromRow<'_, $row> for JobRow {
            fn from_row(r: &$row) -> Result<Self, sqlx::Error> {
                Ok(Self {
                    id: r.try_get("id")?,
                    kind: r.try_get("kind")?,
                    status: r.try_get("status")?,
                    params: r.try_get("params")?,
                    progress: r.try_get("progress")?,
                    stage: r.try_get("stage")?,
                    result: r.try_get("result")?,
                    error: r.try_get("error")?,
                    seed: r.try_get("seed")?,
                    attempts: r.try_get("attempts")?,
                    lease_owner: r.try_get("lease_owner")?,
                    lease_expires_at: r.try_get("lease_expires_at")?,
                    cancel_requested: r.try_get("cancel_requested")?,
                    created_at: r.try_get("created_at")?,
                    started_at: r.try_get("started_at")?,
                    finished_at: r.try_get("finished_at")?,
                })
            }
        }

        impl FromRow<'_, $row> for Claimed {
            fn from_row(r: &$row) -> Result<Self, sqlx::Error> {
                Ok(Self {
                    id: r.try_get("id")?,
                    kind: r.try_get("kind")?,
                    params: r.try_get("params")?,
                    attempts: r.try_get("attempts")?,
                })
            }
        }
    };
}
pub(super) use job_rows;

/// One row of the `sessions` metadata columns, as either backend returns it.
#[derive(Debug, sqlx::FromRow)]
pub(super) struct RawSessionRow {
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

impl TryFrom<RawSessionRow> for SessionRow {
    type Error = StoreError;

    fn try_from(r: RawSessionRow) -> Result<Self, StoreError> {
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

/// One row of `trackers`, as either backend returns it.
#[derive(Debug, Clone, sqlx::FromRow)]
pub(super) struct TrackerRow {
    name: String,
    vendor: Option<String>,
    model: Option<String>,
    serial: Option<String>,
    notes: Option<String>,
    created_at: String,
    active_model_id: Option<i64>,
}

impl From<TrackerRow> for Tracker {
    fn from(r: TrackerRow) -> Self {
        Tracker {
            name: r.name,
            vendor: r.vendor,
            model: r.model,
            serial: r.serial,
            notes: r.notes,
            created_at: r.created_at,
            active_model_id: r.active_model_id,
        }
    }
}
