//! Benchmark of the joint body + pose + systematic fit (docs/joint-estimation.md,
//! `trackerr_core::joint`) on a 5530-frame composite pivot sweep with the
//! reference model (docs/method.md §5), from a nominal geometry off by up to
//! 2 mm per marker. Target: under 2 s per fit.

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::Duration;
use trackerr_core::Vec3;
use trackerr_core::joint::{JointOptions, fit_joint};
use trackerr_core::model::{Domain, ErrorModel};
use trackerr_core::synth::{
    COMPOSITE_SWEEP_FRAMES, DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, DEFAULT_VISIBILITY_CONE_DEG, pivot_sweep,
    synthesize_markers,
};

#[path = "../tests/common/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let tool = common::body("composite");
    let normals = common::normals(&tool);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let nominal: Vec<Vec3> = tool
        .positions()
        .iter()
        .map(|p| {
            p + Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * 1.15
        })
        .collect();
    let poses = pivot_sweep(
        &tool.tip.unwrap(),
        &Vec3::from(DEFAULT_DIVOT),
        COMPOSITE_SWEEP_FRAMES,
        DEFAULT_FRAME_RATE_HZ,
        2024,
    )
    .unwrap();
    // The cubic's domain widened to ±90° so that the sweep's truth is the
    // cubic at every seen angle, as in tests/joint_estimation.rs: clamped at
    // ±60° it is outside the fitted family and the fit takes 16 steps, not 9.
    let mut model = ErrorModel::paper_table3();
    model.systematic.as_mut().unwrap().domain = Domain { theta: [-90.0, 90.0], phi: [-90.0, 90.0] };
    let frames = synthesize_markers(&tool, &poses, &model, Some(DEFAULT_VISIBILITY_CONE_DEG), 7).unwrap();
    let options = JointOptions::default();
    let fit = fit_joint(&nominal, &normals, &frames, &options).unwrap();
    eprintln!(
        "{} frames, {} samples, {} iterations, converged {}",
        fit.frames_used.len(),
        fit.samples,
        fit.iterations,
        fit.converged
    );
    let mut g = c.benchmark_group("composite_5530");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    g.bench_function("fit_joint", |b| {
        b.iter(|| fit_joint(black_box(&nominal), &normals, black_box(&frames), &options).unwrap())
    });
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    g.bench_function("fit_joint_1_thread", |b| {
        b.iter(|| one.install(|| fit_joint(black_box(&nominal), &normals, black_box(&frames), &options).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
