//! Correlation of the leave-one-out FLE with the marker's state (paper §6.1,
//! the dependence of FLE on θ, φ, x, y, z and speed s; REFERENCE.md §3.5 and the
//! `correlations` diagnostics of API.md `fit_error_model`).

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

/// Pearson's r of two equally long series (two-pass, mean-centred); `None`
/// for fewer than two pairs, unequal lengths, a non-finite value or a zero
/// variance, so that no NaN escapes. Clamped to [−1, 1].
pub fn pearson(a: &[f64], b: &[f64]) -> Option<f64> {
    let n = a.len();
    if n < 2 || b.len() != n || !a.iter().chain(b).all(|v| v.is_finite()) {
        return None;
    }
    let (ma, mb) = (a.iter().sum::<f64>() / n as f64, b.iter().sum::<f64>() / n as f64);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        let (da, db) = (x - ma, y - mb);
        sab += da * db;
        saa += da * da;
        sbb += db * db;
    }
    let denominator = (saa * sbb).sqrt();
    (saa > 0.0 && sbb > 0.0 && denominator > 0.0 && denominator.is_finite())
        .then(|| (sab / denominator).clamp(-1.0, 1.0))
}

/// Correlates each error axis of `samples` with `variable` (samples for which
/// it returns `None` are skipped).
pub fn correlate(samples: &[LooSample], variable: impl Fn(&LooSample) -> Option<f64>) -> AxisCorrelation {
    let pairs: Vec<(&LooSample, f64)> = samples.iter().filter_map(|s| variable(s).map(|v| (s, v))).collect();
    let v: Vec<f64> = pairs.iter().map(|p| p.1).collect();
    let axis = |k: usize| pearson(&pairs.iter().map(|p| p.0.error[k]).collect::<Vec<_>>(), &v);
    AxisCorrelation { x: axis(0), y: axis(1), z: axis(2) }
}

/// All correlations of the `fit_error_model` diagnostics (API.md).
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
}
