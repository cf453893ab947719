//! Standard normal deviates in bulk for the Monte-Carlo inner loops (the
//! random FLE `L z`, `z ~ N(0, I)`, of docs/method.md §2), by the ziggurat
//! method: Marsaglia & Tsang (2000), "The ziggurat method for generating
//! random variables", with 256 layers and Doornik's (2005) tables and tail.
//!
//! The density `f(x) = exp(−x²/2)` is covered by 256 layers of equal area
//! `V`: layer `i` is the rectangle `|x| < X[i]`, `F[i] ≤ y ≤ F[i+1]` (layer 0
//! is the base strip plus the tail beyond `R = X[1]`). A draw takes one
//! 64-bit word: 8 bits pick the layer, the top 52 bits a uniform
//! `u ∈ [−1, 1)`, and `x = u X[i]` is returned at once when `|x| < X[i+1]`
//! (the part of the layer under the curve for sure, 98.8 % of draws);
//! otherwise the wedge is tested against `f` with one more uniform, and
//! layer 0 samples the tail by Marsaglia's exponential method. Every draw is
//! exact; the words of a whole buffer are taken from the generator in one
//! `fill`, so a buffer costs little more than the generator's own output.

use rand::Rng;
use rand::distr::Open01;
use std::sync::LazyLock;

/// Layers of the ziggurat.
const LAYERS: usize = 256;
/// Start of the tail, `X[1]` (Doornik 2005, 256 layers).
const R: f64 = 3.654_152_885_361_009;
/// Area of every layer under `exp(−x²/2)` (Doornik 2005, 256 layers).
const V: f64 = 0.004_928_673_233_99;

/// `X[i]` (half-widths, decreasing to `X[256] = 0`) and `F[i] = f(X[i])`.
struct Tables {
    x: [f64; LAYERS + 1],
    f: [f64; LAYERS + 1],
}

fn density(x: f64) -> f64 {
    (-0.5 * x * x).exp()
}

static TABLES: LazyLock<Tables> = LazyLock::new(|| {
    let mut x = [0.0; LAYERS + 1];
    x[0] = V / density(R);
    x[1] = R;
    // Layer i−1 has area V = X[i−1] (f(X[i]) − f(X[i−1])).
    for i in 2..LAYERS {
        x[i] = (-2.0 * (V / x[i - 1] + density(x[i - 1])).ln()).sqrt();
    }
    let f = x.map(density);
    Tables { x, f }
});

/// Fills `out` with independent standard normal deviates drawn from `rng`
/// (the ziggurat of this module; the random FLE `z` of docs/method.md §5).
/// Deterministic: the same generator state gives the same numbers.
///
/// Words are taken 32 at a time; within them, four draws at a time are
/// computed without branches (the layer, `u`, `x = u X[i]` and the test
/// `|x| < X[i+1]`, which vectorise) and the rare rejected ones are then
/// resolved in order by the wedge and tail code, which draws further words
/// from `rng` — the same numbers, in the same order, as one draw at a time.
#[inline]
pub fn fill_standard_normal<G: Rng + ?Sized>(rng: &mut G, out: &mut [f64]) {
    fill_standard_normal_inline(rng, out)
}

/// [`fill_standard_normal`], always inlined: for kernels compiled for AVX2
/// (docs/performance.md "Batched kernels"), so that its four-wide part is.
#[inline(always)]
pub(crate) fn fill_standard_normal_inline<G: Rng + ?Sized>(rng: &mut G, out: &mut [f64]) {
    let t = &*TABLES;
    let mut words = [0u64; 32];
    for chunk in out.chunks_mut(words.len()) {
        let words = &mut words[..chunk.len()];
        rng.fill(words);
        let mut quads = chunk.chunks_exact_mut(4);
        let mut bits = words.chunks_exact(4);
        for (z, w) in (&mut quads).zip(&mut bits) {
            let mut accept = [false; 4];
            let mut layer = [0usize; 4];
            let mut us = [0.0; 4];
            for k in 0..4 {
                let (i, u) = split(w[k]);
                let x = u * t.x[i];
                (layer[k], us[k], z[k], accept[k]) = (i, u, x, x.abs() < t.x[i + 1]);
            }
            if accept != [true; 4] {
                for k in 0..4 {
                    if !accept[k] {
                        z[k] = slow(t, rng, layer[k], us[k], z[k]);
                    }
                }
            }
        }
        for (z, &w) in quads.into_remainder().iter_mut().zip(bits.remainder()) {
            let (i, u) = split(w);
            let x = u * t.x[i];
            *z = if x.abs() < t.x[i + 1] { x } else { slow(t, rng, i, u, x) };
        }
    }
}

/// Layer index (low 8 bits) and `u ∈ [−1, 1)` (top 52 bits) of one word.
#[inline]
fn split(bits: u64) -> (usize, f64) {
    let u = f64::from_bits((bits >> 12) | 0x4000_0000_0000_0000) - 3.0;
    ((bits & 0xff) as usize, u)
}

/// The rare part of a draw: the wedge test, the tail, and fresh attempts.
#[cold]
fn slow<G: Rng + ?Sized>(t: &Tables, rng: &mut G, mut i: usize, mut u: f64, mut x: f64) -> f64 {
    loop {
        if i == 0 {
            return tail(rng, u);
        }
        if t.f[i + 1] + (t.f[i] - t.f[i + 1]) * rng.random::<f64>() < density(x) {
            return x;
        }
        (i, u) = split(rng.next_u64());
        x = u * t.x[i];
        if x.abs() < t.x[i + 1] {
            return x;
        }
    }
}

/// Beyond `R` (Marsaglia 1964): `x = −ln U₁ / R`, accepted when
/// `−2 ln U₂ ≥ x²`; the deviate is `±(R + x)` with the sign of `u`.
fn tail<G: Rng + ?Sized>(rng: &mut G, u: f64) -> f64 {
    loop {
        let x = -rng.sample::<f64, _>(Open01).ln() / R;
        let y = -rng.sample::<f64, _>(Open01).ln();
        if 2.0 * y >= x * x {
            return if u < 0.0 { -(R + x) } else { R + x };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    fn draws(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut z = vec![0.0; n];
        // Odd-sized pieces, so that buffers of every length are exercised.
        for piece in z.chunks_mut(37) {
            fill_standard_normal(&mut rng, piece);
        }
        z
    }

    #[test]
    fn layers_close_at_the_top() {
        // The recursion must end at the mode: the top layer's area is V.
        let t = &*TABLES;
        let top = t.x[LAYERS - 1] * (1.0 - t.f[LAYERS - 1]);
        assert!((top - V).abs() < 1e-9 * V, "top layer area {top} vs {V}");
        assert!(t.x.windows(2).all(|w| w[0] > w[1]) && t.x[LAYERS] == 0.0);
    }

    #[test]
    fn moments_and_tails_are_normal() {
        // n = 2e6: the standard errors of the mean, variance, fourth moment
        // and the tail fraction beyond R are 7e-4, 1e-3, 7e-3 and 1.1e-5;
        // the bounds are 5 of them.
        let n = 2_000_000;
        let z = draws(n, 11);
        let nf = n as f64;
        let mean = z.iter().sum::<f64>() / nf;
        let var = z.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / nf;
        let m4 = z.iter().map(|v| (v - mean).powi(4)).sum::<f64>() / nf;
        assert!(mean.abs() < 5.0 * 7.1e-4, "mean {mean}");
        assert!((var - 1.0).abs() < 5.0 * 1.0e-3, "variance {var}");
        assert!((m4 - 3.0).abs() < 5.0 * 7.0e-3, "fourth moment {m4}");
        // P(|z| > R) = 2.58e-4 (Φ(−3.6542) = 1.2903e-4).
        let tail = z.iter().filter(|v| v.abs() > R).count() as f64 / nf;
        assert!((tail - 2.5806e-4).abs() < 5.0 * 1.14e-5, "tail fraction {tail}");
        assert!(z.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn same_distribution_as_rand_distr() {
        // Two-sample Kolmogorov–Smirnov against rand_distr's StandardNormal:
        // D < 1.95 √(2/n) rejects at α = 0.001.
        let n = 200_000;
        let mut a = draws(n, 5);
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut b: Vec<f64> = (0..n).map(|_| rng.sample(StandardNormal)).collect();
        a.sort_by(f64::total_cmp);
        b.sort_by(f64::total_cmp);
        let (mut i, mut j, mut d) = (0, 0, 0.0f64);
        while i < n && j < n {
            if a[i] <= b[j] {
                i += 1;
            } else {
                j += 1;
            }
            d = d.max((i as f64 - j as f64).abs() / n as f64);
        }
        assert!(d < 1.95 * (2.0 / n as f64).sqrt(), "KS distance {d}");
    }

    /// The reference: one draw at a time, as the sampler was written first.
    fn one_at_a_time<G: Rng>(rng: &mut G, out: &mut [f64]) {
        let t = &*TABLES;
        let mut words = [0u64; 32];
        for chunk in out.chunks_mut(words.len()) {
            let words = &mut words[..chunk.len()];
            rng.fill(words);
            for (z, &bits) in chunk.iter_mut().zip(words.iter()) {
                let (i, u) = split(bits);
                let x = u * t.x[i];
                *z = if x.abs() < t.x[i + 1] { x } else { slow(t, rng, i, u, x) };
            }
        }
    }

    #[test]
    fn four_at_a_time_is_one_at_a_time_bit_for_bit() {
        // Buffer lengths around the 32-word and 4-draw boundaries; 2e5 draws
        // hold about 2400 rejections (wedges and tails), which must draw
        // their extra words in the same order.
        for len in [1, 3, 4, 5, 18, 31, 32, 33, 36, 64, 100] {
            let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(len as u64), ChaCha8Rng::seed_from_u64(len as u64));
            let (mut za, mut zb) = (vec![0.0; len], vec![0.0; len]);
            for _ in 0..200_000 / len {
                fill_standard_normal(&mut a, &mut za);
                one_at_a_time(&mut b, &mut zb);
                assert_eq!(
                    za.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    zb.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                );
            }
            assert_eq!(a.random::<u64>(), b.random::<u64>(), "the generators end in the same state");
        }
    }

    #[test]
    fn reproducible_from_the_generator_state() {
        assert_eq!(draws(1000, 3), draws(1000, 3));
        assert_ne!(draws(1000, 3), draws(1000, 4));
    }
}
