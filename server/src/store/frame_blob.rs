//! The compact binary codec of a session's frames (SQLite: the chunks of
//! `session_chunks` concatenated; PostgreSQL: the `sessions.data` column).
//!
//! Layout (all integers and floats little endian):
//!
//! | offset | size | content |
//! |---|---|---|
//! | 0 | 4 | magic `TKFR` |
//! | 4 | 1 | version ([`VERSION`]) |
//! | 5 | 1 | kind: 1 markers, 2 poses |
//! | 6 | 2 | reserved, 0 |
//! | 8 | 8 | frame count `F` (u64) |
//! | 16 | 4 | marker count `M` (u32; 0 for poses) |
//! | 20 | 4 | reserved, 0 |
//! | 24 | 8 | seen sample count `S` (u64; 0 for poses) |
//! | 32 | 8·F | frame times, f64 |
//!
//! then for markers the seen mask, `ceil(F·M / 8)` bytes, bit `k % 8` of byte
//! `k / 8` for sample `k = frame·M + marker` (padding bits 0), followed by the
//! `S` seen positions as f64 triplets `x y z` in sample order (positions of
//! markers not seen are not stored and decode as zero, the convention of
//! [`MarkerFrames`]); for poses `F` row-major 4×4 matrices of 16 f64, kept
//! exactly as uploaded (last row included).
//!
//! Every f64 is stored bit for bit, so a round trip is exact. [`decode`]
//! checks the header and that the blob has exactly the announced size before
//! allocating, so a corrupt blob is a [`StoreError::Corrupt`], never a panic
//! or a huge allocation.

use super::StoreError;
use crate::import::grid::MarkerGrid;
use trackerr_core::frames::{MarkerFrames, PoseFrames};
use trackerr_core::geometry::{Mat3, Rigid, Vec3};

/// The first four bytes of every blob.
pub const MAGIC: [u8; 4] = *b"TKFR";
/// The layout version written by [`encode_markers`] and [`encode_poses`].
pub const VERSION: u8 = 1;
/// Size of the header.
pub const HEADER_LEN: usize = 32;

const KIND_MARKERS: u8 = 1;
const KIND_POSES: u8 = 2;

/// Decoded session frames.
#[derive(Debug, Clone, PartialEq)]
pub enum BlobFrames {
    /// Raw marker positions.
    Markers(MarkerFrames),
    /// Tool poses: times and row-major 4×4 matrices, as uploaded.
    Poses {
        /// Time stamp of each frame, s.
        times: Vec<f64>,
        /// Row-major homogeneous matrix of each frame.
        matrices: Vec<[f64; 16]>,
    },
}

/// The row-major homogeneous 4×4 matrix of `pose` (last row `0 0 0 1`).
pub fn matrix_of(pose: &Rigid) -> [f64; 16] {
    let (r, t) = (&pose.rotation, &pose.translation);
    [
        r[(0, 0)],
        r[(0, 1)],
        r[(0, 2)],
        t.x,
        r[(1, 0)],
        r[(1, 1)],
        r[(1, 2)],
        t.y,
        r[(2, 0)],
        r[(2, 1)],
        r[(2, 2)],
        t.z,
        0.0,
        0.0,
        0.0,
        1.0,
    ]
}

/// The rigid transform of a row-major homogeneous matrix (its last row is ignored).
pub fn rigid_of(m: &[f64; 16]) -> Rigid {
    Rigid {
        rotation: Mat3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]),
        translation: Vec3::new(m[3], m[7], m[11]),
    }
}

/// The poses of decoded pose matrices.
pub fn pose_frames(times: &[f64], matrices: &[[f64; 16]]) -> PoseFrames {
    PoseFrames { times: times.to_vec(), poses: matrices.iter().map(rigid_of).collect() }
}

fn header(kind: u8, frames: usize, markers: usize, seen: usize, capacity: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(capacity);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&[VERSION, kind, 0, 0]);
    out.extend_from_slice(&(frames as u64).to_le_bytes());
    out.extend_from_slice(&u32::try_from(markers).expect("marker count fits in u32").to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&(seen as u64).to_le_bytes());
    debug_assert_eq!(out.len(), HEADER_LEN);
    out
}

/// Encodes marker frames. Panics if `frames` is inconsistent (positions or
/// seen mask not `len() · n_markers` long), which no importer produces.
pub fn encode_markers(frames: &MarkerFrames) -> Vec<u8> {
    let samples = frames.len() * frames.n_markers;
    assert!(frames.positions.len() == samples && frames.seen.len() == samples, "inconsistent marker frames");
    encode_grid(MarkerGrid::from(frames))
}

/// Encodes the marker frames of an import. The grid already holds the seen
/// positions in the blob's layout, so they become the blob in place: the
/// header, times and mask are written in front of them after shifting them
/// (a `memmove` within one allocation that grows by `32 + 8·F + ⌈F·M/8⌉`
/// bytes), never a second copy of the samples.
pub fn encode_grid(grid: MarkerGrid) -> Vec<u8> {
    let (markers, times, mask, seen, mut out) = grid.into_parts();
    let prefix = HEADER_LEN + 8 * times.len() + mask.len();
    let positions = out.len();
    out.reserve_exact(prefix);
    out.resize(prefix + positions, 0);
    out.copy_within(0..positions, prefix);
    let mut head = header(KIND_MARKERS, times.len(), markers, seen, prefix);
    for t in &times {
        head.extend_from_slice(&t.to_le_bytes());
    }
    head.extend_from_slice(&mask);
    out[..prefix].copy_from_slice(&head);
    out
}

/// Encodes pose frames: `times[j]` and the row-major matrix `matrices[j]`
/// (any iterator of them, so that callers need not collect the matrices).
/// Panics when the counts differ.
pub fn encode_poses<M: std::borrow::Borrow<[f64; 16]>>(
    times: &[f64],
    matrices: impl IntoIterator<Item = M>,
) -> Vec<u8> {
    let capacity = HEADER_LEN + 8 * times.len() + 128 * times.len();
    let mut out = header(KIND_POSES, times.len(), 0, 0, capacity);
    for t in times {
        out.extend_from_slice(&t.to_le_bytes());
    }
    for m in matrices {
        for v in m.borrow() {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    assert_eq!(out.len(), capacity, "one matrix per time");
    out
}

fn corrupt(why: impl Into<String>) -> StoreError {
    StoreError::Corrupt(format!("session frames: {}", why.into()))
}

fn u64_at(blob: &[u8], at: usize) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&blob[at..at + 8]);
    u64::from_le_bytes(b)
}

fn f64s(bytes: &[u8]) -> impl Iterator<Item = f64> + '_ {
    bytes.chunks_exact(8).map(|c| {
        let mut b = [0u8; 8];
        b.copy_from_slice(c);
        f64::from_le_bytes(b)
    })
}

fn size(parts: &[(usize, usize)]) -> Option<usize> {
    parts.iter().try_fold(HEADER_LEN, |acc, (n, each)| n.checked_mul(*each).and_then(|b| acc.checked_add(b)))
}

/// The frame count, marker count and kind of a blob, from its header only.
pub fn peek(blob: &[u8]) -> Result<(u8, usize, usize), StoreError> {
    if blob.len() < HEADER_LEN {
        return Err(corrupt(format!("{} bytes, shorter than the header", blob.len())));
    }
    if blob[0..4] != MAGIC {
        return Err(corrupt("bad magic"));
    }
    if blob[4] != VERSION {
        return Err(corrupt(format!("unknown version {}", blob[4])));
    }
    if blob[6..8] != [0, 0] || blob[20..24] != [0; 4] {
        return Err(corrupt("reserved header bytes are not zero"));
    }
    let frames = usize::try_from(u64_at(blob, 8)).map_err(|_| corrupt("frame count overflows"))?;
    let markers = u32::from_le_bytes([blob[16], blob[17], blob[18], blob[19]]) as usize;
    Ok((blob[5], frames, markers))
}

/// A blob whose header and size [`check`] accepted, read frame by frame
/// without decoding it whole (what a streamed answer needs).
#[derive(Debug, Clone, Copy)]
pub struct Checked<'a> {
    blob: &'a [u8],
    /// Number of frames.
    pub frames: usize,
    /// Markers per frame (0 for poses).
    pub markers: usize,
    /// Whether the blob holds poses (otherwise marker frames).
    pub poses: bool,
}

impl<'a> Checked<'a> {
    /// Time of frame `j` (`j < frames`).
    pub fn time(&self, j: usize) -> f64 {
        f64s(&self.blob[HEADER_LEN + 8 * j..HEADER_LEN + 8 * j + 8]).next().unwrap_or_default()
    }

    fn mask(&self) -> &'a [u8] {
        let start = HEADER_LEN + 8 * self.frames;
        &self.blob[start..start + (self.frames * self.markers).div_ceil(8)]
    }

    /// Whether sample `k = frame · markers + marker` was seen (markers only).
    pub fn seen(&self, k: usize) -> bool {
        self.mask()[k / 8] >> (k % 8) & 1 == 1
    }

    /// Seen position number `s` (0-based, in sample order; markers only).
    pub fn position(&self, s: usize) -> [f64; 3] {
        let start = HEADER_LEN + 8 * self.frames + self.mask().len() + 24 * s;
        let mut out = [0.0; 3];
        for (v, x) in out.iter_mut().zip(f64s(&self.blob[start..start + 24])) {
            *v = x;
        }
        out
    }

    /// The row-major matrix of pose frame `j` (poses only).
    pub fn matrix(&self, j: usize) -> [f64; 16] {
        let start = HEADER_LEN + 8 * self.frames + 128 * j;
        let mut m = [0.0; 16];
        for (v, x) in m.iter_mut().zip(f64s(&self.blob[start..start + 128])) {
            *v = x;
        }
        m
    }
}

/// Checks a blob's header, size and seen mask as [`decode`] does, without
/// allocating.
pub fn check(blob: &[u8]) -> Result<Checked<'_>, StoreError> {
    let (kind, n_frames, n_markers) = peek(blob)?;
    let seen_count = usize::try_from(u64_at(blob, 24)).map_err(|_| corrupt("seen count overflows"))?;
    let times_end = size(&[(n_frames, 8)]).ok_or_else(|| corrupt("frame count overflows"))?;
    match kind {
        KIND_MARKERS => {
            let samples = n_frames.checked_mul(n_markers).ok_or_else(|| corrupt("sample count overflows"))?;
            let mask_len = samples.div_ceil(8);
            let expected =
                size(&[(n_frames, 8), (mask_len, 1), (seen_count, 24)]).ok_or_else(|| corrupt("size overflows"))?;
            if blob.len() != expected {
                return Err(corrupt(format!("{} bytes, the header announces {expected}", blob.len())));
            }
            let mask = &blob[times_end..times_end + mask_len];
            let ones: usize = mask.iter().map(|b| b.count_ones() as usize).sum();
            if ones != seen_count {
                return Err(corrupt(format!("the mask has {ones} seen samples, the header {seen_count}")));
            }
            if samples % 8 != 0 && mask.last().is_some_and(|b| b >> (samples % 8) != 0) {
                return Err(corrupt("padding bits of the mask are set"));
            }
            Ok(Checked { blob, frames: n_frames, markers: n_markers, poses: false })
        }
        KIND_POSES => {
            if n_markers != 0 || seen_count != 0 {
                return Err(corrupt("a pose blob announces markers"));
            }
            let expected = size(&[(n_frames, 8), (n_frames, 128)]).ok_or_else(|| corrupt("size overflows"))?;
            if blob.len() != expected {
                return Err(corrupt(format!("{} bytes, the header announces {expected}", blob.len())));
            }
            Ok(Checked { blob, frames: n_frames, markers: 0, poses: true })
        }
        other => Err(corrupt(format!("unknown kind {other}"))),
    }
}

/// Decodes a blob written by [`encode_markers`] or [`encode_poses`].
pub fn decode(blob: &[u8]) -> Result<BlobFrames, StoreError> {
    let c = check(blob)?;
    let times: Vec<f64> = (0..c.frames).map(|j| c.time(j)).collect();
    if c.poses {
        return Ok(BlobFrames::Poses { times, matrices: (0..c.frames).map(|j| c.matrix(j)).collect() });
    }
    let seen: Vec<bool> = (0..c.frames * c.markers).map(|k| c.seen(k)).collect();
    let mut next = 0;
    let positions = seen
        .iter()
        .map(|s| {
            if *s {
                // check() guarantees one stored position per seen sample.
                let p = c.position(next);
                next += 1;
                Vec3::new(p[0], p[1], p[2])
            } else {
                Vec3::zeros()
            }
        })
        .collect();
    Ok(BlobFrames::Markers(MarkerFrames { n_markers: c.markers, times, positions, seen }))
}

#[cfg(test)]
#[allow(clippy::excessive_precision)] // decimals that do not round-trip short, on purpose
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample_markers() -> MarkerFrames {
        let mut f = MarkerFrames::new(3);
        f.push(0.0, [Some(Vec3::new(0.1, 1e-300, 123456.789012345678)), None, Some(Vec3::new(-0.0, 5e-324, -2200.5))]);
        f.push(0.1, [None, None, Some(Vec3::new(f64::MAX, f64::MIN_POSITIVE, 1.0 / 3.0))]);
        f.push(1e-300, [Some(Vec3::new(1.0, 2.0, 3.0)), Some(Vec3::new(4.0, 5.0, 6.0)), None]);
        f
    }

    fn bits_markers(f: &MarkerFrames) -> (usize, Vec<u64>, Vec<bool>, Vec<u64>) {
        let coords = f.positions.iter().flat_map(|p| [p.x, p.y, p.z]).map(f64::to_bits).collect();
        (f.n_markers, f.times.iter().map(|t| t.to_bits()).collect(), f.seen.clone(), coords)
    }

    #[test]
    fn markers_round_trip_bit_exact() {
        let f = sample_markers();
        let blob = encode_markers(&f);
        assert_eq!(blob.len(), HEADER_LEN + 3 * 8 + 2 + 5 * 24);
        let BlobFrames::Markers(back) = decode(&blob).unwrap() else { panic!("kind") };
        assert_eq!(bits_markers(&back), bits_markers(&f));
    }

    #[test]
    fn poses_round_trip_bit_exact_with_the_last_row() {
        let times = [0.0, 0.1];
        let m = [
            [1.0, 0.0, 0.0, 0.1, 0.0, 1.0, 0.0, 1e-300, 0.0, 0.0, 1.0, 123456.789012345678, 0.0, -0.0, 1e-10, 1.0],
            [0.0; 16],
        ];
        let blob = encode_poses(&times, m);
        let BlobFrames::Poses { times: t, matrices } = decode(&blob).unwrap() else { panic!("kind") };
        assert_eq!(t, times);
        let bits = |m: &[[f64; 16]]| m.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&matrices), bits(&m));
        let pose = rigid_of(&matrices[0]);
        assert_eq!(pose.translation, Vec3::new(0.1, 1e-300, 123456.789012345678));
        assert_eq!(matrix_of(&pose)[..12], matrices[0][..12]);
    }

    #[test]
    fn corrupt_blobs_are_errors_not_panics() {
        let good = encode_markers(&sample_markers());
        for len in 0..good.len() {
            assert!(matches!(decode(&good[..len]), Err(StoreError::Corrupt(_))), "truncated to {len}");
        }
        let mut longer = good.clone();
        longer.push(0);
        assert!(decode(&longer).is_err());
        for at in [0, 4, 5, 6, 8, 15, 16, 19, 20, 24, 31] {
            let mut bad = good.clone();
            bad[at] ^= 0x80;
            assert!(matches!(decode(&bad), Err(StoreError::Corrupt(_))), "byte {at}");
        }
        // A mask bit moved: same size, wrong seen count or padding.
        let mut bad = good.clone();
        bad[HEADER_LEN + 24 + 1] |= 0x80;
        assert!(decode(&bad).is_err());
        // Huge counts must not allocate.
        let mut huge = good.clone();
        huge[8..16].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(decode(&huge).is_err());
        let mut huge = encode_poses(&[0.0], [[0.0; 16]]);
        huge[8..16].copy_from_slice(&(u64::MAX / 8).to_le_bytes());
        assert!(decode(&huge).is_err());
    }

    fn arb_f64() -> impl Strategy<Value = f64> {
        prop_oneof![any::<f64>(), -1e4..1e4f64, Just(0.1), Just(-0.0), Just(1e-300)]
    }

    proptest! {
        #[test]
        fn markers_round_trip(n_markers in 0usize..7, rows in prop::collection::vec(
            (arb_f64(), prop::collection::vec(prop::option::of((arb_f64(), arb_f64(), arb_f64())), 7)), 0..20)) {
            let mut f = MarkerFrames::new(n_markers);
            for (t, ps) in &rows {
                f.push(*t, ps[..n_markers].iter().map(|p| p.map(|(x, y, z)| Vec3::new(x, y, z))));
            }
            let BlobFrames::Markers(back) = decode(&encode_markers(&f)).unwrap() else { panic!("kind") };
            prop_assert_eq!(bits_markers(&back), bits_markers(&f));
        }

        #[test]
        fn poses_round_trip(rows in prop::collection::vec((arb_f64(), prop::array::uniform16(arb_f64())), 0..20)) {
            let times: Vec<f64> = rows.iter().map(|r| r.0).collect();
            let matrices: Vec<[f64; 16]> = rows.iter().map(|r| r.1).collect();
            let BlobFrames::Poses { times: t, matrices: m } = decode(&encode_poses(&times, &matrices)).unwrap()
            else { panic!("kind") };
            prop_assert_eq!(t.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), times.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
            prop_assert_eq!(m.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>(), matrices.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>());
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..200)) {
            let _ = decode(&bytes);
            let mut with_header = encode_markers(&sample_markers());
            with_header.truncate(HEADER_LEN);
            with_header.extend_from_slice(&bytes);
            let _ = decode(&with_header);
        }
    }
}
