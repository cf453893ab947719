//! `n3d`: NDI Optotrak's own binary (testdata/optotrak-probe/SOURCE.md).
//!
//! A 256-byte header, little endian `<B h h I f>` at offset 0: file id 32,
//! marker count, 3 (coordinates per marker), frame count, frequency in Hz;
//! then float32 x, y, z in millimetres per marker per frame. A value with
//! |v| > 1e6 (NDI writes −3.697e28) or not finite marks the marker missing.
//! The file size must be exactly header + data (shorter → 400 "truncated").
//!
//! N3D carries no labels. [`parse`] maps n3d marker k onto the tool's k-th
//! marker and so needs the counts to match (422 otherwise, saying how to
//! select markers with `columns=`); a caller that knows which n3d markers
//! are the tool's selects them with [`parse_columns`] (each n3d marker at
//! most once). Times are frame index / frequency.
//!
//! An upload is parsed as it arrives with [`parse_reader`], one frame at a
//! time (docs/performance.md, "Session upload"); it answers exactly as the
//! whole-file functions.

use super::grid::MarkerGrid;
use super::stream::{drain, read_full};
use super::{ImportError, Limits, ParsedSession, check_usable};
use std::io::BufRead;
use trackerr_core::Vec3;
use trackerr_core::tool::Tool;

/// Size of the header.
pub const HEADER_LEN: usize = 256;
/// A coordinate beyond this magnitude marks a missing marker.
pub const MISSING_THRESHOLD: f64 = 1e6;

/// The header fields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Header {
    /// Number of markers per frame.
    pub markers: usize,
    /// Number of frames.
    pub frames: usize,
    /// Frequency in Hz.
    pub frequency_hz: f64,
}

/// Reads and checks the header and the file size.
pub fn header(bytes: &[u8]) -> Result<Header, ImportError> {
    let (h, need) = fields(bytes)?;
    match size_error(bytes.len(), &h, need) {
        Some(e) => Err(e),
        None => Ok(h),
    }
}

/// The header's fields, checked, and the file size they need; `head` is the
/// file's start (400 when it is shorter than the header).
fn fields(head: &[u8]) -> Result<(Header, usize), ImportError> {
    if head.len() < HEADER_LEN {
        return Err(ImportError::malformed(
            "header",
            format!("truncated: {} bytes, the header alone is 256", head.len()),
        ));
    }
    if head[0] != 32 {
        return Err(ImportError::malformed("header", format!("file id {} is not 32: not an N3D file", head[0])));
    }
    let markers = i16::from_le_bytes([head[1], head[2]]);
    let dims = i16::from_le_bytes([head[3], head[4]]);
    let frames = u32::from_le_bytes([head[5], head[6], head[7], head[8]]);
    let frequency = f32::from_le_bytes([head[9], head[10], head[11], head[12]]) as f64;
    if dims != 3 {
        return Err(ImportError::malformed("header", format!("{dims} coordinates per marker, expected 3")));
    }
    if markers <= 0 {
        return Err(ImportError::malformed("header", format!("marker count {markers}")));
    }
    if !(frequency.is_finite() && frequency > 0.0) {
        return Err(ImportError::unusable("header.frequency", format!("frequency {frequency} Hz must be positive")));
    }
    let need = (frames as usize)
        .checked_mul(markers as usize * 12)
        .and_then(|d| d.checked_add(HEADER_LEN))
        .ok_or_else(|| ImportError::malformed("header", "frame count too large"))?;
    Ok((Header { markers: markers as usize, frames: frames as usize, frequency_hz: frequency }, need))
}

/// Why a file of `len` bytes does not hold exactly the `need` bytes of the
/// header `h` (400), if it does not.
fn size_error(len: usize, h: &Header, need: usize) -> Option<ImportError> {
    let (frames, markers) = (h.frames, h.markers);
    match len.cmp(&need) {
        std::cmp::Ordering::Less => Some(ImportError::malformed(
            "data",
            format!("truncated: {len} bytes, {frames} frames of {markers} markers need {need}"),
        )),
        std::cmp::Ordering::Greater => {
            Some(ImportError::malformed("data", format!("{} bytes after the last frame", len - need)))
        }
        std::cmp::Ordering::Equal => None,
    }
}

/// Parses an N3D file within the default [`Limits`]: n3d marker k ↔ the
/// tool's k-th marker; the counts must match (422 naming `header`
/// otherwise).
pub fn parse(bytes: &[u8], tool: &Tool) -> Result<ParsedSession, ImportError> {
    parse_with(bytes, tool, &Limits::default())
}

/// [`parse`] within `limits`.
pub fn parse_with(bytes: &[u8], tool: &Tool, limits: &Limits) -> Result<ParsedSession, ImportError> {
    parse_whole(bytes, tool, None, limits)
}

/// Parses an N3D file taking tool marker `i` from n3d marker `columns[i]`
/// (0-based). `columns` must have one entry per tool marker, each below the
/// file's marker count (422 otherwise). The unused n3d markers are listed in
/// `ignored_labels` as `#k` (1-based, as NDI numbers them). An n3d marker
/// given twice → 422 naming `columns`.
pub fn parse_columns(bytes: &[u8], tool: &Tool, columns: &[usize]) -> Result<ParsedSession, ImportError> {
    parse_columns_with(bytes, tool, columns, &Limits::default())
}

/// [`parse_columns`] within `limits`.
pub fn parse_columns_with(
    bytes: &[u8],
    tool: &Tool,
    columns: &[usize],
    limits: &Limits,
) -> Result<ParsedSession, ImportError> {
    parse_whole(bytes, tool, Some(columns), limits)
}

/// [`parse_with`] (`columns` `None`) or [`parse_columns_with`] of a whole file.
fn parse_whole(
    bytes: &[u8],
    tool: &Tool,
    columns: Option<&[usize]>,
    limits: &Limits,
) -> Result<ParsedSession, ImportError> {
    let h = header(bytes)?;
    let columns = plan(&h, tool, columns, limits)?;
    let mut frames = MarkerGrid::with_capacity(tool.markers.len(), h.frames);
    for (j, frame) in bytes[HEADER_LEN..].chunks_exact(h.markers * 12).enumerate() {
        push_frame(&mut frames, &h, j, frame, &columns);
    }
    finish(&h, frames, tool, &columns)
}

/// The same as [`parse_whole`], reading the file from `reader` as it arrives
/// (a streamed upload): the header, then one frame at a time into the grid,
/// never the whole file. Errors are those of [`parse_whole`], in its order: a
/// file refused from its header alone is read to its end first, so that a
/// wrong size is reported before what the header implies.
pub fn parse_reader(
    mut reader: impl BufRead,
    tool: &Tool,
    columns: Option<&[usize]>,
    limits: &Limits,
) -> Result<ParsedSession, ImportError> {
    let mut head = [0u8; HEADER_LEN];
    let got = read_full(&mut reader, &mut head)?;
    let (h, need) = fields(&head[..got])?;
    let columns = match plan(&h, tool, columns, limits) {
        Ok(columns) => columns,
        Err(e) => {
            let len = HEADER_LEN.saturating_add(drain(&mut reader)?);
            return Err(size_error(len, &h, need).unwrap_or(e));
        }
    };
    // Grown as frames arrive: the header's frame count is not trusted for
    // sizing before the data is there.
    let mut frames = MarkerGrid::new(tool.markers.len());
    let mut frame = vec![0u8; h.markers * 12];
    for j in 0..h.frames {
        let got = read_full(&mut reader, &mut frame)?;
        if got < frame.len() {
            let len = HEADER_LEN + j * frame.len() + got;
            return Err(size_error(len, &h, need).unwrap_or_else(|| ImportError::malformed("data", "truncated")));
        }
        push_frame(&mut frames, &h, j, &frame, &columns);
    }
    if let Some(e) = size_error(need.saturating_add(drain(&mut reader)?), &h, need) {
        return Err(e);
    }
    finish(&h, frames, tool, &columns)
}

/// The file markers to take for the tool's (`columns`, or marker k for tool
/// marker k when the counts match), checked against the header and `limits`.
fn plan(h: &Header, tool: &Tool, columns: Option<&[usize]>, limits: &Limits) -> Result<Vec<usize>, ImportError> {
    let n = tool.markers.len();
    let columns: Vec<usize> = match columns {
        Some(columns) => columns.to_vec(),
        None if h.markers == n => (0..n).collect(),
        None => {
            let example: Vec<String> = (1..=n.min(h.markers).max(1)).map(|k| k.to_string()).collect();
            return Err(ImportError::unusable(
                "header",
                format!(
                    "the file has {} markers and tool {:?} has {n}: N3D has no labels, so marker k is the tool's \
                     k-th marker and the counts must match; to take the tool's markers from other file markers, \
                     give their 1-based file numbers in tool order with columns= (e.g. columns={}{})",
                    h.markers,
                    tool.name,
                    example.join(","),
                    if n > h.markers { ", one per tool marker" } else { "" },
                ),
            ));
        }
    };
    super::check_columns(&columns, tool, h.markers)?;
    limits.check_samples(h.frames, n)?;
    Ok(columns)
}

/// Appends frame `j` (its `12 × markers` bytes) to `frames`.
#[inline]
fn push_frame(frames: &mut MarkerGrid, h: &Header, j: usize, frame: &[u8], columns: &[usize]) {
    let marker = |k: usize| {
        let b = &frame[12 * k..12 * k + 12];
        let v = |o: usize| f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]) as f64;
        let p = Vec3::new(v(0), v(4), v(8));
        // `|c| <= threshold` is false for NaN and ±∞ as well; `&`, not `&&`,
        // so that no branch depends on which markers a frame hid.
        let seen =
            (p.x.abs() <= MISSING_THRESHOLD) & (p.y.abs() <= MISSING_THRESHOLD) & (p.z.abs() <= MISSING_THRESHOLD);
        (p, seen)
    };
    frames.push_samples(j as f64 / h.frequency_hz, columns.iter().map(|&k| marker(k)));
}

/// The parsed session, once every frame is in.
fn finish(h: &Header, frames: MarkerGrid, tool: &Tool, columns: &[usize]) -> Result<ParsedSession, ImportError> {
    check_usable(&frames)?;
    let ignored_labels = (0..h.markers).filter(|k| !columns.contains(k)).map(|k| format!("#{}", k + 1)).collect();
    Ok(ParsedSession::Markers {
        tracker_rms_mm: Vec::new(),
        frame_rate_hz: Some(h.frequency_hz),
        frames,
        marker_ids: tool.markers.iter().map(|m| m.id.clone()).collect(),
        ignored_labels,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::import::ImportErrorKind;
    use crate::import::test_support::tool;

    /// An N3D file of `frames`, each a list of markers (`None` = missing).
    pub(crate) fn n3d(frequency: f32, frames: &[Vec<Option<[f32; 3]>>]) -> Vec<u8> {
        let markers = frames.first().map_or(3, |f| f.len());
        let mut b = vec![0u8; HEADER_LEN];
        b[0] = 32;
        b[1..3].copy_from_slice(&(markers as i16).to_le_bytes());
        b[3..5].copy_from_slice(&3i16.to_le_bytes());
        b[5..9].copy_from_slice(&(frames.len() as u32).to_le_bytes());
        b[9..13].copy_from_slice(&frequency.to_le_bytes());
        for f in frames {
            for p in f {
                for v in p.unwrap_or([-3.697314e28; 3]) {
                    b.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        b
    }

    #[test]
    fn a_marker_beyond_the_threshold_or_not_finite_is_missing() {
        let b = n3d(
            100.0,
            &[vec![
                Some([f32::NAN, 0.0, 0.0]),
                Some([0.0, f32::INFINITY, 0.0]),
                Some([0.0, 0.0, -1.5e6]),
                Some([-1e6, 1e6, 0.0]),
            ]],
        );
        let ParsedSession::Markers { frames, .. } = parse(&b, &tool(&["A", "B", "C", "D"])).unwrap() else { panic!() };
        assert_eq!(frames.to_frames().frame(0).1, [false, false, false, true]);
    }

    #[test]
    fn happy_path() {
        let b = n3d(
            100.0,
            &[vec![Some([1.5, 2.0, 3.0]), None, Some([0.1, 0.2, 0.3])], vec![None, None, Some([4.0, 5.0, 6.0])]],
        );
        let t = tool(&["A", "B", "C"]);
        let ParsedSession::Markers { frame_rate_hz, frames, ignored_labels, .. } = parse(&b, &t).unwrap() else {
            panic!()
        };
        let frames = frames.to_frames();
        assert_eq!(frame_rate_hz, Some(100.0));
        assert_eq!(frames.times, [0.0, 0.01]);
        assert_eq!(frames.frame(0).1, [true, false, true]);
        assert_eq!(frames.frame(0).0[2], Vec3::new(0.1f32 as f64, 0.2f32 as f64, 0.3f32 as f64));
        assert!(ignored_labels.is_empty());
        let ParsedSession::Markers { frames, ignored_labels, .. } = parse_columns(&b, &t, &[2, 0, 1]).unwrap() else {
            panic!()
        };
        let frames = frames.to_frames();
        assert_eq!(frames.frame(1).1, [true, false, false]);
        assert!(ignored_labels.is_empty());
        let e = parse_columns(&b, &t, &[2, 0, 0]).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "columns"));
        assert!(e.message.contains("twice"), "{}", e.message);
        let four = n3d(100.0, &[vec![Some([1.0, 2.0, 3.0]), None, None, Some([4.0, 5.0, 6.0])]]);
        let ParsedSession::Markers { ignored_labels, .. } = parse_columns(&four, &t, &[3, 0, 2]).unwrap() else {
            panic!()
        };
        assert_eq!(ignored_labels, ["#2"]);
    }

    #[test]
    fn errors() {
        let t = tool(&["A", "B", "C"]);
        let b = n3d(100.0, &[vec![Some([1.0, 2.0, 3.0]), None, None]]);
        let e = parse(&b[..b.len() - 1], &t).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Malformed, "data"));
        assert_eq!(parse(&b[..100], &t).unwrap_err().kind, ImportErrorKind::Malformed);
        let mut bad = b.clone();
        bad[0] = 7;
        assert_eq!(parse(&bad, &t).unwrap_err().kind, ImportErrorKind::Malformed);
        let e = parse(&b, &tool(&["A", "B", "C", "D"])).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "header"));
        assert!(e.message.contains("columns="), "{}", e.message);
        let none = n3d(100.0, &[vec![None, None, None]]);
        assert_eq!(parse(&none, &t).unwrap_err().field, "frames");
        let zero_rate = n3d(0.0, &[vec![Some([1.0, 2.0, 3.0]), None, None]]);
        assert_eq!(parse(&zero_rate, &t).unwrap_err().field, "header.frequency");
        let mut huge = b.clone();
        huge[5..9].copy_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(parse(&huge, &t).unwrap_err().kind, ImportErrorKind::Malformed);
    }

    /// The streamed parse answers as the whole one, errors and their order
    /// included: a truncated or padded file whose header the tool refuses
    /// reports its size, and a header claiming more samples than allowed is
    /// refused (413) without reserving them.
    #[test]
    fn streamed_as_whole() {
        let t = tool(&["A", "B", "C"]);
        let b = n3d(
            100.0,
            &[vec![Some([1.0, 2.0, 3.0]), None, Some([0.5, 0.5, 0.5])], vec![None, None, Some([4.0, 5.0, 6.0])]],
        );
        let mut padded = b.clone();
        padded.extend_from_slice(&[0; 5]);
        let mut claims = b.clone();
        claims[5..9].copy_from_slice(&20_000_000u32.to_le_bytes());
        let four = tool(&["A", "B", "C", "D"]);
        // (file, tool, columns=)
        type Case<'a> = (&'a [u8], &'a Tool, Option<&'a [usize]>);
        let cases: [Case; 9] = [
            (&b, &t, None),
            (&b, &t, Some(&[2, 0, 1])),
            (&b, &t, Some(&[2, 2, 1])),
            (&b[..b.len() - 1], &t, None),
            (&b[..100], &t, None),
            (&padded, &t, None),
            (&padded, &four, None),
            (&claims, &t, None),
            (&claims[..HEADER_LEN], &t, None),
        ];
        let limits = Limits { max_samples: 1_000_000 };
        for (bytes, tool, columns) in cases {
            let whole = parse_whole(bytes, tool, columns, &limits);
            for chunk in [1, 7, 4096] {
                let streamed = parse_reader(std::io::BufReader::with_capacity(chunk, bytes), tool, columns, &limits);
                assert_eq!(format!("{streamed:?}"), format!("{whole:?}"), "{} bytes, {chunk}-byte reads", bytes.len());
            }
        }
        let e = parse_whole(&claims, &t, None, &limits).unwrap_err();
        assert_eq!(e.field, "data", "truncated before too large: {e:?}");
        let e = parse_reader(&claims[..], &t, None, &Limits { max_samples: usize::MAX }).unwrap_err();
        assert!(e.message.starts_with("truncated"), "{e:?}");
    }
}
