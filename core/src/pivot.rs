//! Pivot calibration (paper §5.2.2, eq. 6–7; docs/method.md §3.3) and the
//! calibration error `E_cal` (paper §5.2.3, eq. 8; docs/method.md §3.4).
//!
//! Every pose `i` gives `q ≈ R_i p + T_i` (paper eq. 6): the tip `p` (tool
//! frame) sits in the divot `q` (tracker frame). Stacked over the `N` poses,
//! `[R_i | −I] · [p; q] = −T_i` is a 3N×6 linear least-squares problem
//! (paper eq. 7). It is solved here by an orthogonal triangularisation
//! (Givens QR, streamed row by row so that memory does not grow with `N`)
//! and back-substitution, with the singular values (condition number) from a
//! Jacobi SVD of the 6×6 triangular factor — never by the normal equations,
//! which would square the condition number.
//!
//! Two entry points share that machinery:
//!
//! * [`pivot_calibration`]: the full result of the `pivot_calibration` job
//!   (docs/api.md): tip, divot, per-pose PTS, condition number, tip covariance,
//!   warnings.
//! * [`pivot_tip`]: the Monte-Carlo fast path (docs/method.md §5, R5). The
//!   divot is eliminated exactly — at the optimum `q = mean_i(R_i p + T_i)`,
//!   so `Σ_i |(R_i − R̄) p + (T_i − T̄)|²` is minimised over `p` alone, a 3N×3
//!   problem with the same optimum — and only `p`, `q`, the PTS RMS and the
//!   condition number are returned.

pub mod fit;
pub mod iterative;
pub mod motion;
pub mod ransac;
pub mod sphere;

pub use fit::{PivotFit, PivotMethod, calibrate};

use crate::frames::MarkerFrames;
use crate::geometry::{Mat3, Rigid, Vec3, is_rotation};
use crate::registration::register_pairs;
use nalgebra::{Matrix6, SMatrix, SVector, Vector6};

/// Fewest poses accepted. Two poses always differ by a rotation about a single
/// axis, along which the tip is not determined, so three is the minimum for a
/// full-rank stacked system (docs/method.md §3.3).
pub const MIN_POSES: usize = 3;

/// Condition number of the stacked 3N×6 system above which the result carries
/// a [`PivotWarning::PoorConditioning`] (docs/method.md §3.3: "warn").
///
/// Why 20: the singular values of `A = [R_i | −I]` are exactly
/// `sqrt(N (1 ± s_k))`, `s_k` the singular values of the mean rotation `R̄`,
/// so `cond(A) = sqrt((1 + s₁)/(1 − s₁))`, and the tip's standard deviation
/// along the least-rotated axis is about `cond · σ̂ / sqrt(2N)`. For small
/// rotations about the mean pose `1 − s₁ ≈ δ²/2`, with `δ` the RMS rotation
/// angle (rad) about the two axes perpendicular to the least-rotated one, so
/// `cond ≈ 2/δ`. The paper swings about ±60° per axis (cond ≈ 3–4);
/// scikit-surgery's hand-held recording (`testdata/pivot-sksurgery`) gives
/// 10.9, an accepted calibration. 20 is an RMS swing below about 6°, where
/// the weak-axis tip error is twice that of such a recording for the same
/// noise and number of poses: worth a warning, not yet a refusal.
pub const WARN_CONDITION: f64 = 20.0;

/// Condition number above which the calibration is refused
/// ([`PivotError::Degenerate`], docs/method.md §3.3: "fail with a reason").
///
/// Why 1e4: by `cond ≈ 2/δ` (see [`WARN_CONDITION`]) this is an RMS swing
/// off the dominant rotation axis of 2·10⁻⁴ rad (0.011°). At a tip distance of
/// 100–400 mm that moves the markers by 0.02–0.08 mm, below the localisation
/// noise of optical trackers (~0.1 mm; paper Fig. 6), so the tip along that
/// axis is set by noise, not by the data: the pivot was in effect a rotation
/// about one axis. Exactly degenerate input (one axis, identical poses) gives
/// a condition number of 10¹⁵ or more and is caught with a wide margin.
pub const REFUSE_CONDITION: f64 = 1e4;

/// How far a pose's rotation may be from orthonormal (max entry of `RᵀR − I`,
/// and `|det R − 1|`) before [`pivot_calibration`] refuses it. Generous
/// enough for matrices printed with 6 decimals or stored as `f32`.
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// Why a pivot calibration cannot be computed (docs/method.md §3.3). Never a
/// NaN result.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PivotError {
    /// Fewer than [`MIN_POSES`] poses.
    #[error("pivot calibration needs at least {MIN_POSES} poses, got {0}: the stacked system is rank deficient")]
    TooFewPoses(usize),
    /// A pose has a NaN or infinite entry.
    #[error("pose {0} has a non-finite entry")]
    NonFinite(usize),
    /// A pose's rotation block is not a proper rotation.
    #[error("pose {0}: the rotation block is not a proper rotation (orthonormal, det +1, within {ROTATION_TOLERANCE})")]
    NotARotation(usize),
    /// The stacked system is (numerically) rank deficient: the rotations are
    /// all about one axis, or there is no rotation at all.
    #[error(
        "the pivot is degenerate (condition number {condition_number:.3e} > {REFUSE_CONDITION:e}): the rotations are all \
         about one axis, near ({:.3}, {:.3}, {:.3}) in tracker coordinates, or none, so the tip along that axis is not \
         determined; pivot the tool about a second axis",
        axis[0], axis[1], axis[2]
    )]
    Degenerate {
        /// Largest over smallest singular value of the stacked 3N×6 system (may be +∞).
        condition_number: f64,
        /// Unit direction (tracker coordinates) along which tip and divot can slide together.
        axis: [f64; 3],
    },
    /// RANSAC found no model whose inliers exceed the consensus fraction
    /// ([`ransac::pivot_calibration_ransac`]).
    #[error(
        "RANSAC found no consensus: in {iterations} iterations no 3-pose model had more than {consensus} of the poses \
         within {threshold_mm} mm (best {best_fraction:.3}); raise threshold_mm or lower consensus, or record again"
    )]
    NoConsensus {
        /// Iterations tried.
        iterations: usize,
        /// Consensus fraction asked for.
        consensus: f64,
        /// Inlier threshold, mm.
        threshold_mm: f64,
        /// Largest inlier fraction any model reached.
        best_fraction: f64,
    },
    /// Outlier rejection would leave fewer than [`MIN_POSES`] poses
    /// ([`iterative::pivot_calibration_iterative`]).
    #[error("outlier rejection left {0} poses, fewer than the {MIN_POSES} a pivot calibration needs")]
    TooFewInliers(usize),
}

/// A condition the calibration succeeded under but the user should know about.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PivotWarning {
    /// Condition number above [`WARN_CONDITION`]: too little rotation.
    #[error(
        "poorly conditioned pivot (condition number {condition_number:.1} > {threshold}): the tool was rotated too \
         little (RMS swing about {swing_deg:.1}°); the tip is uncertain along the least-rotated axis"
    )]
    PoorConditioning {
        /// Largest over smallest singular value of the stacked system.
        condition_number: f64,
        /// The threshold it exceeded, [`WARN_CONDITION`].
        threshold: f64,
        /// The RMS swing `2/cond` (degrees) that this condition number corresponds to.
        swing_deg: f64,
    },
    /// Some poses lie far from the others' tip ([`fit::suspected_outliers`]):
    /// a least squares over all poses is pulled towards them.
    #[error(
        "{count} pose(s) have a tip spread beyond {threshold_mm:.3} mm ({factor} × the median |PTS|), e.g. pose(s) \
         {examples:?}: possible outliers that pull the algebraic fit; try method ransac or iterative"
    )]
    SuspectedOutliers {
        /// How many poses exceed the threshold.
        count: usize,
        /// The threshold, mm.
        threshold_mm: f64,
        /// The threshold as a multiple of the median |PTS|.
        factor: f64,
        /// The first few such poses (indices in pose order).
        examples: Vec<usize>,
    },
    /// The iterative rejection stopped at its iteration cap with poses still
    /// beyond `k·σ` ([`iterative::pivot_calibration_iterative`]).
    #[error("outlier rejection stopped at its cap of {0} iterations with poses still beyond k·σ")]
    IterationCap(usize),
}

/// Result of a pivot calibration (docs/method.md §3.3; the `pivot_calibration`
/// job result of docs/api.md).
#[derive(Debug, Clone, PartialEq)]
pub struct PivotCalibration {
    /// `p`, the tip in the tool frame, mm.
    pub tip: Vec3,
    /// `q`, the divot in tracker coordinates, mm.
    pub divot: Vec3,
    /// Pointer tip spread per pose, `PTS_i = R_i p + T_i − q` (tracker frame), mm.
    pub pts: Vec<Vec3>,
    /// `sqrt(mean_i |PTS_i|²)`, mm.
    pub pts_rms_mm: f64,
    /// `mean_i |PTS_i|`, mm.
    pub pts_mean_mm: f64,
    /// `max_i |PTS_i|`, mm.
    pub pts_max_mm: f64,
    /// RMS over all 3N scalar components of `A x − b` (= `pts_rms_mm / sqrt 3`),
    /// what scikit-surgery reports as the calibration "residual", mm.
    pub component_rms_mm: f64,
    /// Largest over smallest singular value of the stacked 3N×6 matrix `A`.
    pub condition_number: f64,
    /// The six singular values of `A`, descending.
    pub singular_values: [f64; 6],
    /// Tip block of `σ̂² (AᵀA)⁻¹`, `σ̂² = |r|² / (3N − 6)`, mm².
    pub tip_covariance_mm2: Mat3,
    /// Divot block of `σ̂² (AᵀA)⁻¹`, mm².
    pub divot_covariance_mm2: Mat3,
    /// Number of poses in the system, `N`.
    pub frames_used: usize,
    /// Warnings (poor conditioning).
    pub warnings: Vec<PivotWarning>,
}

/// Result of the fast path [`pivot_tip`] (docs/method.md §3.3, §5 "Calibration
/// Monte-Carlo").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PivotTip {
    /// `p`, the tip in the tool frame, mm.
    pub tip: Vec3,
    /// `q`, the divot in tracker coordinates, mm.
    pub divot: Vec3,
    /// `sqrt(mean_i |PTS_i|²)`, mm.
    pub pts_rms_mm: f64,
    /// Condition number of the full 3N×6 system (the same value as
    /// [`PivotCalibration::condition_number`], derived from the reduced system).
    pub condition_number: f64,
}

/// Calibration error `E_cal = p − p_gs` (paper eq. 8, docs/method.md §3.4).
#[inline]
pub fn calibration_error(tip: &Vec3, gold_standard: &Vec3) -> Vec3 {
    tip - gold_standard
}

/// Full pivot calibration (paper eq. 6–7, docs/method.md §3.3) of tool poses
/// `x = R_i p + T_i` (tool to tracker).
///
/// Solves `[R_i | −I]·[p; q] = −T_i` by Givens QR of the stacked system and
/// back-substitution; the condition number comes from the Jacobi SVD of the
/// 6×6 triangular factor, whose singular values are those of the 3N×6
/// matrix, and the tip covariance from `(AᵀA)⁻¹ = R⁻¹R⁻ᵀ`. Refuses fewer than [`MIN_POSES`] poses, non-finite or
/// non-rotation input, and a condition number above [`REFUSE_CONDITION`];
/// warns above [`WARN_CONDITION`].
pub fn pivot_calibration(poses: &[Rigid]) -> Result<PivotCalibration, PivotError> {
    validate(poses, true)?;
    // Translations relative to the first pose keep the right-hand side small
    // (~100 mm instead of ~2000 mm); the divot is shifted back at the end.
    let origin = poses[0].translation;
    let (r, c) = stacked_triangle(poses);
    // The singular values of the triangle are those of the 3N×6 matrix.
    let (s, v) = jacobi_svd(r);
    let order = descending(s.as_slice());
    let singular_values = order.map(|k| s[k]);
    let condition_number = ratio(singular_values[0], singular_values[5]);
    if refused(condition_number) {
        let weak = v.column(order[5]);
        return Err(PivotError::Degenerate { condition_number, axis: unit_axis(Vec3::new(weak[3], weak[4], weak[5])) });
    }
    // Back-substitution `R x = c` (backward stable; the iterative SVD is only
    // used for the singular values) and `(AᵀA)⁻¹ = R⁻¹ R⁻ᵀ`.
    let r_inv = upper_triangular_inverse(&r);
    let x = r_inv * c;
    let inv_ata = r_inv * r_inv.transpose();
    let tip = Vec3::new(x[0], x[1], x[2]);
    let divot = Vec3::new(x[3], x[4], x[5]) + origin;
    let pts: Vec<Vec3> = poses.iter().map(|pose| pose.apply(&tip) - divot).collect();
    let summary = PtsSummary::of(&pts);
    let sigma2 = summary.sum_sq / (3 * poses.len() - 6) as f64;
    let tip_covariance_mm2: Mat3 = inv_ata.fixed_view::<3, 3>(0, 0) * sigma2;
    let divot_covariance_mm2: Mat3 = inv_ata.fixed_view::<3, 3>(3, 3) * sigma2;
    Ok(PivotCalibration {
        tip,
        divot,
        pts_rms_mm: summary.rms,
        pts_mean_mm: summary.mean,
        pts_max_mm: summary.max,
        component_rms_mm: summary.rms / 3f64.sqrt(),
        pts,
        condition_number,
        singular_values,
        tip_covariance_mm2,
        divot_covariance_mm2,
        frames_used: poses.len(),
        warnings: conditioning_warnings(condition_number),
    })
}

/// Fast pivot calibration for Monte-Carlo use (docs/method.md §3.3 and §5,
/// "Calibration Monte-Carlo"): the same optimum as [`pivot_calibration`],
/// with the divot eliminated exactly.
///
/// At the least-squares optimum `q = R̄ p + T̄` (means over poses), so `p`
/// minimises `Σ_i |(R_i − R̄) p + (T_i − T̄)|²`, a 3N×3 problem solved by
/// Householder QR (one 3N×4 buffer); its residual norm is `sqrt(N)` times the
/// PTS RMS. A few µs for 100 poses (3.7 µs measured on a loaded 2-core machine).
/// The condition number of the full system follows exactly from the reduced
/// one: with `B` the stacked `R_i − R̄`, `BᵀB = N (I − R̄ᵀR̄)`, so
/// `cond(A) = (1 + s₁) sqrt(N) / σ_min(B)`, `s₁ = sqrt(1 − σ_min(B)²/N)`.
///
/// Checks finiteness but not orthonormality (its input comes from
/// registrations); refuses what [`pivot_calibration`] refuses as degenerate.
pub fn pivot_tip(poses: &[Rigid]) -> Result<PivotTip, PivotError> {
    validate(poses, false)?;
    let n = poses.len() as f64;
    let (mut r_mean, mut t_mean) = (Mat3::zeros(), Vec3::zeros());
    for pose in poses {
        r_mean += pose.rotation;
        t_mean += pose.translation;
    }
    r_mean /= n;
    t_mean /= n;
    let (b, c, residual) = householder_reduced(poses, &r_mean, &t_mean);
    let (s, v) = jacobi_svd(b);
    let k = argmin(s.as_slice());
    let s_min = s[k];
    let s1 = (1.0 - (s_min * s_min / n)).max(0.0).sqrt();
    let condition_number = if s_min > 0.0 { (1.0 + s1) * n.sqrt() / s_min } else { f64::INFINITY };
    if refused(condition_number) {
        // The null direction of A is [u; R̄ u], so the divot slides along R̄ u.
        let axis = unit_axis(r_mean * v.column(k).into_owned());
        return Err(PivotError::Degenerate { condition_number, axis });
    }
    let tip = solve_upper3(&b, &c);
    Ok(PivotTip { tip, divot: r_mean * tip + t_mean, pts_rms_mm: residual.abs() / n.sqrt(), condition_number })
}

/// The tip of [`pivot_tip`] from the normal equations of its reduced system
/// (docs/method.md §3.3, paper eq. 7 with the divot eliminated): `gram` is
/// `BᵀB = Σ_i (R_i − R̄)ᵀ(R_i − R̄)`, `rhs` is `Bᵀc = Σ_i (R_i − R̄)ᵀ(T̄ − T_i)`,
/// summed by the caller over its `n` poses (the R5 Monte-Carlo sums them in
/// batches, docs/performance.md "Batched kernels"). Returns the tip `p` and
/// the condition number of the full 3N×6 system, refusing as [`pivot_tip`]
/// does.
///
/// `BᵀB` squares the condition number of `B` (about 4 for a pivot sweep of
/// ±20°, so 16: a relative error of a few ε in `p`, against one or two for
/// the Householder QR of [`pivot_tip`]); its eigenvalues, by the Jacobi
/// iteration, are `σ(B)²`, which gives the condition number of the full
/// system as in [`pivot_tip`]. `p` by Cholesky, `gram = L Lᵀ`.
pub(crate) fn tip_from_normal_equations(
    gram: &Mat3,
    rhs: &Vec3,
    r_mean: &Mat3,
    n: usize,
) -> Result<(Vec3, f64), PivotError> {
    if n < MIN_POSES {
        return Err(PivotError::TooFewPoses(n));
    }
    let nf = n as f64;
    let (s, v) = jacobi_svd(*gram);
    let k = argmin(s.as_slice());
    let s_min = s[k].max(0.0).sqrt();
    let s1 = (1.0 - (s_min * s_min / nf)).max(0.0).sqrt();
    let condition_number = if s_min > 0.0 { (1.0 + s1) * nf.sqrt() / s_min } else { f64::INFINITY };
    let degenerate = || PivotError::Degenerate { condition_number, axis: unit_axis(r_mean * v.column(k).into_owned()) };
    if refused(condition_number) {
        return Err(degenerate());
    }
    let g = |r: usize, c: usize| gram[(r, c)];
    let l00 = g(0, 0).sqrt();
    let l10 = g(1, 0) / l00;
    let l20 = g(2, 0) / l00;
    let l11 = (g(1, 1) - l10 * l10).sqrt();
    let l21 = (g(2, 1) - l20 * l10) / l11;
    let l22 = (g(2, 2) - l20 * l20 - l21 * l21).sqrt();
    if !(l00 > 0.0 && l11 > 0.0 && l22 > 0.0) {
        return Err(degenerate());
    }
    let y0 = rhs[0] / l00;
    let y1 = (rhs[1] - l10 * y0) / l11;
    let y2 = (rhs[2] - l20 * y0 - l21 * y1) / l22;
    let upper = Mat3::new(l00, l10, l20, 0.0, l11, l21, 0.0, 0.0, l22);
    Ok((solve_upper3(&upper, &Vec3::new(y0, y1, y2)), condition_number))
}

/// The Givens QR of eq. 7's stacked system `[R_i | −I] · [p; q] = −(T_i − T_0)`
/// (translations relative to the first pose, so the right-hand side stays
/// small): the 6×6 triangle, whose singular values are the system's, and the
/// rotated right-hand side.
fn stacked_triangle(poses: &[Rigid]) -> (Matrix6<f64>, Vector6<f64>) {
    let origin = poses[0].translation;
    let mut qr = StreamingQr::<7>::new();
    for pose in poses {
        let t = pose.translation - origin;
        for r in 0..3 {
            let mut row = [0.0; 7];
            row[..3].copy_from_slice(&[pose.rotation[(r, 0)], pose.rotation[(r, 1)], pose.rotation[(r, 2)]]);
            row[3 + r] = -1.0;
            row[6] = -t[r];
            qr.absorb(row);
        }
    }
    qr.split6()
}

/// Registers the tool geometry onto every frame with at least three seen
/// markers (docs/method.md §3.1), giving the poses `R_i, T_i` that pivot
/// calibration needs (paper §5.2.2). Frames with fewer than three seen
/// markers, or whose seen markers are collinear or non-finite, are skipped.
/// Returns the poses and the index of the frame each came from.
pub fn register_frames(tool_positions: &[Vec3], frames: &MarkerFrames) -> (Vec<Rigid>, Vec<usize>) {
    let (mut poses, mut used) = (Vec::new(), Vec::new());
    for j in 0..frames.len() {
        let (positions, seen) = frames.frame(j);
        if seen.iter().filter(|s| **s).count() < 3 {
            continue;
        }
        let pairs = tool_positions.iter().zip(positions).zip(seen).filter(|(_, s)| **s).map(|(pair, _)| pair);
        if let Ok(pose) = register_pairs(pairs) {
            poses.push(pose);
            used.push(j);
        }
    }
    (poses, used)
}

fn validate(poses: &[Rigid], check_rotation: bool) -> Result<(), PivotError> {
    if poses.len() < MIN_POSES {
        return Err(PivotError::TooFewPoses(poses.len()));
    }
    for (i, pose) in poses.iter().enumerate() {
        if !(pose.rotation.iter().all(|v| v.is_finite()) && pose.translation.iter().all(|v| v.is_finite())) {
            return Err(PivotError::NonFinite(i));
        }
        if check_rotation && !is_rotation(&pose.rotation, ROTATION_TOLERANCE) {
            return Err(PivotError::NotARotation(i));
        }
    }
    Ok(())
}

/// Whether a condition number is beyond [`REFUSE_CONDITION`] (or not a number).
fn refused(condition_number: f64) -> bool {
    condition_number.is_nan() || condition_number > REFUSE_CONDITION
}

fn conditioning_warnings(condition_number: f64) -> Vec<PivotWarning> {
    if condition_number > WARN_CONDITION {
        let swing_deg = (2.0 / condition_number).to_degrees();
        vec![PivotWarning::PoorConditioning { condition_number, threshold: WARN_CONDITION, swing_deg }]
    } else {
        Vec::new()
    }
}

/// Magnitude statistics of the PTS vectors.
struct PtsSummary {
    sum_sq: f64,
    rms: f64,
    mean: f64,
    max: f64,
}

impl PtsSummary {
    fn of(pts: &[Vec3]) -> Self {
        let n = pts.len().max(1) as f64;
        let (mut sum_sq, mut sum, mut max) = (0.0, 0.0, 0.0f64);
        for e in pts {
            let m = e.norm();
            sum_sq += m * m;
            sum += m;
            max = max.max(m);
        }
        Self { sum_sq, rms: (sum_sq / n).sqrt(), mean: sum / n, max }
    }
}

/// `a / b`, +∞ when `b` is zero (an exactly singular system).
fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 { a / b } else { f64::INFINITY }
}

/// Indices of six values sorted by descending value.
fn descending(s: &[f64]) -> [usize; 6] {
    let mut order = [0, 1, 2, 3, 4, 5];
    order.sort_by(|&a, &b| s[b].total_cmp(&s[a]));
    order
}

/// Index of the smallest value.
fn argmin(s: &[f64]) -> usize {
    (0..s.len()).min_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap_or(0)
}

/// Singular values and right singular vectors of a small square matrix by
/// one-sided Jacobi rotations (Hestenes; Demmel & Veselić 1992): columns are
/// rotated pairwise until orthogonal, the singular values are then the column
/// norms (unsorted) and the accumulated rotations `V`. Accurate to a few ulps
/// even for tiny singular values, and allocation-free.
fn jacobi_svd<const D: usize>(mut a: SMatrix<f64, D, D>) -> (SVector<f64, D>, SMatrix<f64, D, D>) {
    let mut v = SMatrix::<f64, D, D>::identity();
    for _sweep in 0..60 {
        let mut rotated = false;
        for p in 0..D {
            for q in p + 1..D {
                let alpha = a.column(p).norm_squared();
                let beta = a.column(q).norm_squared();
                let gamma = a.column(p).dot(&a.column(q));
                if gamma.abs() <= f64::EPSILON * (alpha * beta).sqrt() {
                    continue;
                }
                rotated = true;
                let zeta = (beta - alpha) / (2.0 * gamma);
                let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
                let cos = 1.0 / (1.0 + t * t).sqrt();
                let sin = cos * t;
                rotate_columns(&mut a, p, q, cos, sin);
                rotate_columns(&mut v, p, q, cos, sin);
            }
        }
        if !rotated {
            break;
        }
    }
    (SVector::<f64, D>::from_fn(|k, _| a.column(k).norm()), v)
}

/// Plane rotation of columns `p`, `q`: `(a_p, a_q) ← (c a_p − s a_q, s a_p + c a_q)`.
#[inline]
fn rotate_columns<const D: usize>(m: &mut SMatrix<f64, D, D>, p: usize, q: usize, cos: f64, sin: f64) {
    for i in 0..D {
        let (x, y) = (m[(i, p)], m[(i, q)]);
        m[(i, p)] = cos * x - sin * y;
        m[(i, q)] = sin * x + cos * y;
    }
}

/// `v / |v|` as an array, or the zero vector when `v` vanishes.
fn unit_axis(v: Vec3) -> [f64; 3] {
    let n = v.norm();
    if n > 0.0 && n.is_finite() { [v.x / n, v.y / n, v.z / n] } else { [0.0; 3] }
}

/// Inverse of a non-singular upper-triangular 6×6 matrix by back-substitution.
fn upper_triangular_inverse(r: &Matrix6<f64>) -> Matrix6<f64> {
    let mut inv = Matrix6::zeros();
    for col in 0..6 {
        for i in (0..=col).rev() {
            let e = if i == col { 1.0 } else { 0.0 };
            let sum: f64 = (i + 1..=col).map(|k| r[(i, k)] * inv[(k, col)]).sum();
            inv[(i, col)] = (e - sum) / r[(i, i)];
        }
    }
    inv
}

/// Back-substitution `B x = c` for an upper-triangular 3×3 `B` (non-singular:
/// its conditioning was checked by the caller).
fn solve_upper3(b: &Mat3, c: &Vec3) -> Vec3 {
    let z = c[2] / b[(2, 2)];
    let y = (c[1] - b[(1, 2)] * z) / b[(1, 1)];
    let x = (c[0] - b[(0, 1)] * y - b[(0, 2)] * z) / b[(0, 0)];
    Vec3::new(x, y, z)
}

/// Householder QR of the reduced 3N×3 system `B p = c`, rows
/// `(R_i − R̄)` and `−(T_i − T̄)` (docs/method.md §3.3, fast path): returns the
/// 3×3 triangle, the first three entries of `Qᵀc` and the residual norm.
fn householder_reduced(poses: &[Rigid], r_mean: &Mat3, t_mean: &Vec3) -> (Mat3, Vec3, f64) {
    let m = 3 * poses.len();
    // Column-major [B | c], written in order (no zero-fill).
    let mut a = Vec::with_capacity(4 * m);
    for col in 0..3 {
        for pose in poses {
            a.extend((0..3).map(|r| pose.rotation[(r, col)] - r_mean[(r, col)]));
        }
    }
    for pose in poses {
        a.extend((0..3).map(|r| t_mean[r] - pose.translation[r]));
    }
    let mut diag = [0.0; 3];
    for k in 0..3 {
        let (head, tail) = a.split_at_mut((k + 1) * m);
        let v = &mut head[k * m + k..];
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let alpha = if v[0] > 0.0 { -norm } else { norm };
        diag[k] = alpha;
        v[0] -= alpha;
        let vv = v.iter().map(|x| x * x).sum::<f64>();
        if vv == 0.0 {
            continue;
        }
        for col in 0..3 - k {
            let w = &mut tail[col * m + k..(col + 1) * m];
            let f = 2.0 * v.iter().zip(w.iter()).map(|(x, y)| x * y).sum::<f64>() / vv;
            w.iter_mut().zip(v.iter()).for_each(|(y, x)| *y -= f * x);
        }
    }
    let b = Mat3::from_fn(|i, j| {
        if i == j {
            diag[i]
        } else if i < j {
            a[j * m + i]
        } else {
            0.0
        }
    });
    let c = Vec3::new(a[3 * m], a[3 * m + 1], a[3 * m + 2]);
    let residual = a[3 * m + 3..].iter().map(|x| x * x).sum::<f64>().sqrt();
    (b, c, residual)
}

/// The upper-triangular factor `R` of a tall matrix `[A | b]` with `C`
/// columns, built one row at a time with Givens rotations: `[A | b] = Q R`
/// with `Q` orthogonal, so `R`'s leading block solves the least-squares
/// problem and `|R[C−1][C−1]|` is the residual norm `|A x − b|`.
struct StreamingQr<const C: usize> {
    r: [[f64; C]; C],
}

impl<const C: usize> StreamingQr<C> {
    fn new() -> Self {
        Self { r: [[0.0; C]; C] }
    }

    /// Rotates `row` into the triangle, annihilating it column by column.
    #[inline]
    fn absorb(&mut self, mut row: [f64; C]) {
        for k in 0..C {
            let a = row[k];
            if a == 0.0 {
                continue;
            }
            let d = self.r[k][k];
            let h = (d * d + a * a).sqrt();
            let (cos, sin) = (d / h, a / h);
            self.r[k][k] = h;
            for (top, bottom) in self.r[k][k + 1..].iter_mut().zip(&mut row[k + 1..]) {
                (*top, *bottom) = (cos * *top + sin * *bottom, cos * *bottom - sin * *top);
            }
        }
    }
}

impl StreamingQr<7> {
    /// The 6×6 triangle and the rotated right-hand side.
    fn split6(&self) -> (Matrix6<f64>, Vector6<f64>) {
        (Matrix6::from_fn(|i, j| self.r[i][j]), Vector6::from_fn(|i, _| self.r[i][6]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{rot_x, rot_y, rot_z};
    use proptest::prelude::*;

    /// Noise-free poses pivoting tip `p` about divot `q`: `T_i = q − R_i p`.
    fn pivot_poses(rotations: &[Mat3], tip: Vec3, divot: Vec3) -> Vec<Rigid> {
        rotations.iter().map(|r| Rigid { rotation: *r, translation: divot - r * tip }).collect()
    }

    /// A pivot sweep like docs/method.md §5: base orientation times swings of
    /// up to `spread` degrees about X and Y.
    fn sweep(n: usize, spread: f64, base: Mat3) -> Vec<Mat3> {
        (0..n)
            .map(|j| {
                let t = j as f64 / n as f64 * std::f64::consts::TAU;
                base * rot_x(spread * (t * 3.0).sin()) * rot_y(spread * (t * 2.0 + 0.7).sin()) * rot_z(10.0 * t.cos())
            })
            .collect()
    }

    fn arb_vec(scale: f64) -> impl Strategy<Value = Vec3> {
        (-scale..scale, -scale..scale, -scale..scale).prop_map(|(x, y, z)| Vec3::new(x, y, z))
    }

    fn arb_rotation() -> impl Strategy<Value = Mat3> {
        (-180.0..180.0f64, -90.0..90.0f64, -180.0..180.0f64).prop_map(|(a, b, c)| rot_z(a) * rot_y(b) * rot_x(c))
    }

    /// Random rotations: a random base orientation times random swings of up
    /// to ±40° about X and Y (always enough spread in two axes).
    fn arb_rotations() -> impl Strategy<Value = Vec<Mat3>> {
        (arb_rotation(), prop::collection::vec((-40.0..40.0f64, -40.0..40.0f64, -180.0..180.0f64), 8..60)).prop_map(
            |(base, swings)| swings.into_iter().map(|(a, b, c)| base * rot_x(a) * rot_y(b) * rot_z(c)).collect(),
        )
    }

    fn well_spread(rotations: &[Mat3]) -> bool {
        pivot_tip(&pivot_poses(rotations, Vec3::zeros(), Vec3::zeros())).is_ok_and(|t| t.condition_number < 50.0)
    }

    fn noisy(poses: &[Rigid], seed: u64) -> Vec<Rigid> {
        // Deterministic pseudo-noise on the translations (±0.3 mm).
        let mut s = seed;
        let mut next = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.6
        };
        poses
            .iter()
            .map(|p| Rigid { rotation: p.rotation, translation: p.translation + Vec3::new(next(), next(), next()) })
            .collect()
    }

    proptest! {
        #[test]
        fn recovers_noise_free_tip_and_divot(rots in arb_rotations().prop_filter("spread", |r| well_spread(r)),
                                             tip in arb_vec(300.0), divot in arb_vec(2500.0)) {
            let poses = pivot_poses(&rots, tip, divot);
            let full = pivot_calibration(&poses).unwrap();
            prop_assert!((full.tip - tip).abs().max() < 1e-9, "tip {} vs {}", full.tip, tip);
            prop_assert!((full.divot - divot).abs().max() < 1e-9, "divot {} vs {}", full.divot, divot);
            prop_assert!(full.pts_rms_mm < 1e-9);
            let fast = pivot_tip(&poses).unwrap();
            prop_assert!((fast.tip - tip).abs().max() < 1e-9);
            prop_assert!((fast.divot - divot).abs().max() < 1e-9);
        }

        #[test]
        fn fast_path_equals_full_path(rots in arb_rotations().prop_filter("spread", |r| well_spread(r)),
                                      tip in arb_vec(300.0), divot in arb_vec(2500.0), seed in any::<u64>()) {
            let poses = noisy(&pivot_poses(&rots, tip, divot), seed);
            let full = pivot_calibration(&poses).unwrap();
            let fast = pivot_tip(&poses).unwrap();
            prop_assert!((full.tip - fast.tip).abs().max() < 1e-9, "{} vs {}", full.tip, fast.tip);
            prop_assert!((full.divot - fast.divot).abs().max() < 1e-9);
            prop_assert!((full.pts_rms_mm - fast.pts_rms_mm).abs() < 1e-9);
            prop_assert!((full.condition_number - fast.condition_number).abs() < 1e-8 * full.condition_number);
        }

        #[test]
        fn rotation_about_one_axis_is_refused(base in arb_rotation(), axis in arb_vec(1.0).prop_filter("axis", |a| a.norm() > 0.1),
                                              angles in prop::collection::vec(-90.0..90.0f64, 3..40),
                                              tip in arb_vec(300.0), divot in arb_vec(2500.0)) {
            let axis = nalgebra::Unit::new_normalize(axis);
            let rots: Vec<Mat3> = angles.iter()
                .map(|a| nalgebra::Rotation3::from_axis_angle(&axis, a.to_radians()).into_inner() * base).collect();
            let poses = pivot_poses(&rots, tip, divot);
            let full = pivot_calibration(&poses);
            prop_assert!(matches!(full, Err(PivotError::Degenerate { .. })), "{:?}", full);
            if let Err(PivotError::Degenerate { axis: found, .. }) = full {
                // The reported axis is the rotation axis (up to sign).
                prop_assert!((Vec3::from(found).dot(&axis).abs() - 1.0).abs() < 1e-6, "{:?} vs {}", found, axis.into_inner());
            }
            let fast = pivot_tip(&poses);
            prop_assert!(matches!(fast, Err(PivotError::Degenerate { .. })), "{:?}", fast);
        }
    }

    #[test]
    fn one_or_two_poses_are_refused() {
        let poses = pivot_poses(&sweep(2, 30.0, Mat3::identity()), Vec3::new(0.0, -130.0, 0.0), Vec3::zeros());
        assert_eq!(pivot_calibration(&poses[..1]), Err(PivotError::TooFewPoses(1)));
        assert_eq!(pivot_tip(&poses[..1]).unwrap_err(), PivotError::TooFewPoses(1));
        assert_eq!(pivot_calibration(&[]), Err(PivotError::TooFewPoses(0)));
        assert!(PivotError::TooFewPoses(1).to_string().contains("at least 3"));
    }

    #[test]
    fn identical_poses_are_refused() {
        let pose = Rigid { rotation: rot_x(20.0), translation: Vec3::new(1.0, 2.0, -2000.0) };
        let err = pivot_calibration(&[pose; 10]).unwrap_err();
        assert!(matches!(err, PivotError::Degenerate { .. }), "{err:?}");
        assert!(err.to_string().contains("second axis"));
        assert!(matches!(pivot_tip(&[pose; 10]), Err(PivotError::Degenerate { .. })));
    }

    #[test]
    fn bad_input_is_refused() {
        let mut poses = pivot_poses(&sweep(20, 30.0, Mat3::identity()), Vec3::new(0.0, -130.0, 0.0), Vec3::zeros());
        poses[4].translation.y = f64::NAN;
        assert_eq!(pivot_calibration(&poses), Err(PivotError::NonFinite(4)));
        assert_eq!(pivot_tip(&poses), Err(PivotError::NonFinite(4)));
        poses[4].translation.y = 0.0;
        poses[7].rotation *= 2.0;
        assert_eq!(pivot_calibration(&poses), Err(PivotError::NotARotation(7)));
    }

    #[test]
    fn small_swing_warns_and_condition_matches_theory() {
        let tip = Vec3::new(0.0, -130.0, 0.0);
        let divot = Vec3::new(-235.0, -140.0, -2206.0);
        let wide = pivot_calibration(&noisy(&pivot_poses(&sweep(200, 40.0, rot_x(180.0)), tip, divot), 1)).unwrap();
        assert!(wide.warnings.is_empty(), "{:?}", wide.warnings);
        assert!(wide.condition_number < WARN_CONDITION);
        let narrow = pivot_calibration(&noisy(&pivot_poses(&sweep(200, 3.0, rot_x(180.0)), tip, divot), 1)).unwrap();
        assert!(matches!(narrow.warnings[..], [PivotWarning::PoorConditioning { .. }]), "{:?}", narrow.warnings);
        // Narrow swings give a larger tip covariance.
        assert!(narrow.tip_covariance_mm2.trace() > 10.0 * wide.tip_covariance_mm2.trace());
        // cond(A) = sqrt((1 + s₁)/(1 − s₁)), s₁ the largest singular value of R̄.
        let poses = pivot_poses(&sweep(200, 3.0, rot_x(180.0)), tip, divot);
        let r_mean: Mat3 = poses.iter().map(|p| p.rotation).sum::<Mat3>() / poses.len() as f64;
        let s1 = r_mean.singular_values().max();
        let theory = ((1.0 + s1) / (1.0 - s1)).sqrt();
        assert!((narrow.condition_number - theory).abs() < 1e-6 * theory, "{} vs {theory}", narrow.condition_number);
    }

    #[test]
    fn statistics_are_consistent() {
        let tip = Vec3::new(3.0, -130.0, 1.0);
        let poses = noisy(&pivot_poses(&sweep(100, 35.0, rot_y(10.0)), tip, Vec3::new(50.0, 0.0, -2000.0)), 7);
        let cal = pivot_calibration(&poses).unwrap();
        assert_eq!(cal.frames_used, 100);
        assert_eq!(cal.pts.len(), 100);
        assert!((cal.component_rms_mm * 3f64.sqrt() - cal.pts_rms_mm).abs() < 1e-12);
        assert!(cal.pts_mean_mm <= cal.pts_rms_mm && cal.pts_rms_mm <= cal.pts_max_mm);
        // The residual is orthogonal to the columns of A: Σ R_iᵀ PTS_i = 0 and Σ PTS_i = 0.
        let sum: Vec3 = cal.pts.iter().sum();
        let rsum: Vec3 = poses.iter().zip(&cal.pts).map(|(p, e)| p.rotation.transpose() * e).sum();
        assert!(sum.norm() < 1e-9 && rsum.norm() < 1e-9, "{sum} {rsum}");
        // Covariances are symmetric positive definite.
        assert!((cal.tip_covariance_mm2 - cal.tip_covariance_mm2.transpose()).abs().max() < 1e-12);
        assert!(cal.tip_covariance_mm2.symmetric_eigenvalues().min() > 0.0);
        assert!(cal.divot_covariance_mm2.symmetric_eigenvalues().min() > 0.0);
        assert_eq!(calibration_error(&cal.tip, &tip), cal.tip - tip);
        assert!((cal.tip - tip).norm() < 0.5);
    }

    #[test]
    fn register_frames_skips_unusable_frames() {
        let tool = vec![
            Vec3::new(-30.0, 40.0, 0.0),
            Vec3::new(30.0, 40.0, 0.0),
            Vec3::new(-20.0, 0.0, 0.0),
            Vec3::new(10.0, -40.0, 0.0),
        ];
        let pose = Rigid { rotation: rot_x(170.0), translation: Vec3::new(-235.0, -140.0, -2206.0) };
        let mut frames = MarkerFrames::new(4);
        frames.push(0.0, tool.iter().map(|p| Some(pose.apply(p))));
        frames.push(0.1, [Some(pose.apply(&tool[0])), None, None, Some(pose.apply(&tool[3]))]);
        frames.push(0.2, [None, Some(pose.apply(&tool[1])), Some(pose.apply(&tool[2])), Some(pose.apply(&tool[3]))]);
        let (poses, used) = register_frames(&tool, &frames);
        assert_eq!(used, vec![0, 2]);
        assert!((poses[1].rotation - pose.rotation).abs().max() < 1e-12);
    }
}
