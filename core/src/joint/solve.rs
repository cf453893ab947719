//! The solver loop (`joint` module docs, "Solver"; docs/joint-estimation.md,
//! "Solver"): [`fit_joint`] runs an unweighted pass and, with
//! [`Weighting::ResidualCovariance`], a second pass weighted by the inverse
//! residual covariance (maximum likelihood for the normal random part,
//! docs/method.md §5). Each pass is Levenberg–Marquardt: linearise with the
//! poses eliminated ([`super::schur`]), solve the reduced system in the
//! gauge-free subspace ([`super::gauge`]), Jacobi-scaled, damped and cut by
//! its eigenvalues, then apply the step to body, coefficients and poses.

use super::gauge::body_step;
use super::information::information;
use super::linearise::residual_covariance;
use super::problem::{Problem, State, validate_options};
use super::schur::{Linearisation, linearise};
use super::{JointError, JointFit, JointOptions, Weighting};
use crate::frames::MarkerFrames;
use crate::geometry::{Mat3, Vec3};
use nalgebra::{DMatrix, DVector, Rotation3, SymmetricEigen};

/// Tolerance (mm) of the unweighted first pass when a weighted pass follows.
const FIRST_PASS_TOLERANCE: f64 = 1e-3;

/// Fits body, poses and systematic function jointly (`joint` module docs): starts
/// from `nominal` (tool frame, mm), the poses registering each frame onto it
/// (docs/method.md §3.1) and `f = 0`. `normals` are unit normals in the tool
/// frame, in marker order; `frames` the session in the same marker order.
pub fn fit_joint(
    nominal: &[Vec3],
    normals: &[Vec3],
    frames: &MarkerFrames,
    options: &JointOptions,
) -> Result<JointFit, JointError> {
    validate_options(options)?;
    let problem = Problem::new(nominal, normals, frames, options)?;
    let mut state = problem.initial_state(frames)?;
    let weighted = options.weighting == Weighting::ResidualCovariance;
    let mut w = Mat3::identity();
    // With weighting, the unweighted pass only has to get close enough for
    // the residual covariance: the weighted pass converges from there.
    let first = if weighted {
        PassLimits { tolerance: FIRST_PASS_TOLERANCE.max(options.tolerance), max_iterations: options.max_iterations }
    } else {
        PassLimits { tolerance: options.tolerance, max_iterations: options.max_iterations }
    };
    let mut outcome = minimise(&problem, frames, &mut state, &w, first)?;
    let mut iterations = outcome.iterations;
    let mut dropped = outcome.dropped;
    if weighted {
        let cov = residual_covariance(&problem, frames, &state);
        w = cov
            .try_inverse()
            .filter(|m| m.iter().all(|v| v.is_finite()))
            .ok_or_else(|| JointError::Singular("residual covariance is not invertible (noise-free data?)".into()))?;
        let limits = PassLimits { tolerance: options.tolerance, max_iterations: options.max_iterations };
        outcome = minimise(&problem, frames, &mut state, &w, limits)?;
        iterations += outcome.iterations;
        dropped = dropped.max(outcome.dropped);
    }
    let information = information(&problem, &outcome.last, weighted);
    Ok(problem.result(frames, state, outcome.converged, iterations, dropped, information))
}

/// The reduced system in the gauge-free basis, Jacobi-scaled and
/// eigen-decomposed once per linearisation, so that several damping values
/// can be tried cheaply.
struct ReducedSystem {
    scale: DVector<f64>,
    eigen: SymmetricEigen<f64, nalgebra::Dyn>,
    rhs: DVector<f64>,
}

impl ReducedSystem {
    fn new(p: &Problem, lin: &Linearisation) -> Result<Self, JointError> {
        let z = &p.basis;
        let sz = z.transpose() * &lin.s * z;
        let gz = z.transpose() * &lin.g;
        let scale = DVector::from_iterator(
            sz.nrows(),
            (0..sz.nrows()).map(|k| if sz[(k, k)] > 0.0 { 1.0 / sz[(k, k)].sqrt() } else { 0.0 }),
        );
        if scale.iter().any(|v| *v == 0.0 || !v.is_finite()) {
            return Err(JointError::Singular("a parameter has no information (unexcited term?)".into()));
        }
        let a = DMatrix::from_fn(sz.nrows(), sz.ncols(), |r, c| sz[(r, c)] * scale[r] * scale[c]);
        let rhs = gz.component_mul(&scale);
        Ok(Self { scale, eigen: SymmetricEigen::new(a), rhs })
    }

    /// `δb` for damping `μ`; also the number of dropped eigen-directions.
    fn step(&self, p: &Problem, mu: f64) -> (DVector<f64>, usize) {
        let ev = &self.eigen.eigenvalues;
        let max = ev.iter().copied().fold(0.0, f64::max);
        let mut z = DVector::zeros(ev.len());
        let mut dropped = 0;
        for k in 0..ev.len() {
            if ev[k] <= p.rcond * max {
                dropped += 1;
                continue;
            }
            let v = self.eigen.eigenvectors.column(k);
            z += v * (v.dot(&self.rhs) / (ev[k] + mu));
        }
        (&p.basis * z.component_mul(&self.scale), dropped)
    }
}

/// Outcome of one pass of [`minimise`].
struct PassOutcome {
    iterations: usize,
    converged: bool,
    dropped: usize,
    last: Linearisation,
}

/// Stopping rule of one pass.
#[derive(Clone, Copy)]
struct PassLimits {
    tolerance: f64,
    max_iterations: usize,
}

/// Marquardt iterations at fixed `W`. Each iteration linearises once: the
/// trial point's linearisation also gives its cost, and is kept when the step
/// is accepted. A step below the tolerance is applied and ends the pass.
fn minimise(
    p: &Problem,
    frames: &MarkerFrames,
    state: &mut State,
    w: &Mat3,
    limits: PassLimits,
) -> Result<PassOutcome, JointError> {
    let mut mu = p.initial_damping;
    let mut lin = linearise(p, frames, state, w)?;
    let mut reduced = ReducedSystem::new(p, &lin)?;
    let (mut iterations, mut dropped) = (0, 0);
    while iterations < limits.max_iterations {
        iterations += 1;
        let (db, d) = reduced.step(p, mu);
        dropped = dropped.max(d);
        let trial = apply_step(p, state, &lin, &db);
        if step_is_small(p, &db, limits.tolerance) {
            *state = trial;
            return Ok(PassOutcome { iterations, converged: true, dropped, last: lin });
        }
        let trial_lin = linearise(p, frames, &trial, w)?;
        if trial_lin.cost <= lin.cost {
            *state = trial;
            lin = trial_lin;
            reduced = ReducedSystem::new(p, &lin)?;
            mu = (mu / 10.0).max(p.initial_damping);
        } else if (trial_lin.cost - lin.cost) <= 1e-13 * lin.cost {
            // At the minimum to rounding: no representable improvement left.
            return Ok(PassOutcome { iterations, converged: true, dropped, last: lin });
        } else {
            mu = (mu * 10.0).max(1e-6);
        }
    }
    Ok(PassOutcome { iterations, converged: false, dropped, last: lin })
}

/// Whether the body step and the coefficient step's largest effect on `f`
/// (on the scaled unit square) are below the tolerance.
fn step_is_small(p: &Problem, db: &DVector<f64>, tolerance: f64) -> bool {
    let body = db.rows(0, p.n_body).iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let nf = p.free.len();
    let coef = (0..3).map(|k| db.rows(p.coef_offset(k), nf).iter().map(|v| v.abs()).sum::<f64>()).fold(0.0, f64::max);
    body < tolerance && coef < tolerance
}

/// The state after step `δb`: body (gauge-aware, [`body_step`]), coefficients,
/// and the back-substituted poses applied as `R_j ← exp([ω_j]×) R_j`, `o_j ← o_j + t_j`.
fn apply_step(p: &Problem, s: &State, lin: &Linearisation, db: &DVector<f64>) -> State {
    let mut next = s.clone();
    next.body = body_step(p, &s.body, db);
    for (c, v) in next.coef.iter_mut().enumerate() {
        *v += db[p.n_body + c];
    }
    for (u, d) in lin.pose_steps(db).iter().enumerate() {
        let omega = Vec3::new(d[0], d[1], d[2]);
        next.rot[u] = Rotation3::new(omega).into_inner() * s.rot[u];
        next.origin[u] += Vec3::new(d[3], d[4], d[5]);
    }
    next
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::joint::fixtures::*;
    use crate::joint::*;

    #[test]
    fn noisy_fit_is_close_and_deterministic() {
        let (body, normals) = small_body();
        let truth = truth_systematic();
        let fr = frames(&body, &normals, &truth, Vec3::new(0.023, 0.026, 0.110), 1500, 2);
        let nominal = perturbed(&body, 2.0, 8);
        let a = fit_joint(&nominal, &normals, &fr, &JointOptions::default()).unwrap();
        let b = fit_joint(&nominal, &normals, &fr, &JointOptions::default()).unwrap();
        assert_eq!(a.systematic, b.systematic);
        assert_eq!(a.body, b.body);
        assert!(a.converged);
        let sigma = a.residual_covariance.diagonal().map(f64::sqrt);
        eprintln!("sigma {sigma:?} retained {:?}", a.information.retained);
        assert!((sigma - Vec3::new(0.023, 0.026, 0.110)).abs().max() < 0.01);
        assert!(a.information.retained.iter().all(|v| (-1e-9..=1.0 + 1e-9).contains(v)));
        assert!(a.information.coefficient_std.is_some());
    }
}
