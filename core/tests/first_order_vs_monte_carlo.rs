//! First-order maps (docs/method.md §6) against Monte-Carlo simulation of the
//! same set-up, Fitzpatrick 1998 (paper eq. 1) as the isotropic special case,
//! random FLE recovery (docs/method.md §3.7, R1) and the systematic correction
//! (docs/method.md §3.8).
//!
//! Run: `cargo test -p trackerr-core --release --test first_order_vs_monte_carlo -- --nocapture`.

use nalgebra::SVector;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use std::collections::BTreeMap;
use trackerr_core::angles::theta_phi_deg;
use trackerr_core::correction::{CorrectionOptions, correct, pose_change};
use trackerr_core::first_order::{FirstOrder, FleCovariance};
use trackerr_core::frames::MarkerFrames;
use trackerr_core::geometry::{Mat3, Rigid, Vec3, rot_x, rot_y, rot_z};
use trackerr_core::model::ErrorModel;
use trackerr_core::prediction::{fitzpatrick_tre_rms, predict_target};
use trackerr_core::random_fle::estimate_random_fle;
use trackerr_core::registration::register;
use trackerr_core::tool::{Marker, Tool};

/// An asymmetric 5-marker tool spread over ~80 mm, normals tilted 10–45° in
/// different directions (tool frame, +z towards the camera).
fn asymmetric_tool() -> Tool {
    let spec = [
        ((0.0, 0.0, 0.0), (12.0, 0.0)),
        ((52.0, 8.0, 4.0), (-20.0, 25.0)),
        ((18.0, 47.0, -6.0), (0.0, -40.0)),
        ((-27.0, 31.0, 9.0), (35.0, 20.0)),
        ((-14.0, -29.0, 2.0), (-10.0, -30.0)),
    ];
    let markers = spec
        .iter()
        .enumerate()
        .map(|(i, &((x, y, z), (a, b)))| Marker {
            id: format!("m{i}"),
            position: Vec3::new(x, y, z),
            normal: Some(rot_x(a) * rot_y(b) * Vec3::z()),
        })
        .collect();
    Tool::new("asymmetric", markers, None, BTreeMap::new()).expect("valid tool")
}

/// The tool ~2200 mm in front of the camera, facing it.
fn facing_pose() -> Rigid {
    Rigid { rotation: rot_x(-15.0) * rot_y(10.0) * rot_z(25.0), translation: Vec3::new(-120.0, 60.0, -2200.0) }
}

/// A target ~150 mm from the marker centroid (tool frame).
const TARGET: Vec3 = Vec3::new(25.0, -135.0, 45.0);

/// Systematic FLE `f(θ, φ)` of every marker at `pose` (docs/method.md §2, §4).
fn systematic_errors(tool: &Tool, model: &ErrorModel, pose: &Rigid) -> Vec<Vec3> {
    tool.markers
        .iter()
        .map(|m| {
            let (t, p) = theta_phi_deg(&pose.rotate(&m.normal.expect("normal")));
            model.systematic_at(t, p)
        })
        .collect()
}

/// Sums of one Monte-Carlo chunk: TRE and per-marker FRE, first and second moments.
#[derive(Clone)]
struct Moments {
    n: usize,
    tre: Vec3,
    tre2: Mat3,
    fre: Vec<Vec3>,
    fre2: Vec<Mat3>,
}

impl Moments {
    fn new(m: usize) -> Self {
        Self {
            n: 0,
            tre: Vec3::zeros(),
            tre2: Mat3::zeros(),
            fre: vec![Vec3::zeros(); m],
            fre2: vec![Mat3::zeros(); m],
        }
    }
    fn merge(mut self, o: Self) -> Self {
        self.n += o.n;
        self.tre += o.tre;
        self.tre2 += o.tre2;
        for k in 0..self.fre.len() {
            self.fre[k] += o.fre[k];
            self.fre2[k] += o.fre2[k];
        }
        self
    }
    fn mean_cov(s: &Vec3, s2: &Mat3, n: usize) -> (Vec3, Mat3) {
        let nf = n as f64;
        let mean = s / nf;
        (mean, (s2 - mean * mean.transpose() * nf) / (nf - 1.0))
    }
}

/// Draws `x = R·p + T + f(θ, φ) + ε`, `ε ~ N(0, Σ)`, registers and records the
/// TRE at `TARGET` and each marker's FRE, relative to `tre_ref`/`fre_ref`
/// (the noise-free values, for well-conditioned sums).
fn monte_carlo(
    tool: &Tool,
    model: &ErrorModel,
    pose: &Rigid,
    draws: usize,
    tre_ref: &Vec3,
    fre_ref: &[Vec3],
) -> Moments {
    let p = tool.positions();
    let f = systematic_errors(tool, model, pose);
    let l = model.random.as_ref().expect("random part").factor();
    let perfect: Vec<Vec3> = p.iter().zip(&f).map(|(pi, fi)| pose.apply(pi) + fi).collect();
    let chunks = 64;
    (0..chunks)
        .into_par_iter()
        .map(|c| {
            let mut rng = ChaCha8Rng::seed_from_u64(1000 + c as u64);
            let mut acc = Moments::new(p.len());
            let mut x = perfect.clone();
            for _ in 0..draws / chunks {
                for (xi, pi) in x.iter_mut().zip(&perfect) {
                    let z = Vec3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
                    *xi = pi + l * z;
                }
                let est = register(&p, &x).expect("registration");
                let tre = est.apply(&TARGET) - pose.apply(&TARGET) - tre_ref;
                acc.n += 1;
                acc.tre += tre;
                acc.tre2 += tre * tre.transpose();
                for k in 0..p.len() {
                    let e = est.apply(&p[k]) - x[k] - fre_ref[k];
                    acc.fre[k] += e;
                    acc.fre2[k] += e * e.transpose();
                }
            }
            acc
        })
        .collect::<Vec<_>>()
        .into_iter()
        .reduce(Moments::merge)
        .expect("chunks")
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// Monte-Carlo draws per comparison. Standard error: for a normal variable
/// the sample variance has relative standard error sqrt(2/(N−1)) = 0.28 % at
/// N = 256 000, well inside the tolerances below; the mean has standard error
/// sqrt(Σ_jj/N), 1.6e-4 to 5.0e-4 mm here. Each comparison takes ~0.2 s in
/// release.
const DRAWS: usize = 256_000;

/// Tests 1 and 3 with the paper-table3 model: first-order TRE bias, TRE
/// covariance and FRE covariances against a Monte-Carlo of [`DRAWS`] draws,
/// within 3 %. (The systematic part makes the measured configuration
/// non-rigid, residual FRE ~0.1 mm, which shifts some variances by ~1–1.5 %
/// from the first-order value: a second-order effect in f × ε.)
#[test]
fn first_order_tre_and_fre_match_monte_carlo() {
    compare_with_monte_carlo(&ErrorModel::paper_table3(), 0.03);
}

/// The same with the random part only: the maps themselves agree with the
/// Monte-Carlo to within 1 % (3.5 standard errors).
#[test]
fn first_order_random_only_matches_monte_carlo() {
    let mut model = ErrorModel::paper_table3();
    model.systematic = None;
    compare_with_monte_carlo(&model, 0.01);
}

fn compare_with_monte_carlo(model: &ErrorModel, tol: f64) {
    let start = std::time::Instant::now();
    let tool = asymmetric_tool();
    let pose = facing_pose();
    let p = tool.positions();

    // Deterministic systematic part: exact registration of perfect + f.
    let f = systematic_errors(&tool, model, &pose);
    let perfect: Vec<Vec3> = p.iter().zip(&f).map(|(pi, fi)| pose.apply(pi) + fi).collect();
    let est0 = register(&p, &perfect).unwrap();
    let exact_bias = est0.apply(&TARGET) - pose.apply(&TARGET);
    let fre0: Vec<Vec3> = p.iter().zip(&perfect).map(|(pi, xi)| est0.apply(pi) - xi).collect();

    let fo = FirstOrder::new(&p, &pose.rotation).unwrap();
    let sigma = model.random.as_ref().unwrap().covariance();
    let prediction = predict_target(&tool, &pose, &[true; 5], model, &TARGET).unwrap();
    let first_bias = prediction.bias;
    let first_cov = prediction.covariance;
    assert!((first_cov - fo.tre_covariance(&TARGET, FleCovariance::Homogeneous(sigma)).unwrap()).abs().max() < 1e-15);

    let mc = monte_carlo(&tool, model, &pose, DRAWS, &exact_bias, &fre0);
    let (dmean, mc_cov) = Moments::mean_cov(&mc.tre, &mc.tre2, mc.n);
    let mc_mean = exact_bias + dmean;
    let se = mc_cov.diagonal().map(|v| (v / mc.n as f64).sqrt());

    println!("== systematic part: {}, draws {}", model.systematic.is_some(), mc.n);
    println!(
        "|target − centroid| = {:.1} mm, max residual FRE of perfect + f {:.4} mm",
        (TARGET - fo.centroid_tool()).norm(),
        fre0.iter().map(|e| e.norm()).fold(0.0, f64::max)
    );
    println!("TRE bias  first-order {:?}", first_bias.as_slice());
    println!("TRE bias  exact (perfect + f registered) {:?}", exact_bias.as_slice());
    println!("TRE bias  MC mean {:?} (SE {:?})", mc_mean.as_slice(), se.as_slice());
    println!("TRE cov diag first-order {:?}", first_cov.diagonal().as_slice());
    println!("TRE cov diag MC          {:?}", mc_cov.diagonal().as_slice());
    println!("TRE rms first-order {:.5} mm", prediction.rms);

    if model.systematic.is_some() {
        // Bias: first-order vs exact nonlinear registration of perfect + f.
        let r = (first_bias - exact_bias).norm() / exact_bias.norm();
        println!("TRE bias: |first-order − exact| / |exact| = {:.3} %", 100.0 * r);
        assert!(r <= tol, "{first_bias} vs {exact_bias}");
        for a in 0..3 {
            if exact_bias[a].abs() > 0.1 * exact_bias.norm() {
                assert!(rel(first_bias[a], exact_bias[a]) < tol, "axis {a}: {first_bias} vs {exact_bias}");
            }
        }
    }
    for a in 0..3 {
        // MC mean: the first-order bias within the tolerance plus four standard errors.
        let t = tol * first_bias[a].abs() + 4.0 * se[a];
        assert!((mc_mean[a] - first_bias[a]).abs() <= t, "axis {a}: MC {mc_mean} vs {first_bias}");
    }
    // Covariance: each diagonal entry within the tolerance, correlations within 0.02.
    for a in 0..3 {
        let r = rel(first_cov[(a, a)], mc_cov[(a, a)]);
        println!("TRE var axis {a}: relative difference {:.3} %", 100.0 * r);
        assert!(r < tol, "axis {a}: {} vs {}", first_cov[(a, a)], mc_cov[(a, a)]);
    }
    assert_correlations_close(&first_cov, &mc_cov, 0.02);

    // Test 3: FRE covariance of every marker.
    let mut worst: f64 = 0.0;
    for k in 0..p.len() {
        let (_, mc_fre) = Moments::mean_cov(&mc.fre[k], &mc.fre2[k], mc.n);
        let first_fre = fo.fre_covariance(k, FleCovariance::Homogeneous(sigma)).unwrap();
        println!(
            "FRE marker {k}: cov diag first-order {:?} MC {:?}",
            first_fre.diagonal().as_slice(),
            mc_fre.diagonal().as_slice()
        );
        for a in 0..3 {
            let r = rel(first_fre[(a, a)], mc_fre[(a, a)]);
            worst = worst.max(r);
            assert!(r < tol, "marker {k} axis {a}: {} vs {}", first_fre[(a, a)], mc_fre[(a, a)]);
        }
        assert_correlations_close(&first_fre, &mc_fre, 0.02);
    }
    println!("FRE var: worst relative difference {:.3} %", 100.0 * worst);
    println!("elapsed {:.2?}", start.elapsed());
}

fn assert_correlations_close(a: &Mat3, b: &Mat3, tol: f64) {
    for r in 0..3 {
        for c in 0..r {
            let ca = a[(r, c)] / (a[(r, r)] * a[(c, c)]).sqrt();
            let cb = b[(r, c)] / (b[(r, r)] * b[(c, c)]).sqrt();
            assert!((ca - cb).abs() < tol, "correlation ({r},{c}): {ca} vs {cb}");
        }
    }
}

fn arb_tool() -> impl Strategy<Value = Tool> {
    prop::collection::vec((-60.0..60.0f64, -60.0..60.0f64, -20.0..20.0f64), 3..=10).prop_filter_map(
        "well spread, non-collinear",
        |v| {
            let markers: Vec<Marker> = v
                .iter()
                .enumerate()
                .map(|(i, &(x, y, z))| Marker { id: format!("m{i}"), position: Vec3::new(x, y, z), normal: None })
                .collect();
            let tool = Tool::new("random", markers, None, BTreeMap::new()).ok()?;
            let fo = FirstOrder::new(&tool.positions(), &Mat3::identity()).ok()?;
            (fo.moment().symmetric_eigenvalues().min() > 50.0).then_some(tool)
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    /// Test 2: with Σ = σ²I for every marker the first-order RMS TRE is
    /// Fitzpatrick's (paper eq. 1) to 1e-9 relative.
    #[test]
    fn isotropic_first_order_equals_fitzpatrick(
        tool in arb_tool(),
        target in (-300.0..300.0f64, -300.0..300.0f64, -300.0..300.0f64),
        angles in (-180.0..180.0f64, -90.0..90.0f64, -180.0..180.0f64),
        t in (-500.0..500.0f64, -500.0..500.0f64, -2500.0..-1500.0f64),
        sigma in 0.005..1.0f64,
    ) {
        let pose = Rigid { rotation: rot_z(angles.0) * rot_y(angles.1) * rot_x(angles.2), translation: Vec3::new(t.0, t.1, t.2) };
        let target = Vec3::new(target.0, target.1, target.2);
        let model = ErrorModel::independent(Vec3::repeat(sigma));
        let visible = vec![true; tool.markers.len()];
        let first = predict_target(&tool, &pose, &visible, &model, &target).unwrap();
        let fitz = fitzpatrick_tre_rms(&tool.positions(), &target, 3f64.sqrt() * sigma).unwrap();
        prop_assert!(rel(first.rms, fitz) < 1e-9, "{} vs {}", first.rms, fitz);
    }
}

/// Test 4 (docs/method.md R1, paper Fig. 9): a standard-pointer-like body (6
/// markers, all normals +z) over 5000 poses, perturbed with the systematic and
/// random part of paper-table3; the random FLE estimate recovers each σ
/// within 10 %.
#[test]
fn random_fle_recovered_from_flat_pointer() {
    let start = std::time::Instant::now();
    let reference: Vec<Vec3> = [(-30.0, 40.0), (30.0, 40.0), (-20.0, 0.0), (20.0, 0.0), (-10.0, -40.0), (10.0, -40.0)]
        .iter()
        .map(|&(x, y)| Vec3::new(x, y, 0.0))
        .collect();
    let model = ErrorModel::paper_table3();
    let l = model.random.as_ref().unwrap().factor();
    let truth = model.random.as_ref().unwrap().sigma();
    let mut rng = ChaCha8Rng::seed_from_u64(20_260_905);
    let mut frames = MarkerFrames::new(reference.len());
    for j in 0..5000 {
        let rotation = rot_x(rng.random_range(-40.0..20.0))
            * rot_y(rng.random_range(-30.0..30.0))
            * rot_z(rng.random_range(-10.0..10.0));
        let jitter = Vec3::from_fn(|_, _| rng.random_range(-20.0..20.0));
        let pose = Rigid { rotation, translation: Vec3::new(-235.0, -140.0, -2200.0) + jitter };
        let (theta, phi) = theta_phi_deg(&pose.rotate(&Vec3::z()));
        let f = model.systematic_at(theta, phi);
        let xs: Vec<Option<Vec3>> = reference
            .iter()
            .map(|p| {
                let z = Vec3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
                Some(pose.apply(p) + f + l * z)
            })
            .collect();
        frames.push(j as f64 / 30.0, xs);
    }
    let est = estimate_random_fle(&reference, &frames).unwrap();
    println!("random FLE estimate σ = {:?} mm (truth {:?})", est.sigma.as_slice(), truth.as_slice());
    println!("averaged Σ_FLE = {}", est.covariance);
    println!(
        "frames used {}, condition (solved 9×6 vech systems) max {:.2}, full 9×9 maps {:?}",
        est.frames_used,
        est.worst_condition(),
        est.full_map_condition.iter().map(|c| format!("{c:.3e}")).collect::<Vec<_>>()
    );
    for (k, s) in est.per_marker.iter().enumerate() {
        println!("  marker {k}: σ = {:?}", s.diagonal().map(f64::sqrt).as_slice());
    }
    assert_eq!(est.frames_used, 5000);
    for a in 0..3 {
        let r = rel(est.sigma[a], truth[a]);
        println!("axis {a}: relative error {:.2} %", 100.0 * r);
        assert!(r < 0.10, "axis {a}: {} vs {}", est.sigma[a], truth[a]);
    }
    println!("elapsed {:.2?}", start.elapsed());
}

/// Test 5 (docs/method.md §3.8): a noise-free frame with only the systematic
/// error; after correction the corrected markers match the truth to under
/// 1 % of the systematic error, and the pose is closer to the truth.
#[test]
fn correction_removes_systematic_error() {
    let tool = asymmetric_tool();
    let model = ErrorModel::paper_table3();
    let f_model = model.systematic.as_ref().unwrap();
    let poses = [
        facing_pose(),
        Rigid { rotation: rot_x(-40.0) * rot_y(-25.0), translation: Vec3::new(-235.0, -140.0, -2206.0) },
        Rigid { rotation: rot_x(20.0) * rot_y(30.0) * rot_z(-60.0), translation: Vec3::new(150.0, -80.0, -2000.0) },
    ];
    let masks: [[bool; 5]; 3] = [[true; 5], [true, true, false, true, true], [false, true, true, false, true]];
    for pose in &poses {
        let truth: Vec<Vec3> = tool.positions().iter().map(|p| pose.apply(p)).collect();
        let f = systematic_errors(&tool, &model, pose);
        let measured: Vec<Vec3> = truth.iter().zip(&f).map(|(x, fi)| x + fi).collect();
        for seen in &masks {
            let c = correct(&tool, &measured, seen, f_model, &CorrectionOptions::default()).unwrap();
            let idx: Vec<usize> = (0..5).filter(|&i| seen[i]).collect();
            let rms =
                |v: &dyn Fn(usize) -> f64| (idx.iter().map(|&i| v(i).powi(2)).sum::<f64>() / idx.len() as f64).sqrt();
            let before = rms(&|i| f[i].norm());
            let after = rms(&|i| (c.corrected[i] - truth[i]).norm());
            let tre_before = (c.uncorrected_pose.apply(&TARGET) - pose.apply(&TARGET)).norm();
            let tre_after = (c.pose.apply(&TARGET) - pose.apply(&TARGET)).norm();
            let (dt_before, dr_before) = pose_change(&c.uncorrected_pose, pose);
            let (dt_after, dr_after) = pose_change(&c.pose, pose);
            println!(
                "seen {seen:?}: systematic RMS {before:.4} → residual {after:.2e} mm, iterations {}, FRE RMS {:.2e}, \
                 target error {tre_before:.4} → {tre_after:.2e} mm",
                c.iterations, c.fre_rms
            );
            assert!(c.converged);
            assert!(after < 0.01 * before, "{after} vs {before}");
            assert!(tre_after < tre_before);
            assert!(dt_after < dt_before && dr_after < dr_before);
        }
    }
}

/// The vech/vec bookkeeping used by the random FLE solve, checked through the
/// public first-order map: `vec Σ_FRE_k = (Σ_i B_ki ⊗ B_ki) vec Σ`.
#[test]
fn kronecker_vec_convention_on_the_tool() {
    let tool = asymmetric_tool();
    let fo = FirstOrder::new(&tool.positions(), &facing_pose().rotation).unwrap();
    let s = Mat3::new(0.0005, 0.0001, -0.0002, 0.0001, 0.0007, 0.0003, -0.0002, 0.0003, 0.012);
    let v = SVector::<f64, 9>::from_column_slice(s.as_slice());
    for k in 0..fo.n() {
        let via_map = fo.fre_covariance_map(k) * v;
        let direct = fo.fre_covariance(k, FleCovariance::Homogeneous(s)).unwrap();
        assert!((Mat3::from_column_slice(via_map.as_slice()) - direct).abs().max() < 1e-15);
    }
}
