//! R6 and R7, the laparoscope-collar simulation of the paper's §8.2
//! (Figs 14–17), exactly as docs/method.md §5 "Laparoscope" fixes it.
//!
//! For every pose (e.g. [`crate::synth::laparoscope_poses`], 6000 of them),
//! collar and model, the 12 IREDs are perturbed once (systematic part from
//! each IRED's true normal `R·n`, random part with the full covariance);
//! then, for every obscuration level `k`, a run of `k` IREDs adjacent in
//! azimuth order around the ring, starting at a uniformly drawn IRED (drawn
//! anew for every pose and level), is hidden, the visible IREDs are
//! registered to the collar geometry (docs/method.md §3.1) and the collar's
//! `target` (200 mm beyond the lens) is mapped with the estimate. The
//! projected error is the target error's component perpendicular to the true
//! scope axis `R·ẑ`; its RMS over poses is reported (Fig. 16). The distance
//! sweep (R7, Fig. 17) maps points at the given distances along the scope
//! axis from the centroid of the IREDs actually seen (where the error is purely
//! translational, like the paper's 0 mm point), with
//! [`DISTANCE_SWEEP_OBSCURED`] IREDs hidden.
//!
//! Collars and models share each chunk's random numbers (common random
//! numbers), so flat and bumpy see the same noise and the same obscured runs;
//! the noise of a pose is shared across obscuration levels, which
//! docs/method.md §5 allows (the RMS does not depend on it).
//!
//! θ, φ of each IRED's true normal are computed four poses at a time by
//! [`crate::batch_angles`] (the definitions of docs/method.md §2, within a few
//! ulp of the C library's `atan2`).
//!
//! Random numbers, per pose: the 3 × 12 standard normals `z` of the
//! perturbation in one call of the bulk ziggurat
//! ([`super::normal::fill_standard_normal`], marker by marker, x, y, z), then
//! the first hidden IRED of every level and of the distance sweep.

use super::normal::fill_standard_normal;
use super::parallel::{Progress, run_chunks};
use super::{SimError, validate_models};
#[cfg(target_arch = "x86_64")]
use crate::batch::has_avx2;
use crate::batch::{CrossCovariance4, F4, LANES, Rigid4};
use crate::batch_angles::{eval_x4, theta_phi_deg_x4};
use crate::geometry::{Rigid, Vec3, centroid};
#[cfg(target_arch = "x86_64")]
use crate::lanes::Avx4;
use crate::lanes::Lane4;
use crate::model::ErrorModel;
#[cfg(test)]
use crate::registration::CrossCovariance;
use crate::synth::FleSampler;
use crate::tool::Tool;
use rand::Rng;
use serde::Serialize;

/// Poses per random stream (fixed: part of the reproducibility contract).
pub const POSES_PER_CHUNK: usize = 200;
/// IREDs hidden in the distance sweep: 5 of 12 seen (paper §8.2, Fig. 17).
pub const DISTANCE_SWEEP_OBSCURED: usize = 7;
/// Name of the collar target whose projected error is reported (docs/method.md §5:
/// 200 mm beyond the lens, collar frame (0, 0, 380)).
pub const TARGET_NAME: &str = "target";

/// One row of Fig. 16 (docs/api.md `simulate_laparoscope` result `rows[]`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LaparoscopeRow {
    /// Collar (tool) name.
    pub collar: String,
    /// Model label.
    pub model: String,
    /// IREDs obscured.
    pub obscured: usize,
    /// RMS over poses of the target error perpendicular to the scope axis, mm.
    pub rms_projected_error_mm: f64,
}

/// One point of Fig. 17 (docs/api.md `simulate_laparoscope` result `distance_sweep[]`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DistanceRow {
    /// Collar (tool) name.
    pub collar: String,
    /// Model label.
    pub model: String,
    /// Distance of the point along the scope axis from the centroid of the IREDs seen, mm.
    pub distance_mm: f64,
    /// RMS projected error with [`DISTANCE_SWEEP_OBSCURED`] IREDs hidden, mm.
    pub rms_projected_error_mm: f64,
}

/// Result of [`simulate_laparoscope`] (docs/api.md `simulate_laparoscope`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LaparoscopeResult {
    /// For each collar, model and obscuration level, in that nesting order.
    pub rows: Vec<LaparoscopeRow>,
    /// For each collar, model and distance, when distances were requested.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub distance_sweep: Option<Vec<DistanceRow>>,
}

/// The laparoscope simulation of docs/method.md §5 (claims R6 and R7; paper
/// §8.2, Figs 16 and 17).
///
/// `collars` need marker normals and a target named [`TARGET_NAME`]; the
/// scope axis is the collar frame's +z. `poses` are collar-to-tracker
/// transforms. Every level in `obscured` must leave at least 3 IREDs of every
/// collar. With `distances_mm`, the distance sweep runs too (7 obscured).
///
/// Bit-for-bit reproducible from the inputs and `seed`, for any thread count:
/// poses run in chunks of [`POSES_PER_CHUNK`], chunk `c` on its own ChaCha8
/// stream ([`super::parallel`]), sums reduced in chunk order. `progress` is
/// called after every chunk; returning `false` cancels.
pub fn simulate_laparoscope(
    collars: &[Tool],
    models: &[(String, ErrorModel)],
    poses: &[Rigid],
    obscured: &[usize],
    distances_mm: Option<&[f64]>,
    seed: u64,
    progress: Option<Progress<'_>>,
) -> Result<LaparoscopeResult, SimError> {
    validate_models(models)?;
    if collars.is_empty() {
        return Err(SimError::InvalidParameter { name: "collars", reason: "at least one collar is needed".into() });
    }
    if poses.is_empty() {
        return Err(SimError::InvalidParameter { name: "poses", reason: "at least one pose is needed".into() });
    }
    if !poses.iter().all(|p| p.rotation.iter().chain(p.translation.iter()).all(|v| v.is_finite())) {
        return Err(SimError::InvalidParameter { name: "poses", reason: "contain a non-finite value".into() });
    }
    if obscured.is_empty() && distances_mm.is_none() {
        return Err(SimError::InvalidParameter { name: "obscured", reason: "no level and no distance sweep".into() });
    }
    if let Some(d) = distances_mm
        && (d.is_empty() || !d.iter().all(|v| v.is_finite()))
    {
        return Err(SimError::InvalidParameter { name: "distances_mm", reason: "must be non-empty and finite".into() });
    }
    let rings: Vec<Ring> =
        collars.iter().map(|c| Ring::new(c, obscured, distances_mm.is_some())).collect::<Result<_, _>>()?;
    let samplers: Vec<FleSampler<'_>> = models.iter().map(|(_, m)| FleSampler::new(m)).collect();
    let distances = distances_mm.unwrap_or(&[]);
    let (n_levels, n_dist) = (obscured.len(), distances.len());
    let cells = collars.len() * models.len();

    let chunks = run_chunks(poses.len(), POSES_PER_CHUNK, seed, progress, |chunk| {
        let mut level_sums = vec![0.0; cells * n_levels];
        let mut dist_sums = vec![0.0; cells * n_dist];
        // Every cell would draw the same numbers from the chunk's stream
        // (common random numbers): draw them once per IRED count.
        let mut draws: Vec<Draws> = Vec::new();
        let starts_per_pose = n_levels + usize::from(n_dist > 0);
        for (c, ring) in rings.iter().enumerate() {
            let n = ring.bodies.len();
            let d = match draws.iter().position(|d| d.n == n) {
                Some(i) => i,
                None => {
                    draws.push(Draws::new(&mut chunk.rng(), n, chunk.items.len(), starts_per_pose));
                    draws.len() - 1
                }
            };
            let mut lanes = Lanes::new(n, n_levels);
            for (k, sampler) in samplers.iter().enumerate() {
                let cell = c * models.len() + k;
                ring.poses(
                    &poses[chunk.items.clone()],
                    sampler,
                    obscured,
                    distances,
                    &mut lanes,
                    &draws[d],
                    &mut level_sums[cell * n_levels..(cell + 1) * n_levels],
                    &mut dist_sums[cell * n_dist..(cell + 1) * n_dist],
                )?;
            }
        }
        Ok::<_, SimError>((level_sums, dist_sums))
    })?;

    let (mut level_sums, mut dist_sums) = (vec![0.0; cells * n_levels], vec![0.0; cells * n_dist]);
    for chunk in chunks {
        let (l, d) = chunk?;
        level_sums.iter_mut().zip(&l).for_each(|(a, b)| *a += b);
        dist_sums.iter_mut().zip(&d).for_each(|(a, b)| *a += b);
    }
    let n = poses.len() as f64;
    let mut rows = Vec::with_capacity(cells * n_levels);
    let mut sweep = Vec::with_capacity(cells * n_dist);
    for (c, collar) in collars.iter().enumerate() {
        for (k, (label, _)) in models.iter().enumerate() {
            let cell = c * models.len() + k;
            for (l, &level) in obscured.iter().enumerate() {
                rows.push(LaparoscopeRow {
                    collar: collar.name.clone(),
                    model: label.clone(),
                    obscured: level,
                    rms_projected_error_mm: (level_sums[cell * n_levels + l] / n).sqrt(),
                });
            }
            for (l, &d) in distances.iter().enumerate() {
                sweep.push(DistanceRow {
                    collar: collar.name.clone(),
                    model: label.clone(),
                    distance_mm: d,
                    rms_projected_error_mm: (dist_sums[cell * n_dist + l] / n).sqrt(),
                });
            }
        }
    }
    Ok(LaparoscopeResult { rows, distance_sweep: distances_mm.map(|_| sweep) })
}

/// A collar prepared for the simulation.
struct Ring {
    bodies: Vec<Vec3>,
    normals: Vec<Vec3>,
    /// For each IRED, the first IRED with the same normal (its f(θ, φ) is the same).
    same_normal: Vec<usize>,
    /// Marker indices in azimuth order around the collar centroid (about +z).
    azimuth_order: Vec<usize>,
    /// [`Self::azimuth_order`] twice, so that a run starting anywhere needs no modulo.
    azimuth_twice: Vec<usize>,
    /// The IREDs in every lane (the tool-frame side of the batched sums).
    bodies_x4: Vec<[F4; 3]>,
    centroid: Vec3,
    target: Vec3,
}

/// What [`Ring::poses`] keeps of the [`LANES`] poses of a batch: the truth,
/// the standard normals of each, the measured IREDs and their sums
/// (structure of arrays, lane `k` the `k`-th pose), and the first hidden
/// IRED of every level (and of the distance sweep, last) of each.
struct Lanes {
    truth: [Rigid; LANES],
    /// Lane `k`'s `3n` normals at `k·3n..(k+1)·3n`.
    z: Vec<f64>,
    /// `f(θ, φ)` of each IRED, lane-wise.
    f: Vec<[F4; 3]>,
    measured: Vec<[F4; 3]>,
    all: CrossCovariance4,
    starts: [Vec<usize>; LANES],
}

impl Lanes {
    fn new(n: usize, levels: usize) -> Self {
        let zero = [F4::splat(0.0); 3];
        Self {
            truth: [Rigid::identity(); LANES],
            z: vec![0.0; LANES * 3 * n],
            f: vec![zero; n],
            measured: vec![zero; n],
            all: CrossCovariance4::new(zero, zero),
            starts: std::array::from_fn(|_| Vec::with_capacity(levels + 1)),
        }
    }
}

/// The random numbers of a chunk's poses for a collar of `n` IREDs, drawn
/// once from the chunk's stream in pose order — per pose the `3n` standard
/// normals of the perturbation, then the first hidden IRED of every level
/// and of the distance sweep — and shared by every collar of `n` IREDs and
/// every model (the common random numbers of docs/method.md §5): each of
/// them would draw exactly these from a fresh copy of the stream.
struct Draws {
    n: usize,
    starts_per_pose: usize,
    z: Vec<f64>,
    starts: Vec<usize>,
}

impl Draws {
    fn new<R: Rng>(rng: &mut R, n: usize, poses: usize, starts_per_pose: usize) -> Self {
        let mut z = vec![0.0; poses * 3 * n];
        let mut starts = Vec::with_capacity(poses * starts_per_pose);
        for pose in z.chunks_exact_mut(3 * n) {
            fill_standard_normal(rng, pose);
            for _ in 0..starts_per_pose {
                starts.push(rng.random_range(0..n));
            }
        }
        Self { n, starts_per_pose, z, starts }
    }
}

/// Per-chunk buffers, reused across poses (no allocation per pose).
#[cfg(test)]
struct Buffers {
    perfect: Vec<Vec3>,
    normals: Vec<Vec3>,
    measured: Vec<Vec3>,
}

#[cfg(test)]
impl Buffers {
    fn new(n: usize) -> Self {
        Self { perfect: vec![Vec3::zeros(); n], normals: vec![Vec3::zeros(); n], measured: vec![Vec3::zeros(); n] }
    }
}

impl Ring {
    fn new(collar: &Tool, obscured: &[usize], sweep: bool) -> Result<Self, SimError> {
        let fail = |reason: String| SimError::Tool { tool: collar.name.clone(), reason };
        let normals: Vec<Vec3> = collar
            .markers
            .iter()
            .map(|m| m.normal.ok_or_else(|| fail(format!("marker {:?} has no normal", m.id))))
            .collect::<Result<_, _>>()?;
        let target = *collar.targets.get(TARGET_NAME).ok_or_else(|| fail(format!("has no target {TARGET_NAME:?}")))?;
        let bodies = collar.positions();
        let n = bodies.len();
        let most = obscured.iter().copied().chain(sweep.then_some(DISTANCE_SWEEP_OBSCURED)).max().unwrap_or(0);
        if most + 3 > n {
            return Err(SimError::InvalidParameter {
                name: "obscured",
                reason: format!("collar {:?} has {n} IREDs: obscuring {most} leaves fewer than 3", collar.name),
            });
        }
        let c = centroid(&bodies);
        let azimuth = |i: usize| (bodies[i].y - c.y).atan2(bodies[i].x - c.x);
        let mut azimuth_order: Vec<usize> = (0..n).collect();
        azimuth_order.sort_by(|&a, &b| azimuth(a).total_cmp(&azimuth(b)));
        let same_normal = (0..n).map(|i| normals[..i].iter().position(|m| *m == normals[i]).unwrap_or(i)).collect();
        let azimuth_twice = azimuth_order.iter().chain(&azimuth_order).copied().collect();
        let bodies_x4 = bodies.iter().map(|b| [F4::splat(b.x), F4::splat(b.y), F4::splat(b.z)]).collect();
        Ok(Self { bodies, normals, same_normal, azimuth_order, azimuth_twice, bodies_x4, centroid: c, target })
    }

    /// The poses of a chunk (docs/method.md §5 "Laparoscope"), in batches of
    /// [`LANES`]: the random numbers of each pose come from `draws`, drawn in
    /// pose order exactly as [`Self::pose`] draws them (the 3 × 12 normals of
    /// the perturbation, then the first hidden IRED of every level and of the
    /// distance sweep); the perturbation, the sums and every level's
    /// removals and registration run on the four poses at once
    /// ([`CrossCovariance4`], the scalar operations lane by lane) and the
    /// squared projected errors are added in pose order: the sums of the
    /// one-pose-at-a-time loop, bit for bit. In 256-bit registers when the
    /// CPU has AVX2.
    #[allow(clippy::too_many_arguments)]
    fn poses(
        &self,
        poses: &[Rigid],
        sampler: &FleSampler<'_>,
        obscured: &[usize],
        distances: &[f64],
        lanes: &mut Lanes,
        draws: &Draws,
        level_sums: &mut [f64],
        dist_sums: &mut [f64],
    ) -> Result<(), SimError> {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            #[target_feature(enable = "avx2")]
            #[allow(clippy::too_many_arguments)]
            fn avx2(
                ring: &Ring,
                poses: &[Rigid],
                sampler: &FleSampler<'_>,
                obscured: &[usize],
                distances: &[f64],
                lanes: &mut Lanes,
                draws: &Draws,
                level_sums: &mut [f64],
                dist_sums: &mut [f64],
            ) -> Result<(), SimError> {
                ring.poses_body::<Avx4>(poses, sampler, obscured, distances, lanes, draws, level_sums, dist_sums)
            }
            // SAFETY: the CPU has AVX2 (checked at run time).
            return unsafe { avx2(self, poses, sampler, obscured, distances, lanes, draws, level_sums, dist_sums) };
        }
        self.poses_body::<F4>(poses, sampler, obscured, distances, lanes, draws, level_sums, dist_sums)
    }

    /// [`Self::poses`], inlined into the AVX2 build (the sums in the lane
    /// arithmetic `V` = [`Avx4`]) and the baseline one ([`F4`]).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn poses_body<V: Lane4>(
        &self,
        poses: &[Rigid],
        sampler: &FleSampler<'_>,
        obscured: &[usize],
        distances: &[f64],
        lanes: &mut Lanes,
        draws: &Draws,
        level_sums: &mut [f64],
        dist_sums: &mut [f64],
    ) -> Result<(), SimError> {
        let n = self.bodies.len();
        assert_eq!(draws.n, n, "draws for another IRED count");
        let zero = F4::splat(0.0);
        let spp = draws.starts_per_pose;
        for (b, batch) in poses.chunks(LANES).enumerate() {
            for (k, truth) in batch.iter().enumerate() {
                let pose = b * LANES + k;
                lanes.truth[k] = *truth;
                lanes.z[k * 3 * n..(k + 1) * 3 * n].copy_from_slice(&draws.z[pose * 3 * n..(pose + 1) * 3 * n]);
                lanes.starts[k].clear();
                lanes.starts[k].extend_from_slice(&draws.starts[pose * spp..(pose + 1) * spp]);
            }
            // Spare lanes repeat the last pose; their results are dropped.
            let used = batch.len();
            for k in used..LANES {
                lanes.truth[k] = lanes.truth[used - 1];
                lanes.z.copy_within((used - 1) * 3 * n..used * 3 * n, k * 3 * n);
                let (head, tail) = lanes.starts.split_at_mut(k);
                tail[0].clone_from(&head[used - 1]);
            }
            // perturb_frame: x_i = R p_i + T + (L z_i + f(θ_i, φ_i)), θ, φ from R n_i.
            let rot: [[F4; 3]; 3] =
                std::array::from_fn(|r| std::array::from_fn(|c| F4::from_fn(|k| lanes.truth[k].rotation[(r, c)])));
            if let Some(s) = sampler.systematic() {
                // θ, φ and f of each distinct normal R n_i (nalgebra's product order).
                for i in 0..n {
                    let same = self.same_normal[i];
                    lanes.f[i] = if same < i {
                        lanes.f[same]
                    } else {
                        let m = &self.normals[i];
                        let normal: [F4; 3] =
                            std::array::from_fn(|r| rot[r][0] * m.x + rot[r][1] * m.y + rot[r][2] * m.z);
                        let (theta, phi) = theta_phi_deg_x4(&normal);
                        eval_x4(s, theta, phi)
                    };
                }
            }
            let tr: [F4; 3] = std::array::from_fn(|r| F4::from_fn(|k| lanes.truth[k].translation[r]));
            // R p + T in nalgebra's order: ((R_r0 p_0 + R_r1 p_1) + R_r2 p_2) + T_r.
            let apply = |p: &Vec3| -> [F4; 3] {
                std::array::from_fn(|r| rot[r][0] * p.x + rot[r][1] * p.y + rot[r][2] * p.z + tr[r])
            };
            let m = 3 * n;
            for i in 0..n {
                let perfect = apply(&self.bodies[i]);
                let z: [F4; 3] = std::array::from_fn(|c| F4::from_fn(|k| lanes.z[k * m + 3 * i + c]));
                let e: [F4; 3] = match sampler.factor() {
                    Some(l) => std::array::from_fn(|r| l[(r, 0)] * z[0] + l[(r, 1)] * z[1] + l[(r, 2)] * z[2]),
                    None => [zero; 3],
                };
                let fi = lanes.f[i];
                lanes.measured[i] = std::array::from_fn(|r| {
                    if sampler.has_systematic() { perfect[r] + (e[r] + fi[r]) } else { perfect[r] + e[r] }
                });
            }
            let c = &self.centroid;
            let mut all = CrossCovariance4::new([F4::splat(c.x), F4::splat(c.y), F4::splat(c.z)], apply(c));
            for (p, x) in self.bodies_x4.iter().zip(&lanes.measured) {
                all.add_in::<V>(p, x);
            }
            lanes.all = all;
            let truth = Rigid4 { rotation: rot, translation: tr };
            let axis = truth.rotate(&[zero, zero, F4::splat(1.0)]);
            let target = [0, 1, 2].map(|c| F4::splat(self.target[c]));
            let truth_target = truth.apply(&target);
            for (l, (sum, &hide)) in level_sums.iter_mut().zip(obscured).enumerate() {
                let est = self.register_obscured_x4::<V>(lanes, l, hide)?;
                let e = Self::projected_sq_x4(&est.apply(&target), &truth_target, &axis);
                for k in 0..used {
                    *sum += e.0[k];
                }
            }
            if !distances.is_empty() {
                let draw = obscured.len();
                let est = self.register_obscured_x4::<V>(lanes, draw, DISTANCE_SWEEP_OBSCURED)?;
                let seen: [Vec3; LANES] =
                    std::array::from_fn(|k| self.seen_centroid(lanes.starts[k][draw], DISTANCE_SWEEP_OBSCURED));
                for (sum, d) in dist_sums.iter_mut().zip(distances) {
                    let point: [F4; 3] = std::array::from_fn(|c| F4::from_fn(|k| (seen[k] + Vec3::z() * *d)[c]));
                    let e = Self::projected_sq_x4(&est.apply(&point), &truth.apply(&point), &axis);
                    for k in 0..used {
                        *sum += e.0[k];
                    }
                }
            }
        }
        Ok(())
    }

    /// [`Self::register_obscured`] of the [`LANES`] poses of a batch, with the
    /// first hidden IRED of draw `draw` of each: the `k` IREDs are removed
    /// from a copy of the batch's sums, one per lane at a time.
    #[inline(always)]
    fn register_obscured_x4<V: Lane4>(&self, lanes: &Lanes, draw: usize, k: usize) -> Result<Rigid4, SimError> {
        let mut acc = lanes.all;
        for t in 0..k {
            let idx: [usize; LANES] = std::array::from_fn(|lane| self.azimuth_twice[lanes.starts[lane][draw] + t]);
            let p: [F4; 3] = std::array::from_fn(|c| F4::from_fn(|lane| self.bodies[idx[lane]][c]));
            let x: [F4; 3] = std::array::from_fn(|c| F4::from_fn(|lane| lanes.measured[idx[lane]][c].0[lane]));
            acc.remove_in::<V>(&p, &x);
        }
        Ok(acc.solve_in::<V>()?)
    }

    /// The collar-frame centroid of the IREDs seen when the run of `k` starting
    /// at azimuth position `start` is hidden (as [`Self::register_obscured`] computes it).
    fn seen_centroid(&self, start: usize, k: usize) -> Vec3 {
        let n = self.bodies.len();
        let mut hidden = Vec3::zeros();
        for t in 0..k {
            hidden += self.bodies[self.azimuth_order[(start + t) % n]];
        }
        (self.centroid * n as f64 - hidden) / (n - k) as f64
    }

    /// Hides the run of `k` IREDs in azimuth order starting at a uniformly
    /// drawn IRED, registers the rest, and returns the estimated pose and the
    /// collar-frame centroid of the IREDs seen. `all`
    /// holds every IRED's correspondence; the hidden ones are removed from a
    /// copy (O(k), [`CrossCovariance::remove`]). The registration is the exact
    /// least-squares one ([`CrossCovariance::solve`]). The reference of
    /// [`Self::register_obscured_x4`].
    #[cfg(test)]
    fn register_obscured<R: Rng>(
        &self,
        all: &CrossCovariance,
        k: usize,
        b: &Buffers,
        rng: &mut R,
    ) -> Result<(Rigid, Vec3), SimError> {
        let n = self.bodies.len();
        let start = rng.random_range(0..n);
        let mut acc = *all;
        let mut hidden = Vec3::zeros();
        for t in 0..k {
            let i = self.azimuth_order[(start + t) % n];
            acc.remove(&self.bodies[i], &b.measured[i]);
            hidden += self.bodies[i];
        }
        let seen_centroid = (self.centroid * n as f64 - hidden) / (n - k) as f64;
        Ok((acc.solve()?, seen_centroid))
    }

    /// Squared projected error of the tool-frame point `t`: the component of
    /// `est(t) − truth(t)` perpendicular to the true axis `axis`.
    #[cfg(test)]
    fn projected_sq(truth: &Rigid, est: &Rigid, axis: &Vec3, t: &Vec3) -> f64 {
        let e = est.apply(t) - truth.apply(t);
        (e - axis * axis.dot(&e)).norm_squared()
    }

    /// [`Self::projected_sq`] of four poses, from the mapped points `est(t)`
    /// and `truth(t)`: lane by lane its bits (nalgebra's orders of `dot` and
    /// `norm_squared`, `(a₀b₀ + a₁b₁) + a₂b₂`).
    #[inline(always)]
    fn projected_sq_x4(est: &[F4; 3], truth: &[F4; 3], axis: &[F4; 3]) -> F4 {
        let e: [F4; 3] = std::array::from_fn(|c| est[c] - truth[c]);
        let along = axis[0] * e[0] + axis[1] * e[1] + axis[2] * e[2];
        let p: [F4; 3] = std::array::from_fn(|c| e[c] - axis[c] * along);
        p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    }

    /// One pose: perturb, then every obscuration level and the distance sweep
    /// (the reference of [`Self::poses`]).
    #[cfg(test)]
    #[allow(clippy::too_many_arguments)]
    fn pose<R: Rng>(
        &self,
        truth: &Rigid,
        sampler: &FleSampler<'_>,
        obscured: &[usize],
        distances: &[f64],
        b: &mut Buffers,
        rng: &mut R,
        level_sums: &mut [f64],
        dist_sums: &mut [f64],
    ) -> Result<(), SimError> {
        let n = self.bodies.len();
        let mut z = vec![0.0; 3 * n];
        fill_standard_normal(rng, &mut z);
        for i in 0..n {
            b.perfect[i] = truth.apply(&self.bodies[i]);
            b.normals[i] = truth.rotate(&self.normals[i]);
            let e = sampler.random_part_of(&Vec3::new(z[3 * i], z[3 * i + 1], z[3 * i + 2]));
            let f = sampler.systematic().map(|s| crate::batch_angles::systematic_part_x4_reference(s, &b.normals[i]));
            b.measured[i] = b.perfect[i] + f.map_or(e, |f| e + f);
        }
        let axis = truth.rotate(&Vec3::z());
        let mut all = CrossCovariance::new(self.centroid, truth.apply(&self.centroid));
        for (p, x) in self.bodies.iter().zip(&b.measured) {
            all.add(p, x);
        }
        for (sum, &k) in level_sums.iter_mut().zip(obscured) {
            let (est, _) = self.register_obscured(&all, k, b, rng)?;
            *sum += Self::projected_sq(truth, &est, &axis, &self.target);
        }
        if !distances.is_empty() {
            let (est, seen) = self.register_obscured(&all, DISTANCE_SWEEP_OBSCURED, b, rng)?;
            for (sum, d) in dist_sums.iter_mut().zip(distances) {
                *sum += Self::projected_sq(truth, &est, &axis, &(seen + Vec3::z() * *d));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::laparoscope_poses;
    use crate::tool::Marker;
    use std::collections::BTreeMap;

    fn collar(tilt: f64) -> Tool {
        let markers = (0..12)
            .map(|i| {
                let a = (i as f64 * 30.0).to_radians();
                let t = if i % 3 == 1 { 0.0 } else { tilt.to_radians() };
                let radial = Vec3::new(a.cos(), a.sin(), 0.0);
                Marker {
                    id: format!("L{i}"),
                    position: radial * 40.0,
                    normal: Some((radial * t.sin() - Vec3::z() * t.cos()).normalize()),
                }
            })
            .collect();
        let targets = BTreeMap::from([(TARGET_NAME.to_string(), Vec3::new(0.0, 0.0, 380.0))]);
        Tool::new(format!("collar-{tilt}"), markers, None, targets).unwrap()
    }

    #[test]
    fn batches_give_the_sums_of_one_pose_at_a_time_bit_for_bit() {
        // Pose counts that fill the last batch and that leave 1, 2, 3 lanes
        // spare; levels, the distance sweep, a model with and one without a
        // systematic part, a collar whose IREDs share a normal and one whose don't.
        let models = [ErrorModel::paper_table3(), ErrorModel::independent(Vec3::new(0.029, 0.024, 0.172))];
        for tilt in [0.0, 30.0] {
            let ring = Ring::new(&collar(tilt), &[0, 3, 6], true).unwrap();
            for n_poses in [1, 2, 3, 4, 5, 7, 37] {
                let poses = laparoscope_poses(n_poses, 9);
                for model in &models {
                    let sampler = FleSampler::new(model);
                    let (levels, distances) = ([0, 3, 6], [0.0, 50.0, 200.0]);
                    let (mut a, mut b) = ((vec![0.0; 3], vec![0.0; 3]), (vec![0.0; 3], vec![0.0; 3]));
                    let mut rng = crate::sim::parallel::chunk_rng(4, 2);
                    let mut lanes = Lanes::new(12, 3);
                    let draws = Draws::new(&mut rng, 12, poses.len(), levels.len() + 1);
                    ring.poses(&poses, &sampler, &levels, &distances, &mut lanes, &draws, &mut a.0, &mut a.1).unwrap();
                    let after_a: u64 = rng.random();
                    // The build for CPUs without AVX2 (lane arithmetic in F4): the same bits.
                    let mut c = (vec![0.0; 3], vec![0.0; 3]);
                    ring.poses_body::<F4>(
                        &poses, &sampler, &levels, &distances, &mut lanes, &draws, &mut c.0, &mut c.1,
                    )
                    .unwrap();
                    let mut rng = crate::sim::parallel::chunk_rng(4, 2);
                    let mut buffers = Buffers::new(12);
                    for pose in &poses {
                        ring.pose(pose, &sampler, &levels, &distances, &mut buffers, &mut rng, &mut b.0, &mut b.1)
                            .unwrap();
                    }
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!((bits(&a.0), bits(&a.1)), (bits(&b.0), bits(&b.1)), "tilt {tilt}, {n_poses} poses");
                    assert_eq!((bits(&c.0), bits(&c.1)), (bits(&b.0), bits(&b.1)), "F4, tilt {tilt}, {n_poses} poses");
                    assert_eq!(after_a, rng.random::<u64>(), "the same random numbers are drawn");
                }
            }
        }
    }

    #[test]
    fn azimuth_runs_and_noise_free_zero_error() {
        let c = collar(30.0);
        let ring = Ring::new(&c, &[0, 6], true).unwrap();
        // Ascending azimuth from −180°: markers 7..11, then 0..6.
        assert_eq!(ring.azimuth_order[0], 7);
        let poses = laparoscope_poses(50, 1);
        let none = vec![("none".to_string(), ErrorModel::independent(Vec3::zeros()))];
        let r = simulate_laparoscope(std::slice::from_ref(&c), &none, &poses, &[0, 6], Some(&[0.0, 10.0]), 1, None)
            .unwrap();
        assert!(r.rows.iter().all(|row| row.rms_projected_error_mm < 1e-9), "{r:?}");
        assert_eq!(r.distance_sweep.as_ref().unwrap().len(), 2);
        let noisy = vec![("m2".to_string(), ErrorModel::independent(Vec3::new(0.029, 0.024, 0.172)))];
        let r = simulate_laparoscope(&[c], &noisy, &poses, &[0, 6], None, 1, None).unwrap();
        assert!(r.rows[1].rms_projected_error_mm > r.rows[0].rms_projected_error_mm);
        assert!(r.distance_sweep.is_none());
    }

    #[test]
    fn distance_zero_is_the_seen_centroid_where_the_error_is_translation() {
        // Isotropic FLE σ, 5 IREDs seen: at their centroid the registration
        // error is the mean of 5 FLEs, so the projected (2-axis) RMS is
        // σ·√(2/5) exactly to first order; 6000 poses give it to about 1 %.
        let c = collar(30.0);
        let sigma = 0.1;
        let m = vec![("iso".to_string(), ErrorModel::independent(Vec3::repeat(sigma)))];
        let poses = laparoscope_poses(6000, 2);
        let r = simulate_laparoscope(&[c], &m, &poses, &[0], Some(&[0.0, 30.0]), 3, None).unwrap();
        let sweep = r.distance_sweep.unwrap();
        let expect = sigma * (2.0f64 / 5.0).sqrt();
        let at0 = sweep[0].rms_projected_error_mm;
        assert!((at0 / expect - 1.0).abs() < 0.04, "{at0} vs {expect}");
        assert!(sweep[1].rms_projected_error_mm > at0 * 1.2, "{sweep:?}");
    }

    #[test]
    fn refuses_bad_parameters_and_cancels() {
        let c = collar(0.0);
        let poses = laparoscope_poses(10, 1);
        let m = vec![("m".to_string(), ErrorModel::paper_table3())];
        let run = |levels: &[usize]| simulate_laparoscope(std::slice::from_ref(&c), &m, &poses, levels, None, 1, None);
        assert!(matches!(run(&[10]), Err(SimError::InvalidParameter { name: "obscured", .. })));
        assert!(run(&[9]).is_ok());
        assert!(matches!(
            simulate_laparoscope(&[], &m, &poses, &[0], None, 1, None),
            Err(SimError::InvalidParameter { .. })
        ));
        let mut no_target = c.clone();
        no_target.targets.clear();
        assert!(matches!(
            simulate_laparoscope(&[no_target], &m, &poses, &[0], None, 1, None),
            Err(SimError::Tool { .. })
        ));
        let stop = |_: f64| false;
        assert!(matches!(
            simulate_laparoscope(&[c], &m, &poses, &[0], None, 1, Some(&stop)),
            Err(SimError::Cancelled(_))
        ));
    }
}
