//! `pivot_calibration` (docs/method.md §3.3): params `session`, `tool`?
//! (default: the session's tool). A pose session is calibrated directly; a
//! marker session is first registered frame by frame (≥ 3 seen markers) with
//! the tool's stored geometry, exactly as `trackerr pivot` does. Result: the
//! `PivotCalibrationResult` of `trackerr pivot --json`.

use super::common;
use crate::jobs::registry::JobKind;
use crate::jobs::{Failure, JobContext};
use crate::services::Error;
use crate::store::Db;
use crate::store::sessions::SessionData;
use async_trait::async_trait;
use serde::{Deserialize, Serialize};
use trackerr_api::pivot::PivotCalibrationResult;
use trackerr_api::session::SessionKind;
use trackerr_core::pivot::{MIN_POSES, pivot_calibration, register_frames};

/// Params of `pivot_calibration`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = PivotCalibrationParams)]
pub struct Params {
    /// Session id (a pose session of at least 3 poses, or a marker session).
    #[schema(minimum = 1)]
    pub session: i64,
    /// Tool whose geometry registers a marker session (default: the session's).
    #[serde(default)]
    pub tool: Option<String>,
}

/// The kind `pivot_calibration`.
pub struct PivotCalibration;

#[async_trait]
impl JobKind for PivotCalibration {
    const NAME: &'static str = "pivot_calibration";
    type Params = Params;
    type Output = PivotCalibrationResult;

    async fn validate(mut p: Params, db: &Db) -> Result<Params, Error> {
        let session = common::session(db, p.session).await?;
        let tool_name = p.tool.clone().unwrap_or_else(|| session.tool.clone());
        let (_, tool) = common::tool(db, &tool_name).await?;
        match session.kind {
            SessionKind::Markers => common::check_marker_ids("tool", &session, &tool)?,
            SessionKind::Poses if session.frame_count < MIN_POSES => {
                return Err(Error::field(
                    "session",
                    format!(
                        "a pivot calibration needs at least {MIN_POSES} poses; session has {}",
                        session.frame_count
                    ),
                ));
            }
            SessionKind::Poses => {}
        }
        p.tool = Some(tool_name);
        Ok(p)
    }

    async fn run(ctx: &JobContext, p: Params) -> Result<PivotCalibrationResult, Failure> {
        ctx.progress.stage("loading", 0.0);
        let session = common::load_session(&ctx.db, p.session).await?;
        let tool_name = p.tool.unwrap_or_else(|| session.meta.tool.clone());
        let (_, tool) = common::tool(&ctx.db, &tool_name).await?;
        let result = ctx
            .compute(move |progress| {
                progress.check()?;
                let poses = match session.data {
                    SessionData::Poses(p) => p.poses,
                    data @ SessionData::Markers { .. } => {
                        progress.stage("registration", 0.1);
                        let frames = common::frames_for_tool(data, &tool)?;
                        let (poses, _) = register_frames(&tool.positions(), &frames);
                        if poses.is_empty() {
                            return Err(Failure::failed(
                                "cannot calibrate",
                                "no frame has 3 or more seen, non-collinear markers of the tool",
                            ));
                        }
                        poses
                    }
                };
                progress.check()?;
                progress.stage("calibration", 0.6);
                let calibration =
                    pivot_calibration(&poses).map_err(|e| Failure::failed("cannot calibrate", e.to_string()))?;
                Ok(PivotCalibrationResult::from(&calibration))
            })
            .await?;
        Ok(result)
    }
}
