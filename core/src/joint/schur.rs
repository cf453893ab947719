//! The Schur reduction (`joint` module docs, "Solver"; docs/joint-estimation.md,
//! "Solver"): the Gauss–Newton normal equations with each frame's 6-dof pose
//! eliminated, `S = H_bb − Σ_j K_jᵀ K_j`, `g_S = g_b − Σ_j K_jᵀ v_j` with
//! `H_jj = L_j L_jᵀ`, `K_j = L_j⁻¹ H_jb`, `v_j = L_j⁻¹ g_j`, accumulated per
//! chunk of [`CHUNK_FRAMES`] frames and reduced in chunk order; and the
//! back-substitution `δ_j = L_j⁻ᵀ (v_j − K_j δb)` of the pose steps.

use super::linearise::{TermValues, linearise_sample};
use super::problem::{Problem, State};
use super::{CHUNK_FRAMES, JointError};
use crate::frames::MarkerFrames;
use crate::geometry::{Mat3, Vec3};
use nalgebra::{DMatrix, DVector, Matrix6, Matrix6xX, SMatrix, Vector6};
use rayon::prelude::*;

/// Elimination data of one chunk of frames for the back-substitution
/// `δ_j = L_j⁻ᵀ (v_j − K_j δb)`, with `H_jj = L_j L_jᵀ`, `K_j = L_j⁻¹ H_jb`
/// (rows `6j'..6j'+6` of `k`, `j'` the frame's place in the chunk) and
/// `v_j = L_j⁻¹ g_j`. The pose's contribution to the reduced system is
/// `−K_jᵀ K_j` and `−K_jᵀ v_j`, one matrix product per chunk.
struct ChunkElimination {
    l: Vec<Matrix6<f64>>,
    k: DMatrix<f64>,
    v: DVector<f64>,
}

/// The reduced system `S δb = g` and what is needed to recover the poses.
pub(super) struct Linearisation {
    pub(super) cost: f64,
    pub(super) s: DMatrix<f64>,
    pub(super) g: DVector<f64>,
    chunks: Vec<ChunkElimination>,
}

/// Partial sums of one chunk of frames.
struct ChunkSums {
    cost: f64,
    /// `H_bb − Σ H_bj H_jj⁻¹ H_jb` without the coefficient–coefficient block.
    s: DMatrix<f64>,
    g: DVector<f64>,
    /// `Σ τ τᵀ` (expanded to `W ⊗ Σττᵀ` at the end).
    tt: DMatrix<f64>,
    elimination: ChunkElimination,
}

impl ChunkSums {
    fn new(n: usize, nf: usize, frames: usize) -> Self {
        Self {
            cost: 0.0,
            s: DMatrix::zeros(n, n),
            g: DVector::zeros(n),
            tt: DMatrix::zeros(nf, nf),
            elimination: ChunkElimination {
                l: Vec::with_capacity(frames),
                k: DMatrix::zeros(6 * frames, n),
                v: DVector::zeros(6 * frames),
            },
        }
    }
}

pub(super) fn linearise(p: &Problem, frames: &MarkerFrames, s: &State, w: &Mat3) -> Result<Linearisation, JointError> {
    let n = p.n_params();
    let nf = p.free.len();
    let chunks: Vec<Result<ChunkSums, JointError>> = (0..p.frames_used.len().div_ceil(CHUNK_FRAMES))
        .into_par_iter()
        .map(|c| {
            let range = c * CHUNK_FRAMES..((c + 1) * CHUNK_FRAMES).min(p.frames_used.len());
            let mut acc = ChunkSums::new(n, nf, range.len());
            let mut tv = TermValues::new(nf);
            for (local, u) in range.enumerate() {
                frame_normal_equations(p, frames, s, w, u, local, &mut acc, &mut tv)?;
            }
            let el = &acc.elimination;
            acc.s.gemm(-1.0, &el.k.transpose(), &el.k, 1.0);
            acc.g.gemv_tr(-1.0, &el.k, &el.v, 1.0);
            Ok(acc)
        })
        .collect();
    let mut total = Linearisation { cost: 0.0, s: DMatrix::zeros(n, n), g: DVector::zeros(n), chunks: Vec::new() };
    let mut tt = DMatrix::zeros(nf, nf);
    for chunk in chunks {
        let chunk = chunk?;
        total.cost += chunk.cost;
        total.s += &chunk.s;
        total.g += &chunk.g;
        tt += &chunk.tt;
        total.chunks.push(chunk.elimination);
    }
    add_coefficient_block(p, &mut total.s, &tt, w);
    symmetrise_from_upper(&mut total.s);
    Ok(total)
}

/// `H_cc = W ⊗ Σ ττᵀ` (row k·T + t, column l·T + s: `W_kl Σ τ_t τ_s`).
fn add_coefficient_block(p: &Problem, s: &mut DMatrix<f64>, tt: &DMatrix<f64>, w: &Mat3) {
    let nf = p.free.len();
    for k in 0..3 {
        for l in 0..3 {
            let mut block = s.view_mut((p.coef_offset(k), p.coef_offset(l)), (nf, nf));
            block += tt * w[(k, l)];
        }
    }
}

/// Adds frame `u`'s samples to the chunk sums (upper triangle of `S`) and
/// stores its pose elimination as row block `local` of the chunk's
/// [`ChunkElimination`].
#[allow(clippy::too_many_arguments)]
fn frame_normal_equations(
    p: &Problem,
    frames: &MarkerFrames,
    s: &State,
    w: &Mat3,
    u: usize,
    local: usize,
    acc: &mut ChunkSums,
    tv: &mut TermValues,
) -> Result<(), JointError> {
    let (x, seen) = frames.frame(p.frames_used[u]);
    let cols = frame_columns(p, seen);
    let n_body_cols = cols.len() - 3 * p.free.len();
    let mut e_jb = Matrix6xX::<f64>::zeros(cols.len());
    let mut hjj = Matrix6::<f64>::zeros();
    let mut gj = Vector6::<f64>::zeros();
    let rt_w = s.rot[u].transpose() * w;
    let mut body_col = 0;
    for i in (0..x.len()).filter(|&i| seen[i]) {
        let Some(sample) = linearise_sample(p, s, u, i, &x[i], tv) else {
            body_col += if p.slot[i].is_some() { 3 } else { 0 };
            continue;
        };
        let we = w * sample.e;
        let at_w = sample.a.transpose() * w;
        acc.cost += sample.e.dot(&we);
        hjj += at_w * sample.a;
        gj += at_w * sample.e;
        if let Some(o) = p.slot[i] {
            add_body_terms(p, acc, o, &s.rot[u], &rt_w, &sample.e, tv);
            let mut view = e_jb.fixed_view_mut::<6, 3>(0, body_col);
            view += at_w * s.rot[u];
            body_col += 3;
        }
        add_coefficient_terms(p, acc, &we, &at_w, &mut e_jb, n_body_cols, tv);
    }
    let chol =
        hjj.cholesky().ok_or_else(|| JointError::Singular(format!("pose block of frame {}", p.frames_used[u])))?;
    let l = chol.l();
    forward_substitute(&l, e_jb.as_mut_slice());
    let mut v = gj;
    forward_substitute(&l, v.as_mut_slice());
    let el = &mut acc.elimination;
    for (c, &gc) in cols.iter().enumerate() {
        for r in 0..6 {
            el.k[(6 * local + r, gc)] = e_jb[(r, c)];
        }
    }
    el.v.rows_mut(6 * local, 6).copy_from(&v);
    el.l.push(l);
    Ok(())
}

/// The columns of `b` a frame touches: its seen, estimated markers (3 each,
/// ascending) and all coefficients.
fn frame_columns(p: &Problem, seen: &[bool]) -> Vec<usize> {
    let mut cols = Vec::with_capacity(p.n_params());
    for (i, s) in seen.iter().enumerate() {
        if let (true, Some(o)) = (*s, p.slot[i]) {
            cols.extend(o..o + 3);
        }
    }
    cols.extend(p.n_body..p.n_params());
    cols
}

/// Solves `L y = b` in place for each 6-vector column of `b` (column-major).
fn forward_substitute(l: &Matrix6<f64>, b: &mut [f64]) {
    for col in b.chunks_exact_mut(6) {
        for r in 0..6 {
            let mut v = col[r];
            for c in 0..r {
                v -= l[(r, c)] * col[c];
            }
            col[r] = v / l[(r, r)];
        }
    }
}

/// Coefficient rows of one sample: `g_c += (W e)_k τ`, and the pose–coefficient
/// block `(AᵀW)_{:,k} τᵀ` into the frame's compact columns.
fn add_coefficient_terms(
    p: &Problem,
    acc: &mut ChunkSums,
    we: &Vec3,
    at_w: &SMatrix<f64, 6, 3>,
    e_jb: &mut Matrix6xX<f64>,
    first_col: usize,
    tv: &TermValues,
) {
    let nf = p.free.len();
    let es = e_jb.as_mut_slice();
    for k in 0..3 {
        let off = p.coef_offset(k);
        let a = at_w.column(k);
        for (t, &tau) in tv.tau.iter().enumerate() {
            acc.g[off + t] += we[k] * tau;
            let c = (first_col + k * nf + t) * 6;
            for r in 0..6 {
                es[c + r] += a[r] * tau;
            }
        }
    }
    add_outer(&mut acc.tt, &tv.tau);
}

/// `tt += τ τᵀ`.
fn add_outer(tt: &mut DMatrix<f64>, tau: &[f64]) {
    let n = tau.len();
    for (c, &b) in tau.iter().enumerate() {
        let col = &mut tt.as_mut_slice()[c * n..(c + 1) * n];
        for (v, &a) in col.iter_mut().zip(tau) {
            *v += a * b;
        }
    }
}

/// Body rows of one sample: `H_pp += RᵀWR`, `H_pc += RᵀW ⊗ τᵀ` (upper
/// triangle: body columns precede coefficient columns) and `g_p += RᵀW e`.
fn add_body_terms(p: &Problem, acc: &mut ChunkSums, o: usize, rot: &Mat3, rt_w: &Mat3, e: &Vec3, tv: &TermValues) {
    let n = acc.s.nrows();
    let mut block = acc.s.fixed_view_mut::<3, 3>(o, o);
    block += rt_w * rot;
    let gp = rt_w * e;
    for a in 0..3 {
        acc.g[o + a] += gp[a];
    }
    let sm = acc.s.as_mut_slice();
    for k in 0..3 {
        let off = p.coef_offset(k);
        for (t, &tau) in tv.tau.iter().enumerate() {
            let column = &mut sm[(off + t) * n..(off + t + 1) * n];
            for a in 0..3 {
                column[o + a] += rt_w[(a, k)] * tau;
            }
        }
    }
}

/// Copies the upper triangle of `s` onto the lower one.
fn symmetrise_from_upper(s: &mut DMatrix<f64>) {
    let n = s.nrows();
    for c in 0..n {
        for r in c + 1..n {
            s[(r, c)] = s[(c, r)];
        }
    }
}

impl Linearisation {
    /// The pose steps `δ_j = L_j⁻ᵀ (v_j − K_j δb)` of the used frames, in
    /// frame order (`(ω_j, t_j)` per frame).
    pub(super) fn pose_steps(&self, db: &DVector<f64>) -> Vec<Vector6<f64>> {
        let mut steps = Vec::with_capacity(self.chunks.iter().map(|c| c.l.len()).sum());
        for chunk in &self.chunks {
            let y = &chunk.v - &chunk.k * db;
            for (local, l) in chunk.l.iter().enumerate() {
                steps.push(back_substitute(l, &Vector6::from_iterator(y.rows(6 * local, 6).iter().copied())));
            }
        }
        steps
    }
}

/// Solves `Lᵀ d = y` (`L` lower triangular).
fn back_substitute(l: &Matrix6<f64>, y: &Vector6<f64>) -> Vector6<f64> {
    let mut d = Vector6::zeros();
    for r in (0..6).rev() {
        let mut v = y[r];
        for c in r + 1..6 {
            v -= l[(c, r)] * d[c];
        }
        d[r] = v / l[(r, r)];
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::joint::fixtures::*;
    use crate::joint::*;

    #[test]
    fn result_does_not_depend_on_the_thread_count() {
        let (body, normals) = small_body();
        let fr = frames(&body, &normals, &truth_systematic(), Vec3::new(0.023, 0.026, 0.110), 700, 5);
        let nominal = perturbed(&body, 2.0, 9);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| fit_joint(&nominal, &normals, &fr, &JointOptions::default()).unwrap())
        };
        let (one, three) = (run(1), run(3));
        assert_eq!(one.systematic, three.systematic);
        assert_eq!(one.body, three.body);
        assert_eq!(one.poses, three.poses);
        assert_eq!(one.iterations, three.iterations);
    }
}
