//! Registrations in batches of [`LANES`] frames, structure of arrays, for the
//! Monte-Carlo kernels (docs/method.md §5; docs/performance.md "Batched
//! kernels").
//!
//! [`F4`] holds one quantity of four frames; its operations are element-wise
//! loops over `[f64; 4]` that LLVM turns into vector instructions when the
//! code is inlined into a function compiled for AVX2 (as
//! [`rotation_near_x4_avx2`], chosen at run time by [`has_avx2`]) and into
//! pairs of SSE2 instructions otherwise. The long chains (the quaternion
//! step here, the repeats of `sim::calibration`) are written against
//! `crate::lanes::Lane4` instead, whose AVX2 build keeps every operation in
//! one 256-bit register where LLVM would split `F4` chains in halves. Both
//! use only `+ − × ÷ √` and comparisons, never a fused multiply-add, so
//! every lane is computed with exactly the roundings of the scalar code it
//! mirrors: the result does not depend on the instruction set chosen at run
//! time, nor on which lane a frame lands in.
//!
//! [`rotation_near_x4`] is [`crate::registration::rotation_near`]
//! (docs/method.md §3.1: Horn's quaternion with Theobald's characteristic
//! polynomial) for four cross-covariances at once, written operation by
//! operation as the scalar code so that it returns the same bits; lanes the
//! quaternion path gives up on (an eigen-gap under 1e-3, non-convergence,
//! non-finite input) are handed to the scalar function, which decides them
//! by its SVD as before.

// Lane loops index several arrays by the lane `k`; iterators would hide that.
#![allow(clippy::needless_range_loop)]

use crate::geometry::{Mat3, Rigid, Vec3};
#[cfg(target_arch = "x86_64")]
use crate::lanes::Avx4;
use crate::lanes::Lane4;
use crate::registration::{
    CrossCovariance, QUATERNION_MAX_ITERATIONS, QUATERNION_MIN_GAP, QUATERNION_STEP_TOLERANCE, RegistrationError,
    rotation_from, rotation_near,
};
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Frames per batch of the batched registrations (docs/method.md §3.1): four
/// `f64` fill one 256-bit AVX register.
pub const LANES: usize = 4;

/// One `f64` quantity of [`LANES`] frames (structure of arrays), the operand
/// of the batched registrations (docs/method.md §3.1) of the simulations (§5).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C, align(32))]
pub struct F4(pub [f64; LANES]);

impl F4 {
    /// All lanes `v`.
    #[inline(always)]
    pub fn splat(v: f64) -> Self {
        Self([v; LANES])
    }

    /// Lane-wise `f(lane)`.
    #[inline(always)]
    pub fn from_fn(mut f: impl FnMut(usize) -> f64) -> Self {
        Self([f(0), f(1), f(2), f(3)])
    }

    /// Lane-wise square root (correctly rounded, as `f64::sqrt`).
    #[inline(always)]
    pub fn sqrt(self) -> Self {
        Self(self.0.map(f64::sqrt))
    }

    /// Lane-wise `|x|`.
    #[inline(always)]
    pub fn abs(self) -> Self {
        Self(self.0.map(f64::abs))
    }

    /// Lane-wise `if mask { a } else { b }`.
    #[inline(always)]
    pub fn select(mask: [bool; LANES], a: Self, b: Self) -> Self {
        Self::from_fn(|k| if mask[k] { a.0[k] } else { b.0[k] })
    }
}

macro_rules! lane_op {
    ($trait:ident, $method:ident, $op:tt) => {
        impl $trait for F4 {
            type Output = F4;
            #[inline(always)]
            fn $method(self, rhs: F4) -> F4 {
                let (a, b) = (self.0, rhs.0);
                F4([a[0] $op b[0], a[1] $op b[1], a[2] $op b[2], a[3] $op b[3]])
            }
        }
        impl $trait<f64> for F4 {
            type Output = F4;
            #[inline(always)]
            fn $method(self, rhs: f64) -> F4 {
                let a = self.0;
                F4([a[0] $op rhs, a[1] $op rhs, a[2] $op rhs, a[3] $op rhs])
            }
        }
        impl $trait<F4> for f64 {
            type Output = F4;
            #[inline(always)]
            fn $method(self, rhs: F4) -> F4 {
                let b = rhs.0;
                F4([self $op b[0], self $op b[1], self $op b[2], self $op b[3]])
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl Neg for F4 {
    type Output = F4;
    #[inline(always)]
    fn neg(self) -> F4 {
        F4(self.0.map(|v| -v))
    }
}

/// A 3 × 3 matrix of four frames, row-major `m[r][c]` (each entry an [`F4`]):
/// the cross-covariances and rotations of docs/method.md §3.1, batched.
pub type M3x4 = [[F4; 3]; 3];

/// Whether the running CPU has AVX2 (checked once; always `false` off x86-64):
/// the run-time choice of the batched kernels' build (docs/method.md §3.1, §5;
/// both builds give the same bits).
#[inline]
pub fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use std::sync::OnceLock;
        static AVX2: OnceLock<bool> = OnceLock::new();
        *AVX2.get_or_init(|| std::is_x86_feature_detected!("avx2"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// [`rotation_near_x4`] compiled for AVX2 (call only when [`has_avx2`]):
/// the same bits as the baseline build, in 256-bit registers.
///
/// # Safety
/// The CPU must have AVX2 ([`has_avx2`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub fn rotation_near_x4_avx2(h: &M3x4, guess: &M3x4) -> Result<M3x4, RegistrationError> {
    rotation_near_in::<Avx4>(h, guess)
}

/// [`rotation_near`] of four cross-covariances `h` (row-major, lane `k` the
/// `k`-th frame) from the guesses `guess` (docs/method.md §3.1): the rotation
/// maximising `tr(R H)`, bit for bit what the scalar function returns for
/// each lane; the error is that of the first lane (in lane order) for which
/// the scalar function fails. The build in [`F4`]; [`rotation_near_x4_avx2`]
/// is the AVX2 one.
#[inline(always)]
pub fn rotation_near_x4(h: &M3x4, guess: &M3x4) -> Result<M3x4, RegistrationError> {
    rotation_near_in::<F4>(h, guess)
}

/// [`rotation_near_x4`] in the lane arithmetic `V` (the same bits).
#[inline(always)]
pub(crate) fn rotation_near_in<V: Lane4>(h: &M3x4, guess: &M3x4) -> Result<M3x4, RegistrationError> {
    let mut ok = [true; LANES];
    for (k, okk) in ok.iter_mut().enumerate() {
        *okk = h.iter().flatten().all(|v| v.0[k].is_finite());
    }
    // tr(guess · h), summed as nalgebra's product and trace do: entry (i, i)
    // is ((g_i0 h_0i + g_i1 h_1i) + g_i2 h_2i), the trace ((0 + d0) + d1) + d2.
    let diag = |i: usize| guess[i][0] * h[0][i] + guess[i][1] * h[1][i] + guess[i][2] * h[2][i];
    let start = diag(0) + diag(1) + diag(2);
    let mut r = quaternion_lanes::<V>(h, start, &mut ok);
    for k in 0..LANES {
        if !ok[k] {
            let lane_mat = |m: &M3x4| Mat3::from_fn(|i, j| m[i][j].0[k]);
            set_lane(&mut r, k, &rotation_near(&lane_mat(h), &lane_mat(guess))?);
        }
    }
    Ok(r)
}

/// The rotation of [`crate::registration::CrossCovariance::solve`] for four
/// centred cross-covariances `h` with the starting values `start` of the
/// eigenvalue iteration (docs/method.md §3.1; `E₀` of the solve): Horn's
/// quaternion, else the SVD, bit for bit the scalar `rotation_from` of each
/// lane; the error of the first lane that fails. `h` must be finite (the
/// solve checks it first). The build in [`F4`].
#[inline(always)]
pub fn rotation_from_x4(h: &M3x4, start: F4) -> Result<M3x4, RegistrationError> {
    rotation_from_in::<F4>(h, start)
}

/// [`rotation_from_x4`] in the lane arithmetic `V` (the same bits).
#[inline(always)]
pub(crate) fn rotation_from_in<V: Lane4>(h: &M3x4, start: F4) -> Result<M3x4, RegistrationError> {
    let mut ok = [true; LANES];
    let mut r = quaternion_lanes::<V>(h, start, &mut ok);
    for k in 0..LANES {
        if !ok[k] {
            let lane_mat = |m: &M3x4| Mat3::from_fn(|i, j| m[i][j].0[k]);
            set_lane(&mut r, k, &rotation_from(&lane_mat(h), start.0[k])?);
        }
    }
    Ok(r)
}

/// [`CrossCovariance::solve`] of four sums at once (docs/method.md §3.1): the
/// least-squares rigid transform of each, bit for bit the scalar solve's,
/// or the error of the first lane (in lane order) whose solve fails.
#[inline(always)]
pub fn solve_x4(accs: &[CrossCovariance; LANES]) -> Result<[Rigid; LANES], RegistrationError> {
    let zero = F4::splat(0.0);
    let (mut h, mut start) = ([[zero; 3]; 3], zero);
    let mut centred = [(Vec3::zeros(), Vec3::zeros()); LANES];
    let mut failed: [Option<RegistrationError>; LANES] = [None, None, None, None];
    for k in 0..LANES {
        match accs[k].centred() {
            Ok((pm, xm, hk)) => {
                start.0[k] = accs[k].start_value(&pm, &xm);
                for (i, row) in h.iter_mut().enumerate() {
                    for (j, v) in row.iter_mut().enumerate() {
                        v.0[k] = hk[(i, j)];
                    }
                }
                centred[k] = (pm, xm);
            }
            // A finite stand-in; the lane's error is returned below.
            Err(e) => {
                failed[k] = Some(e);
                for i in 0..3 {
                    h[i][i].0[k] = 1.0;
                }
                start.0[k] = 3.0;
            }
        }
    }
    let mut ok = [true; LANES];
    let mut r = quaternion_lanes::<F4>(&h, start, &mut ok);
    let mut out = [Rigid::identity(); LANES];
    for k in 0..LANES {
        if let Some(e) = failed[k].take() {
            return Err(e);
        }
        if !ok[k] {
            let hk = Mat3::from_fn(|i, j| h[i][j].0[k]);
            set_lane(&mut r, k, &rotation_from(&hk, start.0[k])?);
        }
        let rotation = Mat3::from_fn(|i, j| r[i][j].0[k]);
        out[k] = accs[k].with_rotation(rotation, &centred[k].0, &centred[k].1);
    }
    Ok(out)
}

/// The sums of [`CrossCovariance`] for four frames at once (structure of
/// arrays; docs/method.md §3.1), every lane with the same number of
/// correspondences: each operation is the scalar one on every lane, so
/// [`Self::solve`] returns, lane by lane, the bits of
/// [`CrossCovariance::solve`] of the same additions and removals.
#[derive(Debug, Clone, Copy)]
pub struct CrossCovariance4 {
    origin_p: [F4; 3],
    origin_x: [F4; 3],
    n: usize,
    sum_p: [F4; 3],
    sum_x: [F4; 3],
    sum_px: M3x4,
    sum_sq: F4,
}

/// `sum + v` (`ADD`) or `sum − v`, in the lane arithmetic `V`.
#[inline(always)]
fn step<V: Lane4, const ADD: bool>(sum: &mut F4, v: V) {
    *sum = if ADD { V::load(*sum) + v } else { V::load(*sum) - v }.store();
}

/// `a·a` summed as nalgebra's `norm_squared` (`(a₀² + a₁²) + a₂²`), in the lane arithmetic `V`.
#[inline(always)]
fn norm2_lanes<V: Lane4>(a: &[V; 3]) -> V {
    a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
}

impl CrossCovariance4 {
    /// Empty sums with the given origins (lane `k` the `k`-th frame's).
    #[inline(always)]
    pub fn new(origin_p: [F4; 3], origin_x: [F4; 3]) -> Self {
        let zero = F4::splat(0.0);
        Self { origin_p, origin_x, n: 0, sum_p: [zero; 3], sum_x: [zero; 3], sum_px: [[zero; 3]; 3], sum_sq: zero }
    }

    /// [`CrossCovariance::add`] on every lane: `p ↦ x`.
    #[inline(always)]
    pub fn add(&mut self, p: &[F4; 3], x: &[F4; 3]) {
        self.add_in::<F4>(p, x)
    }

    /// [`Self::add`] in the lane arithmetic `V` (the same bits).
    #[inline(always)]
    pub(crate) fn add_in<V: Lane4>(&mut self, p: &[F4; 3], x: &[F4; 3]) {
        self.n += 1;
        self.update::<V, true>(p, x);
    }

    /// [`CrossCovariance::remove`] on every lane: `p ↦ x`, previously added.
    #[inline(always)]
    pub fn remove(&mut self, p: &[F4; 3], x: &[F4; 3]) {
        self.remove_in::<F4>(p, x)
    }

    /// [`Self::remove`] in the lane arithmetic `V` (the same bits).
    #[inline(always)]
    pub(crate) fn remove_in<V: Lane4>(&mut self, p: &[F4; 3], x: &[F4; 3]) {
        self.n -= 1;
        self.update::<V, false>(p, x);
    }

    /// The sums plus (`ADD`) or minus the correspondence `p ↦ x`, in the
    /// scalar order. No closures: see [`quaternion_lanes`].
    #[inline(always)]
    fn update<V: Lane4, const ADD: bool>(&mut self, p: &[F4; 3], x: &[F4; 3]) {
        let mut a = [V::splat(0.0); 3];
        let mut b = [V::splat(0.0); 3];
        for i in 0..3 {
            a[i] = V::load(p[i]) - V::load(self.origin_p[i]);
            b[i] = V::load(x[i]) - V::load(self.origin_x[i]);
        }
        for i in 0..3 {
            step::<V, ADD>(&mut self.sum_p[i], a[i]);
            step::<V, ADD>(&mut self.sum_x[i], b[i]);
            for j in 0..3 {
                step::<V, ADD>(&mut self.sum_px[i][j], a[i] * b[j]);
            }
        }
        step::<V, ADD>(&mut self.sum_sq, norm2_lanes(&a) + norm2_lanes(&b));
    }

    /// Lane `k` as a scalar [`CrossCovariance`].
    pub fn lane(&self, k: usize) -> CrossCovariance {
        let v = |a: &[F4; 3]| Vec3::new(a[0].0[k], a[1].0[k], a[2].0[k]);
        CrossCovariance::from_parts(
            v(&self.origin_p),
            v(&self.origin_x),
            self.n,
            v(&self.sum_p),
            v(&self.sum_x),
            Mat3::from_fn(|i, j| self.sum_px[i][j].0[k]),
            self.sum_sq.0[k],
        )
    }

    /// [`CrossCovariance::solve`] of every lane (docs/method.md §3.1): the
    /// centroids, the centred `H` and `E₀` lane-wise in the scalar order,
    /// the rotation by [`rotation_from_x4`], `T = x̄ − R p̄`; bit for bit the
    /// scalar solve of each lane, or the error of the first lane that fails.
    #[inline(always)]
    pub fn solve(&self) -> Result<Rigid4, RegistrationError> {
        self.solve_in::<F4>()
    }

    /// [`Self::solve`] in the lane arithmetic `V` (the same bits). No
    /// closures: see [`quaternion_lanes`].
    #[inline(always)]
    pub(crate) fn solve_in<V: Lane4>(&self) -> Result<Rigid4, RegistrationError> {
        if self.n < 3 {
            return Err(RegistrationError::TooFewMarkers(self.n));
        }
        let nf = self.n as f64;
        let zero = V::splat(0.0);
        let (mut pm, mut xm) = ([zero; 3], [zero; 3]);
        for i in 0..3 {
            pm[i] = V::load(self.sum_p[i]) / nf;
            xm[i] = V::load(self.sum_x[i]) / nf;
        }
        let mut h = [[F4::splat(0.0); 3]; 3];
        // A NaN or an infinity anywhere makes the sum NaN or infinite (so does
        // an overflow of finite values, which then takes the careful path too).
        let mut sum = V::load(self.sum_sq);
        for i in 0..3 {
            let npm = pm[i] * nf;
            for j in 0..3 {
                let v = V::load(self.sum_px[i][j]) - npm * xm[j];
                sum = sum + v;
                h[i][j] = v.store();
            }
        }
        if !V::bools(sum.is_finite()).iter().all(|&f| f) {
            return solve_x4(&std::array::from_fn(|k| self.lane(k))).map(|r| Rigid4::from_lanes(&r));
        }
        let start = (V::load(self.sum_sq) - (norm2_lanes(&pm) + norm2_lanes(&xm)) * nf) * 0.5;
        let r = rotation_from_in::<V>(&h, start.store())?;
        // T = (x̄ + o_x) − R (p̄ + o_p), nalgebra's product order.
        let mut c = [zero; 3];
        for i in 0..3 {
            c[i] = pm[i] + V::load(self.origin_p[i]);
        }
        let mut t = [F4::splat(0.0); 3];
        for i in 0..3 {
            let ri = [V::load(r[i][0]), V::load(r[i][1]), V::load(r[i][2])];
            t[i] = ((xm[i] + V::load(self.origin_x[i])) - (ri[0] * c[0] + ri[1] * c[1] + ri[2] * c[2])).store();
        }
        Ok(Rigid4 { rotation: r, translation: t })
    }
}

/// Four rigid transforms (structure of arrays; lane `k` the `k`-th frame's):
/// what [`CrossCovariance4::solve`] returns, kept in lanes so that the
/// simulations map their targets four frames at a time (docs/method.md §5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid4 {
    /// `R`, row-major.
    pub rotation: M3x4,
    /// `T`.
    pub translation: [F4; 3],
}

impl Rigid4 {
    /// The four transforms in lanes.
    #[inline(always)]
    pub fn from_lanes(r: &[Rigid; LANES]) -> Self {
        Self {
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| F4::from_fn(|k| r[k].rotation[(i, j)]))),
            translation: std::array::from_fn(|i| F4::from_fn(|k| r[k].translation[i])),
        }
    }

    /// Lane `k` as a [`Rigid`].
    pub fn lane(&self, k: usize) -> Rigid {
        Rigid {
            rotation: Mat3::from_fn(|i, j| self.rotation[i][j].0[k]),
            translation: Vec3::new(self.translation[0].0[k], self.translation[1].0[k], self.translation[2].0[k]),
        }
    }

    /// `R p` of every lane, in nalgebra's order (`(R_r0 p_0 + R_r1 p_1) + R_r2 p_2`):
    /// lane by lane the bits of [`Rigid::rotate`].
    #[inline(always)]
    pub fn rotate(&self, p: &[F4; 3]) -> [F4; 3] {
        let r = &self.rotation;
        std::array::from_fn(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2])
    }

    /// `R p + T` of every lane: lane by lane the bits of [`Rigid::apply`].
    #[inline(always)]
    pub fn apply(&self, p: &[F4; 3]) -> [F4; 3] {
        let rp = self.rotate(p);
        std::array::from_fn(|i| rp[i] + self.translation[i])
    }
}

/// Writes `m` into lane `k` of `r`.
#[cold]
#[inline(never)]
fn set_lane(r: &mut M3x4, k: usize, m: &Mat3) {
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            v.0[k] = m[(i, j)];
        }
    }
}

/// Horn's quaternion rotation of the scalar `quaternion_rotation` for four
/// matrices from `start`, lane by lane the same operations, in the lane
/// arithmetic `V` (docs/method.md §3.1); lanes where the scalar function
/// returns `None` get `ok[k] = false` (and garbage). Constants multiply on
/// the right (`x * 2.0`, the same bits as `2.0 * x`).
#[inline(always)]
fn quaternion_lanes<V: Lane4>(h: &M3x4, start: F4, ok: &mut [bool; LANES]) -> M3x4 {
    // No closures here: each would be a function of its own, outside the
    // AVX2 build, and its intrinsics would not be inlined.
    let mut hv = [[V::splat(0.0); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            hv[i][j] = V::load(h[i][j]);
        }
    }
    let h = hv;
    let start = V::load(start);
    let (sxx, sxy, sxz) = (h[0][0], h[0][1], h[0][2]);
    let (syx, syy, syz) = (h[1][0], h[1][1], h[1][2]);
    let (szx, szy, szz) = (h[2][0], h[2][1], h[2][2]);
    let mut n = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    // nalgebra's norm_squared: column by column, each column's dot a + b + c.
    let norm2 = column_norm2(&h, 0) + column_norm2(&h, 1) + column_norm2(&h, 2);
    // nalgebra's 3 × 3 determinant.
    let minor_12_23 = syy * szz - szy * syz;
    let minor_11_23 = syx * szz - szx * syz;
    let minor_11_22 = syx * szy - szx * syy;
    let det = sxx * minor_12_23 - sxy * minor_11_23 + sxz * minor_11_22;
    let (c2, c1, c0) = (norm2 * -2.0, det * -8.0, det4(&n));
    let upper = (norm2 * 3.0).sqrt();
    let low = (norm2 / 3.0).sqrt();
    let zero = V::splat(0.0);
    let usable = V::and(V::and(start.gt(low), start.lt(upper)), slope(start, c2, c1).gt(zero));
    let mut lambda = V::select(usable, start, upper);
    let mut good = V::and(V::mask(*ok), V::and(lambda.gt(zero), V::and(lambda.is_finite(), c0.is_finite())));
    // Newton, branch-free across lanes: a lane stops when its step is below
    // the tolerance (after taking it, as the scalar loop does) and fails on a
    // slope that is not positive (`!(dp > 0)`: NaN or ≤ 0).
    let mut active = good;
    for _ in 0..QUATERNION_MAX_ITERATIONS {
        if !V::any(active) {
            break;
        }
        let l2 = lambda * lambda;
        let p = (l2 + c2) * l2 + c1 * lambda + c0;
        let dp = slope(lambda, c2, c1);
        let step = p / dp;
        let next = lambda - step;
        let positive = dp.gt(zero);
        // ok &= !active || positive, i.e. ok && !(active && !positive).
        good = V::and_not(good, V::and_not(active, positive));
        let take = V::and(active, positive);
        // Not `>`: a NaN step keeps the lane iterating, as in the scalar loop.
        let converged = step.abs().le(next * QUATERNION_STEP_TOLERANCE);
        active = V::and_not(take, converged);
        lambda = V::select(take, next, lambda);
    }
    // Lanes still iterating after the cap did not converge.
    good = V::and_not(good, active);
    for i in 0..4 {
        n[i][i] = n[i][i] - lambda;
    }
    let adj = cofactors4(&n);
    // Iterator::max_by of |adj_jj| by total_cmp (the last of equal maxima):
    // on non-negative numbers that is `>=`; a NaN would be the maximum, and
    // the scalar code gives up on it, so any NaN fails the lane.
    let mut best = adj[0][0].abs();
    let mut q = adj[0];
    let mut nan = best.is_nan();
    for c in 1..4 {
        let d = adj[c][c].abs();
        let ge = d.ge(best);
        nan = V::or(nan, d.is_nan());
        best = V::select(ge, d, best);
        for i in 0..4 {
            q[i] = V::select(ge, adj[c][i], q[i]);
        }
    }
    // (4 · gap) · λ · λ · λ, the scalar code's order.
    let lambda3 = lambda * (4.0 * QUATERNION_MIN_GAP) * lambda * lambda;
    good = V::and_not(good, V::or(nan, best.lt(lambda3)));
    *ok = V::bools(good);
    // `q.iter().map(|v| v * v).sum()`: f64's Sum folds from −0.0, which adds
    // exactly as 0.0 to a sum of squares.
    let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let (w, x, y, z) = (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm);
    let r = [
        [w * w + x * x - y * y - z * z, (x * y - w * z) * 2.0, (x * z + w * y) * 2.0],
        [(x * y + w * z) * 2.0, w * w - x * x + y * y - z * z, (y * z - w * x) * 2.0],
        [(x * z - w * y) * 2.0, (y * z + w * x) * 2.0, w * w - x * x - y * y + z * z],
    ];
    let mut out = [[F4::splat(0.0); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = r[i][j].store();
        }
    }
    out
}

/// Column `c`'s squared norm, nalgebra's order (`(a² + b²) + c²`).
#[inline(always)]
fn column_norm2<V: Lane4>(h: &[[V; 3]; 3], c: usize) -> V {
    h[0][c] * h[0][c] + h[1][c] * h[1][c] + h[2][c] * h[2][c]
}

/// The characteristic polynomial's slope at `l`, `(4l² + 2c₂) l + c₁`.
#[inline(always)]
fn slope<V: Lane4>(l: V, c2: V, c1: V) -> V {
    (l * 4.0 * l + c2 * 2.0) * l + c1
}

/// The cofactor matrix of four 4 × 4 matrices, the same operations as the
/// scalar `cofactors4` of [`crate::registration`].
#[inline(always)]
fn cofactors4<V: Lane4>(a: &[[V; 4]; 4]) -> [[V; 4]; 4] {
    let (a0, a1, a2, a3) = (&a[0], &a[1], &a[2], &a[3]);
    // s: minors of rows 2, 3; t: minors of rows 0, 1 (columns k < l).
    let (s, t) = (minors6(a2, a3), minors6(a0, a1));
    let (m0, m1, m2, m3) = (expand(a1, &s), expand(a0, &s), expand(a3, &t), expand(a2, &t));
    [
        [m0[0], -m0[1], m0[2], -m0[3]],
        [-m1[0], m1[1], -m1[2], m1[3]],
        [m2[0], -m2[1], m2[2], -m2[3]],
        [-m3[0], m3[1], -m3[2], m3[3]],
    ]
}

/// Determinant of four 4 × 4 matrices, the scalar `det4`'s operations.
#[inline(always)]
fn det4<V: Lane4>(a: &[[V; 4]; 4]) -> V {
    let (a0, a1, a2, a3) = (&a[0], &a[1], &a[2], &a[3]);
    minor2(a0, a1, 0, 1) * minor2(a2, a3, 2, 3) - minor2(a0, a1, 0, 2) * minor2(a2, a3, 1, 3)
        + minor2(a0, a1, 0, 3) * minor2(a2, a3, 1, 2)
        + minor2(a0, a1, 1, 2) * minor2(a2, a3, 0, 3)
        - minor2(a0, a1, 1, 3) * minor2(a2, a3, 0, 2)
        + minor2(a0, a1, 2, 3) * minor2(a2, a3, 0, 1)
}

/// The 2 × 2 minor of rows `r0`, `r1` and columns `k`, `l`: `r0_k r1_l − r0_l r1_k`.
#[inline(always)]
fn minor2<V: Lane4>(r0: &[V; 4], r1: &[V; 4], k: usize, l: usize) -> V {
    r0[k] * r1[l] - r0[l] * r1[k]
}

/// The six 2 × 2 minors of rows `r0`, `r1` (columns 01, 02, 03, 12, 13, 23).
#[inline(always)]
fn minors6<V: Lane4>(r0: &[V; 4], r1: &[V; 4]) -> [V; 6] {
    [
        minor2(r0, r1, 0, 1),
        minor2(r0, r1, 0, 2),
        minor2(r0, r1, 0, 3),
        minor2(r0, r1, 1, 2),
        minor2(r0, r1, 1, 3),
        minor2(r0, r1, 2, 3),
    ]
}

/// The cofactor row of `r` from the six minors `m` (columns 01, 02, 03, 12, 13, 23)
/// of the other two rows, before the signs.
#[inline(always)]
fn expand<V: Lane4>(r: &[V; 4], m: &[V; 6]) -> [V; 4] {
    let [m01, m02, m03, m12, m13, m23] = *m;
    [
        r[1] * m23 - r[2] * m13 + r[3] * m12,
        r[0] * m23 - r[2] * m03 + r[3] * m02,
        r[0] * m13 - r[1] * m03 + r[3] * m01,
        r[0] * m12 - r[1] * m02 + r[2] * m01,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{rot_x, rot_y, rot_z};
    use proptest::prelude::*;

    fn pack(ms: &[Mat3; LANES]) -> M3x4 {
        std::array::from_fn(|r| std::array::from_fn(|c| F4::from_fn(|k| ms[k][(r, c)])))
    }

    /// The batched rotations as bits, lane by lane.
    fn batched(hs: &[Mat3; LANES], gs: &[Mat3; LANES], avx2: bool) -> Result<Vec<Vec<u64>>, RegistrationError> {
        let r = if avx2 && has_avx2() {
            // SAFETY: the CPU has AVX2.
            unsafe { rotation_near_x4_avx2(&pack(hs), &pack(gs)) }
        } else {
            rotation_near_x4(&pack(hs), &pack(gs))
        }?;
        Ok((0..LANES).map(|k| r.iter().flatten().map(|v| v.0[k].to_bits()).collect()).collect())
    }

    /// The scalar rotations as bits (row-major), or the first lane's error.
    fn scalar(hs: &[Mat3; LANES], gs: &[Mat3; LANES]) -> Result<Vec<Vec<u64>>, RegistrationError> {
        (0..LANES)
            .map(|k| rotation_near(&hs[k], &gs[k]).map(|m| m.transpose().iter().map(|v| v.to_bits()).collect()))
            .collect()
    }

    fn arb_rotation() -> impl Strategy<Value = Mat3> {
        (-180.0..180.0f64, -90.0..90.0f64, -180.0..180.0f64).prop_map(|(a, b, c)| rot_z(a) * rot_y(b) * rot_x(c))
    }

    /// A cross-covariance of the kinds the simulations meet: a well-spread
    /// body's `Σ p̃ p̃ᵀ Rᵀ` plus noise, or (`wild`) an arbitrary matrix, of rank
    /// 2 or with a zero or non-finite entry, which the scalar path sends to
    /// its SVD or refuses.
    fn arb_h() -> impl Strategy<Value = (Mat3, Mat3)> {
        (
            arb_rotation(),
            prop::array::uniform9(-1.0..1.0f64),
            0usize..6,
            prop::array::uniform3(10.0..3000.0f64),
            -1e-2..1.0f64,
        )
            .prop_map(|(r, m, kind, spread, noise)| {
                let m = Mat3::from_row_slice(&m);
                let h = match kind {
                    // Tool-like: H = S Rᵀ (S the body's scatter) plus noise.
                    0..=2 => Mat3::from_diagonal(&spread.into()) * r.transpose() + m * noise * spread[0],
                    3 => m,
                    4 => {
                        let mut m = m;
                        m.set_column(2, &(m.column(0) * 0.5 - m.column(1)));
                        m
                    }
                    _ => {
                        let mut m = m;
                        m[(1, 2)] = if noise > 0.5 { f64::NAN } else { 0.0 };
                        m
                    }
                };
                (h, r)
            })
    }

    /// Sums of a registration of `n` points of a 40 mm ring-like body onto
    /// its image under `(r, t)` plus noise of size `noise` (0: exact;
    /// `n < 3`, or all points equal: refused).
    fn arb_acc() -> impl Strategy<Value = CrossCovariance> {
        (
            arb_rotation(),
            prop::array::uniform3(-2500.0..2500.0f64),
            prop::collection::vec(prop::array::uniform6(-1.0..1.0f64), 0..14),
            prop_oneof![Just(0.0), 1e-4..1.0f64],
            any::<bool>(),
        )
            .prop_map(|(r, t, pts, noise, coincide)| {
                let t = Vec3::from(t);
                let mut acc = CrossCovariance::new(Vec3::zeros(), t);
                for q in &pts {
                    let p = if coincide { Vec3::new(1.0, 2.0, 3.0) } else { Vec3::new(q[0], q[1], q[2]) * 40.0 };
                    acc.add(&p, &(r * p + t + Vec3::new(q[3], q[4], q[5]) * noise));
                }
                acc
            })
    }

    fn rigid_bits(r: &Rigid) -> Vec<u64> {
        r.rotation.iter().chain(r.translation.iter()).map(|v| v.to_bits()).collect()
    }

    /// Solves as bits, lane by lane, or the first failing lane's error.
    type Bits = Result<Vec<Vec<u64>>, RegistrationError>;

    /// Four lanes of `n` correspondences each (lane `k` its own rotation,
    /// translation and noise; `nan` puts a NaN into lane 2), added to the
    /// batched and to four scalar sums, then `hide` removed per lane
    /// (lane-specific points): the solves, bit for bit.
    fn batched_sums_case<V: Lane4>(
        cases: &[(Mat3, [f64; 3]); LANES],
        pts: &[[f64; 6]],
        hide: usize,
        nan: bool,
    ) -> (Bits, Bits) {
        let lane_x = |k: usize, q: &[f64; 6]| {
            let p = Vec3::new(q[0], q[1], q[2]) * 40.0;
            let mut x = cases[k].0 * p + Vec3::from(cases[k].1) + Vec3::new(q[3], q[4], q[5]) * 0.1 * (k as f64 + 1.0);
            if nan && k == 2 {
                x.y = f64::NAN;
            }
            (p, x)
        };
        let split = |v: &[Vec3; LANES]| [0, 1, 2].map(|c| F4::from_fn(|k| v[k][c]));
        let origin_x: [Vec3; LANES] = std::array::from_fn(|k| Vec3::from(cases[k].1));
        let mut batched = CrossCovariance4::new([F4::splat(1.0), F4::splat(-2.0), F4::splat(0.5)], split(&origin_x));
        let mut scalar: [CrossCovariance; LANES] =
            std::array::from_fn(|k| CrossCovariance::new(Vec3::new(1.0, -2.0, 0.5), origin_x[k]));
        for q in pts {
            let (p, x): (Vec<Vec3>, Vec<Vec3>) = (0..LANES).map(|k| lane_x(k, q)).unzip();
            let (p, x) = (std::array::from_fn(|k| p[k]), std::array::from_fn(|k| x[k]));
            batched.add_in::<V>(&split(&p), &split(&x));
            for k in 0..LANES {
                scalar[k].add(&p[k], &x[k]);
            }
        }
        for t in 0..hide.min(pts.len()) {
            let (p, x): (Vec<Vec3>, Vec<Vec3>) = (0..LANES).map(|k| lane_x(k, &pts[(t + k) % pts.len()])).unzip();
            let (p, x) = (std::array::from_fn(|k| p[k]), std::array::from_fn(|k| x[k]));
            batched.remove_in::<V>(&split(&p), &split(&x));
            for k in 0..LANES {
                scalar[k].remove(&p[k], &x[k]);
            }
        }
        let expected = scalar.iter().map(|a| a.solve().map(|r| rigid_bits(&r))).collect();
        let got = batched.solve_in::<V>().map(|r| (0..LANES).map(|k| rigid_bits(&r.lane(k))).collect::<Vec<_>>());
        (got, expected)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]
        /// Tolerance zero: adding and removing on the batched sums and
        /// solving is the scalar `CrossCovariance` lane by lane, bit for bit
        /// (or the first failing lane's error), with or without AVX2.
        #[test]
        fn batched_sums_are_the_scalar_ones_bit_for_bit(
            cases in prop::array::uniform4((arb_rotation(), prop::array::uniform3(-2500.0..2500.0f64))),
            pts in prop::collection::vec(prop::array::uniform6(-1.0..1.0f64), 0..14),
            hide in 0usize..8,
            nan in prop::bool::weighted(0.1),
        ) {
            let (got, expected) = batched_sums_case::<F4>(&cases, &pts, hide, nan);
            prop_assert_eq!(&got, &expected);
            #[cfg(target_arch = "x86_64")]
            if has_avx2() {
                #[target_feature(enable = "avx2")]
                fn wide(cases: &[(Mat3, [f64; 3]); LANES], pts: &[[f64; 6]], hide: usize, nan: bool) -> (Bits, Bits) {
                    batched_sums_case::<Avx4>(cases, pts, hide, nan)
                }
                // SAFETY: the CPU has AVX2.
                let (got, _) = unsafe { wide(&cases, &pts, hide, nan) };
                prop_assert_eq!(&got, &expected);
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        /// Tolerance zero: the quaternion step in [`F4`] (the build for CPUs
        /// without AVX2) and in [`Avx4`] agree on which lanes succeed and, on
        /// those, bit for bit, from starting values on either side of the
        /// eigenvalue. The other tests compare each build with the scalar
        /// code, which decides the lanes that fall back either way.
        #[cfg(target_arch = "x86_64")]
        #[test]
        fn portable_and_avx2_quaternion_steps_agree(
            cases in prop::array::uniform4(arb_h()),
            scale in prop::array::uniform4(0.5..1.5f64),
        ) {
            if has_avx2() {
                let hs: [Mat3; LANES] = std::array::from_fn(|k| cases[k].0);
                let h = pack(&hs);
                let start = F4::from_fn(|k| (cases[k].1 * hs[k]).trace() * scale[k]);
                let finite: [bool; LANES] = std::array::from_fn(|k| hs[k].iter().all(|v| v.is_finite()));
                #[target_feature(enable = "avx2")]
                fn wide(h: &M3x4, start: F4, ok: &mut [bool; LANES]) -> M3x4 {
                    quaternion_lanes::<Avx4>(h, start, ok)
                }
                let (mut ok_portable, mut ok_wide) = (finite, finite);
                let portable = quaternion_lanes::<F4>(&h, start, &mut ok_portable);
                // SAFETY: the CPU has AVX2.
                let wide = unsafe { wide(&h, start, &mut ok_wide) };
                prop_assert_eq!(ok_portable, ok_wide);
                for k in (0..LANES).filter(|&k| ok_portable[k]) {
                    let bits = |m: &M3x4| m.iter().flatten().map(|v| v.0[k].to_bits()).collect::<Vec<_>>();
                    prop_assert_eq!(bits(&portable), bits(&wide), "lane {}", k);
                }
            }
        }

        /// Tolerance zero: the batched solve is the scalar solve bit for bit,
        /// lane by lane, or fails with the first failing lane's error.
        #[test]
        fn batched_solve_is_the_scalar_one_bit_for_bit(accs in prop::array::uniform4(arb_acc())) {
            let expected: Result<Vec<Vec<u64>>, RegistrationError> =
                accs.iter().map(|a| a.solve().map(|r| rigid_bits(&r))).collect();
            let got = solve_x4(&accs).map(|r| r.iter().map(rigid_bits).collect::<Vec<_>>());
            prop_assert_eq!(&got, &expected);
            #[cfg(target_arch = "x86_64")]
            if has_avx2() {
                #[target_feature(enable = "avx2")]
                fn wide(accs: &[CrossCovariance; LANES]) -> Result<[Rigid; LANES], RegistrationError> {
                    solve_x4(accs)
                }
                // SAFETY: the CPU has AVX2.
                let wide = unsafe { wide(&accs) }.map(|r| r.iter().map(rigid_bits).collect::<Vec<_>>());
                prop_assert_eq!(&wide, &expected);
            }
        }

        /// Tolerance zero: every lane equals the scalar `rotation_near` bit
        /// for bit (or gives the same error), with or without AVX2, whatever
        /// the other lanes hold.
        #[test]
        fn batched_rotation_is_the_scalar_one_bit_for_bit(
            cases in prop::array::uniform4(arb_h()),
        ) {
            let hs: [Mat3; LANES] = std::array::from_fn(|k| cases[k].0);
            let gs: [Mat3; LANES] = std::array::from_fn(|k| cases[k].1);
            let expected = scalar(&hs, &gs);
            for avx2 in [false, true] {
                prop_assert_eq!(&batched(&hs, &gs, avx2), &expected, "avx2 {}", avx2);
            }
        }
    }
}
