//! Validation of the estimation pipeline on simulated sessions (paper §7.1,
//! Fig. 9 and Table 4; docs/method.md §7 claims R1 and R2, and the joint
//! method, docs/joint-estimation.md).
//!
//! A truth model (docs/method.md §5: `x_measured = R·p + T + f(θ, φ) + N(0, Σ)`)
//! drives two synthesized pivot sweeps (docs/method.md §5, 70° visibility cone):
//!
//! * the **random part** from the standard pointer (every marker shares one
//!   normal, so registration removes `f` and the FRE sees only the random
//!   part, docs/method.md §3.7) by [`crate::random_fle::estimate_random_fle`]:
//!   σ true against σ estimated (paper Fig. 9);
//! * the **systematic part** from the composite body: leave-one-out on the
//!   frames with every marker seen (docs/method.md §3.5) and the linear fit
//!   (§3.6), with (a) the stored — here the true — geometry as reference,
//!   (b) a reference body refined from the same session (§3.2, what the
//!   paper did), and (c) on request the joint fit (docs/joint-estimation.md) of body, poses and
//!   function ([`crate::joint::fit_joint`]). Each is compared with the truth
//!   by the statistic of the paper's Table 4 ([`table4_mean_abs`], θ, φ ∈
//!   ±60°): mean |f| true and estimated, mean |difference| and the percentage.
//!   Because the constant term is unobservable (docs/method.md §4), the same
//!   figures are also given for the shape (constant dropped).

use super::SimError;
use super::parallel::{Cancelled, Progress};
use crate::angles::theta_phi_deg;
use crate::correction::CorrectionError;
use crate::frames::{MarkerFrames, PoseFrames};
use crate::geometry::Vec3;
use crate::joint::{JointError, JointOptions, fit_joint};
use crate::loo::{LooError, leave_one_out};
use crate::model::{Domain, ErrorModel, Systematic, table4_mean_abs};
use crate::random_fle::{RandomFleError, estimate_random_fle};
use crate::reference_body::{ReferenceBodyError, ReferenceBodyOptions, refine_reference_body};
use crate::registration::register_pairs;
use crate::synth::{
    COMPOSITE_SWEEP_FRAMES, DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, DEFAULT_VISIBILITY_CONE_DEG, POINTER_SWEEP_FRAMES,
    SynthError, pivot_sweep, synthesize_markers,
};
use crate::systematic_fit::{FitError, SystematicFit, fit_paper};
use crate::tool::Tool;
use serde::Serialize;

/// Half range (degrees) of the Table 4 statistic: θ, φ ∈ ±60° (paper §7.1.2).
pub const TABLE4_HALF_RANGE_DEG: f64 = 60.0;

/// Why an estimation step inside a simulation failed (docs/method.md §3), with
/// the typed error of the step. Never a NaN result.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimationError {
    /// Synthesizing a session failed (docs/method.md §5).
    #[error("synthesis: {0}")]
    Synth(#[from] SynthError),
    /// The random-FLE estimate failed (docs/method.md §3.7).
    #[error("random FLE estimate: {0}")]
    RandomFle(#[from] RandomFleError),
    /// Leave-one-out sampling failed (docs/method.md §3.5).
    #[error("leave-one-out: {0}")]
    Loo(#[from] LooError),
    /// The systematic fit failed (docs/method.md §3.6).
    #[error("systematic fit: {0}")]
    Fit(#[from] FitError),
    /// Refining the reference body failed (docs/method.md §3.2).
    #[error("reference body: {0}")]
    ReferenceBody(#[from] ReferenceBodyError),
    /// The joint fit failed (docs/joint-estimation.md).
    #[error("joint fit: {0}")]
    Joint(#[from] JointError),
    /// Correcting a frame failed (docs/method.md §3.8).
    #[error("correction: {0}")]
    Correction(#[from] CorrectionError),
}

/// Per-axis values along tracker X, Y, Z (docs/api.md `{x, y, z}`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Xyz {
    /// Tracker X.
    pub x: f64,
    /// Tracker Y.
    pub y: f64,
    /// Tracker Z.
    pub z: f64,
}

impl From<Vec3> for Xyz {
    fn from(v: Vec3) -> Self {
        Self { x: v.x, y: v.y, z: v.z }
    }
}

impl Xyz {
    /// As a vector.
    pub fn vec(&self) -> Vec3 {
        Vec3::new(self.x, self.y, self.z)
    }
}

/// Which estimator gives the main systematic figure (docs/api.md
/// `validate_estimation` `method`; `fit_error_model` `method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Leave-one-out + linear least squares (paper §5.3–5.4, docs/method.md §3.5–3.6).
    Paper,
    /// Joint estimation of body, poses and function (docs/joint-estimation.md).
    Joint,
}

/// Reference geometry of the paper's method (docs/api.md `fit_error_model` `reference`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Reference {
    /// The tool's geometry as stored (in simulation: the true geometry).
    Stored,
    /// A body refined from the same session (docs/method.md §3.2; what the paper did).
    Refined,
    /// Body estimated together with the function (the joint method; started from the stored geometry).
    Estimated,
}

/// Sizes and settings of [`validate_estimation`] (defaults: docs/method.md §5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidationOptions {
    /// Frames of the pointer sweep ([`POINTER_SWEEP_FRAMES`]).
    pub pointer_frames: usize,
    /// Frames of the composite sweep ([`COMPOSITE_SWEEP_FRAMES`]).
    pub composite_frames: usize,
    /// Frame rate, Hz ([`DEFAULT_FRAME_RATE_HZ`]).
    pub frame_rate_hz: f64,
    /// Divot `q`, tracker coordinates, mm ([`DEFAULT_DIVOT`]).
    pub divot: Vec3,
    /// Visibility cone half-angle, degrees ([`DEFAULT_VISIBILITY_CONE_DEG`]).
    pub visibility_cone_deg: f64,
    /// Half range of the Table 4 statistic, degrees ([`TABLE4_HALF_RANGE_DEG`]).
    pub half_range_deg: f64,
    /// Estimator of the main `systematic` figure.
    pub method: Method,
    /// Reference of the main figure when `method` is [`Method::Paper`]
    /// (default [`Reference::Refined`], the paper's Table 4).
    pub reference: Reference,
}

impl Default for ValidationOptions {
    fn default() -> Self {
        Self {
            pointer_frames: POINTER_SWEEP_FRAMES,
            composite_frames: COMPOSITE_SWEEP_FRAMES,
            frame_rate_hz: DEFAULT_FRAME_RATE_HZ,
            divot: Vec3::from(DEFAULT_DIVOT),
            visibility_cone_deg: DEFAULT_VISIBILITY_CONE_DEG,
            half_range_deg: TABLE4_HALF_RANGE_DEG,
            method: Method::Paper,
            reference: Reference::Refined,
        }
    }
}

/// The random part: σ of the truth against σ estimated from the pointer's
/// FRE (paper Fig. 9, docs/method.md §7 R1).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RandomValidation {
    /// `sqrt(diag Σ)` of the truth, mm.
    pub sigma_true: Xyz,
    /// `sqrt(diag Σ̂)` of the estimate (average of the per-marker estimates), mm.
    pub sigma_estimated: Xyz,
    /// `100·(σ̂ − σ)/σ` per axis.
    pub percent: Xyz,
    /// Pointer frames with every marker seen that took part.
    pub frames_used: usize,
}

/// The Table 4 statistics of one function against the truth over
/// θ, φ ∈ ±`half_range` (paper Table 4, [`table4_mean_abs`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Table4 {
    /// `<|f_true|>`, mm.
    pub mean_abs_true: Xyz,
    /// `<|f_est|>`, mm.
    pub mean_abs_estimated: Xyz,
    /// `<|f_est − f_true|>`, mm.
    pub mean_abs_difference: Xyz,
    /// `100·(<|f_est|> − <|f_true|>)/<|f_true|>`: the signed under- or
    /// overestimate of the error's size (what docs/method.md §7 R2 tests).
    pub percent: Xyz,
    /// `100·<|f_est − f_true|>/<|f_true|>`: the size of the difference. The
    /// paper's Table 4 "percentage error" equals this number with a minus
    /// sign (0.0076/0.0407 = 18.7 %).
    pub difference_percent: Xyz,
}

impl Table4 {
    /// The statistics of `estimate` against `truth`; with `shape` the constant
    /// term of both is dropped (docs/method.md §4). `None` when the truth's
    /// mean |f| is zero on an axis (no percentage can be formed).
    pub fn of(truth: &Systematic, estimate: &Systematic, shape: bool, half_range_deg: f64) -> Option<Self> {
        let f = |s: &Systematic, t: f64, p: f64| if shape { s.eval_shape(t, p) } else { s.eval_polynomial(t, p) };
        let t = table4_mean_abs(|a, b| f(truth, a, b), half_range_deg);
        let e = table4_mean_abs(|a, b| f(estimate, a, b), half_range_deg);
        let d = table4_mean_abs(|a, b| f(estimate, a, b) - f(truth, a, b), half_range_deg);
        if !(t.iter().all(|v| *v > 0.0 && v.is_finite()) && e.iter().chain(d.iter()).all(|v| v.is_finite())) {
            return None;
        }
        Some(Self {
            mean_abs_true: t.into(),
            mean_abs_estimated: e.into(),
            mean_abs_difference: d.into(),
            percent: ((e - t).component_div(&t) * 100.0).into(),
            difference_percent: (d.component_div(&t) * 100.0).into(),
        })
    }
}

/// One estimate of the systematic function and its Table 4 figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SystematicValidation {
    /// Reference geometry used.
    pub reference: Reference,
    /// Estimator used.
    pub method: Method,
    /// `<|f_true|>` over θ, φ ∈ ±60°, mm (f with its constant, as Table 4 prints it).
    pub mean_abs_true: Xyz,
    /// `<|f_est|>`, mm.
    pub mean_abs_estimated: Xyz,
    /// `<|f_est − f_true|>`, mm.
    pub mean_abs_difference: Xyz,
    /// `100·(<|f_est|> − <|f_true|>)/<|f_true|>`.
    pub percent: Xyz,
    /// `100·<|f_est − f_true|>/<|f_true|>` (Table 4's percentage, unsigned).
    pub difference_percent: Xyz,
    /// The same statistics of the shape (constant term dropped, docs/method.md §4).
    pub shape: Table4,
    /// Marker samples fitted.
    pub samples: usize,
    /// Frames that took part.
    pub frames_used: usize,
    /// The estimated function (named terms; for the joint method the constant is 0).
    pub estimated: Systematic,
}

impl SystematicValidation {
    fn new(
        reference: Reference,
        method: Method,
        truth: &Systematic,
        estimated: Systematic,
        samples: usize,
        frames_used: usize,
        half_range_deg: f64,
    ) -> Result<Self, SimError> {
        let zero = || SimError::InvalidParameter {
            name: "truth",
            reason: format!("the systematic function's mean |f| is zero on an axis over ±{half_range_deg}°"),
        };
        let full = Table4::of(truth, &estimated, false, half_range_deg).ok_or_else(zero)?;
        let shape = Table4::of(truth, &estimated, true, half_range_deg).ok_or_else(zero)?;
        Ok(Self {
            reference,
            method,
            mean_abs_true: full.mean_abs_true,
            mean_abs_estimated: full.mean_abs_estimated,
            mean_abs_difference: full.mean_abs_difference,
            percent: full.percent,
            difference_percent: full.difference_percent,
            shape,
            samples,
            frames_used,
            estimated,
        })
    }
}

/// Result of [`validate_estimation`] (docs/api.md `validate_estimation`): `random`
/// and `systematic` as in docs/api.md, plus every variant computed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EstimationValidation {
    /// σ true and estimated (R1).
    pub random: RandomValidation,
    /// The main figure: the requested method (and, for `paper`, the requested reference).
    pub systematic: SystematicValidation,
    /// Every estimate made: paper/stored, paper/refined and, with `joint`, joint/estimated.
    pub variants: Vec<SystematicValidation>,
    /// Composite frames with every marker seen (the paper's method fits only these, §5.4).
    pub composite_frames_all_seen: usize,
    /// Averaging passes of the refined body (the paper needed 3–4).
    pub refined_body_iterations: usize,
    /// Half range of the statistics, degrees.
    pub half_range_deg: f64,
}

/// Deterministic seed derivation (docs/method.md §5, last paragraph: every
/// simulation is reproducible from its seed): SplitMix64 of `seed` and `k`, so that the
/// sessions of one run are independent but fixed by its seed.
pub fn derive_seed(seed: u64, k: u64) -> u64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(k.wrapping_add(1)));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A synthesized pivot session of `tool` (docs/method.md §5): the sweep of
/// `frames` frames (phases from `seed`) and the measured markers under
/// `model` with the visibility cone (noise from `seed`).
pub fn synthesize_sweep(
    tool: &Tool,
    model: &ErrorModel,
    frames: usize,
    options: &ValidationOptions,
    seed: u64,
) -> Result<(PoseFrames, MarkerFrames), SimError> {
    let tip = tool.tip.ok_or_else(|| SimError::Tool { tool: tool.name.clone(), reason: "has no tip".into() })?;
    let poses =
        pivot_sweep(&tip, &options.divot, frames, options.frame_rate_hz, seed).map_err(EstimationError::from)?;
    let markers = synthesize_markers(tool, &poses, model, Some(options.visibility_cone_deg), seed)
        .map_err(EstimationError::from)?;
    Ok((poses, markers))
}

/// Normals of a tool, or an error naming the tool.
pub(crate) fn normals_of(tool: &Tool) -> Result<Vec<Vec3>, SimError> {
    tool.markers
        .iter()
        .map(|m| {
            m.normal.ok_or_else(|| SimError::Tool {
                tool: tool.name.clone(),
                reason: format!("marker {:?} has no normal", m.id),
            })
        })
        .collect()
}

/// The paper's method (docs/method.md §3.5–3.6): leave-one-out samples on the
/// frames with every marker seen against `reference`, then the linear fit
/// on the samples whose θ, φ lie inside `domain` (all of them without one).
///
/// In simulation the domain is the truth's: outside it the synthesized
/// error is the clamped f (docs/method.md §4, "Domain"), which no cubic
/// follows, and the paper's own fit covered ±60° (docs/reproduction.md).
pub fn fit_paper_method(
    reference: &[Vec3],
    normals: &[Vec3],
    frames: &MarkerFrames,
    domain: Option<&Domain>,
) -> Result<SystematicFit, SimError> {
    let mut samples = leave_one_out(reference, normals, frames, true).map_err(EstimationError::from)?;
    if let Some(d) = domain {
        samples.retain(|s| d.contains(s.theta, s.phi));
    }
    Ok(fit_paper(&samples).map_err(EstimationError::from)?)
}

/// `frames` with every marker sample whose θ, φ (from `R·n`, `R` the frame's
/// registration onto `reference`) lie outside `domain` marked unseen: the
/// joint method's counterpart of [`fit_paper_method`]'s domain. Frames that
/// do not register are left as they are (the fit skips them).
pub fn within_domain(reference: &[Vec3], normals: &[Vec3], frames: &MarkerFrames, domain: &Domain) -> MarkerFrames {
    let mut out = frames.clone();
    let n = frames.n_markers;
    for j in 0..frames.len() {
        let (x, seen) = frames.frame(j);
        let pairs = reference.iter().zip(x).zip(seen).filter(|(_, s)| **s).map(|(pair, _)| pair);
        let Ok(pose) = register_pairs(pairs) else { continue };
        for (i, normal) in normals.iter().enumerate() {
            let (theta, phi) = theta_phi_deg(&pose.rotate(normal));
            if seen[i] && !domain.contains(theta, phi) {
                out.seen[j * n + i] = false;
            }
        }
    }
    out
}

fn check_progress(progress: Option<Progress<'_>>, fraction: f64) -> Result<(), SimError> {
    match progress {
        Some(p) if !p(fraction) => Err(Cancelled.into()),
        _ => Ok(()),
    }
}

/// R1/R2 validation of the estimation pipeline (paper §7.1, Fig. 9, Table 4;
/// docs/method.md §7), synthesizing both sessions from `truth` and `seed`
/// (pointer: [`derive_seed`]`(seed, 0)`, composite: `derive_seed(seed, 1)`).
///
/// `random_tool` must have markers sharing one normal (the standard pointer)
/// and a tip; `systematic_tool` varied normals (the composite) and a tip.
/// `truth` needs both a systematic and a random part. `progress` is called
/// between stages; `false` cancels.
pub fn validate_estimation(
    truth: &ErrorModel,
    random_tool: &Tool,
    systematic_tool: &Tool,
    options: &ValidationOptions,
    seed: u64,
    progress: Option<Progress<'_>>,
) -> Result<EstimationValidation, SimError> {
    check_truth(truth)?;
    let (_, pointer) = synthesize_sweep(random_tool, truth, options.pointer_frames, options, derive_seed(seed, 0))?;
    check_progress(progress, 0.1)?;
    let (_, composite) =
        synthesize_sweep(systematic_tool, truth, options.composite_frames, options, derive_seed(seed, 1))?;
    check_progress(progress, 0.2)?;
    validate_on_sessions(truth, random_tool, &pointer, systematic_tool, &composite, options, progress)
}

fn check_truth(truth: &ErrorModel) -> Result<(), SimError> {
    truth.validate().map_err(|source| SimError::Model { label: "truth".into(), source })?;
    if truth.systematic.is_none() || truth.random.is_none() {
        return Err(SimError::InvalidParameter {
            name: "truth",
            reason: "the truth model needs both a systematic and a random part".into(),
        });
    }
    Ok(())
}

/// [`validate_estimation`] on given sessions (`pointer` of `random_tool`,
/// `composite` of `systematic_tool`, synthesized from `truth`), so that a
/// caller can reuse them (the reproduction uses the composite session for
/// R3/R4 too).
pub fn validate_on_sessions(
    truth: &ErrorModel,
    random_tool: &Tool,
    pointer: &MarkerFrames,
    systematic_tool: &Tool,
    composite: &MarkerFrames,
    options: &ValidationOptions,
    progress: Option<Progress<'_>>,
) -> Result<EstimationValidation, SimError> {
    check_truth(truth)?;
    let (Some(true_f), Some(true_random)) = (&truth.systematic, &truth.random) else {
        unreachable!("checked by check_truth")
    };
    // R1: random part from the pointer's FRE.
    let estimate = estimate_random_fle(&random_tool.positions(), pointer).map_err(EstimationError::from)?;
    let sigma_true = true_random.sigma();
    let random = RandomValidation {
        sigma_true: sigma_true.into(),
        sigma_estimated: estimate.sigma.into(),
        percent: ((estimate.sigma - sigma_true).component_div(&sigma_true.map(|v| v.max(f64::MIN_POSITIVE))) * 100.0)
            .into(),
        frames_used: estimate.frames_used,
    };
    check_progress(progress, 0.3)?;

    // R2: the paper's method with the stored geometry and with a refined body.
    let normals = normals_of(systematic_tool)?;
    let h = options.half_range_deg;
    let stored_body = systematic_tool.positions();
    let stored_fit = fit_paper_method(&stored_body, &normals, composite, Some(&true_f.domain))?;
    let all_seen = (0..composite.len()).filter(|&j| composite.seen_count(j) == composite.n_markers).count();
    let stored = SystematicValidation::new(
        Reference::Stored,
        Method::Paper,
        true_f,
        stored_fit.systematic,
        stored_fit.samples,
        all_seen,
        h,
    )?;
    check_progress(progress, 0.45)?;
    let refined_body = refine_reference_body(&stored_body, composite, ReferenceBodyOptions::default())
        .map_err(EstimationError::from)?;
    let refined_fit = fit_paper_method(&refined_body.positions, &normals, composite, Some(&true_f.domain))?;
    let refined = SystematicValidation::new(
        Reference::Refined,
        Method::Paper,
        true_f,
        refined_fit.systematic,
        refined_fit.samples,
        all_seen,
        h,
    )?;
    check_progress(progress, 0.6)?;
    let mut variants = vec![stored, refined];
    if options.method == Method::Joint {
        let inside = within_domain(&stored_body, &normals, composite, &true_f.domain);
        let fit =
            fit_joint(&stored_body, &normals, &inside, &JointOptions::default()).map_err(EstimationError::from)?;
        let (samples, used) = (fit.samples, fit.frames_used.len());
        variants.push(SystematicValidation::new(
            Reference::Estimated,
            Method::Joint,
            true_f,
            fit.systematic,
            samples,
            used,
            h,
        )?);
    }
    check_progress(progress, 1.0)?;
    let main = match (options.method, options.reference) {
        (Method::Joint, _) => 2,
        (Method::Paper, Reference::Stored) => 0,
        (Method::Paper, _) => 1,
    };
    Ok(EstimationValidation {
        random,
        systematic: variants[main].clone(),
        variants,
        composite_frames_all_seen: all_seen,
        refined_body_iterations: refined_body.iterations,
        half_range_deg: h,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::Vec3;
    use crate::tool::Marker;
    use std::collections::BTreeMap;

    /// A small pointer (one shared normal) and a small "composite" with
    /// varied normals, enough to exercise the pipeline quickly.
    pub(crate) fn small_tools() -> (Tool, Tool) {
        let flat = [(-30.0, 40.0), (30.0, 40.0), (-20.0, 0.0), (20.0, 0.0), (-10.0, -40.0), (10.0, -40.0)];
        let marker =
            |i: usize, p: Vec3, n: Vec3| Marker { id: format!("M{i}"), position: p, normal: Some(n.normalize()) };
        let pointer: Vec<Marker> =
            flat.iter().enumerate().map(|(i, &(x, y))| marker(i, Vec3::new(x, y, 0.0), Vec3::z())).collect();
        let mut composite = pointer.clone();
        let tilted = [
            (Vec3::new(40.0, 60.0, 30.0), Vec3::new(-0.5, -0.1, 0.85)),
            (Vec3::new(-40.0, 60.0, 30.0), Vec3::new(0.5, 0.1, 0.85)),
            (Vec3::new(60.0, -20.0, 20.0), Vec3::new(0.3, -0.4, 0.87)),
            (Vec3::new(-60.0, -20.0, 20.0), Vec3::new(-0.3, 0.4, 0.87)),
            (Vec3::new(0.0, 90.0, 25.0), Vec3::new(0.0, 0.45, 0.9)),
            (Vec3::new(0.0, -70.0, 25.0), Vec3::new(0.1, -0.45, 0.9)),
            (Vec3::new(30.0, 20.0, 40.0), Vec3::new(0.45, 0.2, 0.87)),
            (Vec3::new(-30.0, 20.0, 40.0), Vec3::new(-0.45, -0.2, 0.87)),
        ];
        for (k, (p, n)) in tilted.iter().enumerate() {
            composite.push(marker(6 + k, *p, *n));
        }
        let tip = Some(Vec3::new(0.0, -130.0, 0.0));
        (
            Tool::new("pointer", pointer, tip, BTreeMap::new()).unwrap(),
            Tool::new("composite", composite, tip, BTreeMap::new()).unwrap(),
        )
    }

    #[test]
    fn recovers_random_part_and_reports_every_variant() {
        let (pointer, composite) = small_tools();
        let truth = ErrorModel::paper_table3();
        let options = ValidationOptions {
            pointer_frames: 1500,
            composite_frames: 1500,
            method: Method::Joint,
            ..Default::default()
        };
        let a = validate_estimation(&truth, &pointer, &composite, &options, 3, None).unwrap();
        assert_eq!(a.variants.len(), 3);
        assert_eq!(a.systematic.method, Method::Joint);
        let (est, t) = (a.random.sigma_estimated, a.random.sigma_true);
        assert!((est.vec() - t.vec()).component_div(&t.vec()).amax() < 0.15, "{est:?} vs {t:?}");
        let json = serde_json::to_value(&a).unwrap();
        for key in
            ["mean_abs_true", "mean_abs_estimated", "mean_abs_difference", "percent", "shape", "reference", "method"]
        {
            assert!(json["systematic"].get(key).is_some(), "{key}");
        }
        assert_eq!(json["systematic"]["method"], "joint");
        assert_eq!(json["variants"][1]["reference"], "refined");
        // Reproducible.
        let b = validate_estimation(&truth, &pointer, &composite, &options, 3, None).unwrap();
        assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
    }

    #[test]
    fn refuses_a_truth_without_parts_and_cancels() {
        let (pointer, composite) = small_tools();
        let options = ValidationOptions { pointer_frames: 200, composite_frames: 200, ..Default::default() };
        let independent = ErrorModel::independent(Vec3::new(0.02, 0.02, 0.1));
        assert!(matches!(
            validate_estimation(&independent, &pointer, &composite, &options, 1, None),
            Err(SimError::InvalidParameter { name: "truth", .. })
        ));
        let stop = |_f: f64| false;
        assert!(matches!(
            validate_estimation(&ErrorModel::paper_table3(), &pointer, &composite, &options, 1, Some(&stop)),
            Err(SimError::Cancelled(_))
        ));
        assert_ne!(derive_seed(1, 0), derive_seed(1, 1));
        assert_ne!(derive_seed(1, 0), derive_seed(2, 0));
    }
}
