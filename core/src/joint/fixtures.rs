//! Sessions shared by the tests of the `joint` module: a small body with
//! varied normals, a sweep like docs/method.md §5 with the reference
//! systematic function and chosen noise, a perturbed nominal, and Table 4's
//! shape statistic (docs/method.md §4).

use crate::angles::theta_phi_deg;
use crate::frames::MarkerFrames;
use crate::geometry::{Vec3, rot_x, rot_y, rot_z};
use crate::model::{Systematic, table4_mean_abs};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// A small body with varied normals (cross-like, 10 markers).
pub(super) fn small_body() -> (Vec<Vec3>, Vec<Vec3>) {
    let mut p = Vec::new();
    let mut n = Vec::new();
    for i in 0..10 {
        let a = i as f64 * 0.7;
        p.push(Vec3::new(60.0 * a.cos(), 50.0 * a.sin() + 3.0 * i as f64, 20.0 * (i % 3) as f64));
        n.push(rot_x(25.0 * (1.3 * a).sin()) * rot_y(30.0 * (0.9 * a).cos()) * Vec3::z());
    }
    (p, n)
}

pub(super) fn truth_systematic() -> Systematic {
    crate::model::ErrorModel::paper_table3().systematic.unwrap()
}

/// Frames of a sweep like docs/method.md §5 (all markers seen), with `f`
/// and independent noise of σ per axis. `f` is its polynomial itself, not
/// clamped to its domain as `Systematic::eval` is: the sweep goes beyond
/// ±60°, and the tests need the truth inside the fitted family.
pub(super) fn frames(
    body: &[Vec3],
    normals: &[Vec3],
    f: &Systematic,
    sigma: Vec3,
    n: usize,
    seed: u64,
) -> MarkerFrames {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = MarkerFrames::new(body.len());
    for j in 0..n {
        let t = j as f64 / 30.0;
        let alpha = 18.0 + 23.0 * ((std::f64::consts::TAU * t / 23.0).sin() + (std::f64::consts::TAU * t / 9.7).sin());
        let beta = -4.0 + 22.0 * ((std::f64::consts::TAU * t / 17.0).sin() + (std::f64::consts::TAU * t / 7.3).sin());
        let gamma = 10.0 * (std::f64::consts::TAU * t / 31.0).sin();
        let r = rot_x(alpha) * rot_y(beta) * rot_z(gamma);
        let tr = Vec3::new(-235.0, -140.0, -2206.0) - r * Vec3::new(0.0, -130.0, 0.0);
        let pos = body.iter().zip(normals).map(|(p, nn)| {
            let (th, ph) = theta_phi_deg(&(r * nn));
            let noise = Vec3::new(
                rng.sample::<f64, _>(StandardNormal),
                rng.sample::<f64, _>(StandardNormal),
                rng.sample::<f64, _>(StandardNormal),
            );
            Some(r * p + tr + f.eval_polynomial(th, ph) + noise.component_mul(&sigma))
        });
        out.push(t, pos.collect::<Vec<_>>());
    }
    out
}

pub(super) fn perturbed(body: &[Vec3], mm: f64, seed: u64) -> Vec<Vec3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    body.iter()
        .map(|p| {
            p + Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * mm
                / 3f64.sqrt()
        })
        .collect()
}

pub(super) fn shape_error_percent(est: &Systematic, truth: &Systematic) -> Vec3 {
    let d = table4_mean_abs(|t, p| est.eval_shape(t, p) - truth.eval_shape(t, p), 45.0);
    let m = table4_mean_abs(|t, p| truth.eval_shape(t, p), 45.0);
    d.component_div(&m) * 100.0
}
