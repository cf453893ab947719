//! Pivot calibration with iterative outlier rejection (docs/method.md §3.3.1),
//! after PLUS (`vtkPlusPivotCalibrationAlgo` through
//! `PlusMath::LSQRMinimize`): solve paper eq. 7, compute every scalar residual
//! of `A x − b`, drop what lies `k·σ` or more from their mean (σ their
//! population standard deviation), and solve again until nothing is dropped.
//!
//! One departure, which the method's definition here fixes: PLUS drops single
//! rows (coordinates) of a pose and keeps its other rows; here a pose with any
//! such row is dropped whole, so that a pose is either used or not.

use super::fit::PivotFit;
use super::{MIN_POSES, PivotError, PivotWarning, pivot_calibration, validate};
use crate::geometry::Rigid;

/// Residual spread (mm) below which nothing is rejected: rounding of exact
/// data, a million times below any tracker's noise (paper Fig. 6: ~0.1 mm),
/// would otherwise be peeled away pose by pose.
pub const SIGMA_FLOOR_MM: f64 = 1e-9;

/// Settings of the iterative rejection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterativeOptions {
    /// Rows `k·σ` or more from the mean residual are outliers (default 3, PLUS's).
    pub k_sigma: f64,
    /// At most this many solves (default 100); reaching it with poses still
    /// beyond `k·σ` gives [`PivotWarning::IterationCap`].
    pub max_iterations: usize,
}

impl Default for IterativeOptions {
    fn default() -> Self {
        Self { k_sigma: 3.0, max_iterations: 100 }
    }
}

/// Pivot calibration with PLUS's iterative `k·σ` rejection (docs/method.md
/// §3.3.1; paper eq. 7 for each solve). Stops when a pass drops no
/// pose, when the residuals' standard deviation is below [`SIGMA_FLOOR_MM`]
/// (exact data: the rest is rounding), or after `max_iterations` solves (with a warning).
/// Errors: [`PivotError::TooFewInliers`] when rejection would leave fewer than
/// [`MIN_POSES`] poses, and what [`pivot_calibration`] refuses.
pub fn pivot_calibration_iterative(poses: &[Rigid], options: &IterativeOptions) -> Result<PivotFit, PivotError> {
    validate(poses, true)?;
    let mut inliers: Vec<usize> = (0..poses.len()).collect();
    let mut iterations = 0;
    loop {
        let subset: Vec<Rigid> = inliers.iter().map(|&i| poses[i]).collect();
        let calibration = pivot_calibration(&subset)?;
        iterations += 1;
        let keep = within_k_sigma(&subset, &calibration.tip, &calibration.divot, options.k_sigma);
        let dropped = keep.iter().any(|k| !k);
        if !dropped || iterations >= options.max_iterations.max(1) {
            let mut fit = PivotFit::from_algebraic(poses, inliers, &calibration, iterations);
            if dropped {
                fit.warnings.push(PivotWarning::IterationCap(iterations));
            }
            return Ok(fit);
        }
        inliers = inliers.into_iter().zip(keep).filter(|(_, k)| *k).map(|(i, _)| i).collect();
        if inliers.len() < MIN_POSES {
            return Err(PivotError::TooFewInliers(inliers.len()));
        }
    }
}

/// For each pose, whether all three scalar residuals `R_i p + T_i − q` lie
/// within `k·σ` of the mean residual (PLUS's row test, `|d − mean| < k·σ`),
/// σ the population standard deviation over the 3N rows. All `true` when
/// σ is below [`SIGMA_FLOOR_MM`].
fn within_k_sigma(poses: &[Rigid], tip: &crate::geometry::Vec3, divot: &crate::geometry::Vec3, k: f64) -> Vec<bool> {
    let rows: Vec<[f64; 3]> = poses
        .iter()
        .map(|pose| {
            let d = pose.apply(tip) - divot;
            [d.x, d.y, d.z]
        })
        .collect();
    let m = (3 * rows.len()) as f64;
    let mean = rows.iter().flatten().sum::<f64>() / m;
    let sigma = (rows.iter().flatten().map(|d| (d - mean).powi(2)).sum::<f64>() / m).sqrt();
    if sigma < SIGMA_FLOOR_MM {
        return vec![true; rows.len()];
    }
    rows.iter().map(|r| r.iter().all(|d| (d - mean).abs() < k * sigma)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Vec3, rot_x, rot_y, rot_z};
    use crate::pivot::fit::residuals;

    #[test]
    fn drops_gross_outliers_and_stops() {
        let (tip, divot) = (Vec3::new(-2.0, 120.0, 5.0), Vec3::new(100.0, -30.0, -1800.0));
        let mut expected = Vec::new();
        let poses: Vec<Rigid> = (0..300)
            .map(|j| {
                let t = j as f64 * 0.21;
                let r = rot_x(35.0 * t.sin()) * rot_y(30.0 * (0.7 * t).cos()) * rot_z(60.0 * (0.3 * t).sin());
                // ±0.05 mm deterministic wobble so that σ > 0, and 5 % gross outliers.
                let wobble = Vec3::new((3.1 * t).sin(), (5.3 * t).cos(), (7.7 * t).sin()) * 0.05;
                let gross = if j % 20 == 7 {
                    expected.push(j);
                    Vec3::new(0.0, 25.0 + (j % 13) as f64, -12.0)
                } else {
                    Vec3::zeros()
                };
                Rigid { rotation: r, translation: divot - r * tip + wobble + gross }
            })
            .collect();
        let fit = pivot_calibration_iterative(&poses, &IterativeOptions::default()).unwrap();
        assert!((fit.tip - tip).norm() < 0.05, "{}", fit.tip);
        assert!(expected.iter().all(|i| fit.outliers.contains(i)), "{:?}", fit.outliers);
        assert!(fit.iterations >= 2 && fit.iterations < 100);
        assert_eq!(residuals(&poses, &fit.tip, &fit.divot), fit.residuals_mm);
        let capped =
            pivot_calibration_iterative(&poses, &IterativeOptions { max_iterations: 1, ..Default::default() }).unwrap();
        assert!(capped.outliers.is_empty());
        assert!(matches!(capped.warnings.last(), Some(PivotWarning::IterationCap(1))), "{:?}", capped.warnings);
    }

    #[test]
    fn exact_data_stops_at_once() {
        let poses: Vec<Rigid> = (0..10)
            .map(|j| {
                let r = rot_x(10.0 * j as f64) * rot_y(7.0 * (j as f64).sin());
                Rigid { rotation: r, translation: -(r * Vec3::new(0.0, 0.0, 100.0)) }
            })
            .collect();
        let fit = pivot_calibration_iterative(&poses, &IterativeOptions::default()).unwrap();
        assert_eq!((fit.iterations, fit.outliers.len()), (1, 0));
    }
}
