//! RANSAC pivot calibration (docs/method.md §3.3.1), as
//! scikit-surgerycalibration's `pivot_calibration_with_ransac` does it
//! (Fischler & Bolles 1981): fit the algebraic system of paper eq. 7 to three
//! random poses, count the poses whose tip lies within a threshold of that
//! model's divot, keep the model with the most such inliers once they exceed
//! a consensus fraction, and refit all of its inliers.

use super::fit::{PivotFit, residuals};
use super::{PivotError, pivot_calibration, validate};
use crate::geometry::Rigid;
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;

/// RANSAC settings; the defaults are scikit-surgerycalibration's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacOptions {
    /// Models tried (default 10).
    pub iterations: usize,
    /// A pose is an inlier of a model when `|R_i p + T_i − q| <` this, mm (default 4).
    pub threshold_mm: f64,
    /// A model counts only when its inlier fraction exceeds this (default 0.25).
    pub consensus: f64,
    /// Seed of the pose sampler (ChaCha8; default 0): same seed, same result.
    pub seed: u64,
    /// Stop at the first model that reaches consensus (default false).
    pub early_exit: bool,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self { iterations: 10, threshold_mm: 4.0, consensus: 0.25, seed: 0, early_exit: false }
    }
}

/// RANSAC pivot calibration (docs/method.md §3.3.1; paper eq. 7 for
/// each model). Each iteration draws 3 distinct poses (ChaCha8 seeded with
/// `options.seed`), solves eq. 7 for them (skipping degenerate triples), and
/// takes as inliers the poses within `threshold_mm`; the best model is the
/// first with the most inliers among those whose fraction exceeds
/// `consensus`, and the result is the algebraic calibration of its inliers,
/// with every pose's residual against it. Errors: [`PivotError::NoConsensus`]
/// when no model reaches consensus, and what [`pivot_calibration`] refuses.
pub fn pivot_calibration_ransac(poses: &[Rigid], options: &RansacOptions) -> Result<PivotFit, PivotError> {
    validate(poses, true)?;
    let n = poses.len();
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut best: Option<(usize, PivotFit)> = None;
    let mut best_fraction = 0.0f64;
    let mut tried = 0;
    for _ in 0..options.iterations {
        tried += 1;
        let triple: Vec<Rigid> = sample(&mut rng, n, 3).into_iter().map(|i| poses[i]).collect();
        let Ok(model) = pivot_calibration(&triple) else { continue };
        let inliers: Vec<usize> = residuals(poses, &model.tip, &model.divot)
            .iter()
            .enumerate()
            .filter(|(_, r)| **r < options.threshold_mm)
            .map(|(i, _)| i)
            .collect();
        let fraction = inliers.len() as f64 / n as f64;
        best_fraction = best_fraction.max(fraction);
        let better = best.as_ref().is_none_or(|(count, _)| inliers.len() > *count);
        if fraction > options.consensus && better {
            let subset: Vec<Rigid> = inliers.iter().map(|&i| poses[i]).collect();
            if let Ok(refit) = pivot_calibration(&subset) {
                best = Some((inliers.len(), PivotFit::from_algebraic(poses, inliers, &refit, 0)));
            }
        }
        if options.early_exit && best.is_some() {
            break;
        }
    }
    match best {
        Some((_, mut fit)) => {
            fit.iterations = tried;
            Ok(fit)
        }
        None => Err(PivotError::NoConsensus {
            iterations: tried,
            consensus: options.consensus,
            threshold_mm: options.threshold_mm,
            best_fraction,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Vec3, rot_x, rot_y, rot_z};

    fn poses_with_outliers(n: usize, every: usize) -> (Vec<Rigid>, Vec<usize>) {
        let (tip, divot) = (Vec3::new(1.0, -150.0, 3.0), Vec3::new(-200.0, 50.0, -2000.0));
        let mut outliers = Vec::new();
        let poses = (0..n)
            .map(|j| {
                let t = j as f64 * 0.37;
                let r = rot_x(30.0 * t.sin()) * rot_y(25.0 * (1.3 * t).cos()) * rot_z(40.0 * t.sin());
                let mut translation = divot - r * tip;
                if j % every == 3 {
                    translation += Vec3::new(20.0 + j as f64 % 7.0, -15.0, 10.0);
                    outliers.push(j);
                }
                Rigid { rotation: r, translation }
            })
            .collect();
        (poses, outliers)
    }

    #[test]
    fn finds_the_clean_tip_and_flags_the_outliers() {
        let (poses, outliers) = poses_with_outliers(200, 10);
        let fit = pivot_calibration_ransac(&poses, &RansacOptions::default()).unwrap();
        assert!((fit.tip - Vec3::new(1.0, -150.0, 3.0)).norm() < 1e-9, "{}", fit.tip);
        assert_eq!(fit.outliers, outliers);
        assert_eq!(fit.inliers.len() + fit.outliers.len(), 200);
        assert_eq!(fit.residuals_mm.len(), 200);
        assert_eq!(fit.iterations, 10);
        let again = pivot_calibration_ransac(&poses, &RansacOptions::default()).unwrap();
        assert_eq!(fit, again, "same seed, same result");
    }

    #[test]
    fn no_consensus_is_an_error() {
        let (poses, _) = poses_with_outliers(60, 10);
        let options = RansacOptions { consensus: 0.99, ..RansacOptions::default() };
        assert!(matches!(pivot_calibration_ransac(&poses, &options), Err(PivotError::NoConsensus { .. })));
        let early = RansacOptions { early_exit: true, ..RansacOptions::default() };
        let early = pivot_calibration_ransac(&poses, &early).unwrap();
        assert!(early.iterations < 10, "stopped at the first consensus: {}", early.iterations);
    }
}
