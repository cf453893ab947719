//! Spin calibration (docs/method.md §3.3.3): the shaft axis of a pointer-like
//! tool from a recording of the tool spun about its own shaft with its tip
//! held in a divot, and with a pivot-calibrated tip (docs/method.md §3.3) the
//! full tool-tip frame.
//!
//! Every pose `i` maps the shaft axis `a` (unit, tool frame) to `R_i a`, which
//! a pure spin keeps constant, `≈ d` (unit, tracker frame). The axis is the
//! least-squares solution of `min Σ_i |R_i a − d|²` over unit `a` and `d`: for
//! a given `a` the best `d` is `R̄ a / |R̄ a|` (`R̄` the mean rotation matrix) and
//! the sum is `2N − 2N |R̄ a|`, so `a` is the eigenvector of `R̄ᵀR̄` with the
//! largest eigenvalue.

use crate::geometry::{Mat3, Rigid, Vec3, is_rotation};
use nalgebra::{Matrix2, Matrix2x3, Matrix3x2};

/// Fewest poses accepted: the 2N tangent residuals must outnumber the four
/// parameters (two for `a`, two for `d`) for the noise to be estimated
/// (docs/method.md §3.3.3).
pub const MIN_POSES: usize = 3;

/// How far a pose's rotation may be from orthonormal before
/// [`spin_calibration`] refuses it: the pivot calibration's bound (docs/method.md §3.3.3).
pub use crate::pivot::ROTATION_TOLERANCE;

/// Smallest spin range, degrees, accepted (docs/method.md §3.3.3): the smallest
/// arc of the spin circle that holds every pose's spin angle.
///
/// Why 30°: the axis is determined by how far the poses turn about it. For
/// spin angles spread evenly over a range `w`, the information on the axis
/// is `N (1 − ρ²)` per unit noise variance, with `ρ = sin(w/2)/(w/2)`: 30° gives
/// `1 − ρ² ≈ 0.023`, so the axis's standard deviation is about 6.6 times the
/// per-pose angular noise over `sqrt N` (0.2° for 0.3° of noise and 100
/// poses), and it grows as `1/w` below. A hand-held spin covers 90° or more
/// with ease; less than 30° is a recording of a tool held still or pivoted.
pub const MIN_SPIN_RANGE_DEG: f64 = 30.0;

/// Largest wobble, degrees, accepted (docs/method.md §3.3.3): the RMS angle
/// between the shaft's tracker-frame image `R_i a` and its mean direction `d`.
///
/// Why 10°: with the tip in a divot a spin by hand tilts the shaft by a few
/// degrees at most; a pivot recording swings it by ±20–60° (the paper's and
/// scikit-surgery's recordings; docs/method.md §3.3), an RMS wobble of 15° or
/// more about whatever axis is the most constant. Above 10° the recording is
/// a pivot, not a spin, and the shaft direction it gives is meaningless.
pub const MAX_WOBBLE_DEG: f64 = 10.0;

/// Largest ratio of the wobble to the spin RMS accepted (docs/method.md
/// §3.3.3).
///
/// Why ½: the recording must be mostly a rotation about one axis. When the
/// tool turns about other axes nearly as much as about the fitted one (an
/// RMS wobble more than half the RMS spin, i.e. more than a quarter of the
/// rotation's variance off the axis) the "axis" is only the least-moved
/// direction of a general tumble or pivot, not a shaft. For the smallest
/// accepted spin (30° evenly spread, RMS 8.7°) this allows 4.3° of wobble;
/// [`MAX_WOBBLE_DEG`] caps it for large spins.
pub const MAX_WOBBLE_TO_SPIN: f64 = 0.5;

/// Smallest angle, degrees, between tool x and the shaft for tool x to give
/// the tip frame's x axis; closer to the shaft, tool y is used
/// (docs/method.md §3.3.3). 30° keeps the projection at least half a unit
/// long, so the frame's x is never more than twice as sensitive to the axis
/// as the axis itself; tool y is then at least 60° from the shaft.
pub const TIP_FRAME_MIN_ANGLE_DEG: f64 = 30.0;

/// Why a spin calibration cannot be computed (docs/method.md §3.3.3). Never a
/// NaN result.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpinError {
    /// Fewer than [`MIN_POSES`] poses.
    #[error("spin calibration needs at least {MIN_POSES} poses, got {0}")]
    TooFewPoses(usize),
    /// A pose has a NaN or infinite entry.
    #[error("pose {0} has a non-finite entry")]
    NonFinite(usize),
    /// A pose's rotation block is not a proper rotation.
    #[error("pose {0}: the rotation block is not a proper rotation (orthonormal, det +1, within {ROTATION_TOLERANCE})")]
    NotARotation(usize),
    /// The tip has a NaN or infinite coordinate.
    #[error("the tip has a non-finite coordinate")]
    NonFiniteTip,
    /// The spin range is below [`MIN_SPIN_RANGE_DEG`].
    #[error(
        "too little spin: the tool turned through {range_deg:.1}° (RMS {rms_deg:.1}°) about its shaft, less than \
         {MIN_SPIN_RANGE_DEG}°; keep the tip in the divot and turn the tool about its shaft through at least \
         {MIN_SPIN_RANGE_DEG}° (90° or more gives a better axis)"
    )]
    TooLittleSpin {
        /// Smallest arc holding every pose's spin angle, degrees.
        range_deg: f64,
        /// RMS spin angle about the circular mean, degrees.
        rms_deg: f64,
    },
    /// The wobble exceeds [`MAX_WOBBLE_DEG`] or [`MAX_WOBBLE_TO_SPIN`] times the spin RMS.
    #[error(
        "this looks like a pivot recording, not a spin: the shaft wobbled by {wobble_deg:.1}° RMS while the tool \
         turned {spin_rms_deg:.1}° RMS ({spin_range_deg:.1}° range) about it, above the limit of {limit_deg:.1}° \
         (at most {MAX_WOBBLE_DEG}° and {MAX_WOBBLE_TO_SPIN} of the spin RMS); keep the tip in the divot and turn the \
         tool about its shaft only, keeping the shaft still"
    )]
    NotASpin {
        /// RMS angle between `R_i a` and `d`, degrees.
        wobble_deg: f64,
        /// RMS spin angle about the circular mean, degrees.
        spin_rms_deg: f64,
        /// Smallest arc holding every pose's spin angle, degrees.
        spin_range_deg: f64,
        /// The limit the wobble exceeded, `min(MAX_WOBBLE_DEG, MAX_WOBBLE_TO_SPIN · spin_rms_deg)`, degrees.
        limit_deg: f64,
    },
}

/// Result of a spin calibration (docs/method.md §3.3.3; the
/// `spin_calibration` job result of docs/api.md).
#[derive(Debug, Clone, PartialEq)]
pub struct SpinCalibration {
    /// `a`, the unit shaft axis in the tool frame. With a tip it points from
    /// the tip towards the tool origin (`a · tip < 0`); without, its
    /// largest-magnitude component is positive (docs/method.md §3.3.3).
    pub axis: Vec3,
    /// `d = R̄ a / |R̄ a|`, the unit shaft direction in tracker coordinates.
    pub axis_tracker: Vec3,
    /// Covariance of `a`, tool frame, rad² (rank 2: nothing along `a`):
    /// `σ̂² U (JᵀJ)⁻¹_aa Uᵀ` of the linearised tangent residuals.
    pub axis_covariance_rad2: Mat3,
    /// `sqrt(trace)` of [`SpinCalibration::axis_covariance_rad2`], degrees: the
    /// RMS angle between the estimated and the true axis.
    pub uncertainty_deg: f64,
    /// `σ̂`, the per-pose angular noise estimated from the residuals, degrees
    /// (per tangent component).
    pub noise_deg: f64,
    /// Each pose's spin angle about the axis relative to the circular mean,
    /// in `(−180°, 180°]`, degrees.
    pub spin_angles_deg: Vec<f64>,
    /// RMS of [`SpinCalibration::spin_angles_deg`], degrees.
    pub spin_rms_deg: f64,
    /// Smallest arc of the spin circle holding every pose's spin angle, degrees (< 360).
    pub spin_range_deg: f64,
    /// RMS angle between `R_i a` and `d`, degrees.
    pub wobble_deg: f64,
    /// Number of poses, `N`.
    pub frames_used: usize,
    /// The tip given, tool frame, mm.
    pub tip: Option<Vec3>,
    /// With a tip, the tool-tip frame: the transform from tip-frame to tool
    /// coordinates, origin at the tip, z along [`SpinCalibration::axis`]
    /// (towards the tool origin), x from [`tip_frame_x`], y = z × x.
    pub tip_frame: Option<Rigid>,
}

/// Spin calibration (docs/method.md §3.3.3) of tool poses `x = R_i p + T_i`
/// (tool to tracker), with the tip (tool frame, mm) of a pivot calibration
/// when known.
///
/// The axis `a` is the eigenvector of `R̄ᵀR̄` with the largest eigenvalue,
/// `d = normalise(R̄ a)`; with a tip `a` is oriented from the tip towards the
/// tool origin, otherwise its largest-magnitude component is made positive.
/// Refuses fewer than [`MIN_POSES`] poses, non-finite or non-rotation input,
/// a spin range below [`MIN_SPIN_RANGE_DEG`] and a wobble above
/// [`MAX_WOBBLE_DEG`] or [`MAX_WOBBLE_TO_SPIN`] times the spin RMS. The
/// translations are not used.
pub fn spin_calibration(poses: &[Rigid], tip: Option<Vec3>) -> Result<SpinCalibration, SpinError> {
    validate(poses, tip.as_ref())?;
    let n = poses.len() as f64;
    let r_mean: Mat3 = poses.iter().map(|p| p.rotation).sum::<Mat3>() / n;
    let eigen = (r_mean.transpose() * r_mean).symmetric_eigen();
    let k = eigen.eigenvalues.imax();
    let axis = orient(eigen.eigenvectors.column(k).normalize(), tip.as_ref());
    let image = r_mean * axis;
    // |R̄ a| vanishes only when the rotations cancel out (a tumble, refused
    // below for its wobble); any pose's image then serves.
    let axis_tracker = if image.norm() > 1e-12 { image.normalize() } else { poses[0].rotation * axis };

    let wobble_deg = rms(poses.iter().map(|p| angle(&(p.rotation * axis), &axis_tracker))).to_degrees();
    let spin = spin_angles(poses, &axis, &axis_tracker);
    let spin_rms_deg = rms(spin.iter().copied()).to_degrees();
    let spin_range_deg = arc_range(&spin).to_degrees();
    let not_a_spin = |limit_deg| SpinError::NotASpin { wobble_deg, spin_rms_deg, spin_range_deg, limit_deg };
    if wobble_deg.is_nan() || wobble_deg > MAX_WOBBLE_DEG {
        return Err(not_a_spin(MAX_WOBBLE_DEG));
    }
    if spin_range_deg.is_nan() || spin_range_deg < MIN_SPIN_RANGE_DEG {
        return Err(SpinError::TooLittleSpin { range_deg: spin_range_deg, rms_deg: spin_rms_deg });
    }
    if wobble_deg > MAX_WOBBLE_TO_SPIN * spin_rms_deg {
        return Err(not_a_spin(MAX_WOBBLE_TO_SPIN * spin_rms_deg));
    }

    let (sigma2, cov_alpha) = tangent_covariance(poses, &axis, &axis_tracker)
        .ok_or(SpinError::TooLittleSpin { range_deg: spin_range_deg, rms_deg: spin_rms_deg })?;
    let u_a = tangent_basis(&axis);
    let axis_covariance_rad2: Mat3 = u_a * cov_alpha * u_a.transpose();
    let tip_frame = tip.map(|t| {
        let x = tip_frame_x(&axis);
        Rigid { rotation: Mat3::from_columns(&[x, axis.cross(&x), axis]), translation: t }
    });
    Ok(SpinCalibration {
        axis,
        axis_tracker,
        uncertainty_deg: axis_covariance_rad2.trace().max(0.0).sqrt().to_degrees(),
        axis_covariance_rad2,
        noise_deg: sigma2.sqrt().to_degrees(),
        spin_angles_deg: spin.iter().map(|v| v.to_degrees()).collect(),
        spin_rms_deg,
        spin_range_deg,
        wobble_deg,
        frames_used: poses.len(),
        tip,
        tip_frame,
    })
}

/// The tip frame's x axis for the shaft axis `z` (unit, tool frame;
/// docs/method.md §3.3.3): tool x made perpendicular to `z` and normalised,
/// unless tool x is within [`TIP_FRAME_MIN_ANGLE_DEG`] of the shaft (either
/// way), then tool y made perpendicular instead. The same rule as PLUS's
/// stylus-tip frame, with a stated threshold.
pub fn tip_frame_x(z: &Vec3) -> Vec3 {
    let min_sin = TIP_FRAME_MIN_ANGLE_DEG.to_radians().sin();
    let x = Vec3::x() - z * z.x;
    if x.norm() >= min_sin { x.normalize() } else { (Vec3::y() - z * z.y).normalize() }
}

fn validate(poses: &[Rigid], tip: Option<&Vec3>) -> Result<(), SpinError> {
    if poses.len() < MIN_POSES {
        return Err(SpinError::TooFewPoses(poses.len()));
    }
    for (i, pose) in poses.iter().enumerate() {
        if !(pose.rotation.iter().all(|v| v.is_finite()) && pose.translation.iter().all(|v| v.is_finite())) {
            return Err(SpinError::NonFinite(i));
        }
        if !is_rotation(&pose.rotation, ROTATION_TOLERANCE) {
            return Err(SpinError::NotARotation(i));
        }
    }
    if tip.is_some_and(|t| !t.iter().all(|v| v.is_finite())) {
        return Err(SpinError::NonFiniteTip);
    }
    Ok(())
}

/// The documented sign of the axis (docs/method.md §3.3.3): from the tip
/// towards the tool origin (`a · tip < 0`) when the tip is off the plane
/// through the origin perpendicular to the axis (by more than 1e-6 of its
/// length), otherwise the largest-magnitude component positive (the first of
/// equal ones).
fn orient(a: Vec3, tip: Option<&Vec3>) -> Vec3 {
    if let Some(t) = tip {
        let along = a.dot(t);
        if along.abs() > 1e-6 * t.norm() {
            return if along < 0.0 { a } else { -a };
        }
    }
    let k = a.iamax();
    if a[k] < 0.0 { -a } else { a }
}

/// Angle between two unit vectors, radians, accurate at 0 and π.
fn angle(u: &Vec3, v: &Vec3) -> f64 {
    u.cross(v).norm().atan2(u.dot(v))
}

fn rms(values: impl ExactSizeIterator<Item = f64>) -> f64 {
    let n = values.len().max(1) as f64;
    (values.map(|v| v * v).sum::<f64>() / n).sqrt()
}

/// An orthonormal 3×2 basis of the plane perpendicular to the unit `a`:
/// `[x, a × x]` with `x` from [`tip_frame_x`] (a function of `a` alone, so
/// the same in every tracker frame).
fn tangent_basis(a: &Vec3) -> Matrix3x2<f64> {
    let x = tip_frame_x(a);
    Matrix3x2::from_columns(&[x, a.cross(&x)])
}

/// Each pose's rotation about `d` (radians), relative to the circular mean:
/// the tool-frame reference `u ⊥ a` is carried to the tracker frame by `R_i`,
/// projected onto the plane perpendicular to `d` and measured against the
/// first pose's projection, then the circular mean is subtracted
/// (wrapped to `(−π, π]`).
fn spin_angles(poses: &[Rigid], a: &Vec3, d: &Vec3) -> Vec<f64> {
    let u = tip_frame_x(a);
    let project = |pose: &Rigid| {
        let w = pose.rotation * u;
        w - d * d.dot(&w)
    };
    let first = project(&poses[0]);
    let e1 = if first.norm() > 1e-9 { first.normalize() } else { tip_frame_x(d) };
    let e2 = d.cross(&e1);
    let theta: Vec<f64> = poses
        .iter()
        .map(|p| {
            let w = project(p);
            w.dot(&e2).atan2(w.dot(&e1))
        })
        .collect();
    let (s, c) = theta.iter().fold((0.0, 0.0), |(s, c), t| (s + t.sin(), c + t.cos()));
    let mean = s.atan2(c);
    theta.iter().map(|t| wrap(t - mean)).collect()
}

/// `x` wrapped to `(−π, π]`.
fn wrap(x: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let y = x - tau * (x / tau).round();
    if y <= -std::f64::consts::PI { y + tau } else { y }
}

/// The smallest arc of the circle holding every angle (radians): 2π less the
/// largest gap between neighbours in circular order.
fn arc_range(angles: &[f64]) -> f64 {
    let mut sorted: Vec<f64> = angles.to_vec();
    sorted.sort_by(f64::total_cmp);
    let tau = std::f64::consts::TAU;
    let wrap_gap = sorted[0] + tau - sorted[sorted.len() - 1];
    let largest = sorted.windows(2).map(|w| w[1] - w[0]).fold(wrap_gap, f64::max);
    (tau - largest).max(0.0)
}

/// `σ̂²` and the 2×2 covariance of the tangent parameters of `a`
/// (docs/method.md §3.3.3). With `U_a`, `U_d` orthonormal bases of the planes
/// perpendicular to `a` and `d`, the residual `r_i = R_i a − d` projected on
/// the tangent plane at `d` is `U_dᵀ r_i`, of Jacobian `[G_i | −I]` with
/// `G_i = U_dᵀ R_i U_a` in the tangent parameters `(α, δ)` of `a` and `d`.
/// Eliminating `δ` (the Schur complement of the `N I` block) leaves
/// `S = Σ (G_i − Ḡ)ᵀ(G_i − Ḡ)`, and the covariance of `α` is `σ̂² S⁻¹` with
/// `σ̂² = Σ |U_dᵀ r_i|² / (2N − 4)`. `None` when `S` is singular.
fn tangent_covariance(poses: &[Rigid], a: &Vec3, d: &Vec3) -> Option<(f64, Matrix2<f64>)> {
    let n = poses.len() as f64;
    let u_a = tangent_basis(a);
    let u_d: Matrix2x3<f64> = tangent_basis(d).transpose();
    let g: Vec<Matrix2<f64>> = poses.iter().map(|p| u_d * p.rotation * u_a).collect();
    let g_mean: Matrix2<f64> = g.iter().sum::<Matrix2<f64>>() / n;
    let s: Matrix2<f64> = g.iter().map(|gi| (gi - g_mean).transpose() * (gi - g_mean)).sum();
    let sum_sq: f64 = poses.iter().map(|p| (u_d * (p.rotation * a - d)).norm_squared()).sum();
    let sigma2 = sum_sq / (2.0 * n - 4.0);
    let inv = s.try_inverse()?;
    inv.iter().all(|v| v.is_finite()).then_some((sigma2, inv * sigma2))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{rot_x, rot_y, rot_z};
    use nalgebra::{Rotation3, Unit};
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    fn rot(axis: &Vec3, deg: f64) -> Mat3 {
        Rotation3::from_axis_angle(&Unit::new_normalize(*axis), deg.to_radians()).into_inner()
    }

    /// Noise-free poses of a tool with shaft `a` (tool frame) and tip `p`
    /// spun by `angles` (degrees) about its shaft from the base orientation
    /// `base`, the tip resting in the divot `q`: `R_i = Rot(d, θ_i) base`,
    /// `d = base a`, `T_i = q − R_i p`.
    fn spin_poses(a: &Vec3, base: &Mat3, angles: &[f64], p: &Vec3, q: &Vec3) -> Vec<Rigid> {
        let d = base * a;
        angles
            .iter()
            .map(|t| {
                let rotation = rot(&d, *t) * base;
                Rigid { rotation, translation: q - rotation * p }
            })
            .collect()
    }

    /// `pose` rotated by `exp([ω]×)` in the tool frame, `ω` of independent
    /// normal components of `sigma_deg`.
    fn perturb(pose: &Rigid, sigma_deg: f64, rng: &mut ChaCha8Rng) -> Rigid {
        let w = Vec3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal)) * sigma_deg.to_radians();
        let noise = if w.norm() > 0.0 { rot(&w, w.norm().to_degrees()) } else { Mat3::identity() };
        Rigid { rotation: pose.rotation * noise, translation: pose.translation }
    }

    fn arb_vec(scale: f64) -> impl Strategy<Value = Vec3> {
        (-scale..scale, -scale..scale, -scale..scale).prop_map(|(x, y, z)| Vec3::new(x, y, z))
    }

    fn arb_unit() -> impl Strategy<Value = Vec3> {
        arb_vec(1.0).prop_filter("not too short", |v| v.norm() > 0.1).prop_map(|v| v.normalize())
    }

    fn arb_rotation() -> impl Strategy<Value = Mat3> {
        (-180.0..180.0f64, -90.0..90.0f64, -180.0..180.0f64).prop_map(|(a, b, c)| rot_z(a) * rot_y(b) * rot_x(c))
    }

    /// Spin angles, degrees: 0, one at least 35° away and 1–40 anywhere.
    fn arb_angles() -> impl Strategy<Value = Vec<f64>> {
        (35.0..180.0f64, prop::collection::vec(-180.0..180.0f64, 1..40)).prop_map(|(far, mut rest)| {
            rest.splice(0..0, [0.0, far]);
            rest
        })
    }

    /// A tip `−L a + w`, `L` in 50–300 mm, `|w|` up to 17 mm perpendicular-ish.
    fn tip_on(a: &Vec3, length: f64, w: &Vec3) -> Vec3 {
        -a * length + (w - a * a.dot(w))
    }

    fn arc_deg(angles: &[f64]) -> f64 {
        arc_range(&angles.iter().map(|a| a.to_radians()).collect::<Vec<_>>()).to_degrees()
    }

    proptest! {
        #[test]
        fn recovers_a_noise_free_axis(a in arb_unit(), base in arb_rotation(), angles in arb_angles(),
                                      length in 50.0..300.0f64, w in arb_vec(10.0), q in arb_vec(2500.0)) {
            let tip = tip_on(&a, length, &w);
            let poses = spin_poses(&a, &base, &angles, &tip, &q);
            let cal = spin_calibration(&poses, Some(tip)).unwrap();
            prop_assert!((cal.axis - a).norm() < 1e-9, "axis {} vs {}", cal.axis, a);
            prop_assert!((cal.axis_tracker - base * a).norm() < 1e-9);
            prop_assert!(cal.wobble_deg < 1e-6 && cal.uncertainty_deg < 1e-6 && cal.noise_deg < 1e-6);
            prop_assert!((cal.spin_range_deg - arc_deg(&angles)).abs() < 1e-6,
                         "{} vs {}", cal.spin_range_deg, arc_deg(&angles));
            // Spin angles differ from pose to pose by the angles spun.
            for (got, want) in cal.spin_angles_deg.iter().zip(&angles) {
                let diff = wrap((got - cal.spin_angles_deg[0] - (want - angles[0])).to_radians());
                prop_assert!(diff.abs() < 1e-8, "{got} vs {want}");
            }
            // The tool-tip frame: origin at the tip, z the axis, right-handed.
            let frame = cal.tip_frame.unwrap();
            prop_assert_eq!(frame.translation, tip);
            prop_assert!(is_rotation(&frame.rotation, 1e-12));
            prop_assert!((frame.rotation.column(2) - a).norm() < 1e-9);
            prop_assert!((frame.rotation.column(0) - tip_frame_x(&cal.axis)).norm() < 1e-15);
            // Without a tip: the same axis up to the documented sign.
            let bare = spin_calibration(&poses, None).unwrap();
            prop_assert!((bare.axis.dot(&a).abs() - 1.0).abs() < 1e-12);
            prop_assert!(bare.axis[bare.axis.iamax()] > 0.0);
            prop_assert!(bare.tip_frame.is_none());
        }

        #[test]
        fn invariant_under_a_change_of_tracker_frame(a in arb_unit(), base in arb_rotation(),
                                                     angles in arb_angles(), g in arb_rotation(),
                                                     shift in arb_vec(2000.0), seed in any::<u64>()) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let tip = tip_on(&a, 150.0, &Vec3::zeros());
            let poses: Vec<Rigid> = spin_poses(&a, &base, &angles, &tip, &Vec3::new(0.0, 0.0, -2000.0))
                .iter().map(|p| perturb(p, 0.3, &mut rng)).collect();
            let change = Rigid { rotation: g, translation: shift };
            let moved: Vec<Rigid> = poses.iter().map(|p| change.compose(p)).collect();
            for tip in [Some(tip), None] {
                let (one, two) = (spin_calibration(&poses, tip).unwrap(), spin_calibration(&moved, tip).unwrap());
                prop_assert!((one.axis - two.axis).norm() < 1e-9, "{} vs {}", one.axis, two.axis);
                prop_assert!((g * one.axis_tracker - two.axis_tracker).norm() < 1e-9);
                prop_assert!((one.axis_covariance_rad2 - two.axis_covariance_rad2).abs().max() < 1e-9 * one.axis_covariance_rad2.abs().max());
                for (x, y) in [(one.uncertainty_deg, two.uncertainty_deg), (one.wobble_deg, two.wobble_deg),
                               (one.spin_rms_deg, two.spin_rms_deg), (one.spin_range_deg, two.spin_range_deg),
                               (one.noise_deg, two.noise_deg)] {
                    prop_assert!((x - y).abs() < 1e-7 * x.abs().max(1.0), "{x} vs {y}");
                }
                prop_assert_eq!(one.tip_frame.map(|f| f.translation), two.tip_frame.map(|f| f.translation));
            }
        }

        #[test]
        fn pivot_recordings_are_refused(base in arb_rotation(),
                                        swings in prop::collection::vec((-40.0..40.0f64, -40.0..40.0f64, -180.0..180.0f64), 8..60),
                                        tip in arb_vec(300.0)) {
            // A pivot: swings about tracker-fixed axes through the divot.
            let poses: Vec<Rigid> = swings.iter()
                .map(|(x, y, z)| {
                    let rotation = base * rot_x(*x) * rot_y(*y) * rot_z(*z);
                    Rigid { rotation, translation: -(rotation * tip) }
                })
                .collect();
            let err = spin_calibration(&poses, Some(tip)).unwrap_err();
            prop_assert!(matches!(err, SpinError::NotASpin { wobble_deg, .. } if wobble_deg > MAX_WOBBLE_DEG), "{err:?}");
        }

        #[test]
        fn static_recordings_are_refused(base in arb_rotation(), n in 3..50usize, seed in any::<u64>()) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let pose = Rigid { rotation: base, translation: Vec3::new(10.0, 20.0, -2000.0) };
            let poses: Vec<Rigid> = (0..n).map(|_| perturb(&pose, 0.2, &mut rng)).collect();
            let err = spin_calibration(&poses, None).unwrap_err();
            prop_assert!(matches!(err, SpinError::TooLittleSpin { range_deg, .. } if range_deg < MIN_SPIN_RANGE_DEG), "{err:?}");
            let err = spin_calibration(&[pose; 5], None).unwrap_err();
            prop_assert!(matches!(err, SpinError::TooLittleSpin { .. }), "{err:?}");
        }
    }

    /// The predicted covariance against a Monte-Carlo of noisy spins: the mean
    /// squared angular error over `M = 4000` repeats within 10 % of the mean
    /// predicted `trace(Cov a)`, for a wide, a narrow and a short spin.
    ///
    /// The squared angular error is `α₁² + α₂²` with `α ~ N(0, diag(v₁, v₂))`
    /// to first order, of variance `2(v₁² + v₂²)`: the mean of `M` repeats
    /// has a relative standard deviation between `1/sqrt M` (isotropic, 1.6 %)
    /// and `sqrt(2/M)` (one direction only, 2.2 %); the averaged prediction
    /// varies far less. 10 % is thus more than four standard deviations, and
    /// leaves room for the second-order bias (about 1 % for 8 poses, measured
    /// with 20 000 repeats). The same recordings with `σ̂² = Σ|r_i|²/(3N − 4)`
    /// of the 3-D residuals would predict
    /// at most 2/3 of the truth (their components
    /// along `d` are of second order), well outside the band.
    #[test]
    fn covariance_matches_a_monte_carlo() {
        let a = Vec3::new(0.2, -0.9, 0.4).normalize();
        let tip = -a * 140.0;
        let base = rot_x(160.0) * rot_z(25.0);
        const REPEATS: usize = 4000;
        for (case, (range, n)) in [(240.0, 40), (40.0, 40), (90.0, 8)].into_iter().enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(17 + case as u64);
            let (mut err2, mut predicted, mut sigma2) = (0.0, 0.0, 0.0);
            for _ in 0..REPEATS {
                // Evenly spread over the range, each jittered within its slot.
                let slot = range / n as f64;
                let angles: Vec<f64> =
                    (0..n).map(|k| -range / 2.0 + slot * (k as f64 + rng.random_range(0.0..1.0))).collect();
                let poses: Vec<Rigid> = spin_poses(&a, &base, &angles, &tip, &Vec3::new(5.0, -3.0, -1800.0))
                    .iter()
                    .map(|p| perturb(p, 0.3, &mut rng))
                    .collect();
                let cal = spin_calibration(&poses, Some(tip)).unwrap();
                err2 += angle(&cal.axis, &a).powi(2);
                predicted += cal.axis_covariance_rad2.trace();
                sigma2 += cal.noise_deg.powi(2);
            }
            let ratio = err2 / predicted;
            assert!((ratio - 1.0).abs() < 0.10, "range {range}°, {n} poses: observed / predicted = {ratio}");
            // σ̂ estimates the rotation noise per tangent component.
            let sigma = (sigma2 / REPEATS as f64).sqrt();
            assert!((sigma / 0.3 - 1.0).abs() < 0.05, "σ̂ = {sigma}°");
        }
    }

    #[test]
    fn bad_input_is_refused() {
        let a = Vec3::z();
        let mut poses = spin_poses(&a, &rot_x(20.0), &[0.0, 40.0, 80.0, 120.0], &(-a * 100.0), &Vec3::zeros());
        assert_eq!(spin_calibration(&poses[..2], None), Err(SpinError::TooFewPoses(2)));
        assert!(SpinError::TooFewPoses(2).to_string().contains("at least 3"));
        assert_eq!(spin_calibration(&poses, Some(Vec3::new(0.0, f64::NAN, 1.0))), Err(SpinError::NonFiniteTip));
        poses[2].translation.x = f64::INFINITY;
        assert_eq!(spin_calibration(&poses, None), Err(SpinError::NonFinite(2)));
        poses[2].translation.x = 0.0;
        poses[1].rotation *= 1.01;
        assert_eq!(spin_calibration(&poses, None), Err(SpinError::NotARotation(1)));
    }

    #[test]
    fn refusals_name_their_figures() {
        // A pivot about two axes: the shaft swings by ±30°.
        let poses: Vec<Rigid> = (0..40)
            .map(|j| {
                let t = j as f64 / 40.0 * std::f64::consts::TAU;
                let r = rot_x(180.0) * rot_x(30.0 * (3.0 * t).sin()) * rot_y(30.0 * (2.0 * t + 0.7).sin());
                Rigid { rotation: r, translation: Vec3::new(0.0, 0.0, -2000.0) - r * Vec3::new(0.0, -130.0, 0.0) }
            })
            .collect();
        let err = spin_calibration(&poses, None).unwrap_err();
        let SpinError::NotASpin { wobble_deg, limit_deg, .. } = err else { panic!("{err:?}") };
        assert!(wobble_deg > 15.0 && limit_deg == MAX_WOBBLE_DEG, "{err:?}");
        let text = err.to_string();
        assert!(text.contains("pivot recording") && text.contains(&format!("{wobble_deg:.1}°")), "{text}");
        // A spin of 20°.
        let poses = spin_poses(&Vec3::z(), &rot_y(30.0), &[0.0, 10.0, 20.0, 5.0], &Vec3::zeros(), &Vec3::zeros());
        let err = spin_calibration(&poses, None).unwrap_err();
        assert!(
            matches!(err, SpinError::TooLittleSpin { range_deg, .. } if (range_deg - 20.0).abs() < 1e-9),
            "{err:?}"
        );
        assert!(err.to_string().contains("20.0°"), "{err}");
        // A 40° spin (RMS 12.9°, so at most 6.5° of wobble) tilted by ±8°.
        let angles: Vec<f64> = (0..9).map(|k| -20.0 + 5.0 * k as f64).collect();
        let poses: Vec<Rigid> = spin_poses(&Vec3::z(), &Mat3::identity(), &angles, &Vec3::zeros(), &Vec3::zeros())
            .iter()
            .enumerate()
            .map(|(k, p)| Rigid { rotation: p.rotation * rot_x(if k % 2 == 0 { 8.0 } else { -8.0 }), ..*p })
            .collect();
        let err = spin_calibration(&poses, None).unwrap_err();
        assert!(
            matches!(err, SpinError::NotASpin { wobble_deg, limit_deg, spin_rms_deg, .. }
            if wobble_deg > limit_deg && limit_deg < MAX_WOBBLE_DEG && (limit_deg - MAX_WOBBLE_TO_SPIN * spin_rms_deg).abs() < 1e-12),
            "{err:?}"
        );
    }

    #[test]
    fn signs_and_tip_frame_rules() {
        let a = Vec3::new(0.0, -0.6, 0.8);
        let poses = spin_poses(&a, &rot_z(40.0), &[0.0, 60.0, 120.0, 200.0], &Vec3::zeros(), &Vec3::zeros());
        // Without a tip the largest component (0.8) is positive; a tip on
        // the positive side flips it to point from the tip to the origin.
        assert!((spin_calibration(&poses, None).unwrap().axis - a).norm() < 1e-12);
        let tip = a * 100.0;
        let cal = spin_calibration(&poses, Some(tip)).unwrap();
        assert!((cal.axis + a).norm() < 1e-12);
        // A tip at the origin says nothing: the rule without a tip.
        assert!((spin_calibration(&poses, Some(Vec3::zeros())).unwrap().axis - a).norm() < 1e-12);
        let f = cal.tip_frame.unwrap();
        assert!((f.rotation.column(0) - Vec3::x()).norm() < 1e-12, "tool x is perpendicular to this shaft");
        assert!((f.apply(&Vec3::zeros()) - tip).norm() < 1e-12);
        // A shaft along tool x: the frame's x comes from tool y.
        let x = tip_frame_x(&Vec3::new(1.0, 0.0, 0.1).normalize());
        assert!((x - Vec3::y()).norm() < 1e-12, "{x}");
        let z = Vec3::new(0.8, 0.0, 0.6); // 37° from tool x: still tool x
        assert!((tip_frame_x(&z) - Vec3::new(0.6, 0.0, -0.8)).norm() < 1e-12);
    }
}
