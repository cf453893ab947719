//! Leave-one-out FLE samples (paper §5.3, eq. 11–14; docs/method.md §3.5).
//!
//! For each frame and each seen marker i, the *other* seen markers are
//! registered to the reference body, marker i of the reference is mapped with
//! that transform to `x_rb,loo`, and `e = x_m − x_rb,loo` is recorded with θ, φ,
//! position and speed of marker i. The cross-covariance of the frame is
//! accumulated once and marker i removed from it in O(1)
//! ([`CrossCovariance::remove`]), so a frame of n markers costs n 3×3 solves,
//! each by [`CrossCovariance::solve`].

use crate::angles::{speed, theta_phi_deg};
use crate::frames::MarkerFrames;
use crate::geometry::Vec3;
use crate::registration::CrossCovariance;
use rayon::prelude::*;

/// Target size of one work item's output buffer. Kept below glibc's 128 KiB
/// mmap threshold: larger buffers are fresh mappings each call, and their
/// page faults cost as much as the registrations. Results are concatenated
/// in frame order, so the chunking never changes the result.
const CHUNK_BYTES: usize = 64 * 1024;

/// One leave-one-out FLE sample (docs/method.md §3.5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LooSample {
    /// Frame index in the session.
    pub frame: usize,
    /// Marker index in the tool's marker order.
    pub marker: usize,
    /// `e = x_m − x_rb,loo` (paper eq. 11 without the TRE term), tracker axes, mm.
    pub error: Vec3,
    /// θ of `R·n_i`, degrees (docs/method.md §2), `R` the leave-one-out registration.
    pub theta: f64,
    /// φ of `R·n_i`, degrees (docs/method.md §2).
    pub phi: f64,
    /// The measured position `x_m`, tracker coordinates, mm.
    pub position: Vec3,
    /// Speed of the marker (docs/method.md §2), mm/s; `None` in the first frame,
    /// after a gap (marker not seen in the previous frame) or without a valid Δt.
    pub speed: Option<f64>,
}

/// Why leave-one-out sampling cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LooError {
    /// The reference body, its normals and the session disagree on the marker count.
    #[error("reference has {reference} markers, normals {normals}, the session {session}")]
    LengthMismatch { reference: usize, normals: usize, session: usize },
    /// A reference position or normal is NaN or infinite.
    #[error("reference body contains a non-finite value")]
    NonFinite,
}

/// Leave-one-out FLE samples of a session (paper §5.3, docs/method.md §3.5).
///
/// `reference[i]` and `normals[i]` are marker i of the reference body (tool
/// frame); `frames` has the same marker columns. Frames with fewer than four
/// seen markers (three others are needed) or a non-finite seen position are
/// skipped, as is any single registration that is degenerate. With
/// `all_seen_only`, only frames in which every marker is seen are used
/// (paper §5.4: the fit uses only frames with all 22 active IREDs).
///
/// θ, φ are computed from `R·n_i` with `R` the leave-one-out registration, as
/// the paper states ("from R·n_i"); this is the orientation a lab can know
/// without the marker's own, erroneous, measurement.
///
/// Runs in parallel over frames; the result is in (frame, marker) order and
/// does not depend on the thread count.
pub fn leave_one_out(
    reference: &[Vec3],
    normals: &[Vec3],
    frames: &MarkerFrames,
    all_seen_only: bool,
) -> Result<Vec<LooSample>, LooError> {
    let n = frames.n_markers;
    if reference.len() != n || normals.len() != n {
        return Err(LooError::LengthMismatch { reference: reference.len(), normals: normals.len(), session: n });
    }
    if !reference.iter().chain(normals).all(|v| v.iter().all(|c| c.is_finite())) {
        return Err(LooError::NonFinite);
    }
    let n_frames = frames.len();
    let chunk_frames = (CHUNK_BYTES / (n.max(1) * std::mem::size_of::<LooSample>())).max(1);
    let chunks: Vec<Vec<LooSample>> = (0..n_frames.div_ceil(chunk_frames))
        .into_par_iter()
        .map(|c| {
            let range = c * chunk_frames..((c + 1) * chunk_frames).min(n_frames);
            let mut out = Vec::with_capacity(range.len() * n);
            for j in range {
                loo_frame(reference, normals, frames, j, all_seen_only, &mut out);
            }
            out
        })
        .collect();
    let mut samples = Vec::with_capacity(chunks.iter().map(Vec::len).sum());
    for c in chunks {
        samples.extend(c);
    }
    Ok(samples)
}

/// Number of distinct frames that contributed samples (samples in frame order,
/// as [`leave_one_out`] returns them).
pub fn frames_used(samples: &[LooSample]) -> usize {
    samples.iter().enumerate().filter(|(k, s)| *k == 0 || samples[k - 1].frame != s.frame).count()
}

/// Appends the leave-one-out samples of frame `j` to `out`.
fn loo_frame(
    reference: &[Vec3],
    normals: &[Vec3],
    frames: &MarkerFrames,
    j: usize,
    all_seen_only: bool,
    out: &mut Vec<LooSample>,
) {
    let (xs, seen) = frames.frame(j);
    let n_seen = seen.iter().filter(|s| **s).count();
    if n_seen < 4 || (all_seen_only && n_seen < seen.len()) {
        return;
    }
    let Some(first) = seen.iter().position(|s| *s) else { return };
    let mut full = CrossCovariance::new(reference[first], xs[first]);
    for i in (0..xs.len()).filter(|&i| seen[i]) {
        if !xs[i].iter().all(|v| v.is_finite()) {
            return;
        }
        full.add(&reference[i], &xs[i]);
    }
    let previous = (j > 0).then(|| (frames.frame(j - 1), frames.times[j] - frames.times[j - 1]));
    for i in (0..xs.len()).filter(|&i| seen[i]) {
        let mut others = full;
        others.remove(&reference[i], &xs[i]);
        let Ok(transform) = others.solve() else { continue };
        let (theta, phi) = theta_phi_deg(&transform.rotate(&normals[i]));
        let speed = previous.and_then(|((xp, sp), dt)| if sp[i] { speed(&xp[i], &xs[i], dt) } else { None });
        out.push(LooSample {
            frame: j,
            marker: i,
            error: xs[i] - transform.apply(&reference[i]),
            theta,
            phi,
            position: xs[i],
            speed,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Rigid, rot_x, rot_y, rot_z};
    use crate::registration::register;

    fn body() -> (Vec<Vec3>, Vec<Vec3>) {
        let p: Vec<Vec3> = (0..7)
            .map(|i| {
                let a = i as f64 * 0.9;
                Vec3::new(50.0 * a.cos(), 40.0 * a.sin(), 10.0 * (i % 3) as f64)
            })
            .collect();
        let n: Vec<Vec3> = (0..7).map(|i| rot_x(10.0 * i as f64 - 30.0) * rot_y(5.0 * i as f64) * Vec3::z()).collect();
        (p, n)
    }

    fn frames_of(p: &[Vec3], poses: &[Rigid], noise: impl Fn(usize, usize) -> Option<Vec3>) -> MarkerFrames {
        let mut f = MarkerFrames::new(p.len());
        for (j, pose) in poses.iter().enumerate() {
            f.push(j as f64 / 30.0, p.iter().enumerate().map(|(i, q)| noise(j, i).map(|e| pose.apply(q) + e)));
        }
        f
    }

    #[test]
    fn matches_brute_force_registration() {
        let (p, n) = body();
        let poses: Vec<Rigid> = (0..5)
            .map(|j| Rigid {
                rotation: rot_x(10.0 * j as f64) * rot_z(-7.0 * j as f64),
                translation: Vec3::new(-235.0, -140.0 + j as f64, -2206.0),
            })
            .collect();
        let noise = |j: usize, i: usize| {
            (!(j == 2 && i == 3)).then(|| Vec3::new(0.01 * (i as f64).sin(), 0.02 * (j as f64).cos(), -0.03 * i as f64))
        };
        let frames = frames_of(&p, &poses, noise);
        let s = leave_one_out(&p, &n, &frames, false).unwrap();
        assert_eq!(s.len(), 5 * 7 - 1);
        assert_eq!(frames_used(&s), 5);
        for smp in &s {
            let (xs, seen) = frames.frame(smp.frame);
            let keep: Vec<usize> = (0..7).filter(|&k| seen[k] && k != smp.marker).collect();
            let t = register(
                &keep.iter().map(|&k| p[k]).collect::<Vec<_>>(),
                &keep.iter().map(|&k| xs[k]).collect::<Vec<_>>(),
            )
            .unwrap();
            let e = xs[smp.marker] - t.apply(&p[smp.marker]);
            assert!((e - smp.error).norm() < 1e-9, "{e} vs {}", smp.error);
            let (th, ph) = theta_phi_deg(&t.rotate(&n[smp.marker]));
            assert!((th - smp.theta).abs() < 1e-9 && (ph - smp.phi).abs() < 1e-9);
        }
        // Speed: none in frame 0, none for marker 3 in frames 2 and 3 (gap).
        assert!(s.iter().filter(|x| x.frame == 0).all(|x| x.speed.is_none()));
        assert!(s.iter().filter(|x| x.frame == 3 && x.marker == 3).all(|x| x.speed.is_none()));
        assert!(s.iter().filter(|x| x.frame == 1).all(|x| x.speed.is_some_and(|v| v > 0.0)));
        // all_seen_only drops frame 2.
        let a = leave_one_out(&p, &n, &frames, true).unwrap();
        assert_eq!(a.len(), 4 * 7);
        assert!(a.iter().all(|x| x.frame != 2));
    }

    #[test]
    fn noise_free_is_zero_and_common_shift_cancels() {
        let (p, n) = body();
        let poses = vec![Rigid { rotation: rot_y(20.0), translation: Vec3::new(1.0, 2.0, -2200.0) }];
        let shift = Vec3::new(0.3, -0.2, 0.5);
        let frames = frames_of(&p, &poses, |_, _| Some(shift));
        for s in leave_one_out(&p, &n, &frames, true).unwrap() {
            assert!(s.error.norm() < 1e-9);
        }
    }

    #[test]
    fn too_few_markers_and_bad_input() {
        let (p, n) = body();
        let poses = vec![Rigid::identity(); 2];
        let frames = frames_of(&p, &poses, |j, i| (j == 1 || i < 3).then(Vec3::zeros));
        let s = leave_one_out(&p, &n, &frames, false).unwrap();
        assert!(s.iter().all(|x| x.frame == 1));
        assert!(matches!(leave_one_out(&p[..3], &n, &frames, false), Err(LooError::LengthMismatch { .. })));
        let mut bad = p.clone();
        bad[0].x = f64::INFINITY;
        assert_eq!(leave_one_out(&bad, &n, &frames, false), Err(LooError::NonFinite));
    }
}
