//! Rigid point-set registration by orthogonal Procrustes (Arun 1987 /
//! Umeyama 1991) with the reflection guard, REFERENCE.md §3.1, and the FRE
//! of REFERENCE.md §1.

use crate::geometry::{Mat3, Rigid, Vec3, skew};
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
/// loop of REFERENCE.md §3.5 removes one marker from a full frame).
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
}

impl CrossCovariance {
    /// Empty sums with the given origins.
    pub fn new(origin_p: Vec3, origin_x: Vec3) -> Self {
        Self { origin_p, origin_x, n: 0, sum_p: Vec3::zeros(), sum_x: Vec3::zeros(), sum_px: Mat3::zeros() }
    }

    /// Add the correspondence `p ↦ x`.
    #[inline]
    pub fn add(&mut self, p: &Vec3, x: &Vec3) {
        let (a, b) = (p - self.origin_p, x - self.origin_x);
        self.n += 1;
        self.sum_p += a;
        self.sum_x += b;
        self.sum_px += a * b.transpose();
    }

    /// Remove a correspondence previously added.
    #[inline]
    pub fn remove(&mut self, p: &Vec3, x: &Vec3) {
        let (a, b) = (p - self.origin_p, x - self.origin_x);
        self.n -= 1;
        self.sum_p -= a;
        self.sum_x -= b;
        self.sum_px -= a * b.transpose();
    }

    /// Number of correspondences.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether no correspondence has been added.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The least-squares rigid transform (REFERENCE.md §3.1): with
    /// `H = Σ (p_i − p̄)(x_i − x̄)ᵀ = U S Vᵀ`, `R = V D Uᵀ`,
    /// `D = diag(1, 1, sign det(V Uᵀ))`, `T = x̄ − R p̄`.
    pub fn solve(&self) -> Result<Rigid, RegistrationError> {
        let (pm, xm, h) = self.centred()?;
        // Fast exact path (polar factor by scaled Newton, on `H` augmented by
        // its cofactor so that planar bodies take it too); the SVD path
        // handles reflections, near-degenerate sets and non-convergence.
        let rotation = match polar_rotation_augmented(&h) {
            Some(r) => r,
            None => svd_rotation(&h)?,
        };
        Ok(self.with_rotation(rotation, &pm, &xm))
    }

    /// The same transform as [`CrossCovariance::solve`] (to rounding, ~1e-15),
    /// faster when `guess` is a rotation close to the answer — e.g. the
    /// full-frame rotation when one marker is left out (REFERENCE.md §3.5).
    /// Newton's method on `max tr(R H)` over rotations from `guess`; when it
    /// does not converge to a certified maximum this falls back to `solve`.
    pub fn solve_near(&self, guess: &Mat3) -> Result<Rigid, RegistrationError> {
        let (pm, xm, h) = self.centred()?;
        match newton_rotation(&h, guess) {
            Some(rotation) => Ok(self.with_rotation(rotation, &pm, &xm)),
            None => self.solve(),
        }
    }

    /// Centroids (relative to the origins) and the centred cross-covariance `H`.
    fn centred(&self) -> Result<(Vec3, Vec3, Mat3), RegistrationError> {
        if self.n < 3 {
            return Err(RegistrationError::TooFewMarkers(self.n));
        }
        let nf = self.n as f64;
        let pm = self.sum_p / nf;
        let xm = self.sum_x / nf;
        let h = self.sum_px - nf * pm * xm.transpose();
        if !h.iter().all(|v| v.is_finite()) {
            return Err(RegistrationError::NonFinite);
        }
        Ok((pm, xm, h))
    }

    /// `T = x̄ − R p̄` in absolute coordinates.
    fn with_rotation(&self, rotation: Mat3, pm: &Vec3, xm: &Vec3) -> Rigid {
        let translation = (xm + self.origin_x) - rotation * (pm + self.origin_p);
        Rigid { rotation, translation }
    }
}

/// The rotation of REFERENCE.md §3.1 by SVD: `H = U S Vᵀ`, `R = V D Uᵀ`,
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

/// Smallest `det(H) / |H|_F³` for the fast path: it bounds `σ_min / σ_max`
/// from below, so sets near planar, collinear or reflected go to the SVD.
const POLAR_MIN_DET_RATIO: f64 = 1e-6;
/// Newton iterations before giving up on the fast path.
const POLAR_MAX_ITERATIONS: usize = 30;

/// The same rotation as [`svd_rotation`] when `det H > 0`: with `H = U S Vᵀ`,
/// `Hᵀ = (V Uᵀ)(U S Uᵀ)`, so `R = V Uᵀ` is the orthogonal polar factor of `Hᵀ`.
/// Computed by Higham's scaled Newton iteration
/// `X ← (γX + γ⁻¹X⁻ᵀ)/2`, `γ = (|X⁻¹|_F / |X|_F)^½` (Higham 1986), with
/// `X⁻ᵀ = cof(X) / det X`. `None` (use the SVD) when `det H` is not clearly
/// positive, when it does not converge, or when the result is not orthonormal
/// to 1e-13.
fn polar_rotation(h: &Mat3) -> Option<Mat3> {
    let norm = h.norm();
    if !(norm > 0.0 && norm.is_finite()) {
        return None;
    }
    let mut x = h.transpose() / norm;
    let det0 = x.determinant();
    if det0.is_nan() || det0 <= POLAR_MIN_DET_RATIO {
        return None;
    }
    let mut scaled = true;
    for _ in 0..POLAR_MAX_ITERATIONS {
        let (c0, c1, c2) = (x.column(0), x.column(1), x.column(2));
        let cof = Mat3::from_columns(&[c1.cross(&c2), c2.cross(&c0), c0.cross(&c1)]);
        let det = c0.dot(&cof.column(0));
        if !(det > 0.0 && det.is_finite()) {
            return None;
        }
        let inv_t = cof / det;
        let g = if scaled { (inv_t.norm() / x.norm()).sqrt() } else { 1.0 };
        let next = (x * g + inv_t / g) * 0.5;
        let delta = (next - x).norm();
        x = next;
        scaled = delta > 1e-2;
        if delta < 1e-9 {
            let e = x.transpose() * x - Mat3::identity();
            return e.iter().all(|v| v.abs() < 1e-13).then_some(x);
        }
    }
    None
}

/// [`polar_rotation`] of `H + cof(H) / |H|_F`, which has the same rotation.
///
/// With the signed SVD `H = U S Vᵀ` (`det U = det V = 1`, `S₃ < 0` when
/// `det H < 0`), `cof(H) = U cof(S) Vᵀ`, `cof(S) = diag(S₂S₃, S₁S₃, S₁S₂)`, so
/// the sum is `U S' Vᵀ` with `S'_k = S_k + S_i S_j / |H|`: the same singular
/// vectors, and the guarded rotation `V Uᵀ` of [`svd_rotation`] is its polar
/// factor whenever every `S'_k > 0`. A planar body (`S₃ = 0`, e.g. the
/// standard pointer, whose markers share a plane) gets `S'₃ = S₁S₂/|H| > 0`,
/// and well-spread bodies get a better-conditioned start (fewer Newton
/// steps). When some `S'_k ≤ 0` (a clear reflection), the sum has `det ≤ 0`
/// and [`polar_rotation`] refuses it, as it does thin (near-collinear) sets.
fn polar_rotation_augmented(h: &Mat3) -> Option<Mat3> {
    let norm = h.norm();
    if !(norm > 0.0 && norm.is_finite()) {
        return None;
    }
    let (c0, c1, c2) = (h.column(0), h.column(1), h.column(2));
    let cof = Mat3::from_columns(&[c1.cross(&c2), c2.cross(&c0), c0.cross(&c1)]);
    polar_rotation(&(h + cof / norm))
}

/// Smallest `det K / (tr K)³` of the Newton Hessian `K` at the optimum: it
/// bounds `(σ₂ ± σ₃) / Σσ` from below, so near-degenerate sets go to `solve`.
const NEWTON_MIN_DET_RATIO: f64 = 1e-6;
/// Newton iterations before giving up on the warm start.
const NEWTON_MAX_ITERATIONS: usize = 8;

/// The rotation of [`svd_rotation`] by Newton's method from `guess`: maximise
/// `F(R) = tr(R H)` over rotations (the guarded SVD solution is its global
/// maximum). With `M = R H`, `R ← Cay(ω/2) R`, `ω = K⁻¹ g`, `g` the skew part
/// `(M₂₃ − M₃₂, M₃₁ − M₁₃, M₁₂ − M₂₁)` and `K = tr(M) I − sym(M)` the Hessian;
/// the Cayley map keeps `R` orthogonal and the convergence quadratic. In
/// quaternions `F` is a Rayleigh quotient, so a maximum with `K` positive
/// definite (checked by Sylvester's criterion, with margin) is the global one.
/// `None` when the guess is not near, `K` is not clearly positive definite, or
/// the result is not orthonormal to 1e-13.
fn newton_rotation(h: &Mat3, guess: &Mat3) -> Option<Mat3> {
    let mut r = *guess;
    for _ in 0..NEWTON_MAX_ITERATIONS {
        let m = r * h;
        let g = Vec3::new(m[(1, 2)] - m[(2, 1)], m[(2, 0)] - m[(0, 2)], m[(0, 1)] - m[(1, 0)]);
        let k = Mat3::identity() * m.trace() - (m + m.transpose()) * 0.5;
        let (c0, c1, c2) = (k.column(0), k.column(1), k.column(2));
        let cof = Mat3::from_columns(&[c1.cross(&c2), c2.cross(&c0), c0.cross(&c1)]);
        let det = c0.dot(&cof.column(0));
        let tr = k.trace();
        let minor2 = k[(0, 0)] * k[(1, 1)] - k[(0, 1)] * k[(1, 0)];
        if !(k[(0, 0)] > 0.0 && minor2 > 0.0 && det > NEWTON_MIN_DET_RATIO * tr * tr * tr && det.is_finite()) {
            return None;
        }
        // K is symmetric, so K⁻¹ = cof(K) / det K.
        let w = cof * g / det;
        let c = w * 0.5;
        let cx = skew(&c);
        r = (Mat3::identity() + (cx + cx * cx) * (2.0 / (1.0 + c.norm_squared()))) * r;
        if w.norm() < 1e-9 {
            let e = r.transpose() * r - Mat3::identity();
            return e.iter().all(|v| v.abs() < 1e-13).then_some(r);
        }
    }
    None
}

fn sorted_top_two(s: &nalgebra::Vector3<f64>) -> (f64, f64) {
    let mut v = [s[0], s[1], s[2]];
    v.sort_by(|a, b| b.total_cmp(a));
    (v[0], v[1])
}

/// Registers tool points `tool[i]` onto measured points `measured[i]`
/// (REFERENCE.md §3.1), returning `x = R·p + T`.
pub fn register(tool: &[Vec3], measured: &[Vec3]) -> Result<Rigid, RegistrationError> {
    if tool.len() != measured.len() {
        return Err(RegistrationError::LengthMismatch { tool: tool.len(), measured: measured.len() });
    }
    register_pairs(tool.iter().zip(measured))
}

/// Registers the correspondences `(p_i, x_i)` of an iterator (REFERENCE.md §3.1);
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
/// (REFERENCE.md §1), for a transform from [`register`].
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
            // Keep only well-spread sets: the smallest in-plane spread at least 1 mm.
            .prop_filter("non-degenerate", |pts: &Vec<Vec3>| {
                let c = crate::geometry::centroid(pts);
                let s: Mat3 = pts.iter().map(|p| (p - c) * (p - c).transpose()).sum();
                let mut e: Vec<f64> = s.symmetric_eigenvalues().iter().copied().collect();
                e.sort_by(f64::total_cmp);
                e[1] > 1.0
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
    /// carries the larger residual (1e-13 against 1e-16 for the fast paths).
    /// The fast result must also be at least as optimal (objective) and as
    /// accurate (residual) as the SVD one.
    fn agrees_with_svd(h: &Mat3, fast: &Mat3, slow: &Mat3) -> bool {
        let (rf, rs) = (optimality_residual(h, fast), optimality_residual(h, slow));
        let close = (fast - slow).abs().max() <= 1e-12 + 4.0 * rotation_condition(h) * (rf + rs);
        let as_optimal = (fast * h).trace() >= (slow * h).trace() - 1e-14 * h.norm();
        let as_accurate = rf <= 10.0 * rs + 1e-14;
        close && as_optimal && as_accurate
    }

    fn centred_cross_covariance(p: &[Vec3], x: &[Vec3]) -> Mat3 {
        let (pc, xc) = (crate::geometry::centroid(p), crate::geometry::centroid(x));
        p.iter().zip(x).map(|(a, b)| (a - pc) * (b - xc).transpose()).sum()
    }

    proptest! {
        #[test]
        fn polar_fast_path_equals_svd_path(
            r in arb_rotation(),
            pts in arb_points(),
            noise in prop::collection::vec((-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64), 30),
            scale in 0.0..2.0f64,
        ) {
            let truth = Rigid { rotation: r, translation: Vec3::new(-235.0, -140.0, -2206.0) };
            let measured: Vec<Vec3> = pts.iter().zip(&noise).map(|(p, e)| truth.apply(p) + scale * Vec3::new(e.0, e.1, e.2)).collect();
            let h = centred_cross_covariance(&pts, &measured);
            if let Some(fast) = polar_rotation(&h) {
                let slow = svd_rotation(&h).unwrap();
                prop_assert!(agrees_with_svd(&h, &fast, &slow), "{fast} vs {slow}");
                prop_assert!(is_rotation(&fast, 1e-12));
            }
        }

        #[test]
        fn polar_fast_path_equals_svd_path_on_any_matrix(m in prop::array::uniform9(-1.0..1.0f64)) {
            let h = Mat3::from_row_slice(&m);
            if let Some(fast) = polar_rotation(&h) {
                let slow = svd_rotation(&h).unwrap();
                prop_assert!(agrees_with_svd(&h, &fast, &slow), "{fast} vs {slow}");
            } else {
                // Only refused when det H is not clearly positive (or it did not converge).
                prop_assert!(h.determinant() <= POLAR_MIN_DET_RATIO * h.norm().powi(3) * (1.0 + 1e-12));
            }
        }
    }

    proptest! {
        #[test]
        fn augmented_polar_equals_svd_path(
            r in arb_rotation(),
            pts in arb_points(),
            planar in any::<bool>(),
            noise in prop::collection::vec((-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64), 30),
            scale in 0.0..2.0f64,
        ) {
            // Planar bodies (like the standard pointer) included: det H = 0 there.
            let pts: Vec<Vec3> = if planar { pts.iter().map(|p| Vec3::new(p.x, p.y, 0.0)).collect() } else { pts };
            let truth = Rigid { rotation: r, translation: Vec3::new(-235.0, -140.0, -2206.0) };
            let measured: Vec<Vec3> = pts.iter().zip(&noise).map(|(p, e)| truth.apply(p) + scale * Vec3::new(e.0, e.1, e.2)).collect();
            let h = centred_cross_covariance(&pts, &measured);
            if let (Some(fast), Ok(slow)) = (polar_rotation_augmented(&h), svd_rotation(&h)) {
                prop_assert!(agrees_with_svd(&h, &fast, &slow), "{fast} vs {slow}");
                prop_assert!(is_rotation(&fast, 1e-12));
            }
        }

        #[test]
        fn augmented_polar_equals_svd_path_on_any_matrix(m in prop::array::uniform9(-1.0..1.0f64), rank2 in any::<bool>()) {
            let mut h = Mat3::from_row_slice(&m);
            if rank2 {
                // A rank-2 matrix (a planar body's cross-covariance).
                let c = h.column(0) + 0.5 * h.column(1);
                h.set_column(2, &c);
            }
            if let Some(fast) = polar_rotation_augmented(&h) {
                let slow = svd_rotation(&h).unwrap();
                prop_assert!(agrees_with_svd(&h, &fast, &slow), "{fast} vs {slow}");
            }
        }
    }

    proptest! {
        #[test]
        fn warm_newton_equals_svd_path(
            r in arb_rotation(),
            pts in arb_points(),
            noise in prop::collection::vec((-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64), 30),
            scale in 0.0..0.5f64,
            off in (-0.05..0.05f64, -0.05..0.05f64, -0.05..0.05f64),
        ) {
            let truth = Rigid { rotation: r, translation: Vec3::new(-235.0, -140.0, -2206.0) };
            let measured: Vec<Vec3> = pts.iter().zip(&noise).map(|(p, e)| truth.apply(p) + scale * Vec3::new(e.0, e.1, e.2)).collect();
            let h = centred_cross_covariance(&pts, &measured);
            // A guess a few degrees off (leave-one-out starts much closer).
            let guess = rot_x(off.0.to_degrees()) * rot_y(off.1.to_degrees()) * rot_z(off.2.to_degrees()) * r;
            let slow = svd_rotation(&h);
            match newton_rotation(&h, &guess) {
                Some(fast) => {
                    let slow = slow.unwrap();
                    // 1e-12 for well-spread sets; thin (near-collinear) sets
                    // are allowed the rotation's own condition number
                    // σ₁/(σ₂ + σ₃) times 1e-13 — and the fast result must be
                    // at least as optimal as the SVD one.
                    prop_assert!(
                        agrees_with_svd(&h, &fast, &slow),
                        "cond {:e} diff {:e} residual fast {:e} svd {:e} objective fast − svd {:e} |H| {:e}",
                        rotation_condition(&h),
                        (fast - slow).abs().max(),
                        optimality_residual(&h, &fast),
                        optimality_residual(&h, &slow),
                        (fast * h).trace() - (slow * h).trace(),
                        h.norm()
                    );
                    prop_assert!(is_rotation(&fast, 1e-12));
                }
                None => {
                    // solve_near falls back to solve: same answer either way.
                    let mut acc = CrossCovariance::new(pts[0], measured[0]);
                    for (p, x) in pts.iter().zip(&measured) { acc.add(p, x); }
                    prop_assert_eq!(acc.solve_near(&guess), acc.solve());
                }
            }
        }

        #[test]
        fn warm_newton_on_any_matrix_is_the_global_maximum(m in prop::array::uniform9(-1.0..1.0f64), a in -180.0..180.0f64, b in -90.0..90.0f64) {
            // Even from a far guess, a certified result is the SVD one (or None).
            let h = Mat3::from_row_slice(&m);
            if let Some(fast) = newton_rotation(&h, &(rot_z(a) * rot_y(b))) {
                let slow = svd_rotation(&h).unwrap();
                prop_assert!(agrees_with_svd(&h, &fast, &slow), "{fast} vs {slow}");
            }
        }
    }

    #[test]
    fn solve_near_handles_planar_and_reflected_sets() {
        let pts: Vec<Vec3> = (0..6)
            .map(|i| {
                let a = i as f64 * 1.1;
                Vec3::new(30.0 * a.cos(), 40.0 * a.sin(), 0.0)
            })
            .collect();
        let truth = Rigid { rotation: rot_x(30.0) * rot_y(-20.0), translation: Vec3::new(-235.0, -140.0, -2206.0) };
        let measured: Vec<Vec3> =
            pts.iter().enumerate().map(|(i, p)| truth.apply(p) + Vec3::new(0.0, 0.0, 0.1 * (i as f64).cos())).collect();
        let mut acc = CrossCovariance::new(pts[0], measured[0]);
        for (p, x) in pts.iter().zip(&measured) {
            acc.add(p, x);
        }
        let near = acc.solve_near(&truth.rotation).unwrap();
        let svd = svd_rotation(&centred_cross_covariance(&pts, &measured)).unwrap();
        assert!((near.rotation - svd).abs().max() < 1e-12);
        assert!((near.translation - acc.solve().unwrap().translation).abs().max() < 1e-9);
        let line: Vec<Vec3> = (0..5).map(|i| Vec3::new(i as f64, 2.0 * i as f64, -(i as f64))).collect();
        let mut acc = CrossCovariance::new(line[0], line[0]);
        for p in &line {
            acc.add(p, p);
        }
        assert_eq!(acc.solve_near(&Mat3::identity()), Err(RegistrationError::Degenerate));
    }

    #[test]
    fn polar_fast_path_is_taken_for_spread_bodies() {
        // A well-spread, non-planar body: the fast path must converge (else the
        // leave-one-out loop silently runs at SVD speed).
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
        let measured: Vec<Vec3> = pts
            .iter()
            .enumerate()
            .map(|(i, p)| truth.apply(p) + Vec3::new(0.02, -0.03, 0.1) * (i as f64).sin())
            .collect();
        let h = centred_cross_covariance(&pts, &measured);
        let fast = polar_rotation(&h).expect("fast path converges");
        assert!((fast - svd_rotation(&h).unwrap()).abs().max() < 1e-12);
        // A planar body (the standard pointer's markers share a plane): det H = 0,
        // so the plain polar path refuses it but the augmented one converges.
        let flat: Vec<Vec3> = pts.iter().map(|p| Vec3::new(p.x, p.y, 0.0)).collect();
        let measured_flat: Vec<Vec3> =
            flat.iter().map(|p| truth.apply(p) + Vec3::new(0.01, -0.02, 0.05) * p.x.sin()).collect();
        let hf = centred_cross_covariance(&flat, &measured_flat);
        let fast_flat = polar_rotation_augmented(&hf).expect("augmented fast path converges on a planar body");
        assert!((fast_flat - svd_rotation(&hf).unwrap()).abs().max() < 1e-12);
        // A reflection (det H < 0) always takes the SVD path with its guard.
        let mirrored: Vec<Vec3> = pts.iter().map(|p| Vec3::new(-p.x, p.y, p.z)).collect();
        assert!(polar_rotation(&centred_cross_covariance(&pts, &mirrored)).is_none());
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
