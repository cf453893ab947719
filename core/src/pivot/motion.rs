//! The motion check before a pivot calibration (docs/method.md §3.3.2):
//! how much the tool turned, and the rank of the system of paper
//! eq. 7. A tool that was not pivoted about two axes leaves the tip along the
//! remaining one to the noise; the check refuses such a recording with figures
//! the user can act on, before any tip is computed.

use super::{descending, jacobi_svd, stacked_triangle, validate};
use crate::geometry::{Rigid, Vec3};
use crate::registration::nearest_rotation;
use nalgebra::{Rotation3, SymmetricEigen};

/// Smallest accepted RMS rotation (degrees) about the second most-rotated
/// axis ([`Motion::swing_deg`]).
///
/// Why 2°: the condition number of eq. 7 is about `2/δ` for an RMS swing `δ`
/// (rad) about the two least-rotated axes (docs/method.md §3.3), and the tip
/// along the weak axis has a standard deviation of about `cond · σ / sqrt(2N)`.
/// At 2° (cond ≈ 57), 100 poses with 0.2 mm of noise already give 0.8 mm
/// there, more than a navigation system can accept; a hand-held pivot swings
/// ±20° or more (scikit-surgery's recording in `testdata/pivot-sksurgery`:
/// about 10° RMS). Between 2° and about 6° the calibration goes on with the
/// poor-conditioning warning of [`super::WARN_CONDITION`].
pub const MIN_SWING_DEG: f64 = 2.0;

/// Relative size below which a singular value of eq. 7's matrix counts as
/// zero for [`Motion::rank`]: exact single-axis motion gives about 1e-15.
pub const RANK_TOLERANCE: f64 = 1e-9;

/// How the tool moved over a recording (docs/method.md §3.3.2).
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    /// RMS rotation angle (degrees) of the poses about the mean orientation,
    /// along each principal axis of their rotation vectors, descending. For a
    /// pivot the first two are the swings across the shaft; the third is
    /// usually the spin about it, which does not fix the tip along the shaft.
    pub rotation_spread_deg: [f64; 3],
    /// The principal axes (tool frame, unit), in the order of `rotation_spread_deg`.
    pub axes: [Vec3; 3],
    /// Numerical rank of the 3N×6 matrix of eq. 7 (6 when the tip is determined).
    pub rank: usize,
}

impl Motion {
    /// The RMS swing about the second most-rotated axis, degrees: the figure
    /// [`check_motion`] compares with its threshold.
    pub fn swing_deg(&self) -> f64 {
        self.rotation_spread_deg[1]
    }
}

/// Why a recording cannot be pivot-calibrated (docs/method.md §3.3.2).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "the tool turned too little to calibrate: RMS rotation {:.2}° and {:.2}° about its two most-rotated axes \
     ({:.2}° about the third), rank {rank} of 6; at least {min_swing_deg}° about two axes is needed. Record again, \
     pivoting the tool about its tip through ±20° or more in two directions across the shaft",
    rotation_spread_deg[0], rotation_spread_deg[1], rotation_spread_deg[2]
)]
pub struct InsufficientMotion {
    /// [`Motion::rotation_spread_deg`] of the recording.
    pub rotation_spread_deg: [f64; 3],
    /// [`Motion::rank`] of the recording.
    pub rank: usize,
    /// The threshold it missed, degrees.
    pub min_swing_deg: f64,
}

/// Measures the motion of a recording (docs/method.md §3.3.2):
/// the rotation vectors `ω_i = log(R̄ᵀ R_i)` about the chordal mean
/// orientation `R̄` (the rotation nearest `Σ R_i`), the square roots of the
/// eigenvalues of `mean ω_i ω_iᵀ`, and the rank of eq. 7's matrix from the
/// singular values of its QR triangle. Refuses what a calibration refuses as
/// input (fewer than 3 poses, non-finite or non-rotation poses).
pub fn motion_of(poses: &[Rigid]) -> Result<Motion, super::PivotError> {
    validate(poses, true)?;
    let sum = poses.iter().map(|p| p.rotation).sum();
    let mean = nearest_rotation(&sum).unwrap_or_else(|_| poses[0].rotation);
    let mut scatter = nalgebra::Matrix3::zeros();
    for pose in poses {
        let w = Rotation3::from_matrix_unchecked(mean.transpose() * pose.rotation).scaled_axis();
        scatter += w * w.transpose();
    }
    scatter /= poses.len() as f64;
    let eigen = SymmetricEigen::new(scatter);
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
    let rotation_spread_deg = order.map(|k| eigen.eigenvalues[k].max(0.0).sqrt().to_degrees());
    let axes = order.map(|k| eigen.eigenvectors.column(k).into_owned());
    let (s, _) = jacobi_svd(stacked_triangle(poses).0);
    let sorted = descending(s.as_slice()).map(|k| s[k]);
    let rank = sorted.iter().filter(|&&v| v > RANK_TOLERANCE * sorted[0]).count();
    Ok(Motion { rotation_spread_deg, axes, rank })
}

/// Refuses a recording whose [`Motion::swing_deg`] is below `min_swing_deg`
/// (normally [`MIN_SWING_DEG`]) or whose system is rank deficient.
pub fn check_motion(motion: &Motion, min_swing_deg: f64) -> Result<(), InsufficientMotion> {
    let enough = motion.swing_deg() >= min_swing_deg; // false for NaN
    if motion.rank < 6 || !enough {
        return Err(InsufficientMotion {
            rotation_spread_deg: motion.rotation_spread_deg,
            rank: motion.rank,
            min_swing_deg,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{rot_x, rot_y, rot_z};
    use proptest::prelude::*;

    fn poses(amplitudes: [f64; 3], base: nalgebra::Matrix3<f64>) -> Vec<Rigid> {
        (0..200)
            .map(|j| {
                let t = j as f64 * 0.173;
                let r = base
                    * rot_x(amplitudes[0] * t.sin())
                    * rot_y(amplitudes[1] * (1.618 * t).sin())
                    * rot_z(amplitudes[2] * (2.414 * t).cos());
                Rigid { rotation: r, translation: Vec3::new(10.0, 20.0, -1500.0) - r * Vec3::new(0.0, 0.0, 120.0) }
            })
            .collect()
    }

    proptest! {
        /// The spreads are those of the sinusoids (RMS = amplitude/√2, up to
        /// the coupling of finite rotations), whatever the base orientation.
        #[test]
        fn spreads_follow_the_swings(a in 5.0..30.0f64, b in 5.0..30.0f64, yaw in -180.0..180.0f64, pitch in -80.0..80.0f64) {
            let base = rot_z(yaw) * rot_y(pitch);
            let m = motion_of(&poses([a, b, 0.0], base)).unwrap();
            let (hi, lo) = (a.max(b) / 2f64.sqrt(), a.min(b) / 2f64.sqrt());
            prop_assert!((m.rotation_spread_deg[0] - hi).abs() < 0.12 * hi, "{:?} vs {hi}", m.rotation_spread_deg);
            prop_assert!((m.rotation_spread_deg[1] - lo).abs() < 0.12 * lo + 0.5, "{:?} vs {lo}", m.rotation_spread_deg);
            prop_assert_eq!(m.rank, 6);
            prop_assert!(check_motion(&m, MIN_SWING_DEG).is_ok());
        }
    }

    #[test]
    fn one_axis_and_still_tools_are_refused() {
        let one_axis = motion_of(&poses([25.0, 0.0, 0.0], rot_x(10.0))).unwrap();
        assert!(one_axis.rank < 6, "{one_axis:?}");
        let err = check_motion(&one_axis, MIN_SWING_DEG).unwrap_err();
        assert!(err.to_string().contains("turned too little"), "{err}");
        let still = motion_of(&poses([0.5, 0.5, 0.5], rot_y(30.0))).unwrap();
        assert_eq!(still.rank, 6, "tiny but full-rank motion");
        assert!(still.swing_deg() < MIN_SWING_DEG);
        assert!(check_motion(&still, MIN_SWING_DEG).is_err());
    }
}
