//! `spin_calibration` (docs/method.md §3.3.3): params `session`, `tool`?
//! (default: the session's tool), and optionally the tip, either `tip` (tool
//! frame, mm) or `pivot_job` (a succeeded `pivot_calibration` job whose
//! result's `tip` is used), not both. A pose session is calibrated directly;
//! a marker session is first registered frame by frame (≥ 3 seen markers)
//! with the tool's stored geometry, as `trackerr spin` does. Result: the
//! `SpinCalibrationResult` of `trackerr spin --json`, with the tool (tip and
//! shaft axis set) when there is a tip.
//!
//! A pose session is calibrated at submission too: what its data decide (too
//! few poses, too little spin, a pivot rather than a spin) is refused with 422
//! on `session`, naming the figures. A marker session, whose registration
//! costs more, is checked when the job runs and fails with the same reasons.

use super::common;
use super::pivot_calibration::PivotCalibration;
use crate::jobs::registry::JobKind;
use crate::jobs::{Failure, JobContext};
use crate::services::Error;
use crate::store::Db;
use crate::store::sessions::SessionData;
use async_trait::async_trait;
use serde::{Deserialize, Serialize};
use trackerr_api::job::JobStatus;
use trackerr_api::session::SessionKind;
use trackerr_api::spin::SpinCalibrationResult;
use trackerr_core::Vec3;
use trackerr_core::spin::{MIN_POSES, SpinError, spin_calibration};

/// Params of `spin_calibration`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = SpinCalibrationParams)]
pub struct Params {
    /// Session id (a pose session of at least 3 poses, or a marker session)
    /// of the tool spun about its shaft with its tip in a divot.
    #[schema(minimum = 1)]
    pub session: i64,
    /// Tool whose geometry registers a marker session, and which the result
    /// returns with tip and shaft axis (default: the session's).
    #[serde(default)]
    pub tool: Option<String>,
    /// The tip in the tool frame, mm, e.g. from a pivot calibration; orients
    /// the axis and gives the tool-tip frame. Not with `pivot_job`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<trackerr_api::doc::Point3>)]
    pub tip: Option<[f64; 3]>,
    /// Id of a succeeded `pivot_calibration` job whose `tip` is used. Not with `tip`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1)]
    pub pivot_job: Option<i64>,
}

/// The kind `spin_calibration`.
pub struct SpinCalibration;

#[async_trait]
impl JobKind for SpinCalibration {
    const NAME: &'static str = "spin_calibration";
    type Params = Params;
    type Output = SpinCalibrationResult;

    async fn validate(mut p: Params, db: &Db) -> Result<Params, Error> {
        let session = common::session(db, p.session).await?;
        let tool_name = p.tool.clone().unwrap_or_else(|| session.tool.clone());
        let (_, tool) = common::tool(db, &tool_name).await?;
        if let Some(tip) = &p.tip
            && !tip.iter().all(|v| v.is_finite())
        {
            return Err(Error::field("tip", "must be finite numbers"));
        }
        let tip = match (p.tip, p.pivot_job) {
            (Some(_), Some(_)) => {
                return Err(Error::field("pivot_job", "give the tip either as tip or as pivot_job, not both"));
            }
            (tip, None) => tip,
            (None, Some(job)) => Some(pivot_tip(db, job).await?),
        };
        match session.kind {
            SessionKind::Markers => common::check_marker_ids("tool", &session, &tool)?,
            SessionKind::Poses if session.frame_count < MIN_POSES => {
                return Err(Error::field(
                    "session",
                    format!("a spin calibration needs at least {MIN_POSES} poses; session has {}", session.frame_count),
                ));
            }
            SessionKind::Poses => {
                // The data decide: calibrate now (linear in the poses) and refuse what would fail.
                let loaded = common::load_session(db, p.session).await?;
                if let SessionData::Poses(poses) = loaded.data {
                    let tip = tip.map(Vec3::from);
                    let outcome = tokio::task::spawn_blocking(move || spin_calibration(&poses.poses, tip))
                        .await
                        .map_err(Error::internal)?;
                    if let Err(e) = outcome {
                        let field = if e == SpinError::NonFiniteTip { "tip" } else { "session" };
                        return Err(Error::field(field, format!("session {}: {e}", p.session)));
                    }
                }
            }
        }
        p.tool = Some(tool_name);
        Ok(p)
    }

    async fn run(ctx: &JobContext, p: Params) -> Result<SpinCalibrationResult, Failure> {
        ctx.progress.stage("loading", 0.0);
        let tip = match (p.tip, p.pivot_job) {
            (Some(tip), _) => Some(tip),
            (None, Some(job)) => Some(pivot_tip(&ctx.db, job).await?),
            (None, None) => None,
        };
        let session = common::load_session(&ctx.db, p.session).await?;
        let tool_name = p.tool.unwrap_or_else(|| session.meta.tool.clone());
        let (spec, tool) = common::tool(&ctx.db, &tool_name).await?;
        let result = ctx
            .compute(move |progress| {
                progress.check()?;
                progress.stage("registration", 0.1);
                let poses = common::session_poses(session.data, &tool)?.poses;
                progress.check()?;
                progress.stage("calibration", 0.6);
                let calibration = spin_calibration(&poses, tip.map(Vec3::from))
                    .map_err(|e| Failure::failed("cannot calibrate", e.to_string()))?;
                Ok(SpinCalibrationResult::new(&calibration, Some(&spec)))
            })
            .await?;
        Ok(result)
    }
}

/// The tip of the `pivot_calibration` job `id`: 404 when there is no such
/// job, 422 on `pivot_job` unless it is a succeeded `pivot_calibration` whose
/// result has a finite `tip`. (Read from the stored JSON by its field alone.)
async fn pivot_tip(db: &Db, id: i64) -> Result<[f64; 3], Error> {
    let row = db.job(id).await?.ok_or_else(|| Error::not_found("job", &id.to_string()))?;
    if row.kind != PivotCalibration::NAME {
        return Err(Error::field(
            "pivot_job",
            format!("job {id} is a {} job, not a {} job", row.kind, PivotCalibration::NAME),
        ));
    }
    let status = row.status()?;
    if status != JobStatus::Succeeded {
        return Err(Error::field(
            "pivot_job",
            format!("pivot calibration job {id} is {}, not succeeded: it has no tip", row.status),
        ));
    }
    let result: serde_json::Value =
        serde_json::from_str(row.result.as_deref().unwrap_or("null")).map_err(Error::internal)?;
    serde_json::from_value::<[f64; 3]>(result["tip"].clone())
        .ok()
        .filter(|tip| tip.iter().all(|v| v.is_finite()))
        .ok_or_else(|| Error::field("pivot_job", format!("the result of pivot calibration job {id} has no tip")))
}
