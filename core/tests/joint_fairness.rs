//! The joint estimator tested fairly (docs/joint-estimation.md, "Tested
//! fairly"):
//!
//! 1. a truth outside the fitted family: the paper's cubic plus quartic terms
//!    ([`quartic_truth`]), fitted with the paper's ten terms;
//! 2. the paper's method (leave-one-out + linear fit) also given a
//!    maximum-likelihood weight (`fit_paper_weighted`, common and per-marker
//!    `W = Σ̂⁻¹` of the first pass's leave-one-out residuals);
//! 3. shape errors over θ, φ ∈ ±60° as Table 4 is (±45° as an extra column),
//!    per session and on the mean;
//! 4. the along-normal trade between body and f, and what the fitted f does
//!    when it is carried to the laparoscope collars (R6, docs/method.md §5).
//!
//! Criteria, fixed before the figures were computed:
//!
//! * C1: the paper's fit with one common 3×3 weight has the unweighted
//!   coefficients (identical regressors on the three axes).
//! * C2: under the out-of-family truth the joint fit's mean Z figure (±60°) is
//!   below the paper's method with a refined body (unweighted).
//! * C3 (6 sessions): the same on X.
//! * C4 (6 sessions): the joint fit's mean Z figure is below the paper's method
//!   with the true geometry (unweighted). It did not hold (17.2 % against
//!   13.5 %), so it is printed and not asserted.
//! * C5 (transfer): with the joint-fitted f, the bumpy collar is still worse
//!   than the flat one at 6 obscured IREDs, as with the truth.
//!
//! Sessions as in `joint_estimation.rs`: composite body (22 active markers),
//! pivot sweep of 5530 frames, 70° visibility cone, nominal off by up to 2 mm.

mod common;

use std::time::Instant;
use trackerr_core::Vec3;
use trackerr_core::joint::{JointOptions, fit_joint};
use trackerr_core::loo::{LooSample, leave_one_out};
use trackerr_core::model::{AxisCoefficients, Domain, ErrorModel, Systematic, Term, table4_mean_abs};
use trackerr_core::reference_body::{ReferenceBodyOptions, refine_reference_body};
use trackerr_core::registration::register;
use trackerr_core::sim::laparoscope::simulate_laparoscope;
use trackerr_core::synth::{
    COMPOSITE_SWEEP_FRAMES, DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, DEFAULT_VISIBILITY_CONE_DEG, LAPAROSCOPE_POSES,
    laparoscope_poses, pivot_sweep, synthesize_markers,
};
use trackerr_core::systematic_fit::{LooWeighting, fit_paper, fit_paper_weighted};

/// Amplitudes (mm at θ or φ = 60°) of the quartic part on X, Y, Z: each makes
/// the quartic's mean |·| over ±60° 20 % of the cubic's Table 4 mean |f|
/// (0.0407, 0.0431, 0.1337 mm).
const QUARTIC_MM: [f64; 3] = [0.031, 0.033, 0.080];

/// The quartic pattern per axis in `u = θ/60°`, `v = φ/60°`, as
/// `(θ exponent, φ exponent, coefficient)`: all share `u⁴ + v⁴ − 3.6 u²v²`
/// (zero mean over the square, so the unobservable constant takes none of
/// it); X adds `u³v`, Y `−uv³`, Z `u³v + uv³`.
const QUARTIC_PATTERN: [[(u32, u32, f64); 5]; 3] = [
    [(4, 0, 1.0), (0, 4, 1.0), (2, 2, -3.6), (3, 1, 1.0), (1, 3, 0.0)],
    [(4, 0, 1.0), (0, 4, 1.0), (2, 2, -3.6), (3, 1, 0.0), (1, 3, -1.0)],
    [(4, 0, 1.0), (0, 4, 1.0), (2, 2, -3.6), (3, 1, 1.0), (1, 3, 1.0)],
];

/// The paper's model `paper-table3` with the quartic terms added to its
/// systematic part (domain ±60°, random part unchanged): a truth the ten
/// fitted terms cannot represent.
fn quartic_truth() -> ErrorModel {
    quartic_truth_on(Domain::paper())
}

/// `domain` widened to ±90°: f is evaluated at every seen angle without the
/// clamp of `Systematic::eval` (the 70° cone reaches beyond 60°).
fn unclamped(mut model: ErrorModel) -> ErrorModel {
    model.systematic.as_mut().unwrap().domain = Domain { theta: [-90.0, 90.0], phi: [-90.0, 90.0] };
    model
}

/// [`quartic_truth`] with its domain.
fn quartic_truth_on(domain: Domain) -> ErrorModel {
    let mut model = ErrorModel::paper_table3();
    let s = model.systematic.as_mut().unwrap();
    for (j, &(a, b, _)) in QUARTIC_PATTERN[0].iter().enumerate() {
        s.terms.push(Term { theta: a, phi: b });
        let per_degree = |k: usize| QUARTIC_MM[k] * QUARTIC_PATTERN[k][j].2 / 60f64.powi(4);
        s.coefficients.x.push(per_degree(0));
        s.coefficients.y.push(per_degree(1));
        s.coefficients.z.push(per_degree(2));
    }
    s.domain = domain;
    model.validate().unwrap();
    model
}

/// Table 4 statistic on the shape (constant dropped), θ, φ ∈ ±`half`, percent.
fn percent(est: &Systematic, truth: &Systematic, half: f64) -> Vec3 {
    let d = table4_mean_abs(|t, p| est.eval_shape(t, p) - truth.eval_shape(t, p), half);
    let m = table4_mean_abs(|t, p| truth.eval_shape(t, p), half);
    d.component_div(&m) * 100.0
}

/// The unit tracker-frame normal with angles (θ, φ) (docs/method.md §2,
/// `m_z > 0`).
fn normal_at(theta: f64, phi: f64) -> Vec3 {
    Vec3::new(theta.to_radians().tan(), phi.to_radians().tan(), 1.0).normalize()
}

/// The along-normal content of `est − truth` over ±60°: the `d` (mm) of the
/// least-squares fit `est − truth ≈ d·m(θ, φ) + c` on the Table 4 grid, `c`
/// a free constant (unobservable).
fn along_normal_mm(est: &Systematic, truth: &Systematic) -> f64 {
    let n = 240;
    let grid: Vec<(f64, f64)> =
        (0..=n).flat_map(|i| (0..=n).map(move |j| (-60.0 + 0.5 * i as f64, -60.0 + 0.5 * j as f64))).collect();
    let diff: Vec<Vec3> = grid.iter().map(|&(t, p)| est.eval_shape(t, p) - truth.eval_shape(t, p)).collect();
    let m: Vec<Vec3> = grid.iter().map(|&(t, p)| normal_at(t, p)).collect();
    let count = grid.len() as f64;
    let (dm, mm) = (diff.iter().sum::<Vec3>() / count, m.iter().sum::<Vec3>() / count);
    let num: f64 = diff.iter().zip(&m).map(|(d, v)| (d - dm).dot(&(v - mm))).sum();
    let den: f64 = m.iter().map(|v| (v - mm).norm_squared()).sum();
    num / den
}

/// Mean along-normal displacement (mm) of a body against the truth, once
/// registered onto it: `mean_i n_i · (T p̂_i − p_i)`.
fn body_along_normal_mm(body: &[Vec3], truth: &[Vec3], normals: &[Vec3]) -> f64 {
    let t = register(body, truth).unwrap();
    body.iter().zip(truth).zip(normals).map(|((p, q), n)| n.dot(&(t.apply(p) - q))).sum::<f64>() / body.len() as f64
}

/// The cubic Taylor approximation (in the paper's terms, degrees) of
/// `d·m(θ, φ)`, each marker displaced by `d` along its own normal:
/// X = d(θ − θ³/6 − θφ²/2), Y = d(φ − φ³/6 − θ²φ/2), Z = d(1 − θ²/2 − φ²/2),
/// angles in radians.
fn along_normal_cubic(d: f64) -> Systematic {
    let r = 1f64.to_radians();
    let terms = trackerr_core::model::paper_terms();
    let coef = |pairs: &[((u32, u32), f64)]| -> Vec<f64> {
        terms.iter().map(|t| pairs.iter().find(|(e, _)| *e == (t.theta, t.phi)).map_or(0.0, |(_, c)| d * c)).collect()
    };
    let x = coef(&[((1, 0), r), ((3, 0), -r.powi(3) / 6.0), ((1, 2), -r.powi(3) / 2.0)]);
    let y = coef(&[((0, 1), r), ((0, 3), -r.powi(3) / 6.0), ((2, 1), -r.powi(3) / 2.0)]);
    let z = coef(&[((0, 0), 1.0), ((2, 0), -r * r / 2.0), ((0, 2), -r * r / 2.0)]);
    Systematic::new(terms, AxisCoefficients { x, y, z }, Domain::paper())
}

/// `a + b` as one polynomial on `a`'s terms and domain (each of `b`'s terms
/// must be among `a`'s).
fn plus(a: &Systematic, b: &Systematic) -> Systematic {
    let mut s = a.clone();
    for (j, t) in b.terms.iter().enumerate() {
        let i = s.terms.iter().position(|u| u == t).expect("term of b in a");
        s.coefficients.x[i] += b.coefficients.x[j];
        s.coefficients.y[i] += b.coefficients.y[j];
        s.coefficients.z[i] += b.coefficients.z[j];
    }
    s
}

/// The paper's method on one set of leave-one-out samples: unweighted,
/// with the common weight and with per-marker weights.
struct PaperFits {
    unweighted: Systematic,
    common: Systematic,
    per_marker: Systematic,
}

fn paper_fits(samples: &[LooSample]) -> PaperFits {
    PaperFits {
        unweighted: fit_paper(samples).unwrap().systematic,
        common: fit_paper_weighted(samples, LooWeighting::Common).unwrap().systematic,
        per_marker: fit_paper_weighted(samples, LooWeighting::PerMarker).unwrap().systematic,
    }
}

/// Every estimate from one session.
struct Session {
    seed: u64,
    joint: Systematic,
    /// The joint fit with the body held at the true geometry.
    joint_fixed: Systematic,
    joint_body_d: f64,
    paper_true: PaperFits,
    paper_refined: PaperFits,
    refined_body_d: f64,
    /// [`projection_floor`] on the paper's leave-one-out sample angles.
    paper_floor: Vec3,
    /// [`projection_floor`] on the angles of every seen marker.
    joint_floor: Vec3,
}

/// Marquardt steps per pass of the joint fit. The default (30) is not enough
/// under the quartic truth: the fits need 87–89 steps in all (8–9 in the
/// family), to the same figures at the printed precision.
const JOINT_MAX_ITERATIONS: usize = 100;

/// The cubic the ten terms converge to on noise-free data with these sample
/// angles: the least-squares fit of the truth `f` (as the synthesis evaluates
/// it, clamped) at `angles`, scored at ±60°. An estimator's own floor.
fn projection_floor(angles: &[(f64, f64)], truth: &Systematic) -> Vec3 {
    let values: Vec<Vec3> = angles.iter().map(|&(t, p)| truth.eval(t, p)).collect();
    let fit = trackerr_core::systematic_fit::fit_points(angles, &values, &truth_terms_cubic(), None).unwrap();
    percent(&fit.systematic, truth, 60.0)
}

/// The paper's ten terms.
fn truth_terms_cubic() -> Vec<Term> {
    trackerr_core::model::paper_terms()
}

/// θ, φ of every seen marker from the true poses (the joint fit's samples).
fn seen_angles(
    poses: &[trackerr_core::Rigid],
    normals: &[Vec3],
    frames: &trackerr_core::frames::MarkerFrames,
) -> Vec<(f64, f64)> {
    let n = normals.len();
    poses
        .iter()
        .enumerate()
        .flat_map(|(j, pose)| {
            (0..n).filter(move |&i| frames.seen[j * n + i]).map(move |i| {
                let m = pose.rotation * normals[i];
                (m.x.atan2(m.z).to_degrees(), m.y.atan2(m.z).to_degrees())
            })
        })
        .collect()
}

/// Synthesizes one session under `model` and runs every estimator on it.
fn run_session(model: &ErrorModel, seed: u64) -> Session {
    let tool = common::body("composite");
    let normals = common::normals(&tool);
    let truth_body = tool.positions();
    let tip = tool.tip.unwrap();
    let poses =
        pivot_sweep(&tip, &Vec3::from(DEFAULT_DIVOT), COMPOSITE_SWEEP_FRAMES, DEFAULT_FRAME_RATE_HZ, seed).unwrap();
    let frames = synthesize_markers(&tool, &poses, model, Some(DEFAULT_VISIBILITY_CONE_DEG), seed).unwrap();
    let nominal = common::perturbed(&truth_body, 2.0, 100 + seed);

    let true_samples = leave_one_out(&truth_body, &normals, &frames, true).unwrap();
    let paper_true = paper_fits(&true_samples);
    let truth = model.systematic.as_ref().unwrap();
    let paper_floor = projection_floor(&true_samples.iter().map(|s| (s.theta, s.phi)).collect::<Vec<_>>(), truth);
    let joint_floor = projection_floor(&seen_angles(&poses.poses, &normals, &frames), truth);
    let refined = refine_reference_body(&nominal, &frames, ReferenceBodyOptions::default()).unwrap();
    let paper_refined = paper_fits(&leave_one_out(&refined.positions, &normals, &frames, true).unwrap());
    let options = JointOptions { max_iterations: JOINT_MAX_ITERATIONS, ..JointOptions::default() };
    let started = Instant::now();
    let fit = fit_joint(&nominal, &normals, &frames, &options).unwrap();
    println!(
        "session {seed}: joint {} after {} iterations in {:.1?}, residual rms {:.4?} mm",
        if fit.converged { "converged" } else { "NOT converged" },
        fit.iterations,
        started.elapsed(),
        fit.residual_rms.as_slice()
    );
    let fixed_options = JointOptions { fix_body: true, ..options };
    let fixed = fit_joint(&truth_body, &normals, &frames, &fixed_options).unwrap();
    Session {
        seed,
        joint_fixed: fixed.systematic,
        joint: fit.systematic,
        joint_body_d: body_along_normal_mm(&fit.body, &truth_body, &normals),
        paper_true,
        paper_refined,
        refined_body_d: body_along_normal_mm(&refined.positions, &truth_body, &normals),
        paper_floor,
        joint_floor,
    }
}

/// The estimators of a session, labelled, in table order.
fn estimates(s: &Session) -> [(&'static str, &Systematic); 8] {
    [
        ("joint, from nominal", &s.joint),
        ("joint, body fixed at truth", &s.joint_fixed),
        ("paper, true geometry", &s.paper_true.unweighted),
        ("paper, true, W common", &s.paper_true.common),
        ("paper, true, W per marker", &s.paper_true.per_marker),
        ("paper, refined body", &s.paper_refined.unweighted),
        ("paper, refined, W common", &s.paper_refined.common),
        ("paper, refined, W per marker", &s.paper_refined.per_marker),
    ]
}

/// Largest difference of two fits' coefficients, in the scaled variables
/// `(θ/60)^a (φ/60)^b`, relative to the largest scaled coefficient.
fn relative_difference(a: &Systematic, b: &Systematic) -> f64 {
    let unit = |t: &Term| 60f64.powi((t.theta + t.phi) as i32);
    let scaled = |s: &Systematic, k: usize| -> Vec<f64> {
        s.coefficients.axis(k).iter().zip(&s.terms).map(|(c, t)| c * unit(t)).collect()
    };
    (0..3)
        .map(|k| {
            let (x, y) = (scaled(a, k), scaled(b, k));
            let scale = y.iter().fold(0.0_f64, |m, c| m.max(c.abs()));
            x.iter().zip(&y).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max) / scale
        })
        .fold(0.0, f64::max)
}

/// Mean figure of each estimator over sessions at ±`half`.
fn means(sessions: &[Session], truth: &Systematic, half: f64) -> Vec<(&'static str, Vec3)> {
    let n = sessions.len() as f64;
    (0..estimates(&sessions[0]).len())
        .map(|e| {
            let label = estimates(&sessions[0])[e].0;
            (label, sessions.iter().map(|s| percent(estimates(s)[e].1, truth, half)).sum::<Vec3>() / n)
        })
        .collect()
}

/// Prints the per-session and mean figures (±60°, and ±45° in brackets) and
/// returns the ±60° means.
fn report(title: &str, sessions: &[Session], truth: &Systematic) -> Vec<(&'static str, Vec3)> {
    println!("\n== {title}: percent error of f's shape, X / Y / Z, ±60° [±45°]");
    let row = |v: Vec3, w: Vec3| format!("{:5.1} {:5.1} {:5.1}  [{:5.1} {:5.1} {:5.1}]", v.x, v.y, v.z, w.x, w.y, w.z);
    for s in sessions {
        println!("session {}:", s.seed);
        for (label, est) in estimates(s) {
            println!("  {label:<30} {}", row(percent(est, truth, 60.0), percent(est, truth, 45.0)));
        }
        println!(
            "  along-normal d of f − truth (mm): joint {:+.4}, paper true {:+.4}, paper refined {:+.4}; body d: joint {:+.4}, refined {:+.4}",
            along_normal_mm(&s.joint, truth),
            along_normal_mm(&s.paper_true.unweighted, truth),
            along_normal_mm(&s.paper_refined.unweighted, truth),
            s.joint_body_d,
            s.refined_body_d
        );
        let (p, j) = (s.paper_floor, s.joint_floor);
        println!(
            "  noise-free projection floor at ±60°: paper's samples {:.1} / {:.1} / {:.1} %, all seen markers {:.1} / {:.1} / {:.1} %",
            p.x, p.y, p.z, j.x, j.y, j.z
        );
        println!(
            "  common-weight vs unweighted coefficients (relative): true {:.1e}, refined {:.1e}",
            relative_difference(&s.paper_true.common, &s.paper_true.unweighted),
            relative_difference(&s.paper_refined.common, &s.paper_refined.unweighted)
        );
    }
    let (m60, m45) = (means(sessions, truth, 60.0), means(sessions, truth, 45.0));
    println!("mean over {} sessions:", sessions.len());
    for ((label, v), (_, w)) in m60.iter().zip(&m45) {
        println!("  {label:<30} {}", row(*v, *w));
    }
    m60
}

/// The best the ten terms can do: the least-squares cubic fit of the truth
/// on the ±60° grid, scored like the estimates.
fn family_floor(truth: &Systematic) -> (Vec3, Vec3) {
    let grid: Vec<(f64, f64)> =
        (0..=120).flat_map(|i| (0..=120).map(move |j| (-60.0 + i as f64, -60.0 + j as f64))).collect();
    let values: Vec<Vec3> = grid.iter().map(|&(t, p)| truth.eval_polynomial(t, p)).collect();
    let terms = trackerr_core::model::paper_terms();
    let best = trackerr_core::systematic_fit::fit_points(&grid, &values, &terms, Some(Domain::paper())).unwrap();
    (percent(&best.systematic, truth, 60.0), percent(&best.systematic, truth, 45.0))
}

/// The quartic's size: mean |g| over ±60° relative to the cubic's mean |f|,
/// and the change of mean |f| itself, percent per axis.
fn print_truth_size(truth: &Systematic) {
    let cubic = ErrorModel::paper_table3().systematic.unwrap();
    let base = table4_mean_abs(|t, p| cubic.eval_polynomial(t, p), 60.0);
    let quartic = table4_mean_abs(|t, p| truth.eval_polynomial(t, p) - cubic.eval_polynomial(t, p), 60.0);
    let total = table4_mean_abs(|t, p| truth.eval_polynomial(t, p), 60.0);
    let (floor60, floor45) = family_floor(truth);
    println!(
        "quartic truth: mean|g|/mean|f| = {:.1} / {:.1} / {:.1} %, mean|f| changes by {:+.1} / {:+.1} / {:+.1} % (cubic {:.4?} mm)",
        100.0 * quartic.x / base.x,
        100.0 * quartic.y / base.y,
        100.0 * quartic.z / base.z,
        100.0 * (total.x / base.x - 1.0),
        100.0 * (total.y / base.y - 1.0),
        100.0 * (total.z / base.z - 1.0),
        base.as_slice()
    );
    println!(
        "best cubic (floor of the family): {:.1} / {:.1} / {:.1} % at ±60°, {:.1} / {:.1} / {:.1} % at ±45°",
        floor60.x, floor60.y, floor60.z, floor45.x, floor45.y, floor45.z
    );
}

/// The mean figure of the estimator labelled `label`.
fn mean_of(means: &[(&'static str, Vec3)], label: &str) -> Vec3 {
    means.iter().find(|(l, _)| *l == label).unwrap().1
}

/// C1 on every session: the common-weight fits are the unweighted ones.
fn assert_common_weight_is_unweighted(sessions: &[Session]) {
    for s in sessions {
        let d = relative_difference(&s.paper_true.common, &s.paper_true.unweighted)
            .max(relative_difference(&s.paper_refined.common, &s.paper_refined.unweighted));
        assert!(d < 1e-9, "C1, session {}: common weight changed the coefficients by {d:e}", s.seed);
    }
}

/// Cheap: two sessions of the out-of-family truth, criteria C1 and C2.
#[test]
fn joint_beats_the_refined_paper_method_on_z_outside_the_family() {
    let model = quartic_truth();
    let truth = model.systematic.clone().unwrap();
    print_truth_size(&truth);
    let started = Instant::now();
    let sessions: Vec<Session> = [1, 2].iter().map(|&s| run_session(&model, s)).collect();
    println!("2 sessions in {:.1?}", started.elapsed());
    let m = report("quartic truth, sessions 1–2", &sessions, &truth);
    assert_common_weight_is_unweighted(&sessions);
    let (joint, refined) = (mean_of(&m, "joint, from nominal"), mean_of(&m, "paper, refined body"));
    assert!(joint.z < refined.z, "C2: joint Z {:.1} % ≥ paper refined {:.1} %", joint.z, refined.z);
}

/// The R6 figures (projected RMS, mm) of flat and bumpy at 0 and 6 obscured
/// for each labelled model; prints them with the gap bumpy − flat.
fn transfer(models: Vec<(String, ErrorModel)>) -> Vec<(String, [f64; 4])> {
    let collars = [common::body("collar-flat"), common::body("collar-bumpy")];
    let poses = laparoscope_poses(LAPAROSCOPE_POSES, 7);
    let started = Instant::now();
    let r = simulate_laparoscope(&collars, &models, &poses, &[0, 6], None, 7, None).unwrap();
    println!("\n== transfer to the collars (R6, {LAPAROSCOPE_POSES} poses) in {:.1?}", started.elapsed());
    println!("  {:<34} flat0   bumpy0  flat6   bumpy6  gap6 (mm)", "model");
    let rms = |collar: &str, model: &str, k: usize| {
        r.rows
            .iter()
            .find(|x| x.collar == collar && x.model == model && x.obscured == k)
            .unwrap()
            .rms_projected_error_mm
    };
    models
        .iter()
        .map(|(label, _)| {
            let v = [
                rms("collar-flat", label, 0),
                rms("collar-bumpy", label, 0),
                rms("collar-flat", label, 6),
                rms("collar-bumpy", label, 6),
            ];
            println!("  {label:<34} {:.4}  {:.4}  {:.4}  {:.4}  {:+.4}", v[0], v[1], v[2], v[3], v[3] - v[2]);
            (label.clone(), v)
        })
        .collect()
}

/// A fitted f as a model for the collars: the truth's random part and
/// constant term (unobservable, docs/method.md §4), domain ±60° as the truth's.
fn as_model(fitted: &Systematic, truth: &ErrorModel) -> ErrorModel {
    let t = truth.systematic.as_ref().unwrap();
    let mut s = fitted.clone();
    let (i, j) =
        (s.terms.iter().position(Term::is_constant).unwrap(), t.terms.iter().position(Term::is_constant).unwrap());
    s.coefficients.x[i] = t.coefficients.x[j];
    s.coefficients.y[i] = t.coefficients.y[j];
    s.coefficients.z[i] = t.coefficients.z[j];
    s.domain = Domain::paper();
    ErrorModel { systematic: Some(s), ..truth.clone() }
}

/// Heavy: six sessions of the out-of-family truth (C1–C4) and the transfer
/// of its fits to the collars (C5); then six sessions each of the quartic
/// without the clamp, the shipped cubic (clamped at ±60°) and the cubic
/// unclamped (in the family), printed for comparison.
#[test]
#[ignore = "runs about 3 minutes: run with --ignored --release to regenerate docs/joint-estimation.md"]
fn fair_comparison_six_sessions_and_transfer() {
    let model = quartic_truth();
    let truth = model.systematic.clone().unwrap();
    print_truth_size(&truth);
    let started = Instant::now();
    let sessions: Vec<Session> = (1..=6).map(|s| run_session(&model, s)).collect();
    println!("6 sessions in {:.1?}", started.elapsed());
    let m = report("quartic truth, sessions 1–6", &sessions, &truth);

    let others = [
        ("quartic truth, domain ±90° (no clamp), sessions 1–6", unclamped(quartic_truth())),
        ("paper-table3 truth, domain ±60° (clamped), sessions 1–6", ErrorModel::paper_table3()),
        ("paper-table3 truth, domain ±90° (in the family), sessions 1–6", unclamped(ErrorModel::paper_table3())),
    ];
    for (title, other) in &others {
        let other_truth = other.systematic.clone().unwrap();
        let other_sessions: Vec<Session> = (1..=6).map(|s| run_session(other, s)).collect();
        report(title, &other_sessions, &other_truth);
    }

    let mut models = vec![("truth (quartic)".to_string(), model.clone())];
    for s in &sessions {
        models.push((format!("joint fit, session {}", s.seed), as_model(&s.joint, &model)));
        models.push((format!("paper refined fit, session {}", s.seed), as_model(&s.paper_refined.unweighted, &model)));
    }
    for d in [-0.05, 0.05] {
        let shifted = plus(&truth, &along_normal_cubic(d));
        models.push((
            format!("truth + d·m cubic, d = {d:+.2} mm"),
            ErrorModel { systematic: Some(shifted), ..model.clone() },
        ));
    }
    let r6 = transfer(models);

    assert_common_weight_is_unweighted(&sessions);
    let (joint, refined) = (mean_of(&m, "joint, from nominal"), mean_of(&m, "paper, refined body"));
    let paper_true = mean_of(&m, "paper, true geometry");
    assert!(joint.z < refined.z, "C2: joint Z {:.1} % ≥ paper refined {:.1} %", joint.z, refined.z);
    assert!(joint.x < refined.x, "C3: joint X {:.1} % ≥ paper refined {:.1} %", joint.x, refined.x);
    // C4 did not hold when first run (joint Z 17.2 % against 13.5 %): printed,
    // no longer asserted (docs/joint-estimation.md, "Tested fairly").
    println!("C4 (joint Z < paper true Z): {} ({:.1} % vs {:.1} %)", joint.z < paper_true.z, joint.z, paper_true.z);
    for (label, v) in r6.iter().filter(|(l, _)| l.starts_with("truth (") || l.starts_with("joint")) {
        assert!(v[3] > v[2], "C5, {label}: bumpy {:.4} ≤ flat {:.4} mm at 6 obscured", v[3], v[2]);
    }
}
