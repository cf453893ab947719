//! Benchmark of the leave-one-out inner loop (docs/method.md §3.5) and the
//! systematic fit (§3.6) on a 5530-frame composite pivot sweep (§5).

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use trackerr_core::Vec3;
use trackerr_core::loo::leave_one_out;
use trackerr_core::model::ErrorModel;
use trackerr_core::synth::{
    COMPOSITE_SWEEP_FRAMES, DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, DEFAULT_VISIBILITY_CONE_DEG, pivot_sweep,
    synthesize_markers,
};
use trackerr_core::systematic_fit::fit_paper;

#[path = "../tests/common/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let tool = common::body("composite");
    let normals = common::normals(&tool);
    let reference = tool.positions();
    let poses = pivot_sweep(
        &tool.tip.unwrap(),
        &Vec3::from(DEFAULT_DIVOT),
        COMPOSITE_SWEEP_FRAMES,
        DEFAULT_FRAME_RATE_HZ,
        2024,
    )
    .unwrap();
    let frames =
        synthesize_markers(&tool, &poses, &ErrorModel::paper_table3(), Some(DEFAULT_VISIBILITY_CONE_DEG), 7).unwrap();
    let samples = leave_one_out(&reference, &normals, &frames, true).unwrap();
    let all = leave_one_out(&reference, &normals, &frames, false).unwrap();
    eprintln!("{} frames: {} samples from all frames, {} from all-seen frames", frames.len(), all.len(), samples.len());
    let mut g = c.benchmark_group("composite_5530");
    g.bench_function("leave_one_out_all_frames", |b| {
        b.iter(|| leave_one_out(black_box(&reference), &normals, black_box(&frames), false).unwrap())
    });
    g.bench_function("leave_one_out_all_seen_only", |b| {
        b.iter(|| leave_one_out(black_box(&reference), &normals, black_box(&frames), true).unwrap())
    });
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    g.bench_function("leave_one_out_all_frames_1_thread", |b| {
        b.iter(|| one.install(|| leave_one_out(black_box(&reference), &normals, black_box(&frames), false).unwrap()))
    });
    g.bench_function("fit_paper_all_seen_samples", |b| b.iter(|| fit_paper(black_box(&samples)).unwrap()));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
