//! The synthesizer: simulated motion and simulated "measured" marker
//! positions under a two-component error model (docs/method.md §5).
//!
//! Every function is bit-for-bit reproducible from its parameters and seed
//! (ChaCha8Rng, docs/method.md §5 last paragraph). Marker noise is drawn in fixed
//! chunks of [`CHUNK_FRAMES`] frames, one ChaCha stream per chunk, so the result
//! does not depend on the number of threads.

use crate::angles::{angle_to_camera_deg, theta_phi_deg};
use crate::frames::{MarkerFrames, PoseFrames};
use crate::geometry::{Mat3, Rigid, Vec3, rot_x, rot_y, rot_z};
use crate::model::{ErrorModel, Systematic};
use crate::tool::Tool;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use std::f64::consts::TAU;

/// Frames of the pointer's pivot sweep (docs/method.md §5).
pub const POINTER_SWEEP_FRAMES: usize = 5838;
/// Frames of the composite body's pivot sweep (docs/method.md §5).
pub const COMPOSITE_SWEEP_FRAMES: usize = 5530;
/// Frame rate of the simulated sweeps, Hz (docs/method.md §5: t = j / 30 s).
pub const DEFAULT_FRAME_RATE_HZ: f64 = 30.0;
/// Default divot `q` of the pivot sweep in tracker coordinates, mm (docs/method.md §5).
pub const DEFAULT_DIVOT: [f64; 3] = [-235.0, -140.0, -2206.0];
/// Default visibility cone half-angle, degrees (docs/method.md §5).
pub const DEFAULT_VISIBILITY_CONE_DEG: f64 = 70.0;
/// Default number of laparoscope poses (docs/method.md §5).
pub const LAPAROSCOPE_POSES: usize = 6000;
/// The trocar point in the collar frame, mm (docs/method.md §5).
pub const LAPAROSCOPE_TROCAR_TOOL: [f64; 3] = [0.0, 0.0, 100.0];
/// Where the trocar sits in tracker coordinates, mm (docs/method.md §5).
pub const LAPAROSCOPE_TROCAR_TRACKER: [f64; 3] = [-220.0, -20.0, -2200.0];
/// Frames per random stream in [`synthesize_markers`]: fixed, so that results
/// do not depend on the thread count (docs/design.md, reproducible randomness).
pub const CHUNK_FRAMES: usize = 256;

/// Stream of the pivot sweep's phases (kept apart from the marker-noise
/// streams 0, 1, 2, … so that one seed can drive motion and noise).
const PIVOT_STREAM: u64 = u64::MAX;
/// Stream of the laparoscope poses.
const LAPAROSCOPE_STREAM: u64 = u64::MAX - 1;

/// Why a simulation cannot run. Never NaN output.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SynthError {
    /// The frame rate is not a positive finite number.
    #[error("frame rate must be positive and finite, got {0}")]
    BadFrameRate(f64),
    /// The visibility cone is not in (0°, 180°].
    #[error("visibility cone must be in (0, 180] degrees, got {0}")]
    BadCone(f64),
    /// A marker has no normal but the model has a systematic part or a
    /// visibility cone was requested (θ, φ need normals, docs/method.md §2).
    #[error("marker {0:?} has no normal, needed for θ, φ (systematic error) or visibility")]
    MissingNormal(String),
    /// A pose, the tip or the divot contains a non-finite value.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// The error model does not validate ([`ErrorModel::validate`]).
    #[error("invalid error model: {0}")]
    InvalidModel(String),
}

/// Random phases `u₀ … u₄` of the pivot sweep, uniform in [0, 2π) (docs/method.md §5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PivotPhases(pub [f64; 5]);

impl PivotPhases {
    /// Draws the five phases from `seed` (its own ChaCha8 stream).
    pub fn from_seed(seed: u64) -> Self {
        let mut rng = stream_rng(seed, PIVOT_STREAM);
        let mut u = [0.0; 5];
        for v in &mut u {
            *v = rng.random_range(0.0..TAU);
        }
        Self(u)
    }

    /// The sweep angles (α, β, γ) in degrees at time `t` seconds (docs/method.md §5):
    /// `α = 18 + 23·(sin(2πt/23 + u₀) + sin(2πt/9.7 + u₁))`,
    /// `β = −4 + 22·(sin(2πt/17 + u₂) + sin(2πt/7.3 + u₃))`,
    /// `γ = 10·sin(2πt/31 + u₄)`.
    pub fn angles_deg(&self, t: f64) -> (f64, f64, f64) {
        let u = &self.0;
        let w = |period: f64, phase: f64| (TAU * t / period + phase).sin();
        let alpha = 18.0 + 23.0 * (w(23.0, u[0]) + w(9.7, u[1]));
        let beta = -4.0 + 22.0 * (w(17.0, u[2]) + w(7.3, u[3]));
        let gamma = 10.0 * w(31.0, u[4]);
        (alpha, beta, gamma)
    }
}

/// The pivot sweep of docs/method.md §5: frame `j` at `t = j / frame_rate_hz` has
/// `R = Rx(α)·Ry(β)·Rz(γ)` and `T = q − R·tip`, so the tip stays on the divot `q`.
/// Defaults: [`POINTER_SWEEP_FRAMES`] / [`COMPOSITE_SWEEP_FRAMES`] frames at
/// [`DEFAULT_FRAME_RATE_HZ`], `q` = [`DEFAULT_DIVOT`].
pub fn pivot_sweep(
    tip: &Vec3,
    divot: &Vec3,
    frames: usize,
    frame_rate_hz: f64,
    seed: u64,
) -> Result<PoseFrames, SynthError> {
    check_rate(frame_rate_hz)?;
    if !(tip.iter().chain(divot.iter()).all(|v| v.is_finite())) {
        return Err(SynthError::NonFinite("tip or divot"));
    }
    let phases = PivotPhases::from_seed(seed);
    let mut out = PoseFrames { times: Vec::with_capacity(frames), poses: Vec::with_capacity(frames) };
    for j in 0..frames {
        let t = j as f64 / frame_rate_hz;
        let (alpha, beta, gamma) = phases.angles_deg(t);
        let rotation = rot_x(alpha) * rot_y(beta) * rot_z(gamma);
        out.times.push(t);
        out.poses.push(Rigid { rotation, translation: divot - rotation * tip });
    }
    Ok(out)
}

/// Standard deviation of the laparoscope's tilts α and β, degrees
/// (docs/method.md §5: the ±23° spread of the paper's Table 1).
pub const LAPAROSCOPE_TILT_SD_DEG: f64 = 23.0;
/// The tilts are clipped to ±this, degrees (docs/method.md §5).
pub const LAPAROSCOPE_TILT_LIMIT_DEG: f64 = 60.0;

/// Laparoscope poses of docs/method.md §5: `R = Rx(α)·Ry(β)·Rx(180°)·Rz(γ)`,
/// α, β ~ N(0, 23°) clipped to ±60°, γ ~ U[−180°, 180°), with the
/// collar-frame trocar [`LAPAROSCOPE_TROCAR_TOOL`] placed at
/// [`LAPAROSCOPE_TROCAR_TRACKER`].
pub fn laparoscope_poses(n: usize, seed: u64) -> Vec<Rigid> {
    let mut rng = stream_rng(seed, LAPAROSCOPE_STREAM);
    let trocar_tool = Vec3::from(LAPAROSCOPE_TROCAR_TOOL);
    let trocar = Vec3::from(LAPAROSCOPE_TROCAR_TRACKER);
    let flip = rot_x(180.0);
    (0..n)
        .map(|_| {
            let mut tilt = || {
                let z: f64 = rng.sample(StandardNormal);
                (LAPAROSCOPE_TILT_SD_DEG * z).clamp(-LAPAROSCOPE_TILT_LIMIT_DEG, LAPAROSCOPE_TILT_LIMIT_DEG)
            };
            let (alpha, beta) = (tilt(), tilt());
            let gamma = rng.random_range(-180.0..180.0);
            let rotation = rot_x(alpha) * rot_y(beta) * flip * rot_z(gamma);
            Rigid { rotation, translation: trocar - rotation * trocar_tool }
        })
        .collect()
}

/// One fixed pose repeated for `frames` frames at `t = j / frame_rate_hz`
/// (the `static` motion kind of docs/api.md `synthesize_session`).
pub fn static_poses(pose: &Rigid, frames: usize, frame_rate_hz: f64) -> Result<PoseFrames, SynthError> {
    check_rate(frame_rate_hz)?;
    Ok(at_frame_rate(vec![*pose; frames], frame_rate_hz))
}

/// Wraps poses into [`PoseFrames`] with `t = j / frame_rate_hz` (for
/// [`laparoscope_poses`], which has no time axis of its own).
pub fn at_frame_rate(poses: Vec<Rigid>, frame_rate_hz: f64) -> PoseFrames {
    let times = (0..poses.len()).map(|j| j as f64 / frame_rate_hz).collect();
    PoseFrames { times, poses }
}

/// Visibility (docs/method.md §5): a marker at `x` (tracker coordinates) with
/// normal `n` is seen when `n` is within `cone_deg` of the direction from the
/// marker to the camera origin. A zero normal or a marker at the origin is not seen.
#[inline]
pub fn is_visible(x: &Vec3, n: &Vec3, cone_deg: f64) -> bool {
    let a = angle_to_camera_deg(x, n);
    a.is_finite() && a <= cone_deg
}

/// The error model prepared for drawing FLE (paper §6, docs/method.md §5):
/// the systematic function `f(θ, φ)` and the factor `L` (`L Lᵀ = Σ`) of the
/// random part.
#[derive(Debug, Clone)]
pub struct FleSampler<'m> {
    systematic: Option<&'m Systematic>,
    factor: Option<Mat3>,
}

impl<'m> FleSampler<'m> {
    /// Prepares `model` (computes `L` once, [`crate::model::RandomPart::factor`]).
    pub fn new(model: &'m ErrorModel) -> Self {
        Self { systematic: model.systematic.as_ref(), factor: model.random.as_ref().map(|r| r.factor()) }
    }

    /// Whether the model has a systematic part (which needs marker normals).
    pub fn has_systematic(&self) -> bool {
        self.systematic.is_some()
    }

    /// One FLE sample `f(θ, φ) + L z`, `z ~ N(0, I)`, for a marker with normal
    /// `n` in tracker coordinates (θ, φ of docs/method.md §2). Always draws three
    /// standard normals, with or without a random part, so that the stream
    /// stays aligned whatever the model.
    #[inline]
    pub fn fle<R: Rng + ?Sized>(&self, n: Option<&Vec3>, rng: &mut R) -> Vec3 {
        let e = self.random_part(rng);
        match n.and_then(|n| self.systematic_part(n)) {
            Some(f) => e + f,
            None => e,
        }
    }

    /// The random part `L z` of [`Self::fle`] (three standard normals drawn
    /// whatever the model; zero without a random part), docs/method.md §5.
    #[inline]
    pub(crate) fn random_part<R: Rng + ?Sized>(&self, rng: &mut R) -> Vec3 {
        let z = Vec3::new(rng.sample(StandardNormal), rng.sample(StandardNormal), rng.sample(StandardNormal));
        self.factor.map_or_else(Vec3::zeros, |l| l * z)
    }

    /// The random part `L z` for given standard normals `z` (zero without a
    /// random part): [`Self::random_part`] without the drawing.
    #[cfg(test)]
    pub(crate) fn random_part_of(&self, z: &Vec3) -> Vec3 {
        self.factor.map_or_else(Vec3::zeros, |l| l * z)
    }

    /// The systematic part `f(θ, φ)`, `None` without one.
    pub(crate) fn systematic(&self) -> Option<&'m Systematic> {
        self.systematic
    }

    /// The factor `L` of the random part (`L Lᵀ = Σ`), `None` without one.
    pub(crate) fn factor(&self) -> Option<&Mat3> {
        self.factor.as_ref()
    }

    /// The systematic part `f(θ, φ)` of [`Self::fle`] for the tracker-frame
    /// normal `n` (docs/method.md §2, §4), `None` without one.
    #[inline]
    pub(crate) fn systematic_part(&self, n: &Vec3) -> Option<Vec3> {
        self.systematic.map(|s| {
            let (theta, phi) = theta_phi_deg(n);
            s.eval(theta, phi)
        })
    }
}

/// Perturbs one frame (docs/method.md §5): `out[i] = perfect[i] + f(θ_i, φ_i) + ε_i`
/// with θ, φ from `normals[i]` (tracker coordinates) and `ε_i ~ N(0, Σ)`.
/// `normals` may be empty only when the model has no systematic part. Reusable by
/// Monte-Carlo code: perfect positions `R·p + T` and normals `R·n` in, measured out.
///
/// # Panics
/// If `out` and `perfect` differ in length, or `normals` differs in length
/// while non-empty or while the model has a systematic part (programming
/// errors, not data errors).
pub fn perturb_frame<R: Rng + ?Sized>(
    sampler: &FleSampler<'_>,
    perfect: &[Vec3],
    normals: &[Vec3],
    rng: &mut R,
    out: &mut [Vec3],
) {
    assert_eq!(perfect.len(), out.len(), "perturb_frame: output length");
    let normals_ok = normals.len() == perfect.len() || (normals.is_empty() && !sampler.has_systematic());
    assert!(normals_ok, "perturb_frame: normals length");
    for (i, (x, o)) in perfect.iter().zip(out.iter_mut()).enumerate() {
        *o = x + sampler.fle(normals.get(i), rng);
    }
}

/// Simulated measured markers (docs/method.md §5): for every pose `(R, T)` and
/// marker `(p, n)`, `x_measured = R·p + T + f(θ, φ) + ε`, θ, φ from `R·n`
/// (docs/method.md §2), `ε ~ N(0, Σ)` with the model's full covariance. With a
/// cone, a marker whose true normal `R·n` is outside `visibility_cone_deg` of
/// the direction from its true position to the camera origin is not seen
/// (its noise is still drawn, so visibility does not shift the streams).
/// Reproducible from `seed`: frames are drawn in chunks of [`CHUNK_FRAMES`],
/// chunk `c` from ChaCha8 stream `c`.
pub fn synthesize_markers(
    tool: &Tool,
    poses: &PoseFrames,
    model: &ErrorModel,
    visibility_cone_deg: Option<f64>,
    seed: u64,
) -> Result<MarkerFrames, SynthError> {
    check_inputs(tool, poses, model, visibility_cone_deg)?;
    let sampler = FleSampler::new(model);
    let n_markers = tool.markers.len();
    let chunks: Vec<(Vec<Vec3>, Vec<bool>)> = poses
        .poses
        .par_chunks(CHUNK_FRAMES)
        .enumerate()
        .map(|(c, chunk)| synthesize_chunk(tool, chunk, &sampler, visibility_cone_deg, stream_rng(seed, c as u64)))
        .collect();
    let mut out = MarkerFrames::new(n_markers);
    out.times = poses.times.clone();
    out.positions.reserve(poses.poses.len() * n_markers);
    out.seen.reserve(poses.poses.len() * n_markers);
    for (positions, seen) in chunks {
        out.positions.extend(positions);
        out.seen.extend(seen);
    }
    Ok(out)
}

fn synthesize_chunk(
    tool: &Tool,
    poses: &[Rigid],
    sampler: &FleSampler<'_>,
    cone: Option<f64>,
    mut rng: ChaCha8Rng,
) -> (Vec<Vec3>, Vec<bool>) {
    let n = tool.markers.len();
    let mut positions = Vec::with_capacity(poses.len() * n);
    let mut seen = Vec::with_capacity(poses.len() * n);
    for pose in poses {
        for m in &tool.markers {
            let x = pose.apply(&m.position);
            let normal = m.normal.map(|n| pose.rotate(&n));
            let measured = x + sampler.fle(normal.as_ref(), &mut rng);
            let visible = match (cone, normal) {
                (Some(c), Some(nt)) => is_visible(&x, &nt, c),
                _ => true,
            };
            positions.push(if visible { measured } else { Vec3::zeros() });
            seen.push(visible);
        }
    }
    (positions, seen)
}

fn check_inputs(tool: &Tool, poses: &PoseFrames, model: &ErrorModel, cone: Option<f64>) -> Result<(), SynthError> {
    if let Some(c) = cone
        && !(c > 0.0 && c <= 180.0)
    {
        return Err(SynthError::BadCone(c));
    }
    if (model.systematic.is_some() || cone.is_some())
        && let Some(m) = tool.markers.iter().find(|m| m.normal.is_none())
    {
        return Err(SynthError::MissingNormal(m.id.clone()));
    }
    let finite_pose = |p: &Rigid| p.rotation.iter().chain(p.translation.iter()).all(|v| v.is_finite());
    if !poses.poses.iter().all(finite_pose) {
        return Err(SynthError::NonFinite("poses"));
    }
    model.validate().map_err(|e| SynthError::InvalidModel(e.to_string()))?;
    Ok(())
}

fn check_rate(frame_rate_hz: f64) -> Result<(), SynthError> {
    if frame_rate_hz.is_finite() && frame_rate_hz > 0.0 { Ok(()) } else { Err(SynthError::BadFrameRate(frame_rate_hz)) }
}

/// ChaCha8 seeded from `seed`, on stream `stream`.
fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::angles::{phi_deg, theta_deg};
    use crate::geometry::is_rotation;
    use crate::model::RandomPart;
    use crate::tool::Marker;
    use std::collections::BTreeMap;

    fn flat_tool() -> Tool {
        let markers = [(-30.0, 40.0), (30.0, 40.0), (-20.0, 0.0), (20.0, 0.0), (-10.0, -40.0), (10.0, -40.0)]
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| Marker {
                id: format!("P{}", i + 1),
                position: Vec3::new(x, y, 0.0),
                normal: Some(Vec3::z()),
            })
            .collect();
        Tool::new("pointer", markers, Some(Vec3::new(0.0, -130.0, 0.0)), BTreeMap::new()).unwrap()
    }

    #[test]
    fn pivot_sweep_keeps_tip_on_divot() {
        let tip = Vec3::new(0.0, -130.0, 0.0);
        let q = Vec3::from(DEFAULT_DIVOT);
        let s = pivot_sweep(&tip, &q, 500, DEFAULT_FRAME_RATE_HZ, 3).unwrap();
        assert_eq!(s.poses.len(), 500);
        assert_eq!(s.times[30], 1.0);
        for p in &s.poses {
            assert!(is_rotation(&p.rotation, 1e-12));
            assert!((p.apply(&tip) - q).norm() < 1e-9);
        }
        // φ = −α for a normal along +z (docs/method.md §5).
        let ph = PivotPhases::from_seed(3);
        let (alpha, _, _) = ph.angles_deg(s.times[77]);
        assert!((phi_deg(&(s.poses[77].rotation * Vec3::z())) + alpha).abs() < 1e-9);
        assert!(pivot_sweep(&tip, &q, 5, 0.0, 1).is_err());
    }

    #[test]
    fn laparoscope_trocar_is_fixed() {
        let poses = laparoscope_poses(200, 9);
        let trocar = Vec3::from(LAPAROSCOPE_TROCAR_TRACKER);
        for p in &poses {
            assert!(is_rotation(&p.rotation, 1e-12));
            assert!((p.apply(&Vec3::from(LAPAROSCOPE_TROCAR_TOOL)) - trocar).norm() < 1e-9);
            // The scope axis R·ẑ points away from the camera (the Rx(180°) flip):
            // the lens is further from the camera than the trocar.
            assert!((p.rotation * Vec3::z()).z < 0.0);
        }
        assert_eq!(poses, laparoscope_poses(200, 9));
        assert_ne!(poses, laparoscope_poses(200, 10));
    }

    #[test]
    fn laparoscope_tilts_are_normal_23_deg_clipped_at_60() {
        // R·ẑ = Rx(α)·Ry(β)·(−ẑ) = (−sin β, cos β sin α, −cos β cos α).
        let poses = laparoscope_poses(6000, 1);
        let tilts: Vec<(f64, f64)> = poses
            .iter()
            .map(|p| {
                let a = p.rotation * Vec3::z();
                (a.y.atan2(-a.z).to_degrees(), (-a.x).asin().to_degrees())
            })
            .collect();
        for pick in [|t: &(f64, f64)| t.0, |t: &(f64, f64)| t.1] {
            let v: Vec<f64> = tilts.iter().map(pick).collect();
            let n = v.len() as f64;
            let mean = v.iter().sum::<f64>() / n;
            let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
            // Clipping at 2.6 σ keeps the SD at 22.8°; its sampling SE is 0.21°, the mean's 0.3°.
            assert!(mean.abs() < 1.2 && (22.0..23.5).contains(&sd), "mean {mean}, sd {sd}");
            assert!(v.iter().all(|x| x.abs() <= 60.0 + 1e-9));
            // P(|N(0, 23)| > 60) = 0.91 %: 54 ± 7 of 6000 sit on the clip.
            let clipped = v.iter().filter(|x| x.abs() > 60.0 - 1e-9).count();
            assert!((25..=95).contains(&clipped), "{clipped} clipped");
        }
    }

    #[test]
    fn visibility_cone() {
        let x = Vec3::new(0.0, 0.0, -2200.0);
        assert!(is_visible(&x, &Vec3::z(), 70.0));
        assert!(is_visible(&x, &(rot_x(69.0) * Vec3::z()), 70.0));
        assert!(!is_visible(&x, &(rot_x(71.0) * Vec3::z()), 70.0));
        assert!(!is_visible(&x, &(-Vec3::z()), 70.0));
        assert!(!is_visible(&x, &Vec3::zeros(), 70.0));
    }

    #[test]
    fn noise_free_systematic_only_is_exact() {
        let tool = flat_tool();
        let poses = pivot_sweep(&tool.tip.unwrap(), &Vec3::from(DEFAULT_DIVOT), 40, 30.0, 1).unwrap();
        let mut model = ErrorModel::paper_table3();
        model.random = None;
        let m = synthesize_markers(&tool, &poses, &model, None, 5).unwrap();
        let s = model.systematic.as_ref().unwrap();
        for (j, pose) in poses.poses.iter().enumerate() {
            let (xs, seen) = m.frame(j);
            for (i, mk) in tool.markers.iter().enumerate() {
                let n = pose.rotate(&mk.normal.unwrap());
                let expect = pose.apply(&mk.position) + s.eval(theta_deg(&n), phi_deg(&n));
                assert!(seen[i]);
                assert!((xs[i] - expect).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn random_part_has_the_model_covariance() {
        let tool = flat_tool();
        let pose = Rigid { rotation: Mat3::identity(), translation: Vec3::new(0.0, 0.0, -2200.0) };
        let poses = static_poses(&pose, 4000, 30.0).unwrap();
        let sigma = Mat3::new(4e-4, 1e-4, 0.0, 1e-4, 9e-4, -2e-4, 0.0, -2e-4, 0.0121);
        let model = ErrorModel {
            name: None,
            description: None,
            units: crate::model::Units::paper(),
            systematic: None,
            random: Some(RandomPart::normal(sigma)),
        };
        let m = synthesize_markers(&tool, &poses, &model, Some(70.0), 11).unwrap();
        let mut cov = Mat3::zeros();
        let mut n = 0.0;
        for j in 0..m.len() {
            let (xs, _) = m.frame(j);
            for (x, mk) in xs.iter().zip(&tool.markers) {
                let e = x - pose.apply(&mk.position);
                cov += e * e.transpose();
                n += 1.0;
            }
        }
        cov /= n;
        // 24000 samples: relative error of a variance ~ sqrt(2/24000) ≈ 1 %.
        for r in 0..3 {
            for k in 0..3 {
                let tol = 0.05 * (sigma[(r, r)] * sigma[(k, k)]).sqrt();
                assert!((cov[(r, k)] - sigma[(r, k)]).abs() < tol, "{cov} vs {sigma}");
            }
        }
    }

    #[test]
    fn reproducible_and_thread_independent() {
        let tool = flat_tool();
        let poses = pivot_sweep(&tool.tip.unwrap(), &Vec3::from(DEFAULT_DIVOT), 3 * CHUNK_FRAMES + 7, 30.0, 2).unwrap();
        let model = ErrorModel::paper_table3();
        let a = synthesize_markers(&tool, &poses, &model, Some(70.0), 42).unwrap();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let b = one.install(|| synthesize_markers(&tool, &poses, &model, Some(70.0), 42).unwrap());
        assert_eq!(a, b);
        let c = synthesize_markers(&tool, &poses, &model, Some(70.0), 43).unwrap();
        assert_ne!(a.positions, c.positions);
    }

    #[test]
    fn refuses_bad_inputs() {
        let mut tool = flat_tool();
        let poses = static_poses(&Rigid::identity(), 3, 30.0).unwrap();
        let model = ErrorModel::paper_table3();
        assert_eq!(synthesize_markers(&tool, &poses, &model, Some(0.0), 1), Err(SynthError::BadCone(0.0)));
        tool.markers[2].normal = None;
        assert!(matches!(synthesize_markers(&tool, &poses, &model, None, 1), Err(SynthError::MissingNormal(_))));
        let independent = ErrorModel::independent(Vec3::new(0.02, 0.02, 0.1));
        assert!(synthesize_markers(&tool, &poses, &independent, None, 1).is_ok());
        assert!(static_poses(&Rigid::identity(), 3, f64::NAN).is_err());
    }

    #[test]
    fn perturb_frame_matches_synthesize() {
        // The lower-level call reproduces the synthesizer on one frame.
        let tool = flat_tool();
        let pose = Rigid { rotation: rot_x(20.0) * rot_y(-10.0), translation: Vec3::new(-235.0, -140.0, -2100.0) };
        let model = ErrorModel::paper_table3();
        let frames = synthesize_markers(&tool, &at_frame_rate(vec![pose], 30.0), &model, None, 77).unwrap();
        let perfect: Vec<Vec3> = tool.markers.iter().map(|m| pose.apply(&m.position)).collect();
        let normals: Vec<Vec3> = tool.markers.iter().map(|m| pose.rotate(&m.normal.unwrap())).collect();
        let mut out = vec![Vec3::zeros(); perfect.len()];
        perturb_frame(&FleSampler::new(&model), &perfect, &normals, &mut stream_rng(77, 0), &mut out);
        assert_eq!(out.as_slice(), frames.frame(0).0);
    }
}
