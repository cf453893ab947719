//! Benchmark of one registration (docs/method.md §3.1), the inner loop of every
//! simulation: the standard pointer (6 IREDs, target ≤ 0.3 µs) and the
//! composite body (22 active IREDs, target ≤ 0.6 µs), each on noisy
//! measurements, through the public API `register` and through
//! `CrossCovariance::solve`; and the batched kernels of the Monte-Carlo
//! (docs/performance.md "Batched kernels"): four solves one by one against
//! `batch::solve_x4`, and four `rotation_near` against `batch::rotation_near_x4`,
//! each batched kernel also in the baseline (SSE2) build that runs without AVX2.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use trackerr_core::Vec3;
use trackerr_core::batch::{F4, M3x4, has_avx2, rotation_near_x4, rotation_near_x4_avx2, solve_x4};
use trackerr_core::geometry::{Rigid, rot_x, rot_y, rot_z};
use trackerr_core::registration::{CrossCovariance, register, rotation_near};

#[path = "../tests/common/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let truth =
        Rigid { rotation: rot_x(23.0) * rot_y(-11.0) * rot_z(5.0), translation: Vec3::new(-235.0, -140.0, -2100.0) };
    let mut g = c.benchmark_group("registration");
    for body in ["standard-pointer", "composite"] {
        let tool = common::body(body);
        let p = tool.positions();
        let x: Vec<Vec3> = p
            .iter()
            .enumerate()
            .map(|(i, q)| {
                let a = i as f64;
                truth.apply(q) + Vec3::new(0.03 * a.sin(), 0.02 * a.cos(), 0.1 * (1.7 * a).sin())
            })
            .collect();
        let n = p.len();
        g.bench_function(format!("register_{n}_markers"), |b| {
            b.iter(|| register(black_box(&p), black_box(&x)).unwrap())
        });
        let acc = |p: &[Vec3], x: &[Vec3]| {
            let mut acc = CrossCovariance::new(p[0], x[0]);
            for (a, b) in p.iter().zip(x) {
                acc.add(a, b);
            }
            acc
        };
        g.bench_function(format!("cross_covariance_solve_{n}_markers"), |b| {
            b.iter(|| acc(black_box(&p), black_box(&x)).solve().unwrap())
        });
        // Four slightly different frames: the batched kernels against one by one.
        let accs: [CrossCovariance; 4] = std::array::from_fn(|k| {
            let x: Vec<Vec3> = x.iter().map(|v| v + Vec3::new(0.01, -0.02, 0.03) * k as f64).collect();
            acc(&p, &x)
        });
        g.bench_function(format!("4_solves_one_by_one_{n}_markers"), |b| {
            b.iter(|| black_box(&accs).map(|a| a.solve().unwrap()))
        });
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        fn solve_avx2(accs: &[CrossCovariance; 4]) -> [Rigid; 4] {
            solve_x4(accs).unwrap()
        }
        g.bench_function(format!("solve_x4_sse2_{n}_markers"), |b| b.iter(|| solve_x4(black_box(&accs)).unwrap()));
        g.bench_function(format!("solve_x4_{n}_markers"), |b| {
            // SAFETY: only with AVX2.
            b.iter(|| {
                if has_avx2() { unsafe { solve_avx2(black_box(&accs)) } } else { solve_x4(black_box(&accs)).unwrap() }
            })
        });
    }
    // rotation_near from the true rotation (R5's registration).
    let hs: [trackerr_core::Mat3; 4] = std::array::from_fn(|k| {
        let s = trackerr_core::Mat3::from_diagonal(&Vec3::new(1800.0, 1400.0, 30.0 + k as f64));
        s * truth.rotation.transpose() + trackerr_core::Mat3::from_element(0.7 * k as f64)
    });
    let pack = |m: &[trackerr_core::Mat3; 4]| -> M3x4 {
        std::array::from_fn(|r| std::array::from_fn(|c| F4::from_fn(|k| m[k][(r, c)])))
    };
    let (h4, g4) = (pack(&hs), pack(&[truth.rotation; 4]));
    g.bench_function("4_rotation_near_one_by_one", |b| {
        b.iter(|| black_box(&hs).map(|h| rotation_near(&h, &truth.rotation).unwrap()))
    });
    g.bench_function("rotation_near_x4_sse2", |b| b.iter(|| rotation_near_x4(black_box(&h4), black_box(&g4)).unwrap()));
    g.bench_function("rotation_near_x4", |b| {
        // SAFETY: only with AVX2.
        b.iter(|| {
            if has_avx2() {
                unsafe { rotation_near_x4_avx2(black_box(&h4), black_box(&g4)).unwrap() }
            } else {
                rotation_near_x4(black_box(&h4), black_box(&g4)).unwrap()
            }
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
