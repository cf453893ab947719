//! Benchmarks of the Monte-Carlo simulations of docs/method.md §5 (claims R5,
//! R6; paper §8): 1000 calibrations × 100 poses of the standard pointer under
//! one model (target ≤ 50 ms), and 6000 laparoscope poses × 2 collars ×
//! 2 models × 7 obscuration levels (target ≤ 100 ms). Each also on one thread.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use trackerr_core::Vec3;
use trackerr_core::model::ErrorModel;
use trackerr_core::sim::calibration::simulate_calibration;
use trackerr_core::sim::laparoscope::simulate_laparoscope;
use trackerr_core::synth::{DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, POINTER_SWEEP_FRAMES, pivot_sweep};

#[path = "../tests/common/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let pointer = common::body("standard-pointer");
    let sweep =
        pivot_sweep(&pointer.tip.unwrap(), &Vec3::from(DEFAULT_DIVOT), POINTER_SWEEP_FRAMES, DEFAULT_FRAME_RATE_HZ, 1)
            .unwrap()
            .poses;
    let one_model = vec![("two-component".to_string(), ErrorModel::paper_table3())];
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let mut g = c.benchmark_group("sim");
    g.sample_size(20);
    let r5 = || simulate_calibration(&pointer, black_box(&sweep), &one_model, 100, 1000, 7, None).unwrap();
    g.bench_function("r5_1000x100_one_model", |b| b.iter(r5));
    g.bench_function("r5_1000x100_one_model_1_thread", |b| b.iter(|| one.install(r5)));

    let (collars, poses, models, levels) = common::r6_workload();
    let r6 = || simulate_laparoscope(&collars, &models, black_box(&poses), &levels, None, 7, None).unwrap();
    g.bench_function("r6_6000x2x2x7", |b| b.iter(r6));
    g.bench_function("r6_6000x2x2x7_1_thread", |b| b.iter(|| one.install(r6)));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
