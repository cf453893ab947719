//! Correlation of the leave-one-out FLE with the marker's state (paper §6.1,
//! the dependence of FLE on θ, φ, x, y, z and speed s; docs/method.md §3.5 and the
//! `correlations` diagnostics of docs/api.md `fit_error_model`).

use crate::loo::LooSample;
use serde::Serialize;

/// Pearson coefficients of the error along tracker X, Y and Z against one
/// variable; `None` where a variance is zero or there are fewer than two samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AxisCorrelation {
    /// corr(e_x, variable).
    pub x: Option<f64>,
    /// corr(e_y, variable).
    pub y: Option<f64>,
    /// corr(e_z, variable).
    pub z: Option<f64>,
}

/// Correlations of each error axis with θ, φ, the marker position x, y, z and
/// its speed s (the variables of the paper's `f_i(θ, φ, x, y, z, s)`, §5.4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Correlations {
    /// Against θ.
    pub theta: AxisCorrelation,
    /// Against φ.
    pub phi: AxisCorrelation,
    /// Against the marker's tracker x.
    pub x: AxisCorrelation,
    /// Against the marker's tracker y.
    pub y: AxisCorrelation,
    /// Against the marker's tracker z.
    pub z: AxisCorrelation,
    /// Against speed; samples without a speed are left out.
    pub speed: AxisCorrelation,
}

/// Why a Pearson coefficient is undefined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Undefined {
    /// Fewer than two pairs.
    TooFewPairs,
    /// The two series differ in length.
    UnequalLengths,
    /// A value is NaN or infinite.
    NotFinite,
    /// The first series is constant (zero variance).
    FirstConstant,
    /// The second series is constant (zero variance).
    SecondConstant,
}

impl Undefined {
    /// The reason in words, naming the series `a` and `b`.
    pub fn reason(self, a: &str, b: &str) -> String {
        match self {
            Self::TooFewPairs => format!("fewer than two ({a}, {b}) pairs"),
            Self::UnequalLengths => format!("{a} and {b} differ in length"),
            Self::NotFinite => format!("a {a} or {b} value is not a finite number"),
            Self::FirstConstant => format!("{a} is the same in every sample (zero variance)"),
            Self::SecondConstant => format!("{b} is the same in every sample (zero variance)"),
        }
    }
}

/// Pearson's r of two equally long series, or why it is undefined: fewer
/// than two pairs, unequal lengths, a non-finite value, or a series of zero
/// variance. Each series is divided by its largest magnitude first and then
/// mean-centred (two passes), so that no intermediate overflows or
/// underflows for any finite input (values near ±1e308 or 1e-320 alike).
/// Clamped to [−1, 1].
pub fn pearson_checked(a: &[f64], b: &[f64]) -> Result<f64, Undefined> {
    let n = a.len();
    if b.len() != n {
        return Err(Undefined::UnequalLengths);
    }
    if n < 2 {
        return Err(Undefined::TooFewPairs);
    }
    if !a.iter().chain(b).all(|v| v.is_finite()) {
        return Err(Undefined::NotFinite);
    }
    let da = centred_scaled(a).ok_or(Undefined::FirstConstant)?;
    let db = centred_scaled(b).ok_or(Undefined::SecondConstant)?;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in da.iter().zip(&db) {
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    // Scaled deviations are at most 2 in magnitude: the sums are finite and,
    // with a non-zero deviation present, positive.
    if saa <= 0.0 {
        return Err(Undefined::FirstConstant);
    }
    if sbb <= 0.0 {
        return Err(Undefined::SecondConstant);
    }
    Ok((sab / (saa.sqrt() * sbb.sqrt())).clamp(-1.0, 1.0))
}

/// `(v − mean) / max|v|` for finite `v`; `None` when every value is equal
/// (zero variance).
fn centred_scaled(v: &[f64]) -> Option<Vec<f64>> {
    let scale = v.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
    if scale == 0.0 {
        return None;
    }
    let scaled: Vec<f64> = v.iter().map(|x| x / scale).collect();
    let mean = scaled.iter().sum::<f64>() / v.len() as f64;
    let centred: Vec<f64> = scaled.iter().map(|x| x - mean).collect();
    (v.iter().any(|x| *x != v[0]) && centred.iter().any(|d| *d != 0.0)).then_some(centred)
}

/// [`pearson_checked`] without the reason: `None` where undefined, so that
/// no NaN escapes.
pub fn pearson(a: &[f64], b: &[f64]) -> Option<f64> {
    pearson_checked(a, b).ok()
}

/// Correlates each error axis of `samples` with `variable` (samples for which
/// it returns `None` are skipped).
pub fn correlate(samples: &[LooSample], variable: impl Fn(&LooSample) -> Option<f64>) -> AxisCorrelation {
    let pairs: Vec<(&LooSample, f64)> = samples.iter().filter_map(|s| variable(s).map(|v| (s, v))).collect();
    let v: Vec<f64> = pairs.iter().map(|p| p.1).collect();
    let axis = |k: usize| pearson(&pairs.iter().map(|p| p.0.error[k]).collect::<Vec<_>>(), &v);
    AxisCorrelation { x: axis(0), y: axis(1), z: axis(2) }
}

/// All correlations of the `fit_error_model` diagnostics (docs/api.md).
pub fn correlations(samples: &[LooSample]) -> Correlations {
    Correlations {
        theta: correlate(samples, |s| Some(s.theta)),
        phi: correlate(samples, |s| Some(s.phi)),
        x: correlate(samples, |s| Some(s.position.x)),
        y: correlate(samples, |s| Some(s.position.y)),
        z: correlate(samples, |s| Some(s.position.z)),
        speed: correlate(samples, |s| s.speed),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vec3;
    use proptest::prelude::*;

    fn sample(k: usize) -> LooSample {
        let t = k as f64;
        LooSample {
            frame: k,
            marker: 0,
            error: Vec3::new(2.0 * t + 1.0, -t, 0.5),
            theta: t,
            phi: (t * 1.3).sin(),
            position: Vec3::new(t, 0.0, -2200.0),
            speed: k.is_multiple_of(2).then_some(t * t),
        }
    }

    #[test]
    fn perfect_and_undefined_correlations() {
        let s: Vec<LooSample> = (0..50).map(sample).collect();
        let c = correlations(&s);
        assert!((c.theta.x.unwrap() - 1.0).abs() < 1e-12);
        assert!((c.theta.y.unwrap() + 1.0).abs() < 1e-12);
        assert_eq!(c.theta.z, None); // constant error
        assert_eq!(c.y.x, None); // constant position
        assert!(c.speed.x.unwrap() > 0.9);
        assert!(c.phi.x.unwrap().abs() < 0.5);
        assert_eq!(pearson(&[1.0], &[2.0]), None);
        assert_eq!(pearson(&[1.0, f64::NAN], &[2.0, 3.0]), None);
        assert_eq!(correlations(&[]).theta.x, None);
    }

    #[test]
    fn huge_and_tiny_values_do_not_overflow() {
        // saa · sbb overflows to infinity unscaled: the old code reported no correlation.
        let a: Vec<f64> = (0..20).map(|k| 1e300 * k as f64 / 20.0).collect();
        let b: Vec<f64> = a.iter().map(|x| -0.5 * x).collect();
        assert!((pearson_checked(&a, &a).unwrap() - 1.0).abs() < 1e-12);
        assert!((pearson_checked(&a, &b).unwrap() + 1.0).abs() < 1e-12);
        // Near the largest finite value even the sums of the values overflow.
        let big = [f64::MAX, -f64::MAX, f64::MAX, -f64::MAX];
        assert!((pearson_checked(&big, &[1.0, -1.0, 1.0, -1.0]).unwrap() - 1.0).abs() < 1e-12);
        // Squares of subnormal deviations underflow to zero unscaled.
        let tiny: Vec<f64> = (0..10).map(|k| 1e-320 * k as f64).collect();
        let line: Vec<f64> = (0..10).map(|k| 3.0 * k as f64 + 1.0).collect();
        assert!(pearson_checked(&tiny, &line).unwrap() > 0.999);
    }

    #[test]
    fn undefined_correlations_say_why() {
        assert_eq!(pearson_checked(&[1.0], &[2.0]), Err(Undefined::TooFewPairs));
        assert_eq!(pearson_checked(&[], &[]), Err(Undefined::TooFewPairs));
        assert_eq!(pearson_checked(&[1.0, 2.0], &[1.0]), Err(Undefined::UnequalLengths));
        assert_eq!(pearson_checked(&[1.0, f64::INFINITY], &[1.0, 2.0]), Err(Undefined::NotFinite));
        assert_eq!(pearson_checked(&[0.1; 7], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]), Err(Undefined::FirstConstant));
        assert_eq!(pearson_checked(&[1.0, 2.0, 3.0], &[0.0; 3]), Err(Undefined::SecondConstant));
        assert_eq!(pearson_checked(&[1e308; 3], &[1.0, 2.0, 3.0]), Err(Undefined::FirstConstant));
        assert!(Undefined::FirstConstant.reason("PTS RMS", "E_cal").contains("PTS RMS"));
    }

    /// The textbook two-pass formula, for inputs where it cannot overflow.
    fn pearson_naive(a: &[f64], b: &[f64]) -> f64 {
        let n = a.len() as f64;
        let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for (x, y) in a.iter().zip(b) {
            sab += (x - ma) * (y - mb);
            saa += (x - ma) * (x - ma);
            sbb += (y - mb) * (y - mb);
        }
        sab / (saa * sbb).sqrt()
    }

    /// Two related series of 3 to 40 values in [−1, 1].
    fn arb_pair() -> impl Strategy<Value = (Vec<f64>, Vec<f64>)> {
        prop::collection::vec((-1.0..1.0f64, -1.0..1.0f64), 3..40)
            .prop_map(|v| v.into_iter().map(|(x, e)| (x, x + e)).unzip())
            .prop_filter("both series vary", |(a, b): &(Vec<f64>, Vec<f64>)| {
                let spread =
                    |v: &[f64]| v.iter().fold(f64::MIN, |m, x| m.max(*x)) - v.iter().fold(f64::MAX, |m, x| m.min(*x));
                spread(a) > 1e-3 && spread(b) > 1e-3
            })
    }

    proptest! {
        /// r agrees with the textbook formula where that cannot overflow,
        /// lies in [−1, 1], and is symmetric.
        #[test]
        fn agrees_with_the_textbook_formula((a, b) in arb_pair()) {
            let r = pearson_checked(&a, &b).unwrap();
            prop_assert!((r - pearson_naive(&a, &b)).abs() < 1e-12, "{} vs {}", r, pearson_naive(&a, &b));
            prop_assert!((-1.0..=1.0).contains(&r));
            prop_assert!((r - pearson_checked(&b, &a).unwrap()).abs() < 1e-15);
        }

        /// r is unchanged by a positive scale and a shift of either series
        /// for scales from 1e-300 to 1e300 (where `saa·sbb` of the textbook
        /// formula overflows or underflows), and flips sign under a negative scale.
        #[test]
        fn invariant_under_scaling_and_shifting((a, b) in arb_pair(), exponent in -300i32..300, shift in -5.0..5.0f64) {
            let r = pearson_checked(&a, &b).unwrap();
            let scale = 10f64.powi(exponent);
            let moved: Vec<f64> = a.iter().map(|x| (x + shift) * scale).collect();
            let r2 = pearson_checked(&moved, &b).unwrap();
            prop_assert!((r - r2).abs() < 1e-9, "r {} vs {} at scale {:e}", r, r2, scale);
            let both: Vec<f64> = b.iter().map(|y| -y * scale).collect();
            let r3 = pearson_checked(&moved, &both).unwrap();
            prop_assert!((r + r3).abs() < 1e-9, "r {} vs {} at scale {:e}", r, r3, scale);
        }

        /// A series against a positive (negative) multiple of itself is
        /// r = 1 (−1) at any magnitude up to the largest finite number.
        #[test]
        fn exact_relations_at_any_magnitude(v in prop::collection::vec(-1.0..1.0f64, 2..30), exponent in -300i32..=308) {
            prop_assume!(v.iter().any(|x| *x != v[0]));
            let scale = 10f64.powi(exponent).min(f64::MAX);
            let a: Vec<f64> = v.iter().map(|x| x * scale).collect();
            prop_assume!(a.iter().any(|x| *x != a[0]));
            prop_assert!((pearson_checked(&a, &v).unwrap() - 1.0).abs() < 1e-12);
            let neg: Vec<f64> = v.iter().map(|x| -x).collect();
            prop_assert!((pearson_checked(&a, &neg).unwrap() + 1.0).abs() < 1e-12);
        }
    }
}
