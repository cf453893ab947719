//! Conformance of the pivot calibration methods (docs/method.md §3.3) with
//! scikit-surgery on its own recording (`testdata/pivot-sksurgery/SOURCE.md`):
//! 1151 tool-to-tracker poses, and the 57-pose subset that
//! scikit-surgerycalibration's tests use. The algebraic figures are those its
//! tests assert; the sphere-fit and RANSAC figures are scikit-surgerycalibration
//! 1.2.6's own output on the same poses (`sksurgery-1.2.6.json`, produced by
//! `bench/python/pivot_peers.py`). Then the outlier test of a clean copy of
//! the recording with injected gross outliers.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::Value;
use trackerr_core::geometry::{Rigid, Vec3};
use trackerr_core::pivot::iterative::IterativeOptions;
use trackerr_core::pivot::ransac::RansacOptions;
use trackerr_core::pivot::{PivotError, PivotMethod, PivotWarning, calibrate, pivot_calibration, pivot_tip};

/// The peers print three decimals, so a printed value `v` stands for the
/// interval `v ± 5e-4` (rounding). We allow that rounding plus 1e-3 of
/// genuine numerical disagreement (different QR/SVD implementations, and the
/// text files' 10 significant digits): an agreement at the peers' printed
/// precision, no tighter claim.
const TOLERANCE: f64 = 1e-3 + 5e-4;

mod common;

use common::{read_pose, sksurgery_dir as data_dir, sksurgery_poses as all_poses};

/// The poses listed in `subset-57.txt`.
fn subset_poses() -> Vec<Rigid> {
    let list = std::fs::read_to_string(data_dir().join("subset-57.txt")).expect("subset list");
    list.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(|f| read_pose(&data_dir().join("poses").join(f)))
        .collect()
}

fn assert_close(what: &str, got: &[f64], want: &[f64]) {
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() <= TOLERANCE, "{what}: got {got:?}, scikit-surgery {want:?}");
    }
}

fn check(poses: &[Rigid], residual: f64, tip: [f64; 3], divot: [f64; 3]) {
    let cal = pivot_calibration(poses).expect("calibrates");
    eprintln!(
        "N={} residual {:.6} tip {:.6?} divot {:.6?} pts_rms {:.6} cond {:.4} tip sd {:.4?}",
        cal.frames_used,
        cal.component_rms_mm,
        cal.tip.as_slice(),
        cal.divot.as_slice(),
        cal.pts_rms_mm,
        cal.condition_number,
        cal.tip_covariance_mm2.diagonal().map(f64::sqrt).as_slice()
    );
    assert_eq!(cal.frames_used, poses.len());
    assert_close("residual", &[cal.component_rms_mm], &[residual]);
    assert_close("tip", cal.tip.as_slice(), &tip);
    assert_close("divot", cal.divot.as_slice(), &divot);
    assert!(cal.warnings.is_empty(), "{:?}", cal.warnings);
    // The fast path reaches the same optimum.
    let fast = pivot_tip(poses).expect("fast path calibrates");
    assert!((fast.tip - cal.tip).abs().max() < 1e-8);
    assert!((fast.divot - cal.divot).abs().max() < 1e-8);
    assert!((fast.pts_rms_mm - cal.pts_rms_mm).abs() < 1e-9);
}

#[test]
fn all_1151_poses() {
    let poses = all_poses();
    assert_eq!(poses.len(), 1151);
    check(&poses, 1.838, [-14.476, 395.143, -7.558], [-805.285, -85.448, -2112.066]);
}

#[test]
fn subset_of_57_poses() {
    let poses = subset_poses();
    assert_eq!(poses.len(), 57);
    check(&poses, 1.761, [-14.473, 394.634, -7.407], [-804.742, -85.474, -2112.131]);
}

#[test]
fn one_pose_is_refused() {
    let poses = subset_poses();
    let err = pivot_calibration(&poses[..1]).unwrap_err();
    assert_eq!(err, PivotError::TooFewPoses(1));
    assert!(err.to_string().contains("rank deficient"), "{err}");
    assert_eq!(pivot_tip(&poses[..1]).unwrap_err(), PivotError::TooFewPoses(1));
}

/// scikit-surgerycalibration 1.2.6's figures for one pose set (`all_1151` or `subset_57`).
fn peer(set: &str) -> Value {
    let text = std::fs::read_to_string(data_dir().join("sksurgery-1.2.6.json")).expect("peer figures");
    let all: Value = serde_json::from_str(&text).expect("JSON");
    all[set].clone()
}

fn vec3(v: &Value) -> [f64; 3] {
    [0, 1, 2].map(|k| v[k].as_f64().expect("number"))
}

/// The sphere fit against scikit-surgerycalibration's
/// `pivot_calibration_sphere_fit` (scipy `least_squares` of the same geometric
/// cost, stopped at its default `ftol = xtol = 1e-8`). Both minimise the same
/// cost, so they agree to the optimiser's stopping tolerance: relative 1e-8 of
/// a 400 mm radius and a 2000 mm centre is below 1e-4 mm; 1e-3 mm allows ten
/// times that.
#[test]
fn sphere_fit_matches_scikit_surgery() {
    for (set, poses) in [("all_1151", all_poses()), ("subset_57", subset_poses())] {
        let want = &peer(set)["sphere_fit"];
        let fit = calibrate(&poses, &PivotMethod::Sphere).expect("sphere fit");
        eprintln!("{set}: sphere tip {:.6?} divot {:.6?} residual {:.6}", fit.tip, fit.divot, fit.component_rms_mm);
        for (what, got, want) in [("tip", fit.tip, vec3(&want["tip"])), ("divot", fit.divot, vec3(&want["divot"]))] {
            for k in 0..3 {
                assert!((got[k] - want[k]).abs() < 1e-3, "{set} {what}: {got:?} vs {want:?}");
            }
        }
        let residual = want["residual"].as_f64().expect("residual");
        assert!((fit.component_rms_mm - residual).abs() < 1e-4, "{set}: {} vs {residual}", fit.component_rms_mm);
        assert_eq!((fit.inliers.len(), fit.outliers.len()), (poses.len(), 0));
    }
}

/// RANSAC against scikit-surgerycalibration's `pivot_calibration_with_ransac`
/// with the same defaults (10 iterations, 4 mm, 0.25). The peer draws its
/// triples from Python's Mersenne Twister and we from ChaCha8, so the models
/// differ draw by draw and a single run's tip moves by a millimetre or two
/// with the seed; what must agree is the distribution of results. Over seeds
/// 0–19 of each, the mean tip component differs by less than 4 standard errors
/// of the difference (`sqrt(s_ours²/20 + s_peer²/20)`; a two-sample test with
/// a false-alarm rate near 6·10⁻⁵ per component for matching distributions),
/// and every run's residual lies within the peer's range over its seeds
/// widened by half that range.
#[test]
fn ransac_matches_scikit_surgery_in_distribution() {
    for (set, poses) in [("all_1151", all_poses()), ("subset_57", subset_poses())] {
        let peer = peer(set);
        let runs = peer["ransac_seeds"]["runs"].as_array().expect("runs");
        let peer_tips: Vec<[f64; 3]> = runs.iter().map(|r| vec3(&r["tip"])).collect();
        let residuals: Vec<f64> = runs.iter().map(|r| r["residual"].as_f64().expect("residual")).collect();
        let (lo, hi) = residuals.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &r| (a.min(r), b.max(r)));
        let margin = 0.5 * (hi - lo);
        let ours: Vec<[f64; 3]> = (0..20)
            .map(|seed| {
                let fit = calibrate(&poses, &PivotMethod::Ransac(RansacOptions { seed, ..RansacOptions::default() }))
                    .expect("ransac");
                let r = fit.component_rms_mm;
                assert!(r >= lo - margin && r <= hi + margin, "{set} seed {seed}: residual {r} vs [{lo}, {hi}]");
                assert_eq!(fit.inliers.len() + fit.outliers.len(), poses.len());
                [fit.tip.x, fit.tip.y, fit.tip.z]
            })
            .collect();
        for k in 0..3 {
            let (m_o, v_o) = mean_var(ours.iter().map(|t| t[k]));
            let (m_p, v_p) = mean_var(peer_tips.iter().map(|t| t[k]));
            let z = (m_o - m_p).abs() / (v_o / 20.0 + v_p / 20.0).sqrt();
            eprintln!("{set} tip[{k}]: ours {m_o:.3} ± {:.3}, peer {m_p:.3} ± {:.3}, z {z:.2}", v_o.sqrt(), v_p.sqrt());
            assert!(z < 4.0, "{set} tip[{k}]: ours {m_o} vs scikit-surgery {m_p} (z = {z:.2})");
        }
    }
}

/// Mean and sample variance.
fn mean_var(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let v: Vec<f64> = values.collect();
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    (mean, v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0))
}

/// The clean recording: the 1151 rotations, translations rebuilt from the
/// recording's own algebraic pivot fit (`T_i = q − R_i p`) plus 0.05 mm of
/// seeded normal noise per axis, with 5 % of the poses (every 20th) shifted by
/// 10–50 mm in a random direction. Returns the poses, the clean tip and the
/// injected poses.
fn recording_with_outliers() -> (Vec<Rigid>, Vec3, Vec<usize>) {
    let poses = all_poses();
    let fit = pivot_calibration(&poses).expect("calibrates");
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    let mut injected = Vec::new();
    let normal = |rng: &mut ChaCha8Rng| -> f64 { StandardNormal.sample(rng) };
    let clean = poses
        .iter()
        .enumerate()
        .map(|(i, pose)| {
            let noise = Vec3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * 0.05;
            let mut translation = fit.divot - pose.rotation * fit.tip + noise;
            if i % 20 == 10 {
                let direction = Vec3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)).normalize();
                translation += direction * rng.random_range(10.0..50.0);
                injected.push(i);
            }
            Rigid { rotation: pose.rotation, translation }
        })
        .collect();
    (clean, fit.tip, injected)
}

/// RANSAC and the iterative rejection give the clean tip within 0.1 mm and
/// flag every injected pose; the algebraic fit is pulled off and warns.
/// (The clean fit alone would be within about cond·σ/sqrt(2N) ≈ 0.01 mm.)
#[test]
fn robust_methods_reject_injected_outliers() {
    let (poses, tip, injected) = recording_with_outliers();
    assert_eq!(injected.len(), 58);
    let ransac = calibrate(&poses, &PivotMethod::Ransac(RansacOptions::default())).expect("ransac");
    assert!((ransac.tip - tip).norm() < 0.1, "ransac tip {} vs {tip}", ransac.tip);
    assert_eq!(ransac.outliers, injected, "ransac flags exactly the injected poses");
    let iterative = calibrate(&poses, &PivotMethod::Iterative(IterativeOptions::default())).expect("iterative");
    assert!((iterative.tip - tip).norm() < 0.1, "iterative tip {} vs {tip}", iterative.tip);
    assert!(injected.iter().all(|i| iterative.outliers.contains(i)), "iterative flags every injected pose");
    eprintln!(
        "iterative: {} solves, {} outliers ({} injected)",
        iterative.iterations,
        iterative.outliers.len(),
        injected.len()
    );
    let algebraic = calibrate(&poses, &PivotMethod::Algebraic).expect("algebraic");
    eprintln!("algebraic tip off by {:.3} mm", (algebraic.tip - tip).norm());
    let warned = algebraic.warnings.iter().find_map(|w| match w {
        PivotWarning::SuspectedOutliers { count, .. } => Some(*count),
        _ => None,
    });
    assert!(warned.is_some_and(|count| count >= 1), "algebraic warns: {:?}", algebraic.warnings);
    assert!(algebraic.outliers.is_empty());
}
