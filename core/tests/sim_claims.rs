//! Claims R5, R6 and R7 of docs/method.md §7 (paper §8, Figs 13, 16, 17),
//! evaluated on full-size runs of the simulations of docs/method.md §5
//! (1000 calibrations × 100 poses; 6000 laparoscope poses), with their
//! "holds when" criteria asserted unchanged, plus reproducibility: the same
//! (parameters, seed) give identical serialized bytes, whatever the thread count.
//!
//! Run: `cargo test -p trackerr-core --release --test sim_claims -- --nocapture`.

mod common;

use trackerr_core::Vec3;
use trackerr_core::geometry::Rigid;
use trackerr_core::model::ErrorModel;
use trackerr_core::sim::calibration::{CalibrationStats, simulate_calibration};
use trackerr_core::sim::laparoscope::{LaparoscopeResult, simulate_laparoscope};
use trackerr_core::sim::reproduce::{MODEL2_SIGMA, MODEL3_SIGMA, Sizes, r5, r6_r7};
use trackerr_core::synth::{
    DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, LAPAROSCOPE_POSES, POINTER_SWEEP_FRAMES, laparoscope_poses, pivot_sweep,
};
use trackerr_core::tool::Tool;

const SEED: u64 = 20_260_613;

fn r5_models() -> Vec<(String, ErrorModel)> {
    vec![
        ("two-component".into(), ErrorModel::paper_table3()),
        ("model-2".into(), ErrorModel::independent(Vec3::from(MODEL2_SIGMA))),
        ("model-3".into(), ErrorModel::independent(Vec3::from(MODEL3_SIGMA))),
    ]
}

fn r6_models() -> Vec<(String, ErrorModel)> {
    vec![
        ("two-component".into(), ErrorModel::paper_table3()),
        ("model-2".into(), ErrorModel::independent(Vec3::from(MODEL2_SIGMA))),
    ]
}

fn pointer_sweep(pointer: &Tool, seed: u64) -> Vec<Rigid> {
    pivot_sweep(&pointer.tip.unwrap(), &Vec3::from(DEFAULT_DIVOT), POINTER_SWEEP_FRAMES, DEFAULT_FRAME_RATE_HZ, seed)
        .unwrap()
        .poses
}

fn run_r5(repeats: usize, seed: u64) -> Vec<CalibrationStats> {
    let pointer = common::body("standard-pointer");
    let sweep = pointer_sweep(&pointer, seed);
    simulate_calibration(&pointer, &sweep, &r5_models(), 100, repeats, seed, None).unwrap()
}

fn run_r6(poses: usize, seed: u64) -> LaparoscopeResult {
    let collars = [common::body("collar-flat"), common::body("collar-bumpy")];
    let poses = laparoscope_poses(poses, seed);
    let distances: Vec<f64> = (0..=30).map(f64::from).collect();
    simulate_laparoscope(&collars, &r6_models(), &poses, &[0, 1, 2, 3, 4, 5, 6], Some(&distances), seed, None).unwrap()
}

#[test]
fn r5_independent_models_underestimate_calibration_error() {
    let t0 = std::time::Instant::now();
    let stats = run_r5(1000, SEED);
    let elapsed = t0.elapsed();
    eprintln!("R5: 1000 calibrations × 100 poses × 3 models in {elapsed:.2?}");
    eprintln!("{:<14} {:>22} {:>22} {:>10}", "model", "PTS RMS mean/med/sd", "E_cal mean/med/sd", "corr");
    for s in &stats {
        eprintln!(
            "{:<14} {:>6.4} {:>6.4} {:>6.4}   {:>6.4} {:>6.4} {:>6.4}   {:>+8.3}",
            s.label,
            s.pts_rms_mm.mean,
            s.pts_rms_mm.median,
            s.pts_rms_mm.sd,
            s.e_cal_mm.mean,
            s.e_cal_mm.median,
            s.e_cal_mm.sd,
            s.corr_pts_ecal.expect("1000 noisy calibrations have a defined correlation")
        );
    }
    let (two, m3) = (&stats[0], &stats[2]);
    let ratio = two.e_cal_mm.mean / m3.e_cal_mm.mean;
    eprintln!(
        "R5 paper (Fig. 13): mean E_cal two-component ~0.1 mm vs ~0.05 mm for model 3 (×2); measured {:.4} vs {:.4} mm (×{ratio:.2})",
        two.e_cal_mm.mean, m3.e_cal_mm.mean
    );
    let worst_corr = stats.iter().map(|s| s.corr_pts_ecal.map_or(f64::INFINITY, f64::abs)).fold(0.0, f64::max);
    eprintln!("R5 paper: no correlation of PTS and E_cal within a model; measured max |corr| = {worst_corr:.3}");
    // docs/method.md §7 R5 "holds when", as `trackerr reproduce` applies it.
    let claim = r5(&stats, &Sizes::new(false));
    assert!(claim.holds, "R5 does not hold: {}", claim.measured);
    assert!(stats.iter().all(|s| s.samples.len() == 1000 && s.corr_pts_ecal_undefined.is_none()));
}

#[test]
fn r6_r7_flat_collar_beats_bumpy_under_the_two_component_model() {
    let t0 = std::time::Instant::now();
    let res = run_r6(LAPAROSCOPE_POSES, SEED);
    eprintln!(
        "R6/R7: {LAPAROSCOPE_POSES} poses × 2 collars × 2 models × 7 levels + 31 distances in {:.2?}",
        t0.elapsed()
    );
    let rms = |collar: &str, model: &str, k: usize| {
        res.rows
            .iter()
            .find(|r| r.collar == collar && r.model == model && r.obscured == k)
            .unwrap()
            .rms_projected_error_mm
    };
    eprintln!(
        "{:>8} {:>12} {:>12} {:>12} {:>12}",
        "obscured", "flat 2-comp", "bumpy 2-comp", "flat indep", "bumpy indep"
    );
    for k in 0..=6 {
        eprintln!(
            "{k:>8} {:>12.3} {:>12.3} {:>12.3} {:>12.3}",
            rms("collar-flat", "two-component", k),
            rms("collar-bumpy", "two-component", k),
            rms("collar-flat", "model-2", k),
            rms("collar-bumpy", "model-2", k)
        );
    }
    let gap6 = rms("collar-bumpy", "two-component", 6) - rms("collar-flat", "two-component", 6);
    eprintln!("R6 paper (Fig. 16): bumpy − flat ~2 mm at 6 obscured (two-component); measured {gap6:.3} mm");
    // R7: 5 IREDs seen.
    let sweep = res.distance_sweep.as_ref().unwrap();
    let at = |collar: &str, d: f64| {
        sweep
            .iter()
            .find(|r| r.collar == collar && r.model == "two-component" && r.distance_mm == d)
            .unwrap()
            .rms_projected_error_mm
    };
    eprintln!("R7 (Fig. 17, two-component, 5 IREDs seen): distance, flat, bumpy");
    for d in (0..=30).step_by(2).map(f64::from) {
        eprintln!("{d:>6.0} {:>10.3} {:>10.3}", at("collar-flat", d), at("collar-bumpy", d));
    }
    let crossing = (0..=30).map(f64::from).find(|&d| at("collar-flat", d) < at("collar-bumpy", d));
    eprintln!("R7 paper: flat below bumpy beyond <10 mm; measured: flat below bumpy from {crossing:?} mm");
    // docs/method.md §7 R6 and R7 "holds when", as `trackerr reproduce` applies them.
    for claim in r6_r7(&res).unwrap() {
        assert!(claim.holds, "{} does not hold: {}", claim.id, claim.measured);
    }
}

#[test]
fn simulations_are_reproducible_for_any_thread_count() {
    let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
    let r5 = |threads| pool(threads).install(|| serde_json::to_string(&run_r5(200, 7)).unwrap());
    let r6 = |threads| pool(threads).install(|| serde_json::to_string(&run_r6(1000, 7)).unwrap());
    let (a, b, c) = (r5(1), r5(4), r5(4));
    assert_eq!(a, b, "R5 differs between 1 and 4 threads");
    assert_eq!(b, c, "R5 differs between two runs");
    assert_ne!(a, pool(2).install(|| serde_json::to_string(&run_r5(200, 8)).unwrap()));
    let (a, b, c) = (r6(1), r6(4), r6(2));
    assert_eq!(a, b, "R6 differs between 1 and 4 threads");
    assert_eq!(b, c, "R6 differs between 4 and 2 threads");
    assert!(a.contains("\"rms_projected_error_mm\"") && a.contains("\"distance_sweep\""));
}
