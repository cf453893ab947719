//! [`MarkerGrid`]: the marker frames of an import, kept as compactly as the
//! stored blob keeps them (server/src/store/frame_blob.rs): frame times, a
//! bit-packed seen mask and only the seen positions, as little-endian f64
//! bytes. A 22-marker frame with a quarter of its markers hidden takes
//! ≈ 410 bytes here against ≈ 560 in [`MarkerFrames`], and the grid becomes
//! the blob without a second copy ([`frame_blob::encode_grid`]), so an
//! upload holds one copy of its samples (docs/performance.md, "Session
//! upload").
//!
//! [`frame_blob::encode_grid`]: crate::store::frame_blob::encode_grid

use std::ops::Range;
use trackerr_core::Vec3;
use trackerr_core::frames::MarkerFrames;
use trackerr_core::session_stats::{FrameSource, SessionStatsError, VisitFrame};

/// Marker frames, frame-major, seen samples only (see the module docs).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MarkerGrid {
    n_markers: usize,
    times: Vec<f64>,
    /// Bit `k % 8` of byte `k / 8` is sample `k = frame · n_markers + marker`.
    mask: Vec<u8>,
    /// Seen samples so far.
    seen: usize,
    /// The seen positions, `x y z` f64 little endian, in sample order.
    positions: Vec<u8>,
}

impl MarkerGrid {
    /// An empty grid of `n_markers` markers.
    pub fn new(n_markers: usize) -> Self {
        Self { n_markers, ..Self::default() }
    }

    /// An empty grid with room for `frames` frames, every marker seen.
    /// Room reserved and never written costs address space, not memory.
    pub fn with_capacity(n_markers: usize, frames: usize) -> Self {
        let mut grid = Self::new(n_markers);
        grid.times.reserve(frames);
        grid.mask.reserve((frames * n_markers).div_ceil(8));
        grid.positions.reserve(24 * frames * n_markers);
        grid
    }

    /// Appends one frame; `positions[i]` is `None` for a marker not seen.
    /// Panics unless the frame has exactly `n_markers` entries.
    pub fn push(&mut self, t: f64, positions: impl IntoIterator<Item = Option<Vec3>>) {
        self.push_samples(t, positions.into_iter().map(|p| (p.unwrap_or_default(), p.is_some())));
    }

    /// [`Self::push`] of `(position, seen)` pairs, the position of a marker
    /// not seen being ignored: a binary reader passes what it decoded
    /// without an `Option`, whose zero for the unseen would be a branch per
    /// sample on the occlusion pattern.
    pub fn push_samples(&mut self, t: f64, samples: impl IntoIterator<Item = (Vec3, bool)>) {
        let n = self.n_markers;
        let first = self.times.len() * n;
        self.mask.resize((first + n).div_ceil(8), 0);
        // The frame's seen bits gather in `bits`, the 64 bits from byte
        // `byte` of the mask on, and go into the mask 64 at a time.
        let (mut byte, mut bit, mut bits) = (first / 8, first % 8, 0u64);
        // Every sample is written at `end`, and `end` moves past the seen
        // ones only: no branch on whether a marker was seen, which a
        // recording's random occlusions would mispredict.
        let start = self.positions.len();
        self.positions.resize(start + 24 * n, 0);
        let mut end = start;
        let mut i = 0;
        for (p, seen) in samples {
            assert!(i < n, "frame width must equal n_markers");
            bits |= (seen as u64) << bit;
            bit += 1;
            if bit == 64 {
                or_into(&mut self.mask[byte..byte + 8], bits);
                (byte, bit, bits) = (byte + 8, 0, 0);
            }
            for (bytes, v) in self.positions[end..end + 24].chunks_exact_mut(8).zip([p.x, p.y, p.z]) {
                bytes.copy_from_slice(&v.to_le_bytes());
            }
            end += 24 * seen as usize;
            i += 1;
        }
        assert_eq!(i, n, "frame width must equal n_markers");
        or_into(&mut self.mask[byte..byte + bit.div_ceil(8)], bits);
        self.positions.truncate(end);
        self.seen += (end - start) / 24;
        self.times.push(t);
    }

    /// Number of markers per frame.
    pub fn n_markers(&self) -> usize {
        self.n_markers
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// Whether there is no frame.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// Time stamp of each frame, s.
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Number of seen samples.
    pub fn seen_count(&self) -> usize {
        self.seen
    }

    /// Fraction of all samples that were seen ([`MarkerFrames::seen_fraction`]).
    pub fn seen_fraction(&self) -> f64 {
        let samples = self.len() * self.n_markers;
        if samples == 0 { 0.0 } else { self.seen as f64 / samples as f64 }
    }

    /// Calls `f(t_j, positions, seen)` for the frames `j` of `range` in
    /// order, the positions of markers not seen being zero (as in
    /// [`MarkerFrames`]); stops at the first error.
    pub fn try_for_each_frame<E>(
        &self,
        range: Range<usize>,
        mut f: impl FnMut(f64, &[Vec3], &[bool]) -> Result<(), E>,
    ) -> Result<(), E> {
        let n = self.n_markers;
        let mut positions = vec![Vec3::zeros(); n];
        let mut seen = vec![false; n];
        // The seen samples before the range, whole bytes of the mask then the bits of a partial one.
        let first = range.start * n;
        let whole = &self.mask[..first / 8];
        let mut before: usize = whole.chunks(8).map(|c| u64_of(c).count_ones() as usize).sum();
        if !first.is_multiple_of(8) {
            before += (self.mask[first / 8] & ((1u8 << (first % 8)) - 1)).count_ones() as usize;
        }
        let mut next = self.positions[24 * before..].chunks_exact(24);
        for j in range {
            for i in 0..n {
                let k = j * n + i;
                seen[i] = self.mask[k / 8] >> (k % 8) & 1 == 1;
                positions[i] = match seen[i].then(|| next.next()).flatten() {
                    Some(p) => Vec3::new(f64_at(p, 0), f64_at(p, 8), f64_at(p, 16)),
                    None => Vec3::zeros(),
                };
            }
            f(self.times[j], &positions, &seen)?;
        }
        Ok(())
    }

    /// The frames as [`MarkerFrames`] (a copy, for the computations on them).
    pub fn to_frames(&self) -> MarkerFrames {
        let mut frames = MarkerFrames::new(self.n_markers);
        frames.times.reserve(self.len());
        frames.positions.reserve(self.len() * self.n_markers);
        frames.seen.reserve(self.len() * self.n_markers);
        let _ = self.try_for_each_frame::<()>(0..self.len(), |t, p, s| {
            frames.push(t, p.iter().zip(s).map(|(p, s)| s.then_some(*p)));
            Ok(())
        });
        frames
    }

    /// The parts, for the blob: marker count, times, mask, seen count and the
    /// seen positions' bytes.
    pub(crate) fn into_parts(self) -> (usize, Vec<f64>, Vec<u8>, usize, Vec<u8>) {
        (self.n_markers, self.times, self.mask, self.seen, self.positions)
    }
}

impl From<&MarkerFrames> for MarkerGrid {
    fn from(frames: &MarkerFrames) -> Self {
        let mut grid = Self::new(frames.n_markers);
        for j in 0..frames.len() {
            let (p, s) = frames.frame(j);
            grid.push(frames.times[j], p.iter().zip(s).map(|(p, s)| s.then_some(*p)));
        }
        grid
    }
}

impl FrameSource for MarkerGrid {
    fn frame_count(&self) -> usize {
        self.len()
    }

    fn marker_count(&self) -> usize {
        self.n_markers
    }

    fn visit(&self, range: Range<usize>, f: &mut VisitFrame<'_>) -> Result<(), SessionStatsError> {
        self.try_for_each_frame(range, f)
    }
}

/// ORs the low `bytes.len()` bytes of `bits`, little endian, into `bytes`.
fn or_into(bytes: &mut [u8], bits: u64) {
    for (b, v) in bytes.iter_mut().zip(bits.to_le_bytes()) {
        *b |= v;
    }
}

/// Up to 8 bytes as a little-endian u64 (missing bytes zero).
fn u64_of(bytes: &[u8]) -> u64 {
    let mut b = [0u8; 8];
    b[..bytes.len()].copy_from_slice(bytes);
    u64::from_le_bytes(b)
}

fn f64_at(bytes: &[u8], at: usize) -> f64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&bytes[at..at + 8]);
    f64::from_le_bytes(b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn frames_of(rows: &[(f64, Vec<Option<[f64; 3]>>)], n: usize) -> MarkerFrames {
        let mut f = MarkerFrames::new(n);
        for (t, row) in rows {
            f.push(*t, row.iter().map(|p| p.map(|p| Vec3::new(p[0], p[1], p[2]))));
        }
        f
    }

    proptest! {
        /// The grid holds exactly the frames pushed: a round trip through
        /// `MarkerFrames` keeps every bit, the counts agree, and a range read
        /// from any frame gives those frames.
        #[test]
        fn round_trip_is_exact(n in 1usize..9, rows in prop::collection::vec(
            (any::<f64>(), prop::collection::vec(prop::option::of(prop::array::uniform3(any::<f64>())), 8)), 0..20)) {
            let rows: Vec<_> = rows.into_iter().map(|(t, r)| (t, r[..n].to_vec())).collect();
            let frames = frames_of(&rows, n);
            let grid = MarkerGrid::from(&frames);
            let back = grid.to_frames();
            let bits = |f: &MarkerFrames| (
                f.times.iter().map(|t| t.to_bits()).collect::<Vec<_>>(),
                f.positions.iter().flat_map(|p| [p.x, p.y, p.z]).map(f64::to_bits).collect::<Vec<_>>(),
                f.seen.clone(),
            );
            prop_assert_eq!(bits(&back), bits(&frames));
            prop_assert_eq!(grid.len(), frames.len());
            prop_assert_eq!(grid.seen_count(), frames.seen.iter().filter(|s| **s).count());
            prop_assert_eq!(grid.seen_fraction().to_bits(), frames.seen_fraction().to_bits());
            // Any range reads from its first frame on, wherever its samples start in the mask.
            for start in 0..=frames.len() {
                let mut j = start;
                grid.try_for_each_frame::<TestCaseError>(start..frames.len(), |t, p, s| {
                    let (want_p, want_s) = frames.frame(j);
                    prop_assert_eq!(t.to_bits(), frames.times[j].to_bits());
                    prop_assert_eq!(s, want_s);
                    for ((got, want), seen) in p.iter().zip(want_p).zip(s) {
                        let bits = |v: &Vec3| [v.x, v.y, v.z].map(f64::to_bits);
                        prop_assert_eq!(bits(got), if *seen { bits(want) } else { [0; 3] });
                    }
                    j += 1;
                    Ok(())
                })?;
                prop_assert_eq!(j, frames.len());
            }
        }
    }

    proptest! {
        /// Frames wider than 64 markers, whose seen bits fill the 64-bit
        /// words that `push` gathers them in, keep every bit too.
        #[test]
        fn wide_frames_keep_every_bit(n in 57usize..140, seen in prop::collection::vec(any::<bool>(), 0..560)) {
            let rows: Vec<_> = seen
                .chunks_exact(n)
                .enumerate()
                .map(|(j, row)| (j as f64, row.iter().enumerate().map(|(i, s)| s.then_some([i as f64, j as f64, 1.0])).collect()))
                .collect();
            let frames = frames_of(&rows, n);
            let grid = MarkerGrid::from(&frames);
            prop_assert_eq!(grid.to_frames(), frames);
        }
    }

    #[test]
    #[should_panic(expected = "frame width")]
    fn a_frame_of_the_wrong_width_panics() {
        MarkerGrid::new(2).push(0.0, [None]);
    }
}
