//! Results of the `pivot_calibration` and `reference_body` jobs (docs/api.md,
//! "Jobs"; docs/method.md §3.2–§3.3), and of `trackerr pivot --json`.

use crate::tool::ToolSpec;
use serde::{Deserialize, Serialize};
use trackerr_core::geometry::{Mat3, Vec3};
use trackerr_core::pivot::iterative::IterativeOptions;
use trackerr_core::pivot::motion::{MIN_SWING_DEG, Motion};
use trackerr_core::pivot::ransac::RansacOptions;
use trackerr_core::pivot::{PivotFit, PivotMethod};
use trackerr_core::reference_body::ReferenceBody;
use trackerr_core::tool::Tool;
use utoipa::ToSchema;

/// A pivot calibration method (docs/method.md §3.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PivotMethodName {
    /// The algebraic two-step least squares of paper eq. 7 over all poses.
    #[default]
    Algebraic,
    /// A least-squares sphere through the tool origins, then the tip in the tool frame.
    Sphere,
    /// RANSAC over 3-pose algebraic fits (scikit-surgerycalibration's defaults).
    Ransac,
    /// Iterative rejection of poses beyond `k·σ` (PLUS's).
    Iterative,
}

/// RANSAC settings (docs/method.md §3.3.1); every field defaults to
/// scikit-surgerycalibration's value.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields, default)]
pub struct RansacSettings {
    /// Models tried (3 random poses each).
    #[schema(minimum = 1, maximum = 100000)]
    pub iterations: u32,
    /// A pose is an inlier when its tip lies closer than this to the model's divot, mm.
    #[schema(exclusive_minimum = 0.0)]
    pub threshold_mm: f64,
    /// A model counts only when its inlier fraction exceeds this.
    #[schema(minimum = 0.0, exclusive_maximum = 1.0)]
    pub consensus: f64,
    /// Seed of the pose sampler (ChaCha8): same seed, same result.
    #[schema(format = "uint64", maximum = 18_446_744_073_709_551_615_u64)]
    pub seed: u64,
    /// Stop at the first model that reaches consensus.
    pub early_exit: bool,
}

impl Default for RansacSettings {
    fn default() -> Self {
        Self::from(&RansacOptions::default())
    }
}

/// Settings of the iterative rejection (docs/method.md §3.3.1); the
/// defaults are PLUS's `k` and a cap of 100 solves.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields, default)]
pub struct IterativeSettings {
    /// Poses with a residual component `k·σ` or more from the mean are dropped.
    #[schema(exclusive_minimum = 0.0)]
    pub k_sigma: f64,
    /// At most this many solves.
    #[schema(minimum = 1, maximum = 10000)]
    pub max_iterations: u32,
}

impl Default for IterativeSettings {
    fn default() -> Self {
        Self::from(&IterativeOptions::default())
    }
}

impl RansacSettings {
    /// The core options.
    pub fn to_core(&self) -> RansacOptions {
        RansacOptions {
            iterations: self.iterations as usize,
            threshold_mm: self.threshold_mm,
            consensus: self.consensus,
            seed: self.seed,
            early_exit: self.early_exit,
        }
    }
}

impl IterativeSettings {
    /// The core options.
    pub fn to_core(&self) -> IterativeOptions {
        IterativeOptions { k_sigma: self.k_sigma, max_iterations: self.max_iterations as usize }
    }
}

/// How much the tool turned (docs/method.md §3.3.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct PivotMotion {
    /// RMS rotation about the mean orientation along the principal axes of the
    /// rotation vectors, descending, degrees (for a pivot: two swings across
    /// the shaft, then the spin about it).
    pub rotation_spread_deg: [f64; 3],
    /// The second of those, which the check compares with `min_swing_deg`, degrees.
    pub swing_deg: f64,
    /// The threshold, degrees.
    pub min_swing_deg: f64,
    /// Numerical rank of the 3N×6 system of paper eq. 7 (6 when the tip is determined).
    pub rank: usize,
}

impl From<&Motion> for PivotMotion {
    fn from(m: &Motion) -> Self {
        Self {
            rotation_spread_deg: m.rotation_spread_deg,
            swing_deg: m.swing_deg(),
            min_swing_deg: MIN_SWING_DEG,
            rank: m.rank,
        }
    }
}

/// Result of a pivot calibration (paper §5.2.2 eq. 6–7, docs/method.md §3.3)
/// by any method: the tip and divot, every pose's residual, the poses the
/// final fit used and left out, and its conditioning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct PivotCalibrationResult {
    /// The method used.
    pub method: PivotMethodName,
    /// The RANSAC settings used (method `ransac` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ransac: Option<RansacSettings>,
    /// The rejection settings used (method `iterative` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iterative: Option<IterativeSettings>,
    /// `p`, the tip in the tool frame, mm.
    pub tip: [f64; 3],
    /// `q`, the divot (pivot point) in tracker coordinates, mm.
    pub divot: [f64; 3],
    /// RMS over the inlier poses of the pointer tip spread `|PTS_i| = |R_i p + T_i − q|`, mm.
    pub pts_rms_mm: f64,
    /// Mean of `|PTS_i|` over the inliers, mm.
    pub pts_mean_mm: f64,
    /// Largest `|PTS_i|` over the inliers, mm.
    pub pts_max_mm: f64,
    /// RMS over the inliers' 3N scalar components of the residual (scikit-surgery's "residual"), mm.
    pub component_rms_mm: f64,
    /// Condition number of the final solve: the stacked 3N×6 system of eq. 7,
    /// or for `sphere` the N×4 Jacobian of the sphere fit.
    pub condition_number: f64,
    /// Tip covariance from the residuals, mm², row major: `σ̂² (AᵀA)⁻¹`,
    /// `σ̂² = |r|² / (3N − 6)`, of the final algebraic solve, or for `sphere`
    /// the sphere fit's first-order propagation.
    pub tip_covariance_mm2: [[f64; 3]; 3],
    /// Number of poses the final fit used (the inliers).
    pub frames_used: usize,
    /// `|PTS_i|` of every pose in pose order, outliers included, mm.
    pub residuals_mm: Vec<f64>,
    /// Poses (indices into `residuals_mm`) that the final fit used.
    pub inliers: Vec<usize>,
    /// Poses it left out (empty for `algebraic` and `sphere`).
    pub outliers: Vec<usize>,
    /// For a marker session, the session frame each pose was registered from
    /// (frames with fewer than 3 seen markers give no pose); absent for a pose session.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_frames: Option<Vec<usize>>,
    /// Iterations: RANSAC models tried, rejection solves, Gauss–Newton steps of the sphere fit, 1 for `algebraic`.
    pub iterations: usize,
    /// How much the tool turned.
    pub motion: PivotMotion,
    /// The calibration error that the session's tracker's active model
    /// predicts for these very poses (docs/method.md §3.9); absent when the
    /// tracker has no active model or the prediction is not possible, with
    /// the reason in `predicted_error_unavailable`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predicted_error: Option<PredictedCalibrationError>,
    /// Why there is no `predicted_error`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predicted_error_unavailable: Option<String>,
    /// Human-readable warnings (poor conditioning, suspected outliers, iteration cap); empty when none.
    pub warnings: Vec<String>,
}

impl PivotCalibrationResult {
    /// The wire result of a calibration `fit` by `method` of poses that moved as `motion`.
    pub fn new(method: &PivotMethod, fit: &PivotFit, motion: &Motion) -> Self {
        let (name, ransac, iterative) = match method {
            PivotMethod::Algebraic => (PivotMethodName::Algebraic, None, None),
            PivotMethod::Sphere => (PivotMethodName::Sphere, None, None),
            PivotMethod::Ransac(o) => (PivotMethodName::Ransac, Some(RansacSettings::from(o)), None),
            PivotMethod::Iterative(o) => (PivotMethodName::Iterative, None, Some(IterativeSettings::from(o))),
        };
        Self {
            method: name,
            ransac,
            iterative,
            tip: vec3(&fit.tip),
            divot: vec3(&fit.divot),
            pts_rms_mm: fit.pts_rms_mm,
            pts_mean_mm: fit.pts_mean_mm,
            pts_max_mm: fit.pts_max_mm,
            component_rms_mm: fit.component_rms_mm,
            condition_number: fit.condition_number,
            tip_covariance_mm2: mat3(&fit.tip_covariance_mm2),
            frames_used: fit.inliers.len(),
            residuals_mm: fit.residuals_mm.clone(),
            inliers: fit.inliers.clone(),
            outliers: fit.outliers.clone(),
            pose_frames: None,
            iterations: fit.iterations,
            motion: PivotMotion::from(motion),
            predicted_error: None,
            predicted_error_unavailable: None,
            warnings: fit.warnings.iter().map(ToString::to_string).collect(),
        }
    }
}

/// The error of a calibration's tip that a tracker's two-component model
/// predicts for the calibration's own poses (docs/method.md §3.9; paper §8.1,
/// Fig. 13): the bias from the systematic part and the covariance from the
/// random part, propagated to first order through registration and the
/// least squares of eq. 7, with a seeded Monte-Carlo of the same when asked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct PredictedCalibrationError {
    /// The model that made the prediction, in words (e.g. `model 3 of tracker "certus-1"`).
    pub model: String,
    /// The tracker whose active model made the prediction (absent for a model file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tracker: Option<String>,
    /// That model's id, as it was active when the job ran (absent for a model file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_id: Option<i64>,
    /// Expected tip error `E[p̂ − p]` (tool frame), mm.
    pub bias_mm: [f64; 3],
    /// Tip error covariance (tool frame), mm², row major.
    pub covariance_mm2: [[f64; 3]; 3],
    /// RMS tip error `sqrt(|bias|² + tr C)`, mm.
    pub rms_mm: f64,
    /// The RMS tip error the residuals suggest, `sqrt(tr tip_covariance_mm2)`, mm.
    pub residual_rms_mm: f64,
    /// `rms_mm / residual_rms_mm`: how many times the residuals understate
    /// the predicted error (below 1: they overstate it).
    pub understatement: f64,
    /// The comparison in words.
    pub summary: String,
    /// The Monte-Carlo estimate of the same figures (when `predict_samples` was given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub monte_carlo: Option<MonteCarloCalibrationError>,
}

/// A seeded Monte-Carlo estimate of a calibration's tip error under a model
/// (docs/method.md §3.9): every sample perturbs every seen marker of every
/// pose with the model, registers, calibrates and compares with the noise-free tip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct MonteCarloCalibrationError {
    /// Samples drawn.
    pub samples: usize,
    /// The seed: same seed, same figures.
    #[schema(format = "uint64", maximum = 18_446_744_073_709_551_615_u64)]
    pub seed: u64,
    /// Mean tip error (tool frame), mm.
    pub bias_mm: [f64; 3],
    /// Covariance of the tip error (tool frame), mm², row major.
    pub covariance_mm2: [[f64; 3]; 3],
    /// RMS tip error, mm.
    pub rms_mm: f64,
}

impl PivotCalibrationResult {
    /// Sets the predicted calibration error, or the reason there is none.
    pub fn set_prediction(&mut self, prediction: Result<PredictedCalibrationError, String>) {
        match prediction {
            Ok(p) => self.predicted_error = Some(p),
            Err(reason) => self.predicted_error_unavailable = Some(reason),
        }
    }
}

impl From<&RansacOptions> for RansacSettings {
    fn from(o: &RansacOptions) -> Self {
        Self {
            iterations: o.iterations as u32,
            threshold_mm: o.threshold_mm,
            consensus: o.consensus,
            seed: o.seed,
            early_exit: o.early_exit,
        }
    }
}

impl From<&IterativeOptions> for IterativeSettings {
    fn from(o: &IterativeOptions) -> Self {
        Self { k_sigma: o.k_sigma, max_iterations: o.max_iterations as u32 }
    }
}

/// Result of a reference-body refinement (paper §5.2.1, docs/method.md §3.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ReferenceBodyResult {
    /// The refined tool: the nominal tool with refined marker positions, in the nominal tool frame.
    pub tool: ToolSpec,
    /// Averaging passes made.
    pub iterations: usize,
    /// Largest per-marker change of the last pass, mm.
    pub max_change_mm: f64,
    /// Whether the last change fell below the tolerance (otherwise `max_iterations` stopped it).
    pub converged: bool,
    /// Frames with at least 3 seen markers that took part.
    pub frames_used: usize,
    /// Mean over frames of the per-frame RMS FRE against the nominal body, mm.
    pub nominal_fre_rms_mm: f64,
    /// Mean over frames of the per-frame RMS FRE against the refined body, mm.
    pub fre_rms_mm: f64,
}

impl ReferenceBodyResult {
    /// The result for a refinement of the tool `nominal` (as posted), keeping
    /// its name, description, faulty markers, tip and targets and replacing
    /// the active markers' positions by the refined ones (same order).
    pub fn with_spec(nominal: &ToolSpec, body: &ReferenceBody) -> Self {
        let mut tool = nominal.clone();
        for (marker, p) in tool.markers.iter_mut().zip(&body.positions) {
            marker.position = vec3(p);
        }
        Self::from_parts(tool, body)
    }

    fn from_parts(tool: ToolSpec, body: &ReferenceBody) -> Self {
        Self {
            tool,
            iterations: body.iterations,
            max_change_mm: body.max_change_mm,
            converged: body.converged,
            frames_used: body.frames_used,
            nominal_fre_rms_mm: body.nominal_fre_rms_mm,
            fre_rms_mm: body.fre_rms_mm,
        }
    }
}

impl From<(&Tool, &ReferenceBody)> for ReferenceBodyResult {
    /// From the core nominal tool and its refinement (no description or faulty
    /// markers: use [`ReferenceBodyResult::with_spec`] to keep them).
    fn from((tool, body): (&Tool, &ReferenceBody)) -> Self {
        Self::from_parts(ToolSpec::from_core(&body.apply_to(tool), None), body)
    }
}

fn vec3(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn mat3(m: &Mat3) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[(r, c)]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use trackerr_core::geometry::{Rigid, rot_x, rot_y};
    use trackerr_core::pivot::{calibrate, motion::motion_of};

    #[test]
    fn pivot_result_has_the_api_fields() {
        let tip = Vec3::new(0.0, -130.0, 0.0);
        let poses: Vec<Rigid> = (0..30)
            .map(|j| {
                let r = rot_x(3.0 * (j as f64 * 0.4).sin()) * rot_y(3.0 * (j as f64 * 0.9).cos());
                let wobble = Vec3::new((j as f64).sin(), (j as f64 * 1.3).cos(), 0.0) * 0.1;
                Rigid { rotation: r, translation: Vec3::new(-235.0, -140.0, -2206.0) - r * tip + wobble }
            })
            .collect();
        let cal = calibrate(&poses, &PivotMethod::Algebraic).unwrap();
        let wire = PivotCalibrationResult::new(&PivotMethod::Algebraic, &cal, &motion_of(&poses).unwrap());
        let json = serde_json::to_value(&wire).unwrap();
        for key in [
            "tip",
            "divot",
            "pts_rms_mm",
            "pts_mean_mm",
            "pts_max_mm",
            "component_rms_mm",
            "condition_number",
            "tip_covariance_mm2",
            "frames_used",
            "warnings",
            "method",
            "residuals_mm",
            "inliers",
            "outliers",
            "iterations",
            "motion",
        ] {
            assert!(json.get(key).is_some(), "missing {key}");
        }
        assert_eq!(json["tip_covariance_mm2"].as_array().unwrap().len(), 3);
        assert_eq!(wire.tip_covariance_mm2[0][1], cal.tip_covariance_mm2[(0, 1)]);
        // ±3° swings: poorly conditioned, and the warning is on the wire as text.
        assert!(wire.warnings[0].contains("poorly conditioned"), "{:?}", wire.warnings);
        assert_eq!((wire.residuals_mm.len(), wire.inliers.len(), wire.outliers.len()), (30, 30, 0));
        assert_eq!(json["method"], "algebraic");
        assert!(json.get("ransac").is_none());
        let back: PivotCalibrationResult = serde_json::from_value(json).unwrap();
        assert_eq!(back, wire);
    }
}
