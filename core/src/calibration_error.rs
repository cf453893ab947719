//! The calibration error that a tracker's error model predicts for one pivot
//! recording (docs/method.md §3.9): the bias, covariance and RMS of the
//! algebraic pivot calibration's tip `p` (paper §5.2.2–5.2.3, eqs. 6–8; the
//! point of the paper's Fig. 13 for one recording), by first-order
//! propagation ([`predict_calibration_error`]) and by a seeded Monte-Carlo of
//! the same thing ([`monte_carlo_calibration_error`]).
//!
//! Both take the recording's poses as the truth and compute the tip and divot
//! they calibrate to themselves (docs/method.md §3.3) rather than taking a tip
//! argument: the first-order maps must be evaluated at the least-squares
//! solution of exactly these poses, and a tip given separately could only
//! disagree with it. The tool therefore needs no tip.
//!
//! Marker errors follow the model as the Monte-Carlo simulations apply it
//! (docs/method.md §5): `e_ik = f(θ_ik, φ_ik) + ε_ik`, θ, φ from the marker's
//! tracker-frame normal `R_i n_k` (§2), `ε_ik ~ N(0, Σ)` independent across
//! markers and poses.

use crate::angles::theta_phi_deg;
use crate::first_order::{FirstOrder, FirstOrderError, symmetrise};
use crate::geometry::{Mat3, Rigid, Vec3, skew};
use crate::model::{ErrorModel, ModelError};
use crate::pivot::{MIN_POSES, PivotError, pivot_calibration, pivot_tip};
use crate::registration::{RegistrationError, rotation_near};
use crate::sim::normal::fill_standard_normal;
use crate::sim::parallel::run_chunks;
use crate::tool::Tool;
use nalgebra::{Matrix6, SMatrix, Vector6};

/// 6×3: one marker's error → the perturbation of `[p; q]` (times `AᵀA`).
type Mat63 = SMatrix<f64, 6, 3>;

/// Monte-Carlo samples per random stream of [`monte_carlo_calibration_error`]
/// (docs/method.md §3.9, paper eqs. 6–8; fixed: part of the reproducibility
/// contract, docs/method.md §5 last paragraph and [`crate::sim::parallel`]).
pub const SAMPLES_PER_CHUNK: usize = 16;

/// Why a calibration error (paper eqs. 6–8) cannot be predicted or
/// simulated (docs/method.md §3.9). Never a NaN result.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationErrorError {
    /// The error model does not validate.
    #[error("invalid error model: {0}")]
    Model(#[from] ModelError),
    /// The model has a systematic part but a seen marker has no normal
    /// (θ, φ need it, docs/method.md §2).
    #[error("marker {0:?} has no normal, needed for θ, φ of the model's systematic error")]
    MissingNormal(String),
    /// Fewer than [`MIN_POSES`] poses (docs/method.md §3.3).
    #[error("a calibration error needs at least {MIN_POSES} poses, got {0}")]
    TooFewPoses(usize),
    /// The visibility masks are not one per pose.
    #[error("visibility: {got} masks for {expected} poses")]
    MaskCount {
        /// Poses given.
        expected: usize,
        /// Masks given.
        got: usize,
    },
    /// A pose's mask is not one entry per tool marker.
    #[error("visibility of pose {pose}: {got} entries for {expected} markers")]
    MaskLength {
        /// The pose at fault.
        pose: usize,
        /// Tool markers.
        expected: usize,
        /// Entries given.
        got: usize,
    },
    /// A pose has fewer than three seen markers (docs/method.md §3.1).
    #[error("pose {pose}: {seen} markers seen, a registration needs at least 3")]
    TooFewSeen {
        /// The pose at fault.
        pose: usize,
        /// Markers seen in it.
        seen: usize,
    },
    /// A pose's seen markers are collinear (or non-finite), so its
    /// registration, and its first-order maps (docs/method.md §6), are not determined.
    #[error("pose {pose}: {source}")]
    Geometry {
        /// The pose at fault.
        pose: usize,
        /// Why the maps cannot be built.
        source: FirstOrderError,
    },
    /// The pivot system of the given poses is refused (docs/method.md §3.3):
    /// too few, non-finite, not rotations, or degenerate (too little rotation).
    #[error("pivot system of the given poses: {0}")]
    Pivot(PivotError),
    /// `AᵀA` of the pivot system is not numerically positive definite
    /// (a degenerate pivot that [`pivot_calibration`] did not catch).
    #[error("pivot system of the given poses: AᵀA is not positive definite")]
    SingularNormalMatrix,
    /// Fewer than two Monte-Carlo samples (a covariance needs two).
    #[error("the Monte-Carlo needs at least 2 samples, got {0}")]
    TooFewSamples(usize),
    /// A simulated frame could not be registered (docs/method.md §3.1).
    #[error("registration of a simulated frame failed: {0}")]
    SimulatedRegistration(RegistrationError),
    /// A simulated calibration was refused (docs/method.md §3.3).
    #[error("simulated pivot calibration failed: {0}")]
    SimulatedPivot(PivotError),
}

/// The first-order calibration error of [`predict_calibration_error`]
/// (docs/method.md §3.9; paper eqs. 6–8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictedCalibrationError {
    /// `p`, the tip the noise-free poses calibrate to (tool frame), mm: where
    /// the maps are evaluated.
    pub tip_mm: Vec3,
    /// `q`, the divot the noise-free poses calibrate to (tracker frame), mm.
    pub divot_mm: Vec3,
    /// `E[p̂ − p]` from the systematic part `f`, tool frame, mm.
    pub bias_mm: Vec3,
    /// `Cov(p̂)` from the random part, tool frame, mm².
    pub covariance_mm2: Mat3,
    /// `sqrt(|bias|² + tr C)`: the predicted RMS of `E_cal` (paper eq. 8), mm.
    pub rms_mm: f64,
    /// `E[q̂ − q]`, tracker frame, mm.
    pub divot_bias_mm: Vec3,
    /// `Cov(q̂)`, tracker frame, mm².
    pub divot_covariance_mm2: Mat3,
    /// `sqrt(|divot bias|² + tr C_q)`, mm.
    pub divot_rms_mm: f64,
}

/// The Monte-Carlo calibration error of [`monte_carlo_calibration_error`]
/// (docs/method.md §3.9; paper eqs. 6–8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonteCarloCalibrationError {
    /// `p_true`, the tip the noise-free poses calibrate to (tool frame), mm.
    pub tip_mm: Vec3,
    /// `q_true`, the divot the noise-free poses calibrate to (tracker frame), mm.
    pub divot_mm: Vec3,
    /// Mean of `p̂ − p_true` over the samples, tool frame, mm.
    pub bias_mm: Vec3,
    /// Sample covariance of `p̂` (divisor `samples − 1`), tool frame, mm².
    pub covariance_mm2: Mat3,
    /// `sqrt(mean |p̂ − p_true|²)`, the RMS of `E_cal` (paper eq. 8), mm.
    pub rms_mm: f64,
    /// Mean of `q̂ − q_true`, tracker frame, mm.
    pub divot_bias_mm: Vec3,
    /// Sample covariance of `q̂`, tracker frame, mm².
    pub divot_covariance_mm2: Mat3,
    /// `sqrt(mean |q̂ − q_true|²)`, mm.
    pub divot_rms_mm: f64,
    /// Number of simulated calibrations.
    pub samples: usize,
    /// The seed they were drawn from.
    pub seed: u64,
}

/// A validated recording: the true calibration and each pose's registration maps.
struct Recording {
    tip: Vec3,
    divot: Vec3,
    /// First-order maps of each pose's registration of its seen markers (docs/method.md §6).
    maps: Vec<FirstOrder>,
}

/// Checks the inputs (model, pose count, mask shapes, the pivot system, then
/// each pose) and calibrates the noise-free poses (docs/method.md §3.3).
fn prepare(
    tool: &Tool,
    poses: &[Rigid],
    visible: Option<&[Vec<bool>]>,
    model: &ErrorModel,
) -> Result<Recording, CalibrationErrorError> {
    model.validate()?;
    if poses.len() < MIN_POSES {
        return Err(CalibrationErrorError::TooFewPoses(poses.len()));
    }
    let m = tool.markers.len();
    if let Some(v) = visible {
        if v.len() != poses.len() {
            return Err(CalibrationErrorError::MaskCount { expected: poses.len(), got: v.len() });
        }
        if let Some((pose, mask)) = v.iter().enumerate().find(|(_, mask)| mask.len() != m) {
            return Err(CalibrationErrorError::MaskLength { pose, expected: m, got: mask.len() });
        }
    }
    let truth = pivot_calibration(poses).map_err(CalibrationErrorError::Pivot)?;
    let all = vec![true; m];
    let positions = tool.positions();
    let mut maps = Vec::with_capacity(poses.len());
    for (i, pose) in poses.iter().enumerate() {
        let mask = visible.map_or(all.as_slice(), |v| v[i].as_slice());
        let seen = mask.iter().filter(|s| **s).count();
        if seen < 3 {
            return Err(CalibrationErrorError::TooFewSeen { pose: i, seen });
        }
        let fo = FirstOrder::with_visible(&positions, mask, &pose.rotation)
            .map_err(|source| CalibrationErrorError::Geometry { pose: i, source })?;
        if model.systematic.is_some()
            && let Some(&k) = fo.indices().iter().find(|&&k| tool.markers[k].normal.is_none())
        {
            return Err(CalibrationErrorError::MissingNormal(tool.markers[k].id.clone()));
        }
        maps.push(fo);
    }
    Ok(Recording { tip: truth.tip, divot: truth.divot, maps })
}

/// The systematic FLE `f(θ, φ)` of tool marker `k` at `pose` (θ, φ from
/// `R n_k`, docs/method.md §2); zero without a systematic part.
fn systematic_fle(tool: &Tool, model: &ErrorModel, pose: &Rigid, k: usize) -> Vec3 {
    match (&model.systematic, &tool.markers[k].normal) {
        (Some(s), Some(n)) => {
            let (theta, phi) = theta_phi_deg(&pose.rotate(n));
            s.eval(theta, phi)
        }
        _ => Vec3::zeros(),
    }
}

/// First-order calibration error of one pivot recording (docs/method.md §3.9;
/// paper §5.2.2–5.2.3, eqs. 6–8): the bias, covariance and RMS of the tip `p`
/// (tool frame) and the divot `q` (tracker frame) of the algebraic pivot
/// calibration `[R_i | −I]·[p; q] = −T_i` (eq. 7) when the markers of the
/// true `poses` err as `model` says.
///
/// * `poses`: tool-to-tracker transforms `x = R_i p + T_i`, taken as the
///   truth; `p` and `q` are their noise-free calibration (reported as
///   `tip_mm`, `divot_mm`), so the tool needs no tip.
/// * `visible`: per pose, the markers seen (one entry per tool marker);
///   `None` is all seen.
///
/// Each pose's registration moves the tip point by `u_i = Σ_k C_ik e_ik`
/// (the TRE map at `p`, docs/method.md §6); with the pose residuals
/// `ρ_i = q − R_i p − T_i` its rotation `ω_i` enters too, so that
/// `δ[p; q] = (AᵀA)⁻¹ Σ_ik D_ik e_ik` exactly to first order. The bias comes
/// from `f`, the covariance from `Σ`.
///
/// Errors: an invalid model; fewer than [`MIN_POSES`] poses; masks not one
/// per pose and marker; a pose with fewer than 3 seen markers or collinear
/// seen markers; a seen marker without a normal when the model has a
/// systematic part; a pivot system that [`pivot_calibration`] refuses
/// (non-finite, not rotations, degenerate).
pub fn predict_calibration_error(
    tool: &Tool,
    poses: &[Rigid],
    visible: Option<&[Vec<bool>]>,
    model: &ErrorModel,
) -> Result<PredictedCalibrationError, CalibrationErrorError> {
    let rec = prepare(tool, poses, visible, model)?;
    let sigma = model.random.as_ref().map_or_else(Mat3::zeros, |r| r.covariance());
    let (mut ata, mut lin, mut quad) = (Matrix6::zeros(), Vector6::zeros(), Matrix6::zeros());
    let mut d = Mat63::zeros();
    for (i, (pose, fo)) in poses.iter().zip(&rec.maps).enumerate() {
        let rt = pose.rotation.transpose();
        // A_iᵀA_i = [R_iᵀR_i, −R_iᵀ; −R_i, I].
        let mut a = SMatrix::<f64, 3, 6>::zeros();
        a.fixed_view_mut::<3, 3>(0, 0).copy_from(&pose.rotation);
        a.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-Mat3::identity()));
        ata += a.transpose() * a;
        // δA_iᵀ ρ_i = [R_iᵀ [ρ_i]× ω_i; 0], ω_i = M_i⁻¹ Σ_k [r_ik]× e_ik.
        let rho = rec.divot - pose.apply(&rec.tip);
        let m_inv = fo
            .moment()
            .try_inverse()
            .ok_or(CalibrationErrorError::Geometry { pose: i, source: FirstOrderError::Degenerate })?;
        let residual = rt * skew(&rho) * m_inv;
        let c = fo.tre_maps(&rec.tip);
        for (j, &k) in fo.indices().iter().enumerate() {
            // D_ik = [−R_iᵀ C_ik + R_iᵀ [ρ_i]× M_i⁻¹ [r_ik]×; C_ik] = −A_iᵀ C_ik + δA part.
            let top = -rt * c[j] + residual * skew(&fo.centred()[j]);
            d.fixed_view_mut::<3, 3>(0, 0).copy_from(&top);
            d.fixed_view_mut::<3, 3>(3, 0).copy_from(&c[j]);
            if model.systematic.is_some() {
                lin += d * systematic_fle(tool, model, pose, k);
            }
            quad += d * sigma * d.transpose();
        }
    }
    let inv = ata.cholesky().ok_or(CalibrationErrorError::SingularNormalMatrix)?.inverse();
    let bias = inv * lin;
    let cov = inv * quad * inv;
    let block = |r: usize| symmetrise(&cov.fixed_view::<3, 3>(r, r).into_owned());
    let (bias_mm, divot_bias_mm) = (bias.fixed_rows::<3>(0).into_owned(), bias.fixed_rows::<3>(3).into_owned());
    let (covariance_mm2, divot_covariance_mm2) = (block(0), block(3));
    Ok(PredictedCalibrationError {
        tip_mm: rec.tip,
        divot_mm: rec.divot,
        bias_mm,
        covariance_mm2,
        rms_mm: (bias_mm.norm_squared() + covariance_mm2.trace()).sqrt(),
        divot_bias_mm,
        divot_covariance_mm2,
        divot_rms_mm: (divot_bias_mm.norm_squared() + divot_covariance_mm2.trace()).sqrt(),
    })
}

/// One pose prepared for the Monte-Carlo: the registration sums of its
/// noise-free measured markers (as in [`crate::sim::calibration`]).
struct Frame {
    /// `(k, p_k − p̄)` for each seen marker `k`, `p̄` their tool-frame centroid.
    centred: Vec<(usize, Vec3)>,
    /// `p̄`.
    origin: Vec3,
    /// `H₀ = Σ_k (p_k − p̄) b_kᵀ`, `b_k = R p_k + f_k` (relative to `T`).
    h_base: Mat3,
    /// `T + mean_k b_k`, the noise-free measured centroid.
    mean_base: Vec3,
}

/// Seeded Monte-Carlo of the calibration error of one pivot recording
/// (docs/method.md §3.9; paper §5.2.2–5.2.3, eqs. 6–8), the check of
/// [`predict_calibration_error`] with the same inputs: `samples` times,
/// perturb every seen marker of every pose with `f(θ, φ) + L z`
/// (`L Lᵀ = Σ`, θ, φ from `R_i n_k`), register each frame's seen markers to
/// the tool geometry (docs/method.md §3.1, [`rotation_near`] on the
/// cross-covariance), calibrate the registered poses with [`pivot_tip`]
/// (§3.3) and record `p̂ − p_true`, `q̂ − q_true`, where `p_true`, `q_true`
/// are the calibration of the noise-free `poses`.
///
/// Bit-for-bit reproducible from the inputs and `seed` for any rayon thread
/// count: samples run in chunks of [`SAMPLES_PER_CHUNK`], chunk `c` on its own
/// ChaCha8 stream ([`crate::sim::parallel`]), and the statistics are reduced
/// in sample order. Each sample draws `3 × markers` standard normals per pose,
/// seen or not, so that masks do not shift the streams.
///
/// Errors: those of [`predict_calibration_error`], fewer than 2 samples, and
/// a simulated frame or calibration that is refused.
pub fn monte_carlo_calibration_error(
    tool: &Tool,
    poses: &[Rigid],
    visible: Option<&[Vec<bool>]>,
    model: &ErrorModel,
    samples: usize,
    seed: u64,
) -> Result<MonteCarloCalibrationError, CalibrationErrorError> {
    let rec = prepare(tool, poses, visible, model)?;
    if samples < 2 {
        return Err(CalibrationErrorError::TooFewSamples(samples));
    }
    let factor = model.random.as_ref().map_or_else(Mat3::zeros, |r| r.factor());
    let frames: Vec<Frame> = poses
        .iter()
        .zip(&rec.maps)
        .map(|(pose, fo)| {
            let origin = fo.centroid_tool();
            let centred: Vec<(usize, Vec3)> =
                fo.indices().iter().map(|&k| (k, tool.markers[k].position - origin)).collect();
            let (mut h_base, mut sum) = (Mat3::zeros(), Vec3::zeros());
            for &(k, p) in &centred {
                let b = pose.rotate(&tool.markers[k].position) + systematic_fle(tool, model, pose, k);
                h_base += p * b.transpose();
                sum += b;
            }
            Frame { mean_base: pose.translation + sum / centred.len() as f64, centred, origin, h_base }
        })
        .collect();
    let per_pose = 3 * tool.markers.len();
    let chunks = run_chunks(samples, SAMPLES_PER_CHUNK, seed, None, |chunk| {
        let mut rng = chunk.rng();
        let mut z = vec![0.0; per_pose * poses.len()];
        let mut registered = Vec::with_capacity(poses.len());
        chunk
            .items
            .clone()
            .map(|_| {
                fill_standard_normal(&mut rng, &mut z);
                registered.clear();
                for ((frame, pose), z) in frames.iter().zip(poses).zip(z.chunks_exact(per_pose)) {
                    let (mut pz, mut z_sum) = (Mat3::zeros(), Vec3::zeros());
                    for &(k, p) in &frame.centred {
                        let zk = Vec3::new(z[3 * k], z[3 * k + 1], z[3 * k + 2]);
                        pz += p * zk.transpose();
                        z_sum += zk;
                    }
                    // H = H₀ + Σ_k (p_k − p̄)(L z_k)ᵀ and x̄ = x̄₀ + L z̄ (docs/method.md §3.1).
                    let h = frame.h_base + pz * factor.transpose();
                    let mean = frame.mean_base + factor * (z_sum / frame.centred.len() as f64);
                    let rotation =
                        rotation_near(&h, &pose.rotation).map_err(CalibrationErrorError::SimulatedRegistration)?;
                    registered.push(Rigid { rotation, translation: mean - rotation * frame.origin });
                }
                let cal = pivot_tip(&registered).map_err(CalibrationErrorError::SimulatedPivot)?;
                let (dp, dq) = (cal.tip - rec.tip, cal.divot - rec.divot);
                Ok([dp.x, dp.y, dp.z, dq.x, dq.y, dq.z])
            })
            .collect::<Result<Vec<[f64; 6]>, CalibrationErrorError>>()
    })
    .expect("no progress callback, so the run cannot be cancelled");
    let mut errors = Vec::with_capacity(samples);
    for chunk in chunks {
        errors.extend(chunk?);
    }
    let n = errors.len() as f64;
    let mean: Vector6<f64> = errors.iter().map(|e| Vector6::from_row_slice(e)).sum::<Vector6<f64>>() / n;
    let (mut scatter, mut sum_sq) = (Matrix6::zeros(), Vector6::zeros());
    for e in &errors {
        let e = Vector6::from_row_slice(e);
        let d = e - mean;
        scatter += d * d.transpose();
        sum_sq += e.component_mul(&e);
    }
    let cov = scatter / (n - 1.0);
    let block = |r: usize| symmetrise(&cov.fixed_view::<3, 3>(r, r).into_owned());
    let rms = |r: usize| (sum_sq.fixed_rows::<3>(r).sum() / n).sqrt();
    Ok(MonteCarloCalibrationError {
        tip_mm: rec.tip,
        divot_mm: rec.divot,
        bias_mm: mean.fixed_rows::<3>(0).into_owned(),
        covariance_mm2: block(0),
        rms_mm: rms(0),
        divot_bias_mm: mean.fixed_rows::<3>(3).into_owned(),
        divot_covariance_mm2: block(3),
        divot_rms_mm: rms(3),
        samples,
        seed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{rot_x, rot_y, rot_z};
    use crate::model::{AxisCoefficients, Systematic};
    use crate::sim::reproduce::canonical_body;
    use crate::synth::{DEFAULT_DIVOT, POINTER_SWEEP_FRAMES, is_visible, pivot_sweep};
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::time::Instant;

    /// `(x, y, z)` with `d` decimals, for the printed figures.
    fn show(v: &Vec3, d: usize) -> String {
        format!("({:.d$}, {:.d$}, {:.d$})", v.x, v.y, v.z)
    }

    fn pointer() -> Tool {
        canonical_body("standard-pointer").unwrap()
    }

    /// `count` poses evenly spaced over a pivot sweep of `frames` frames
    /// about the pointer's tip (docs/method.md §5).
    fn sweep_poses(tip: &Vec3, frames: usize, count: usize, seed: u64) -> Vec<Rigid> {
        let sweep = pivot_sweep(tip, &Vec3::from(DEFAULT_DIVOT), frames, 30.0, seed).unwrap().poses;
        let step = frames / count;
        (0..count).map(|j| sweep[j * step]).collect()
    }

    fn pointer_poses(count: usize) -> Vec<Rigid> {
        sweep_poses(&pointer().tip.unwrap(), POINTER_SWEEP_FRAMES, count, 1)
    }

    /// The paper's model with its systematic coefficients scaled by `s`.
    fn scaled_systematic(s: f64, random: bool) -> ErrorModel {
        let mut m = ErrorModel::paper_table3();
        let c = &mut m.systematic.as_mut().unwrap().coefficients;
        for v in c.x.iter_mut().chain(c.y.iter_mut()).chain(c.z.iter_mut()) {
            *v *= s;
        }
        if !random {
            m.random = None;
        }
        m
    }

    /// Relative standard error of a covariance trace estimated from `n`
    /// samples of a normal vector with covariance `c`.
    ///
    /// Derivation: with `d_j = x_j − x̄`, `tr Ĉ = Σ_j |d_j|² / (n − 1)`. In the
    /// eigenbasis of `C` (eigenvalues `λ_a`) the `(n − 1)·Ĉ_aa / λ_a` are
    /// independent χ²_(n−1), of variance `2 (n − 1)`, so
    /// `Var(tr Ĉ) = 2 Σ_a λ_a² / (n − 1) = 2 tr(C²) / (n − 1)` and the
    /// relative standard error is `sqrt(2 tr(C²) / (n − 1)) / tr C`, at most
    /// `sqrt(2 / (n − 1))` (all variance on one axis). The calibration error
    /// is linear in the normal marker noise to first order, hence normal.
    fn trace_relative_se(c: &Mat3, n: usize) -> f64 {
        (2.0 * (c * c).trace() / (n - 1) as f64).sqrt() / c.trace()
    }

    /// Checks a Monte-Carlo against the first-order prediction: each bias
    /// component within `rel_bias · |bias| + 4 standard errors` (the standard
    /// error of a mean of `n` samples, `sqrt(C_kk / n)`), the trace within
    /// `4 · trace_relative_se` plus `rel_trace` for the first-order
    /// approximation. Returns (bias difference / |bias|, trace ratio − 1).
    fn agree(
        fo: (&Vec3, &Mat3),
        mc: (&Vec3, &Mat3),
        n: usize,
        rel_bias: f64,
        rel_trace: f64,
        what: &str,
    ) -> (f64, f64) {
        let (b, c) = fo;
        let (mb, mcov) = mc;
        for k in 0..3 {
            let se = (c[(k, k)] / n as f64).sqrt();
            let tol = rel_bias * b.norm() + 4.0 * se;
            assert!((mb[k] - b[k]).abs() <= tol, "{what}: bias[{k}] MC {} vs first order {} (tol {tol})", mb[k], b[k]);
        }
        let ratio = mcov.trace() / c.trace();
        let tol = 4.0 * trace_relative_se(c, n) + rel_trace;
        assert!((ratio - 1.0).abs() <= tol, "{what}: trace ratio {ratio} (tol {tol})");
        ((mb - b).norm() / b.norm().max(f64::MIN_POSITIVE), ratio - 1.0)
    }

    #[test]
    fn first_order_matches_monte_carlo_on_the_standard_pointer() {
        // (a) The paper's model on the standard pointer, 40 poses of the sweep.
        // All six IREDs share a normal, so f is common to a frame's markers: a
        // translation that registration absorbs exactly, and its bias is exact
        // to first order. What separates the two is second order in the random
        // part (docs/method.md §3.9): the rotation noise of the registered poses
        // correlates with their tip-point errors (errors in variables) and
        // pulls the tip towards the markers. Measured with 100 000 samples:
        // +1.23e-3 mm along the tip axis, 7 standard errors, the same with the
        // random part alone; 0.8 % of |bias|, hence the 2 % allowance.
        let tool = pointer();
        let poses = pointer_poses(40);
        let model = ErrorModel::paper_table3();
        let n = 20_000;
        let t0 = Instant::now();
        let fo = predict_calibration_error(&tool, &poses, None, &model).unwrap();
        let t_fo = t0.elapsed();
        let t0 = Instant::now();
        let mc = monte_carlo_calibration_error(&tool, &poses, None, &model, n, 7).unwrap();
        let t_mc = t0.elapsed();
        assert!((fo.tip_mm - tool.tip.unwrap()).norm() < 1e-9 && (mc.tip_mm - fo.tip_mm).norm() < 1e-9);
        let (db, dt) =
            agree((&fo.bias_mm, &fo.covariance_mm2), (&mc.bias_mm, &mc.covariance_mm2), n, 0.02, 0.01, "tip");
        let (dbq, dtq) = agree(
            (&fo.divot_bias_mm, &fo.divot_covariance_mm2),
            (&mc.divot_bias_mm, &mc.divot_covariance_mm2),
            n,
            0.02,
            0.01,
            "divot",
        );
        let rms_ratio = mc.rms_mm / fo.rms_mm;
        assert!((rms_ratio - 1.0).abs() < 0.02, "RMS {} vs {}", mc.rms_mm, fo.rms_mm);
        eprintln!(
            "pointer, 40 poses, {n} samples: first order bias {} rms {:.5} mm (tr C {:.3e}), {:?}; MC bias {} \
             rms {:.5} mm (tr C {:.3e}), {:?}; |Δbias|/|bias| {db:.4}, tr ratio − 1 {dt:+.4} (trace SE {:.4}); \
             divot |Δbias|/|bias| {dbq:.4}, tr ratio − 1 {dtq:+.4}",
            show(&fo.bias_mm, 5),
            fo.rms_mm,
            fo.covariance_mm2.trace(),
            t_fo,
            show(&mc.bias_mm, 5),
            mc.rms_mm,
            mc.covariance_mm2.trace(),
            t_mc,
            trace_relative_se(&fo.covariance_mm2, n),
        );
    }

    #[test]
    fn first_order_matches_monte_carlo_on_the_composite_body_with_visibility() {
        // The composite body's 22 IREDs face many ways, so f differs across a
        // frame's markers and rotates the registration; the 70° visibility
        // cone of docs/method.md §5 hides some in every frame.
        let tool = canonical_body("composite").unwrap();
        let tip = tool.tip.unwrap();
        let poses = sweep_poses(&tip, 5530, 30, 2);
        let visible: Vec<Vec<bool>> = poses
            .iter()
            .map(|pose| {
                tool.markers
                    .iter()
                    .map(|m| is_visible(&pose.apply(&m.position), &pose.rotate(&m.normal.unwrap()), 70.0))
                    .collect()
            })
            .collect();
        assert!(visible.iter().any(|v| v.iter().any(|s| !s)));
        let model = ErrorModel::paper_table3();
        let n = 4_000;
        let fo = predict_calibration_error(&tool, &poses, Some(&visible), &model).unwrap();
        let mc = monte_carlo_calibration_error(&tool, &poses, Some(&visible), &model, n, 11).unwrap();
        let (db, dt) =
            agree((&fo.bias_mm, &fo.covariance_mm2), (&mc.bias_mm, &mc.covariance_mm2), n, 0.03, 0.01, "composite");
        eprintln!(
            "composite, 30 poses, cone 70°, {n} samples: first order bias {} rms {:.5}; MC bias {} rms {:.5}; \
             |Δbias|/|bias| {db:.4}, tr ratio − 1 {dt:+.4}",
            show(&fo.bias_mm, 5),
            fo.rms_mm,
            show(&mc.bias_mm, 5),
            mc.rms_mm
        );
    }

    #[test]
    fn first_order_is_the_derivative_even_for_inconsistent_poses() {
        // A noise-free model with a small systematic part makes every
        // Monte-Carlo sample the same exact calibration error, which the first
        // order must match up to second-order terms, of relative size
        // f / marker spread ~ 1e-5. The poses are moved off the pivot by up to
        // 1.5 mm per axis, so the residual term R_iᵀ[ρ_i]× ω_i (docs/method.md
        // §3.9) matters: measured, 3.2e-5 relative with it, 4.5e-3 without.
        // The bumpy collar: its IREDs face different ways, so the systematic
        // errors of a frame differ (not a translation).
        let tool = canonical_body("collar-bumpy").unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let poses: Vec<Rigid> = sweep_poses(&Vec3::new(10.0, -140.0, 20.0), 3000, 40, 3)
            .into_iter()
            .map(|mut p| {
                p.translation +=
                    Vec3::new(rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5));
                p
            })
            .collect();
        let model = scaled_systematic(0.01, false);
        let fo = predict_calibration_error(&tool, &poses, None, &model).unwrap();
        let mc = monte_carlo_calibration_error(&tool, &poses, None, &model, 2, 1).unwrap();
        let rel = (mc.bias_mm - fo.bias_mm).norm() / fo.bias_mm.norm();
        let rel_q = (mc.divot_bias_mm - fo.divot_bias_mm).norm() / fo.divot_bias_mm.norm();
        eprintln!(
            "inconsistent poses: exact {} vs first order {}: rel {rel:.2e}, divot {rel_q:.2e}",
            show(&mc.bias_mm, 7),
            show(&fo.bias_mm, 7)
        );
        assert!(rel < 1e-3 && rel_q < 1e-3, "{rel} {rel_q}");
        assert_eq!(fo.covariance_mm2, Mat3::zeros());
        assert!(mc.covariance_mm2.abs().max() == 0.0, "{}", mc.covariance_mm2);
    }

    fn arb_spd() -> impl Strategy<Value = Mat3> {
        (-180.0..180.0f64, -90.0..90.0f64, -180.0..180.0f64, 0.005..0.2f64, 0.005..0.2f64, 0.005..0.2f64).prop_map(
            |(a, b, c, x, y, z)| {
                let q = rot_z(a) * rot_y(b) * rot_x(c);
                q * Mat3::from_diagonal(&Vec3::new(x * x, y * y, z * z)) * q.transpose()
            },
        )
    }

    /// Masks hiding up to two of the pointer's six IREDs per pose (any four
    /// are not collinear; three can be: P1, P3, P5).
    fn arb_masks(n: usize) -> impl Strategy<Value = Vec<Vec<bool>>> {
        prop::collection::vec((0..6usize, 0..7usize), n)
            .prop_map(|hide| hide.iter().map(|&(a, b)| (0..6).map(|k| k != a && k != b).collect()).collect())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn random_only_has_no_bias_and_scales_with_sigma_squared(
            sigma in arb_spd(),
            s in 0.1..10.0f64,
            count in 3..30usize,
            masks in arb_masks(30),
        ) {
            // (b) No systematic part (absent, or all coefficients zero) → zero
            // bias; Σ → s²Σ gives C → s²C.
            let tool = pointer();
            let poses: Vec<Rigid> = pointer_poses(30).into_iter().take(count).collect();
            let masks = &masks[..count];
            let absent = ErrorModel { random: Some(crate::model::RandomPart::normal(sigma)), systematic: None, ..ErrorModel::paper_table3() };
            let mut zero = ErrorModel::paper_table3();
            zero.random = absent.random.clone();
            let terms = zero.systematic.as_ref().unwrap().terms.clone();
            let zeros = vec![0.0; terms.len()];
            zero.systematic = Some(Systematic::new(terms, AxisCoefficients { x: zeros.clone(), y: zeros.clone(), z: zeros }, crate::model::Domain::paper()));
            let scaled = ErrorModel { random: Some(crate::model::RandomPart::normal(sigma * (s * s))), ..absent.clone() };
            let a = predict_calibration_error(&tool, &poses, Some(masks), &absent).unwrap();
            let z = predict_calibration_error(&tool, &poses, Some(masks), &zero).unwrap();
            let b = predict_calibration_error(&tool, &poses, Some(masks), &scaled).unwrap();
            prop_assert_eq!(a.bias_mm, Vec3::zeros());
            prop_assert_eq!(a.divot_bias_mm, Vec3::zeros());
            prop_assert_eq!(z.bias_mm, Vec3::zeros());
            prop_assert_eq!(z.covariance_mm2, a.covariance_mm2);
            let tol = 1e-10 * s * s * a.covariance_mm2.abs().max();
            prop_assert!((b.covariance_mm2 - a.covariance_mm2 * (s * s)).abs().max() <= tol);
            prop_assert!((b.divot_covariance_mm2 - a.divot_covariance_mm2 * (s * s)).abs().max() <= 1e-10 * s * s * a.divot_covariance_mm2.abs().max());
            prop_assert!((b.rms_mm - a.rms_mm * s).abs() <= 1e-10 * b.rms_mm);
            prop_assert!(a.covariance_mm2.symmetric_eigenvalues().min() >= -1e-12 * a.covariance_mm2.abs().max());
        }

        #[test]
        fn isotropic_random_only_is_invariant_under_a_change_of_tracker_frame(
            a in -180.0..180.0f64, b in -90.0..90.0f64, c in -180.0..180.0f64,
            t in (-500.0..500.0f64, -500.0..500.0f64, -500.0..500.0f64),
            masks in arb_masks(20),
            offsets in prop::collection::vec((-2.0..2.0f64, -2.0..2.0f64, -2.0..2.0f64), 20),
        ) {
            // (c) With Σ = σ²I the noise looks the same from any tracker frame:
            // poses G·(R_i, T_i) give the same tip error (tool frame), and the
            // divot's error rotated by G. Off-pivot poses exercise the residual term.
            let tool = pointer();
            let poses: Vec<Rigid> = pointer_poses(20)
                .into_iter()
                .zip(&offsets)
                .map(|(mut p, &(x, y, z))| { p.translation += Vec3::new(x, y, z); p })
                .collect();
            let g = Rigid { rotation: rot_z(a) * rot_y(b) * rot_x(c), translation: Vec3::new(t.0, t.1, t.2) };
            let moved: Vec<Rigid> = poses.iter().map(|p| g.compose(p)).collect();
            let model = ErrorModel::independent(Vec3::repeat(0.1));
            let p = predict_calibration_error(&tool, &poses, Some(&masks), &model).unwrap();
            let q = predict_calibration_error(&tool, &moved, Some(&masks), &model).unwrap();
            let close = |x: &Mat3, y: &Mat3| (x - y).abs().max() <= 1e-9 * x.abs().max();
            prop_assert!((p.tip_mm - q.tip_mm).norm() < 1e-9);
            prop_assert!((g.apply(&p.divot_mm) - q.divot_mm).norm() < 1e-9);
            prop_assert!(close(&p.covariance_mm2, &q.covariance_mm2), "{} vs {}", p.covariance_mm2, q.covariance_mm2);
            let r = g.rotation;
            prop_assert!(close(&(r * p.divot_covariance_mm2 * r.transpose()), &q.divot_covariance_mm2));
            prop_assert!((p.rms_mm - q.rms_mm).abs() <= 1e-9 * p.rms_mm);
        }
    }

    /// Every number of a Monte-Carlo result, as bits.
    fn bits(r: &MonteCarloCalibrationError) -> Vec<u64> {
        [r.tip_mm, r.divot_mm, r.bias_mm, r.divot_bias_mm]
            .iter()
            .flat_map(|v| v.iter().copied().collect::<Vec<_>>())
            .chain(r.covariance_mm2.iter().copied())
            .chain(r.divot_covariance_mm2.iter().copied())
            .chain([r.rms_mm, r.divot_rms_mm])
            .map(f64::to_bits)
            .collect()
    }

    #[test]
    fn monte_carlo_is_reproducible_for_any_thread_count() {
        // (d) Same seed → the same bytes, on 1 and 2 threads; another seed differs.
        let tool = pointer();
        let poses = pointer_poses(25);
        let masks: Vec<Vec<bool>> = (0..25).map(|i| (0..6).map(|k| k != i % 6).collect()).collect();
        let model = ErrorModel::paper_table3();
        // 203 samples: 12 full chunks and a short one.
        let run = |threads: usize, seed: u64| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| monte_carlo_calibration_error(&tool, &poses, Some(&masks), &model, 203, seed).unwrap())
        };
        let one = run(1, 42);
        let two = run(2, 42);
        assert_eq!(bits(&one), bits(&two));
        assert_eq!(bits(&one), bits(&run(2, 42)));
        assert_eq!((one.samples, one.seed), (203, 42));
        assert_ne!(bits(&one), bits(&run(2, 43)));
    }

    #[test]
    fn refuses_what_it_cannot_predict() {
        let tool = pointer();
        let poses = pointer_poses(10);
        let model = ErrorModel::paper_table3();
        let predict = |poses: &[Rigid], visible: Option<&[Vec<bool>]>, model: &ErrorModel| {
            predict_calibration_error(&tool, poses, visible, model).map(|_| ())
        };
        assert_eq!(predict(&poses[..2], None, &model), Err(CalibrationErrorError::TooFewPoses(2)));
        let all = vec![vec![true; 6]; 10];
        assert_eq!(
            predict(&poses, Some(&all[..9]), &model),
            Err(CalibrationErrorError::MaskCount { expected: 10, got: 9 })
        );
        let mut short = all.clone();
        short[4].pop();
        assert_eq!(
            predict(&poses, Some(&short), &model),
            Err(CalibrationErrorError::MaskLength { pose: 4, expected: 6, got: 5 })
        );
        let mut two = all.clone();
        two[3] = vec![true, true, false, false, false, false];
        assert_eq!(predict(&poses, Some(&two), &model), Err(CalibrationErrorError::TooFewSeen { pose: 3, seen: 2 }));
        // P1, P3, P5 lie on one line.
        let mut line = all.clone();
        line[5] = vec![true, false, true, false, true, false];
        assert!(matches!(predict(&poses, Some(&line), &model), Err(CalibrationErrorError::Geometry { pose: 5, .. })));
        let mut no_normal = tool.clone();
        no_normal.markers[2].normal = None;
        assert_eq!(
            predict_calibration_error(&no_normal, &poses, None, &model).map(|_| ()),
            Err(CalibrationErrorError::MissingNormal("P3".into()))
        );
        // Without a systematic part no normal is needed; nor is a tip.
        no_normal.tip = None;
        assert!(
            predict_calibration_error(&no_normal, &poses, None, &ErrorModel::independent(Vec3::repeat(0.1))).is_ok()
        );
        // Unseen, the marker without a normal does not matter.
        let mut hide = all.clone();
        for m in &mut hide {
            m[2] = false;
        }
        assert!(predict_calibration_error(&no_normal, &poses, Some(&hide), &model).is_ok());
        // Rotations about one axis only: the tip along it is not determined.
        let one_axis: Vec<Rigid> = (0..10)
            .map(|i| Rigid { rotation: rot_z(10.0 * i as f64), translation: Vec3::new(0.0, 0.0, -2000.0) })
            .collect();
        assert!(matches!(
            predict(&one_axis, None, &model),
            Err(CalibrationErrorError::Pivot(PivotError::Degenerate { .. }))
        ));
        let mut bad = model.clone();
        bad.random = Some(crate::model::RandomPart::normal(-Mat3::identity()));
        assert!(matches!(predict(&poses, None, &bad), Err(CalibrationErrorError::Model(_))));
        assert_eq!(
            monte_carlo_calibration_error(&tool, &poses, None, &model, 1, 0).map(|_| ()),
            Err(CalibrationErrorError::TooFewSamples(1))
        );
    }

    #[test]
    fn predicts_a_long_recording_quickly() {
        // 1151 poses with 4–6 of the pointer's IREDs seen: the size of a real
        // recording. Prints the time of one prediction (no timed assertion).
        let tool = pointer();
        let poses = sweep_poses(&tool.tip.unwrap(), POINTER_SWEEP_FRAMES, 1151, 4);
        let masks: Vec<Vec<bool>> =
            (0..poses.len()).map(|i| (0..6).map(|k| k != i % 7 && k != (i / 7) % 9).collect()).collect();
        let model = ErrorModel::paper_table3();
        let t0 = Instant::now();
        let reps = 20;
        let mut last = None;
        for _ in 0..reps {
            last = Some(predict_calibration_error(&tool, &poses, Some(&masks), &model).unwrap());
        }
        let r = last.unwrap();
        eprintln!(
            "1151 poses × 4–6 markers: {:?} per prediction; rms {:.5} mm, bias {}",
            t0.elapsed() / reps,
            r.rms_mm,
            show(&r.bias_mm, 5)
        );
        assert!(r.rms_mm.is_finite() && r.rms_mm > 0.0);
    }
}
