//! `c3d`: C3D files. `POINT:UNITS` is honoured (`m` → ×1000, `cm` → ×10,
//! `mm` as is), integer storage is multiplied by `POINT:SCALE`, a sample
//! whose residual word is negative (or whose coordinates are NaN, as some
//! writers store) is not seen, labels are trimmed and matched exactly to the
//! tool's marker ids; unmatched labels are skipped and listed in
//! `ignored_labels` (when no label matches, 422 naming `POINT:LABELS` lists
//! the labels found and the ids wanted). Times are frame index /
//! `POINT:RATE`. A damaged parameter section → 400 "parameter section
//! damaged at byte N" (N counted from the start of the file).
//!
//! # Why not c3dio
//!
//! The points are read by our own [`reader`], not by the `c3dio` crate
//! (which stays a dev-time oracle: `tests/import_conformance.rs` checks
//! every point of every sample file against it). c3dio 0.8 does read all
//! three processor formats, SGI/MIPS included, but uploads are untrusted
//! and c3dio panics or aborts on damaged files (each checked against 0.8.0):
//! a parameter block number of 0 panics (`index - 1` underflow), a first
//! frame after the last frame panics (`u16` underflow), and the header's
//! frame and point counts size a grid before any check against the file
//! size: a crafted 1 KiB upload makes it allocate 33.8 GB, and the failed
//! allocation aborts the whole process (no `catch_unwind` can stop that).
//! The analog grid is likewise allocated from `ANALOG:USED` before it is
//! validated. It also refuses files whose header rate differs from
//! `POINT:RATE` by any rounding. Our reader checks every offset and count
//! against the upload, allocates in proportion to it, and decodes each
//! processor's words itself ([`processor`]: Intel LE, DEC LE integers and
//! VAX F-floats, SGI/MIPS big endian) — detected from the parameter
//! section's processor byte.

pub mod params;
pub mod processor;
pub mod reader;

pub use reader::C3dPoints;

use super::grid::MarkerGrid;
use super::stream::{self, drain, read_full};
use super::{ImportError, Limits, ParsedSession, check_usable};
use reader::BLOCK;
use std::io::BufRead;
use trackerr_core::Vec3;
use trackerr_core::tool::Tool;

/// Parses a C3D file against `tool` within the default [`Limits`].
pub fn parse(bytes: &[u8], tool: &Tool) -> Result<ParsedSession, ImportError> {
    parse_with(bytes, tool, &Limits::default())
}

/// [`parse`] within `limits`: the frame count (checked against the data
/// section first) times the tool's marker count must fit.
pub fn parse_with(bytes: &[u8], tool: &Tool, limits: &Limits) -> Result<ParsedSession, ImportError> {
    let c3d = C3dPoints::new(bytes)?;
    let n = tool.markers.len();
    // columns[i]: the C3D point of tool marker i.
    let (columns, ignored_labels) = super::match_labels(&c3d.labels, tool, "POINT:LABELS")?;
    limits.check_samples(c3d.frames, n)?;
    let mut frames = MarkerGrid::with_capacity(n, c3d.frames);
    for j in 0..c3d.frames {
        push_frame(&mut frames, &c3d, j, |k| c3d.point(j, k), &columns);
    }
    finish(&c3d, frames, tool, ignored_labels)
}

/// The same as [`parse_with`], reading the file from `reader` as it arrives
/// (a streamed upload): the header and parameter blocks (at most 65,535
/// blocks, by the 16-bit data block number), then one frame's record at a
/// time into the grid, never the whole file. Errors are those of
/// [`parse_with`], in its order: a file whose data section cannot be located
/// is read whole and parsed as such, and one refused after its parameters
/// (labels, limits) is read to its end first, so that a truncated data
/// section is reported first.
pub fn parse_reader(mut reader: impl BufRead, tool: &Tool, limits: &Limits) -> Result<ParsedSession, ImportError> {
    let mut head = Vec::new();
    // The header block, then the parameter section's first bytes, then up to the data.
    extend_to(&mut reader, &mut head, BLOCK)?;
    let param_end = head.first().and_then(|b| (*b as usize).checked_sub(1)).map_or(0, |b| b * BLOCK + 4);
    extend_to(&mut reader, &mut head, param_end)?;
    let located = match C3dPoints::data_start(&head) {
        Some(data_start) => extend_to(&mut reader, &mut head, data_start)? == data_start,
        None => false,
    };
    if !located {
        // Damaged or cut short before its data: the whole-file parse says how.
        reader.read_to_end(&mut head).map_err(stream::body_error)?;
        return parse_with(&head, tool, limits);
    }
    let c3d = C3dPoints::header(&head)?;
    let n = tool.markers.len();
    let planned = super::match_labels(&c3d.labels, tool, "POINT:LABELS")
        .and_then(|matched| limits.check_samples(c3d.frames, n).map(|()| matched));
    let (columns, ignored_labels) = match planned {
        Ok(matched) => matched,
        Err(e) => {
            c3d.data_needed(drain(&mut reader)?)?;
            return Err(e);
        }
    };
    // Grown as frames arrive: the header's frame count sizes nothing before the data is there.
    let mut frames = MarkerGrid::new(n);
    let mut record = vec![0u8; c3d.frame_bytes];
    for j in 0..c3d.frames {
        let got = read_full(&mut reader, &mut record)?;
        if got < record.len() {
            let truncated = c3d.data_needed(j * record.len() + got).err();
            return Err(truncated.unwrap_or_else(|| ImportError::malformed("data", "truncated")));
        }
        push_frame(&mut frames, &c3d, j, |k| c3d.point_in(&record, k), &columns);
    }
    drain(&mut reader)?;
    finish(&c3d, frames, tool, ignored_labels)
}

/// Appends frame `j`: for each tool marker its C3D point (`columns`), read by `point`.
fn push_frame(
    frames: &mut MarkerGrid,
    c3d: &C3dPoints<'_>,
    j: usize,
    point: impl Fn(usize) -> ([f64; 3], bool),
    columns: &[Option<usize>],
) {
    let t = j as f64 / c3d.frame_rate_hz;
    let sample = |c: &Option<usize>| {
        let ([x, y, z], seen) = match *c {
            Some(k) => point(k),
            None => ([0.0; 3], false),
        };
        (Vec3::new(x, y, z), seen)
    };
    frames.push_samples(t, columns.iter().map(sample));
}

/// The parsed session, once every frame is in.
fn finish(
    c3d: &C3dPoints<'_>,
    frames: MarkerGrid,
    tool: &Tool,
    ignored_labels: Vec<String>,
) -> Result<ParsedSession, ImportError> {
    check_usable(&frames)?;
    Ok(ParsedSession::Markers {
        tracker_rms_mm: Vec::new(),
        frame_rate_hz: Some(c3d.frame_rate_hz),
        frames,
        marker_ids: tool.markers.iter().map(|m| m.id.clone()).collect(),
        ignored_labels,
    })
}

/// Reads from `reader` until `buf` holds `len` bytes or the body ends; its
/// length then.
fn extend_to(reader: &mut impl BufRead, buf: &mut Vec<u8>, len: usize) -> Result<usize, ImportError> {
    if buf.len() < len {
        let have = buf.len();
        buf.resize(len, 0);
        let got = read_full(reader, &mut buf[have..])?;
        buf.truncate(have + got);
    }
    Ok(buf.len())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::import::ImportErrorKind;
    use crate::import::test_support::tool;

    /// A minimal Intel C3D file: `labels`, float storage, `units`, 50 Hz,
    /// frames of points (`None` = missing).
    pub(crate) fn c3d(labels: &[&str], units: &str, frames: &[Vec<Option<[f32; 3]>>]) -> Vec<u8> {
        let mut b = vec![0u8; 3 * 512];
        b[0] = 2;
        b[1] = 0x50;
        let w = |b: &mut Vec<u8>, k: usize, v: u16| b[2 * k..2 * k + 2].copy_from_slice(&v.to_le_bytes());
        w(&mut b, 1, labels.len() as u16);
        w(&mut b, 3, 1);
        w(&mut b, 4, frames.len() as u16);
        b[12..16].copy_from_slice(&(-1.0f32).to_le_bytes());
        w(&mut b, 8, 4);
        b[20..24].copy_from_slice(&50.0f32.to_le_bytes());
        // Parameter section at block 2: header, group POINT (id 1), UNITS, LABELS.
        let mut p = vec![1u8, 80, 2, 0x54];
        let record = |p: &mut Vec<u8>, id: i8, name: &str, body: &[u8]| {
            p.push(name.len() as u8);
            p.push(id as u8);
            p.extend_from_slice(name.as_bytes());
            p.extend_from_slice(&((body.len() + 2) as i16).to_le_bytes());
            p.extend_from_slice(body);
        };
        record(&mut p, -1, "POINT", &[0]);
        let mut u = vec![0xFFu8, 1, units.len() as u8];
        u.extend_from_slice(units.as_bytes());
        u.push(0);
        record(&mut p, 1, "UNITS", &u);
        let mut l = vec![0xFFu8, 2, 8, labels.len() as u8];
        for label in labels {
            l.extend_from_slice(format!("{label:<8}").as_bytes());
        }
        l.push(0);
        record(&mut p, 1, "LABELS", &l);
        b[512..512 + p.len()].copy_from_slice(&p);
        for f in frames {
            for pt in f {
                let (xyz, r) = match pt {
                    Some(xyz) => (*xyz, 0.0f32),
                    None => ([0.0; 3], -1.0),
                };
                for v in [xyz[0], xyz[1], xyz[2], r] {
                    b.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        b
    }

    #[test]
    fn happy_path_maps_labels_and_units() {
        let b = c3d(
            &["B", "X", "A"],
            "m",
            &[vec![Some([1.5, 2.0, 3.0]), Some([1.0; 3]), None], vec![None, None, Some([0.5, 0.25, -1.0])]],
        );
        let ParsedSession::Markers { frame_rate_hz, frames, marker_ids, ignored_labels, .. } =
            parse(&b, &tool(&["A", "B", "C"])).unwrap()
        else {
            panic!()
        };
        let frames = frames.to_frames();
        assert_eq!(frame_rate_hz, Some(50.0));
        assert_eq!(marker_ids, ["A", "B", "C"]);
        assert_eq!(ignored_labels, ["X"]);
        assert_eq!(frames.times, [0.0, 0.02]);
        assert_eq!(frames.frame(0).1, [false, true, false]);
        assert_eq!(frames.frame(0).0[1], Vec3::new(1500.0, 2000.0, 3000.0));
        assert_eq!(frames.frame(1).0[0], Vec3::new(500.0, 250.0, -1000.0));
    }

    #[test]
    fn a_point_with_a_non_finite_coordinate_is_missing() {
        let frame = vec![Some([f32::NAN, 1.0, 1.0]), Some([1.0, f32::INFINITY, 1.0]), Some([1.0, 1.0, -f32::INFINITY])];
        let b = c3d(&["A", "B", "C"], "mm", &[frame, vec![Some([1.0; 3]), None, Some([2.0; 3])]]);
        let ParsedSession::Markers { frames, .. } = parse(&b, &tool(&["A", "B", "C"])).unwrap() else { panic!() };
        let frames = frames.to_frames();
        assert_eq!(frames.frame(0).1, [false, false, false]);
        assert_eq!(frames.frame(1).1, [true, false, true]);
    }

    #[test]
    fn errors() {
        let t = tool(&["A", "B", "C"]);
        let ok = c3d(&["A"], "mm", &[vec![Some([1.0; 3])]]);
        assert!(parse(&ok, &t).is_ok());
        let e = parse(&c3d(&["A"], "in", &[vec![Some([1.0; 3])]]), &t).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "POINT:UNITS"));
        let e = parse(&c3d(&["A", "A"], "mm", &[vec![Some([1.0; 3]), None]]), &t).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "POINT:LABELS"));
        let e = parse(&c3d(&["A"], "mm", &[vec![None]]), &t).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "frames"));
        let e = parse(&c3d(&["X1", "Y2"], "mm", &[vec![Some([1.0; 3]), None]]), &t).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "POINT:LABELS"));
        assert!(e.message.contains(r#"labels found: "X1", "Y2"; marker ids wanted: "A", "B", "C""#), "{}", e.message);
        // A damaged record name (a control byte) is named by its file offset.
        let mut damaged = ok.clone();
        damaged[512 + 4 + 2] = 0x01;
        let e = parse(&damaged, &t).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Malformed, "parameters"));
        assert!(e.message.contains("parameter section damaged at byte 518"), "{}", e.message);
        let tight = Limits { max_samples: 2 };
        let e = parse_with(&ok, &t, &tight).unwrap_err();
        assert_eq!((e.kind, e.field.as_str(), e.status()), (ImportErrorKind::TooLarge, "frames", 413));
        let e = parse(&ok[..ok.len() - 1], &t).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Malformed, "data"));
        let e = parse(&ok[..300], &t).unwrap_err();
        assert_eq!(e.kind, ImportErrorKind::Malformed);
        for (at, v) in [(0, 0u8), (0, 9), (1, 0), (16, 0), (16, 1), (512 + 3, 0x53)] {
            let mut bad = ok.clone();
            bad[at] = v;
            assert_eq!(parse(&bad, &t).unwrap_err().kind, ImportErrorKind::Malformed, "byte {at} = {v}");
        }
        // The inputs that make c3dio 0.8 panic or abort (see the module docs).
        let mut zero_param_block = vec![0u8; 1024];
        zero_param_block[1] = 0x50;
        let mut huge_grid = zero_param_block.clone();
        huge_grid[0] = 1;
        huge_grid[3] = 0x54;
        huge_grid[6] = 1;
        huge_grid[8..10].copy_from_slice(&[0xFF, 0xFF]);
        huge_grid[16] = 2;
        let mut first_after_last = vec![0u8; 1536];
        first_after_last[..2].copy_from_slice(&[2, 0x50]);
        first_after_last[512 + 3] = 0x54;
        first_after_last[2] = 1;
        first_after_last[6] = 5;
        first_after_last[8] = 1;
        first_after_last[16] = 3;
        for b in [zero_param_block, huge_grid, first_after_last] {
            assert!(parse(&b, &t).is_err());
        }
    }

    /// A streamed file parses as the whole file does, errors and their
    /// order included: cut in the header, in the parameters, in the data;
    /// trailing bytes; labels that match no marker with the data cut short
    /// (the truncation is reported first, as for a whole file); too many samples.
    #[test]
    fn streamed_as_whole() {
        let t = tool(&["A", "B", "C"]);
        let b = c3d(
            &["A", "B", "C"],
            "mm",
            &[vec![Some([1.0, 2.0, 3.0]), None, Some([0.5, 0.5, 0.5])], vec![None, None, Some([4.0, 5.0, 6.0])]],
        );
        let mut padded = b.clone();
        padded.extend_from_slice(&[0; 5]);
        let other = tool(&["X", "Y", "Z"]);
        let mut no_data = b.clone();
        no_data[16] = 9;
        let cases: [(&[u8], &Tool); 9] = [
            (&b, &t),
            (&b[..300], &t),
            (&b[..600], &t),
            (&b[..b.len() - 1], &t),
            (&b[..1024 + 20], &t),
            (&padded, &t),
            (&b[..b.len() - 1], &other),
            (&b, &other),
            (&no_data, &t),
        ];
        for limits in [Limits::default(), Limits { max_samples: 3 }] {
            for (bytes, tool) in cases {
                let whole = parse_with(bytes, tool, &limits);
                for chunk in [1, 7, 4096] {
                    let streamed = parse_reader(std::io::BufReader::with_capacity(chunk, bytes), tool, &limits);
                    assert_eq!(
                        format!("{streamed:?}"),
                        format!("{whole:?}"),
                        "{} bytes, {chunk}-byte reads",
                        bytes.len()
                    );
                }
            }
        }
        let e = parse_with(&b[..b.len() - 1], &other, &Limits::default()).unwrap_err();
        assert_eq!(e.field, "data", "truncated before unmatched labels: {e:?}");
    }
}
