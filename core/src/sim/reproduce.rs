//! `trackerr reproduce` / the `reproduce_paper` job (docs/api.md): runs the
//! paper's experiments on the canonical bodies and the simulated motion of
//! docs/method.md §5 and applies every claim's "holds when" test of
//! docs/method.md §7 (R1–R7) to the computed numbers. Nothing is assumed: a
//! claim that does not hold is reported with `holds: false`.
//!
//! | claim | run |
//! |---|---|
//! | R1, R2 | [`super::validation::validate_on_sessions`] (paper §7.1, Fig. 9, Table 4; with the joint method of docs/joint-estimation.md) |
//! | R3, R4 | [`super::visibility::simulate_visibility`] on the same composite session (paper §7.2, Figs 11–12) |
//! | R5 | [`super::calibration::simulate_calibration`] (paper §8.1, Fig. 13) |
//! | R6, R7 | [`super::laparoscope::simulate_laparoscope`] (paper §8.2, Figs 16–17) |
//!
//! R3/R4 register with the composite's stored geometry (the truth in
//! simulation); the correction model is the R2 fit with the refined body.
//!
//! `quick` changes only repeat counts and pose numbers (see [`Sizes`]); the
//! sessions of R1–R4 keep their full length. Deterministic per (quick, seed).

use super::SimError;
use super::calibration::simulate_calibration;
use super::laparoscope::{LaparoscopeResult, simulate_laparoscope};
use super::parallel::{Cancelled, Progress};
use super::validation::{
    EstimationError, EstimationValidation, Method, Reference, SystematicValidation, ValidationOptions, derive_seed,
    synthesize_sweep, validate_on_sessions,
};
use super::visibility::{
    VisibilityModel, VisibilityOptions, VisibilityResult, independent_models, simulate_visibility,
};
use crate::geometry::Vec3;
use crate::model::{ErrorModel, RandomPart};
use crate::synth::{COMPOSITE_SWEEP_FRAMES, LAPAROSCOPE_POSES, POINTER_SWEEP_FRAMES, laparoscope_poses, pivot_sweep};
use crate::tool::{Marker, Tool};
use serde::Serialize;
use serde_json::{Value, json};
use std::collections::BTreeMap;

/// Independent model 2 of the paper's Table 5 (docs/method.md §5), σ in mm:
/// Table 5 lists expected absolute values `⟨|FLE_k|⟩ = σ_k·√(2/π)`
/// (0.029, 0.024, 0.172), so σ = √(π/2) × those.
pub const MODEL2_SIGMA: [f64; 3] = [0.0363, 0.0301, 0.2156];
/// Independent model 3 of the paper's Table 5 (docs/method.md §5), σ in mm:
/// √(π/2) × Table 5's (0.024, 0.023, 0.081).
pub const MODEL3_SIGMA: [f64; 3] = [0.0301, 0.0288, 0.1015];
/// R5's calibrations per model in a quick run: with 150, max |corr(PTS,
/// E_cal)| reached 0.264 of its 0.3 limit on one of 20 seeds (its standard
/// error is 1/√n, 0.08); with 400 it is 0.05, so the limit is 6 of them
/// (docs/reproduction.md, "Margins over seeds").
const QUICK_CALIBRATION_REPEATS: usize = 400;
/// R4's range of visible markers (docs/method.md §7).
const R4_VISIBLE: (usize, usize) = (3, 12);
/// R6's bounds on the two-component gap at 6 obscured, mm (docs/method.md §7).
const R6_GAP_MM: (f64, f64) = (1.0, 4.0);
/// R7: at 0 mm flat and bumpy within this fraction of flat (docs/method.md §7).
const R7_ZERO_TOLERANCE: f64 = 0.15;

/// The canonical bodies of docs/method.md §5 (`reference/bodies/*.json`).
const BODIES: [(&str, &str); 4] = [
    ("standard-pointer", include_str!("../../../reference/bodies/standard-pointer.json")),
    ("composite", include_str!("../../../reference/bodies/composite.json")),
    ("collar-flat", include_str!("../../../reference/bodies/collar-flat.json")),
    ("collar-bumpy", include_str!("../../../reference/bodies/collar-bumpy.json")),
];

/// One canonical body of docs/method.md §5 by name (`standard-pointer`,
/// `composite`, `collar-flat`, `collar-bumpy`), active markers only (faulty
/// markers are never seen).
pub fn canonical_body(name: &str) -> Result<Tool, SimError> {
    let fail = |reason: String| SimError::Tool { tool: name.to_string(), reason };
    let text = BODIES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .ok_or_else(|| fail("no such canonical body".into()))?;
    let json: Value = serde_json::from_str(text).map_err(|e| fail(format!("body JSON: {e}")))?;
    let vec3 = |v: &Value| -> Option<Vec3> {
        let a = v.as_array()?;
        (a.len() == 3).then(|| {
            Vec3::new(
                a[0].as_f64().unwrap_or(f64::NAN),
                a[1].as_f64().unwrap_or(f64::NAN),
                a[2].as_f64().unwrap_or(f64::NAN),
            )
        })
    };
    let markers = json["markers"]
        .as_array()
        .ok_or_else(|| fail("no markers".into()))?
        .iter()
        .map(|m| {
            Ok(Marker {
                id: m["id"].as_str().ok_or_else(|| fail("marker without id".into()))?.to_string(),
                position: vec3(&m["position"]).ok_or_else(|| fail("marker without position".into()))?,
                normal: m.get("normal").and_then(vec3),
            })
        })
        .collect::<Result<Vec<_>, SimError>>()?;
    let tip = json.get("tip").and_then(vec3);
    let targets: BTreeMap<String, Vec3> = json
        .get("targets")
        .and_then(Value::as_object)
        .map(|o| o.iter().filter_map(|(k, v)| vec3(v).map(|p| (k.clone(), p))).collect())
        .unwrap_or_default();
    Tool::new(name, markers, tip, targets).map_err(|e| fail(e.to_string()))
}

/// Run sizes of a reproduction. Full sizes are the paper's (docs/method.md §5);
/// `quick` reduces repeats and pose counts only.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sizes {
    /// Pointer sweep frames (R1; and R5's pose pool).
    pub pointer_frames: usize,
    /// Composite sweep frames (R2–R4).
    pub composite_frames: usize,
    /// Simulated repeats averaged per model curve (R3).
    pub visibility_repeats: usize,
    /// Calibrations per model (R5).
    pub calibration_repeats: usize,
    /// Poses per calibration (R5).
    pub calibration_poses: usize,
    /// Laparoscope poses (R6, R7).
    pub laparoscope_poses: usize,
    /// What `quick` changes, in words.
    pub quick_changes: String,
}

impl Sizes {
    /// The sizes of a full or a quick run.
    pub fn new(quick: bool) -> Self {
        let (q, f) = (Self::counts(true), Self::counts(false));
        let quick_changes = format!(
            "quick: R3 averages {} simulated repeats per model instead of {}; R5 runs {} calibrations per model \
             instead of {}; R6/R7 use {} laparoscope poses instead of {}. Session lengths ({} pointer, {} composite \
             frames) and every criterion are unchanged.",
            q.visibility_repeats,
            f.visibility_repeats,
            q.calibration_repeats,
            f.calibration_repeats,
            q.laparoscope_poses,
            f.laparoscope_poses,
            f.pointer_frames,
            f.composite_frames,
        );
        Self { quick_changes, ..Self::counts(quick) }
    }

    /// The sizes without the description.
    fn counts(quick: bool) -> Self {
        Self {
            pointer_frames: POINTER_SWEEP_FRAMES,
            composite_frames: COMPOSITE_SWEEP_FRAMES,
            visibility_repeats: if quick { 2 } else { 10 },
            calibration_repeats: if quick { QUICK_CALIBRATION_REPEATS } else { 1000 },
            calibration_poses: 100,
            laparoscope_poses: if quick { 1500 } else { LAPAROSCOPE_POSES },
            quick_changes: String::new(),
        }
    }
}

/// One claim of docs/method.md §7 with its computed test (docs/api.md
/// `reproduce_paper` `claims[]`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Claim {
    /// `R1` … `R7`.
    pub id: String,
    /// The claim, in words.
    pub claim: String,
    /// What the paper reports.
    pub paper: String,
    /// What this run measured, with the numbers.
    pub measured: String,
    /// Whether docs/method.md §7's "holds when" test passed.
    pub holds: bool,
    /// The same numbers, machine-readable.
    pub figures: Value,
}

/// Result of [`reproduce`] (docs/api.md `reproduce_paper`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Reproduction {
    /// Whether this was a quick run.
    pub quick: bool,
    /// The seed.
    pub seed: u64,
    /// Run sizes.
    pub sizes: Sizes,
    /// R1 … R7.
    pub claims: Vec<Claim>,
}

fn xyz(v: Vec3, digits: usize) -> String {
    format!("({:.d$}, {:.d$}, {:.d$})", v.x, v.y, v.z, d = digits)
}

fn pct(v: Vec3) -> String {
    format!("X {:+.1} %, Y {:+.1} %, Z {:+.1} %", v.x, v.y, v.z)
}

/// Progress of a stage `[a, b]` of the whole run.
fn stage<'p>(progress: Option<Progress<'p>>, a: f64, b: f64) -> impl Fn(f64) -> bool + Sync + 'p {
    move |f: f64| progress.is_none_or(|p| p(a + (b - a) * f.clamp(0.0, 1.0)))
}

/// Runs the reproduction (docs/method.md §7) with the sizes of [`Sizes::new`].
/// Sub-seeds of every experiment derive from `seed` ([`derive_seed`]).
/// `progress` gets the fraction done; `false` cancels.
pub fn reproduce(quick: bool, seed: u64, progress: Option<Progress<'_>>) -> Result<Reproduction, SimError> {
    let sizes = Sizes::new(quick);
    let truth = ErrorModel::paper_table3();
    let pointer = canonical_body("standard-pointer")?;
    let composite = canonical_body("composite")?;

    // R1, R2 (and the joint method).
    let options = ValidationOptions {
        pointer_frames: sizes.pointer_frames,
        composite_frames: sizes.composite_frames,
        method: Method::Joint,
        reference: Reference::Refined,
        ..Default::default()
    };
    let (_, pointer_frames) = synthesize_sweep(&pointer, &truth, sizes.pointer_frames, &options, derive_seed(seed, 0))?;
    let (_, composite_frames) =
        synthesize_sweep(&composite, &truth, sizes.composite_frames, &options, derive_seed(seed, 1))?;
    let p = stage(progress, 0.0, 0.25);
    let validation =
        validate_on_sessions(&truth, &pointer, &pointer_frames, &composite, &composite_frames, &options, Some(&p))?;

    // R3, R4 on the same composite session.
    let refined = variant(&validation, Reference::Refined)?;
    let fitted = ErrorModel {
        name: Some("fitted".into()),
        description: None,
        units: truth.units.clone(),
        systematic: Some(refined.estimated.clone()),
        random: Some(RandomPart::diagonal(validation.random.sigma_estimated.vec())),
    };
    let mut models = vec![
        VisibilityModel::from_model("two-component (truth)", &truth),
        VisibilityModel::from_model("two-component (fitted)", &fitted),
    ];
    models.extend(independent_models(&composite, &composite_frames)?);
    let p = stage(progress, 0.25, 0.45);
    let visibility = simulate_visibility(
        &composite,
        &composite_frames,
        &models,
        Some(&refined.estimated),
        &VisibilityOptions { repeats: sizes.visibility_repeats },
        derive_seed(seed, 2),
        Some(&p),
    )?;

    // R5.
    let r5_models = vec![
        ("two-component".to_string(), truth.clone()),
        ("model-2".to_string(), ErrorModel::independent(Vec3::from(MODEL2_SIGMA))),
        ("model-3".to_string(), ErrorModel::independent(Vec3::from(MODEL3_SIGMA))),
    ];
    let tip = pointer.tip.ok_or_else(|| SimError::Tool { tool: pointer.name.clone(), reason: "has no tip".into() })?;
    let r5_seed = derive_seed(seed, 3);
    let sweep = pivot_sweep(&tip, &options.divot, sizes.pointer_frames, options.frame_rate_hz, r5_seed)
        .map_err(EstimationError::from)?;
    let p = stage(progress, 0.45, 0.75);
    let calibration = simulate_calibration(
        &pointer,
        &sweep.poses,
        &r5_models,
        sizes.calibration_poses,
        sizes.calibration_repeats,
        r5_seed,
        Some(&p),
    )?;

    // R6, R7.
    let collars = [canonical_body("collar-flat")?, canonical_body("collar-bumpy")?];
    let r6_models = vec![r5_models[0].clone(), r5_models[1].clone()];
    let r6_seed = derive_seed(seed, 4);
    let poses = laparoscope_poses(sizes.laparoscope_poses, r6_seed);
    let distances: Vec<f64> = (0..=30).map(f64::from).collect();
    let p = stage(progress, 0.75, 1.0);
    let laparoscope = simulate_laparoscope(
        &collars,
        &r6_models,
        &poses,
        &[0, 1, 2, 3, 4, 5, 6],
        Some(&distances),
        r6_seed,
        Some(&p),
    )?;

    let mut claims = vec![r1(&validation), r2(&validation)?];
    claims.extend(r3_r4(&visibility)?);
    claims.push(r5(&calibration, &sizes));
    claims.extend(r6_r7(&laparoscope)?);
    if progress.is_some_and(|p| !p(1.0)) {
        return Err(Cancelled.into());
    }
    Ok(Reproduction { quick, seed, sizes, claims })
}

fn variant(v: &EstimationValidation, reference: Reference) -> Result<&SystematicValidation, SimError> {
    v.variants.iter().find(|s| s.reference == reference).ok_or_else(|| SimError::InvalidParameter {
        name: "method",
        reason: format!("no {reference:?} estimate was made"),
    })
}

fn r1(v: &EstimationValidation) -> Claim {
    let r = &v.random;
    let worst = r.percent.vec().abs().max();
    Claim {
        id: "R1".into(),
        claim: "random FLE estimated from the flat pointer's FRE recovers the true σ".into(),
        paper: "Fig. 9: σ (0.021, 0.030, 0.12) mm estimated for truth (0.023, 0.026, 0.11) mm".into(),
        measured: format!(
            "σ̂ {} mm for truth {} mm ({}); {} pointer frames; holds when every axis is within 10 %",
            xyz(r.sigma_estimated.vec(), 4),
            xyz(r.sigma_true.vec(), 3),
            pct(r.percent.vec()),
            r.frames_used
        ),
        holds: worst <= 10.0,
        figures: json!({"sigma_true": r.sigma_true, "sigma_estimated": r.sigma_estimated, "percent": r.percent,
                        "worst_abs_percent": worst, "frames_used": r.frames_used}),
    }
}

fn table4_json(s: &SystematicValidation) -> Value {
    json!({"reference": s.reference, "method": s.method, "mean_abs_true": s.mean_abs_true,
           "mean_abs_estimated": s.mean_abs_estimated, "mean_abs_difference": s.mean_abs_difference,
           "percent": s.percent, "difference_percent": s.difference_percent, "shape": s.shape,
           "samples": s.samples, "frames_used": s.frames_used})
}

fn r2(v: &EstimationValidation) -> Result<Claim, SimError> {
    let stored = variant(v, Reference::Stored)?;
    let refined = variant(v, Reference::Refined)?;
    let joint = variant(v, Reference::Estimated)?;
    let stored_ok = stored.percent.vec().abs().max() <= 15.0;
    let under = |p: f64| (-40.0..=-5.0).contains(&p);
    let refined_ok = under(refined.percent.x) && under(refined.percent.z);
    Ok(Claim {
        id: "R2".into(),
        claim: "leave-one-out fitting recovers the systematic function; with a reference body refined from the \
                same session it underestimates it"
            .into(),
        paper: "Table 4 (refined body): mean |f| true (0.0407, 0.0436, 0.1370), estimated (0.0402, 0.0350, 0.0991) \
                mm; percentage error −18.7 %, −23.2 %, −32.6 %"
            .into(),
        measured: format!(
            "mean |f| over ±60°: true {t} mm; stored geometry {s} mm ({sp}); refined body {r} mm ({rp}), \
             mean |Δ| {rd} mm ({rdp} of the truth, Table 4's percentage); shape only (constant dropped): stored \
             {ssp} (mean |Δ shape| {sdp}), refined {rsp} (mean |Δ shape| {rdsp}); joint method (body, poses and function fitted together): {j} mm ({jp}), shape {jsp}, mean |Δ shape| {jdp}. \
             {n} composite frames with all 22 seen; holds when stored is within 15 % on every axis and the \
             refined body underestimates X and Z by 5–40 %",
            t = xyz(stored.mean_abs_true.vec(), 4),
            s = xyz(stored.mean_abs_estimated.vec(), 4),
            sp = pct(stored.percent.vec()),
            r = xyz(refined.mean_abs_estimated.vec(), 4),
            rp = pct(refined.percent.vec()),
            rd = xyz(refined.mean_abs_difference.vec(), 4),
            rdp = pct(refined.difference_percent.vec()),
            ssp = pct(stored.shape.percent.vec()),
            rsp = pct(refined.shape.percent.vec()),
            sdp = pct(stored.shape.difference_percent.vec()),
            rdsp = pct(refined.shape.difference_percent.vec()),
            j = xyz(joint.mean_abs_estimated.vec(), 4),
            jp = pct(joint.percent.vec()),
            jsp = pct(joint.shape.percent.vec()),
            jdp = pct(joint.shape.difference_percent.vec()),
            n = v.composite_frames_all_seen,
        ),
        holds: stored_ok && refined_ok,
        figures: json!({"stored": table4_json(stored), "refined": table4_json(refined), "joint": table4_json(joint),
                        "stored_within_15_percent": stored_ok, "refined_underestimates_x_z": refined_ok,
                        "composite_frames_all_seen": v.composite_frames_all_seen,
                        "refined_body_iterations": v.refined_body_iterations}),
    })
}

/// Mean of `curve` over the counts `lo..=hi` visible.
fn mean_over(counts: &[usize], curve: &[f64], lo: usize, hi: usize) -> f64 {
    let v: Vec<f64> = counts.iter().zip(curve).filter(|(c, _)| (lo..=hi).contains(*c)).map(|(_, e)| *e).collect();
    if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 }
}

fn r3_r4(v: &VisibilityResult) -> Result<Vec<Claim>, SimError> {
    let curve = |label: &str| {
        v.models
            .iter()
            .find(|m| m.label == label)
            .ok_or_else(|| SimError::InvalidParameter { name: "models", reason: format!("no curve {label:?}") })
    };
    let truth = curve("two-component (truth)")?;
    let fitted = curve("two-component (fitted)")?;
    let independent: Vec<_> = v.models.iter().filter(|m| m.label.starts_with("independent")).collect();
    let best_independent = independent.iter().map(|m| m.rms_difference_to_measured_mm).fold(f64::INFINITY, f64::min);
    let holds3 = !independent.is_empty() && 2.0 * truth.rms_difference_to_measured_mm <= best_independent;
    let fitted_ratio = best_independent / fitted.rms_difference_to_measured_mm.max(f64::MIN_POSITIVE);
    let ratio = best_independent / truth.rms_difference_to_measured_mm.max(f64::MIN_POSITIVE);
    let at = |curve: &[f64], c: usize| v.visible_counts.iter().position(|&k| k == c).map_or(0.0, |i| curve[i]);
    let listing: Vec<String> = v
        .models
        .iter()
        .map(|m| {
            format!(
                "{} {:.3} mm (E_cal at 3 seen {:.3} mm)",
                m.label,
                m.rms_difference_to_measured_mm,
                at(&m.e_cal_mm, 3)
            )
        })
        .collect();
    let r3 = Claim {
        id: "R3".into(),
        claim: "E_cal as markers are masked (22 → 3 seen) is followed by the two-component model, not by \
                independent models"
            .into(),
        paper: "Fig. 11: the two-component model is substantially closer to the measured E_cal than any independent \
                model (homogeneous anisotropic shown, the best of them)"
            .into(),
        measured: format!(
            "measured E_cal at 3 seen {:.3} mm ({} frames with all {} seen); RMS difference to the measured curve: \
             {}; best independent / two-component (truth) = {ratio:.2}× (fitted model: {fitted_ratio:.2}×); holds \
             when ≥ 2× for the two-component model (truth) against every independent model",
            at(&v.measured_e_cal_mm, 3),
            v.frames_used,
            v.visible_counts.first().copied().unwrap_or(0),
            listing.join("; ")
        ),
        holds: holds3,
        figures: json!({"visible_counts": v.visible_counts, "measured_e_cal_mm": v.measured_e_cal_mm,
                        "models": v.models, "ratio_best_independent_to_two_component": ratio,
                        "ratio_best_independent_to_fitted": fitted_ratio, "frames_used": v.frames_used,
                        "masking_order": v.masking_order, "repeats": v.repeats}),
    };
    let corrected = v
        .corrected_e_cal_mm
        .as_ref()
        .ok_or_else(|| SimError::InvalidParameter { name: "correction_model", reason: "no corrected curve".into() })?;
    let (lo, hi) = R4_VISIBLE;
    let before = mean_over(&v.visible_counts, &v.measured_e_cal_mm, lo, hi);
    let after = mean_over(&v.visible_counts, corrected, lo, hi);
    let drop = if before > 0.0 { 100.0 * (before - after) / before } else { 0.0 };
    let r4 = Claim {
        id: "R4".into(),
        claim: "correcting for the systematic error lowers E_cal at low visibility".into(),
        paper: "Fig. 12: a marked reduction of E_cal at low IRED visibility after correction".into(),
        measured: format!(
            "mean E_cal over {lo}–{hi} seen: {before:.3} mm measured, {after:.3} mm corrected (−{drop:.1} %); at 3 seen \
             {:.3} → {:.3} mm; correction model fitted from the same session (leave-one-out + fit, refined body); \
             holds when the drop is ≥ 30 %",
            at(&v.measured_e_cal_mm, 3),
            at(corrected, 3)
        ),
        holds: drop >= 30.0,
        figures: json!({"visible_counts": v.visible_counts, "measured_e_cal_mm": v.measured_e_cal_mm,
                        "corrected_e_cal_mm": corrected, "visible_range": [lo, hi], "mean_measured_mm": before,
                        "mean_corrected_mm": after, "drop_percent": drop}),
    };
    Ok(vec![r3, r4])
}

/// Claim R5 and its "holds when" test (docs/method.md §7) on the statistics
/// of [`simulate_calibration`] with models labelled `two-component`,
/// `model-2`, `model-3`, run at `sizes`.
pub fn r5(stats: &[super::calibration::CalibrationStats], sizes: &Sizes) -> Claim {
    let by = |l: &str| stats.iter().find(|s| s.label == l);
    let (two, m3) = (by("two-component"), by("model-3"));
    let ratio = match (two, m3) {
        (Some(t), Some(m)) if m.e_cal_mm.mean > 0.0 => t.e_cal_mm.mean / m.e_cal_mm.mean,
        _ => 0.0,
    };
    // An undefined correlation cannot show that PTS does not predict E_cal:
    // the claim then does not hold (worst_corr is None).
    let worst_corr: Option<f64> =
        stats.iter().map(|s| s.corr_pts_ecal.map(f64::abs)).try_fold(0.0, |m: f64, c| c.map(|c| m.max(c)));
    let listing: Vec<String> = stats
        .iter()
        .map(|s| {
            let corr = match (s.corr_pts_ecal, &s.corr_pts_ecal_undefined) {
                (Some(c), _) => format!("{c:+.3}"),
                (None, why) => format!("undefined ({})", why.as_deref().unwrap_or("no value")),
            };
            format!("{}: E_cal {:.4} mm, PTS RMS {:.4} mm, corr {corr}", s.label, s.e_cal_mm.mean, s.pts_rms_mm.mean)
        })
        .collect();
    let figures: Vec<Value> = stats
        .iter()
        .map(|s| {
            let mut figure = json!({"label": s.label, "pts_rms_mm": s.pts_rms_mm, "e_cal_mm": s.e_cal_mm,
                                    "corr_pts_ecal": s.corr_pts_ecal});
            // The reason only where the correlation is undefined (`null`).
            if let Some(why) = &s.corr_pts_ecal_undefined {
                figure["corr_pts_ecal_undefined"] = json!(why);
            }
            figure
        })
        .collect();
    let worst_text = worst_corr.map_or_else(|| "undefined".to_string(), |c| format!("{c:.3}"));
    Claim {
        id: "R5".into(),
        claim: "1000 simulated calibrations × 100 poses: independent models underestimate E_cal; PTS does not \
                predict E_cal"
            .into(),
        paper: "Fig. 13: mean E_cal about 0.1 mm for the two-component model against about 0.05 mm for the \
                independent models; no correlation of PTS and E_cal"
            .into(),
        measured: format!(
            "{} calibrations × {} poses per model: {}; two-component / model 3 = {ratio:.2}×, max |corr| {worst_text}; holds when ≥ 2× and every \
             |corr| < 0.3",
            sizes.calibration_repeats,
            sizes.calibration_poses,
            listing.join("; ")
        ),
        holds: ratio >= 2.0 && worst_corr.is_some_and(|c| c < 0.3),
        figures: json!({"models": figures, "ratio_two_component_to_model3": ratio, "max_abs_corr": worst_corr,
                        "repeats": sizes.calibration_repeats, "poses": sizes.calibration_poses}),
    }
}

/// Claims R6 and R7 and their "holds when" tests (docs/method.md §7) on a
/// [`simulate_laparoscope`] result for `collar-flat` and `collar-bumpy`
/// under models `two-component` and `model-2`, 0–6 obscured, distances
/// 0–30 mm.
pub fn r6_r7(res: &LaparoscopeResult) -> Result<Vec<Claim>, SimError> {
    let missing = |what: String| SimError::InvalidParameter { name: "laparoscope", reason: format!("no row {what}") };
    let rms = |collar: &str, model: &str, k: usize| {
        res.rows
            .iter()
            .find(|r| r.collar == collar && r.model == model && r.obscured == k)
            .map(|r| r.rms_projected_error_mm)
            .ok_or_else(|| missing(format!("{collar}/{model}/{k}")))
    };
    let mut failures = Vec::new();
    let mut table = Vec::new();
    for k in 0..=6 {
        let (fi, bi) = (rms("collar-flat", "model-2", k)?, rms("collar-bumpy", "model-2", k)?);
        let (ft, bt) = (rms("collar-flat", "two-component", k)?, rms("collar-bumpy", "two-component", k)?);
        if (fi - bi).abs() > 0.1 * fi {
            failures.push(format!("independent at {k}: |flat − bumpy| {:.3} > 10 % of {fi:.3}", (fi - bi).abs()));
        }
        if k >= 1 && ft >= bt {
            failures.push(format!("two-component at {k}: flat {ft:.3} not below bumpy {bt:.3}"));
        }
        table.push(json!({"obscured": k, "flat_two_component": ft, "bumpy_two_component": bt,
                          "flat_independent": fi, "bumpy_independent": bi}));
    }
    let gap6 = rms("collar-bumpy", "two-component", 6)? - rms("collar-flat", "two-component", 6)?;
    let (gap_lo, gap_hi) = R6_GAP_MM;
    if !(gap_lo..=gap_hi).contains(&gap6) {
        failures.push(format!("two-component gap at 6 obscured {gap6:.3} mm outside {gap_lo}–{gap_hi} mm"));
    }
    let (f0, i0) = (rms("collar-flat", "two-component", 0)?, rms("collar-flat", "model-2", 0)?);
    if f0 >= i0 {
        failures.push(format!("flat two-component {f0:.3} not below flat independent {i0:.3} at 0"));
    }
    let r6 = Claim {
        id: "R6".into(),
        claim: "laparoscope: under the independent model collar orientation makes no difference; under the \
                two-component model the flat collar beats the bumpy one, by more as IREDs are obscured"
            .into(),
        paper: "Fig. 16: about 2 mm between bumpy and flat at 6 obscured IREDs (two-component)".into(),
        measured: format!(
            "RMS projected target error, two-component flat/bumpy: 0 obscured {:.3}/{:.3} mm, 6 obscured {:.3}/{:.3} \
             mm (gap {gap6:.3} mm); independent (model 2) flat/bumpy at 6: {:.3}/{:.3} mm; {}",
            f0,
            rms("collar-bumpy", "two-component", 0)?,
            rms("collar-flat", "two-component", 6)?,
            rms("collar-bumpy", "two-component", 6)?,
            rms("collar-flat", "model-2", 6)?,
            rms("collar-bumpy", "model-2", 6)?,
            if failures.is_empty() {
                "every condition met".to_string()
            } else {
                format!("fails: {}", failures.join("; "))
            }
        ),
        holds: failures.is_empty(),
        figures: json!({"rows": table, "gap_at_6_mm": gap6, "failures": failures}),
    };
    let sweep = res.distance_sweep.as_ref().ok_or_else(|| missing("distance sweep".into()))?;
    let at = |collar: &str, d: f64| {
        sweep
            .iter()
            .find(|r| r.collar == collar && r.model == "two-component" && r.distance_mm == d)
            .map(|r| r.rms_projected_error_mm)
            .ok_or_else(|| missing(format!("{collar} at {d} mm")))
    };
    let mut points = Vec::new();
    let mut bad = Vec::new();
    let mut crossing = None;
    let (f0, b0) = (at("collar-flat", 0.0)?, at("collar-bumpy", 0.0)?);
    let zero_ok = (f0 - b0).abs() <= R7_ZERO_TOLERANCE * f0;
    for d in (0..=30).map(f64::from) {
        let (f, b) = (at("collar-flat", d)?, at("collar-bumpy", d)?);
        if crossing.is_none() && f < b {
            crossing = Some(d);
        }
        if d >= 10.0 && f >= b {
            bad.push(d);
        }
        points.push(json!({"distance_mm": d, "flat": f, "bumpy": b}));
    }
    let zero = if zero_ok {
        format!("within {:.0} % of flat", R7_ZERO_TOLERANCE * 100.0)
    } else {
        format!("NOT within {:.0} % of flat", R7_ZERO_TOLERANCE * 100.0)
    };
    let r7 = Claim {
        id: "R7".into(),
        claim: "beyond about 10 mm from the collar the flat collar wins".into(),
        paper: "Fig. 17 (5 IREDs seen): the flat collar has the lower error beyond about 10 mm".into(),
        measured: format!(
            "5 IREDs seen, distances along the scope axis from their centroid, two-component: flat/bumpy at 0 mm \
             {f0:.3}/{b0:.3} mm ({zero}), at 10 mm {:.3}/{:.3} mm, at 30 mm {:.3}/{:.3} mm; flat below bumpy from \
             {} on; {}",
            at("collar-flat", 10.0)?,
            at("collar-bumpy", 10.0)?,
            at("collar-flat", 30.0)?,
            at("collar-bumpy", 30.0)?,
            crossing.map_or("no distance".to_string(), |d| format!("{d:.0} mm")),
            if bad.is_empty() {
                "below at every distance ≥ 10 mm".to_string()
            } else {
                format!("not below at {bad:?} mm")
            }
        ),
        holds: bad.is_empty() && zero_ok,
        figures: json!({"points": points, "first_distance_flat_below_mm": crossing, "failing_distances_mm": bad,
                        "within_15_percent_at_0": zero_ok}),
    };
    Ok(vec![r6, r7])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_bodies_load() {
        let c = canonical_body("composite").unwrap();
        assert_eq!(c.markers.len(), 22);
        assert!(c.has_normals() && c.tip.is_some());
        assert_eq!(canonical_body("standard-pointer").unwrap().markers.len(), 6);
        assert!(canonical_body("collar-flat").unwrap().targets.contains_key("target"));
        assert!(canonical_body("nope").is_err());
        assert!(Sizes::new(true).calibration_repeats < Sizes::new(false).calibration_repeats);
    }
}
