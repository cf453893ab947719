//! Exports the data of the Python peer benchmarks (`bench/python/peers.py`,
//! docs/performance.md "Core mathematics") and times the same work in Rust.
//!
//! Usage: `cargo run --release -p trackerr-core --example export_bench_data -- DIR [RUNS]`
//!
//! Writes to DIR:
//! * `pointer.json`, `composite.json`: the canonical bodies (docs/method.md §5),
//!   active markers only: `{"positions": [[x,y,z]..], "normals": [..], "tip": [..]}`;
//! * `pointer_sweep.f64`: the 5838-frame pivot sweep of the standard pointer
//!   (docs/method.md §5), per frame `R` row-major then `T`, 12 little-endian f64;
//! * `composite_frames.f64`: the 5530-frame × 22-marker composite session
//!   synthesized with the reference model and the 70° visibility cone,
//!   per frame and marker `x, y, z` (NaN when not seen);
//! * `rust_timings.json`: median wall time (s) over RUNS runs (default 15) of
//!   R5 (`simulate_calibration`, 1000 × 100 poses, the reference model) and of
//!   `loo::leave_one_out` over the composite session (all frames), on the
//!   default rayon pool, with the machine's thread count; and the CPU time
//!   (s) of the same work on a 1-thread pool, read from the worker thread's
//!   `/proc/thread-self/schedstat` (time on CPU, ns), which does not count
//!   time spent waiting for a core on a loaded machine; likewise the CPU
//!   time per registration of the 6- and 22-marker bodies (`register`) and of
//!   R6 (6000 poses × 2 collars × 2 models × 7 levels).

use std::io::Write;
use std::time::Instant;
use trackerr_core::Vec3;
use trackerr_core::geometry::{Rigid, rot_x, rot_y};
use trackerr_core::loo::leave_one_out;
use trackerr_core::model::ErrorModel;
use trackerr_core::registration::register;
use trackerr_core::sim::calibration::simulate_calibration;
use trackerr_core::sim::laparoscope::simulate_laparoscope;
use trackerr_core::synth::{
    COMPOSITE_SWEEP_FRAMES, DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, DEFAULT_VISIBILITY_CONE_DEG, LAPAROSCOPE_POSES,
    POINTER_SWEEP_FRAMES, laparoscope_poses, pivot_sweep, synthesize_markers,
};
use trackerr_core::tool::Tool;

#[path = "../tests/common/mod.rs"]
mod common;

/// Seeds of the exported data (the Python side reads the data, it does not re-generate it).
const SWEEP_SEED: u64 = 2024;
const NOISE_SEED: u64 = 7;

fn body_json(tool: &Tool) -> serde_json::Value {
    let v = |p: &Vec3| vec![p.x, p.y, p.z];
    serde_json::json!({
        "name": tool.name,
        "positions": tool.markers.iter().map(|m| v(&m.position)).collect::<Vec<_>>(),
        "normals": tool.markers.iter().map(|m| v(&m.normal.expect("canonical bodies have normals"))).collect::<Vec<_>>(),
        "tip": tool.tip.as_ref().map(v),
    })
}

fn write_f64(path: &std::path::Path, values: impl Iterator<Item = f64>) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    for v in values {
        f.write_all(&v.to_le_bytes())?;
    }
    f.flush()
}

fn median_time(runs: usize, mut f: impl FnMut()) -> f64 {
    f(); // warm-up
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// CPU time of the calling thread, s (`/proc/thread-self/schedstat`, first field, ns).
fn thread_cpu_s() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|t| t.split_whitespace().next().and_then(|v| v.parse::<f64>().ok()))
        .map_or(f64::NAN, |ns| ns * 1e-9)
}

/// Median over `runs` of the calling thread's CPU time per call of `f`
/// repeated `inner` times.
fn cpu_time(runs: usize, inner: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let t0 = thread_cpu_s();
            for _ in 0..inner {
                f();
            }
            (thread_cpu_s() - t0) / inner as f64
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = std::path::PathBuf::from(args.next().unwrap_or_else(|| "bench/data".into()));
    let runs: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(15);
    std::fs::create_dir_all(&dir)?;
    let divot = Vec3::from(DEFAULT_DIVOT);

    let pointer = common::body("standard-pointer");
    let sweep = pivot_sweep(&pointer.tip.unwrap(), &divot, POINTER_SWEEP_FRAMES, DEFAULT_FRAME_RATE_HZ, SWEEP_SEED)?;
    std::fs::write(dir.join("pointer.json"), serde_json::to_string(&body_json(&pointer))?)?;
    write_f64(
        &dir.join("pointer_sweep.f64"),
        sweep.poses.iter().flat_map(|p| {
            let r = p.rotation;
            [r[(0, 0)], r[(0, 1)], r[(0, 2)], r[(1, 0)], r[(1, 1)], r[(1, 2)], r[(2, 0)], r[(2, 1)], r[(2, 2)]]
                .into_iter()
                .chain(p.translation.iter().copied())
        }),
    )?;

    let composite = common::body("composite");
    let comp_sweep =
        pivot_sweep(&composite.tip.unwrap(), &divot, COMPOSITE_SWEEP_FRAMES, DEFAULT_FRAME_RATE_HZ, SWEEP_SEED)?;
    let model = ErrorModel::paper_table3();
    let frames = synthesize_markers(&composite, &comp_sweep, &model, Some(DEFAULT_VISIBILITY_CONE_DEG), NOISE_SEED)?;
    std::fs::write(dir.join("composite.json"), serde_json::to_string(&body_json(&composite))?)?;
    write_f64(
        &dir.join("composite_frames.f64"),
        frames.positions.iter().zip(&frames.seen).flat_map(|(x, &s)| {
            let x = if s { *x } else { Vec3::repeat(f64::NAN) };
            [x.x, x.y, x.z]
        }),
    )?;

    let models = vec![("paper-table3".to_string(), model.clone())];
    let r5_stats = simulate_calibration(&pointer, &sweep.poses, &models, 100, 1000, NOISE_SEED, None)?;
    let r5 = median_time(runs, || {
        simulate_calibration(&pointer, &sweep.poses, &models, 100, 1000, NOISE_SEED, None).unwrap();
    });
    let (reference, normals) = (composite.positions(), common::normals(&composite));
    let samples = leave_one_out(&reference, &normals, &frames, false)?.len();
    let loo = median_time(runs, || {
        leave_one_out(&reference, &normals, &frames, false).unwrap();
    });
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let r5_cpu = one.install(|| {
        cpu_time(runs, 1, || {
            simulate_calibration(&pointer, &sweep.poses, &models, 100, 1000, NOISE_SEED, None).unwrap();
        })
    });
    let loo_cpu = one.install(|| {
        cpu_time(runs, 1, || {
            leave_one_out(&reference, &normals, &frames, false).unwrap();
        })
    });
    let collars = [common::body("collar-flat"), common::body("collar-bumpy")];
    let lap = laparoscope_poses(LAPAROSCOPE_POSES, 3);
    let lap_models = vec![
        ("two-component".to_string(), model.clone()),
        ("model-2".to_string(), ErrorModel::independent(Vec3::new(0.029, 0.024, 0.172))),
    ];
    let r6_cpu = one.install(|| {
        cpu_time(runs, 1, || {
            simulate_laparoscope(&collars, &lap_models, &lap, &[0, 1, 2, 3, 4, 5, 6], None, 7, None).unwrap();
        })
    });
    // Fastest of the runs, wall time on one thread (docs/performance.md
    // "Batched kernels"): the least disturbed by other work on the machine,
    // and finer than the CPU time, which some kernels count in 4 ms ticks.
    let fastest = |f: &mut dyn FnMut()| {
        f();
        (0..runs.max(5))
            .map(|_| {
                let t0 = Instant::now();
                f();
                t0.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let r5_min = one.install(|| {
        fastest(&mut || {
            simulate_calibration(&pointer, &sweep.poses, &models, 100, 1000, NOISE_SEED, None).unwrap();
        })
    });
    let r6_min = one.install(|| {
        fastest(&mut || {
            simulate_laparoscope(&collars, &lap_models, &lap, &[0, 1, 2, 3, 4, 5, 6], None, 7, None).unwrap();
        })
    });
    let truth = Rigid { rotation: rot_x(23.0) * rot_y(-11.0), translation: Vec3::new(-235.0, -140.0, -2100.0) };
    let reg_cpu = |tool: &Tool| {
        let p = tool.positions();
        let x: Vec<Vec3> =
            p.iter().enumerate().map(|(i, q)| truth.apply(q) + Vec3::new(0.03, 0.02, 0.1) * (i as f64).sin()).collect();
        cpu_time(runs, 100_000, || {
            std::hint::black_box(register(std::hint::black_box(&p), std::hint::black_box(&x)).unwrap());
        })
    };
    let (reg6, reg22) = (reg_cpu(&pointer), reg_cpu(&composite));
    let timings = serde_json::json!({
        "r5_1000x100_cpu_1_thread_s": r5_cpu,
        "loo_composite_cpu_1_thread_s": loo_cpu,
        "r6_6000x2x2x7_cpu_1_thread_s": r6_cpu,
        "r5_1000x100_fastest_1_thread_s": r5_min,
        "r6_6000x2x2x7_fastest_1_thread_s": r6_min,
        "register_6_markers_cpu_s": reg6,
        "register_22_markers_cpu_s": reg22,
        "threads": rayon::current_num_threads(),
        "runs": runs,
        "r5_1000x100_s": r5,
        "r5_pts_rms_mean_mm": r5_stats[0].pts_rms_mm.mean,
        "r5_e_cal_mean_mm": r5_stats[0].e_cal_mm.mean,
        "loo_composite_s": loo,
        "loo_samples": samples,
        "composite_frames": frames.len(),
        "composite_markers": frames.n_markers,
    });
    std::fs::write(dir.join("rust_timings.json"), serde_json::to_string_pretty(&timings)?)?;
    println!("{}", serde_json::to_string_pretty(&timings)?);
    Ok(())
}
