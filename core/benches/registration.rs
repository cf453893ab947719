//! Benchmark of one registration (docs/method.md §3.1), the inner loop of every
//! simulation: the standard pointer (6 IREDs, target ≤ 0.3 µs) and the
//! composite body (22 active IREDs, target ≤ 0.6 µs), each on noisy
//! measurements, through the public API `register` and through
//! `CrossCovariance::solve`.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use trackerr_core::Vec3;
use trackerr_core::geometry::{Rigid, rot_x, rot_y, rot_z};
use trackerr_core::registration::{CrossCovariance, register};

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
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
