//! Fitting the systematic function `f(θ, φ)` (paper §5.4 eq. 14, §6.1.2
//! eq. 17; docs/method.md §3.6), method `paper`: linear least squares by QR of
//! the leave-one-out FLE samples, each tracker axis separately.
//!
//! The model is linear in its coefficients, so QR gives the optimum the paper
//! reached with Levenberg–Marquardt. Angles are scaled by 1/[`ANGLE_SCALE_DEG`]
//! inside the solve (θ³ at 60° is 2·10⁵ against 1 for the constant) and the
//! coefficients are rescaled exactly afterwards.

use crate::geometry::{Mat3, Vec3};
use crate::loo::LooSample;
use crate::model::{AxisCoefficients, Domain, Systematic, Term, paper_terms};
use nalgebra::{DMatrix, DVector, Dyn, OMatrix, U3};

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
    /// A weight of the generalised least-squares fit is not a finite symmetric
    /// positive-definite 3×3 matrix (index of the weight), or there is not one
    /// per sample (index = the number given).
    #[error("weight {0} is not finite, symmetric and positive definite, or the weights do not match the samples")]
    BadWeight(usize),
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
    let (n, domain) = checked_problem(angles, errors, terms, domain)?;
    let m = terms.len();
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

/// The 3×3 weights of [`fit_points_weighted`]: the cost is
/// `Σ_i r_iᵀ W_i r_i` with `r_i = e_i − f(θ_i, φ_i)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AxisWeights<'a> {
    /// One weight for every sample.
    Common(Mat3),
    /// One weight per sample, in sample order.
    PerSample(&'a [Mat3]),
}

impl AxisWeights<'_> {
    /// The weight of sample `i`.
    fn of(&self, i: usize) -> &Mat3 {
        match self {
            AxisWeights::Common(w) => w,
            AxisWeights::PerSample(w) => &w[i],
        }
    }
}

/// Which covariance gives the weight of the second pass of
/// [`fit_samples_weighted`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LooWeighting {
    /// `W = Σ̂⁻¹` for every sample, `Σ̂` the residual covariance of all
    /// samples after the unweighted fit (degrees-of-freedom corrected). With
    /// one design shared by the three axes this gives exactly the unweighted
    /// coefficients (see [`fit_points_weighted`]).
    Common,
    /// `W_i = Σ̂_m⁻¹` with `Σ̂_m` the residual covariance of the samples of
    /// sample i's marker `m`: leave-one-out samples of markers far from the
    /// others' centroid carry more registration error.
    PerMarker,
}

/// The generalised least-squares fit of eq. 14/17 (docs/method.md §3.6) with
/// the three tracker axes fitted together:
/// `min Σ_i (e_i − Cᵀa_i)ᵀ W_i (e_i − Cᵀa_i)`, `a_i` the terms at
/// `(θ_i, φ_i)` (degrees) and `C` the coefficients (terms × axes).
///
/// Solved by the normal equations `Σ_i (W_i ⊗ a_i a_iᵀ) vec C = Σ_i (W_i e_i) ⊗ a_i`
/// in the scaled variables of [`fit_points`], by a Jacobi-scaled symmetric
/// eigen-decomposition (a direction whose eigenvalue is below
/// `RANK_TOLERANCE² · λ_max` makes it [`FitError::RankDeficient`]).
///
/// With `W_i = I` this is [`fit_points`]. So it is with any common `W`: the
/// axes share one design, so the stationarity condition `AᵀA C W = AᵀE W` is
/// solved by the per-axis least-squares `C` whatever the invertible `W`
/// (seemingly unrelated regressions with identical regressors). Only weights
/// that vary between samples change the estimate.
///
/// `standard_errors` are `sqrt(s² [N⁻¹]_tt)`, `N` the normal matrix and
/// `s² = Σ rᵀWr / (3(n − terms))`: the maximum-likelihood standard errors
/// when `W_i` is the inverse covariance up to a common scale. `residual_rms`
/// is per axis, unweighted, as in [`fit_points`].
pub fn fit_points_weighted(
    angles: &[(f64, f64)],
    errors: &[Vec3],
    terms: &[Term],
    domain: Option<Domain>,
    weights: AxisWeights<'_>,
) -> Result<SystematicFit, FitError> {
    let (n, domain) = checked_problem(angles, errors, terms, domain)?;
    check_weights(&weights, n)?;
    let m = terms.len();
    let a = design_matrix(&angles[..n], terms);
    let (normal, rhs) = normal_equations(&a, &errors[..n], &weights);
    let (coef, normal_inv) = solve_normal(normal, rhs, terms)?;
    let (mut rss, mut weighted) = (Vec3::zeros(), 0.0);
    for i in 0..n {
        let f = Vec3::from_fn(|k, _| (0..m).map(|t| a[(i, t)] * coef[k * m + t]).sum());
        let r = errors[i] - f;
        rss += r.component_mul(&r);
        weighted += (r.transpose() * weights.of(i) * r)[0];
    }
    let s2 = weighted / (3 * (n - m)) as f64;
    let unscale = |t: usize| ANGLE_SCALE_DEG.powi((terms[t].theta + terms[t].phi) as i32);
    let coefficients = |k: usize| (0..m).map(|t| coef[k * m + t] / unscale(t)).collect::<Vec<_>>();
    let se = |k: usize| (0..m).map(|t| (s2 * normal_inv[(k * m + t, k * m + t)]).sqrt() / unscale(t)).collect();
    Ok(SystematicFit {
        systematic: Systematic::new(
            terms.to_vec(),
            AxisCoefficients { x: coefficients(0), y: coefficients(1), z: coefficients(2) },
            domain,
        ),
        residual_rms: rss.map(|v| (v / n as f64).sqrt()),
        standard_errors: AxisCoefficients { x: se(0), y: se(1), z: se(2) },
        samples: n,
        constant_term: terms.iter().position(Term::is_constant),
    })
}

/// The paper's fit given a maximum-likelihood weight: an unweighted fit
/// ([`fit_samples`]), the residual covariance of its leave-one-out samples,
/// then [`fit_points_weighted`] with `W = Σ̂⁻¹` (common or per marker, see
/// [`LooWeighting`]). Leave-one-out errors have correlated axes (the Z noise
/// is larger and the registration mixes it in), which this weight accounts
/// for; their correlation between samples of one frame is not modelled.
pub fn fit_samples_weighted(
    samples: &[LooSample],
    terms: &[Term],
    domain: Option<Domain>,
    weighting: LooWeighting,
) -> Result<SystematicFit, FitError> {
    let first = fit_samples(samples, terms, domain)?;
    let residuals: Vec<Vec3> =
        samples.iter().map(|s| s.error - first.systematic.eval_polynomial(s.theta, s.phi)).collect();
    let dof_scale = samples.len() as f64 / (samples.len() - terms.len()) as f64;
    let angles: Vec<(f64, f64)> = samples.iter().map(|s| (s.theta, s.phi)).collect();
    let errors: Vec<Vec3> = samples.iter().map(|s| s.error).collect();
    let domain = Some(first.systematic.domain);
    match weighting {
        LooWeighting::Common => {
            let w = inverse_covariance(residuals.iter(), dof_scale).ok_or(FitError::BadWeight(0))?;
            fit_points_weighted(&angles, &errors, terms, domain, AxisWeights::Common(w))
        }
        LooWeighting::PerMarker => {
            let markers = samples.iter().map(|s| s.marker).max().map_or(0, |m| m + 1);
            let per_marker: Vec<Option<Mat3>> = (0..markers)
                .map(|mk| {
                    let own = samples.iter().zip(&residuals).filter(|(s, _)| s.marker == mk).map(|(_, r)| r);
                    inverse_covariance(own, dof_scale)
                })
                .collect();
            let w: Vec<Mat3> = samples
                .iter()
                .map(|s| per_marker[s.marker].ok_or(FitError::BadWeight(s.marker)))
                .collect::<Result<_, _>>()?;
            fit_points_weighted(&angles, &errors, terms, domain, AxisWeights::PerSample(&w))
        }
    }
}

/// [`fit_samples_weighted`] on [`paper_terms`], the domain observed.
pub fn fit_paper_weighted(samples: &[LooSample], weighting: LooWeighting) -> Result<SystematicFit, FitError> {
    fit_samples_weighted(samples, &paper_terms(), None, weighting)
}

/// `(Σ r rᵀ / count · dof_scale)⁻¹` of the residuals; `None` with fewer than
/// four residuals or a singular covariance.
fn inverse_covariance<'a>(residuals: impl Iterator<Item = &'a Vec3>, dof_scale: f64) -> Option<Mat3> {
    let (sum, count) = residuals.fold((Mat3::zeros(), 0usize), |(s, c), r| (s + r * r.transpose(), c + 1));
    if count < 4 {
        return None;
    }
    (sum * (dof_scale / count as f64)).cholesky().map(|c| c.inverse())
}

/// The normal matrix `Σ_i W_i ⊗ a_i a_iᵀ` (axis-major: index `k·m + t`) and
/// right-hand side `Σ_i (W_i e_i) ⊗ a_i` of the scaled design `a`.
fn normal_equations(a: &DMatrix<f64>, errors: &[Vec3], weights: &AxisWeights<'_>) -> (DMatrix<f64>, DVector<f64>) {
    let m = a.ncols();
    let mut normal = DMatrix::zeros(3 * m, 3 * m);
    let mut rhs = DVector::zeros(3 * m);
    if let AxisWeights::Common(w) = weights {
        let ata = a.tr_mul(a);
        let ate = a.tr_mul(&DMatrix::from_fn(errors.len(), 3, |i, k| errors[i][k])) * w;
        for (k, l) in (0..3).flat_map(|k| (0..3).map(move |l| (k, l))) {
            normal.view_mut((k * m, l * m), (m, m)).copy_from(&(&ata * w[(k, l)]));
        }
        for k in 0..3 {
            rhs.rows_mut(k * m, m).copy_from(&ate.column(k));
        }
        return (normal, rhs);
    }
    // Block (k, l) is Aᵀ diag(W_i[k, l]) A; the right-hand side of axis k is
    // Aᵀ (W_i e_i)_k.
    let n = errors.len();
    for k in 0..3 {
        for l in 0..3 {
            let scaled = DMatrix::from_fn(n, m, |i, t| weights.of(i)[(k, l)] * a[(i, t)]);
            normal.view_mut((k * m, l * m), (m, m)).copy_from(&a.tr_mul(&scaled));
        }
        let we = DVector::from_fn(n, |i, _| (weights.of(i) * errors[i])[k]);
        rhs.rows_mut(k * m, m).copy_from(&a.tr_mul(&we));
    }
    (normal, rhs)
}

/// Solves the normal equations by a Jacobi-scaled symmetric
/// eigen-decomposition; returns the solution and the inverse normal matrix.
fn solve_normal(
    normal: DMatrix<f64>,
    rhs: DVector<f64>,
    terms: &[Term],
) -> Result<(DVector<f64>, DMatrix<f64>), FitError> {
    let m = terms.len();
    let deficient = |j: usize| FitError::RankDeficient { theta: terms[j % m].theta, phi: terms[j % m].phi };
    let d: DVector<f64> = normal.diagonal().map(|v| if v > 0.0 { 1.0 / v.sqrt() } else { 0.0 });
    if let Some(j) = d.iter().position(|v| *v == 0.0) {
        return Err(deficient(j));
    }
    let scaled = DMatrix::from_fn(normal.nrows(), normal.ncols(), |r, c| normal[(r, c)] * d[r] * d[c]);
    let eig = scaled.symmetric_eigen();
    let max = eig.eigenvalues.max();
    if let Some(j) = eig.eigenvalues.iter().position(|v| v.is_nan() || *v <= RANK_TOLERANCE * RANK_TOLERANCE * max) {
        let v = eig.eigenvectors.column(j);
        return Err(deficient(v.iamax()));
    }
    let inv_scaled =
        &eig.eigenvectors * DMatrix::from_diagonal(&eig.eigenvalues.map(|v| 1.0 / v)) * eig.eigenvectors.transpose();
    let inv = DMatrix::from_fn(inv_scaled.nrows(), inv_scaled.ncols(), |r, c| inv_scaled[(r, c)] * d[r] * d[c]);
    let solution = &inv * rhs;
    Ok((solution, inv))
}

/// Every weight finite, symmetric (to 1e-12 relative) and positive definite,
/// and one per sample when given per sample.
fn check_weights(weights: &AxisWeights<'_>, n: usize) -> Result<(), FitError> {
    let ok = |w: &Mat3| {
        let scale = w.abs().max();
        w.iter().all(|v| v.is_finite()) && (w - w.transpose()).abs().max() <= 1e-12 * scale && w.cholesky().is_some()
    };
    match weights {
        AxisWeights::Common(w) => {
            if ok(w) {
                Ok(())
            } else {
                Err(FitError::BadWeight(0))
            }
        }
        AxisWeights::PerSample(w) if w.len() != n => Err(FitError::BadWeight(w.len())),
        AxisWeights::PerSample(w) => match w.iter().position(|w| !ok(w)) {
            Some(i) => Err(FitError::BadWeight(i)),
            None => Ok(()),
        },
    }
}

/// The checks shared by the fits: valid terms, more samples than terms, finite
/// samples and a valid (or the observed) domain. Returns the sample count
/// (the shorter of `angles` and `errors`) and the domain.
fn checked_problem(
    angles: &[(f64, f64)],
    errors: &[Vec3],
    terms: &[Term],
    domain: Option<Domain>,
) -> Result<(usize, Domain), FitError> {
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
    Ok((n, domain))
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
    use crate::model::{ErrorModel, table4_mean_abs};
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

    /// Noisy samples of the reference model, Z noise larger and correlated
    /// with X (as in leave-one-out samples).
    fn noisy_samples(seed: u64) -> (Vec<(f64, f64)>, Vec<Vec3>) {
        let truth = ErrorModel::paper_table3().systematic.unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let angles = grid();
        let errors = angles
            .iter()
            .map(|&(t, p)| {
                let z = Vec3::from_fn(|_, _| rng.sample::<f64, _>(rand_distr::StandardNormal));
                truth.eval_polynomial(t, p) + Vec3::new(0.02 * z.x, 0.03 * z.y, 0.05 * z.x + 0.1 * z.z)
            })
            .collect();
        (angles, errors)
    }

    /// The coefficients agree to `rel` of the largest, compared in the scaled
    /// variables `(θ/60)^a (φ/60)^b` (each term's size over ±60°).
    fn assert_same_coefficients(a: &SystematicFit, b: &SystematicFit, rel: f64) {
        let unit = |t: &Term| ANGLE_SCALE_DEG.powi((t.theta + t.phi) as i32);
        for k in 0..3 {
            let scaled = |f: &SystematicFit| -> Vec<f64> {
                f.systematic.coefficients.axis(k).iter().zip(&f.systematic.terms).map(|(c, t)| c * unit(t)).collect()
            };
            let (x, y) = (scaled(a), scaled(b));
            let scale = y.iter().fold(0.0_f64, |s, c| s.max(c.abs()));
            for (t, (p, q)) in x.iter().zip(&y).enumerate() {
                assert!((p - q).abs() <= rel * scale, "axis {k} term {t}: {p} vs {q}");
            }
        }
    }

    #[test]
    fn weighted_fit_with_identity_weight_is_the_unweighted_fit() {
        let (angles, errors) = noisy_samples(3);
        let plain = fit_points(&angles, &errors, &paper_terms(), None).unwrap();
        let w =
            fit_points_weighted(&angles, &errors, &paper_terms(), None, AxisWeights::Common(Mat3::identity())).unwrap();
        assert_same_coefficients(&w, &plain, 1e-9);
        assert!((w.residual_rms - plain.residual_rms).norm() < 1e-12);
        assert_eq!(w.systematic.domain, plain.systematic.domain);
        let ones = vec![Mat3::identity(); angles.len()];
        let per = fit_points_weighted(&angles, &errors, &paper_terms(), None, AxisWeights::PerSample(&ones)).unwrap();
        assert_same_coefficients(&per, &plain, 1e-9);
    }

    #[test]
    fn weighted_fit_recovers_an_exact_polynomial() {
        let truth = ErrorModel::paper_table3().systematic.unwrap();
        let angles = grid();
        let errors: Vec<Vec3> = angles.iter().map(|&(t, p)| truth.eval_polynomial(t, p)).collect();
        let w = Mat3::new(4.0, 0.5, -1.0, 0.5, 2.0, 0.3, -1.0, 0.3, 1.0);
        let varying: Vec<Mat3> = (0..angles.len()).map(|i| w * (1.0 + (i % 7) as f64)).collect();
        for weights in [AxisWeights::Common(w), AxisWeights::PerSample(&varying)] {
            let fit = fit_points_weighted(&angles, &errors, &paper_terms(), None, weights).unwrap();
            for k in 0..3 {
                for (a, b) in fit.systematic.coefficients.axis(k).iter().zip(truth.coefficients.axis(k)) {
                    assert!((a - b).abs() <= 1e-9 * b.abs().max(1e-12), "{a} vs {b}");
                }
            }
            assert!(fit.residual_rms.norm() < 1e-12);
        }
    }

    #[test]
    fn a_common_weight_does_not_change_the_coefficients() {
        // Identical regressors on the three axes: GLS with one W is per-axis OLS.
        let (angles, errors) = noisy_samples(4);
        let plain = fit_points(&angles, &errors, &paper_terms(), None).unwrap();
        let w = Mat3::new(30.0, 0.0, -12.0, 0.0, 11.0, 0.0, -12.0, 0.0, 8.0);
        let fit = fit_points_weighted(&angles, &errors, &paper_terms(), None, AxisWeights::Common(w)).unwrap();
        assert_same_coefficients(&fit, &plain, 1e-9);
    }

    #[test]
    fn per_sample_weights_down_weight_noisy_samples() {
        // Half the samples 10× noisier: weighting them by 1/100 must fit closer.
        let truth = ErrorModel::paper_table3().systematic.unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let angles = grid();
        let sigma = |i: usize| if i.is_multiple_of(2) { 0.01 } else { 0.1 };
        let errors: Vec<Vec3> = (0..angles.len())
            .map(|i| {
                let z = Vec3::from_fn(|_, _| rng.sample::<f64, _>(rand_distr::StandardNormal));
                truth.eval_polynomial(angles[i].0, angles[i].1) + z * sigma(i)
            })
            .collect();
        let w: Vec<Mat3> = (0..angles.len()).map(|i| Mat3::identity() / sigma(i).powi(2)).collect();
        let score = |fit: &SystematicFit| {
            table4_mean_abs(|t, p| fit.systematic.eval_shape(t, p) - truth.eval_shape(t, p), 60.0).norm()
        };
        let plain = fit_points(&angles, &errors, &paper_terms(), None).unwrap();
        let weighted = fit_points_weighted(&angles, &errors, &paper_terms(), None, AxisWeights::PerSample(&w)).unwrap();
        assert!(score(&weighted) < 0.5 * score(&plain), "{} vs {}", score(&weighted), score(&plain));
    }

    #[test]
    fn weighted_fit_refuses_bad_weights() {
        let (angles, errors) = noisy_samples(6);
        let terms = paper_terms();
        let not_pd = Mat3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0);
        assert_eq!(
            fit_points_weighted(&angles, &errors, &terms, None, AxisWeights::Common(not_pd)),
            Err(FitError::BadWeight(0))
        );
        let short = vec![Mat3::identity(); 5];
        assert_eq!(
            fit_points_weighted(&angles, &errors, &terms, None, AxisWeights::PerSample(&short)),
            Err(FitError::BadWeight(5))
        );
        let mut one_bad = vec![Mat3::identity(); angles.len()];
        one_bad[9][(0, 1)] = 0.5;
        assert_eq!(
            fit_points_weighted(&angles, &errors, &terms, None, AxisWeights::PerSample(&one_bad)),
            Err(FitError::BadWeight(9))
        );
        let same_theta: Vec<(f64, f64)> = angles.iter().map(|a| (5.0, a.1)).collect();
        assert!(matches!(
            fit_points_weighted(&same_theta, &errors, &terms, None, AxisWeights::Common(Mat3::identity())),
            Err(FitError::RankDeficient { .. })
        ));
    }
}
