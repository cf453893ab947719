//! Residuals and Jacobians of one marker sample (`joint` module docs, "Model";
//! docs/joint-estimation.md, "Formulation"): the prediction
//! `R_j (p_i − c) + o_j + f(θ, φ)` with θ, φ the angles of the normal
//! `R_j n_i` (docs/method.md §2) and `f` the polynomial of paper eq. 17
//! (docs/method.md §4), its residual and its Jacobian with respect to the
//! pose; and the residuals of a whole session, their RMS and covariance (the
//! weight of the second pass, docs/method.md §5) and the angle domain.

use super::CHUNK_FRAMES;
use super::problem::{Problem, State};
use crate::angles::theta_phi_deg;
use crate::frames::MarkerFrames;
use crate::geometry::{Mat3, Vec3, skew};
use crate::model::{Domain, Term};
use nalgebra::SMatrix;
use rayon::prelude::*;

/// Polynomial values and angle derivatives for one marker sample.
pub(super) struct TermValues {
    pub(super) tau: Vec<f64>,
    d_theta: Vec<f64>,
    d_phi: Vec<f64>,
}

impl TermValues {
    pub(super) fn new(n: usize) -> Self {
        Self { tau: vec![0.0; n], d_theta: vec![0.0; n], d_phi: vec![0.0; n] }
    }

    /// `τ_t = (θ/s)^a (φ/s)^b` and its derivatives per degree.
    fn fill(&mut self, free: &[Term], theta: f64, phi: f64, scale: f64) {
        let (pu, pv) = (powers(theta / scale), powers(phi / scale));
        for (t, term) in free.iter().enumerate() {
            let (a, b) = (term.theta as usize, term.phi as usize);
            self.tau[t] = pu[a] * pv[b];
            self.d_theta[t] = if a > 0 { a as f64 * pu[a - 1] * pv[b] / scale } else { 0.0 };
            self.d_phi[t] = if b > 0 { b as f64 * pu[a] * pv[b - 1] / scale } else { 0.0 };
        }
    }
}

/// `x⁰ … x⁶` (exponents are validated to be at most 6).
fn powers(x: f64) -> [f64; 7] {
    let mut p = [1.0; 7];
    for k in 1..7 {
        p[k] = p[k - 1] * x;
    }
    p
}

/// `f`, `∂f/∂θ`, `∂f/∂φ` (per axis) from scaled coefficients.
fn eval_f(coef: &[f64], tv: &TermValues) -> (Vec3, Vec3, Vec3) {
    let nf = tv.tau.len();
    let (mut f, mut ft, mut fp) = (Vec3::zeros(), Vec3::zeros(), Vec3::zeros());
    for k in 0..3 {
        let c = &coef[k * nf..(k + 1) * nf];
        for (t, ct) in c.iter().enumerate() {
            f[k] += ct * tv.tau[t];
            ft[k] += ct * tv.d_theta[t];
            fp[k] += ct * tv.d_phi[t];
        }
    }
    (f, ft, fp)
}

/// Gradients of θ and φ (degrees) with respect to the normal `m` in tracker
/// coordinates; `None` where an angle is undefined.
fn angle_gradients(m: &Vec3) -> Option<(Vec3, Vec3)> {
    let (dxz, dyz) = (m.x * m.x + m.z * m.z, m.y * m.y + m.z * m.z);
    if dxz < 1e-12 || dyz < 1e-12 {
        return None;
    }
    let k = 180.0 / std::f64::consts::PI;
    Some((Vec3::new(m.z, 0.0, -m.x) * (k / dxz), Vec3::new(0.0, m.z, -m.y) * (k / dyz)))
}

/// One linearised marker sample: residual `e = x − model` and the pose
/// Jacobian `A = ∂model/∂(ω, t)` (3×6); the body Jacobian is `R_j` and the
/// coefficient Jacobian `I ⊗ τᵀ`.
pub(super) struct Sample {
    pub(super) e: Vec3,
    pub(super) a: SMatrix<f64, 3, 6>,
}

/// Model of marker `i` in frame `u` (index into `frames_used`), filling `tv`:
/// the prediction, `r = R_j (p_i − c)`, `m = R_j n_i` and `(f, ∂f/∂θ, ∂f/∂φ)`.
fn predict(p: &Problem, s: &State, u: usize, i: usize, tv: &mut TermValues) -> (Vec3, Vec3, Vec3, (Vec3, Vec3, Vec3)) {
    let r = s.rot[u] * (s.body[i] - p.center);
    let m = s.rot[u] * p.normals[i];
    let (theta, phi) = theta_phi_deg(&m);
    tv.fill(&p.free, theta, phi, p.scale);
    let fd = eval_f(&s.coef, tv);
    (r + s.origin[u] + fd.0, r, m, fd)
}

pub(super) fn linearise_sample(
    p: &Problem,
    s: &State,
    u: usize,
    i: usize,
    x: &Vec3,
    tv: &mut TermValues,
) -> Option<Sample> {
    let (y, r, m, (_, f_theta, f_phi)) = predict(p, s, u, i, tv);
    let (g_theta, g_phi) = angle_gradients(&m)?;
    // ∂θ/∂ω = (m × ∇θ)ᵀ for the left perturbation R ← (I + [ω]×) R.
    let d_rot = -skew(&r) + f_theta * m.cross(&g_theta).transpose() + f_phi * m.cross(&g_phi).transpose();
    let mut a = SMatrix::<f64, 3, 6>::zeros();
    a.fixed_view_mut::<3, 3>(0, 0).copy_from(&d_rot);
    a.fixed_view_mut::<3, 3>(0, 3).copy_from(&Mat3::identity());
    Some(Sample { e: x - y, a })
}

/// Residuals of every used sample, in frame order (parallel over chunks).
fn residuals(p: &Problem, frames: &MarkerFrames, s: &State) -> Vec<Vec<(Vec3, f64, f64)>> {
    let nf = p.free.len();
    (0..p.frames_used.len().div_ceil(CHUNK_FRAMES))
        .into_par_iter()
        .map(|c| {
            let mut tv = TermValues::new(nf);
            let mut out = Vec::new();
            for u in c * CHUNK_FRAMES..((c + 1) * CHUNK_FRAMES).min(p.frames_used.len()) {
                let (x, seen) = frames.frame(p.frames_used[u]);
                for i in (0..x.len()).filter(|&i| seen[i]) {
                    let (y, _, m, _) = predict(p, s, u, i, &mut tv);
                    if angle_gradients(&m).is_some() {
                        let (theta, phi) = theta_phi_deg(&m);
                        out.push((x[i] - y, theta, phi));
                    }
                }
            }
            out
        })
        .collect()
}

/// RMS per axis, covariance (dof-corrected) and sample count.
pub(super) fn residual_stats(p: &Problem, frames: &MarkerFrames, s: &State) -> (Vec3, Mat3, usize) {
    let mut sum = Mat3::zeros();
    let mut n = 0usize;
    for chunk in residuals(p, frames, s) {
        for (e, _, _) in chunk {
            sum += e * e.transpose();
            n += 1;
        }
    }
    let dof = (6 * p.frames_used.len() + p.basis.ncols()) as f64;
    let nf = n.max(1) as f64;
    let rms = Vec3::new(sum[(0, 0)].sqrt(), sum[(1, 1)].sqrt(), sum[(2, 2)].sqrt()) / nf.sqrt();
    let denom = (3.0 * nf - dof).max(1.0) / 3.0;
    (rms, sum / denom, n)
}

pub(super) fn residual_covariance(p: &Problem, frames: &MarkerFrames, s: &State) -> Mat3 {
    residual_stats(p, frames, s).1
}

/// Range of θ and φ over the used samples (the fitted domain).
pub(super) fn angle_domain(p: &Problem, frames: &MarkerFrames, s: &State) -> Domain {
    let (mut t, mut f) = ([f64::INFINITY, f64::NEG_INFINITY], [f64::INFINITY, f64::NEG_INFINITY]);
    for chunk in residuals(p, frames, s) {
        for (_, theta, phi) in chunk {
            t = [t[0].min(theta), t[1].max(theta)];
            f = [f[0].min(phi), f[1].max(phi)];
        }
    }
    let widen = |r: [f64; 2]| if r[0] < r[1] { r } else { [r[0] - 1.0, r[0] + 1.0] };
    Domain { theta: widen(t), phi: widen(f) }
}
