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

use super::normal::fill_standard_normal;
use super::parallel::{Progress, run_chunks};
use super::{SimError, Summary, validate_models};
use crate::angles::theta_phi_deg;
use crate::correlation::pearson_checked;
use crate::geometry::{Mat3, Rigid, Vec3, centroid};
use crate::model::ErrorModel;
use crate::pivot::{MIN_POSES, pivot_tip};
use crate::registration::rotation_near;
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
    let setup = Setup { centred: &centred, origin, poses, tip, n_poses };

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
    h_base: Vec<Mat3>,
    mean_base: Vec<Vec3>,
    factor: Mat3,
}

impl Prepared {
    fn new(tool: &Tool, centred: &[Vec3], poses: &[Rigid], model: &ErrorModel) -> Self {
        let (h_base, mean_base) = poses
            .par_iter()
            .map(|pose| {
                // Relative to T_j (so the sums stay small); Σ p̃_i = 0, so
                // H_j needs no centring of b.
                let (mut h, mut sum) = (Mat3::zeros(), Vec3::zeros());
                for (marker, p) in tool.markers.iter().zip(centred) {
                    let mut b = pose.rotate(&marker.position);
                    if let (Some(s), Some(n)) = (&model.systematic, &marker.normal) {
                        let (theta, phi) = theta_phi_deg(&pose.rotate(n));
                        b += s.eval(theta, phi);
                    }
                    h += p * b.transpose();
                    sum += b;
                }
                (h, pose.translation + sum / centred.len() as f64)
            })
            .unzip();
        let factor = model.random.as_ref().map_or_else(Mat3::zeros, |r| r.factor());
        Self { h_base, mean_base, factor }
    }
}

/// Inputs shared by every repeat.
struct Setup<'a> {
    /// Tool points relative to their centroid `p̄`.
    centred: &'a [Vec3],
    origin: Vec3,
    poses: &'a [Rigid],
    tip: Vec3,
    n_poses: usize,
}

/// Per-chunk buffers, reused across repeats (no allocation per frame).
struct Scratch {
    perm: Vec<usize>,
    swaps: Vec<usize>,
    registered: Vec<Rigid>,
    /// The standard normals of one frame, three per marker.
    z: Vec<f64>,
}

impl Scratch {
    fn new(n_frames: usize, n_poses: usize, n_markers: usize) -> Self {
        Self {
            perm: (0..n_frames).collect(),
            swaps: Vec::with_capacity(n_poses),
            registered: Vec::with_capacity(n_poses),
            z: vec![0.0; 3 * n_markers],
        }
    }
}

impl Setup<'_> {
    /// One simulated calibration: `[PTS RMS, E_cal]`.
    fn repeat<R: Rng>(&self, model: &Prepared, s: &mut Scratch, rng: &mut R) -> Result<[f64; 2], SimError> {
        let m = self.centred.len() as f64;
        s.registered.clear();
        // Partial Fisher–Yates: positions 0..n_poses of `perm` become a
        // uniform draw without replacement; the swaps are undone afterwards
        // so that `perm` is the identity again for the next repeat.
        s.swaps.clear();
        for k in 0..self.n_poses {
            let j = rng.random_range(k..self.poses.len());
            s.perm.swap(k, j);
            let frame = s.perm[k];
            let (mut pz, mut z_sum) = (Mat3::zeros(), Vec3::zeros());
            fill_standard_normal(rng, &mut s.z);
            for (p, z) in self.centred.iter().zip(s.z.chunks_exact(3)) {
                let z = Vec3::new(z[0], z[1], z[2]);
                pz += p * z.transpose();
                z_sum += z;
            }
            let h = model.h_base[frame] + pz * model.factor.transpose();
            let mean = model.mean_base[frame] + model.factor * (z_sum / m);
            let rotation = rotation_near(&h, &self.poses[frame].rotation)?;
            s.registered.push(Rigid { rotation, translation: mean - rotation * self.origin });
            s.swaps.push(j);
        }
        for (k, &j) in s.swaps.iter().enumerate().rev() {
            s.perm.swap(k, j);
        }
        let cal = pivot_tip(&s.registered)?;
        Ok([cal.pts_rms_mm, (cal.tip - self.tip).norm()])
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
