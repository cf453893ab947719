//! `pivot_calibration` (docs/method.md §3.3): params `session`, `tool`?
//! (default: the session's tool), `method` (`algebraic` by default, `sphere`,
//! `ransac`, `iterative`) with `ransac` or `iterative` settings. A pose session
//! is calibrated directly; a marker session is first registered frame by frame
//! (≥ 3 seen markers) with the tool's geometry, exactly as `trackerr pivot`
//! does. The motion check runs at submission (422 naming the figures). When the
//! session's tracker has an active model, the result adds the calibration
//! error that model predicts for the fit's poses (docs/method.md §3.9), and
//! with `predict_samples` its seeded Monte-Carlo. Result: the
//! `PivotCalibrationResult` of `trackerr pivot --json` plus the prediction.

use super::common;
use crate::jobs::budget::{self, Estimate};
use crate::jobs::registry::JobKind;
use crate::jobs::{Failure, JobContext};
use crate::services::Error;
use crate::services::pivot::{FitPoses, ModelSource, predicted};
use crate::store::Db;
use async_trait::async_trait;
use serde::{Deserialize, Serialize};
use trackerr_api::pivot::{IterativeSettings, PivotCalibrationResult, PivotMethodName, RansacSettings};
use trackerr_api::session::SessionKind;
use trackerr_core::pivot::motion::{MIN_SWING_DEG, check_motion, motion_of};
use trackerr_core::pivot::{MIN_POSES, PivotMethod, calibrate};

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
    /// The calibration method (docs/method.md §3.3.1).
    #[serde(default)]
    pub method: PivotMethodName,
    /// RANSAC settings (method `ransac` only; defaults: 10 iterations, 4 mm, 0.25, seed 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ransac: Option<RansacSettings>,
    /// Rejection settings (method `iterative` only; defaults: k = 3, 100 solves).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iterative: Option<IterativeSettings>,
    /// Also estimate the predicted calibration error by a Monte-Carlo of this
    /// many samples (docs/method.md §3.9); the first-order prediction is always made.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 2, maximum = 1000000)]
    pub predict_samples: Option<u32>,
    /// Seed of that Monte-Carlo (default 0): same seed, same figures.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(format = "uint64", maximum = 18_446_744_073_709_551_615_u64)]
    pub predict_seed: Option<u64>,
}

impl Params {
    /// The core method, with the settings (or their defaults) of the one chosen.
    fn method(&self) -> PivotMethod {
        match self.method {
            PivotMethodName::Algebraic => PivotMethod::Algebraic,
            PivotMethodName::Sphere => PivotMethod::Sphere,
            PivotMethodName::Ransac => PivotMethod::Ransac(self.ransac.unwrap_or_default().to_core()),
            PivotMethodName::Iterative => PivotMethod::Iterative(self.iterative.unwrap_or_default().to_core()),
        }
    }

    /// 422 for settings of another method and for settings out of range.
    fn check_settings(&self) -> Result<(), Error> {
        if self.ransac.is_some() && self.method != PivotMethodName::Ransac {
            return Err(Error::field("ransac", "RANSAC settings apply to method \"ransac\" only"));
        }
        if self.iterative.is_some() && self.method != PivotMethodName::Iterative {
            return Err(Error::field("iterative", "rejection settings apply to method \"iterative\" only"));
        }
        if self.predict_seed.is_some() && self.predict_samples.is_none() {
            return Err(Error::field("predict_seed", "applies to the Monte-Carlo of predict_samples only"));
        }
        if self.predict_samples.is_some_and(|n| !(2..=1_000_000).contains(&n)) {
            return Err(Error::field("predict_samples", "must be between 2 and 1000000"));
        }
        if let Some(r) = &self.ransac {
            if !(1..=100_000).contains(&r.iterations) {
                return Err(Error::field("ransac.iterations", "must be between 1 and 100000"));
            }
            if !(r.threshold_mm.is_finite() && r.threshold_mm > 0.0) {
                return Err(Error::field("ransac.threshold_mm", "must be a positive number of millimetres"));
            }
            if !(0.0..1.0).contains(&r.consensus) {
                return Err(Error::field("ransac.consensus", "must be a fraction in [0, 1)"));
            }
        }
        if let Some(i) = &self.iterative {
            if !(i.k_sigma.is_finite() && i.k_sigma > 0.0) {
                return Err(Error::field("iterative.k_sigma", "must be a positive number"));
            }
            if !(1..=10_000).contains(&i.max_iterations) {
                return Err(Error::field("iterative.max_iterations", "must be between 1 and 10000"));
            }
        }
        Ok(())
    }
}

/// The kind `pivot_calibration`.
pub struct PivotCalibration;

#[async_trait]
impl JobKind for PivotCalibration {
    const NAME: &'static str = "pivot_calibration";
    type Params = Params;
    type Output = PivotCalibrationResult;

    async fn estimate(p: &Params, db: &Db) -> Result<Option<Estimate>, Error> {
        let iterations = match p.method {
            PivotMethodName::Ransac => Some(u64::from(p.ransac.unwrap_or_default().iterations)),
            _ => None,
        };
        if iterations.is_none() && p.predict_samples.is_none() {
            return Ok(None);
        }
        let session = common::session(db, p.session).await?;
        Ok(budget::pivot(iterations, p.predict_samples.map(u64::from), session.frame_count as u64))
    }

    async fn validate(mut p: Params, db: &Db) -> Result<Params, Error> {
        p.check_settings()?;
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
        // The motion check (docs/method.md §3.3) at submission: a recording
        // that cannot determine the tip is refused before a job exists.
        let data = common::load_session(db, p.session).await?.data;
        let common::SessionPoses { poses, .. } = common::session_poses(data, &tool).map_err(|f| match f {
            Failure::Failed(e) => Error::field("session", e.detail),
            Failure::Stopped(_) => Error::field("session", "stopped"),
        })?;
        let motion = motion_of(&poses).map_err(|e| Error::field("session", e.to_string()))?;
        check_motion(&motion, MIN_SWING_DEG).map_err(|e| Error::field("session", e.to_string()))?;
        p.tool = Some(tool_name);
        Ok(p)
    }

    async fn run(ctx: &JobContext, p: Params) -> Result<PivotCalibrationResult, Failure> {
        ctx.progress.stage("loading", 0.0);
        let session = common::load_session(&ctx.db, p.session).await?;
        let tool_name = p.tool.clone().unwrap_or_else(|| session.meta.tool.clone());
        let (_, tool) = common::tool(&ctx.db, &tool_name).await?;
        let tracker = session.meta.tracker.clone();
        // The model as it is when the run starts: an activation later applies to later runs.
        let model = match ctx.db.active_model_id(&tracker).await? {
            Some(id) => ctx.db.model(id).await?.map(|record| (id, record.model)),
            None => None,
        };
        let method = p.method();
        let result = ctx
            .compute(move |progress| {
                progress.check()?;
                progress.stage("registration", 0.1);
                let common::SessionPoses { poses, pose_frames, visible } = common::session_poses(session.data, &tool)?;
                progress.check()?;
                progress.stage("calibration", 0.5);
                let cannot = |e: &dyn std::fmt::Display| Failure::failed("cannot calibrate", e.to_string());
                let motion = motion_of(&poses).map_err(|e| cannot(&e))?;
                check_motion(&motion, MIN_SWING_DEG).map_err(|e| cannot(&e))?;
                let fit = calibrate(&poses, &method).map_err(|e| cannot(&e))?;
                let mut result = PivotCalibrationResult::new(&method, &fit, &motion);
                result.pose_frames = pose_frames;
                progress.check()?;
                progress.stage("prediction", 0.7);
                let Some((model_id, model)) = &model else {
                    result.predicted_error_unavailable =
                        Some(format!("tracker {tracker:?} has no active model to predict the calibration error with"));
                    return Ok(result);
                };
                let source = ModelSource::Tracker { tracker: &tracker, model_id: *model_id };
                let used = FitPoses { poses: &poses, visible: visible.as_deref(), method: &method, fit: &fit };
                let monte_carlo = p.predict_samples.map(|n| (n as usize, p.predict_seed.unwrap_or(0)));
                result.set_prediction(predicted(source, model, &tool, &used, monte_carlo));
                Ok(result)
            })
            .await?;
        Ok(result)
    }
}
