//! Correction of measured marker positions for the systematic error
//! (docs/method.md §3.8, paper §7.2 and Fig. 12): register, compute each
//! marker's θ, φ from that registration, subtract `f(θ, φ)` from its measured
//! position, register again; iterate until the pose settles.
//!
//! [`correct_pose`] does the same for a tracker that reports only the tool's
//! pose (docs/method.md §3.8.1).
//!
//! [`expected_fre_rms`] is what the random part of the model predicts for
//! the FRE of a frame (docs/method.md §6), the yardstick of a frame's plausibility.

use crate::angles::theta_phi_deg;
use crate::first_order::{FirstOrder, FirstOrderError};
use crate::geometry::{Mat3, Rigid, Vec3, nearest_rotation};
use crate::model::Systematic;
use crate::registration::{RegistrationError, fre_rms, register_pairs};
use crate::tool::Tool;

/// Stopping rule of [`correct`] (docs/method.md §3.8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrectionOptions {
    /// Stop when the translation changes by less than this (mm) and the
    /// rotation by less than this (rad) between two passes. Default 1e-9.
    pub tolerance: f64,
    /// Most correction passes (registrations after the first). Default 10.
    pub max_iterations: usize,
}

impl Default for CorrectionOptions {
    fn default() -> Self {
        Self { tolerance: 1e-9, max_iterations: 10 }
    }
}

/// A corrected frame (docs/method.md §3.8).
#[derive(Debug, Clone, PartialEq)]
pub struct Correction {
    /// `x_m − f(θ, φ)` per tool marker, θ and φ from the pose of the last
    /// pass (within the tolerance of `pose` when converged); markers not seen
    /// keep their input position.
    pub corrected: Vec<Vec3>,
    /// The registration of the tool onto the corrected markers.
    pub pose: Rigid,
    /// The registration of the tool onto the uncorrected markers.
    pub uncorrected_pose: Rigid,
    /// RMS FRE of the seen markers after correction, mm.
    pub fre_rms: f64,
    /// Correction passes made (each subtracts `f` and registers again).
    pub iterations: usize,
    /// Whether the pose changed by less than the tolerance in the last pass.
    pub converged: bool,
}

/// Why a frame cannot be corrected (docs/method.md §3.8).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CorrectionError {
    /// A marker of the tool has no normal, so θ, φ are unknown.
    #[error("marker {0:?} has no normal: θ, φ and the systematic correction need one")]
    MissingNormal(String),
    /// `measured` or `seen` does not have one entry per tool marker.
    #[error("{what}: expected {expected} entries (one per tool marker), got {got}")]
    LengthMismatch {
        /// Which input is at fault.
        what: &'static str,
        /// Entries expected.
        expected: usize,
        /// Entries given.
        got: usize,
    },
    /// The seen markers cannot be registered (fewer than 3, collinear, non-finite).
    #[error(transparent)]
    Registration(#[from] RegistrationError),
    /// The options are unusable.
    #[error("tolerance must be finite and > 0")]
    InvalidTolerance,
}

/// Corrects one frame for the systematic error `f` (docs/method.md §3.8,
/// paper Fig. 12). `measured[i]` is tool marker `i` in tracker coordinates,
/// used when `seen[i]`. Each pass recomputes θ, φ of every seen marker from
/// the current pose (`R·n`) and subtracts `f(θ, φ)` from the ORIGINAL
/// measurement, then registers again, until the pose changes by less than
/// `options.tolerance` or `options.max_iterations` passes are made.
pub fn correct(
    tool: &Tool,
    measured: &[Vec3],
    seen: &[bool],
    systematic: &Systematic,
    options: &CorrectionOptions,
) -> Result<Correction, CorrectionError> {
    check_inputs(tool, measured, seen, options)?;
    let positions = tool.positions();
    let uncorrected_pose = register_seen(&positions, measured, seen)?;
    let mut pose = uncorrected_pose;
    let mut corrected = measured.to_vec();
    let (mut iterations, mut converged) = (0, false);
    while iterations < options.max_iterations {
        corrected = displace(tool, measured, seen, systematic, &pose, -1.0);
        let next = register_seen(&positions, &corrected, seen)?;
        iterations += 1;
        let (dt, dr) = pose_change(&pose, &next);
        pose = next;
        if dt < options.tolerance && dr < options.tolerance {
            converged = true;
            break;
        }
    }
    let (p, x): (Vec<Vec3>, Vec<Vec3>) =
        positions.iter().zip(&corrected).zip(seen).filter(|(_, s)| **s).map(|((p, x), _)| (*p, *x)).unzip();
    let fre_rms = fre_rms(&p, &x, &pose);
    Ok(Correction { corrected, pose, uncorrected_pose, fre_rms, iterations, converged })
}

fn check_inputs(
    tool: &Tool,
    measured: &[Vec3],
    seen: &[bool],
    options: &CorrectionOptions,
) -> Result<(), CorrectionError> {
    let n = tool.markers.len();
    if measured.len() != n {
        return Err(CorrectionError::LengthMismatch { what: "measured positions", expected: n, got: measured.len() });
    }
    if seen.len() != n {
        return Err(CorrectionError::LengthMismatch { what: "seen mask", expected: n, got: seen.len() });
    }
    if let Some(m) = tool.markers.iter().find(|m| m.normal.is_none()) {
        return Err(CorrectionError::MissingNormal(m.id.clone()));
    }
    if !(options.tolerance.is_finite() && options.tolerance > 0.0) {
        return Err(CorrectionError::InvalidTolerance);
    }
    Ok(())
}

fn register_seen(positions: &[Vec3], measured: &[Vec3], seen: &[bool]) -> Result<Rigid, RegistrationError> {
    register_pairs(positions.iter().zip(measured).zip(seen).filter(|(_, s)| **s).map(|(pair, _)| pair))
}

/// `x + sign · f(θ, φ)` for the seen markers, θ, φ from `R·n` at `pose`:
/// `sign` −1 removes the systematic error from measured markers (§3.8), +1
/// adds it to exact ones (§3.8.1).
fn displace(tool: &Tool, x: &[Vec3], seen: &[bool], f: &Systematic, pose: &Rigid, sign: f64) -> Vec<Vec3> {
    tool.markers
        .iter()
        .zip(x)
        .zip(seen)
        .map(|((m, x), s)| match (s, m.normal) {
            (true, Some(n)) => {
                let (theta, phi) = theta_phi_deg(&pose.rotate(&n));
                x + sign * f.eval(theta, phi)
            }
            _ => *x,
        })
        .collect()
}

/// A corrected pose (docs/method.md §3.8.1).
#[derive(Debug, Clone, PartialEq)]
pub struct PoseCorrection {
    /// The pose whose markers, each displaced by `f` at its own θ, φ,
    /// register onto the reported pose.
    pub pose: Rigid,
    /// Largest distance, over the tool's markers, tip and targets, between
    /// the registration of the displaced markers and the reported pose, mm.
    pub residual_mm: f64,
    /// Passes made (each displaces, registers and updates the pose).
    pub iterations: usize,
    /// Whether the registration met the reported pose within the tolerance.
    pub converged: bool,
}

/// Corrects a reported tool pose for the systematic error `f`
/// (docs/method.md §3.8.1): a tracker that reports only `P_m` registered
/// markers that each carried `f(θ_i, φ_i)`; the corrected pose `P_c` is the
/// one whose displaced markers `P_c p_i + f(θ_i(P_c), φ_i(P_c))` register
/// onto `P_m`. Fixed point: `P_c ← P_m · P_r⁻¹ · P_c`, `P_r` the
/// registration of the displaced markers, starting from `P_c = P_m`, until
/// `P_r` is within `options.tolerance` of `P_m` (mm and rad, as [`correct`]).
/// `seen` says which markers the tracker registered.
pub fn correct_pose(
    tool: &Tool,
    reported: &Rigid,
    seen: &[bool],
    systematic: &Systematic,
    options: &CorrectionOptions,
) -> Result<PoseCorrection, CorrectionError> {
    let positions = tool.positions();
    // The positions stand in for measurements only in the length check.
    check_inputs(tool, &positions, seen, options)?;
    // A registration is an exact rotation, so it can only meet a reported
    // rotation that is one: f32 poses are orthonormal to about 1e-7.
    let rotation = nearest_rotation(&reported.rotation).ok_or(RegistrationError::NonFinite)?;
    let reported = &Rigid { rotation, translation: reported.translation };
    let mut points = positions.clone();
    points.extend(tool.tip);
    points.extend(tool.targets.values().copied());
    let residual = |registered: &Rigid| {
        points.iter().map(|p| (registered.apply(p) - reported.apply(p)).norm()).fold(0.0, f64::max)
    };
    let mut pose = *reported;
    let (mut iterations, mut converged, mut residual_mm) = (0, false, f64::INFINITY);
    while iterations < options.max_iterations {
        let exact: Vec<Vec3> = positions.iter().map(|p| pose.apply(p)).collect();
        let displaced = displace(tool, &exact, seen, systematic, &pose, 1.0);
        let registered = register_seen(&positions, &displaced, seen)?;
        iterations += 1;
        residual_mm = residual(&registered);
        let (dt, dr) = pose_change(&registered, reported);
        if dt < options.tolerance && dr < options.tolerance {
            converged = true;
            break;
        }
        pose = reported.compose(&registered.inverse()).compose(&pose);
    }
    Ok(PoseCorrection { pose, residual_mm, iterations, converged })
}

/// The RMS FRE expected at `rotation` for the `seen` markers of `tool` with
/// independent random FLE of covariance `sigma` (mm², tracker coordinates),
/// docs/method.md §6: `sqrt((1/N) Σ_k tr Σ_FRE_k)` with
/// `Σ_FRE_k = Σ_i B_ki Σ B_kiᵀ`. For isotropic FLE this is Fitzpatrick's
/// `<FRE²> = (1 − 2/N) <FLE²>` (paper eq. 3). The systematic part is not in
/// it: after [`correct`] the residual is the random part only.
pub fn expected_fre_rms(tool: &Tool, seen: &[bool], rotation: &Mat3, sigma: &Mat3) -> Result<f64, FirstOrderError> {
    let fo = FirstOrder::with_visible(&tool.positions(), seen, rotation)?;
    let sum = fo.fre_trace_sum(sigma);
    if !sum.is_finite() {
        return Err(FirstOrderError::NonFinite);
    }
    Ok((sum / fo.n() as f64).max(0.0).sqrt())
}

/// Change between two poses, the stopping rule of docs/method.md §3.8's
/// iteration: `|ΔT|` (mm) and the angle of `R_b R_aᵀ` (rad).
pub fn pose_change(a: &Rigid, b: &Rigid) -> (f64, f64) {
    let d: Mat3 = b.rotation * a.rotation.transpose();
    // sin-based for small angles (acos of the trace loses precision near 0).
    let axis = Vec3::new(d[(2, 1)] - d[(1, 2)], d[(0, 2)] - d[(2, 0)], d[(1, 0)] - d[(0, 1)]);
    let angle = (0.5 * axis.norm()).atan2(0.5 * (d.trace() - 1.0));
    ((b.translation - a.translation).norm(), angle.abs())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{rot_x, rot_y, rot_z};
    use crate::model::ErrorModel;
    use crate::tool::Marker;
    use std::collections::BTreeMap;

    fn tool(normals: bool) -> Tool {
        let spec = [
            ((-30.0, 40.0, 0.0), (20.0, 0.0)),
            ((30.0, 45.0, 5.0), (-15.0, 30.0)),
            ((-25.0, 0.0, -3.0), (35.0, -10.0)),
            ((20.0, -5.0, 8.0), (0.0, 0.0)),
            ((-5.0, -40.0, 2.0), (-30.0, -25.0)),
        ];
        let markers = spec
            .iter()
            .enumerate()
            .map(|(i, &((x, y, z), (a, b)))| Marker {
                id: format!("m{i}"),
                position: Vec3::new(x, y, z),
                normal: normals.then(|| rot_x(a) * rot_y(b) * Vec3::z()),
            })
            .collect();
        Tool::new("t", markers, None, BTreeMap::new()).unwrap()
    }

    #[test]
    fn noise_free_frame_is_restored() {
        let t = tool(true);
        let f = ErrorModel::paper_table3().systematic.unwrap();
        let truth = Rigid {
            rotation: rot_x(-25.0) * rot_y(15.0) * rot_z(30.0),
            translation: Vec3::new(-235.0, -140.0, -2200.0),
        };
        let exact: Vec<Vec3> = t.positions().iter().map(|p| truth.apply(p)).collect();
        let measured: Vec<Vec3> = t
            .markers
            .iter()
            .zip(&exact)
            .map(|(m, x)| {
                let (th, ph) = theta_phi_deg(&truth.rotate(&m.normal.unwrap()));
                x + f.eval(th, ph)
            })
            .collect();
        let seen = [true, true, false, true, true];
        let c = correct(&t, &measured, &seen, &f, &CorrectionOptions::default()).unwrap();
        assert!(c.converged && c.iterations <= 10, "{c:?}");
        assert!(c.fre_rms < 1e-9);
        for i in [0, 1, 3, 4] {
            assert!((c.corrected[i] - exact[i]).norm() < 1e-9);
        }
        assert_eq!(c.corrected[2], measured[2]);
        let (dt, dr) = pose_change(&c.pose, &truth);
        assert!(dt < 1e-8 && dr < 1e-10, "{dt} {dr}");
    }

    #[test]
    fn a_reported_pose_is_corrected_to_the_true_one() {
        // The tracker registered markers carrying f: its pose is off; the
        // corrected pose is the truth, and its displaced markers register
        // onto the reported pose.
        let t = tool(true);
        let f = ErrorModel::paper_table3().systematic.unwrap();
        let truth = Rigid {
            rotation: rot_x(-25.0) * rot_y(15.0) * rot_z(30.0),
            translation: Vec3::new(-235.0, -140.0, -2200.0),
        };
        for seen in [[true; 5], [true, true, false, true, true]] {
            let exact: Vec<Vec3> = t.positions().iter().map(|p| truth.apply(p)).collect();
            let measured = displace(&t, &exact, &seen, &f, &truth, 1.0);
            let reported = register_seen(&t.positions(), &measured, &seen).unwrap();
            let (dt, _) = pose_change(&reported, &truth);
            assert!(dt > 0.01, "the reported pose carries the systematic error ({dt} mm)");
            let c = correct_pose(&t, &reported, &seen, &f, &CorrectionOptions::default()).unwrap();
            assert!(c.converged && c.iterations <= 10, "{c:?}");
            assert!(c.residual_mm < 1e-6, "{}", c.residual_mm);
            let (dt, dr) = pose_change(&c.pose, &truth);
            assert!(dt < 1e-6 && dr < 1e-9, "{dt} {dr}");
            assert!((c.pose.apply(&t.positions()[0]) - exact[0]).norm() < 1e-6);
        }
    }

    #[test]
    fn expected_fre_is_fitzpatrick_for_isotropic_fle_and_follows_the_covariance() {
        let t = tool(true);
        let r = rot_x(-25.0) * rot_y(15.0) * rot_z(30.0);
        let s = 0.2;
        let iso = Mat3::identity() * (s * s);
        for (seen, n) in [([true; 5], 5.0), ([true, true, false, true, true], 4.0)] {
            let e = expected_fre_rms(&t, &seen, &r, &iso).unwrap();
            let fitzpatrick = ((1.0 - 2.0 / n) * 3.0 * s * s).sqrt(); // paper eq. 3, <FLE²> = 3 s²
            assert!((e - fitzpatrick).abs() < 1e-12, "{e} {fitzpatrick}");
        }
        // Anisotropic: against a Monte-Carlo of the real registration.
        let sigma = Mat3::from_diagonal(&Vec3::new(0.01, 0.04, 0.25));
        let e = expected_fre_rms(&t, &[true; 5], &r, &sigma).unwrap();
        let pose = Rigid { rotation: r, translation: Vec3::new(-200.0, 50.0, -2000.0) };
        let exact: Vec<Vec3> = t.positions().iter().map(|p| pose.apply(p)).collect();
        let mut state = 12345u64;
        let mut gauss = || {
            // Box–Muller from a 64-bit LCG: deterministic, no dependency.
            let mut u = || {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            let (a, b) = (u(), u());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        let (mut sum, trials) = (0.0, 4000);
        for _ in 0..trials {
            let x: Vec<Vec3> =
                exact.iter().map(|x| x + Vec3::new(0.1 * gauss(), 0.2 * gauss(), 0.5 * gauss())).collect();
            let est = register_pairs(t.positions().iter().zip(&x)).unwrap();
            sum += fre_rms(&t.positions(), &x, &est).powi(2);
        }
        let simulated = (sum / trials as f64).sqrt();
        assert!((simulated / e - 1.0).abs() < 0.05, "simulated {simulated} vs expected {e}");
        assert!(matches!(
            expected_fre_rms(&t, &[true, true, false, false, false], &r, &sigma),
            Err(FirstOrderError::TooFewMarkers(2))
        ));
    }

    #[test]
    fn pose_change_measures_angle() {
        let a = Rigid::identity();
        let b = Rigid { rotation: rot_z(1e-6f64.to_degrees()), translation: Vec3::new(3.0, 4.0, 0.0) };
        let (dt, dr) = pose_change(&a, &b);
        assert!((dt - 5.0).abs() < 1e-15);
        assert!((dr - 1e-6).abs() < 1e-18);
        let (_, dr) = pose_change(&a, &Rigid { rotation: rot_x(120.0), translation: Vec3::zeros() });
        assert!((dr - 120f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn errors_are_typed() {
        let f = ErrorModel::paper_table3().systematic.unwrap();
        let x = vec![Vec3::zeros(); 5];
        let o = CorrectionOptions::default();
        assert_eq!(correct(&tool(false), &x, &[true; 5], &f, &o), Err(CorrectionError::MissingNormal("m0".into())));
        assert!(matches!(
            correct(&tool(true), &x[..4], &[true; 5], &f, &o),
            Err(CorrectionError::LengthMismatch { .. })
        ));
        let t = tool(true);
        let x = t.positions();
        assert!(matches!(
            correct(&t, &x, &[true, true, false, false, false], &f, &o),
            Err(CorrectionError::Registration(RegistrationError::TooFewMarkers(2)))
        ));
        let bad = CorrectionOptions { tolerance: 0.0, ..o };
        assert_eq!(correct(&t, &x, &[true; 5], &f, &bad), Err(CorrectionError::InvalidTolerance));
    }
}
