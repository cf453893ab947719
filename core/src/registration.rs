//! Rigid point-set registration by orthogonal Procrustes (Arun 1987 /
//! Umeyama 1991) with the reflection guard, docs/method.md §3.1, and the FRE
//! of docs/method.md §1.

use crate::geometry::{Mat3, Rigid, Vec3};
use nalgebra::SVD;

/// Why a registration could not be computed. Never a NaN transform.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RegistrationError {
    /// Fewer than three corresponding points.
    #[error("registration needs at least 3 markers, got {0}")]
    TooFewMarkers(usize),
    /// The two point lists differ in length.
    #[error("registration needs as many measured points ({measured}) as tool points ({tool})")]
    LengthMismatch { tool: usize, measured: usize },
    /// A coordinate is NaN or infinite.
    #[error("registration input contains a non-finite coordinate")]
    NonFinite,
    /// The points are coincident or collinear, so the rotation is not determined.
    #[error("markers are coincident or collinear: the rotation is not determined")]
    Degenerate,
}

/// Relative size of the second singular value of the cross-covariance below
/// which the rotation is taken as undetermined (collinear or coincident sets).
const DEGENERACY_RATIO: f64 = 1e-10;

/// Running sums for a registration of tool points `p_i` onto measured points
/// `x_i`, so that markers can be added or removed in O(1) (the leave-one-out
/// loop of docs/method.md §3.5 removes one marker from a full frame).
///
/// Coordinates are accumulated relative to fixed origins (chosen by the
/// caller, e.g. the first point of each set) to keep the sums well
/// conditioned at tracker distances of ~2 m.
#[derive(Debug, Clone, Copy)]
pub struct CrossCovariance {
    origin_p: Vec3,
    origin_x: Vec3,
    n: usize,
    sum_p: Vec3,
    sum_x: Vec3,
    sum_px: Mat3,
    /// `Σ |p_i − o_p|² + |x_i − o_x|²`, for the starting value `E₀` of the
    /// eigenvalue iteration in [`quaternion_rotation`].
    sum_sq: f64,
}

impl CrossCovariance {
    /// Empty sums with the given origins.
    pub fn new(origin_p: Vec3, origin_x: Vec3) -> Self {
        Self {
            origin_p,
            origin_x,
            n: 0,
            sum_p: Vec3::zeros(),
            sum_x: Vec3::zeros(),
            sum_px: Mat3::zeros(),
            sum_sq: 0.0,
        }
    }

    /// The sums as they stand (for the batched sums of [`crate::batch::CrossCovariance4`]).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn from_parts(
        origin_p: Vec3,
        origin_x: Vec3,
        n: usize,
        sum_p: Vec3,
        sum_x: Vec3,
        sum_px: Mat3,
        sum_sq: f64,
    ) -> Self {
        Self { origin_p, origin_x, n, sum_p, sum_x, sum_px, sum_sq }
    }

    /// Add the correspondence `p ↦ x`.
    #[inline]
    pub fn add(&mut self, p: &Vec3, x: &Vec3) {
        let (a, b) = (p - self.origin_p, x - self.origin_x);
        self.n += 1;
        self.sum_p += a;
        self.sum_x += b;
        self.sum_px += a * b.transpose();
        self.sum_sq += a.norm_squared() + b.norm_squared();
    }

    /// Remove a correspondence previously added.
    #[inline]
    pub fn remove(&mut self, p: &Vec3, x: &Vec3) {
        let (a, b) = (p - self.origin_p, x - self.origin_x);
        self.n -= 1;
        self.sum_p -= a;
        self.sum_x -= b;
        self.sum_px -= a * b.transpose();
        self.sum_sq -= a.norm_squared() + b.norm_squared();
    }

    /// Number of correspondences.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether no correspondence has been added.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The least-squares rigid transform (docs/method.md §3.1): with
    /// `H = Σ (p_i − p̄)(x_i − x̄)ᵀ = U S Vᵀ`, `R = V D Uᵀ`,
    /// `D = diag(1, 1, sign det(V Uᵀ))`, `T = x̄ − R p̄`.
    ///
    /// The rotation is computed by Horn's quaternion method
    /// ([`quaternion_rotation`]), which gives the same rotation without an
    /// SVD; near-degenerate sets (collinear, coincident, or whose optimum is
    /// nearly not unique) go to the SVD, which refuses the degenerate ones.
    pub fn solve(&self) -> Result<Rigid, RegistrationError> {
        let (pm, xm, h) = self.centred()?;
        let e0 = self.start_value(&pm, &xm);
        Ok(self.with_rotation(rotation_from(&h, e0)?, &pm, &xm))
    }

    /// `E₀ = (Σ|p_i − p̄|² + Σ|x_i − x̄|²) / 2 ≥ λ_max`, equal to it less half
    /// the residual sum of squares: the eigenvalue iteration of the solve
    /// starts almost at the root. `pm`, `xm` from [`Self::centred`].
    #[inline]
    pub(crate) fn start_value(&self, pm: &Vec3, xm: &Vec3) -> f64 {
        0.5 * (self.sum_sq - self.n as f64 * (pm.norm_squared() + xm.norm_squared()))
    }

    /// Centroids (relative to the origins) and the centred cross-covariance `H`.
    pub(crate) fn centred(&self) -> Result<(Vec3, Vec3, Mat3), RegistrationError> {
        if self.n < 3 {
            return Err(RegistrationError::TooFewMarkers(self.n));
        }
        let nf = self.n as f64;
        let pm = self.sum_p / nf;
        let xm = self.sum_x / nf;
        let h = self.sum_px - nf * pm * xm.transpose();
        if !(h.iter().all(|v| v.is_finite()) && self.sum_sq.is_finite()) {
            return Err(RegistrationError::NonFinite);
        }
        Ok((pm, xm, h))
    }

    /// `T = x̄ − R p̄` in absolute coordinates.
    pub(crate) fn with_rotation(&self, rotation: Mat3, pm: &Vec3, xm: &Vec3) -> Rigid {
        let translation = (xm + self.origin_x) - rotation * (pm + self.origin_p);
        Rigid { rotation, translation }
    }
}

/// The proper rotation nearest to `m` in the Frobenius norm, the one
/// maximising `tr(R mᵀ)`: [`rotation_near`] of `H = mᵀ` (the
/// reflection-guarded polar factor `U·diag(1, 1, det(U Vᵀ))·Vᵀ` of
/// `m = U Σ Vᵀ`, docs/method.md §3.1). For rotation blocks a tracker recorded
/// orthonormal only approximately (PLUS sequences: |RᵀR − I| up to 5e-4),
/// where a computation takes a pose as ground truth.
pub fn nearest_rotation(m: &Mat3) -> Result<Mat3, RegistrationError> {
    rotation_near(&m.transpose(), &Mat3::identity())
}

/// The registration rotation of docs/method.md §3.1 from a centred
/// cross-covariance `H = Σ (p_i − p̄)(x_i − x̄)ᵀ` that the caller built itself
/// (the R5 Monte-Carlo assembles it from precomputed parts): the rotation
/// maximising `tr(R H)`, i.e. `V D Uᵀ` of [`CrossCovariance::solve`].
/// `guess` is any rotation; near the answer (e.g. the true pose in a
/// simulation) it saves eigenvalue iterations, and the answer does not depend
/// on it beyond rounding.
pub fn rotation_near(h: &Mat3, guess: &Mat3) -> Result<Mat3, RegistrationError> {
    if !h.iter().all(|v| v.is_finite()) {
        return Err(RegistrationError::NonFinite);
    }
    rotation_from(h, (guess * h).trace())
}

/// [`quaternion_rotation`] from the starting value `start`, else the SVD.
pub(crate) fn rotation_from(h: &Mat3, start: f64) -> Result<Mat3, RegistrationError> {
    match quaternion_rotation(h, start) {
        Some(r) => Ok(r),
        None => svd_rotation(h),
    }
}

/// The rotation of docs/method.md §3.1 by SVD: `H = U S Vᵀ`, `R = V D Uᵀ`,
/// `D = diag(1, 1, sign det(V Uᵀ))` (on the axis of the smallest singular value).
fn svd_rotation(h: &Mat3) -> Result<Mat3, RegistrationError> {
    let svd = SVD::new(*h, true, true);
    let s = svd.singular_values;
    let (s_max, s_mid) = sorted_top_two(&s);
    if s_max <= 0.0 || s_mid <= DEGENERACY_RATIO * s_max {
        return Err(RegistrationError::Degenerate);
    }
    let u = svd.u.expect("u requested");
    let v = svd.v_t.expect("v_t requested").transpose();
    let mut d = Mat3::identity();
    if (v * u.transpose()).determinant() < 0.0 {
        // The reflection guard flips the axis of the smallest singular value.
        let k = (0..3).min_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap_or(2);
        d[(k, k)] = -1.0;
    }
    Ok(v * d * u.transpose())
}

/// Smallest relative gap `(λ₁ − λ₂) / λ₁` between the two largest eigenvalues
/// of Horn's matrix `N` for the quaternion path; below it (sets near
/// collinear, or reflected with `σ₂ ≈ σ₃`) the optimum is ill-determined and
/// the SVD decides. The eigenvector error of the quaternion path is about
/// `ε / gap`, so this keeps it below 1e-12.
pub(crate) const QUATERNION_MIN_GAP: f64 = 1e-3;
/// Newton iterations on the characteristic polynomial before giving up.
pub(crate) const QUATERNION_MAX_ITERATIONS: usize = 60;
/// Relative Newton step at which `λ₁` is taken as converged: the iteration is
/// quadratic, so the error left is below `3 (step/λ)² / gap` ≈ 1e-17.
pub(crate) const QUATERNION_STEP_TOLERANCE: f64 = 1e-10;

/// The rotation of [`svd_rotation`] by Horn's quaternion method (Horn 1987),
/// with the largest eigenvalue found by Newton's method on the characteristic
/// polynomial (Theobald 2005, "QCP"), for `H = Σ (p_i − p̄)(x_i − x̄)ᵀ`.
///
/// `tr(R H) = qᵀ N q` for the unit quaternion `q` of `R`, with `N` the
/// symmetric, traceless 4 × 4 matrix built from `H`; the maximum over all
/// rotations (which is the reflection-guarded SVD solution, `σ₁ + σ₂ ± σ₃`)
/// is the largest eigenvalue `λ₁` of `N`, reached at its eigenvector. `N`'s
/// characteristic polynomial is `P(λ) = λ⁴ − 2|H|²_F λ² − 8 det H λ + det N`.
///
/// Newton starts from `start` when `start > |H|_F/√3` (so `P'' > 0` beyond
/// it) and `P'(start) > 0`: then `P` is convex and increasing on
/// `[start, ∞)`, so either `P(start) ≤ 0` and the one root there is `λ₁`, or
/// `start` is above every root; either way the iteration converges to `λ₁`
/// (monotonically after the first step). Good starts are `E₀` of
/// [`CrossCovariance::solve`] (an upper bound) and `tr(R₀ H)` for a rotation
/// `R₀` near the answer (a lower bound); otherwise it starts from the upper
/// bound `√3 |H|_F`. The eigenvector is the row of `adj(N − λ₁ I) ∝ q qᵀ`
/// with the largest diagonal entry. `None` (use the SVD) when the gap below
/// `λ₁` is under [`QUATERNION_MIN_GAP`], or on non-convergence or non-finite
/// input.
fn quaternion_rotation(h: &Mat3, start: f64) -> Option<Mat3> {
    let s = |r: usize, c: usize| h[(r, c)];
    let (sxx, sxy, sxz, syx, syy, syz, szx, szy, szz) =
        (s(0, 0), s(0, 1), s(0, 2), s(1, 0), s(1, 1), s(1, 2), s(2, 0), s(2, 1), s(2, 2));
    let mut n = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let norm2 = h.norm_squared();
    let (c2, c1, c0) = (-2.0 * norm2, -8.0 * h.determinant(), det4(&n));
    let slope = |l: f64| (4.0 * l * l + 2.0 * c2) * l + c1;
    let upper = (3.0 * norm2).sqrt();
    let usable = start > (norm2 / 3.0).sqrt() && start < upper && slope(start) > 0.0;
    let mut lambda = if usable { start } else { upper };
    if !(lambda > 0.0 && lambda.is_finite() && c0.is_finite()) {
        return None;
    }
    let mut converged = false;
    for _ in 0..QUATERNION_MAX_ITERATIONS {
        let l2 = lambda * lambda;
        let p = (l2 + c2) * l2 + c1 * lambda + c0;
        let dp = slope(lambda);
        if dp.is_nan() || dp <= 0.0 {
            return None;
        }
        let step = p / dp;
        lambda -= step;
        if step.abs() <= QUATERNION_STEP_TOLERANCE * lambda {
            converged = true;
            break;
        }
    }
    if !converged {
        return None;
    }
    for (k, row) in n.iter_mut().enumerate() {
        row[k] -= lambda;
    }
    // adj(N − λ₁I) = Π_{i>1}(λ_i − λ₁) q qᵀ: the row with the largest
    // diagonal entry (in magnitude, at least a quarter of |Π|, and
    // |Π| ≤ gap · (2λ₁)²) is the best-conditioned multiple of q.
    let adj = cofactors4(&n);
    let j = (0..4).max_by(|&a, &b| adj[a][a].abs().total_cmp(&adj[b][b].abs())).unwrap_or(0);
    let d = adj[j][j].abs();
    if d.is_nan() || d < 4.0 * QUATERNION_MIN_GAP * lambda * lambda * lambda {
        return None;
    }
    let q = adj[j];
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let [w, x, y, z] = q.map(|v| v / norm);
    Some(Mat3::new(
        w * w + x * x - y * y - z * z,
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        w * w - x * x + y * y - z * z,
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        w * w - x * x - y * y + z * z,
    ))
}

/// The cofactor matrix `C_ij = (−1)^{i+j} M_ij` of a 4 × 4 matrix (the
/// transpose of its adjugate), from the 2 × 2 minors of its first two and its
/// last two rows.
fn cofactors4(a: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let (a0, a1, a2, a3) = (&a[0], &a[1], &a[2], &a[3]);
    // s: minors of rows 2, 3; t: minors of rows 0, 1 (columns k < l).
    let s = |k: usize, l: usize| a2[k] * a3[l] - a2[l] * a3[k];
    let t = |k: usize, l: usize| a0[k] * a1[l] - a0[l] * a1[k];
    let (s01, s02, s03, s12, s13, s23) = (s(0, 1), s(0, 2), s(0, 3), s(1, 2), s(1, 3), s(2, 3));
    let (t01, t02, t03, t12, t13, t23) = (t(0, 1), t(0, 2), t(0, 3), t(1, 2), t(1, 3), t(2, 3));
    // The 3 × 3 minors of rows (r, 2, 3), resp. (0, 1, r), leaving out column k.
    let lower = |r: &[f64; 4]| {
        [
            r[1] * s23 - r[2] * s13 + r[3] * s12,
            r[0] * s23 - r[2] * s03 + r[3] * s02,
            r[0] * s13 - r[1] * s03 + r[3] * s01,
            r[0] * s12 - r[1] * s02 + r[2] * s01,
        ]
    };
    let upper = |r: &[f64; 4]| {
        [
            r[1] * t23 - r[2] * t13 + r[3] * t12,
            r[0] * t23 - r[2] * t03 + r[3] * t02,
            r[0] * t13 - r[1] * t03 + r[3] * t01,
            r[0] * t12 - r[1] * t02 + r[2] * t01,
        ]
    };
    let (m0, m1, m2, m3) = (lower(a1), lower(a0), upper(a3), upper(a2));
    [
        [m0[0], -m0[1], m0[2], -m0[3]],
        [-m1[0], m1[1], -m1[2], m1[3]],
        [m2[0], -m2[1], m2[2], -m2[3]],
        [-m3[0], m3[1], -m3[2], m3[3]],
    ]
}

/// Determinant of a 4 × 4 matrix by the Laplace expansion in 2 × 2 minors of
/// its first two and last two rows.
fn det4(a: &[[f64; 4]; 4]) -> f64 {
    let lo = |c0: usize, c1: usize| a[0][c0] * a[1][c1] - a[0][c1] * a[1][c0];
    let hi = |c0: usize, c1: usize| a[2][c0] * a[3][c1] - a[2][c1] * a[3][c0];
    lo(0, 1) * hi(2, 3) - lo(0, 2) * hi(1, 3) + lo(0, 3) * hi(1, 2) + lo(1, 2) * hi(0, 3) - lo(1, 3) * hi(0, 2)
        + lo(2, 3) * hi(0, 1)
}

fn sorted_top_two(s: &nalgebra::Vector3<f64>) -> (f64, f64) {
    let mut v = [s[0], s[1], s[2]];
    v.sort_by(|a, b| b.total_cmp(a));
    (v[0], v[1])
}

/// Registers tool points `tool[i]` onto measured points `measured[i]`
/// (docs/method.md §3.1), returning `x = R·p + T`.
pub fn register(tool: &[Vec3], measured: &[Vec3]) -> Result<Rigid, RegistrationError> {
    if tool.len() != measured.len() {
        return Err(RegistrationError::LengthMismatch { tool: tool.len(), measured: measured.len() });
    }
    register_pairs(tool.iter().zip(measured))
}

/// Registers the correspondences `(p_i, x_i)` of an iterator (docs/method.md §3.1);
/// used for the markers seen in a frame without collecting them.
pub fn register_pairs<'a>(
    pairs: impl Iterator<Item = (&'a Vec3, &'a Vec3)> + Clone,
) -> Result<Rigid, RegistrationError> {
    let Some((p0, x0)) = pairs.clone().next() else {
        return Err(RegistrationError::TooFewMarkers(0));
    };
    let mut acc = CrossCovariance::new(*p0, *x0);
    for (p, x) in pairs {
        if !(p.iter().all(|v| v.is_finite()) && x.iter().all(|v| v.is_finite())) {
            return Err(RegistrationError::NonFinite);
        }
        acc.add(p, x);
    }
    acc.solve()
}

/// Fiducial registration error of each marker, `FRE_i = R·p_i + T − x_i`
/// (docs/method.md §1), for a transform from [`register`].
pub fn fre(tool: &[Vec3], measured: &[Vec3], transform: &Rigid) -> Vec<Vec3> {
    tool.iter().zip(measured).map(|(p, x)| transform.apply(p) - x).collect()
}

/// RMS of the FRE magnitudes, `sqrt(mean |FRE_i|²)`.
pub fn fre_rms(tool: &[Vec3], measured: &[Vec3], transform: &Rigid) -> f64 {
    let n = tool.len().max(1) as f64;
    (tool.iter().zip(measured).map(|(p, x)| (transform.apply(p) - x).norm_squared()).sum::<f64>() / n).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{is_rotation, rot_x, rot_y, rot_z};
    use proptest::prelude::*;

    fn arb_rotation() -> impl Strategy<Value = Mat3> {
        (-180.0..180.0f64, -90.0..90.0f64, -180.0..180.0f64).prop_map(|(a, b, c)| rot_z(a) * rot_y(b) * rot_x(c))
    }

    fn arb_points() -> impl Strategy<Value = Vec<Vec3>> {
        prop::collection::vec((-100.0..100.0f64, -100.0..100.0f64, -100.0..100.0f64), 3..=30)
            .prop_map(|v| v.into_iter().map(|(x, y, z)| Vec3::new(x, y, z)).collect::<Vec<Vec3>>())
            // Keep only well-spread sets, as tools are: the second principal
            // scatter at least 1 % of the first (in-plane spread at least a
            // tenth of the longest), so the rotation's condition number
            // σ₁/(σ₂ ± σ₃) stays below about 100 and the tolerances below
            // hold. Arbitrary cross-covariances, thin ones included, are the
            // matter of `quaternion_path_equals_svd_path_on_any_matrix`.
            .prop_filter("non-degenerate", |pts: &Vec<Vec3>| {
                let c = crate::geometry::centroid(pts);
                let s: Mat3 = pts.iter().map(|p| (p - c) * (p - c).transpose()).sum();
                let mut e: Vec<f64> = s.symmetric_eigenvalues().iter().copied().collect();
                e.sort_by(f64::total_cmp);
                e[1] > 1.0 && e[1] > 1e-2 * e[2]
            })
    }

    proptest! {
        #[test]
        fn recovers_noise_free_transform(r in arb_rotation(), t in (-3000.0..3000.0f64, -3000.0..3000.0f64, -3000.0..3000.0f64), pts in arb_points()) {
            let truth = Rigid { rotation: r, translation: Vec3::new(t.0, t.1, t.2) };
            let measured: Vec<Vec3> = pts.iter().map(|p| truth.apply(p)).collect();
            let est = register(&pts, &measured).unwrap();
            prop_assert!(is_rotation(&est.rotation, 1e-12));
            prop_assert!((est.rotation - r).abs().max() < 1e-9);
            prop_assert!((est.translation - truth.translation).abs().max() < 1e-9);
        }

        #[test]
        fn planar_sets_never_reflect(r in arb_rotation(), n in 3usize..12) {
            // Planar sets are where the reflection guard matters (det(VUᵀ) = ±1 both fit).
            let pts: Vec<Vec3> = (0..n).map(|i| { let a = i as f64 * 2.4; Vec3::new(40.0 * a.cos(), 25.0 * a.sin() + i as f64, 0.0) }).collect();
            let truth = Rigid { rotation: r, translation: Vec3::new(-200.0, 50.0, -2200.0) };
            let measured: Vec<Vec3> = pts.iter().map(|p| truth.apply(p)).collect();
            let est = register(&pts, &measured).unwrap();
            prop_assert!((est.rotation.determinant() - 1.0).abs() < 1e-12);
            prop_assert!((est.rotation - r).abs().max() < 1e-9);
        }
    }

    /// `σ₁ / (σ₂ ± σ₃)` of `H` (minus when det H < 0): the sensitivity of the
    /// registration rotation to rounding in `H`.
    fn rotation_condition(h: &Mat3) -> f64 {
        let mut s: Vec<f64> = h.singular_values().iter().copied().collect();
        s.sort_by(|a, b| b.total_cmp(a));
        let third = if h.determinant() < 0.0 { -s[2] } else { s[2] };
        s[0] / (s[1] + third)
    }

    /// Optimality residual `|skew(R H)| / |H|`: zero at the exact answer.
    fn optimality_residual(h: &Mat3, r: &Mat3) -> f64 {
        let m = r * h;
        (m - m.transpose()).norm() / h.norm()
    }

    /// The fast rotation equals the SVD one to 1e-12 plus what the two
    /// results' optimality residuals allow: to first order a rotation is
    /// `κ·residual` from the exact optimum, κ = σ₁/(σ₂ ± σ₃). For
    /// well-conditioned bodies that is 1e-12; for thin sets it is the SVD that
    /// carries the larger residual (1e-13 against 1e-16 for the quaternion path).
    /// The fast result must also be at least as optimal (objective) and as
    /// accurate (residual) as the SVD one, up to the quaternion path's own
    /// error: its eigenvector is `ε / gap` off, and the relative gap of `N` is
    /// about `2/κ`, so its residual may grow as `κ` (2.7e-14 against the SVD's
    /// 1.3e-15 for a three-point set with κ = 567).
    fn agrees_with_svd(h: &Mat3, fast: &Mat3, slow: &Mat3) -> bool {
        let (rf, rs) = (optimality_residual(h, fast), optimality_residual(h, slow));
        let kappa = rotation_condition(h);
        let close = (fast - slow).abs().max() <= 1e-12 + 4.0 * kappa * (rf + rs);
        let as_optimal = (fast * h).trace() >= (slow * h).trace() - 1e-14 * h.norm();
        let as_accurate = rf <= 10.0 * rs + 1e-14 * kappa.max(1.0);
        close && as_optimal && as_accurate
    }

    fn centred_cross_covariance(p: &[Vec3], x: &[Vec3]) -> Mat3 {
        let (pc, xc) = (crate::geometry::centroid(p), crate::geometry::centroid(x));
        p.iter().zip(x).map(|(a, b)| (a - pc) * (b - xc).transpose()).sum()
    }

    /// Horn's matrix `N` of `H`, built directly (not through the closed form).
    fn horn_matrix(h: &Mat3) -> nalgebra::Matrix4<f64> {
        let s = |r: usize, c: usize| h[(r, c)];
        let (sxx, sxy, sxz, syx, syy, syz, szx, szy, szz) =
            (s(0, 0), s(0, 1), s(0, 2), s(1, 0), s(1, 1), s(1, 2), s(2, 0), s(2, 1), s(2, 2));
        nalgebra::Matrix4::new(
            sxx + syy + szz,
            syz - szy,
            szx - sxz,
            sxy - syx,
            syz - szy,
            sxx - syy - szz,
            sxy + syx,
            szx + sxz,
            szx - sxz,
            sxy + syx,
            -sxx + syy - szz,
            syz + szy,
            sxy - syx,
            szx + sxz,
            syz + szy,
            -sxx - syy + szz,
        )
    }

    /// `det(N − λI)` of Horn's matrix, by the Laplace expansion: checks the
    /// closed-form coefficients of the characteristic polynomial.
    fn horn_char_poly_direct(h: &Mat3, lambda: f64) -> f64 {
        (horn_matrix(h) - nalgebra::Matrix4::identity() * lambda).determinant()
    }

    /// Whether `N`'s spectrum is comfortably (twice) inside what the guard of
    /// [`quaternion_rotation`] accepts: `|Π_{i>1}(λ₁ − λ_i)| / 4`, the least
    /// its largest adjugate diagonal can be, at least `8 · QUATERNION_MIN_GAP · λ₁³`.
    fn well_separated(h: &Mat3) -> bool {
        let mut l: Vec<f64> = horn_matrix(h).symmetric_eigenvalues().iter().copied().collect();
        l.sort_by(|a, b| b.total_cmp(a));
        let product: f64 = l[1..].iter().map(|li| l[0] - li).product();
        product / 4.0 >= 8.0 * QUATERNION_MIN_GAP * l[0].powi(3)
    }

    proptest! {
        #[test]
        fn quaternion_path_equals_svd_path(
            r in arb_rotation(),
            pts in arb_points(),
            noise in prop::collection::vec((-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64), 30),
            scale in 0.0..2.0f64,
            flat in any::<bool>(),
        ) {
            // Flat sets (the standard pointer's markers share a plane) have
            // det H ≈ 0 of either sign: the guard's case.
            let pts: Vec<Vec3> = if flat { pts.iter().map(|p| Vec3::new(p.x, p.y, 0.0)).collect() } else { pts };
            let truth = Rigid { rotation: r, translation: Vec3::new(-235.0, -140.0, -2206.0) };
            let measured: Vec<Vec3> = pts.iter().zip(&noise).map(|(p, e)| truth.apply(p) + scale * Vec3::new(e.0, e.1, e.2)).collect();
            let h = centred_cross_covariance(&pts, &measured);
            let (pc, xc) = (crate::geometry::centroid(&pts), crate::geometry::centroid(&measured));
            let e0 = 0.5 * pts.iter().zip(&measured).map(|(p, x)| (p - pc).norm_squared() + (x - xc).norm_squared()).sum::<f64>();
            let Ok(slow) = svd_rotation(&h) else { return Ok(()) };
            let fast = quaternion_rotation(&h, e0);
            // Whenever N's top eigenvalue is well separated the quaternion
            // path is taken; thin sets (flat, or spread mostly along one line)
            // may fall back to the SVD.
            prop_assert!(fast.is_some() || !well_separated(&h));
            if let Some(fast) = fast {
                prop_assert!(agrees_with_svd(&h, &fast, &slow), "{fast} vs {slow}");
                prop_assert!(is_rotation(&fast, 1e-13));
            }
        }

        #[test]
        fn quaternion_path_equals_svd_path_on_any_matrix(m in prop::array::uniform9(-1.0..1.0f64), rank2 in any::<bool>(), start in -1.0..4.0f64) {
            let mut h = Mat3::from_row_slice(&m);
            if rank2 {
                h.set_column(2, &(h.column(0) * 0.3 - h.column(1) * 0.7));
            }
            // Any starting value, above or below λ₁: the same answer.
            if let (Some(fast), Ok(slow)) = (quaternion_rotation(&h, start), svd_rotation(&h)) {
                prop_assert!(agrees_with_svd(&h, &fast, &slow), "{fast} vs {slow}");
                prop_assert!(is_rotation(&fast, 1e-13));
            }
        }

        #[test]
        fn rotation_near_is_the_rotation_from_any_guess(
            r in arb_rotation(),
            guess in arb_rotation(),
            pts in arb_points(),
            noise in prop::collection::vec((-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64), 30),
        ) {
            // A guess anywhere (a lower bound tr(R₀H) of any size, or negative):
            // the same answer as the SVD; from the truth, likewise.
            let truth = Rigid { rotation: r, translation: Vec3::new(-235.0, -140.0, -2206.0) };
            let measured: Vec<Vec3> = pts.iter().zip(&noise).map(|(p, e)| truth.apply(p) + 0.3 * Vec3::new(e.0, e.1, e.2)).collect();
            let h = centred_cross_covariance(&pts, &measured);
            let slow = svd_rotation(&h).unwrap();
            for g in [guess, r] {
                let fast = rotation_near(&h, &g).unwrap();
                prop_assert!(agrees_with_svd(&h, &fast, &slow), "{fast} vs {slow}");
            }
        }

        #[test]
        fn horn_characteristic_polynomial(m in prop::array::uniform9(-1.0..1.0f64), lambda in -3.0..3.0f64) {
            let h = Mat3::from_row_slice(&m);
            let l2 = lambda * lambda;
            let closed = (l2 - 2.0 * h.norm_squared()) * l2 - 8.0 * h.determinant() * lambda;
            let direct = horn_char_poly_direct(&h, lambda);
            // det N is the constant term: compare the λ-dependent part.
            let constant = horn_char_poly_direct(&h, 0.0);
            prop_assert!((closed + constant - direct).abs() < 1e-12 * (1.0 + l2 * l2 + direct.abs()));
        }
    }

    #[test]
    fn quaternion_path_is_taken_for_the_canonical_kinds_of_body() {
        // A well-spread body, a planar one (the standard pointer's markers
        // share a plane, so det H = 0 up to noise) and a reflection (det H < 0):
        // all are solved without the SVD, to its answer.
        let pts: Vec<Vec3> = (0..8)
            .map(|i| {
                let a = i as f64;
                Vec3::new(50.0 * a.cos(), 60.0 * a.sin(), 15.0 * (i % 3) as f64)
            })
            .collect();
        let truth = Rigid {
            rotation: rot_x(40.0) * rot_y(-25.0) * rot_z(170.0),
            translation: Vec3::new(-235.0, -140.0, -2206.0),
        };
        let flat: Vec<Vec3> = pts.iter().map(|p| Vec3::new(p.x, p.y, 0.0)).collect();
        let mirrored: Vec<Vec3> = pts.iter().map(|p| Vec3::new(-p.x, p.y, p.z)).collect();
        for (body, measured) in [
            (
                &pts,
                pts.iter()
                    .enumerate()
                    .map(|(i, p)| truth.apply(p) + Vec3::new(0.02, -0.03, 0.1) * (i as f64).sin())
                    .collect::<Vec<_>>(),
            ),
            (&flat, flat.iter().map(|p| truth.apply(p) + Vec3::new(0.01, -0.02, 0.05) * p.x.sin()).collect()),
            (&pts, mirrored.clone()),
        ] {
            let h = centred_cross_covariance(body, &measured);
            let fast = quaternion_rotation(&h, f64::INFINITY).expect("the quaternion path converges");
            assert!((fast - svd_rotation(&h).unwrap()).abs().max() < 1e-12);
        }
        // The collinear set is left to the SVD, which refuses it.
        let line: Vec<Vec3> = (0..5).map(|i| Vec3::new(i as f64, 2.0 * i as f64, -(i as f64))).collect();
        let h = centred_cross_covariance(&line, &line);
        assert!(quaternion_rotation(&h, f64::INFINITY).is_none());
    }

    #[test]
    fn nearest_rotation_projects_and_keeps_rotations() {
        let r = rot_x(20.0) * rot_z(-35.0);
        assert!((nearest_rotation(&r).unwrap() - r).abs().max() < 1e-15);
        // A recorded block 5e-4 off orthonormal (a PLUS recording's size):
        // the projection is a rotation, moves it by about that much, and is
        // closer to it than the rotation it was made from.
        let skewed = r * (Mat3::identity() + Mat3::new(5e-4, 1e-4, 0.0, 1e-4, -3e-4, 2e-4, 0.0, 2e-4, 1e-4));
        let q = nearest_rotation(&skewed).unwrap();
        assert!(is_rotation(&q, 1e-14));
        assert!((q - skewed).norm() <= (r - skewed).norm() + 1e-15);
        assert!((q - skewed).abs().max() < 1e-3);
        // A reflection is guarded: the answer is a proper rotation.
        let reflected = r * Mat3::from_diagonal(&Vec3::new(1.0, 1.0, -1.0));
        assert!((nearest_rotation(&reflected).unwrap().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn reflection_trap() {
        // Measured points are the mirror image of the tool: the best proper
        // rotation is returned, never the reflection.
        let pts = vec![
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 2.0, 0.0),
            Vec3::new(0.0, 0.0, 3.0),
            Vec3::new(1.0, 1.0, 1.0),
        ];
        let mirrored: Vec<Vec3> = pts.iter().map(|p| Vec3::new(-p.x, p.y, p.z)).collect();
        let est = register(&pts, &mirrored).unwrap();
        assert!((est.rotation.determinant() - 1.0).abs() < 1e-12);
        assert!(is_rotation(&est.rotation, 1e-12));
    }

    #[test]
    fn degenerate_sets_are_refused() {
        let two = vec![Vec3::zeros(), Vec3::x()];
        assert_eq!(register(&two, &two), Err(RegistrationError::TooFewMarkers(2)));
        let same = vec![Vec3::new(1.0, 2.0, 3.0); 4];
        assert_eq!(register(&same, &same), Err(RegistrationError::Degenerate));
        let line: Vec<Vec3> = (0..5).map(|i| Vec3::new(i as f64, 2.0 * i as f64, -(i as f64))).collect();
        assert_eq!(register(&line, &line), Err(RegistrationError::Degenerate));
        let mut bad = line.clone();
        bad[0].x = f64::NAN;
        assert_eq!(register(&bad, &line), Err(RegistrationError::NonFinite));
        assert!(matches!(register(&line[..3], &line), Err(RegistrationError::LengthMismatch { .. })));
    }

    #[test]
    fn cross_covariance_remove_matches_rebuild() {
        let pts: Vec<Vec3> = (0..6)
            .map(|i| {
                let a = i as f64;
                Vec3::new(30.0 * a.cos(), 40.0 * a.sin(), 3.0 * a)
            })
            .collect();
        let truth = Rigid { rotation: rot_x(25.0) * rot_y(-10.0), translation: Vec3::new(-235.0, -140.0, -2206.0) };
        let measured: Vec<Vec3> =
            pts.iter().enumerate().map(|(i, p)| truth.apply(p) + Vec3::new(0.01 * i as f64, -0.02, 0.005)).collect();
        let mut acc = CrossCovariance::new(pts[0], measured[0]);
        for (p, x) in pts.iter().zip(&measured) {
            acc.add(p, x);
        }
        acc.remove(&pts[2], &measured[2]);
        let mut keep_p = pts.clone();
        keep_p.remove(2);
        let mut keep_x = measured.clone();
        keep_x.remove(2);
        let a = acc.solve().unwrap();
        let b = register(&keep_p, &keep_x).unwrap();
        assert!((a.rotation - b.rotation).abs().max() < 1e-12);
        assert!((a.translation - b.translation).abs().max() < 1e-9);
        assert!(fre_rms(&keep_p, &keep_x, &b) > 0.0);
    }
}
