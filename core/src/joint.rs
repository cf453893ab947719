//! Joint estimation of the body geometry, the per-frame poses and the
//! systematic function (docs/joint-estimation.md; the paper's §9 future work, docs/method.md §7
//! "Note on R2").
//!
//! # Why
//!
//! The paper refines the reference body from the same session it fits
//! (docs/method.md §3.2). Each refined marker position then contains that
//! marker's mean systematic error, the leave-one-out residuals lose it, and the
//! fitted function comes out 20–30 % too small. Here body, poses and function
//! are estimated together from every seen marker, so nothing is absorbed
//! before the function is fitted.
//!
//! # Model
//!
//! For frame `j` and seen marker `i` (tracker coordinates, mm):
//!
//! ```text
//! x_{j,i} = R_j (p_i − c) + o_j + f(θ_{j,i}, φ_{j,i}; c_f) + ε_{j,i},     m_{j,i} = R_j n_i
//! θ_{j,i} = atan2(m_x, m_z),  φ_{j,i} = atan2(m_y, m_z)   (degrees, docs/method.md §2)
//! f_k(θ, φ) = Σ_t c_{k,t} θ^{a_t} φ^{b_t}                  (paper eq. 17, docs/method.md §4)
//! ```
//!
//! `p_i` are the body's marker positions in the tool frame, `n_i` the known
//! unit normals, `c` the (fixed) centroid of the nominal geometry, and
//! `o_j = R_j c + T_j` the image of that centroid; the pose is reported as the
//! usual `x = R_j p + T_j`. The rotation is parametrised about the centroid so
//! that the pose block is well conditioned at tracker distances.
//!
//! The unknowns `(R_j, o_j)` (6 per frame), `p` (3M) and `c_f` (3 axes × the
//! non-constant terms) minimise `Σ_{j,i} r_{j,i}ᵀ W r_{j,i}` with
//! `r = x − model`; `W` is `I` in a first pass and, with
//! [`Weighting::ResidualCovariance`], the inverse of the residual covariance
//! of that pass in a second one (maximum likelihood for the normal random part
//! of docs/method.md §5).
//!
//! # Solver
//!
//! Levenberg–Marquardt on the Gauss–Newton normal equations, exploiting the
//! block structure: each frame's 6-dof pose couples only to its own residuals,
//! so the pose blocks `H_jj` (6×6) are eliminated by the Schur complement
//!
//! ```text
//! S = H_bb − Σ_j H_bj H_jj⁻¹ H_jb,    g_S = g_b − Σ_j H_bj H_jj⁻¹ g_j
//! ```
//!
//! leaving a dense system in `b = (p, c_f)` (3M + 3T unknowns: 66 + 27 for
//! the composite body). Per frame, with `H_jj = L Lᵀ`, `K_j = L⁻¹ H_jb` and
//! `v_j = L⁻¹ g_j`, the pose contributes `−K_jᵀ K_j` and `−K_jᵀ v_j`; the
//! `K_j` of a chunk of frames are stacked so that this is one matrix product
//! per chunk. The reduced step is taken in the gauge-free subspace (below),
//! Jacobi-scaled, damped by Marquardt's `μ` and solved by a symmetric
//! eigen-decomposition, which also drops directions whose eigenvalue is below
//! `rcond · λ_max` (reported in [`JointFit::dropped_directions`]; none for the
//! canonical sessions). The poses follow by back-substitution,
//! `δ_j = L⁻ᵀ (v_j − K_j δb)`, and are applied as `R_j ← exp([ω_j]×) R_j`. A
//! step is accepted when the cost does not rise; otherwise `μ` grows tenfold.
//! Per-frame work runs on rayon over fixed chunks of [`CHUNK_FRAMES`] frames,
//! reduced in chunk order, so the result does not depend on the thread count.
//! This is a full Gauss–Newton step in all unknowns at once (not an
//! alternation), and converges in 3–5 steps per pass from a nominal 2 mm off.
//!
//! # Gauge and what cannot be observed
//!
//! * **Translation of the body** (exact null direction): `p_i → p_i + t`,
//!   `o_j → o_j − R_j t` leaves every residual unchanged. Fixed by
//!   `Σ_i p_i = Σ_i p_nom,i` (both gauges).
//! * **Rotation of the body** is *not* a gauge freedom here: the normals are
//!   given in the tool frame, so turning the body against them changes every
//!   `θ, φ`. It is weakly observable (a polynomial can largely follow a shift
//!   of its argument). [`Gauge::Centroid`] (default) estimates it; the fitted
//!   body then sits in the frame the normals are given in, and
//!   [`JointFit::nominal_to_body`] says how far that is from the nominal's
//!   frame (≈ 0.2–0.4° for a nominal 2 mm off). The body's rigid rotation
//!   part of each step is applied as an exact rotation (an additive one
//!   stretches the body by `O(|ω|²)`, which is the size of the cost
//!   differences along this flat direction and stalls the iteration).
//!   [`Gauge::Nominal`] instead holds the orientation to the nominal's by
//!   `Σ_i p_i × (p_nom,i − c) = 0` (the linearised condition that registering
//!   the body onto the nominal gives the identity, docs/method.md §3.2); both
//!   constraints are linear in `p`, so every step stays in the orthogonal
//!   complement of their gradients. That keeps the tool frame but turns the
//!   normals by the nominal's own registration error and biases `f`: on
//!   noise-free composite sessions 2–6 % of X's shape, against 0.00 % with
//!   the centroid gauge.
//! * **The constant term** of `f` (docs/method.md §4) is a translation shared by
//!   all markers and is absorbed by every `o_j`: it is not an unknown, is
//!   reported as 0 and listed in [`JointFit::unobservable_terms`].
//! * **Displacement along the normals** (exact in the physics, near-null in
//!   the polynomial): `f(m) = d·m`, every marker's error a common distance `d`
//!   along its own normal `m = R_j n_i`, equals `R_j (d n_i)`, so it is
//!   absorbed exactly by the body `p_i → p_i + d n_i`. It is no polynomial in
//!   (θ, φ), but its cubic approximation (X ∝ θ, Y ∝ φ, Z ∝ −(θ² + φ²)/2 plus
//!   cubic corrections) is, and that is the weakest direction of the fit:
//!   only ≈ 0.3 % of its information survives freeing the body
//!   ([`Information::retained`], [`Information::weakest_direction`]). It is
//!   kept (estimating it is unbiased when the truth is the polynomial) but it
//!   makes the X and Y linear terms variance-limited: along that direction
//!   the standard error is ≈ 1/√0.003 ≈ 19× that with a known body. The
//!   nominal cannot pin it: the data determine `d` to ≈ 0.004 mm, a nominal
//!   2 mm off knows the mean along-normal offset only to ≈ 0.15 mm. More
//!   generally, to first order `θ_{j,i} ≈ θ_j + Δθ_i`, so terms linear in the angles split into a
//!   per-frame translation (absorbed by the pose) and a per-marker offset
//!   (absorbed by the body); only the nonlinearity of the angle map separates
//!   them. The Marquardt damping and the eigenvalue cut-off guard against a
//!   session that does not excite them at all.
//!
//! Angles enter the polynomial scaled by `angle_scale_deg` internally (terms
//! of order one); reported coefficients are per degree, as everywhere else.

use crate::angles::theta_phi_deg;
use crate::frames::MarkerFrames;
use crate::geometry::{Mat3, Rigid, Vec3, centroid, skew};
use crate::model::{AxisCoefficients, Domain, Systematic, Term, paper_terms};
use crate::registration::register_pairs;
use nalgebra::{DMatrix, DVector, Matrix6, Matrix6xX, Rotation3, SMatrix, SymmetricEigen, Vector6};
use rayon::prelude::*;

/// Frames per rayon work item; partial sums are reduced in chunk order.
pub const CHUNK_FRAMES: usize = 64;

/// Tolerance (mm) of the unweighted first pass when a weighted pass follows.
const FIRST_PASS_TOLERANCE: f64 = 1e-3;

/// How residuals are weighted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Weighting {
    /// `W = I`: plain least squares over the three tracker axes.
    Unweighted,
    /// A first pass with `W = I`, then a second pass with `W = Σ̂⁻¹`, `Σ̂` the
    /// (degrees-of-freedom corrected) residual covariance of the first pass.
    ResidualCovariance,
}

/// How the tool frame of the estimated body is fixed (module docs, "Gauge").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gauge {
    /// Centroid and orientation held to the nominal's (6 linear constraints).
    Nominal,
    /// Only the centroid held (3 constraints); the body's orientation relative
    /// to its normals is estimated from the data, where it is weakly observable
    /// through `f`'s dependence on the angles.
    Centroid,
}

/// Options of [`fit_joint`].
#[derive(Debug, Clone, PartialEq)]
pub struct JointOptions {
    /// Iterations per pass (each accepted or rejected Marquardt step counts).
    pub max_iterations: usize,
    /// Convergence: the largest body step (mm) and the largest change the
    /// coefficient step can make to `f` on `|θ|, |φ| ≤ angle_scale_deg` (mm)
    /// are both below this.
    pub tolerance: f64,
    /// Polynomial terms of `f` (the constant, if present, is not estimated).
    pub terms: Vec<Term>,
    /// Only frames with at least this many seen markers take part (≥ 3).
    pub min_markers: usize,
    /// Residual weighting.
    pub weighting: Weighting,
    /// Hold the body at the given geometry and estimate only poses and `f`
    /// (the "true geometry" baseline); no body gauge is then needed.
    pub fix_body: bool,
    /// Gauge of the body frame (ignored with `fix_body`).
    pub gauge: Gauge,
    /// Angle scale (degrees) of the internal polynomial variables.
    pub angle_scale_deg: f64,
    /// Initial Marquardt damping (relative to the Jacobi-scaled diagonal).
    pub initial_damping: f64,
    /// Eigenvalues of the scaled reduced system below `rcond · λ_max` are dropped.
    pub rcond: f64,
}

impl Default for JointOptions {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            tolerance: 1e-6,
            terms: paper_terms(),
            min_markers: 3,
            weighting: Weighting::ResidualCovariance,
            fix_body: false,
            gauge: Gauge::Centroid,
            angle_scale_deg: 45.0,
            initial_damping: 1e-9,
            rcond: 1e-12,
        }
    }
}

/// How much the session tells about the systematic coefficients, at the
/// solution: the reduced information `S_cc` on the coefficients with the
/// body held (poses eliminated), versus `M = S_cc − S_cb S_bb⁻¹ S_bc` with the
/// body free (in its gauge). `retained` are the eigenvalues of
/// `S_cc^{-1/2} M S_cc^{-1/2}`, ascending, in `[0, 1]`: the fraction of
/// information that survives freeing the body, per direction.
#[derive(Debug, Clone, PartialEq)]
pub struct Information {
    /// Retained fractions, ascending (empty when the body was fixed).
    pub retained: Vec<f64>,
    /// The coefficient direction with the smallest retained fraction, as
    /// coefficients of the scaled variables `(θ/s)^a (φ/s)^b`, `s` =
    /// `angle_scale_deg`, normalised to a largest magnitude of 1.
    pub weakest_direction: Option<AxisCoefficients>,
    /// Standard errors of the coefficients (per degree units), from the inverse
    /// of the information; `None` unless weighted by the residual covariance.
    pub coefficient_std: Option<AxisCoefficients>,
}

/// The result of [`fit_joint`].
#[derive(Debug, Clone, PartialEq)]
pub struct JointFit {
    /// Marker positions in the tool frame (mm), in marker order. Markers seen
    /// in no used frame keep their nominal position (see `fixed_markers`).
    pub body: Vec<Vec3>,
    /// Pose `x = R p + T` of each used frame, in the order of `frames_used`.
    pub poses: Vec<Rigid>,
    /// Indices of the frames that took part.
    pub frames_used: Vec<usize>,
    /// Indices of markers not estimated (never seen in a used frame).
    pub fixed_markers: Vec<usize>,
    /// The fitted function, with the option's terms; the constant is 0.
    pub systematic: Systematic,
    /// Terms that rigid-body data cannot observe (the constant), reported as 0.
    pub unobservable_terms: Vec<Term>,
    /// Angle (degrees) of the rotation that registers the fitted body onto
    /// the nominal: how far the data turned the tool frame (0 with
    /// [`Gauge::Nominal`] up to the linearisation of its constraint).
    pub frame_rotation_deg: f64,
    /// The rigid transform registering the nominal geometry onto the fitted
    /// body (docs/method.md §3.1): maps a point given in the nominal's frame
    /// (e.g. a calibrated tip) into the fitted body's frame.
    pub nominal_to_body: Rigid,
    /// Marquardt steps taken, both passes together.
    pub iterations: usize,
    /// Whether the last pass met the tolerance.
    pub converged: bool,
    /// RMS residual per tracker axis (mm).
    pub residual_rms: Vec3,
    /// Residual covariance (mm², degrees-of-freedom corrected).
    pub residual_covariance: Mat3,
    /// Number of marker samples used.
    pub samples: usize,
    /// Largest number of eigen-directions dropped from a reduced solve.
    pub dropped_directions: usize,
    /// Observability diagnostics at the solution.
    pub information: Information,
}

/// Why [`fit_joint`] failed. Never a NaN result.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JointError {
    /// Nominal geometry, normals and frames disagree on the marker count.
    #[error("nominal has {nominal} markers, normals {normals}, frames {frames}")]
    LengthMismatch { nominal: usize, normals: usize, frames: usize },
    /// The frames' position and seen arrays do not match `times × n_markers`.
    #[error("frames: positions and seen mask must hold times × n_markers entries")]
    MalformedFrames,
    /// An input coordinate or normal is not finite (or a normal is zero).
    #[error("non-finite or zero input: {0}")]
    NonFinite(String),
    /// An option is out of range.
    #[error("invalid option {name}: {reason}")]
    InvalidOption { name: &'static str, reason: String },
    /// Too few usable frames.
    #[error("only {used} frames have at least {min_markers} seen markers that register")]
    TooFewFrames { used: usize, min_markers: usize },
    /// A linear system could not be solved.
    #[error("singular system: {0}")]
    Singular(String),
}

/// Fits body, poses and systematic function jointly (module docs): starts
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

fn validate_options(o: &JointOptions) -> Result<(), JointError> {
    let bad = |name, reason: &str| Err(JointError::InvalidOption { name, reason: reason.into() });
    if o.min_markers < 3 {
        return bad("min_markers", "at least 3 markers are needed to register a frame");
    }
    if !(o.tolerance.is_finite() && o.tolerance > 0.0) {
        return bad("tolerance", "must be finite and positive");
    }
    if !(o.angle_scale_deg.is_finite() && o.angle_scale_deg > 0.0) {
        return bad("angle_scale_deg", "must be finite and positive");
    }
    let non_negative = |v: f64| v.is_finite() && v >= 0.0;
    if !non_negative(o.initial_damping) || !non_negative(o.rcond) {
        return bad("initial_damping/rcond", "must be finite and non-negative");
    }
    let mut seen = std::collections::HashSet::new();
    if o.terms.iter().any(|t| !seen.insert(*t)) {
        return bad("terms", "a term appears twice");
    }
    if o.terms.iter().any(|t| t.theta > 6 || t.phi > 6) {
        return bad("terms", "exponents above 6 are not supported");
    }
    if o.terms.iter().all(Term::is_constant) {
        return bad("terms", "no term other than the constant: nothing to estimate");
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// Problem layout

/// Fixed data of one fit: geometry, normals, which frames and markers take
/// part, and the parameter layout `b = (p of estimated markers, c_x, c_y, c_z)`.
struct Problem {
    nominal: Vec<Vec3>,
    normals: Vec<Vec3>,
    /// Centroid of the nominal geometry (rotation centre of the poses).
    center: Vec3,
    frames_used: Vec<usize>,
    /// Parameter slot of each marker's position, `None` when not estimated.
    slot: Vec<Option<usize>>,
    n_body: usize,
    /// Exponents of the estimated (non-constant) terms.
    free: Vec<Term>,
    /// Index in `free` of each option term (`None` for the constant).
    free_index: Vec<Option<usize>>,
    terms: Vec<Term>,
    scale: f64,
    /// Basis (columns) of the gauge-free step subspace of `b`.
    basis: DMatrix<f64>,
    fix_body: bool,
    gauge: Gauge,
    rcond: f64,
    initial_damping: f64,
}

impl Problem {
    fn new(nominal: &[Vec3], normals: &[Vec3], frames: &MarkerFrames, o: &JointOptions) -> Result<Self, JointError> {
        let m = nominal.len();
        if normals.len() != m || frames.n_markers != m {
            return Err(JointError::LengthMismatch { nominal: m, normals: normals.len(), frames: frames.n_markers });
        }
        let normals = unit_normals(normals)?;
        if nominal.iter().any(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(JointError::NonFinite("nominal geometry".into()));
        }
        let frames_used = usable_frames(nominal, frames, o.min_markers)?;
        let slot = marker_slots(frames, &frames_used, o.fix_body);
        let n_body = 3 * slot.iter().flatten().count();
        let free: Vec<Term> = o.terms.iter().copied().filter(|t| !t.is_constant()).collect();
        let free_index = o.terms.iter().map(|t| free.iter().position(|f| f == t)).collect();
        let basis = step_basis(nominal, &slot, n_body, 3 * free.len(), o.gauge)?;
        Ok(Self {
            nominal: nominal.to_vec(),
            normals,
            center: centroid(nominal),
            frames_used,
            slot,
            n_body,
            free,
            free_index,
            terms: o.terms.clone(),
            scale: o.angle_scale_deg,
            basis,
            fix_body: o.fix_body,
            gauge: o.gauge,
            rcond: o.rcond,
            initial_damping: o.initial_damping,
        })
    }

    /// Number of parameters in `b`.
    fn n_params(&self) -> usize {
        self.n_body + 3 * self.free.len()
    }

    /// Offset of axis `k`'s coefficients in `b`.
    fn coef_offset(&self, k: usize) -> usize {
        self.n_body + k * self.free.len()
    }

    /// Poses by registering each used frame onto the nominal; `f = 0`.
    fn initial_state(&self, frames: &MarkerFrames) -> Result<State, JointError> {
        let mut rot = Vec::with_capacity(self.frames_used.len());
        let mut origin = Vec::with_capacity(self.frames_used.len());
        for &j in &self.frames_used {
            let t = register_frame(&self.nominal, frames, j)
                .ok_or_else(|| JointError::Singular(format!("frame {j} does not register")))?;
            rot.push(t.rotation);
            origin.push(t.apply(&self.center));
        }
        Ok(State { body: self.nominal.clone(), rot, origin, coef: vec![0.0; 3 * self.free.len()] })
    }

    /// Assembles the public result.
    fn result(
        &self,
        frames: &MarkerFrames,
        state: State,
        converged: bool,
        iterations: usize,
        dropped: usize,
        information: Information,
    ) -> JointFit {
        let (rms, cov, samples) = residual_stats(self, frames, &state);
        let poses = state
            .rot
            .iter()
            .zip(&state.origin)
            .map(|(r, o)| Rigid { rotation: *r, translation: o - r * self.center })
            .collect();
        let fixed_markers = (0..self.nominal.len()).filter(|&i| self.slot[i].is_none()).collect();
        let systematic = self.systematic(&state.coef, angle_domain(self, frames, &state));
        let unobservable_terms = self.terms.iter().copied().filter(Term::is_constant).collect();
        let nominal_to_body = self.nominal_to_body(&state.body);
        JointFit {
            frame_rotation_deg: rotation_angle_deg(&nominal_to_body.rotation),
            nominal_to_body,
            body: state.body,
            poses,
            frames_used: self.frames_used.clone(),
            fixed_markers: if self.fix_body { Vec::new() } else { fixed_markers },
            systematic,
            unobservable_terms,
            iterations,
            converged,
            residual_rms: rms,
            residual_covariance: cov,
            samples,
            dropped_directions: dropped,
            information,
        }
    }

    /// Registration of the estimated markers' nominal positions onto the fit.
    fn nominal_to_body(&self, body: &[Vec3]) -> Rigid {
        let pairs: Vec<(Vec3, Vec3)> =
            (0..body.len()).filter(|&i| self.slot[i].is_some()).map(|i| (self.nominal[i], body[i])).collect();
        register_pairs(pairs.iter().map(|(a, b)| (a, b))).unwrap_or_else(|_| Rigid::identity())
    }

    /// Per-degree coefficients in the option's term order (constant = 0) from
    /// scaled coefficients in `b` layout.
    fn axis_coefficients(&self, coef: &[f64], per_degree: bool) -> AxisCoefficients {
        let nf = self.free.len();
        let axis = |k: usize| -> Vec<f64> {
            self.free_index
                .iter()
                .zip(&self.terms)
                .map(|(fi, t)| match fi {
                    Some(f) if per_degree => coef[k * nf + f] / self.scale.powi((t.theta + t.phi) as i32),
                    Some(f) => coef[k * nf + f],
                    None => 0.0,
                })
                .collect()
        };
        AxisCoefficients { x: axis(0), y: axis(1), z: axis(2) }
    }

    fn systematic(&self, coef: &[f64], domain: Domain) -> Systematic {
        Systematic::new(self.terms.clone(), self.axis_coefficients(coef, true), domain)
    }
}

fn rotation_angle_deg(r: &Mat3) -> f64 {
    ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

fn unit_normals(normals: &[Vec3]) -> Result<Vec<Vec3>, JointError> {
    normals
        .iter()
        .enumerate()
        .map(|(i, n)| {
            let len = n.norm();
            if len.is_finite() && len > 0.0 {
                Ok(n / len)
            } else {
                Err(JointError::NonFinite(format!("normal of marker {i}")))
            }
        })
        .collect()
}

fn register_frame(body: &[Vec3], frames: &MarkerFrames, j: usize) -> Option<Rigid> {
    let (x, seen) = frames.frame(j);
    let pairs = body.iter().zip(x).zip(seen).filter(|(_, s)| **s).map(|(pair, _)| pair);
    register_pairs(pairs).ok()
}

/// Frames with at least `min_markers` seen markers that register onto the
/// nominal; a non-finite seen coordinate is an error.
fn usable_frames(nominal: &[Vec3], frames: &MarkerFrames, min_markers: usize) -> Result<Vec<usize>, JointError> {
    if frames.positions.len() != frames.len() * frames.n_markers || frames.seen.len() != frames.positions.len() {
        return Err(JointError::MalformedFrames);
    }
    let mut used = Vec::new();
    for j in 0..frames.len() {
        let (x, seen) = frames.frame(j);
        let finite = x.iter().zip(seen).all(|(p, s)| !s || p.iter().all(|v| v.is_finite()));
        if !finite {
            return Err(JointError::NonFinite(format!("seen marker position in frame {j}")));
        }
        if frames.seen_count(j) >= min_markers && register_frame(nominal, frames, j).is_some() {
            used.push(j);
        }
    }
    // Enough frames for the coefficients to be determined at all.
    if used.len() < 10 {
        return Err(JointError::TooFewFrames { used: used.len(), min_markers });
    }
    Ok(used)
}

/// Parameter slot per marker: estimated markers are those seen in a used frame.
fn marker_slots(frames: &MarkerFrames, used: &[usize], fix_body: bool) -> Vec<Option<usize>> {
    let m = frames.n_markers;
    let mut seen_any = vec![false; m];
    for &j in used {
        for (i, s) in frames.frame(j).1.iter().enumerate() {
            seen_any[i] |= *s;
        }
    }
    let mut next = 0;
    seen_any
        .into_iter()
        .map(|s| {
            (s && !fix_body).then(|| {
                next += 3;
                next - 3
            })
        })
        .collect()
}

/// Orthonormal basis of the step subspace of `b`: the body part orthogonal
/// to the 6 gauge gradients (centroid and linearised rotation about the
/// nominal, module docs), the coefficients free.
fn step_basis(
    nominal: &[Vec3],
    slot: &[Option<usize>],
    n_body: usize,
    n_coef: usize,
    gauge: Gauge,
) -> Result<DMatrix<f64>, JointError> {
    let n_gauge = gauge_size(gauge);
    let n_free_body = if n_body == 0 { 0 } else { n_body - n_gauge };
    let mut basis = DMatrix::zeros(n_body + n_coef, n_free_body + n_coef);
    if n_body > 0 {
        let body = body_gauge_complement(nominal, slot, n_body, n_gauge)?;
        basis.view_mut((0, 0), (n_body, n_free_body)).copy_from(&body);
    }
    for k in 0..n_coef {
        basis[(n_body + k, n_free_body + k)] = 1.0;
    }
    Ok(basis)
}

fn gauge_size(gauge: Gauge) -> usize {
    match gauge {
        Gauge::Nominal => 6,
        Gauge::Centroid => 3,
    }
}

fn body_gauge_complement(
    nominal: &[Vec3],
    slot: &[Option<usize>],
    n_body: usize,
    n_gauge: usize,
) -> Result<DMatrix<f64>, JointError> {
    if n_body < 9 {
        return Err(JointError::Singular(format!("only {} markers are seen: the body is undetermined", n_body / 3)));
    }
    let est: Vec<(usize, usize)> = slot.iter().enumerate().filter_map(|(i, s)| s.map(|s| (i, s))).collect();
    let c = centroid(&est.iter().map(|&(i, _)| nominal[i]).collect::<Vec<_>>());
    // Gauge gradients G (n_body × 6): translation e_a; rotation rows of −[q_i]×ᵀ.
    let mut g = DMatrix::zeros(n_body, n_gauge);
    for &(i, s) in &est {
        let q = skew(&(nominal[i] - c));
        for a in 0..3 {
            g[(s + a, a)] = 1.0;
            for b in 3..n_gauge {
                g[(s + a, b)] = q[(b - 3, a)];
            }
        }
    }
    // Projector onto the complement; its unit eigenvectors span it.
    let gtg = (g.transpose() * &g)
        .try_inverse()
        .ok_or_else(|| JointError::Singular("nominal geometry is collinear: gauge undefined".into()))?;
    let proj = DMatrix::identity(n_body, n_body) - &g * gtg * g.transpose();
    let eig = SymmetricEigen::new(proj);
    let cols: Vec<usize> = (0..n_body).filter(|&k| eig.eigenvalues[k] > 0.5).collect();
    if cols.len() != n_body - n_gauge {
        return Err(JointError::Singular("gauge constraints are rank deficient".into()));
    }
    Ok(eig.eigenvectors.select_columns(&cols))
}

// ---------------------------------------------------------------------------
// State and residuals

/// Current estimate: body, per-used-frame rotation and centroid image, and
/// scaled coefficients (`b` layout: axis-major over the free terms).
#[derive(Debug, Clone)]
struct State {
    body: Vec<Vec3>,
    rot: Vec<Mat3>,
    origin: Vec<Vec3>,
    coef: Vec<f64>,
}

/// Polynomial values and angle derivatives for one marker sample.
struct TermValues {
    tau: Vec<f64>,
    d_theta: Vec<f64>,
    d_phi: Vec<f64>,
}

impl TermValues {
    fn new(n: usize) -> Self {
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
struct Sample {
    e: Vec3,
    a: SMatrix<f64, 3, 6>,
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

fn linearise_sample(p: &Problem, s: &State, u: usize, i: usize, x: &Vec3, tv: &mut TermValues) -> Option<Sample> {
    let (y, r, m, (_, f_theta, f_phi)) = predict(p, s, u, i, tv);
    let (g_theta, g_phi) = angle_gradients(&m)?;
    // ∂θ/∂ω = (m × ∇θ)ᵀ for the left perturbation R ← (I + [ω]×) R.
    let d_rot = -skew(&r) + f_theta * m.cross(&g_theta).transpose() + f_phi * m.cross(&g_phi).transpose();
    let mut a = SMatrix::<f64, 3, 6>::zeros();
    a.fixed_view_mut::<3, 3>(0, 0).copy_from(&d_rot);
    a.fixed_view_mut::<3, 3>(0, 3).copy_from(&Mat3::identity());
    Some(Sample { e: x - y, a })
}

// ---------------------------------------------------------------------------
// Normal equations with the poses eliminated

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
struct Linearisation {
    cost: f64,
    s: DMatrix<f64>,
    g: DVector<f64>,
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

fn linearise(p: &Problem, frames: &MarkerFrames, s: &State, w: &Mat3) -> Result<Linearisation, JointError> {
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

// ---------------------------------------------------------------------------
// Reduced solve and the Marquardt loop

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

fn apply_step(p: &Problem, s: &State, lin: &Linearisation, db: &DVector<f64>) -> State {
    let mut next = s.clone();
    next.body = body_step(p, &s.body, db);
    for (c, v) in next.coef.iter_mut().enumerate() {
        *v += db[p.n_body + c];
    }
    let mut u = 0;
    for chunk in &lin.chunks {
        let y = &chunk.v - &chunk.k * db;
        for (local, l) in chunk.l.iter().enumerate() {
            let d = back_substitute(l, &Vector6::from_iterator(y.rows(6 * local, 6).iter().copied()));
            let omega = Vec3::new(d[0], d[1], d[2]);
            next.rot[u] = Rotation3::new(omega).into_inner() * s.rot[u];
            next.origin[u] += Vec3::new(d[3], d[4], d[5]);
            u += 1;
        }
    }
    next
}

/// The body after step `δp`. With [`Gauge::Centroid`] the step's rigid
/// rotation about the centroid, `ω_b = M⁻¹ Σ q_i × δp_i` (`q_i = p_i − c`,
/// `M = Σ |q_i|² I − q_i q_iᵀ`, docs/method.md §6), is applied as an exact
/// rotation and only the rest additively: an additive rotation would stretch
/// the body by `O(|ω|²)`, which is the size of the cost differences along the
/// nearly flat rotation direction and made steps there fail.
fn body_step(p: &Problem, body: &[Vec3], db: &DVector<f64>) -> Vec<Vec3> {
    let est: Vec<(usize, usize)> = p.slot.iter().enumerate().filter_map(|(i, s)| s.map(|o| (i, o))).collect();
    let delta = |o: usize| Vec3::new(db[o], db[o + 1], db[o + 2]);
    let mut next = body.to_vec();
    if est.is_empty() {
        return next;
    }
    let c = est.iter().map(|&(i, _)| body[i]).sum::<Vec3>() / est.len() as f64;
    let mut m = Mat3::zeros();
    let mut h = Vec3::zeros();
    for &(i, o) in &est {
        let q = body[i] - c;
        m += Mat3::identity() * q.norm_squared() - q * q.transpose();
        h += q.cross(&delta(o));
    }
    let omega = match (p.gauge, m.try_inverse()) {
        (Gauge::Centroid, Some(mi)) => mi * h,
        _ => Vec3::zeros(),
    };
    let rot = Rotation3::new(omega).into_inner();
    for &(i, o) in &est {
        let q = body[i] - c;
        next[i] = c + rot * q + (delta(o) - omega.cross(&q));
    }
    next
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
fn residual_stats(p: &Problem, frames: &MarkerFrames, s: &State) -> (Vec3, Mat3, usize) {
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

fn residual_covariance(p: &Problem, frames: &MarkerFrames, s: &State) -> Mat3 {
    residual_stats(p, frames, s).1
}

/// Range of θ and φ over the used samples (the fitted domain).
fn angle_domain(p: &Problem, frames: &MarkerFrames, s: &State) -> Domain {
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

// ---------------------------------------------------------------------------
// Observability diagnostics

/// [`Information`] from the last linearisation (module docs).
fn information(p: &Problem, lin: &Linearisation, weighted: bool) -> Information {
    let nc = 3 * p.free.len();
    let nb_free = p.basis.ncols() - nc;
    let z = &p.basis;
    let sz = z.transpose() * &lin.s * z;
    let scc = sz.view((nb_free, nb_free), (nc, nc)).into_owned();
    let marginal = if nb_free == 0 {
        Some(scc.clone())
    } else {
        let sbb = sz.view((0, 0), (nb_free, nb_free)).into_owned();
        let sbc = sz.view((0, nb_free), (nb_free, nc)).into_owned();
        sbb.cholesky().map(|ch| &scc - sbc.transpose() * ch.solve(&sbc))
    };
    let coefficient_std = weighted
        .then(|| marginal.as_ref().and_then(|m| m.clone().try_inverse()))
        .flatten()
        .filter(|cov| cov.diagonal().iter().all(|v| v.is_finite() && *v >= 0.0))
        .map(|cov| p.axis_coefficients(cov.diagonal().map(f64::sqrt).as_slice(), true));
    let (retained, weakest_direction) = match (&marginal, scc.clone().cholesky()) {
        (Some(m), Some(l)) if nb_free > 0 => retained_fractions(p, m, &l),
        _ => (Vec::new(), None),
    };
    Information { retained, weakest_direction, coefficient_std }
}

/// Eigenvalues of `L⁻¹ M L⁻ᵀ` (ascending) and the weakest direction `L⁻ᵀ v`.
fn retained_fractions(
    p: &Problem,
    m: &DMatrix<f64>,
    l: &nalgebra::Cholesky<f64, nalgebra::Dyn>,
) -> (Vec<f64>, Option<AxisCoefficients>) {
    let lm = l.l();
    let Some(linv) = lm.clone().try_inverse() else { return (Vec::new(), None) };
    let k = &linv * m * linv.transpose();
    let k = (&k + k.transpose()) * 0.5;
    let eig = SymmetricEigen::new(k);
    let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let retained = order.iter().map(|&i| eig.eigenvalues[i]).collect();
    let weakest = order.first().map(|&i| {
        let c = linv.transpose() * eig.eigenvectors.column(i);
        let max = c.iter().fold(0.0f64, |a, v| a.max(v.abs())).max(f64::MIN_POSITIVE);
        p.axis_coefficients((c / max).as_slice(), false)
    });
    (retained, weakest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{rot_x, rot_y, rot_z};
    use crate::model::table4_mean_abs;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    /// A small body with varied normals (cross-like, 10 markers).
    fn small_body() -> (Vec<Vec3>, Vec<Vec3>) {
        let mut p = Vec::new();
        let mut n = Vec::new();
        for i in 0..10 {
            let a = i as f64 * 0.7;
            p.push(Vec3::new(60.0 * a.cos(), 50.0 * a.sin() + 3.0 * i as f64, 20.0 * (i % 3) as f64));
            n.push(rot_x(25.0 * (1.3 * a).sin()) * rot_y(30.0 * (0.9 * a).cos()) * Vec3::z());
        }
        (p, n)
    }

    fn truth_systematic() -> Systematic {
        crate::model::ErrorModel::paper_table3().systematic.unwrap()
    }

    /// Frames of a sweep like docs/method.md §5 (all markers seen), with `f`
    /// and independent noise of σ per axis.
    fn frames(body: &[Vec3], normals: &[Vec3], f: &Systematic, sigma: Vec3, n: usize, seed: u64) -> MarkerFrames {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = MarkerFrames::new(body.len());
        for j in 0..n {
            let t = j as f64 / 30.0;
            let alpha =
                18.0 + 23.0 * ((std::f64::consts::TAU * t / 23.0).sin() + (std::f64::consts::TAU * t / 9.7).sin());
            let beta =
                -4.0 + 22.0 * ((std::f64::consts::TAU * t / 17.0).sin() + (std::f64::consts::TAU * t / 7.3).sin());
            let gamma = 10.0 * (std::f64::consts::TAU * t / 31.0).sin();
            let r = rot_x(alpha) * rot_y(beta) * rot_z(gamma);
            let tr = Vec3::new(-235.0, -140.0, -2206.0) - r * Vec3::new(0.0, -130.0, 0.0);
            let pos = body.iter().zip(normals).map(|(p, nn)| {
                let (th, ph) = theta_phi_deg(&(r * nn));
                let noise = Vec3::new(
                    rng.sample::<f64, _>(StandardNormal),
                    rng.sample::<f64, _>(StandardNormal),
                    rng.sample::<f64, _>(StandardNormal),
                );
                Some(r * p + tr + f.eval(th, ph) + noise.component_mul(&sigma))
            });
            out.push(t, pos.collect::<Vec<_>>());
        }
        out
    }

    fn perturbed(body: &[Vec3], mm: f64, seed: u64) -> Vec<Vec3> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        body.iter()
            .map(|p| {
                p + Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
                    * mm
                    / 3f64.sqrt()
            })
            .collect()
    }

    fn shape_error_percent(est: &Systematic, truth: &Systematic) -> Vec3 {
        let d = table4_mean_abs(|t, p| est.eval_shape(t, p) - truth.eval_shape(t, p), 45.0);
        let m = table4_mean_abs(|t, p| truth.eval_shape(t, p), 45.0);
        d.component_div(&m) * 100.0
    }

    #[test]
    fn noise_free_recovers_body_and_function() {
        let (body, normals) = small_body();
        let truth = truth_systematic();
        let fr = frames(&body, &normals, &truth, Vec3::zeros(), 1500, 1);
        let nominal = perturbed(&body, 2.0, 7);
        // Nominal gauge: centroid and orientation held to the nominal, whose
        // frame is slightly rotated from the one the normals are given in.
        let opts = JointOptions {
            weighting: Weighting::Unweighted,
            tolerance: 1e-10,
            gauge: Gauge::Nominal,
            ..Default::default()
        };
        let fit = fit_joint(&nominal, &normals, &fr, &opts).unwrap();
        assert!(fit.converged, "{} iterations", fit.iterations);
        assert!((centroid(&fit.body) - centroid(&nominal)).norm() < 1e-9);
        let c = centroid(&nominal);
        let rot: Vec3 = fit.body.iter().zip(&nominal).map(|(p, q)| p.cross(&(q - c))).sum();
        assert!(rot.norm() < 1e-6, "{rot:?}");
        // Up to the gauge, the body is the truth: register it onto the truth.
        let t = crate::registration::register(&fit.body, &body).unwrap();
        let worst = fit.body.iter().zip(&body).map(|(p, q)| (t.apply(p) - q).norm()).fold(0.0, f64::max);
        assert!(worst < 0.05, "body off by {worst} mm");
        let pct = shape_error_percent(&fit.systematic, &truth);
        eprintln!("noise-free, nominal gauge: shape error % {pct:?}, iterations {}", fit.iterations);
        // Centroid gauge: the orientation is estimated too, and everything is exact.
        let opts = JointOptions { gauge: Gauge::Centroid, ..opts };
        let fit = fit_joint(&nominal, &normals, &fr, &opts).unwrap();
        let pct = shape_error_percent(&fit.systematic, &truth);
        eprintln!("noise-free, centroid gauge: shape error % {pct:?}, rms {:?}", fit.residual_rms);
        assert!(fit.converged);
        assert!(fit.residual_rms.max() < 1e-8, "{:?}", fit.residual_rms);
        assert!(pct.max() < 0.01, "{pct:?}");
        assert!((centroid(&fit.body) - centroid(&nominal)).norm() < 1e-9);
        let t = crate::registration::register(&fit.body, &body).unwrap();
        let worst = fit.body.iter().zip(&body).map(|(p, q)| (t.apply(p) - q).norm()).fold(0.0, f64::max);
        assert!(worst < 1e-6, "body off by {worst} mm");
        assert_eq!(fit.unobservable_terms, vec![Term { theta: 0, phi: 0 }]);
        assert!(fit.systematic.coefficients.x[3] == 0.0);
    }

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

    #[test]
    fn fixed_body_estimates_function_only() {
        let (body, normals) = small_body();
        let truth = truth_systematic();
        let fr = frames(&body, &normals, &truth, Vec3::zeros(), 400, 3);
        let opts = JointOptions { fix_body: true, weighting: Weighting::Unweighted, ..Default::default() };
        let fit = fit_joint(&body, &normals, &fr, &opts).unwrap();
        assert_eq!(fit.body, body);
        let pct = shape_error_percent(&fit.systematic, &truth);
        assert!(pct.max() < 1.0, "{pct:?}");
        assert!(fit.information.retained.is_empty());
    }

    #[test]
    fn errors_are_typed() {
        let (body, normals) = small_body();
        let fr = frames(&body, &normals, &truth_systematic(), Vec3::zeros(), 50, 4);
        let o = JointOptions::default();
        assert!(matches!(fit_joint(&body[..9], &normals, &fr, &o), Err(JointError::LengthMismatch { .. })));
        let mut bad = normals.clone();
        bad[0] = Vec3::zeros();
        assert!(matches!(fit_joint(&body, &bad, &fr, &o), Err(JointError::NonFinite(_))));
        let only_constant = JointOptions { terms: vec![Term { theta: 0, phi: 0 }], ..Default::default() };
        assert!(matches!(fit_joint(&body, &normals, &fr, &only_constant), Err(JointError::InvalidOption { .. })));
        let mut few = MarkerFrames::new(body.len());
        few.push(0.0, body.iter().map(|p| Some(*p)).collect::<Vec<_>>());
        assert!(matches!(fit_joint(&body, &normals, &few, &o), Err(JointError::TooFewFrames { .. })));
        let mut nan = fr.clone();
        nan.positions[3].x = f64::NAN;
        assert!(matches!(fit_joint(&body, &normals, &nan, &o), Err(JointError::NonFinite(_))));
    }
}
