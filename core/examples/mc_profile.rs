//! Profiling harness for the Monte-Carlo kernels (docs/performance.md
//! "Batched kernels"): runs R5 (1000 × 100 poses, one model) or R6 (6000 poses
//! × 2 collars × 2 models × 7 levels) on one thread `runs` times and prints the
//! fastest wall time and a digest of the results (to see whether a change
//! moved any bit). Usage: `mc_profile r5|r6 [runs]`, e.g. under
//! `perf record -e cpu-clock`; `mc_profile claims SEEDS` prints, for seeds
//! `0..SEEDS` in full and quick runs of `reproduce`, the R5–R7 figures of
//! docs/reproduction.md ("Margins over seeds").

use std::time::Instant;
use trackerr_core::Vec3;
use trackerr_core::model::ErrorModel;
use trackerr_core::sim::calibration::simulate_calibration;
use trackerr_core::sim::laparoscope::simulate_laparoscope;
use trackerr_core::synth::{DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, POINTER_SWEEP_FRAMES, pivot_sweep};

#[path = "../tests/common/mod.rs"]
mod common;

fn main() {
    let mut args = std::env::args().skip(1);
    let which = args.next().unwrap_or_else(|| "r5".into());
    let runs: usize = args.next().map_or(20, |s| s.parse().expect("runs"));
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let mut best = f64::INFINITY;
    let digest: String;
    if which == "claims" {
        return claims(runs as u64);
    }
    if which == "r5" {
        let pointer = common::body("standard-pointer");
        let sweep = pivot_sweep(
            &pointer.tip.unwrap(),
            &Vec3::from(DEFAULT_DIVOT),
            POINTER_SWEEP_FRAMES,
            DEFAULT_FRAME_RATE_HZ,
            1,
        )
        .unwrap()
        .poses;
        let models = vec![("two-component".to_string(), ErrorModel::paper_table3())];
        let run = || simulate_calibration(&pointer, &sweep, &models, 100, 1000, 7, None).unwrap();
        let r = one.install(run);
        digest = format!("{:.17e} {:.17e}", r[0].pts_rms_mm.mean, r[0].e_cal_mm.mean);
        for _ in 0..runs {
            let t0 = Instant::now();
            std::hint::black_box(one.install(run));
            best = best.min(t0.elapsed().as_secs_f64());
        }
    } else {
        let (collars, poses, models, levels) = common::r6_workload();
        let run = || simulate_laparoscope(&collars, &models, &poses, &levels, None, 7, None).unwrap();
        let r = one.install(run);
        digest = r.rows.iter().map(|row| format!("{:.17e}", row.rms_projected_error_mm)).collect::<Vec<_>>().join(" ");
        for _ in 0..runs {
            let t0 = Instant::now();
            std::hint::black_box(one.install(run));
            best = best.min(t0.elapsed().as_secs_f64());
        }
    }
    println!(
        "{which}: fastest of {runs} on 1 thread {:.3} ms; load {}",
        best * 1e3,
        std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim()
    );
    println!("digest: {digest}");
}

/// The R5–R7 "holds when" figures of every seed, full and quick.
fn claims(seeds: u64) {
    use trackerr_core::sim::reproduce::reproduce;
    for quick in [false, true] {
        for seed in 0..seeds {
            let r = reproduce(quick, seed, None).expect("reproduce runs");
            for c in r.claims.iter().filter(|c| ["R5", "R6", "R7"].contains(&c.id.as_str())) {
                let f = &c.figures;
                let line = match c.id.as_str() {
                    "R6" => {
                        let rows = f["rows"].as_array().unwrap();
                        let ind = rows
                            .iter()
                            .map(|r| {
                                let (a, b) =
                                    (r["flat_independent"].as_f64().unwrap(), r["bumpy_independent"].as_f64().unwrap());
                                (a - b).abs() / a
                            })
                            .fold(0.0, f64::max);
                        let ratio = rows[0]["flat_two_component"].as_f64().unwrap()
                            / rows[0]["flat_independent"].as_f64().unwrap();
                        format!(
                            "indep {:.1} %, gap6 {:.3}, flat ratio {:.2}",
                            ind * 100.0,
                            f["gap_at_6_mm"].as_f64().unwrap(),
                            ratio
                        )
                    }
                    "R7" => {
                        let pts = f["points"].as_array().unwrap();
                        let (f0, b0) = (pts[0]["flat"].as_f64().unwrap(), pts[0]["bumpy"].as_f64().unwrap());
                        let gap = pts
                            .iter()
                            .filter(|p| p["distance_mm"].as_f64().unwrap() >= 10.0)
                            .map(|p| p["bumpy"].as_f64().unwrap() - p["flat"].as_f64().unwrap())
                            .fold(f64::INFINITY, f64::min);
                        format!("zero {:.1} %, smallest gap {:.3}", (f0 - b0).abs() / f0 * 100.0, gap)
                    }
                    _ => String::new(),
                };
                println!("quick {quick} seed {seed} {} holds {} {line} | {}", c.id, c.holds, c.measured);
            }
        }
    }
}
