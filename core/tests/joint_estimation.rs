//! Joint estimation of body, poses and systematic function
//! (`trackerr_core::joint`) against the paper's method (leave-one-out +
//! linear fit, docs/method.md §3.5–3.6) with the true geometry and with a
//! reference body refined from the same session (§3.2, §7 note on R2).
//!
//! Sessions: the reference model `paper-table3` (systematic + random, its
//! domain widened so that the truth is the cubic at every seen angle) on the
//! canonical composite body (22 active markers), pivot sweep of 5530 frames,
//! 70° visibility cone (docs/method.md §5). The nominal geometry is off by up
//! to 2 mm per marker. Figure: Table 4's statistic
//! `100 · mean|f_shape,est − f_shape,true| / mean|f_shape,true|` over
//! θ, φ ∈ ±45°, per tracker axis.
//!
//! The criterion is applied to the mean over the sessions, because the joint
//! X (and Y) figure is variance-limited: the function "each marker displaced
//! along its own normal", `f = d · R n`, is exactly absorbed by the body, and
//! its cubic approximation (X ∝ θ, Y ∝ φ, Z ∝ θ² + φ²) keeps only ~0.3 % of
//! its information once the body is free (docs/joint-estimation.md). Per
//! session the X figure scatters by several percentage points; Z does not.

mod common;

use std::time::Instant;
use trackerr_core::Vec3;
use trackerr_core::joint::{JointOptions, fit_joint};
use trackerr_core::loo::leave_one_out;
use trackerr_core::model::{Domain, ErrorModel, Systematic, table4_mean_abs};
use trackerr_core::reference_body::{ReferenceBodyOptions, refine_reference_body};
use trackerr_core::registration::register;
use trackerr_core::synth::{
    COMPOSITE_SWEEP_FRAMES, DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, DEFAULT_VISIBILITY_CONE_DEG, pivot_sweep,
    synthesize_markers,
};
use trackerr_core::systematic_fit::fit_paper;

const SESSIONS: [u64; 6] = [1, 2, 3, 4, 5, 6];

/// The reference model with its domain widened to ±90°. `Systematic::eval`
/// clamps θ, φ to the domain (±60° in the shipped model), and the 70° cone
/// lets the sweep reach beyond 60°, where a clamped truth is no longer the
/// cubic. Widened, the synthesis evaluates the cubic itself at every angle a
/// seen marker has, so the truth stays in the fitted family, which is what
/// this test is about (out-of-family truths: `joint_fairness.rs`).
fn in_family_model() -> ErrorModel {
    let mut model = ErrorModel::paper_table3();
    model.systematic.as_mut().unwrap().domain = Domain { theta: [-90.0, 90.0], phi: [-90.0, 90.0] };
    model
}

/// Table 4 statistic on the shape (constant dropped), θ, φ ∈ ±45°, percent.
fn percent(est: &Systematic, truth: &Systematic) -> Vec3 {
    let d = table4_mean_abs(|t, p| est.eval_shape(t, p) - truth.eval_shape(t, p), 45.0);
    let m = table4_mean_abs(|t, p| truth.eval_shape(t, p), 45.0);
    d.component_div(&m) * 100.0
}

struct Figures {
    paper_true: Vec3,
    paper_refined: Vec3,
    joint: Vec3,
}

fn session(seed: u64) -> Figures {
    let tool = common::body("composite");
    let normals = common::normals(&tool);
    let truth_body = tool.positions();
    let model = in_family_model();
    let truth = model.systematic.clone().unwrap();
    let tip = tool.tip.unwrap();
    let poses =
        pivot_sweep(&tip, &Vec3::from(DEFAULT_DIVOT), COMPOSITE_SWEEP_FRAMES, DEFAULT_FRAME_RATE_HZ, seed).unwrap();
    let frames = synthesize_markers(&tool, &poses, &model, Some(DEFAULT_VISIBILITY_CONE_DEG), seed).unwrap();
    let nominal = common::perturbed(&truth_body, 2.0, 100 + seed);

    // The paper's method handed the true geometry.
    let samples = leave_one_out(&truth_body, &normals, &frames, true).unwrap();
    let paper_true = percent(&fit_paper(&samples).unwrap().systematic, &truth);

    // The paper's method with a body refined from the same session.
    let refined = refine_reference_body(&nominal, &frames, ReferenceBodyOptions::default()).unwrap();
    let samples = leave_one_out(&refined.positions, &normals, &frames, true).unwrap();
    let paper_refined = percent(&fit_paper(&samples).unwrap().systematic, &truth);

    // Joint estimation from the wrong nominal.
    let started = Instant::now();
    let fit = fit_joint(&nominal, &normals, &frames, &JointOptions::default()).unwrap();
    let elapsed = started.elapsed();
    assert!(fit.converged, "session {seed}: not converged after {} iterations", fit.iterations);
    assert_eq!(fit.frames_used.len(), COMPOSITE_SWEEP_FRAMES);
    assert!(fit.systematic.coefficients.x.iter().chain(&fit.systematic.coefficients.z).all(|c| c.is_finite()));
    let joint = percent(&fit.systematic, &truth);

    // Frame errors: the nominal's and the fitted body's orientation against
    // the true frame (the one the normals are given in), and the body's
    // shape error once registered onto the truth.
    let angle = |r: &trackerr_core::Mat3| ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    let nominal_frame_error = angle(&register(&nominal, &truth_body).unwrap().rotation);
    let to_truth = register(&fit.body, &truth_body).unwrap();
    let fit_frame_error = angle(&to_truth.rotation);
    let body_error = fit.body.iter().zip(&truth_body).map(|(p, q)| (to_truth.apply(p) - q).norm()).fold(0.0, f64::max);
    println!(
        "session {seed}: percent error of f's shape (X, Y, Z)\n  paper, true geometry:  {:6.1} {:6.1} {:6.1}\n  paper, refined body:   {:6.1} {:6.1} {:6.1}\n  joint, from nominal:   {:6.1} {:6.1} {:6.1}",
        paper_true.x,
        paper_true.y,
        paper_true.z,
        paper_refined.x,
        paper_refined.y,
        paper_refined.z,
        joint.x,
        joint.y,
        joint.z
    );
    println!(
        "  joint: {:.2?}, {} iterations, {} samples, residual rms {:.4?} mm, body shape error {:.4} mm (nominal {:.2} mm), frame error {:.3}° (nominal's {:.3}°), weakest retained fraction {:.4}",
        elapsed,
        fit.iterations,
        fit.samples,
        fit.residual_rms.as_slice(),
        body_error,
        nominal.iter().zip(&truth_body).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max),
        fit_frame_error,
        nominal_frame_error,
        fit.information.retained.first().copied().unwrap_or(1.0),
    );
    Figures { paper_true, paper_refined, joint }
}

#[test]
fn joint_estimation_recovers_the_shape_from_a_wrong_nominal() {
    let figures: Vec<Figures> = SESSIONS.iter().map(|&s| session(s)).collect();
    let n = figures.len() as f64;
    let mean = |get: fn(&Figures) -> Vec3| figures.iter().map(get).sum::<Vec3>() / n;
    let (paper_true, paper_refined, joint) = (mean(|f| f.paper_true), mean(|f| f.paper_refined), mean(|f| f.joint));
    let bound = paper_true * 1.3 + Vec3::repeat(2.0);
    println!(
        "mean over {} sessions (X, Y, Z):\n  paper, true geometry:  {:6.1} {:6.1} {:6.1}\n  paper, refined body:   {:6.1} {:6.1} {:6.1}\n  joint, from nominal:   {:6.1} {:6.1} {:6.1}\n  bound 1.3·true + 2:    {:6.1} {:6.1} {:6.1}",
        figures.len(),
        paper_true.x,
        paper_true.y,
        paper_true.z,
        paper_refined.x,
        paper_refined.y,
        paper_refined.z,
        joint.x,
        joint.y,
        joint.z,
        bound.x,
        bound.y,
        bound.z
    );
    let per_session_x = figures.iter().filter(|f| f.joint.x <= 1.3 * f.paper_true.x + 2.0).count();
    println!("  sessions within the bound on X individually: {per_session_x} of {}", figures.len());
    // The goal, on X and Z.
    assert!(joint.x <= bound.x, "X: joint {:.1} % > {:.1} %", joint.x, bound.x);
    assert!(joint.z <= bound.z, "Z: joint {:.1} % > {:.1} %", joint.z, bound.z);
    // Z holds in every session.
    for f in &figures {
        assert!(f.joint.z <= 1.3 * f.paper_true.z + 2.0, "Z in one session: {:.1} %", f.joint.z);
    }
    // The paper's method with a refined body is several times worse.
    assert!(paper_refined.x >= 2.5 * joint.x, "X: refined {:.1} % vs joint {:.1} %", paper_refined.x, joint.x);
    assert!(paper_refined.z >= 2.5 * joint.z, "Z: refined {:.1} % vs joint {:.1} %", paper_refined.z, joint.z);
}
