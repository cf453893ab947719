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
//!
//! # Files
//!
//! One concern each: `problem.rs` holds the problem (inputs checked, the
//! frames and markers that take part, the layout of the unknowns, the current
//! estimate and the result); `linearise.rs` one marker sample's prediction,
//! residual and pose Jacobian; `schur.rs` the normal equations with the poses
//! eliminated and the poses' back-substitution; `gauge.rs` the gauge-free step
//! subspace and the body update; `solve.rs` the Marquardt passes and
//! [`fit_joint`]; `information.rs` the observability diagnostics.

#[cfg(test)]
mod fixtures;
mod gauge;
mod information;
mod linearise;
mod problem;
mod schur;
mod solve;

pub use solve::fit_joint;

use crate::geometry::{Mat3, Rigid, Vec3};
use crate::model::{AxisCoefficients, Systematic, Term, paper_terms};

/// Frames per rayon work item; partial sums are reduced in chunk order.
pub const CHUNK_FRAMES: usize = 64;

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
