//! The calibration error a tracker's model predicts for a pivot calibration
//! (docs/method.md §3.9), as the `pivot_calibration` job and `trackerr pivot
//! --model` report it: the first-order prediction for the fit's own poses,
//! the seeded Monte-Carlo on request, and the comparison with what the
//! residuals suggest.

use trackerr_api::pivot::{MonteCarloCalibrationError, PredictedCalibrationError};
use trackerr_core::calibration_error::{monte_carlo_calibration_error, predict_calibration_error};
use trackerr_core::geometry::{Mat3, Rigid, Vec3};
use trackerr_core::model::ErrorModel;
use trackerr_core::pivot::{PivotFit, PivotMethod};
use trackerr_core::tool::Tool;

/// Where the model came from.
#[derive(Debug, Clone, Copy)]
pub enum ModelSource<'a> {
    /// A tracker's active model.
    Tracker {
        /// The tracker.
        tracker: &'a str,
        /// Its active model's id.
        model_id: i64,
    },
    /// A model file (`trackerr pivot --model`).
    File(&'a str),
}

impl ModelSource<'_> {
    fn label(&self) -> String {
        match self {
            Self::Tracker { tracker, model_id } => format!("model {model_id} of tracker {tracker:?}"),
            Self::File(path) => format!("model {path}"),
        }
    }
}

/// A calibration and the poses it was made from.
pub struct FitPoses<'a> {
    /// Every pose of the recording.
    pub poses: &'a [Rigid],
    /// For a marker session, the tool markers seen in each pose (tool order).
    pub visible: Option<&'a [Vec<bool>]>,
    /// The method.
    pub method: &'a PivotMethod,
    /// Its fit (the inliers are the poses predicted for).
    pub fit: &'a PivotFit,
}

/// The calibration error that `model` predicts for the fit's inlier poses
/// (docs/method.md §3.9), with a Monte-Carlo of `(samples, seed)` when
/// asked; the reason in words when there is none (the sphere fit is another
/// estimator than eq. 7's; a tool without normals under a systematic model).
pub fn predicted(
    source: ModelSource<'_>,
    model: &ErrorModel,
    tool: &Tool,
    used: &FitPoses<'_>,
    monte_carlo: Option<(usize, u64)>,
) -> Result<PredictedCalibrationError, String> {
    if matches!(used.method, PivotMethod::Sphere) {
        return Err("the prediction propagates through the least squares of eq. 7; the sphere fit is another \
                    estimator: calibrate with method algebraic, ransac or iterative for it"
            .into());
    }
    let inliers = &used.fit.inliers;
    let poses: Vec<Rigid> = inliers.iter().map(|&i| used.poses[i]).collect();
    let visible: Option<Vec<Vec<bool>>> = used.visible.map(|v| inliers.iter().map(|&i| v[i].clone()).collect());
    let first = predict_calibration_error(tool, &poses, visible.as_deref(), model).map_err(|e| e.to_string())?;
    let monte_carlo = monte_carlo
        .map(|(samples, seed)| {
            monte_carlo_calibration_error(tool, &poses, visible.as_deref(), model, samples, seed)
                .map(|mc| MonteCarloCalibrationError {
                    samples: mc.samples,
                    seed: mc.seed,
                    bias_mm: xyz(&mc.bias_mm),
                    covariance_mm2: rows(&mc.covariance_mm2),
                    rms_mm: mc.rms_mm,
                })
                .map_err(|e| e.to_string())
        })
        .transpose()?;
    let residual_rms_mm = used.fit.tip_covariance_mm2.trace().max(0.0).sqrt();
    let label = source.label();
    let (tracker, model_id) = match source {
        ModelSource::Tracker { tracker, model_id } => (Some(tracker.to_string()), Some(model_id)),
        ModelSource::File(_) => (None, None),
    };
    let figures = Figures {
        pts_rms: used.fit.pts_rms_mm,
        residual_rms: residual_rms_mm,
        predicted_rms: first.rms_mm,
        bias: first.bias_mm.norm(),
    };
    Ok(PredictedCalibrationError {
        model: label.clone(),
        tracker,
        model_id,
        bias_mm: xyz(&first.bias_mm),
        covariance_mm2: rows(&first.covariance_mm2),
        rms_mm: first.rms_mm,
        residual_rms_mm,
        understatement: first.rms_mm / residual_rms_mm,
        summary: figures.comparison(&label, monte_carlo.as_ref()),
        monte_carlo,
    })
}

/// The figures the comparison is made of, mm.
struct Figures {
    pts_rms: f64,
    residual_rms: f64,
    predicted_rms: f64,
    bias: f64,
}

impl Figures {
    /// The prediction against the residuals, in words (docs/method.md §3.9).
    fn comparison(&self, label: &str, monte_carlo: Option<&MonteCarloCalibrationError>) -> String {
        let Self { pts_rms, residual_rms, predicted_rms, bias } = self;
        let head = format!(
            "The residuals (PTS RMS {pts_rms:.3} mm) suggest a tip error of {residual_rms:.3} mm RMS; {label} predicts \
             {predicted_rms:.3} mm RMS for these poses ({bias:.3} mm of it a systematic bias that no residual shows)"
        );
        let ratio = predicted_rms / residual_rms;
        let verdict = if !ratio.is_finite() {
            format!("{head}.")
        } else if ratio >= 1.0 {
            format!("{head}: the residuals understate the calibration error {ratio:.1}-fold.")
        } else {
            format!("{head}: the residuals overstate it {:.1}-fold.", 1.0 / ratio)
        };
        match monte_carlo {
            Some(mc) => format!(
                "{verdict} The Monte-Carlo of {} samples gives {:.3} mm RMS (it includes the second-order terms that \
                 the first order omits).",
                mc.samples, mc.rms_mm
            ),
            None => verdict,
        }
    }
}

fn xyz(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn rows(m: &Mat3) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[(r, c)]))
}
