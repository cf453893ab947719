//! R5, the pointer-calibration Monte-Carlo of the paper's §8.1 / Fig. 13,
//! exactly as docs/method.md §5 "Calibration Monte-Carlo" fixes it.
//!
//! Each repeat draws `n_poses` poses without replacement from a pivot sweep
//! (5838 frames for the standard pointer, [`crate::synth::pivot_sweep`]; its
//! poses keep the tip exactly on the divot, the paper's "perfect" calibration
//! sets), perturbs every marker with the model — the systematic part
//! `f(θ, φ)` from the marker's true normal `R·n` (docs/method.md §2) plus the
//! random part `L z`, `L Lᵀ = Σ` the model's full covariance — registers each
//! frame to the tool geometry (docs/method.md §3.1), calibrates with the fast
//! path [`crate::pivot::pivot_tip`] (§3.3) and records the RMS pointer tip
//! spread and `E_cal = |p − p_true|` (§3.4).
//!
//! Visibility: every marker is seen (no visibility cone). The paper draws its
//! poses from frames that the tracker recorded with the pointer tracked, and
//! on the flat pointer all markers share one normal, so a cone would either
//! keep a whole frame or drop it; the sweep of docs/method.md §5 is the pool.
//!
//! All models of one call share the random numbers (pose draws and standard
//! normals) of each chunk — common random numbers — so their differences are
//! not blurred by sampling noise; each model's statistics are still those of
//! an independent Monte-Carlo run.

#[cfg(test)]
use super::normal::fill_standard_normal;
use super::normal::fill_standard_normal_inline;
use super::parallel::{Progress, run_chunks};
use super::{SimError, Summary, validate_models};
use crate::angles::theta_phi_deg;
#[cfg(target_arch = "x86_64")]
use crate::batch::has_avx2;
use crate::batch::{F4, LANES, M3x4, rotation_near_in};
use crate::correlation::pearson_checked;
use crate::geometry::{Mat3, Rigid, Vec3, centroid};
#[cfg(target_arch = "x86_64")]
use crate::lanes::Avx4;
use crate::lanes::Lane4;
use crate::model::ErrorModel;
use crate::pivot::{MIN_POSES, tip_from_normal_equations};
use crate::tool::Tool;
use rand::Rng;
use rayon::prelude::*;
use serde::Serialize;

/// Repeats per random stream (fixed: part of the reproducibility contract).
pub const REPEATS_PER_CHUNK: usize = 8;
/// At most this many per-repeat `(PTS RMS, E_cal)` pairs are kept per model
/// for the Fig. 13 scatter (the first repeats, in repeat order).
pub const SCATTER_CAP: usize = 2000;

/// Per-model result of [`simulate_calibration`] (docs/api.md `simulate_calibration`
/// result `models[]`; paper Fig. 13).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CalibrationStats {
    /// The model's label.
    pub label: String,
    /// RMS pointer tip spread of each calibration (paper eq. 9), mm.
    pub pts_rms_mm: Summary,
    /// Calibration error `|p − p_true|` (paper eq. 8), mm.
    pub e_cal_mm: Summary,
    /// Pearson correlation of PTS RMS and `E_cal` over the repeats
    /// (claim R5 of docs/reproduction.md: PTS does not predict `E_cal`); `None` where it
    /// is undefined (one repeat, a noise-free model, non-finite statistics),
    /// with the reason in [`Self::corr_pts_ecal_undefined`].
    pub corr_pts_ecal: Option<f64>,
    /// Why [`Self::corr_pts_ecal`] is `None`, in words; `None` when it is defined.
    pub corr_pts_ecal_undefined: Option<String>,
    /// `[pts_rms_mm, e_cal_mm]` of the first ≤ [`SCATTER_CAP`] repeats (Fig. 13 scatter).
    pub samples: Vec<[f64; 2]>,
}

/// The calibration Monte-Carlo of docs/method.md §5 (claim R5, paper §8.1,
/// Fig. 13): `repeats` calibrations of `n_poses` poses drawn without
/// replacement from `poses` (tool-to-tracker transforms with the tip on a
/// fixed divot, e.g. [`crate::synth::pivot_sweep`] of
/// [`crate::synth::POINTER_SWEEP_FRAMES`] frames), for every model.
///
/// Bit-for-bit reproducible from the inputs and `seed`, for any thread
/// count: repeats run in chunks of [`REPEATS_PER_CHUNK`], chunk `c` on its own
/// ChaCha8 stream ([`super::parallel`]). `progress` (fraction done; `false`
/// cancels) is called after every chunk.
///
/// Errors: no models or an invalid one; a tool without a tip, or without
/// normals when a model has a systematic part; `n_poses` outside
/// `3..=poses.len()`; `repeats == 0`; non-finite poses; cancellation; a
/// degenerate simulated calibration (docs/method.md §3.3).
pub fn simulate_calibration(
    tool: &Tool,
    poses: &[Rigid],
    models: &[(String, ErrorModel)],
    n_poses: usize,
    repeats: usize,
    seed: u64,
    progress: Option<Progress<'_>>,
) -> Result<Vec<CalibrationStats>, SimError> {
    validate_models(models)?;
    let tip = tool.tip.ok_or_else(|| SimError::Tool { tool: tool.name.clone(), reason: "has no tip".into() })?;
    if models.iter().any(|(_, m)| m.systematic.is_some()) && !tool.has_normals() {
        return Err(SimError::Tool {
            tool: tool.name.clone(),
            reason: "a marker has no normal, needed for θ, φ of the systematic error".into(),
        });
    }
    if n_poses < MIN_POSES || n_poses > poses.len() {
        return Err(SimError::InvalidParameter {
            name: "n_poses",
            reason: format!("must be in {MIN_POSES}..={} (the poses available), got {n_poses}", poses.len()),
        });
    }
    if repeats == 0 {
        return Err(SimError::InvalidParameter { name: "repeats", reason: "must be at least 1".into() });
    }
    if !poses.iter().all(|p| p.rotation.iter().chain(p.translation.iter()).all(|v| v.is_finite())) {
        return Err(SimError::InvalidParameter { name: "poses", reason: "contain a non-finite value".into() });
    }
    let bodies: Vec<Vec3> = tool.positions();
    let origin = centroid(&bodies);
    let centred: Vec<Vec3> = bodies.iter().map(|p| p - origin).collect();
    let prepared: Vec<Prepared> = models.iter().map(|(_, m)| Prepared::new(tool, &centred, poses, m)).collect();
    let setup = Setup { centred: &centred, origin, poses, tip };

    let chunks = run_chunks(repeats, REPEATS_PER_CHUNK, seed, progress, |chunk| {
        let mut scratch = Scratch::new(poses.len(), n_poses, bodies.len());
        prepared
            .iter()
            .map(|model| {
                let mut rng = chunk.rng();
                chunk.items.clone().map(|_| setup.repeat(model, &mut scratch, &mut rng)).collect::<Result<Vec<_>, _>>()
            })
            .collect::<Result<Vec<Vec<[f64; 2]>>, SimError>>()
    })?;

    let mut per_model: Vec<Vec<[f64; 2]>> = vec![Vec::with_capacity(repeats); models.len()];
    for chunk in chunks {
        for (all, part) in per_model.iter_mut().zip(chunk?) {
            all.extend(part);
        }
    }
    Ok(models
        .iter()
        .zip(per_model)
        .map(|((label, _), pairs)| {
            let pts: Vec<f64> = pairs.iter().map(|p| p[0]).collect();
            let e_cal: Vec<f64> = pairs.iter().map(|p| p[1]).collect();
            let (corr_pts_ecal, corr_pts_ecal_undefined) = pts_ecal_correlation(&pts, &e_cal);
            CalibrationStats {
                label: label.clone(),
                pts_rms_mm: Summary::of(&pts),
                e_cal_mm: Summary::of(&e_cal),
                corr_pts_ecal,
                corr_pts_ecal_undefined,
                samples: pairs.into_iter().take(SCATTER_CAP).collect(),
            }
        })
        .collect())
}

/// Below this, a PTS RMS or `E_cal` is rounding, not error, mm: positions
/// about 2 m from the camera carry about 1e-12 mm of floating-point rounding,
/// so a noise-free model gives values of 1e-13 to 1e-12 mm whose "correlation"
/// is that of the rounding.
pub const NUMERICAL_ZERO_MM: f64 = 1e-9;

/// Pearson's r of PTS RMS and `E_cal` over the repeats, or why it is
/// undefined: fewer than two repeats, a non-finite value, a series constant
/// or below [`NUMERICAL_ZERO_MM`] in every repeat (a noise-free model).
fn pts_ecal_correlation(pts: &[f64], e_cal: &[f64]) -> (Option<f64>, Option<String>) {
    let zero = |v: &[f64]| v.len() >= 2 && v.iter().all(|x| x.abs() < NUMERICAL_ZERO_MM);
    for (name, v) in [("PTS RMS", pts), ("E_cal", e_cal)] {
        if zero(v) {
            return (
                None,
                Some(format!(
                    "{name} is below {NUMERICAL_ZERO_MM:e} mm (rounding) in every repeat: a noise-free model"
                )),
            );
        }
    }
    match pearson_checked(pts, e_cal) {
        Ok(r) => (Some(r), None),
        Err(u) => (None, Some(u.reason("PTS RMS", "E_cal"))),
    }
}

/// A model prepared for the sweep. The systematic part depends only on the
/// true pose, so the noise-free measured positions
/// `b_i = R_j p_i + T_j + f(θ_ij, φ_ij)` of every frame are reduced once to
/// what the registration needs: their centroid `b̄_j` and the cross-covariance
/// `H_j = Σ p̃_i (b_i − b̄_j)ᵀ = Σ p̃_i b_iᵀ` with the centred tool points
/// `p̃_i = p_i − p̄`.
/// With the random part `L z_i` added, since `Σ p̃_i = 0`,
/// `H = H_j + (Σ p̃_i z_iᵀ) Lᵀ` and `x̄ = b̄_j + L z̄`: docs/method.md §3.1's
/// sums without forming the measured points.
struct Prepared {
    /// Per frame of the sweep, one record (three cache lines, fetched together).
    frames: Vec<FrameBase>,
    factor: Mat3,
}

/// What a repeat reads of one frame: `H_j` and `R_j` row-major, `b̄_j`.
#[derive(Clone, Copy)]
struct FrameBase {
    h: [f64; 9],
    rotation: [f64; 9],
    mean: [f64; 3],
}

impl Prepared {
    fn new(tool: &Tool, centred: &[Vec3], poses: &[Rigid], model: &ErrorModel) -> Self {
        // Markers that share a normal share f(θ, φ) in every pose (all six
        // of the standard pointer's do): evaluate it once per distinct normal.
        let same_normal: Vec<usize> = tool
            .markers
            .iter()
            .enumerate()
            .map(|(i, m)| tool.markers[..i].iter().position(|o| o.normal == m.normal).unwrap_or(i))
            .collect();
        let frames = poses
            .par_iter()
            .map_init(Vec::new, |f: &mut Vec<Vec3>, pose| {
                // Relative to T_j (so the sums stay small); Σ p̃_i = 0, so
                // H_j needs no centring of b.
                let (mut h, mut sum) = (Mat3::zeros(), Vec3::zeros());
                f.clear();
                for ((marker, p), &same) in tool.markers.iter().zip(centred).zip(&same_normal) {
                    let mut b = pose.rotate(&marker.position);
                    if let (Some(s), Some(n)) = (&model.systematic, &marker.normal) {
                        let fi = if same < f.len() {
                            f[same]
                        } else {
                            let (theta, phi) = theta_phi_deg(&pose.rotate(n));
                            s.eval(theta, phi)
                        };
                        f.push(fi);
                        b += fi;
                    }
                    h += p * b.transpose();
                    sum += b;
                }
                let mean = pose.translation + sum / centred.len() as f64;
                let row_major = |m: &Mat3| std::array::from_fn(|k| m[(k / 3, k % 3)]);
                FrameBase { h: row_major(&h), rotation: row_major(&pose.rotation), mean: mean.into() }
            })
            .collect();
        let factor = model.random.as_ref().map_or_else(Mat3::zeros, |r| r.factor());
        Self { frames, factor }
    }
}

/// Inputs shared by every repeat.
struct Setup<'a> {
    /// Tool points relative to their centroid `p̄`.
    centred: &'a [Vec3],
    origin: Vec3,
    poses: &'a [Rigid],
    tip: Vec3,
}

/// Per-chunk buffers, reused across repeats (no allocation per frame).
struct Scratch {
    /// Poses per repeat.
    n_poses: usize,
    /// The sweep's frame indices (u32: 4 bytes per frame keep a sweep's
    /// permutation in the L1 cache).
    perm: Vec<u32>,
    swaps: Vec<usize>,
    /// The frame drawn for each pose of the repeat.
    frames: Vec<usize>,
    /// The registered poses, [`LANES`] per batch: rotations row-major, translations.
    rotations: Vec<[[F4; 3]; 3]>,
    translations: Vec<[F4; 3]>,
    /// The standard normals of one pose, three per marker.
    z: Vec<f64>,
    /// The standard normals of the repeat in batches: entry `b·3m + e` holds
    /// normal `e` of poses `4b .. 4b + 4`, one per lane (spare lanes of the
    /// last batch repeat its last pose).
    z_lanes: Vec<F4>,
}

impl Scratch {
    fn new(n_frames: usize, n_poses: usize, n_markers: usize) -> Self {
        Self {
            n_poses,
            perm: (0..n_frames).map(|i| u32::try_from(i).expect("a sweep of fewer than 2³² frames")).collect(),
            swaps: Vec::with_capacity(n_poses),
            frames: Vec::with_capacity(n_poses),
            rotations: Vec::with_capacity(n_poses.div_ceil(LANES)),
            translations: Vec::with_capacity(n_poses.div_ceil(LANES)),
            z: vec![0.0; 3 * n_markers],
            z_lanes: vec![F4::default(); 3 * n_markers * n_poses.div_ceil(LANES)],
        }
    }
}

impl Setup<'_> {
    /// One simulated calibration: `[PTS RMS, E_cal]`.
    ///
    /// The random numbers are drawn pose by pose as a scalar loop would (the
    /// frame, then its `3m` normals); then the poses are registered in
    /// batches of [`LANES`] ([`Self::register_batch`], the same bits as one
    /// by one) and calibrated from lane-wise sums ([`Self::calibrate`]), in
    /// 256-bit registers when the CPU has AVX2 (the same bits either way).
    fn repeat<R: Rng>(&self, model: &Prepared, s: &mut Scratch, rng: &mut R) -> Result<[f64; 2], SimError> {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            #[target_feature(enable = "avx2")]
            fn avx2<R: Rng>(
                setup: &Setup<'_>,
                model: &Prepared,
                s: &mut Scratch,
                rng: &mut R,
            ) -> Result<[f64; 2], SimError> {
                setup.repeat_body::<Avx4, R>(model, s, rng)
            }
            // SAFETY: the CPU has AVX2 (checked at run time).
            return unsafe { avx2(self, model, s, rng) };
        }
        self.repeat_body::<F4, R>(model, s, rng)
    }

    /// [`Self::repeat`], inlined into the AVX2 build (lane arithmetic `V` =
    /// [`Avx4`]) and the baseline one ([`F4`]).
    #[inline(always)]
    fn repeat_body<V: Lane4, R: Rng>(
        &self,
        model: &Prepared,
        s: &mut Scratch,
        rng: &mut R,
    ) -> Result<[f64; 2], SimError> {
        let per_pose = 3 * self.centred.len();
        s.frames.clear();
        // Partial Fisher–Yates: positions 0..n_poses of `perm` become a
        // uniform draw without replacement; the swaps are undone afterwards
        // so that `perm` is the identity again for the next repeat.
        s.swaps.clear();
        let n_poses = s.n_poses;
        for k in 0..n_poses {
            let j = rng.random_range(k..self.poses.len());
            s.perm.swap(k, j);
            let frame = s.perm[k] as usize;
            s.frames.push(frame);
            fill_standard_normal_inline(rng, &mut s.z);
            let (batch, lane) = (k / LANES, k % LANES);
            let last = k + 1 == n_poses;
            for (dst, &v) in s.z_lanes[batch * per_pose..(batch + 1) * per_pose].iter_mut().zip(&s.z) {
                if last {
                    dst.0[lane..].fill(v);
                } else {
                    dst.0[lane] = v;
                }
            }
            s.swaps.push(j);
        }
        for (k, &j) in s.swaps.iter().enumerate().rev() {
            s.perm.swap(k, j);
        }
        self.register_and_calibrate::<V>(model, s)
    }

    /// Registers the drawn frames of a repeat in batches of [`LANES`]
    /// ([`Self::register_batch`]), in frame order, then calibrates.
    #[inline(always)]
    fn register_and_calibrate<V: Lane4>(&self, model: &Prepared, s: &mut Scratch) -> Result<[f64; 2], SimError> {
        let per_pose = 3 * self.centred.len();
        s.rotations.clear();
        s.translations.clear();
        for (frames, z) in s.frames.chunks(LANES).zip(s.z_lanes.chunks(per_pose)) {
            self.register_batch::<V>(model, frames, z, &mut s.rotations, &mut s.translations)?;
        }
        self.calibrate::<V>(&s.rotations, &s.translations, s.frames.len())
    }

    /// The fast pivot calibration of [`crate::pivot::pivot_tip`]
    /// (docs/method.md §3.3, eq. 7 with the divot eliminated) from the
    /// batched poses, by the normal equations
    /// ([`crate::pivot::tip_from_normal_equations`]): lane-wise sums of
    /// `R_i`, `T_i`, then of `(R_i − R̄)ᵀ(R_i − R̄)` and `(R_i − R̄)ᵀ(T̄ − T_i)`,
    /// then of the squared residuals `|(R_i − R̄) p − (T̄ − T_i)|²` (the PTS of
    /// eq. 9, each pose's `R_i p + T_i − q` with `q = R̄ p + T̄`). Spare lanes
    /// of the last batch carry weight 0. Returns `[PTS RMS, E_cal]` (eqs. 8, 9).
    #[inline(always)]
    fn calibrate<V: Lane4>(
        &self,
        rotations: &[[[F4; 3]; 3]],
        translations: &[[F4; 3]],
        n: usize,
    ) -> Result<[f64; 2], SimError> {
        // No closure does lane arithmetic (it would be a function outside the AVX2 build).
        let weight = |b: usize| F4::from_fn(|k| if b * LANES + k < n { 1.0 } else { 0.0 });
        let zero = V::splat(0.0);
        let (mut sr, mut st) = ([[zero; 3]; 3], [zero; 3]);
        for (b, (r, t)) in rotations.iter().zip(translations).enumerate() {
            let w = V::load(weight(b));
            for i in 0..3 {
                for j in 0..3 {
                    sr[i][j] = sr[i][j] + w * V::load(r[i][j]);
                }
                st[i] = st[i] + w * V::load(t[i]);
            }
        }
        let nf = n as f64;
        let sum = |v: F4| (v.0[0] + v.0[1]) + (v.0[2] + v.0[3]);
        let (mut r_mean, mut t_mean) = ([[0.0; 3]; 3], [0.0; 3]);
        for i in 0..3 {
            for j in 0..3 {
                r_mean[i][j] = sum(sr[i][j].store()) / nf;
            }
            t_mean[i] = sum(st[i].store()) / nf;
        }
        // (R_i − R̄) and (T̄ − T_i) of batch `b`, zero in spare lanes.
        #[inline(always)]
        fn centred<V: Lane4>(
            w: V,
            r: &[[F4; 3]; 3],
            t: &[F4; 3],
            r_mean: &[[f64; 3]; 3],
            t_mean: &[f64; 3],
        ) -> ([[V; 3]; 3], [V; 3]) {
            let zero = V::splat(0.0);
            let (mut d, mut c) = ([[zero; 3]; 3], [zero; 3]);
            for i in 0..3 {
                for j in 0..3 {
                    d[i][j] = w * (V::load(r[i][j]) - V::splat(r_mean[i][j]));
                }
                c[i] = w * (V::splat(t_mean[i]) - V::load(t[i]));
            }
            (d, c)
        }
        let (mut gram, mut rhs) = ([zero; 6], [zero; 3]);
        const PAIRS: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
        for b in 0..rotations.len() {
            let (d, c) = centred(V::load(weight(b)), &rotations[b], &translations[b], &r_mean, &t_mean);
            for (g, &(a, e)) in gram.iter_mut().zip(&PAIRS) {
                *g = *g + (d[0][a] * d[0][e] + d[1][a] * d[1][e] + d[2][a] * d[2][e]);
            }
            for a in 0..3 {
                rhs[a] = rhs[a] + (d[0][a] * c[0] + d[1][a] * c[1] + d[2][a] * c[2]);
            }
        }
        let mut g = [0.0; 6];
        for (gi, v) in g.iter_mut().zip(gram) {
            *gi = sum(v.store());
        }
        let gram = Mat3::new(g[0], g[1], g[2], g[1], g[3], g[4], g[2], g[4], g[5]);
        let rhs = Vec3::new(sum(rhs[0].store()), sum(rhs[1].store()), sum(rhs[2].store()));
        let r_bar = Mat3::from_fn(|i, j| r_mean[i][j]);
        let (tip, _) = tip_from_normal_equations(&gram, &rhs, &r_bar, n)?;
        let mut sq = zero;
        for b in 0..rotations.len() {
            let (d, c) = centred(V::load(weight(b)), &rotations[b], &translations[b], &r_mean, &t_mean);
            for i in 0..3 {
                let e = d[i][0] * tip.x + d[i][1] * tip.y + d[i][2] * tip.z - c[i];
                sq = sq + e * e;
            }
        }
        Ok([(sum(sq.store()) / nf).sqrt(), (tip - self.tip).norm()])
    }

    /// Registers up to [`LANES`] simulated frames at once (docs/method.md
    /// §3.1 on the sums of [`Prepared`]), structure of arrays: lane `k` is
    /// `frames[k]` with the normals `z[k·3m..(k+1)·3m]`; a short batch
    /// repeats its last frame in the spare lanes and drops their results.
    /// Every operation is the scalar one, in the scalar order: `Σ p̃_i z_iᵀ`
    /// and `z̄` marker by marker from zero, `H = H_j + (Σ p̃_i z_iᵀ) Lᵀ`,
    /// `x̄ = b̄_j + L z̄`, the rotation by [`crate::batch::rotation_near_x4`]. No closure
    /// does lane arithmetic (it would be a function outside the AVX2 build).
    #[inline(always)]
    fn register_batch<V: Lane4>(
        &self,
        model: &Prepared,
        frames: &[usize],
        z: &[F4],
        rotations_out: &mut Vec<[[F4; 3]; 3]>,
        translations_out: &mut Vec<[F4; 3]>,
    ) -> Result<(), SimError> {
        let lane = |k: usize| k.min(frames.len() - 1);
        let frame = |k: usize| &model.frames[frames[lane(k)]];
        let base: [&FrameBase; LANES] = [frame(0), frame(1), frame(2), frame(3)];
        let zero = V::splat(0.0);
        let (mut pz, mut z_sum) = ([[zero; 3]; 3], [zero; 3]);
        for (i, p) in self.centred.iter().enumerate() {
            let zi = [V::load(z[3 * i]), V::load(z[3 * i + 1]), V::load(z[3 * i + 2])];
            for r in 0..3 {
                for c in 0..3 {
                    pz[r][c] = pz[r][c] + zi[c] * p[r];
                }
            }
            for c in 0..3 {
                z_sum[c] = z_sum[c] + zi[c];
            }
        }
        let l = &model.factor;
        let m = self.centred.len() as f64;
        let mut h: M3x4 = [[F4::splat(0.0); 3]; 3];
        let mut guess: M3x4 = [[F4::splat(0.0); 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                let noise = pz[r][0] * l[(c, 0)] + pz[r][1] * l[(c, 1)] + pz[r][2] * l[(c, 2)];
                h[r][c] = (V::load(F4::from_fn(|k| base[k].h[3 * r + c])) + noise).store();
                guess[r][c] = F4::from_fn(|k| base[k].rotation[3 * r + c]);
            }
        }
        let z_mean = [z_sum[0] / m, z_sum[1] / m, z_sum[2] / m];
        let mut mean = [zero; 3];
        for (r, v) in mean.iter_mut().enumerate() {
            *v = V::load(F4::from_fn(|k| base[k].mean[r]))
                + (z_mean[0] * l[(r, 0)] + z_mean[1] * l[(r, 1)] + z_mean[2] * l[(r, 2)]);
        }
        // Spare lanes repeat the last frame: their rotation is its rotation.
        let r = rotation_near_in::<V>(&h, &guess)?;
        // T = x̄ − R p̄ (nalgebra's product order).
        let o = &self.origin;
        let mut t = [F4::splat(0.0); 3];
        for (i, v) in t.iter_mut().enumerate() {
            let ri = [V::load(r[i][0]), V::load(r[i][1]), V::load(r[i][2])];
            *v = (mean[i] - (ri[0] * o.x + ri[1] * o.y + ri[2] * o.z)).store();
        }
        rotations_out.push(r);
        translations_out.push(t);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{DEFAULT_DIVOT, pivot_sweep};
    use crate::tool::Marker;
    use std::collections::BTreeMap;

    fn pointer() -> Tool {
        let markers = [(-30.0, 40.0), (30.0, 40.0), (-20.0, 0.0), (20.0, 0.0), (-10.0, -40.0), (10.0, -40.0)]
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| Marker { id: format!("P{i}"), position: Vec3::new(x, y, 0.0), normal: Some(Vec3::z()) })
            .collect();
        Tool::new("pointer", markers, Some(Vec3::new(0.0, -130.0, 0.0)), BTreeMap::new()).unwrap()
    }

    /// The repeat as it was before the batches: one frame at a time through
    /// the scalar [`crate::registration::rotation_near`], then
    /// [`crate::pivot::pivot_tip`]. Returns the poses and `[PTS RMS, E_cal]`.
    fn scalar_repeat<R: Rng>(
        setup: &Setup<'_>,
        model: &Prepared,
        s: &mut Scratch,
        rng: &mut R,
    ) -> (Vec<Rigid>, [f64; 2]) {
        let m = setup.centred.len() as f64;
        let mut registered = Vec::new();
        s.swaps.clear();
        let mut z = vec![0.0; 3 * setup.centred.len()];
        for k in 0..s.n_poses {
            let j = rng.random_range(k..setup.poses.len());
            s.perm.swap(k, j);
            let frame = s.perm[k] as usize;
            let (mut pz, mut z_sum) = (Mat3::zeros(), Vec3::zeros());
            fill_standard_normal(rng, &mut z);
            for (p, z) in setup.centred.iter().zip(z.chunks_exact(3)) {
                let z = Vec3::new(z[0], z[1], z[2]);
                pz += p * z.transpose();
                z_sum += z;
            }
            let base = &model.frames[frame];
            let h = Mat3::from_row_slice(&base.h) + pz * model.factor.transpose();
            let mean = Vec3::from(base.mean) + model.factor * (z_sum / m);
            let rotation = crate::registration::rotation_near(&h, &setup.poses[frame].rotation).unwrap();
            registered.push(Rigid { rotation, translation: mean - rotation * setup.origin });
            s.swaps.push(j);
        }
        for (k, &j) in s.swaps.iter().enumerate().rev() {
            s.perm.swap(k, j);
        }
        let cal = crate::pivot::pivot_tip(&registered).unwrap();
        (registered, [cal.pts_rms_mm, (cal.tip - setup.tip).norm()])
    }

    #[test]
    fn batched_repeats_match_the_scalar_ones() {
        // Pose counts that fill the last batch and that leave 1, 2 or 3
        // lanes of it spare; the reference model and a correlated one (full L).
        let tool = pointer();
        let sweep = pivot_sweep(&tool.tip.unwrap(), &Vec3::from(DEFAULT_DIVOT), 700, 30.0, 2).unwrap().poses;
        let bodies = tool.positions();
        let origin = centroid(&bodies);
        let centred: Vec<Vec3> = bodies.iter().map(|p| p - origin).collect();
        let correlated = crate::model::RandomPart::normal(Mat3::new(
            0.0009, 0.0003, -0.0002, 0.0003, 0.0008, 0.0004, -0.0002, 0.0004, 0.0121,
        ));
        let models =
            [ErrorModel::paper_table3(), ErrorModel { random: Some(correlated), ..ErrorModel::paper_table3() }];
        let setup = Setup { centred: &centred, origin, poses: &sweep, tip: tool.tip.unwrap() };
        let mut worst = [0.0f64; 2];
        for model in &models {
            let prepared = Prepared::new(&tool, &centred, &sweep, model);
            for n_poses in [3, 5, 6, 7, 100] {
                let (mut a, mut b) = (Scratch::new(sweep.len(), n_poses, 6), Scratch::new(sweep.len(), n_poses, 6));
                let mut c = Scratch::new(sweep.len(), n_poses, 6);
                let rng = || super::super::parallel::chunk_rng(5, 1);
                let (mut ra, mut rb, mut rc) = (rng(), rng(), rng());
                for _ in 0..20 {
                    let batched = setup.repeat(&prepared, &mut a, &mut ra).unwrap();
                    let (poses, scalar) = scalar_repeat(&setup, &prepared, &mut b, &mut rb);
                    // The build for CPUs without AVX2 (lane arithmetic in F4): the same bits.
                    let portable = setup.repeat_body::<F4, _>(&prepared, &mut c, &mut rc).unwrap();
                    assert_eq!(portable.map(f64::to_bits), batched.map(f64::to_bits));
                    assert_eq!(c.rotations, a.rotations);
                    assert_eq!(c.translations, a.translations);
                    // The registrations: bit for bit.
                    for (i, pose) in poses.iter().enumerate() {
                        let (bt, k) = (i / LANES, i % LANES);
                        let rot = Mat3::from_fn(|r, c| a.rotations[bt][r][c].0[k]);
                        let t = Vec3::from_fn(|r, _| a.translations[bt][r].0[k]);
                        assert_eq!(rot.map(f64::to_bits), pose.rotation.map(f64::to_bits), "pose {i} of {n_poses}");
                        assert_eq!(t.map(f64::to_bits), pose.translation.map(f64::to_bits), "pose {i} of {n_poses}");
                    }
                    // The calibration: normal equations against Householder QR.
                    // Both are backward stable for the least-squares problem up
                    // to cond(B)² ε for the normal equations; with cond(B) ≲ 10
                    // and |p| = 130 mm that is ≲ 3e-12 mm on the tip, so on
                    // E_cal, and relative on the PTS RMS (≈ 0.2 mm).
                    for (w, (x, y)) in worst.iter_mut().zip(batched.iter().zip(&scalar)) {
                        *w = w.max((x - y).abs());
                    }
                }
            }
        }
        assert!(worst[0] < 1e-10 && worst[1] < 1e-10, "PTS RMS, E_cal differ by {worst:?} mm");
    }

    #[test]
    fn noise_free_calibration_is_exact_and_noise_gives_error() {
        let tool = pointer();
        let sweep = pivot_sweep(&tool.tip.unwrap(), &Vec3::from(DEFAULT_DIVOT), 600, 30.0, 1).unwrap().poses;
        let models = vec![
            ("none".to_string(), ErrorModel::independent(Vec3::zeros())),
            ("noisy".to_string(), ErrorModel::independent(Vec3::new(0.03, 0.03, 0.1))),
        ];
        let r = simulate_calibration(&tool, &sweep, &models, 50, 20, 3, None).unwrap();
        assert!(r[0].e_cal_mm.mean < 1e-9 && r[0].pts_rms_mm.mean < 1e-9, "{:?}", r[0]);
        assert!(r[1].e_cal_mm.mean > 1e-3 && r[1].pts_rms_mm.mean > 0.05);
        assert_eq!(r[1].samples.len(), 20);
        assert!(r[1].corr_pts_ecal.is_some() && r[1].corr_pts_ecal_undefined.is_none(), "{:?}", r[1]);
        // The noise-free model's values are rounding: no correlation (was a number of the rounding).
        assert_eq!(r[0].corr_pts_ecal, None, "{:?}", r[0]);
        assert!(r[0].corr_pts_ecal_undefined.as_deref().is_some_and(|w| w.contains("noise-free")), "{:?}", r[0]);
    }

    #[test]
    fn non_finite_statistics_have_no_correlation() {
        let (r, why) = pts_ecal_correlation(&[0.1, f64::NAN, 0.3], &[0.2, 0.1, 0.4]);
        assert_eq!(r, None);
        assert!(why.is_some_and(|w| w.contains("not a finite number")));
        let (r, why) = pts_ecal_correlation(&[0.1, 0.2, 0.3], &[0.2, 0.1, 0.4]);
        assert!(r.is_some() && why.is_none());
    }

    #[test]
    fn one_repeat_has_no_correlation_and_says_why() {
        let tool = pointer();
        let sweep = pivot_sweep(&tool.tip.unwrap(), &Vec3::from(DEFAULT_DIVOT), 200, 30.0, 1).unwrap().poses;
        let m = vec![("noisy".to_string(), ErrorModel::independent(Vec3::new(0.03, 0.03, 0.1)))];
        let r = simulate_calibration(&tool, &sweep, &m, 50, 1, 3, None).unwrap();
        assert_eq!(r[0].corr_pts_ecal, None, "{:?}", r[0]);
        let why = r[0].corr_pts_ecal_undefined.as_deref().unwrap_or_default();
        assert!(why.contains("fewer than two"), "{why}");
        let json = serde_json::to_value(&r[0]).unwrap();
        assert!(json["corr_pts_ecal"].is_null() && json["corr_pts_ecal_undefined"].is_string(), "{json}");
    }

    #[test]
    fn refuses_bad_parameters_and_cancels() {
        let tool = pointer();
        let sweep = pivot_sweep(&tool.tip.unwrap(), &Vec3::from(DEFAULT_DIVOT), 100, 30.0, 1).unwrap().poses;
        let m = vec![("m".to_string(), ErrorModel::paper_table3())];
        let run = |n, r| simulate_calibration(&tool, &sweep, &m, n, r, 1, None);
        assert!(matches!(run(2, 10), Err(SimError::InvalidParameter { name: "n_poses", .. })));
        assert!(matches!(run(101, 10), Err(SimError::InvalidParameter { name: "n_poses", .. })));
        assert!(matches!(run(10, 0), Err(SimError::InvalidParameter { name: "repeats", .. })));
        assert!(matches!(
            simulate_calibration(&tool, &sweep, &[], 10, 1, 1, None),
            Err(SimError::InvalidParameter { .. })
        ));
        let mut no_tip = tool.clone();
        no_tip.tip = None;
        assert!(matches!(simulate_calibration(&no_tip, &sweep, &m, 10, 1, 1, None), Err(SimError::Tool { .. })));
        let stop = |_: f64| false;
        assert_eq!(
            simulate_calibration(&tool, &sweep, &m, 10, 100, 1, Some(&stop)),
            Err(SimError::Cancelled(super::super::Cancelled))
        );
    }
}
