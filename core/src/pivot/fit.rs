//! One result for every pivot calibration method (docs/method.md §3.3.1):
//! the tip and divot, the per-pose residuals of *every* pose in
//! pose order against them, which poses the final fit used (inliers) and which
//! it left out (outliers), and the conditioning of the final solve.

use super::{
    PivotCalibration, PivotError, PivotWarning, iterative, iterative::IterativeOptions, pivot_calibration, ransac,
    ransac::RansacOptions, sphere,
};
use crate::geometry::{Mat3, Rigid, Vec3};

/// How to calibrate (docs/method.md §3.3.1).
#[derive(Debug, Clone, PartialEq)]
pub enum PivotMethod {
    /// The algebraic two-step least squares of paper eq. 7 over all poses
    /// ([`pivot_calibration`]).
    Algebraic,
    /// A least-squares sphere through the tool origins, then the tip in the
    /// tool frame ([`sphere::pivot_calibration_sphere`]).
    Sphere,
    /// RANSAC over 3-pose algebraic fits ([`ransac::pivot_calibration_ransac`]).
    Ransac(RansacOptions),
    /// Iterative `k·σ` rejection of poses ([`iterative::pivot_calibration_iterative`]).
    Iterative(IterativeOptions),
}

impl PivotMethod {
    /// The method's name on the wire: `algebraic`, `sphere`, `ransac`, `iterative`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Algebraic => "algebraic",
            Self::Sphere => "sphere",
            Self::Ransac(_) => "ransac",
            Self::Iterative(_) => "iterative",
        }
    }
}

/// The result of [`calibrate`] (docs/method.md §3.3.1).
#[derive(Debug, Clone, PartialEq)]
pub struct PivotFit {
    /// `p`, the tip in the tool frame, mm.
    pub tip: Vec3,
    /// `q`, the divot in tracker coordinates, mm.
    pub divot: Vec3,
    /// `|R_i p + T_i − q|` of every pose, in pose order (outliers included), mm.
    pub residuals_mm: Vec<f64>,
    /// Poses the final fit used, ascending.
    pub inliers: Vec<usize>,
    /// Poses it left out, ascending (empty for `algebraic` and `sphere`).
    pub outliers: Vec<usize>,
    /// RMS of the residuals over the inliers (the PTS RMS, paper eq. 9), mm.
    pub pts_rms_mm: f64,
    /// Mean residual over the inliers, mm.
    pub pts_mean_mm: f64,
    /// Largest residual over the inliers, mm.
    pub pts_max_mm: f64,
    /// RMS over the inliers' 3N scalar residual components (scikit-surgery's "residual"), mm.
    pub component_rms_mm: f64,
    /// Condition number of the final solve (the 3N×6 system of eq. 7, or for
    /// `sphere` the N×4 Jacobian of the sphere fit).
    pub condition_number: f64,
    /// Tip covariance, mm² (tool frame): `σ̂²(AᵀA)⁻¹` of the final algebraic
    /// solve, or for `sphere` the first-order propagation of the sphere fit.
    pub tip_covariance_mm2: Mat3,
    /// Iterations made (RANSAC models tried, rejection passes; 1 for the others).
    pub iterations: usize,
    /// Warnings (conditioning, suspected outliers, iteration cap).
    pub warnings: Vec<PivotWarning>,
}

/// A pose whose `|PTS_i|` exceeds this many times the median `|PTS|` is a
/// suspected outlier of an all-pose fit ([`PivotWarning::SuspectedOutliers`]).
///
/// Why 8: tracker noise is far from isotropic (the paper's σ is 0.11 mm along
/// the camera's depth against 0.02–0.03 mm across it, Fig. 6), so the worst
/// case for clean data is one-dimensional, `|PTS_i| = σ|z|` with median
/// 0.674 σ: the threshold is then `|z| > 5.40`, a chance of 7·10⁻⁸ per pose,
/// under 1 in 2000 for a 6000-pose recording (7 would be 2.6·10⁻⁶ per pose,
/// 1.6 % of such recordings; isotropic noise, median 1.538 σ, is far rarer
/// still). The median, not the RMS, sets the scale, because outliers inflate
/// the RMS; gross outliers (centimetres against tenths of a millimetre) lie
/// far beyond either.
pub const SUSPECT_FACTOR: f64 = 8.0;

/// Calibrates `poses` (tool to tracker) with `method` (docs/method.md §3.3).
/// Every method's errors are [`PivotError`]s; none returns a tip from a
/// degenerate system.
pub fn calibrate(poses: &[Rigid], method: &PivotMethod) -> Result<PivotFit, PivotError> {
    match method {
        PivotMethod::Algebraic => {
            let calibration = pivot_calibration(poses)?;
            let mut fit = PivotFit::from_algebraic(poses, (0..poses.len()).collect(), &calibration, 1);
            fit.warnings.extend(suspected_outliers(&fit.residuals_mm));
            Ok(fit)
        }
        PivotMethod::Sphere => sphere::pivot_calibration_sphere(poses),
        PivotMethod::Ransac(options) => ransac::pivot_calibration_ransac(poses, options),
        PivotMethod::Iterative(options) => iterative::pivot_calibration_iterative(poses, options),
    }
}

impl PivotFit {
    /// The fit of an algebraic calibration `calibration` of the poses
    /// `inliers` of `poses`: residuals of every pose against its tip and
    /// divot, statistics over the inliers.
    pub(crate) fn from_algebraic(
        poses: &[Rigid],
        inliers: Vec<usize>,
        calibration: &PivotCalibration,
        iterations: usize,
    ) -> Self {
        let residuals_mm = residuals(poses, &calibration.tip, &calibration.divot);
        let outliers = complement(poses.len(), &inliers);
        Self {
            tip: calibration.tip,
            divot: calibration.divot,
            inliers,
            outliers,
            pts_rms_mm: calibration.pts_rms_mm,
            pts_mean_mm: calibration.pts_mean_mm,
            pts_max_mm: calibration.pts_max_mm,
            component_rms_mm: calibration.component_rms_mm,
            condition_number: calibration.condition_number,
            tip_covariance_mm2: calibration.tip_covariance_mm2,
            iterations,
            warnings: calibration.warnings.clone(),
            residuals_mm,
        }
    }
}

/// `|R_i p + T_i − q|` for every pose, mm.
pub(crate) fn residuals(poses: &[Rigid], tip: &Vec3, divot: &Vec3) -> Vec<f64> {
    poses.iter().map(|pose| (pose.apply(tip) - divot).norm()).collect()
}

/// Indices `0..n` not in the ascending list `inliers`.
pub(crate) fn complement(n: usize, inliers: &[usize]) -> Vec<usize> {
    let mut keep = vec![false; n];
    inliers.iter().for_each(|&i| keep[i] = true);
    (0..n).filter(|&i| !keep[i]).collect()
}

/// The poses whose residual exceeds [`SUSPECT_FACTOR`] × the median residual,
/// as a warning (none when there are none).
pub fn suspected_outliers(residuals_mm: &[f64]) -> Option<PivotWarning> {
    let mut sorted = residuals_mm.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    let median = if n % 2 == 1 { sorted[n / 2] } else { 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]) };
    let threshold_mm = SUSPECT_FACTOR * median;
    let suspects: Vec<usize> = (0..n).filter(|&i| residuals_mm[i] > threshold_mm).collect();
    (median > 0.0 && !suspects.is_empty()).then(|| PivotWarning::SuspectedOutliers {
        count: suspects.len(),
        threshold_mm,
        factor: SUSPECT_FACTOR,
        examples: suspects.into_iter().take(10).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vec3;

    #[test]
    fn complement_and_suspects() {
        assert_eq!(complement(5, &[0, 2, 3]), vec![1, 4]);
        let mut r = vec![1.0; 20];
        assert!(suspected_outliers(&r).is_none());
        r[7] = 7.9;
        assert!(suspected_outliers(&r).is_none());
        r[7] = 8.1;
        r[12] = 40.0;
        match suspected_outliers(&r) {
            Some(PivotWarning::SuspectedOutliers { count, examples, .. }) => {
                assert_eq!((count, examples), (2, vec![7, 12]));
            }
            other => panic!("{other:?}"),
        }
        assert!(suspected_outliers(&[0.0; 4]).is_none(), "noise-free data has no suspects");
    }

    /// Clean noise raises no warning, whether it is one-dimensional (the worst
    /// case of anisotropic tracker noise) or isotropic: 6000 poses each,
    /// seeded, where the expected number of false suspects is 4·10⁻⁴.
    #[test]
    fn clean_noise_is_not_suspected() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut z = || -> f64 { StandardNormal.sample(&mut rng) };
        let one_d: Vec<f64> = (0..6000).map(|_| (0.11 * z()).abs()).collect();
        assert!(suspected_outliers(&one_d).is_none(), "{:?}", suspected_outliers(&one_d));
        let iso: Vec<f64> = (0..6000).map(|_| Vec3::new(z(), z(), z()).norm() * 0.05).collect();
        assert!(suspected_outliers(&iso).is_none());
    }
}
