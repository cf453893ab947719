//! Timings of the pivot calibration methods (docs/method.md §3.3.1)
//! on scikit-surgery's recording (`testdata/pivot-sksurgery`): all 1151 poses
//! and the first 100, each method the best of `RUNS` single-threaded calls
//! (default 15), the motion check too. Prints one JSON object (seconds);
//! `bench/pivot.sh` puts it next to scikit-surgerycalibration's figures from
//! the same run (docs/performance.md, "Pivot calibration methods").
//!
//! `cargo run --release -p trackerr-core --example pivot_timings [RUNS]`

use std::hint::black_box;
use std::time::Instant;
use trackerr_core::pivot::iterative::IterativeOptions;
use trackerr_core::pivot::motion::motion_of;
use trackerr_core::pivot::ransac::RansacOptions;
use trackerr_core::pivot::{PivotMethod, calibrate};

#[path = "../tests/common/mod.rs"]
mod common;

fn best_of(runs: usize, mut f: impl FnMut()) -> f64 {
    (0..runs)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let runs: usize = std::env::args().nth(1).map_or(15, |a| a.parse().expect("RUNS"));
    let all = common::sksurgery_poses();
    let methods = [
        ("algebraic_s", PivotMethod::Algebraic),
        ("sphere_fit_s", PivotMethod::Sphere),
        ("ransac_seed0_s", PivotMethod::Ransac(RansacOptions::default())),
        ("iterative_s", PivotMethod::Iterative(IterativeOptions::default())),
    ];
    let mut out = serde_json::Map::new();
    for (label, set) in [("all_1151", &all[..]), ("first_100", &all[..100])] {
        let mut row = serde_json::Map::new();
        for (name, method) in &methods {
            let t = best_of(runs, || {
                black_box(calibrate(black_box(set), method).expect("calibrates"));
            });
            row.insert(name.to_string(), t.into());
        }
        row.insert("motion_check_s".into(), best_of(runs, || drop(black_box(motion_of(set)))).into());
        out.insert(label.into(), row.into());
    }
    out.insert("runs".into(), runs.into());
    println!("{}", serde_json::to_string_pretty(&out).expect("JSON"));
}
