//! Pointer-calibration error as markers are masked (paper §7.2, Figs 11 and
//! 12; docs/method.md §7 claims R3 and R4), by the procedure docs/method.md §7
//! fixes:
//!
//! 1. The "measured" session is a composite session (in the reproduction,
//!    synthesized with the reference model). Only frames with every marker
//!    seen are kept; the pseudo gold standard is the pivot calibration
//!    (docs/method.md §3.3) with all markers.
//! 2. Masks hide the most oblique markers first: the largest mean angle,
//!    over the kept frames, between the marker's normal `R·n` and the
//!    direction from the marker to the camera. Visible counts go from all
//!    (22) down to 3; `E_cal = |p_c − p_all|` per count (§3.4).
//! 3. Simulated curves: the tool is registered to each kept frame, that pose
//!    is moved so that the tip sits exactly on the divot of the measured
//!    calibration (zero calibration error), the perfect markers are perturbed
//!    with each model (systematic part from `R·n`, random part per marker),
//!    the same masks are applied, and `E_cal = |p_c − p_all|` is taken, as
//!    for the measured curve, against the curve's own all-marker calibration
//!    (so every curve is 0 at 22 seen). With several repeats the curves are
//!    the mean `E_cal` over repeats; all models share each repeat's random
//!    numbers.
//! 4. With a correction model, the measured frames are corrected
//!    (docs/method.md §3.8) at every mask before calibrating, against the
//!    corrected all-marker calibration (paper Fig. 12).
//!
//! Independent models of the paper's comparison come from the same session
//! by [`independent_models`]: homogeneous anisotropic from the composite FRE
//! (Wiles & Peters, docs/method.md §3.7), heterogeneous anisotropic (one
//! covariance per marker), and isotropic from the FRE by paper eq. 3.

use super::SimError;
use super::parallel::{Progress, run_chunks};
use super::validation::{EstimationError, normals_of};
use crate::angles::{angle_to_camera_deg, theta_phi_deg};
use crate::correction::{CorrectionOptions, correct};
use crate::frames::MarkerFrames;
use crate::geometry::{Mat3, Rigid, Vec3};
use crate::model::{ErrorModel, RandomPart, Systematic};
use crate::pivot::pivot_tip;
use crate::prediction::fitzpatrick_fle_from_fre;
use crate::random_fle::estimate_random_fle;
use crate::registration::{CrossCovariance, fre_rms, register};
use crate::tool::Tool;
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::Serialize;

/// Fewest kept frames (every marker seen) for the procedure.
pub const MIN_FRAMES: usize = 10;
/// Fewest visible markers of a mask (docs/method.md §7: 22 → 3).
pub const MIN_VISIBLE: usize = 3;

/// Label of the homogeneous anisotropic model from the composite FRE (Wiles).
pub const LABEL_HOMOGENEOUS: &str = "independent homogeneous anisotropic (Wiles, composite FRE)";
/// Label of the heterogeneous anisotropic model (one covariance per marker).
pub const LABEL_HETEROGENEOUS: &str = "independent heterogeneous anisotropic (per marker)";
/// Label of the isotropic model of paper eq. 3.
pub const LABEL_ISOTROPIC: &str = "independent isotropic (eq. 3, FLE from FRE)";

/// The random part of a [`VisibilityModel`].
#[derive(Debug, Clone, PartialEq)]
pub enum RandomFle {
    /// No random part.
    None,
    /// One covariance for every marker (mm², tracker axes).
    Homogeneous(Mat3),
    /// One covariance per tool marker, in marker order (mm²).
    Heterogeneous(Vec<Mat3>),
}

/// A model for the simulated curves: optional systematic part `f(θ, φ)` and
/// a homogeneous or per-marker random part (paper §7.2's four models).
#[derive(Debug, Clone, PartialEq)]
pub struct VisibilityModel {
    /// Label in the result.
    pub label: String,
    /// Systematic part.
    pub systematic: Option<Systematic>,
    /// Random part.
    pub random: RandomFle,
}

impl VisibilityModel {
    /// From a two-component (or independent) [`ErrorModel`].
    pub fn from_model(label: impl Into<String>, model: &ErrorModel) -> Self {
        Self {
            label: label.into(),
            systematic: model.systematic.clone(),
            random: model.random.as_ref().map_or(RandomFle::None, |r| RandomFle::Homogeneous(r.covariance())),
        }
    }
}

/// One simulated curve (docs/api.md `simulate_visibility` `models[]`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelCurve {
    /// The model's label.
    pub label: String,
    /// Mean `E_cal` per visible count (same order as `visible_counts`), mm.
    pub e_cal_mm: Vec<f64>,
    /// RMS over the counts of (this curve − the measured curve), mm (R3).
    pub rms_difference_to_measured_mm: f64,
}

/// Result of [`simulate_visibility`] (docs/api.md `simulate_visibility`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VisibilityResult {
    /// Markers visible, from all down to 3.
    pub visible_counts: Vec<usize>,
    /// Measured `E_cal` per count against the all-marker calibration, mm.
    pub measured_e_cal_mm: Vec<f64>,
    /// The same after correction for the systematic error, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub corrected_e_cal_mm: Option<Vec<f64>>,
    /// Simulated curves.
    pub models: Vec<ModelCurve>,
    /// Frames with every marker seen that were used.
    pub frames_used: usize,
    /// Marker ids in masking order (most oblique, hidden first).
    pub masking_order: Vec<String>,
    /// Mean angle (deg) between normal and direction to the camera, in masking order.
    pub mean_angle_deg: Vec<f64>,
    /// The pseudo gold standard tip (all markers), tool frame, mm.
    pub pseudo_gold_standard_tip: [f64; 3],
    /// Repeats averaged per simulated curve.
    pub repeats: usize,
}

/// Options of [`simulate_visibility`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisibilityOptions {
    /// Simulated repeats averaged per model (the paper made one).
    pub repeats: usize,
}

impl Default for VisibilityOptions {
    fn default() -> Self {
        Self { repeats: 1 }
    }
}

/// The frames of `frames` in which every marker is seen and finite.
fn kept_frames(frames: &MarkerFrames) -> Vec<usize> {
    (0..frames.len())
        .filter(|&j| {
            let (x, s) = frames.frame(j);
            s.iter().all(|v| *v) && x.iter().all(|p| p.iter().all(|c| c.is_finite()))
        })
        .collect()
}

/// The independent models of paper §7.2 from a composite session
/// (docs/method.md §7, R3): homogeneous anisotropic from the composite FRE
/// (Wiles & Peters, [`estimate_random_fle`] on the frames with every marker
/// seen), heterogeneous anisotropic (its per-marker covariances) and
/// isotropic from the RMS FRE by paper eq. 3 (`FLE = FRE / sqrt(1 − 2/N)`,
/// σ per axis `FLE/√3`). Covariances are made positive semi-definite by
/// clipping negative eigenvalues to zero.
pub fn independent_models(tool: &Tool, frames: &MarkerFrames) -> Result<Vec<VisibilityModel>, SimError> {
    check_session(tool, frames)?;
    let positions = tool.positions();
    let estimate = estimate_random_fle(&positions, frames).map_err(EstimationError::from)?;
    let kept = kept_frames(frames);
    let mut sum_sq = 0.0;
    for &j in &kept {
        let x = frames.frame(j).0;
        let pose = register(&positions, x)?;
        sum_sq += fre_rms(&positions, x, &pose).powi(2);
    }
    let fre = (sum_sq / kept.len().max(1) as f64).sqrt();
    let fle = fitzpatrick_fle_from_fre(positions.len(), fre)
        .map_err(|e| SimError::InvalidParameter { name: "session", reason: format!("isotropic FLE from FRE: {e}") })?;
    let iso = fle * fle / 3.0;
    Ok(vec![
        VisibilityModel {
            label: LABEL_HOMOGENEOUS.into(),
            systematic: None,
            random: RandomFle::Homogeneous(psd(&estimate.covariance)),
        },
        VisibilityModel {
            label: LABEL_HETEROGENEOUS.into(),
            systematic: None,
            random: RandomFle::Heterogeneous(estimate.per_marker.iter().map(psd).collect()),
        },
        VisibilityModel {
            label: LABEL_ISOTROPIC.into(),
            systematic: None,
            random: RandomFle::Homogeneous(Mat3::from_diagonal_element(iso)),
        },
    ])
}

/// Symmetric positive semi-definite part (negative eigenvalues clipped to 0).
fn psd(m: &Mat3) -> Mat3 {
    let s = (m + m.transpose()) * 0.5;
    let e = s.symmetric_eigen();
    let d = Mat3::from_diagonal(&e.eigenvalues.map(|v| v.max(0.0)));
    let out = e.eigenvectors * d * e.eigenvectors.transpose();
    (out + out.transpose()) * 0.5
}

fn check_session(tool: &Tool, frames: &MarkerFrames) -> Result<(), SimError> {
    if frames.n_markers != tool.markers.len() {
        return Err(SimError::InvalidParameter {
            name: "session",
            reason: format!("{} marker columns for a tool of {} markers", frames.n_markers, tool.markers.len()),
        });
    }
    if tool.markers.len() < MIN_VISIBLE + 1 {
        return Err(SimError::Tool { tool: tool.name.clone(), reason: "needs at least 4 markers to mask".into() });
    }
    let kept = kept_frames(frames).len();
    if kept < MIN_FRAMES {
        return Err(SimError::InvalidParameter {
            name: "session",
            reason: format!("{kept} frames with every marker seen, at least {MIN_FRAMES} needed"),
        });
    }
    Ok(())
}
/// RMS over the points of `a − b` (curves of equal length).
pub fn rms_difference(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    if n == 0 {
        return 0.0;
    }
    (a.iter().zip(b).map(|(u, v)| (u - v) * (u - v)).sum::<f64>() / n as f64).sqrt()
}

/// Pivot-calibrated tips per visible count: for every frame the markers
/// are hidden one by one in `order` (nested masks), each mask registered
/// (docs/method.md §3.1), and
/// per count the poses are calibrated by [`pivot_tip`] (§3.3). Returns the
/// tips (index 0: all visible) and the divot of the all-visible calibration.
fn tips_per_count(positions: &[Vec3], measured: &[Vec<Vec3>], order: &[usize]) -> Result<(Vec<Vec3>, Vec3), SimError> {
    let n = positions.len();
    let levels = n - MIN_VISIBLE + 1;
    let per_frame: Vec<Vec<Rigid>> = measured
        .par_iter()
        .map(|x| {
            let mut acc = CrossCovariance::new(positions[0], x[0]);
            for (p, q) in positions.iter().zip(x) {
                acc.add(p, q);
            }
            let mut poses = Vec::with_capacity(levels);
            let mut pose = acc.solve()?;
            poses.push(pose);
            for &i in &order[..levels - 1] {
                acc.remove(&positions[i], &x[i]);
                pose = acc.solve()?;
                poses.push(pose);
            }
            Ok(poses)
        })
        .collect::<Result<_, SimError>>()?;
    let mut tips = Vec::with_capacity(levels);
    let mut divot = Vec3::zeros();
    for level in 0..levels {
        let poses: Vec<Rigid> = per_frame.iter().map(|p| p[level]).collect();
        let cal = pivot_tip(&poses)?;
        if level == 0 {
            divot = cal.divot;
        }
        tips.push(cal.tip);
    }
    Ok((tips, divot))
}

/// As [`tips_per_count`] with every masked frame corrected for `f` first
/// (docs/method.md §3.8).
fn corrected_tips(tool: &Tool, measured: &[Vec<Vec3>], order: &[usize], f: &Systematic) -> Result<Vec<Vec3>, SimError> {
    let n = tool.markers.len();
    let levels = n - MIN_VISIBLE + 1;
    let options = CorrectionOptions::default();
    let per_frame: Vec<Vec<Rigid>> = measured
        .par_iter()
        .map(|x| {
            let mut seen = vec![true; n];
            let mut poses = Vec::with_capacity(levels);
            for level in 0..levels {
                if level > 0 {
                    seen[order[level - 1]] = false;
                }
                poses.push(correct(tool, x, &seen, f, &options).map_err(EstimationError::from)?.pose);
            }
            Ok(poses)
        })
        .collect::<Result<_, SimError>>()?;
    (0..levels)
        .map(|level| {
            let poses: Vec<Rigid> = per_frame.iter().map(|p| p[level]).collect();
            Ok(pivot_tip(&poses)?.tip)
        })
        .collect()
}

/// A perfect frame of the simulated curves: marker positions and (θ, φ) per marker.
type PerfectFrame = (Vec<Vec3>, Vec<(f64, f64)>);

/// A model prepared for sampling: per-marker factors `L_i` (`L_i L_iᵀ = Σ_i`).
struct Prepared<'a> {
    systematic: Option<&'a Systematic>,
    factors: Vec<Mat3>,
}

impl<'a> Prepared<'a> {
    fn new(model: &'a VisibilityModel, n: usize) -> Result<Self, SimError> {
        let factor = |c: &Mat3| RandomPart::normal(psd(c)).factor();
        let factors = match &model.random {
            RandomFle::None => vec![Mat3::zeros(); n],
            RandomFle::Homogeneous(c) => vec![factor(c); n],
            RandomFle::Heterogeneous(cs) if cs.len() == n => cs.iter().map(factor).collect(),
            RandomFle::Heterogeneous(cs) => {
                return Err(SimError::InvalidParameter {
                    name: "models",
                    reason: format!("model {:?}: {} covariances for {n} markers", model.label, cs.len()),
                });
            }
        };
        let finite = factors.iter().all(|f| f.iter().all(|v| v.is_finite()));
        if !finite {
            return Err(SimError::InvalidParameter {
                name: "models",
                reason: format!("model {:?}: non-finite covariance", model.label),
            });
        }
        if let Some(s) = &model.systematic {
            s.validate().map_err(|source| SimError::Model { label: model.label.clone(), source })?;
        }
        Ok(Self { systematic: model.systematic.as_ref(), factors })
    }
}

/// The visibility experiment of paper §7.2 (Figs 11, 12; docs/method.md §7 R3,
/// R4), module docs for the procedure. `tool` needs normals and a tip;
/// `frames` is the measured session in the tool's marker order; `models`
/// give the simulated curves; `correction` adds the corrected measured
/// curve. Bit-for-bit reproducible from the inputs and `seed` (repeat `r`
/// draws from chunk stream `r` of [`super::parallel`]); `progress` is called
/// after every repeat, `false` cancels.
pub fn simulate_visibility(
    tool: &Tool,
    frames: &MarkerFrames,
    models: &[VisibilityModel],
    correction: Option<&Systematic>,
    options: &VisibilityOptions,
    seed: u64,
    progress: Option<Progress<'_>>,
) -> Result<VisibilityResult, SimError> {
    check_session(tool, frames)?;
    let normals = normals_of(tool)?;
    let tip = tool.tip.ok_or_else(|| SimError::Tool { tool: tool.name.clone(), reason: "has no tip".into() })?;
    if models.is_empty() {
        return Err(SimError::InvalidParameter { name: "models", reason: "at least one model is needed".into() });
    }
    if options.repeats == 0 {
        return Err(SimError::InvalidParameter { name: "repeats", reason: "must be at least 1".into() });
    }
    if let Some(f) = correction {
        f.validate().map_err(|source| SimError::Model { label: "correction_model".into(), source })?;
    }
    let n = tool.markers.len();
    let positions = tool.positions();
    let prepared: Vec<Prepared<'_>> = models.iter().map(|m| Prepared::new(m, n)).collect::<Result<_, _>>()?;
    let kept = kept_frames(frames);
    let measured: Vec<Vec<Vec3>> = kept.iter().map(|&j| frames.frame(j).0.to_vec()).collect();
    let poses: Vec<Rigid> = measured.iter().map(|x| register(&positions, x)).collect::<Result<_, _>>()?;

    // Masking order: largest mean angle to the camera first.
    let mut mean_angle = vec![0.0; n];
    for (x, pose) in measured.iter().zip(&poses) {
        for i in 0..n {
            mean_angle[i] += angle_to_camera_deg(&x[i], &pose.rotate(&normals[i]));
        }
    }
    mean_angle.iter_mut().for_each(|a| *a /= kept.len() as f64);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| mean_angle[b].total_cmp(&mean_angle[a]).then(a.cmp(&b)));
    let visible_counts: Vec<usize> = (MIN_VISIBLE..=n).rev().collect();

    // Measured, and corrected.
    let (tips, divot) = tips_per_count(&positions, &measured, &order)?;
    let measured_e_cal_mm: Vec<f64> = tips.iter().map(|t| (t - tips[0]).norm()).collect();
    let corrected_e_cal_mm = match correction {
        Some(f) => {
            let t = corrected_tips(tool, &measured, &order, f)?;
            Some(t.iter().map(|p| (p - t[0]).norm()).collect())
        }
        None => None,
    };

    // Simulated: perfect poses with the tip on the divot.
    let perfect: Vec<PerfectFrame> = poses
        .iter()
        .map(|pose| {
            let moved = Rigid { rotation: pose.rotation, translation: divot - pose.rotation * tip };
            let x = positions.iter().map(|p| moved.apply(p)).collect();
            let angles = normals.iter().map(|m| theta_phi_deg(&moved.rotate(m))).collect();
            (x, angles)
        })
        .collect();
    let chunks = run_chunks(options.repeats, 1, seed, progress, |chunk| {
        prepared
            .iter()
            .map(|model| {
                let mut rng = chunk.rng();
                let sim: Vec<Vec<Vec3>> = perfect
                    .iter()
                    .map(|(x, angles)| {
                        (0..n)
                            .map(|i| {
                                let z: Vec3 = Vec3::new(
                                    rng.sample(StandardNormal),
                                    rng.sample(StandardNormal),
                                    rng.sample(StandardNormal),
                                );
                                let f = model.systematic.map_or_else(Vec3::zeros, |s| s.eval(angles[i].0, angles[i].1));
                                x[i] + f + model.factors[i] * z
                            })
                            .collect()
                    })
                    .collect();
                // Like the measured curve, against its own all-marker calibration.
                let (t, _) = tips_per_count(&positions, &sim, &order)?;
                Ok(t.iter().map(|p| (p - t[0]).norm()).collect::<Vec<f64>>())
            })
            .collect::<Result<Vec<Vec<f64>>, SimError>>()
    })?;
    let levels = visible_counts.len();
    let mut sums = vec![vec![0.0; levels]; models.len()];
    for chunk in chunks {
        for (sum, curve) in sums.iter_mut().zip(chunk?) {
            sum.iter_mut().zip(&curve).for_each(|(a, b)| *a += b);
        }
    }
    let curves = models
        .iter()
        .zip(sums)
        .map(|(m, s)| {
            let e_cal_mm: Vec<f64> = s.iter().map(|v| v / options.repeats as f64).collect();
            let rms = rms_difference(&e_cal_mm, &measured_e_cal_mm);
            ModelCurve { label: m.label.clone(), e_cal_mm, rms_difference_to_measured_mm: rms }
        })
        .collect();
    Ok(VisibilityResult {
        visible_counts,
        measured_e_cal_mm,
        corrected_e_cal_mm,
        models: curves,
        frames_used: kept.len(),
        masking_order: order.iter().map(|&i| tool.markers[i].id.clone()).collect(),
        mean_angle_deg: order.iter().map(|&i| mean_angle[i]).collect(),
        pseudo_gold_standard_tip: [tips[0].x, tips[0].y, tips[0].z],
        repeats: options.repeats,
    })
}

#[cfg(test)]
mod tests {
    use super::super::validation::{ValidationOptions, synthesize_sweep};
    use super::*;

    fn small_composite() -> Tool {
        super::super::validation::tests::small_tools().1
    }

    #[test]
    fn curves_have_one_value_per_count_and_are_reproducible() {
        let tool = small_composite();
        let truth = ErrorModel::paper_table3();
        let options = ValidationOptions { composite_frames: 1500, ..Default::default() };
        let (_, frames) = synthesize_sweep(&tool, &truth, 1500, &options, 5).unwrap();
        let mut models = vec![VisibilityModel::from_model("two-component", &truth)];
        models.extend(independent_models(&tool, &frames).unwrap());
        let f = truth.systematic.as_ref().unwrap();
        let run = || {
            simulate_visibility(&tool, &frames, &models, Some(f), &VisibilityOptions { repeats: 2 }, 9, None).unwrap()
        };
        let a = run();
        let n = tool.markers.len();
        assert_eq!(a.visible_counts.first(), Some(&n));
        assert_eq!(a.visible_counts.last(), Some(&MIN_VISIBLE));
        assert_eq!(a.measured_e_cal_mm.len(), n - 2);
        assert_eq!(a.corrected_e_cal_mm.as_ref().unwrap().len(), n - 2);
        assert_eq!(a.models.len(), 4);
        assert!(a.models.iter().all(|m| m.e_cal_mm.iter().all(|v| v.is_finite() && *v >= 0.0)));
        assert!(a.mean_angle_deg.windows(2).all(|w| w[0] >= w[1]));
        assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&run()).unwrap());
    }

    #[test]
    fn refuses_a_session_without_full_frames() {
        let tool = small_composite();
        let frames = MarkerFrames::new(tool.markers.len());
        let models = vec![VisibilityModel::from_model("m", &ErrorModel::paper_table3())];
        let r = simulate_visibility(&tool, &frames, &models, None, &VisibilityOptions::default(), 1, None);
        assert!(matches!(r, Err(SimError::InvalidParameter { name: "session", .. })));
    }
}
