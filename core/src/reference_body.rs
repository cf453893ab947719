//! Reference rigid body by iterative averaging (paper §5.2.1; docs/method.md
//! §3.2).
//!
//! Starting from a nominal geometry `X_ref,0` (a physical measurement within
//! about 5 mm), every frame with at least three seen markers is registered
//! onto the current body (docs/method.md §3.1), its seen markers are mapped back
//! into the tool frame, and the per-marker average is the next body
//! `X_ref,k+1`. After each pass the new body is registered onto the previous
//! one and kept in that frame, so the tool frame — and with it a calibrated
//! tip — does not drift from the nominal one. The passes stop when the
//! largest per-marker change is below a tolerance.

use crate::frames::MarkerFrames;
use crate::geometry::{Rigid, Vec3};
use crate::registration::{fre_rms, register, register_pairs};
use crate::tool::Tool;

/// Default stopping tolerance on the largest per-marker change, mm.
pub const DEFAULT_TOLERANCE_MM: f64 = 1e-4;
/// Default maximum number of averaging passes (the paper needed 3–4).
pub const DEFAULT_MAX_ITERATIONS: usize = 20;

/// Stopping rule of the iteration (docs/method.md §3.2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceBodyOptions {
    /// Stop when the largest per-marker change of a pass is below this, mm.
    pub tolerance_mm: f64,
    /// Stop after this many passes in any case.
    pub max_iterations: usize,
}

impl Default for ReferenceBodyOptions {
    fn default() -> Self {
        Self { tolerance_mm: DEFAULT_TOLERANCE_MM, max_iterations: DEFAULT_MAX_ITERATIONS }
    }
}

/// Why a reference body cannot be refined.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReferenceBodyError {
    /// The nominal geometry and the frames have different marker counts.
    #[error("the nominal body has {nominal} markers but the frames have {frames}")]
    MarkerCountMismatch {
        /// Markers of the nominal body.
        nominal: usize,
        /// Marker columns of the frames.
        frames: usize,
    },
    /// Fewer than three nominal markers.
    #[error("a reference body needs at least 3 markers, got {0}")]
    TooFewMarkers(usize),
    /// A nominal or seen coordinate is NaN or infinite.
    #[error("non-finite coordinate ({0})")]
    NonFinite(String),
    /// Tolerance not positive and finite, or zero iterations.
    #[error("invalid options: {0}")]
    InvalidOptions(String),
    /// No frame has three seen, non-collinear markers.
    #[error("no frame has at least 3 seen, non-collinear markers: nothing to average")]
    NoUsableFrames,
}

/// A refined reference body and how it was reached (docs/method.md §3.2; the
/// `reference_body` job result of docs/api.md).
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceBody {
    /// Refined marker positions in the tool frame (the nominal body's frame),
    /// in marker order, mm. Markers never seen keep their nominal position.
    pub positions: Vec<Vec3>,
    /// Averaging passes made.
    pub iterations: usize,
    /// Largest per-marker change of the last pass, mm.
    pub max_change_mm: f64,
    /// Whether `max_change_mm` fell below the tolerance (else `max_iterations` was reached).
    pub converged: bool,
    /// Frames that took part (≥ 3 seen markers and a non-degenerate registration).
    pub frames_used: usize,
    /// Per marker, the number of frames in which it was seen and averaged.
    pub samples_per_marker: Vec<usize>,
    /// Mean over the used frames of the per-frame RMS FRE against the nominal body, mm.
    pub nominal_fre_rms_mm: f64,
    /// Mean over the used frames of the per-frame RMS FRE against the refined body, mm.
    pub fre_rms_mm: f64,
}

impl ReferenceBody {
    /// The tool with its marker positions replaced by the refined ones (ids,
    /// normals, tip and targets unchanged: the body is kept in the nominal
    /// frame, so they stay valid).
    pub fn apply_to(&self, tool: &Tool) -> Tool {
        let mut refined = tool.clone();
        for (marker, p) in refined.markers.iter_mut().zip(&self.positions) {
            marker.position = *p;
        }
        refined
    }
}

/// Refines the reference body of `tool` from a marker session (paper §5.2.1,
/// docs/method.md §3.2); see [`refine_reference_body`].
pub fn refine_tool(
    tool: &Tool,
    frames: &MarkerFrames,
    options: ReferenceBodyOptions,
) -> Result<ReferenceBody, ReferenceBodyError> {
    refine_reference_body(&tool.positions(), frames, options)
}

/// Iterative averaging of the reference body (paper §5.2.1, docs/method.md
/// §3.2) from a nominal geometry `nominal` (tool frame, marker order of the
/// frames).
///
/// Each pass: register the current body onto every frame with ≥ 3 seen
/// markers, map the seen markers back into the tool frame, average per
/// marker, register the average onto the current body and keep it in that
/// frame. Stops when the largest per-marker change is below
/// `options.tolerance_mm`, or after `options.max_iterations` passes.
/// Frames whose seen markers are collinear are skipped.
pub fn refine_reference_body(
    nominal: &[Vec3],
    frames: &MarkerFrames,
    options: ReferenceBodyOptions,
) -> Result<ReferenceBody, ReferenceBodyError> {
    validate(nominal, frames, &options)?;
    let usable = usable_frames(nominal, frames);
    if usable.is_empty() {
        return Err(ReferenceBodyError::NoUsableFrames);
    }
    let mut body = nominal.to_vec();
    let mut samples_per_marker = vec![0; nominal.len()];
    let (mut iterations, mut max_change_mm, mut converged) = (0, f64::INFINITY, false);
    while iterations < options.max_iterations {
        let (average, counts) = average_pass(&body, frames, &usable);
        let next = align_onto(&average, &body, &counts);
        max_change_mm = next.iter().zip(&body).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
        body = next;
        samples_per_marker = counts;
        iterations += 1;
        if max_change_mm < options.tolerance_mm {
            converged = true;
            break;
        }
    }
    Ok(ReferenceBody {
        nominal_fre_rms_mm: mean_frame_fre_rms(nominal, frames, &usable),
        fre_rms_mm: mean_frame_fre_rms(&body, frames, &usable),
        positions: body,
        iterations,
        max_change_mm,
        converged,
        frames_used: usable.len(),
        samples_per_marker,
    })
}

fn validate(nominal: &[Vec3], frames: &MarkerFrames, options: &ReferenceBodyOptions) -> Result<(), ReferenceBodyError> {
    if nominal.len() < 3 {
        return Err(ReferenceBodyError::TooFewMarkers(nominal.len()));
    }
    if nominal.len() != frames.n_markers {
        return Err(ReferenceBodyError::MarkerCountMismatch { nominal: nominal.len(), frames: frames.n_markers });
    }
    if !(options.tolerance_mm.is_finite() && options.tolerance_mm > 0.0) {
        return Err(ReferenceBodyError::InvalidOptions(format!(
            "tolerance_mm must be positive and finite, got {}",
            options.tolerance_mm
        )));
    }
    if options.max_iterations == 0 {
        return Err(ReferenceBodyError::InvalidOptions("max_iterations must be at least 1".into()));
    }
    if let Some(i) = nominal.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(ReferenceBodyError::NonFinite(format!("nominal marker {i}")));
    }
    for j in 0..frames.len() {
        let (positions, seen) = frames.frame(j);
        if let Some(i) = (0..positions.len()).find(|&i| seen[i] && !positions[i].iter().all(|v| v.is_finite())) {
            return Err(ReferenceBodyError::NonFinite(format!("frame {j}, marker {i}")));
        }
    }
    Ok(())
}

/// Frames with ≥ 3 seen markers whose registration onto the nominal body is
/// defined (not collinear). Collinearity of the seen subset is a property
/// of the body, so this set does not change between passes for bodies
/// within a few mm of each other.
fn usable_frames(nominal: &[Vec3], frames: &MarkerFrames) -> Vec<usize> {
    (0..frames.len()).filter(|&j| frames.seen_count(j) >= 3 && register_frame(nominal, frames, j).is_some()).collect()
}

/// Registration of the seen markers of `body` onto frame `j` (docs/method.md §3.1).
fn register_frame(body: &[Vec3], frames: &MarkerFrames, j: usize) -> Option<Rigid> {
    let (positions, seen) = frames.frame(j);
    register_pairs(body.iter().zip(positions).zip(seen).filter(|(_, s)| **s).map(|(pair, _)| pair)).ok()
}

/// One averaging pass (paper §5.2.1): every used frame's seen markers mapped
/// back into the tool frame by the inverse registration, averaged per marker.
/// Markers never seen keep their current position (count 0).
fn average_pass(body: &[Vec3], frames: &MarkerFrames, usable: &[usize]) -> (Vec<Vec3>, Vec<usize>) {
    let mut sums = vec![Vec3::zeros(); body.len()];
    let mut counts = vec![0usize; body.len()];
    for &j in usable {
        let Some(pose) = register_frame(body, frames, j) else { continue };
        let inverse = pose.inverse();
        let (positions, seen) = frames.frame(j);
        for i in (0..body.len()).filter(|&i| seen[i]) {
            // Sum relative to the current position: small numbers, no cancellation.
            sums[i] += inverse.apply(&positions[i]) - body[i];
            counts[i] += 1;
        }
    }
    let average = body
        .iter()
        .zip(sums.iter().zip(&counts))
        .map(|(b, (s, &n))| if n > 0 { b + s / n as f64 } else { *b })
        .collect();
    (average, counts)
}

/// Registers the new body onto the previous one (on the markers that were
/// averaged) and returns it in the previous body's frame (docs/method.md §3.2:
/// no drift of the tool frame). Falls back to the unaligned average when
/// fewer than three markers were averaged or they are collinear.
fn align_onto(average: &[Vec3], previous: &[Vec3], counts: &[usize]) -> Vec<Vec3> {
    let (from, onto): (Vec<Vec3>, Vec<Vec3>) =
        average.iter().zip(previous).zip(counts).filter(|(_, n)| **n > 0).map(|((a, p), _)| (*a, *p)).unzip();
    match register(&from, &onto) {
        Ok(transform) => average
            .iter()
            .zip(previous.iter().zip(counts))
            .map(|(a, (p, &n))| if n > 0 { transform.apply(a) } else { *p })
            .collect(),
        Err(_) => average.to_vec(),
    }
}

/// Mean over the used frames of the per-frame RMS FRE of `body`
/// (docs/method.md §1: FRE with every seen marker in the registration).
fn mean_frame_fre_rms(body: &[Vec3], frames: &MarkerFrames, usable: &[usize]) -> f64 {
    let mut total = 0.0;
    let mut n = 0usize;
    for &j in usable {
        let (positions, seen) = frames.frame(j);
        let (tool, measured): (Vec<Vec3>, Vec<Vec3>) =
            (0..body.len()).filter(|&i| seen[i]).map(|i| (body[i], positions[i])).unzip();
        if let Ok(pose) = register(&tool, &measured) {
            total += fre_rms(&tool, &measured, &pose);
            n += 1;
        }
    }
    if n > 0 { total / n as f64 } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Mat3, rot_x, rot_y, rot_z};
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// A 6-marker non-planar body (pointer-like, tool frame, mm).
    fn true_body() -> Vec<Vec3> {
        vec![
            Vec3::new(-30.0, 40.0, 0.0),
            Vec3::new(30.0, 40.0, 2.0),
            Vec3::new(-20.0, 0.0, -3.0),
            Vec3::new(20.0, 0.0, 5.0),
            Vec3::new(-10.0, -40.0, 1.0),
            Vec3::new(10.0, -40.0, -2.0),
        ]
    }

    /// Synthetic frames of `body` at random poses near the camera's axis,
    /// each marker hidden with probability `p_hidden`, Gaussian noise `sigma`.
    fn frames_of(body: &[Vec3], n: usize, p_hidden: f64, sigma: f64, seed: u64) -> MarkerFrames {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma.max(1e-300)).expect("sigma");
        let mut frames = MarkerFrames::new(body.len());
        for j in 0..n {
            let rotation: Mat3 = rot_x(rng.random_range(-60.0..60.0))
                * rot_y(rng.random_range(-60.0..60.0))
                * rot_z(rng.random_range(-180.0..180.0));
            let translation = Vec3::new(rng.random_range(-300.0..300.0), rng.random_range(-300.0..300.0), -2200.0);
            let pose = Rigid { rotation, translation };
            let row: Vec<Option<Vec3>> = body
                .iter()
                .map(|p| {
                    let e = if sigma > 0.0 {
                        Vec3::new(noise.sample(&mut rng), noise.sample(&mut rng), noise.sample(&mut rng))
                    } else {
                        Vec3::zeros()
                    };
                    (rng.random::<f64>() >= p_hidden).then(|| pose.apply(p) + e)
                })
                .collect();
            frames.push(j as f64 / 30.0, row);
        }
        frames
    }

    /// Largest residual after registering `a` onto `b`: equality up to the rigid gauge.
    fn rigid_distance(a: &[Vec3], b: &[Vec3]) -> f64 {
        let t = register(a, b).expect("registers");
        a.iter().zip(b).map(|(p, q)| (t.apply(p) - q).norm()).fold(0.0, f64::max)
    }

    fn perturbed(body: &[Vec3], offsets: &[(f64, f64, f64)]) -> Vec<Vec3> {
        body.iter().zip(offsets).map(|(p, o)| p + Vec3::new(o.0, o.1, o.2)).collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        #[test]
        fn noise_free_recovers_true_body(offsets in prop::collection::vec((-2.8..2.8f64, -2.8..2.8f64, -2.8..2.8f64), 6),
                                         seed in any::<u64>()) {
            // Up to 5 mm per marker (|offset| ≤ 2.8·√3 ≈ 4.85 mm), a third of the markers hidden.
            let truth = true_body();
            let nominal = perturbed(&truth, &offsets);
            let frames = frames_of(&truth, 300, 0.3, 0.0, seed);
            let options = ReferenceBodyOptions { tolerance_mm: 1e-9, max_iterations: 200 };
            let rb = refine_reference_body(&nominal, &frames, options).unwrap();
            prop_assert!(rb.converged, "{} passes, change {}", rb.iterations, rb.max_change_mm);
            prop_assert!(rigid_distance(&rb.positions, &truth) < 1e-6, "{}", rigid_distance(&rb.positions, &truth));
            prop_assert!(rb.fre_rms_mm < 1e-6);
            prop_assert!(rb.nominal_fre_rms_mm > rb.fre_rms_mm);
        }

        #[test]
        fn noisy_refinement_lowers_fre_and_keeps_frame(offsets in prop::collection::vec((-2.8..2.8f64, -2.8..2.8f64, -2.8..2.8f64), 6),
                                                        seed in any::<u64>()) {
            let truth = true_body();
            let nominal = perturbed(&truth, &offsets);
            let frames = frames_of(&truth, 300, 0.2, 0.1, seed);
            let rb = refine_reference_body(&nominal, &frames, ReferenceBodyOptions::default()).unwrap();
            prop_assert!(rb.converged);
            prop_assert!(rb.iterations <= DEFAULT_MAX_ITERATIONS);
            prop_assert!(rb.fre_rms_mm <= rb.nominal_fre_rms_mm);
            prop_assert!(rigid_distance(&rb.positions, &truth) < 0.1);
            // No drift: the first pass is put exactly into the nominal frame and
            // later passes onto the previous body (docs/method.md §3.2). To first
            // order the best rigid fit onto the nominal moves a body by the
            // orthogonal projection of its change since the first pass onto the
            // rigid motions, so its RMS motion is at most the RMS of that change
            // (typically a fifth of it; 2 % slack for the second order). And it
            // stays below the noise σ (0.1 mm; ≤ 0.01 mm typically, 0.05 mm in
            // the tail of 5000 cases).
            let rms = |v: &[Vec3]| (v.iter().map(Vec3::norm_squared).sum::<f64>() / v.len() as f64).sqrt();
            let first_pass = refine_reference_body(&nominal, &frames, ReferenceBodyOptions { max_iterations: 1, ..Default::default() }).unwrap();
            let later_change: Vec<Vec3> = rb.positions.iter().zip(&first_pass.positions).map(|(a, b)| a - b).collect();
            let t = register(&rb.positions, &nominal).unwrap();
            let motion: Vec<Vec3> = rb.positions.iter().map(|p| t.apply(p) - p).collect();
            prop_assert!(rms(&motion) <= 1.02 * rms(&later_change) + 1e-9, "moved {} mm RMS for later passes' {} mm", rms(&motion), rms(&later_change));
            let moved = motion.iter().map(Vec3::norm).fold(0.0, f64::max);
            prop_assert!(moved < 0.1, "refined body moved by {moved} mm against the nominal frame");
        }
    }

    #[test]
    fn default_tolerance_converges_in_a_few_passes() {
        let truth = true_body();
        let offsets = [
            (3.0, -2.0, 1.0),
            (-2.5, 2.5, 2.0),
            (1.0, 1.0, -4.0),
            (0.0, -3.0, 3.0),
            (2.0, 2.0, 2.0),
            (-3.0, 0.0, -2.5),
        ];
        let nominal = perturbed(&truth, &offsets);
        let frames = frames_of(&truth, 500, 0.25, 0.0, 42);
        let rb = refine_reference_body(&nominal, &frames, ReferenceBodyOptions::default()).unwrap();
        // Measured: 10 passes, last change 4e-5 mm, error 2e-5 mm (a quarter of the markers hidden).
        assert!(rb.converged && rb.iterations <= 12, "{} passes", rb.iterations);
        assert!(rb.max_change_mm < DEFAULT_TOLERANCE_MM);
        assert!(rigid_distance(&rb.positions, &truth) < DEFAULT_TOLERANCE_MM);
        assert_eq!(rb.frames_used, (0..frames.len()).filter(|&j| frames.seen_count(j) >= 3).count());
        assert!(rb.samples_per_marker.iter().all(|&n| n > 300));
    }

    #[test]
    fn unseen_marker_keeps_nominal_position() {
        let truth = true_body();
        let nominal = perturbed(
            &truth,
            &[(0.5, 0.0, 0.0), (0.0, 0.5, 0.0), (0.0, 0.0, 0.5), (0.0, 0.0, 0.0), (0.2, 0.2, 0.0), (1.0, 1.0, 1.0)],
        );
        let mut frames = frames_of(&truth, 100, 0.0, 0.0, 3);
        for j in 0..frames.len() {
            frames.seen[j * 6 + 5] = false;
        }
        let rb = refine_reference_body(&nominal, &frames, ReferenceBodyOptions::default()).unwrap();
        assert_eq!(rb.samples_per_marker[5], 0);
        assert_eq!(rb.positions[5], nominal[5]);
        assert!(rigid_distance(&rb.positions[..5], &truth[..5]) < 1e-6);
    }

    #[test]
    fn bad_input_is_refused() {
        let truth = true_body();
        let frames = frames_of(&truth, 10, 0.0, 0.0, 1);
        let opts = ReferenceBodyOptions::default();
        assert!(matches!(
            refine_reference_body(&truth[..5], &frames, opts),
            Err(ReferenceBodyError::MarkerCountMismatch { .. })
        ));
        assert_eq!(
            refine_reference_body(&truth[..2], &MarkerFrames::new(2), opts),
            Err(ReferenceBodyError::TooFewMarkers(2))
        );
        let bad = ReferenceBodyOptions { tolerance_mm: f64::NAN, ..opts };
        assert!(matches!(refine_reference_body(&truth, &frames, bad), Err(ReferenceBodyError::InvalidOptions(_))));
        let zero = ReferenceBodyOptions { max_iterations: 0, ..opts };
        assert!(matches!(refine_reference_body(&truth, &frames, zero), Err(ReferenceBodyError::InvalidOptions(_))));
        let mut nan = frames.clone();
        nan.positions[7].z = f64::INFINITY;
        assert!(matches!(refine_reference_body(&truth, &nan, opts), Err(ReferenceBodyError::NonFinite(_))));
        let mut hidden = frames.clone();
        for (j, s) in hidden.seen.iter_mut().enumerate() {
            *s = j % 6 < 2;
        }
        assert_eq!(refine_reference_body(&truth, &hidden, opts), Err(ReferenceBodyError::NoUsableFrames));
    }

    #[test]
    fn apply_to_replaces_positions_only() {
        use crate::tool::Marker;
        let truth = true_body();
        let markers = truth
            .iter()
            .enumerate()
            .map(|(i, p)| Marker { id: format!("P{i}"), position: *p, normal: Some(Vec3::z()) })
            .collect();
        let tool = Tool::new("t", markers, Some(Vec3::new(0.0, -130.0, 0.0)), Default::default()).unwrap();
        let frames = frames_of(&truth, 50, 0.1, 0.05, 9);
        let rb = refine_tool(&tool, &frames, ReferenceBodyOptions::default()).unwrap();
        let refined = rb.apply_to(&tool);
        assert_eq!(refined.tip, tool.tip);
        assert_eq!(refined.positions(), rb.positions);
        assert_eq!(refined.markers[0].normal, Some(Vec3::z()));
    }
}
