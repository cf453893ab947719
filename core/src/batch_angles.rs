//! The facing angles θ, φ of docs/method.md §2 and the systematic error
//! `f(θ, φ)` of eq. 17 (docs/method.md §4) for four normals at once, in the
//! structure of arrays of [`crate::batch`], for the Monte-Carlo kernels
//! (docs/method.md §5; docs/performance.md "Batched kernels").
//!
//! `θ = atan2(n_x, n_z)`, `φ = atan2(n_y, n_z)` in degrees, exactly the
//! definitions of §2, computed by [`atan2_x4`]: Cephes' `atan` (Moshier: the
//! argument reduced to `|z| ≤ tan(π/8)` around 0, π/4 or π/2, then a 4/5
//! rational approximation with a relative error below 2e-16) and the
//! quadrant of `atan2`, with `+ − × ÷` only, so that it vectorises. It is not
//! the C library's `atan2` bit for bit (the two differ by a few units in the
//! last place; the tests bound it at 4 ulp), so a kernel that uses it must
//! use it on both sides of any bit-for-bit comparison.
//! [`Systematic::eval`] on the angles, on the other hand, is reproduced
//! operation by operation ([`eval_x4`]): the same clamp to the domain, the
//! same powers and the same summation order.

// Lane loops index several arrays by the lane `k`; iterators would hide that.
#![allow(clippy::needless_range_loop)]

use crate::batch::{F4, LANES};
#[cfg(test)]
use crate::geometry::Vec3;
use crate::model::Systematic;
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

/// `tan(3π/8)`: above it, `atan t = π/2 − atan(1/t)` (Cephes).
const TAN_3PI_8: f64 = 2.414_213_562_373_095;
/// Above it (and below [`TAN_3PI_8`]), `atan t = π/4 + atan((t − 1)/(t + 1))` (Cephes).
const REDUCE_PI_4: f64 = 0.66;
/// The part of π/2 below the last bit of `FRAC_PI_2` (Cephes' `MOREBITS`).
const MORE_BITS: f64 = 6.123_233_995_736_766e-17;
/// Numerator of Cephes' `atan` on `w = z²`, highest power first.
const P: [f64; 5] = [
    -8.750_608_600_031_904e-1,
    -1.615_753_718_733_365e1,
    -7.500_855_792_314_705e1,
    -1.228_866_684_490_136e2,
    -6.485_021_904_942_025e1,
];
/// Denominator of Cephes' `atan` on `w`, monic, the other powers highest first.
const Q: [f64; 5] = [
    2.485_846_490_142_306_3e1,
    1.650_270_098_316_988_6e2,
    4.328_810_604_912_903e2,
    4.853_903_996_359_137e2,
    1.945_506_571_482_614e2,
];
/// Degrees per radian, as `f64::to_degrees` multiplies.
const DEGREES: f64 = 57.295_779_513_082_32;

/// `atan t` for `t ≥ 0` (`+∞` included), lane-wise, without branches: both
/// reductions are computed and the lane's one selected.
#[inline(always)]
fn atan_nonnegative_x4(t: F4) -> F4 {
    let big = F4::from_fn(|k| if t.0[k] > TAN_3PI_8 { 1.0 } else { 0.0 });
    let mid = F4::from_fn(|k| if t.0[k] > REDUCE_PI_4 && t.0[k] <= TAN_3PI_8 { 1.0 } else { 0.0 });
    let is = |m: F4| m.0.map(|v| v != 0.0);
    let z = F4::select(is(big), -1.0 / t, F4::select(is(mid), (t - 1.0) / (t + 1.0), t));
    let base = big * FRAC_PI_2 + mid * FRAC_PI_4;
    let more = big * MORE_BITS + mid * (0.5 * MORE_BITS);
    let w = z * z;
    let p = (((P[0] * w + P[1]) * w + P[2]) * w + P[3]) * w + P[4];
    let q = ((((w + Q[0]) * w + Q[1]) * w + Q[2]) * w + Q[3]) * w + Q[4];
    base + ((z * w * (p / q) + z) + more)
}

/// `atan2(y, x)` (radians, in `(−π, π]`), lane-wise: the angle of `(x, y)`
/// as defined for θ and φ in docs/method.md §2, within a few ulp of the C
/// library's. Lanes with a zero, infinite or NaN `x` or a non-finite `y` take
/// the library's `atan2` (its signed-zero and infinity conventions).
#[inline(always)]
pub fn atan2_x4(y: F4, x: F4) -> F4 {
    let a = atan_nonnegative_x4(y.abs() / x.abs());
    let mut r = F4::from_fn(|k| {
        let v = if x.0[k] < 0.0 { PI - a.0[k] } else { a.0[k] };
        v.copysign(y.0[k])
    });
    for k in 0..LANES {
        let (yk, xk) = (y.0[k], x.0[k]);
        if !(xk != 0.0 && xk.is_finite() && yk.is_finite()) {
            r.0[k] = yk.atan2(xk);
        }
    }
    r
}

/// (θ, φ) in degrees of four tracker-frame normals `n` (lane-wise x, y, z):
/// `θ = atan2(n_x, n_z)`, `φ = atan2(n_y, n_z)` (docs/method.md §2).
#[inline(always)]
pub fn theta_phi_deg_x4(n: &[F4; 3]) -> (F4, F4) {
    (atan2_x4(n[0], n[2]) * DEGREES, atan2_x4(n[1], n[2]) * DEGREES)
}

/// `x` clamped to `[lo, hi]` as `f64::clamp` does (a NaN stays NaN), lane-wise.
#[inline(always)]
fn clamp_x4(x: F4, lo: f64, hi: f64) -> F4 {
    F4::from_fn(|k| {
        let v = x.0[k];
        let v = if v < lo { lo } else { v };
        if v > hi { hi } else { v }
    })
}

/// `x^n` by repeated multiplication from 1, as [`crate::model::Term::eval`].
#[inline(always)]
fn power_x4(x: F4, n: u32) -> F4 {
    (0..n).fold(F4::splat(1.0), |r, _| r * x)
}

/// [`Systematic::eval`] at four (θ, φ) (degrees): the clamp to the domain,
/// then eq. 17 term by term in coefficient order, bit for bit the scalar
/// evaluation of each lane.
#[inline(always)]
pub fn eval_x4(s: &Systematic, theta: F4, phi: F4) -> [F4; 3] {
    assert!(s.domain.theta[0] <= s.domain.theta[1] && s.domain.phi[0] <= s.domain.phi[1], "domain bounds");
    let theta = clamp_x4(theta, s.domain.theta[0], s.domain.theta[1]);
    let phi = clamp_x4(phi, s.domain.phi[0], s.domain.phi[1]);
    let mut f = [F4::splat(0.0); 3];
    for (t, term) in s.terms.iter().enumerate() {
        let v = power_x4(theta, term.theta) * power_x4(phi, term.phi);
        f[0] = f[0] + s.coefficients.x[t] * v;
        f[1] = f[1] + s.coefficients.y[t] * v;
        f[2] = f[2] + s.coefficients.z[t] * v;
    }
    f
}

/// `f(θ, φ)` of one normal with the angles of [`theta_phi_deg_x4`] (the
/// scalar reference of the batched kernels that use it).
#[cfg(test)]
pub(crate) fn systematic_part_x4_reference(s: &Systematic, n: &Vec3) -> Vec3 {
    let lanes = [F4::splat(n.x), F4::splat(n.y), F4::splat(n.z)];
    let (theta, phi) = theta_phi_deg_x4(&lanes);
    let f = eval_x4(s, theta, phi);
    Vec3::new(f[0].0[0], f[1].0[0], f[2].0[0])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ErrorModel;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Distance in units in the last place of `b`.
    fn ulps(a: f64, b: f64) -> f64 {
        if a == b {
            return 0.0;
        }
        (a - b).abs() / (f64::EPSILON * b.abs().max(f64::MIN_POSITIVE))
    }

    #[test]
    fn atan2_is_the_library_one_within_four_ulp() {
        // Random directions, then the reduction boundaries, axes and the
        // quadrants' edges; every lane position.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut cases: Vec<(f64, f64)> = (0..200_000)
            .map(|_| {
                let s = 10f64.powf(rng.random_range(-6.0..6.0));
                (rng.random_range(-1.0..1.0) * s, rng.random_range(-1.0..1.0))
            })
            .collect();
        for t in [TAN_3PI_8, REDUCE_PI_4, 1.0, 1e-300, 1e300] {
            for d in [-2e-16, 0.0, 2e-16] {
                for (sy, sx) in [(1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)] {
                    cases.push((sy * t * (1.0 + d), sx));
                }
            }
        }
        cases.extend([(0.0, 1.0), (-0.0, 1.0), (0.0, -1.0), (-0.0, -1.0), (1.0, 0.0), (-1.0, -0.0), (0.0, 0.0)]);
        cases.extend([(f64::INFINITY, 1.0), (1.0, f64::NEG_INFINITY), (f64::NAN, 1.0), (1.0, f64::NAN)]);
        let mut worst = 0.0f64;
        for quad in cases.chunks(LANES) {
            let lane = |k: usize| quad[k.min(quad.len() - 1)];
            let (y, x) = (F4::from_fn(|k| lane(k).0), F4::from_fn(|k| lane(k).1));
            let got = atan2_x4(y, x);
            for k in 0..LANES {
                let (yk, xk) = lane(k);
                let want = yk.atan2(xk);
                if want.is_nan() {
                    assert!(got.0[k].is_nan(), "atan2({yk}, {xk})");
                    continue;
                }
                assert_eq!(got.0[k].is_sign_negative(), want.is_sign_negative(), "sign of atan2({yk}, {xk})");
                worst = worst.max(ulps(got.0[k], want));
            }
        }
        assert!(worst <= 4.0, "worst {worst} ulp");
    }

    #[test]
    fn the_polynomial_is_the_scalar_one_bit_for_bit() {
        // Inside and outside the domain (the clamp), NaN, every lane.
        let s = ErrorModel::paper_table3().systematic.unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..20_000 {
            let theta = F4::from_fn(|_| rng.random_range(-100.0..100.0));
            let mut phi = F4::from_fn(|_| rng.random_range(-100.0..100.0));
            if rng.random_bool(0.01) {
                phi.0[rng.random_range(0..LANES)] = f64::NAN;
            }
            let f = eval_x4(&s, theta, phi);
            for k in 0..LANES {
                let want = s.eval(theta.0[k], phi.0[k]);
                for c in 0..3 {
                    assert_eq!(f[c].0[k].to_bits(), want[c].to_bits(), "θ {} φ {}", theta.0[k], phi.0[k]);
                }
            }
        }
    }

    #[test]
    fn angles_follow_the_definitions() {
        // A normal tilted by α about x has φ = −α, θ = 0 (docs/method.md §2).
        let a = 30f64.to_radians();
        let n = [F4::splat(0.0), F4::splat(-a.sin()), F4::splat(a.cos())];
        let (theta, phi) = theta_phi_deg_x4(&n);
        assert_eq!(theta.0, [0.0; LANES]);
        assert!(phi.0.iter().all(|v| (v + 30.0).abs() < 1e-12), "{phi:?}");
    }
}
