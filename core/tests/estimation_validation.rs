//! Validation of the estimation pipeline on simulated data (paper §7.1,
//! Table 4; docs/method.md §7 R2): synthesize a composite pivot session with the
//! reference model, take leave-one-out FLE samples, fit the systematic
//! function, and compare it with the truth.
//!
//! Run with `cargo test -p trackerr-core --release --test estimation_validation -- --nocapture`
//! to see the Table 4 figures.

mod common;

use trackerr_core::Vec3;
use trackerr_core::angles::theta_phi_deg;
use trackerr_core::frames::{MarkerFrames, PoseFrames};
use trackerr_core::loo::{LooSample, leave_one_out};
use trackerr_core::model::{ErrorModel, Systematic, table4_mean_abs};
use trackerr_core::reference_body::{ReferenceBodyOptions, refine_tool};
use trackerr_core::synth::{
    COMPOSITE_SWEEP_FRAMES, DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, DEFAULT_VISIBILITY_CONE_DEG, POINTER_SWEEP_FRAMES,
    pivot_sweep, synthesize_markers,
};
use trackerr_core::systematic_fit::{SystematicFit, fit_paper};
use trackerr_core::tool::Tool;

/// Seed of the validation session (motion phases and marker noise).
const SEED: u64 = 20_120_601;
/// Half range of the Table 4 statistic, degrees (paper §7.1.2).
const TABLE4_HALF_RANGE: f64 = 60.0;

fn composite_sweep(seed: u64) -> (Tool, PoseFrames) {
    let tool = common::body("composite");
    let poses = pivot_sweep(
        &tool.tip.expect("composite has a tip"),
        &Vec3::from(DEFAULT_DIVOT),
        COMPOSITE_SWEEP_FRAMES,
        DEFAULT_FRAME_RATE_HZ,
        seed,
    )
    .unwrap();
    (tool, poses)
}

fn synthesize(tool: &Tool, poses: &PoseFrames, model: &ErrorModel, seed: u64) -> MarkerFrames {
    synthesize_markers(tool, poses, model, Some(DEFAULT_VISIBILITY_CONE_DEG), seed).unwrap()
}

/// Leave-one-out on frames with all 22 markers seen (paper §5.4), then the fit.
fn loo_fit(reference: &[Vec3], tool: &Tool, frames: &MarkerFrames) -> (Vec<LooSample>, SystematicFit) {
    let samples = leave_one_out(reference, &common::normals(tool), frames, true).unwrap();
    let fit = fit_paper(&samples).unwrap();
    (samples, fit)
}

/// The Table 4 statistics of one estimate against the truth.
struct Table4 {
    truth: Vec3,
    estimate: Vec3,
    difference: Vec3,
}

impl Table4 {
    fn new(truth: &Systematic, est: &Systematic, shape: bool, half_range: f64) -> Self {
        let f = |s: &Systematic, t: f64, p: f64| if shape { s.eval_shape(t, p) } else { s.eval_polynomial(t, p) };
        Self {
            truth: table4_mean_abs(|t, p| f(truth, t, p), half_range),
            estimate: table4_mean_abs(|t, p| f(est, t, p), half_range),
            difference: table4_mean_abs(|t, p| f(est, t, p) - f(truth, t, p), half_range),
        }
    }

    /// `100·(est − true)/true` per axis.
    fn percent(&self) -> Vec3 {
        (self.estimate - self.truth).component_div(&self.truth) * 100.0
    }

    fn print(&self, title: &str) {
        let row = |name: &str, v: Vec3| eprintln!("  {name:<26} {:>9.4} {:>9.4} {:>9.4}", v.x, v.y, v.z);
        eprintln!("{title}\n  {:<26} {:>9} {:>9} {:>9}", "", "X (mm)", "Y (mm)", "Z (mm)");
        row("<|f_true|>", self.truth);
        row("<|f_est|>", self.estimate);
        row("<|f_est - f_true|>", self.difference);
        let p = self.percent();
        eprintln!("  {:<26} {:>8.1}% {:>8.1}% {:>8.1}%", "percentage error", p.x, p.y, p.z);
    }
}

fn print_coefficients(title: &str, truth: &Systematic, fit: &SystematicFit) {
    eprintln!("{title} (samples {}, residual RMS {:.4?})", fit.samples, fit.residual_rms.as_slice());
    for (t, term) in truth.terms.iter().enumerate() {
        let c = &fit.systematic.coefficients;
        let s = &fit.standard_errors;
        let label = if term.is_constant() { "  <- not observable" } else { "" };
        eprintln!(
            "  θ^{}φ^{}  x {:>11.3e} ({:>11.3e} ± {:.1e})  y {:>11.3e} ({:>11.3e} ± {:.1e})  z {:>11.3e} ({:>11.3e} ± {:.1e}){label}",
            term.theta,
            term.phi,
            truth.coefficients.x[t],
            c.x[t],
            s.x[t],
            truth.coefficients.y[t],
            c.y[t],
            s.y[t],
            truth.coefficients.z[t],
            c.z[t],
            s.z[t],
        );
    }
}

/// docs/method.md §7 R2 on one composite session: (a) the true (stored)
/// geometry as reference, (b) a reference body refined from the same session.
#[test]
fn r2_leave_one_out_recovers_the_systematic_function() {
    let model = ErrorModel::paper_table3();
    let truth = model.systematic.as_ref().unwrap();
    let (tool, poses) = composite_sweep(SEED);
    let frames = synthesize(&tool, &poses, &model, SEED + 1);

    let (samples, stored) = loo_fit(&tool.positions(), &tool, &frames);
    let refined_body = refine_tool(&tool, &frames, ReferenceBodyOptions::default()).unwrap();
    let (_, refined) = loo_fit(&refined_body.positions, &tool, &frames);
    eprintln!(
        "composite session: {} frames, {} LOO samples from frames with all 22 seen; refined body: {} iterations, max change {:.2e} mm",
        frames.len(),
        samples.len(),
        refined_body.iterations,
        refined_body.max_change_mm
    );
    print_coefficients("stored geometry fit", truth, &stored);
    print_coefficients("refined body fit", truth, &refined);

    let stored_full = Table4::new(truth, &stored.systematic, false, TABLE4_HALF_RANGE);
    let stored_shape = Table4::new(truth, &stored.systematic, true, TABLE4_HALF_RANGE);
    let refined_full = Table4::new(truth, &refined.systematic, false, TABLE4_HALF_RANGE);
    let refined_shape = Table4::new(truth, &refined.systematic, true, TABLE4_HALF_RANGE);
    stored_full.print("Table 4, stored (true) geometry, f with its constant, θ, φ ∈ ±60°");
    stored_shape.print("Table 4, stored (true) geometry, shape (no constant), θ, φ ∈ ±60°");
    refined_full.print("Table 4, refined body, f with its constant, θ, φ ∈ ±60°");
    refined_shape.print("Table 4, refined body, shape (no constant), θ, φ ∈ ±60°");
    let close = Table4::new(truth, &stored.systematic, true, 45.0);
    close.print("stored geometry, shape, θ, φ ∈ ±45°");

    // R2 "holds when", stored geometry: mean |f| per axis within 15 % of the truth.
    // Checked on f with its constant (as Table 4 prints it) and on the shape.
    for (what, t) in [("f", &stored_full), ("shape", &stored_shape)] {
        let p = t.percent();
        assert!(p.iter().all(|v| v.abs() <= 15.0), "stored geometry, {what}: {p:?} % not within 15 %");
    }
    // R2, refined body: X and Z underestimated by 5–40 %.
    for (what, t) in [("f", &refined_full), ("shape", &refined_shape)] {
        let p = t.percent();
        for (axis, v) in [("X", p.x), ("Z", p.z)] {
            assert!(
                (-40.0..=-5.0).contains(&v),
                "refined body, {what}, {axis}: {v:.1} % not an underestimate of 5–40 %"
            );
        }
    }
    // "With the true geometry the systematic function is recovered closely":
    // mean |Δ shape| over ±45° relative to mean |shape|. The bounds come from
    // the measurement: the noise-free session gives X 0.10, Y 0.43, Z 0.11
    // (all of it the TRE_sys bias of eq. 13, mostly in the linear terms), eight
    // noisy seeds at most X 0.15, Y 0.43, Z 0.15, all axes together 0.18.
    let rel = close.difference.component_div(&close.truth);
    let total = close.difference.sum() / close.truth.sum();
    eprintln!("±45° relative shape difference {:.3?}, all axes {total:.3}", rel.as_slice());
    assert!(rel.x <= 0.25 && rel.z <= 0.25 && rel.y <= 0.6 && total <= 0.25, "{rel:?}, {total}");
}

/// Noise-free (systematic part only). (a) The gold-standard FLE of paper
/// eq. 10, `x_m − x_true` with θ, φ of the true pose, is exactly `f` inside
/// the domain (docs/method.md §4), so the fit on those samples recovers all ten coefficients, the constant included, to 1e-6
/// relative — the invariant of synthesizer, angles and fit together.
/// (b) A constant systematic error is invisible to leave-one-out (docs/method.md
/// §4): every LOO error vanishes. (c) The leave-one-out fit with the true
/// geometry does NOT recover the shape coefficients to 1e-6: the LOO error is
/// `f_i − TRE_sys,i` (paper eq. 13), and TRE_sys is neither zero nor a function
/// of θ, φ alone; its size is printed and bounded.
#[test]
fn noise_free_invariants() {
    let mut model = ErrorModel::paper_table3();
    model.random = None;
    let truth = model.systematic.clone().unwrap();
    let (tool, poses) = composite_sweep(SEED);
    let frames = synthesize(&tool, &poses, &model, SEED + 1);

    // (a) eq. 10 samples.
    let (mut angles, mut errors) = (Vec::new(), Vec::new());
    for (j, pose) in poses.poses.iter().enumerate() {
        let (xs, seen) = frames.frame(j);
        for (i, m) in tool.markers.iter().enumerate().filter(|(i, _)| seen[*i]) {
            // Beyond the domain the synthesized error is the clamped f, not the cubic.
            let (theta, phi) = theta_phi_deg(&pose.rotate(&m.normal.unwrap()));
            if truth.domain.contains(theta, phi) {
                angles.push((theta, phi));
                errors.push(xs[i] - pose.apply(&m.position));
            }
        }
    }
    let gold = trackerr_core::systematic_fit::fit_points(&angles, &errors, &truth.terms, None).unwrap();
    for k in 0..3 {
        for (t, (a, b)) in gold.systematic.coefficients.axis(k).iter().zip(truth.coefficients.axis(k)).enumerate() {
            assert!((a - b).abs() <= 1e-6 * b.abs(), "axis {k} term {t}: {a} vs {b}");
        }
    }

    // (b) constant only.
    let mut constant = model.clone();
    let s = constant.systematic.as_mut().unwrap();
    for k in [&mut s.coefficients.x, &mut s.coefficients.y, &mut s.coefficients.z] {
        for (c, term) in k.iter_mut().zip(&truth.terms) {
            if !term.is_constant() {
                *c = 0.0;
            }
        }
    }
    let shifted = synthesize(&tool, &poses, &constant, SEED + 1);
    let loo = leave_one_out(&tool.positions(), &common::normals(&tool), &shifted, false).unwrap();
    let worst = loo.iter().map(|s| s.error.norm()).fold(0.0, f64::max);
    assert!(!loo.is_empty() && worst < 1e-9, "constant FLE leaks into LOO errors: {worst:e} mm");

    // (c) the leave-one-out fit: biased by TRE_sys.
    let (_, fit) = loo_fit(&tool.positions(), &tool, &frames);
    print_coefficients("noise-free leave-one-out fit, stored geometry", &truth, &fit);
    let mut worst_rel: f64 = 0.0;
    for k in 0..3 {
        for (t, (a, b)) in fit.systematic.coefficients.axis(k).iter().zip(truth.coefficients.axis(k)).enumerate() {
            if !truth.terms[t].is_constant() {
                worst_rel = worst_rel.max((a - b).abs() / b.abs());
            }
        }
    }
    let shape = Table4::new(&truth, &fit.systematic, true, 45.0);
    shape.print("noise-free leave-one-out fit, shape, θ, φ ∈ ±45°");
    eprintln!("worst relative shape-coefficient error (LOO, noise-free): {worst_rel:.3}");
    let rel = shape.difference.component_div(&shape.truth);
    assert!(rel.x <= 0.2 && rel.z <= 0.2 && rel.y <= 0.6, "TRE_sys bias larger than measured: {rel:?}");
}

/// Same seed → bitwise identical frames; another seed → different ones.
#[test]
fn synthesis_is_reproducible() {
    let model = ErrorModel::paper_table3();
    let (tool, poses) = composite_sweep(7);
    let a = synthesize(&tool, &poses, &model, 8);
    let b = synthesize(&tool, &composite_sweep(7).1, &model, 8);
    let bits = |m: &MarkerFrames| m.positions.iter().flat_map(|v| v.iter().map(|c| c.to_bits())).collect::<Vec<u64>>();
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.seen, b.seen);
    assert_eq!(a.times, b.times);
    let c = synthesize(&tool, &poses, &model, 9);
    assert_ne!(bits(&a), bits(&c));
    let d = synthesize(&tool, &composite_sweep(6).1, &model, 8);
    assert_ne!(bits(&a), bits(&d));
}

/// The pointer's pivot sweep spreads φ ≈ −18 ± 23° and θ ≈ −4 ± 22°
/// (docs/method.md §5, paper Table 1): mean within ±5°, sd within ±6°.
#[test]
fn pointer_sweep_angle_statistics() {
    let tool = common::body("standard-pointer");
    let poses =
        pivot_sweep(&tool.tip.unwrap(), &Vec3::from(DEFAULT_DIVOT), POINTER_SWEEP_FRAMES, DEFAULT_FRAME_RATE_HZ, SEED)
            .unwrap();
    let normal = tool.markers[0].normal.unwrap();
    let (theta, phi): (Vec<f64>, Vec<f64>) = poses.poses.iter().map(|p| theta_phi_deg(&p.rotate(&normal))).unzip();
    let stats = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt())
    };
    let ((mt, st), (mp, sp)) = (stats(&theta), stats(&phi));
    eprintln!("pointer sweep: θ = {mt:.1} ± {st:.1}°, φ = {mp:.1} ± {sp:.1}°");
    assert!((mt + 4.0).abs() <= 5.0 && (st - 22.0).abs() <= 6.0, "θ = {mt} ± {st}");
    assert!((mp + 18.0).abs() <= 5.0 && (sp - 23.0).abs() <= 6.0, "φ = {mp} ± {sp}");
}
