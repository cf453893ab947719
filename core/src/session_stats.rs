//! Summary statistics of a marker session: the paper's Table 1 and Table 2
//! (min, max, mean, sd of x, y, z, θ, φ and speed over the seen markers),
//! with the angles and speed of docs/method.md §2.

use crate::angles::{phi_deg, speed, theta_deg};
use crate::frames::MarkerFrames;
use crate::geometry::Vec3;
use crate::registration::register_pairs;
use crate::tool::Tool;
use std::ops::Range;

/// Frames per block of [`session_stats`]: each block is summed on its own and
/// the blocks are merged in order, so the statistics have the same bits
/// whichever threads computed the blocks.
pub const STATS_BLOCK_FRAMES: usize = 4096;

/// Min, max, mean and sample standard deviation of one quantity (paper
/// Tables 1–2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stat {
    /// Number of samples (≥ 1).
    pub count: usize,
    /// Smallest sample.
    pub min: f64,
    /// Largest sample.
    pub max: f64,
    /// Arithmetic mean.
    pub mean: f64,
    /// Sample standard deviation, with the `n − 1` (Bessel) denominator;
    /// `None` for a single sample.
    pub sd: Option<f64>,
}

/// The paper's Table 1/2 statistics of a marker session. Each field is `None`
/// when the session has no sample of that quantity.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SessionStats {
    /// Tracker x of every seen marker, mm.
    pub x: Option<Stat>,
    /// Tracker y of every seen marker, mm.
    pub y: Option<Stat>,
    /// Tracker z of every seen marker, mm.
    pub z: Option<Stat>,
    /// θ = atan2(n_x, n_z) of every seen marker with a normal, degrees
    /// (docs/method.md §2), `n = R·n_tool` from the frame's registration.
    pub theta: Option<Stat>,
    /// φ = atan2(n_y, n_z), degrees (docs/method.md §2).
    pub phi: Option<Stat>,
    /// Marker speed `|x_j − x_(j−1)| / Δt`, mm/s (docs/method.md §2).
    pub speed: Option<Stat>,
}

/// Why a session's statistics cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SessionStatsError {
    /// The frames do not have one column per tool marker.
    #[error("the tool has {tool} markers but the frames have {frames}")]
    MarkerCountMismatch {
        /// Markers of the tool.
        tool: usize,
        /// Marker columns of the frames.
        frames: usize,
    },
    /// A seen position or a time stamp is NaN or infinite.
    #[error("non-finite value in frame {0}")]
    NonFinite(usize),
}

/// Running min/max/mean/variance (Welford's update: stable at tracker
/// coordinates of −2200 mm with sub-mm spreads).
#[derive(Debug, Clone, Copy, Default)]
struct Accumulator {
    count: usize,
    min: f64,
    max: f64,
    mean: f64,
    m2: f64,
}

impl Accumulator {
    fn push(&mut self, v: f64) {
        if self.count == 0 {
            self.min = v;
            self.max = v;
        } else {
            self.min = self.min.min(v);
            self.max = self.max.max(v);
        }
        self.count += 1;
        let delta = v - self.mean;
        self.mean += delta / self.count as f64;
        self.m2 += delta * (v - self.mean);
    }

    /// Appends the samples of `later` (Chan, Golub and LeVeque's pairwise
    /// update of the mean and of the sum of squared deviations).
    fn merge(&mut self, later: &Accumulator) {
        if later.count == 0 {
            return;
        }
        if self.count == 0 {
            *self = *later;
            return;
        }
        let (a, b) = (self.count as f64, later.count as f64);
        let n = a + b;
        let delta = later.mean - self.mean;
        self.min = self.min.min(later.min);
        self.max = self.max.max(later.max);
        self.mean += delta * (b / n);
        self.m2 += later.m2 + delta * delta * (a * b / n);
        self.count += later.count;
    }

    fn finish(&self) -> Option<Stat> {
        (self.count > 0).then(|| Stat {
            count: self.count,
            min: self.min,
            max: self.max,
            mean: self.mean,
            sd: (self.count > 1).then(|| (self.m2.max(0.0) / (self.count - 1) as f64).sqrt()),
        })
    }
}

/// Min, max, mean and sample sd (`n − 1`) of a list of values; `None` when empty.
pub fn stat(values: impl IntoIterator<Item = f64>) -> Option<Stat> {
    let mut acc = Accumulator::default();
    values.into_iter().for_each(|v| acc.push(v));
    acc.finish()
}

/// The paper's Table 1/2 statistics of `frames` recorded with `tool`
/// (docs/method.md §2; docs/api.md session `stats`).
///
/// * x, y, z: every seen marker of every frame.
/// * θ, φ: every seen marker that has a normal, `n = R·n_tool` with `R` from
///   the registration of the frame's seen markers onto the tool geometry;
///   frames with fewer than 3 seen markers, or a degenerate registration, are
///   skipped. `None` when no marker has a normal.
/// * speed: a marker seen in frames `j − 1` and `j` gives
///   `|x_j − x_(j−1)| / (t_j − t_(j−1))`; undefined (no sample) for the first
///   frame, after a gap in that marker, or when the time step is not positive.
///
/// The sums run over blocks of [`STATS_BLOCK_FRAMES`] frames, on as many
/// threads as the machine has cores (Welford's update within a block, the
/// pairwise update between blocks, in block order): the same bits for any
/// number of threads. A non-finite time
/// or seen position is an error naming the first such frame.
pub fn session_stats(tool: &Tool, frames: &(impl FrameSource + ?Sized)) -> Result<SessionStats, SessionStatsError> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    stats_in_blocks(tool, frames, STATS_BLOCK_FRAMES, threads)
}

/// What [`FrameSource::visit`] calls for each frame: `f(t, positions, seen)`.
pub type VisitFrame<'a> = dyn FnMut(f64, &[Vec3], &[bool]) -> Result<(), SessionStatsError> + 'a;

/// Marker frames that [`session_stats`] can read a range at a time: the
/// frames of an upload, a stored blob or [`MarkerFrames`].
pub trait FrameSource: Sync {
    /// Number of frames.
    fn frame_count(&self) -> usize;
    /// Number of marker columns.
    fn marker_count(&self) -> usize;
    /// Calls `f(t, positions, seen)` for the frames of `range` in order
    /// (positions zero where not seen); stops at the first error.
    fn visit(&self, range: Range<usize>, f: &mut VisitFrame<'_>) -> Result<(), SessionStatsError>;
}

impl FrameSource for MarkerFrames {
    fn frame_count(&self) -> usize {
        self.len()
    }

    fn marker_count(&self) -> usize {
        self.n_markers
    }

    fn visit(&self, range: Range<usize>, f: &mut VisitFrame<'_>) -> Result<(), SessionStatsError> {
        for j in range {
            let (measured, seen) = self.frame(j);
            f(self.times[j], measured, seen)?;
        }
        Ok(())
    }
}

/// [`session_stats`] with blocks of `block` frames, summed on `threads`
/// threads (contiguous runs of blocks, the first on the calling thread: the
/// rayon pool may be busy with jobs for minutes) and merged in block order;
/// the first error in frame order wins.
fn stats_in_blocks(
    tool: &Tool,
    frames: &(impl FrameSource + ?Sized),
    block: usize,
    threads: usize,
) -> Result<SessionStats, SessionStatsError> {
    let empty = SessionStatsBuilder::new(tool, frames.marker_count())?;
    let n = frames.frame_count();
    let sum_block = |b: usize| {
        let start = b * block;
        let mut stats = empty.clone();
        stats.frame = start;
        // The frame before the block only gives the first frame's speeds.
        let mut before = start > 0;
        frames.visit(start.saturating_sub(1)..(start + block).min(n), &mut |t, p, s| {
            if std::mem::take(&mut before) {
                stats.previous = Some((t, p.to_vec(), s.to_vec()));
                Ok(())
            } else {
                stats.push(t, p, s)
            }
        })?;
        Ok(stats.acc)
    };
    let mut blocks: Vec<Result<[Accumulator; 6], SessionStatsError>> =
        (0..n.div_ceil(block)).map(|_| Ok(Default::default())).collect();
    let per_thread = blocks.len().div_ceil(threads.max(1)).max(1);
    std::thread::scope(|scope| {
        let mut runs = blocks.chunks_mut(per_thread).enumerate();
        let first = runs.next();
        for (r, run) in runs {
            scope.spawn(move || run.iter_mut().enumerate().for_each(|(i, out)| *out = sum_block(r * per_thread + i)));
        }
        if let Some((_, run)) = first {
            run.iter_mut().enumerate().for_each(|(i, out)| *out = sum_block(i));
        }
    });
    let mut acc = [Accumulator::default(); 6];
    for b in blocks {
        for (total, part) in acc.iter_mut().zip(&b?) {
            total.merge(part);
        }
    }
    let [x, y, z, theta, phi, speed] = acc.map(|a| a.finish());
    Ok(SessionStats { x, y, z, theta, phi, speed })
}

/// The sums of one block of [`session_stats`]: its frames pushed in order,
/// after the frame before them (for the first frame's speeds).
#[derive(Debug, Clone)]
struct SessionStatsBuilder {
    positions: Vec<Vec3>,
    /// The distinct tool normals, and for each marker the index of its own.
    normals: Vec<Vec3>,
    normal_of: Vec<Option<usize>>,
    /// θ, φ of each distinct normal in the current frame, computed once.
    angles: Vec<Option<(f64, f64)>>,
    acc: [Accumulator; 6],
    frame: usize,
    previous: Option<(f64, Vec<Vec3>, Vec<bool>)>,
}

impl SessionStatsBuilder {
    /// A builder for frames of `n_markers` columns recorded with `tool`
    /// (one column per tool marker, else an error).
    fn new(tool: &Tool, n_markers: usize) -> Result<Self, SessionStatsError> {
        if tool.markers.len() != n_markers {
            return Err(SessionStatsError::MarkerCountMismatch { tool: tool.markers.len(), frames: n_markers });
        }
        let mut normals: Vec<Vec3> = Vec::new();
        let normal_of = tool
            .markers
            .iter()
            .map(|m| {
                m.normal.map(|n| {
                    normals.iter().position(|d| *d == n).unwrap_or_else(|| {
                        normals.push(n);
                        normals.len() - 1
                    })
                })
            })
            .collect();
        Ok(Self {
            positions: tool.positions(),
            angles: vec![None; normals.len()],
            normals,
            normal_of,
            acc: [Accumulator::default(); 6],
            frame: 0,
            previous: None,
        })
    }

    /// Adds the next frame: time `t`, positions (zero where not seen) and
    /// seen mask, one entry per tool marker. A non-finite time or seen
    /// position is an error naming the frame.
    fn push(&mut self, t: f64, measured: &[Vec3], seen: &[bool]) -> Result<(), SessionStatsError> {
        let j = self.frame;
        let finite = t.is_finite()
            && measured.iter().zip(seen).filter(|(_, s)| **s).all(|(p, _)| p.iter().all(|v| v.is_finite()));
        if !finite {
            return Err(SessionStatsError::NonFinite(j));
        }
        let [x, y, z, theta, phi, speeds] = &mut self.acc;
        for p in measured.iter().zip(seen).filter(|(_, s)| **s).map(|(p, _)| p) {
            x.push(p.x);
            y.push(p.y);
            z.push(p.z);
        }
        if !self.normals.is_empty() && seen.iter().filter(|s| **s).count() >= 3 {
            let pairs = self.positions.iter().zip(measured).zip(seen).filter(|(_, s)| **s).map(|(pair, _)| pair);
            if let Ok(pose) = register_pairs(pairs) {
                // Markers sharing a normal share θ and φ: each distinct normal is rotated once.
                self.angles.fill(None);
                for d in self.normal_of.iter().zip(seen).filter(|(_, s)| **s).filter_map(|(d, _)| *d) {
                    let (t, p) = *self.angles[d].get_or_insert_with(|| {
                        let n = pose.rotate(&self.normals[d]);
                        (theta_deg(&n), phi_deg(&n))
                    });
                    theta.push(t);
                    phi.push(p);
                }
            }
        }
        match &mut self.previous {
            Some((t_before, previous, seen_before)) => {
                let dt = t - *t_before;
                for i in (0..measured.len()).filter(|&i| seen[i] && seen_before[i]) {
                    if let Some(s) = speed(&previous[i], &measured[i], dt) {
                        speeds.push(s);
                    }
                }
                *t_before = t;
                previous.copy_from_slice(measured);
                seen_before.copy_from_slice(seen);
            }
            None => self.previous = Some((t, measured.to_vec(), seen.to_vec())),
        }
        self.frame += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Rigid, rot_x, rot_y};
    use crate::tool::Marker;
    use std::collections::BTreeMap;

    fn tool(normals: bool) -> Tool {
        let pts = [(-30.0, 40.0), (30.0, 40.0), (-20.0, 0.0), (10.0, -40.0)];
        let markers = pts
            .iter()
            .enumerate()
            .map(|(i, (x, y))| Marker {
                id: format!("P{i}"),
                position: Vec3::new(*x, *y, 0.0),
                normal: normals.then(Vec3::z),
            })
            .collect();
        Tool::new("t", markers, None, BTreeMap::new()).unwrap()
    }

    #[test]
    fn stat_uses_sample_sd() {
        let s = stat([1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!((s.count, s.min, s.max, s.mean), (4, 1.0, 4.0, 2.5));
        assert!((s.sd.unwrap() - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert_eq!(stat([7.0]).unwrap().sd, None);
        assert_eq!(stat([]), None);
        // Stable far from the origin.
        let far = stat([-2200.0001, -2200.0002, -2200.0003]).unwrap();
        assert!((far.sd.unwrap() - 1e-4).abs() < 1e-9);
    }

    #[test]
    fn angles_positions_and_speed() {
        let t = tool(true);
        let mut frames = MarkerFrames::new(4);
        // Frame 0: φ = 30° (Rx(−30°) tilts +z towards +y); frame 1: θ = 20°; frame 2: two markers only.
        let poses = [
            Rigid { rotation: rot_x(-30.0), translation: Vec3::new(0.0, 0.0, -2200.0) },
            Rigid { rotation: rot_y(20.0), translation: Vec3::new(3.0, 0.0, -2200.0) },
            Rigid { rotation: rot_y(20.0), translation: Vec3::new(6.0, 0.0, -2200.0) },
        ];
        let seen = [[true; 4], [true, true, true, false], [true, false, true, false]];
        for (j, (pose, mask)) in poses.iter().zip(seen).enumerate() {
            let row: Vec<Option<Vec3>> =
                t.markers.iter().zip(mask).map(|(m, s)| s.then(|| pose.apply(&m.position))).collect();
            frames.push(j as f64 * 0.1, row);
        }
        let s = session_stats(&t, &frames).unwrap();
        assert_eq!(s.x.unwrap().count, 4 + 3 + 2);
        assert!((s.z.unwrap().mean - -2200.0).abs() < 30.0);
        // θ, φ from frames 0 (4 markers) and 1 (3 markers); frame 2 has 2 seen.
        let (theta, phi) = (s.theta.unwrap(), s.phi.unwrap());
        assert_eq!(theta.count, 7);
        assert!((phi.max - 30.0).abs() < 1e-9 && phi.min.abs() < 1e-9);
        assert!((theta.max - 20.0).abs() < 1e-9 && theta.min.abs() < 1e-9);
        // Speed: frame 1 (markers 0–2, seen in frame 0) and frame 2 (markers 0 and 2); none after a gap.
        let speed = s.speed.unwrap();
        assert_eq!(speed.count, 3 + 2);
        // Frame 1→2: pure 3 mm translation in 0.1 s = 30 mm/s.
        assert!((speed.min - 30.0).abs() < 1e-6, "{speed:?}");
    }

    #[test]
    fn no_normals_no_angles_and_empty_sessions() {
        let t = tool(false);
        let mut frames = MarkerFrames::new(4);
        frames.push(0.0, t.markers.iter().map(|m| Some(m.position)));
        let s = session_stats(&t, &frames).unwrap();
        assert!(s.theta.is_none() && s.phi.is_none() && s.speed.is_none());
        // x = −30, 30, −20, 10: mean −2.5, Σ(x − x̄)² = 2275, sd = sqrt(2275 / 3).
        assert!((s.x.unwrap().sd.unwrap() - (2275.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let empty = session_stats(&t, &MarkerFrames::new(4)).unwrap();
        assert_eq!(empty, SessionStats::default());
        assert!(matches!(session_stats(&t, &MarkerFrames::new(3)), Err(SessionStatsError::MarkerCountMismatch { .. })));
        let mut bad = frames.clone();
        bad.positions[1].x = f64::NAN;
        assert_eq!(session_stats(&t, &bad), Err(SessionStatsError::NonFinite(0)));
    }
    /// Frames of the 4-marker tool moving along x, every marker seen.
    fn moving(t: &Tool, frames: usize) -> MarkerFrames {
        let mut f = MarkerFrames::new(t.markers.len());
        for j in 0..frames {
            let pose = Rigid { rotation: rot_y(j as f64 * 0.7), translation: Vec3::new(j as f64 * 0.37, 0.0, -2200.0) };
            f.push(j as f64 / 60.0, t.markers.iter().map(|m| Some(pose.apply(&m.position))));
        }
        f
    }

    #[test]
    fn blocks_give_the_same_bits_on_any_number_of_threads() {
        let t = tool(true);
        let frames = moving(&t, 3 * STATS_BLOCK_FRAMES + 17);
        let on = |threads: usize| format!("{:?}", stats_in_blocks(&t, &frames, STATS_BLOCK_FRAMES, threads).unwrap());
        let one = on(1);
        assert_eq!(on(2), one);
        assert_eq!(on(4), one);
        assert_eq!(on(64), one);
        assert_eq!(format!("{:?}", session_stats(&t, &frames).unwrap()), one);
    }

    #[test]
    fn the_first_non_finite_frame_is_named_whichever_block_it_is_in() {
        let t = tool(true);
        let mut frames = moving(&t, 12);
        frames.positions[9 * 4 + 1].y = f64::NAN;
        frames.times[4] = f64::INFINITY;
        for block in [1, 3, 4, 5, 100] {
            for threads in [1, 3] {
                let got = stats_in_blocks(&t, &frames, block, threads);
                assert_eq!(got, Err(SessionStatsError::NonFinite(4)), "block {block}, {threads} threads");
            }
        }
        // A non-finite frame that only precedes a block still fails in its own block.
        frames.times[4] = 0.4 / 6.0;
        assert_eq!(stats_in_blocks(&t, &frames, 10, 2), Err(SessionStatsError::NonFinite(9)));
    }

    /// The blocked statistics against the textbook ones, every value
    /// collected first: mean and sd by two passes, angles by the C library's
    /// atan2 on the same registration. Random poses, masks, normals and
    /// block sizes (speeds across block boundaries included).
    #[test]
    fn blocks_match_two_passes() {
        use crate::angles::{phi_deg, theta_deg};
        use crate::geometry::rot_z;
        use proptest::prelude::*;
        proptest!(ProptestConfig::with_cases(64), |(
            seed in proptest::collection::vec((-40.0f64..40.0, -40.0f64..40.0, -5.0f64..5.0), 6..9),
            moves in proptest::collection::vec((-60.0f64..60.0, -60.0f64..60.0, -200.0f64..200.0, 0u32..512), 1..40),
            block in 1usize..9,
            threads in 1usize..4,
        )| {
            let markers = seed.iter().enumerate().map(|(i, (x, y, a))| Marker {
                id: format!("M{i}"),
                position: Vec3::new(*x, *y, 0.0),
                normal: Some(Vec3::new(a.sin(), 0.1 * a, a.cos()).normalize()),
            }).collect();
            let t = Tool::new("t", markers, None, BTreeMap::new()).unwrap();
            let mut frames = MarkerFrames::new(t.markers.len());
            for (j, (ax, ay, dz, mask)) in moves.iter().enumerate() {
                let pose = Rigid { rotation: rot_x(*ax * 0.5) * rot_y(*ay * 0.5) * rot_z(*ax), translation: Vec3::new(*ay, *ax, -2200.0 + dz) };
                let row = t.markers.iter().enumerate().map(|(i, m)| (mask >> i & 1 == 0).then(|| pose.apply(&m.position)));
                frames.push(j as f64 / 60.0, row);
            }
            let s = stats_in_blocks(&t, &frames, block, threads).unwrap();
            let mut all: [Vec<f64>; 6] = Default::default();
            for j in 0..frames.len() {
                let (p, seen) = frames.frame(j);
                for (q, _) in p.iter().zip(seen).filter(|(_, s)| **s) {
                    all[0].push(q.x);
                    all[1].push(q.y);
                    all[2].push(q.z);
                }
                let pairs: Vec<_> = t.positions().into_iter().zip(p.iter().copied()).zip(seen).filter(|(_, s)| **s).map(|(pq, _)| pq).collect();
                if pairs.len() >= 3 && let Ok(pose) = register_pairs(pairs.iter().map(|(a, b)| (a, b))) {
                    for (m, _) in t.markers.iter().zip(seen).filter(|(_, s)| **s) {
                        let n = pose.rotate(&m.normal.unwrap());
                        all[3].push(theta_deg(&n));
                        all[4].push(phi_deg(&n));
                    }
                }
                if j > 0 {
                    let (before, seen_before) = frames.frame(j - 1);
                    for i in (0..p.len()).filter(|&i| seen[i] && seen_before[i]) {
                        all[5].push((p[i] - before[i]).norm() / (frames.times[j] - frames.times[j - 1]));
                    }
                }
            }
            let got = [s.x, s.y, s.z, s.theta, s.phi, s.speed];
            for (values, got) in all.iter().zip(got) {
                let Some(got) = got else {
                    prop_assert!(values.is_empty());
                    continue;
                };
                let n = values.len() as f64;
                let mean = values.iter().sum::<f64>() / n;
                let scale = values.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1.0);
                prop_assert_eq!(got.count, values.len());
                // Sums of n values err by n ulp of the largest.
                let tol = 8.0 * n * f64::EPSILON * scale;
                prop_assert!((got.mean - mean).abs() <= tol, "mean {} vs {}", got.mean, mean);
                prop_assert!((got.min - values.iter().copied().fold(f64::INFINITY, f64::min)).abs() <= tol);
                prop_assert!((got.max - values.iter().copied().fold(f64::NEG_INFINITY, f64::max)).abs() <= tol);
                if values.len() > 1 {
                    let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
                    // sd² errs by about n·ε·scale², so sd by that over 2·sd (at most sqrt of it).
                    let sd_tol = (tol * scale).sqrt().min(tol * scale / sd.max(1e-300));
                    prop_assert!((got.sd.unwrap() - sd).abs() <= sd_tol.max(tol), "sd {:?} vs {}", got.sd, sd);
                }
            }
        });
    }
}
