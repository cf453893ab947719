//! Fitting the systematic function `f(θ, φ)` (paper §5.4 eq. 14, §6.1.2
//! eq. 17; docs/method.md §3.6), method `paper`: linear least squares by QR of
//! the leave-one-out FLE samples, each tracker axis separately.
//!
//! The model is linear in its coefficients, so QR gives the optimum the paper
//! reached with Levenberg–Marquardt. Angles are scaled by 1/[`ANGLE_SCALE_DEG`]
//! inside the solve (θ³ at 60° is 2·10⁵ against 1 for the constant) and the
//! coefficients are rescaled exactly afterwards.

use crate::geometry::Vec3;
use crate::loo::LooSample;
use crate::model::{AxisCoefficients, Domain, Systematic, Term, paper_terms};
use nalgebra::{DMatrix, Dyn, OMatrix, U3};

/// Angle scale of the internal design matrix, degrees: the columns are
/// `(θ/60)^a (φ/60)^b`, of order one over the paper's ±60° range.
pub const ANGLE_SCALE_DEG: f64 = 60.0;

/// `|R_kk| / max |R_jj|` of the QR factor below which the design is taken
/// as rank deficient (terms not separable from these samples).
const RANK_TOLERANCE: f64 = 1e-10;

/// The label of the constant term in every fit (docs/method.md §4).
pub const CONSTANT_TERM_NOTE: &str = "not observable from rigid-body data: a translation shared by all markers cancels \
     in every registration; the fitted value comes from the other terms' correlation (docs/method.md §4)";

/// Why a systematic function cannot be fitted. Never NaN coefficients.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// No term to fit.
    #[error("at least one term is needed")]
    NoTerms,
    /// A term appears twice.
    #[error("term θ^{theta} φ^{phi} appears twice")]
    DuplicateTerm { theta: u32, phi: u32 },
    /// Not more samples than terms (no residual degree of freedom).
    #[error("{samples} samples for {terms} terms: need more samples than terms")]
    TooFewSamples { samples: usize, terms: usize },
    /// The terms cannot be separated from these samples (e.g. all θ equal).
    #[error("the design is rank deficient at term θ^{theta} φ^{phi}: the samples do not separate the terms")]
    RankDeficient { theta: u32, phi: u32 },
    /// A sample angle or error is NaN or infinite.
    #[error("sample {0} has a non-finite angle or error")]
    NonFinite(usize),
    /// The given domain is not finite with min < max.
    #[error("the domain must be finite with min < max")]
    BadDomain,
}

/// A fitted systematic function with its diagnostics (docs/method.md §3.6).
#[derive(Debug, Clone, PartialEq)]
pub struct SystematicFit {
    /// The function, with named terms, and the domain it was fitted on.
    pub systematic: Systematic,
    /// RMS of the residuals `e − f(θ, φ)` per tracker axis, mm.
    pub residual_rms: Vec3,
    /// Standard error of each coefficient per axis: `sqrt(σ̂² [(AᵀA)⁻¹]_tt)`,
    /// `σ̂² = RSS / (N − terms)` (same units as the coefficients).
    pub standard_errors: AxisCoefficients,
    /// Number of samples fitted.
    pub samples: usize,
    /// Index (in `systematic.terms`) of the constant term, if the term list has
    /// one: its coefficient is [`CONSTANT_TERM_NOTE`].
    pub constant_term: Option<usize>,
}

impl SystematicFit {
    /// The label of the constant coefficient, when the term list has one.
    pub fn constant_note(&self) -> Option<&'static str> {
        self.constant_term.map(|_| CONSTANT_TERM_NOTE)
    }
}

/// Fits `f` on [`paper_terms`] (eq. 17, Table 3 order) to leave-one-out
/// samples, the domain being the observed θ, φ range (docs/method.md §3.6).
pub fn fit_paper(samples: &[LooSample]) -> Result<SystematicFit, FitError> {
    fit_samples(samples, &paper_terms(), None)
}

/// Fits `f` on any term list to leave-one-out samples: `e_k ≈ Σ_t c_{k,t} θ^a φ^b`
/// per axis k (paper eq. 14, 17). `domain` defaults to the observed θ, φ range.
pub fn fit_samples(samples: &[LooSample], terms: &[Term], domain: Option<Domain>) -> Result<SystematicFit, FitError> {
    let angles: Vec<(f64, f64)> = samples.iter().map(|s| (s.theta, s.phi)).collect();
    let errors: Vec<Vec3> = samples.iter().map(|s| s.error).collect();
    fit_points(&angles, &errors, terms, domain)
}

/// The least-squares core: `errors[i] ≈ f(angles[i])` with `angles[i] = (θ, φ)`
/// in degrees, by Householder QR of the scaled design matrix (one
/// factorisation, three right-hand sides). Refuses duplicate terms, too few
/// samples and rank deficiency with a [`FitError`].
pub fn fit_points(
    angles: &[(f64, f64)],
    errors: &[Vec3],
    terms: &[Term],
    domain: Option<Domain>,
) -> Result<SystematicFit, FitError> {
    check_terms(terms)?;
    let (n, m) = (angles.len().min(errors.len()), terms.len());
    if n <= m {
        return Err(FitError::TooFewSamples { samples: n, terms: m });
    }
    if let Some(i) = (0..n).find(|&i| !finite_sample(angles[i], &errors[i])) {
        return Err(FitError::NonFinite(i));
    }
    let domain = match domain {
        Some(d) if valid_domain(&d) => d,
        Some(_) => return Err(FitError::BadDomain),
        None => observed_domain(&angles[..n]),
    };
    let a = design_matrix(&angles[..n], terms);
    let b = OMatrix::<f64, Dyn, U3>::from_fn(n, |i, k| errors[i][k]);
    let qr = a.qr();
    let r = qr.r();
    check_rank(&r, terms)?;
    let mut qtb = b;
    qr.q_tr_mul(&mut qtb);
    let rt = r.rows(0, m).into_owned();
    let coef = rt
        .solve_upper_triangular(&qtb.rows(0, m).into_owned())
        .ok_or(FitError::RankDeficient { theta: terms[m - 1].theta, phi: terms[m - 1].phi })?;
    // The residual of the least-squares solution is the part of Qᵀb below row m.
    let rss: Vec3 = Vec3::from_fn(|k, _| qtb.view((m, k), (n - m, 1)).norm_squared());
    let r_inv = rt
        .solve_upper_triangular(&DMatrix::identity(m, m))
        .ok_or(FitError::RankDeficient { theta: terms[m - 1].theta, phi: terms[m - 1].phi })?;
    // diag (AᵀA)⁻¹ = diag R⁻¹R⁻ᵀ: squared row norms of R⁻¹.
    let var_unit: Vec<f64> = (0..m).map(|t| r_inv.row(t).norm_squared()).collect();
    let dof = (n - m) as f64;
    let unscale = |t: usize| ANGLE_SCALE_DEG.powi((terms[t].theta + terms[t].phi) as i32);
    let axis = |k: usize| -> (Vec<f64>, Vec<f64>) {
        let sigma2 = rss[k] / dof;
        let c = (0..m).map(|t| coef[(t, k)] / unscale(t)).collect();
        let se = (0..m).map(|t| (sigma2 * var_unit[t]).sqrt() / unscale(t)).collect();
        (c, se)
    };
    let ((cx, sx), (cy, sy), (cz, sz)) = (axis(0), axis(1), axis(2));
    Ok(SystematicFit {
        systematic: Systematic::new(terms.to_vec(), AxisCoefficients { x: cx, y: cy, z: cz }, domain),
        residual_rms: rss.map(|v| (v / n as f64).sqrt()),
        standard_errors: AxisCoefficients { x: sx, y: sy, z: sz },
        samples: n,
        constant_term: terms.iter().position(Term::is_constant),
    })
}

/// The scaled design matrix `A_it = (θ_i/60)^a (φ_i/60)^b`.
fn design_matrix(angles: &[(f64, f64)], terms: &[Term]) -> DMatrix<f64> {
    DMatrix::from_fn(angles.len(), terms.len(), |i, t| {
        let (theta, phi) = angles[i];
        terms[t].eval(theta / ANGLE_SCALE_DEG, phi / ANGLE_SCALE_DEG)
    })
}

fn check_terms(terms: &[Term]) -> Result<(), FitError> {
    if terms.is_empty() {
        return Err(FitError::NoTerms);
    }
    let mut seen = std::collections::HashSet::new();
    match terms.iter().find(|t| !seen.insert(**t)) {
        Some(t) => Err(FitError::DuplicateTerm { theta: t.theta, phi: t.phi }),
        None => Ok(()),
    }
}

fn check_rank(r: &DMatrix<f64>, terms: &[Term]) -> Result<(), FitError> {
    let d: Vec<f64> = (0..terms.len()).map(|t| r[(t, t)].abs()).collect();
    let max = d.iter().copied().fold(0.0, f64::max);
    match d.iter().position(|v| v.is_nan() || *v <= RANK_TOLERANCE * max) {
        Some(t) => Err(FitError::RankDeficient { theta: terms[t].theta, phi: terms[t].phi }),
        None => Ok(()),
    }
}

fn finite_sample((theta, phi): (f64, f64), e: &Vec3) -> bool {
    theta.is_finite() && phi.is_finite() && e.iter().all(|v| v.is_finite())
}

fn valid_domain(d: &Domain) -> bool {
    let ok = |r: &[f64; 2]| r[0].is_finite() && r[1].is_finite() && r[0] < r[1];
    ok(&d.theta) && ok(&d.phi)
}

/// `[min, max]` of the observed θ and φ (widened by 1e-9° if a range is a
/// single value, so the domain stays valid).
fn observed_domain(angles: &[(f64, f64)]) -> Domain {
    let range = |f: &dyn Fn(&(f64, f64)) -> f64| {
        let (lo, hi) = angles.iter().map(f).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        if lo < hi { [lo, hi] } else { [lo - 1e-9, hi + 1e-9] }
    };
    Domain { theta: range(&|a| a.0), phi: range(&|a| a.1) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ErrorModel;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn grid() -> Vec<(f64, f64)> {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        (0..2000).map(|_| (rng.random_range(-60.0..60.0), rng.random_range(-60.0..60.0))).collect()
    }

    #[test]
    fn recovers_exact_polynomial() {
        let truth = ErrorModel::paper_table3().systematic.unwrap();
        let angles = grid();
        let errors: Vec<Vec3> = angles.iter().map(|&(t, p)| truth.eval(t, p)).collect();
        let fit = fit_points(&angles, &errors, &paper_terms(), None).unwrap();
        for k in 0..3 {
            for (a, b) in fit.systematic.coefficients.axis(k).iter().zip(truth.coefficients.axis(k)) {
                assert!((a - b).abs() <= 1e-9 * b.abs().max(1e-12), "{a} vs {b}");
            }
        }
        assert!(fit.residual_rms.norm() < 1e-12);
        assert_eq!(fit.constant_term, Some(3));
        assert!(fit.constant_note().unwrap().contains("not observable"));
        assert!(fit.systematic.domain.theta[0] >= -60.0 && fit.systematic.domain.theta[1] <= 60.0);
    }

    #[test]
    fn standard_errors_match_noise() {
        // e = 0.1 + N(0, 0.05²) on the constant term only: se(c) = 0.05/√N.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let angles = grid();
        let errors: Vec<Vec3> = (0..angles.len())
            .map(|_| Vec3::from_fn(|_, _| 0.1 + 0.05 * rng.sample::<f64, _>(rand_distr::StandardNormal)))
            .collect();
        let terms = [Term { theta: 0, phi: 0 }, Term { theta: 1, phi: 0 }];
        let fit = fit_points(&angles, &errors, &terms, Some(Domain::paper())).unwrap();
        let expect = 0.05 / (angles.len() as f64).sqrt();
        assert!((fit.standard_errors.x[0] / expect - 1.0).abs() < 0.1, "{:?}", fit.standard_errors);
        assert!((fit.residual_rms.y - 0.05).abs() < 0.005);
        assert!((fit.systematic.coefficients.z[0] - 0.1).abs() < 5.0 * expect);
        assert_eq!(fit.systematic.domain, Domain::paper());
    }

    #[test]
    fn refuses_bad_problems() {
        let angles = grid();
        let errors = vec![Vec3::zeros(); angles.len()];
        assert_eq!(
            fit_points(&angles[..10], &errors, &paper_terms(), None),
            Err(FitError::TooFewSamples { samples: 10, terms: 10 })
        );
        let same_theta: Vec<(f64, f64)> = angles.iter().map(|a| (5.0, a.1)).collect();
        assert!(matches!(fit_points(&same_theta, &errors, &paper_terms(), None), Err(FitError::RankDeficient { .. })));
        let dup = [Term { theta: 1, phi: 0 }, Term { theta: 1, phi: 0 }];
        assert!(matches!(fit_points(&angles, &errors, &dup, None), Err(FitError::DuplicateTerm { .. })));
        assert_eq!(fit_points(&angles, &errors, &[], None), Err(FitError::NoTerms));
        let mut bad = errors.clone();
        bad[7].y = f64::NAN;
        assert_eq!(fit_points(&angles, &bad, &paper_terms(), None), Err(FitError::NonFinite(7)));
        let d = Domain { theta: [1.0, 1.0], phi: [0.0, 1.0] };
        assert_eq!(fit_points(&angles, &errors, &paper_terms(), Some(d)), Err(FitError::BadDomain));
    }
}
