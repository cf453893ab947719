//! Pivot calibration by sphere fitting (docs/method.md §3.3.1), as
//! scikit-surgerycalibration's `pivot_calibration_sphere_fit` does it: while
//! the tip rests in the divot `q`, the tool origin `T_i` stays at the tip's
//! distance `r = |p|` from it, so `q` is the centre of the least-squares
//! sphere through the `T_i`, and the tip in the tool frame is the mean of
//! `R_iᵀ (q − T_i)`.
//!
//! The sphere minimises the geometric cost `Σ_i (|T_i − c| − r)²` by
//! Gauss–Newton, started from the algebraic fit `|T|² = 2 T·c + k` (linear in
//! `c` and `k = r² − |c|²`); each step is a Givens QR of the N×4 Jacobian.

use super::fit::{PivotFit, suspected_outliers};
use super::{PivotError, PtsSummary, StreamingQr, jacobi_svd, refused};
use super::{unit_axis, validate};
use crate::geometry::{Mat3, Rigid, Vec3};
use nalgebra::{Matrix4, Vector4};

/// Gauss–Newton steps at most; the fit converges in a handful.
pub const MAX_STEPS: usize = 100;

/// Sphere-fit pivot calibration (docs/method.md §3.3.1): the divot is
/// the centre of the least-squares sphere through the tool origins, the tip
/// the mean of `R_iᵀ (q − T_i)`; residuals are the PTS of paper eq. 9 for that
/// tip and divot. The condition number is that of the sphere fit's N×4
/// Jacobian at the optimum (refused above
/// [`REFUSE_CONDITION`](super::REFUSE_CONDITION), e.g. when the
/// origins lie on one circle). That number grows as `1/δ²` for origins on a
/// cap of half-angle `δ` (centre and radius trade along the cap's axis), so it
/// is not on the scale of eq. 7's and gives no conditioning warning: the
/// motion check guards the swing. Warns of suspected outliers as the
/// algebraic fit does. The tip covariance propagates isotropic
/// translation noise, estimated from the radial residuals
/// (`σ̂² = Σ ρ_i² / (N − 4)`), through the fit to first order.
pub fn pivot_calibration_sphere(poses: &[Rigid]) -> Result<PivotFit, PivotError> {
    validate(poses, true)?;
    let n = poses.len();
    let origin = poses.iter().map(|p| p.translation).sum::<Vec3>() / n as f64;
    let t: Vec<Vec3> = poses.iter().map(|p| p.translation - origin).collect();
    let (mut centre, mut radius) = algebraic_sphere(&t);
    let mut steps = 0;
    let mut triangle = Matrix4::zeros();
    for _ in 0..MAX_STEPS {
        steps += 1;
        let mut qr = StreamingQr::<5>::new();
        for ti in &t {
            let d = ti - centre;
            let u = d / d.norm();
            qr.absorb([-u.x, -u.y, -u.z, -1.0, -(d.norm() - radius)]);
        }
        triangle = Matrix4::from_fn(|i, j| qr.r[i][j]);
        let rhs = Vector4::from_fn(|i, _| qr.r[i][4]);
        let Some(step) = triangle.solve_upper_triangular(&rhs) else { break };
        centre += Vec3::new(step[0], step[1], step[2]);
        radius += step[3];
        if !step.iter().all(|v| v.is_finite()) {
            break;
        }
        if step.norm() <= 1e-12 * (1.0 + centre.norm() + radius.abs()) {
            break;
        }
    }
    let (s, v) = jacobi_svd(triangle);
    let (s_max, k_min) = (s.max(), (0..4).min_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap_or(0));
    let condition_number = if s[k_min] > 0.0 { s_max / s[k_min] } else { f64::INFINITY };
    if refused(condition_number) || !centre.iter().all(|c| c.is_finite()) {
        let weak = v.column(k_min);
        return Err(PivotError::Degenerate {
            condition_number: if condition_number.is_finite() { condition_number } else { f64::INFINITY },
            axis: unit_axis(Vec3::new(weak[0], weak[1], weak[2])),
        });
    }
    let r_t_mean = poses.iter().map(|p| p.rotation.transpose()).sum::<Mat3>() / n as f64;
    let tip = poses.iter().zip(&t).map(|(p, ti)| p.rotation.transpose() * (centre - ti)).sum::<Vec3>() / n as f64;
    let divot = centre + origin;
    let pts: Vec<Vec3> = poses.iter().map(|pose| pose.apply(&tip) - divot).collect();
    let summary = PtsSummary::of(&pts);
    let residuals_mm: Vec<f64> = pts.iter().map(|e| e.norm()).collect();
    // First-order covariance: dc = −Σ K_i u_iᵀ dT_i with K_i the centre rows
    // of (JᵀJ)⁻¹ J_iᵀ, dp = R̃ dc − Σ R_iᵀ dT_i / N, Cov dT_i = σ̂² I.
    let radial_sq: f64 = t.iter().map(|ti| ((ti - centre).norm() - radius).powi(2)).sum();
    let sigma2 = if n > 4 { radial_sq / (n - 4) as f64 } else { f64::NAN };
    let r_inv = triangle.try_inverse().unwrap_or_else(|| Matrix4::from_element(f64::NAN));
    let inv_jtj = r_inv * r_inv.transpose();
    let mut tip_covariance_mm2 = Mat3::zeros();
    for (pose, ti) in poses.iter().zip(&t) {
        let u = (ti - centre).normalize();
        let k4 = inv_jtj * Vector4::new(-u.x, -u.y, -u.z, -1.0);
        let k = Vec3::new(k4[0], k4[1], k4[2]);
        let m = -(r_t_mean * k) * u.transpose() - pose.rotation.transpose() / n as f64;
        tip_covariance_mm2 += m * m.transpose();
    }
    tip_covariance_mm2 *= sigma2;
    Ok(PivotFit {
        tip,
        divot,
        inliers: (0..n).collect(),
        outliers: Vec::new(),
        pts_rms_mm: summary.rms,
        pts_mean_mm: summary.mean,
        pts_max_mm: summary.max,
        component_rms_mm: summary.rms / 3f64.sqrt(),
        condition_number,
        tip_covariance_mm2,
        iterations: steps,
        warnings: suspected_outliers(&residuals_mm).into_iter().collect(),
        residuals_mm,
    })
}

/// The algebraic sphere `|t|² = 2 t·c + k` through the points (least squares,
/// Givens QR), as a start for Gauss–Newton: centre and radius
/// `sqrt(k + |c|²)` (0 when that is negative).
fn algebraic_sphere(points: &[Vec3]) -> (Vec3, f64) {
    let mut qr = StreamingQr::<5>::new();
    for p in points {
        qr.absorb([2.0 * p.x, 2.0 * p.y, 2.0 * p.z, 1.0, p.norm_squared()]);
    }
    let triangle = Matrix4::from_fn(|i, j| qr.r[i][j]);
    let rhs = Vector4::from_fn(|i, _| qr.r[i][4]);
    match triangle.solve_upper_triangular(&rhs) {
        Some(x) if x.iter().all(|v| v.is_finite()) => {
            let c = Vec3::new(x[0], x[1], x[2]);
            (c, (x[3] + c.norm_squared()).max(0.0).sqrt())
        }
        _ => (Vec3::zeros(), 0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{rot_x, rot_y, rot_z};
    use crate::pivot::pivot_calibration;

    fn poses(tip: Vec3, divot: Vec3, wobble: f64) -> Vec<Rigid> {
        (0..120)
            .map(|j| {
                let t = j as f64 * 0.29;
                let r = rot_x(30.0 * t.sin()) * rot_y(28.0 * (1.7 * t).cos()) * rot_z(50.0 * (0.4 * t).sin());
                let noise = Vec3::new((2.3 * t).sin(), (3.9 * t).cos(), (5.1 * t).sin()) * wobble;
                Rigid { rotation: r, translation: divot - r * tip + noise }
            })
            .collect()
    }

    #[test]
    fn recovers_noise_free_tip_and_divot() {
        let (tip, divot) = (Vec3::new(3.0, -4.0, 160.0), Vec3::new(-800.0, -85.0, -2100.0));
        let fit = pivot_calibration_sphere(&poses(tip, divot, 0.0)).unwrap();
        assert!((fit.tip - tip).norm() < 1e-8, "{}", fit.tip);
        assert!((fit.divot - divot).norm() < 1e-8, "{}", fit.divot);
        assert!(fit.pts_rms_mm < 1e-8 && fit.outliers.is_empty());
        assert!(fit.condition_number.is_finite() && fit.condition_number < 100.0, "{}", fit.condition_number);
    }

    #[test]
    fn close_to_the_algebraic_fit_on_noisy_data() {
        let (tip, divot) = (Vec3::new(3.0, -4.0, 160.0), Vec3::new(-800.0, -85.0, -2100.0));
        let noisy = poses(tip, divot, 0.2);
        let sphere = pivot_calibration_sphere(&noisy).unwrap();
        let algebraic = pivot_calibration(&noisy).unwrap();
        assert!((sphere.tip - algebraic.tip).norm() < 0.5, "{} vs {}", sphere.tip, algebraic.tip);
        let sd = sphere.tip_covariance_mm2.trace().sqrt();
        assert!(sd > 0.0 && sd < 1.0, "{sd}");
    }

    #[test]
    fn one_circle_is_refused() {
        let poses: Vec<Rigid> = (0..30)
            .map(|j| {
                let r = rot_z(12.0 * j as f64) * rot_x(20.0);
                Rigid { rotation: r, translation: -(r * Vec3::new(0.0, 0.0, 150.0)) }
            })
            .collect();
        assert!(matches!(pivot_calibration_sphere(&poses), Err(PivotError::Degenerate { .. })));
    }
}
