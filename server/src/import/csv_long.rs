//! `csv-long`: header `frame,time,marker,x,y,z`, one row per seen marker.
//!
//! Rows of one frame are contiguous; frames follow the one frame-order rule
//! of [`super`] (frame numbers and times strictly increase from frame to
//! frame: a frame number that reappears after another frame, or decreases →
//! 422). A missing row, or a row with all three coordinates empty, is a
//! marker not seen. Within a frame the time must be the same on every row
//! and a marker may appear once (422 otherwise). A marker id that is not a
//! tool marker → 422 naming row and column.

use super::csv;
use super::grid::MarkerGrid;
use super::order::{At, FrameOrder};
use super::{ImportError, Limits, ParsedSession, check_usable};
use std::io::BufRead;
use trackerr_core::Vec3;
use trackerr_core::tool::Tool;

/// The six header names.
const HEADER: [&str; 6] = ["frame", "time", "marker", "x", "y", "z"];

/// The frame being assembled.
struct Current {
    frame: i64,
    t: f64,
    row: usize,
}

/// Parses a `csv-long` body against `tool` within the default [`Limits`].
pub fn parse(bytes: &[u8], tool: &Tool) -> Result<ParsedSession, ImportError> {
    parse_with(bytes, tool, &Limits::default())
}

/// [`parse`] within `limits`: the frame grid grows frame by frame, each
/// frame checked against [`Limits::check_samples`] first.
pub fn parse_with(bytes: &[u8], tool: &Tool, limits: &Limits) -> Result<ParsedSession, ImportError> {
    parse_reader(bytes, tool, limits)
}

/// [`parse_with`] reading the body from `reader`, line by line in one pass
/// (a streamed upload is never whole in memory).
pub fn parse_reader(reader: impl BufRead, tool: &Tool, limits: &Limits) -> Result<ParsedSession, ImportError> {
    let mut lines = csv::LineReader::new(reader);
    let names = lines.header()?;
    csv::expect_header(&names, &HEADER, true)?;
    let n = tool.markers.len();
    let mut frames = MarkerGrid::new(n);
    let mut buf: Vec<Option<Vec3>> = vec![None; n];
    let mut current: Option<Current> = None;
    let mut order = FrameOrder::new();
    let mut last: Option<usize> = None;
    let (mut plain, mut spare) = (Vec::new(), Vec::with_capacity(HEADER.len()));
    while let Some((row, line)) = lines.next_line()? {
        let mut cells = csv::recycle(spare);
        csv::split_numbers(line, row, &mut cells, &mut plain)?;
        if cells.len() != HEADER.len() {
            return Err(csv::ragged(row, cells.len(), HEADER.len()));
        }
        let frame = csv::frame_number(&cells[0], row)?;
        let t = csv::finite_plain(plain[1], &cells[1], row, "time")?;
        let id: &[u8] = &cells[2];
        let c: [&[u8]; 3] = [&cells[3], &cells[4], &cells[5]];
        match &current {
            Some(cur) if cur.frame == frame => {
                if t.to_bits() != cur.t.to_bits() {
                    return Err(ImportError::unusable(
                        format!("row {row}, column time"),
                        format!("time {t} differs from {} given for frame {frame} in row {}", cur.t, cur.row),
                    ));
                }
            }
            _ => {
                order.next(Some(frame), t, At::Row(row))?;
                if let Some(cur) = current.take() {
                    limits.check_samples(frames.len() + 1, n)?;
                    frames.push(cur.t, buf.iter().copied());
                    buf.fill(None);
                }
                current = Some(Current { frame, t, row });
            }
        }
        // Rows usually follow the tool's marker order: try the marker after the last one first.
        let after = last.map_or(0, |k| (k + 1) % n.max(1));
        let index = (after..n).chain(0..after).find(|&k| tool.markers[k].id.as_bytes() == id);
        last = index;
        let index = index.ok_or_else(|| {
            ImportError::unusable(
                format!("row {row}, column marker"),
                format!("marker id {:?} is not a marker of tool {:?}", String::from_utf8_lossy(id), tool.name),
            )
        })?;
        let position = match c.iter().filter(|c| c.is_empty()).count() {
            3 => None,
            0 => Some(Vec3::new(
                csv::finite_plain(plain[3], c[0], row, "x")?,
                csv::finite_plain(plain[4], c[1], row, "y")?,
                csv::finite_plain(plain[5], c[2], row, "z")?,
            )),
            _ => {
                let k = c.iter().position(|c| c.is_empty()).unwrap_or(0);
                return Err(ImportError::unusable(
                    format!("row {row}, column {}", ["x", "y", "z"][k]),
                    "a marker needs all three coordinates or none (empty = not seen)",
                ));
            }
        };
        if buf[index].is_some() {
            return Err(ImportError::unusable(
                format!("row {row}, column marker"),
                format!("marker {:?} appears twice in frame {frame}", tool.markers[index].id),
            ));
        }
        buf[index] = position;
        spare = csv::recycle(cells);
    }
    if let Some(cur) = current {
        limits.check_samples(frames.len() + 1, n)?;
        frames.push(cur.t, buf.iter().copied());
    }
    check_usable(&frames)?;
    Ok(ParsedSession::Markers {
        tracker_rms_mm: Vec::new(),
        frame_rate_hz: None,
        frames,
        marker_ids: tool.markers.iter().map(|m| m.id.clone()).collect(),
        ignored_labels: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::ImportErrorKind;
    use crate::import::test_support::tool;

    const HEAD: &str = "frame,time,marker,x,y,z\n";

    fn run(rows: &str) -> Result<ParsedSession, ImportError> {
        parse(format!("{HEAD}{rows}").as_bytes(), &tool(&["A", "B", "C"]))
    }

    fn err(rows: &str) -> (ImportErrorKind, String) {
        let e = run(rows).unwrap_err();
        (e.kind, e.field)
    }

    #[test]
    fn happy_path() {
        let ParsedSession::Markers { frames, marker_ids, .. } =
            run("0,0.0,B,1,2,3\n0,0.0,A,0.1,0.2,0.3\n2,0.066,C,7,8,9\n2,0.066,A,,,\n").unwrap()
        else {
            panic!()
        };
        assert_eq!(marker_ids, ["A", "B", "C"]);
        let frames = frames.to_frames();
        assert_eq!(frames.times, [0.0, 0.066]);
        assert_eq!(frames.frame(0).1, [true, true, false]);
        assert_eq!(frames.frame(0).0[0], Vec3::new(0.1, 0.2, 0.3));
        assert_eq!(frames.frame(1).1, [false, false, true]);
        assert_eq!(frames.frame(1).0[2], Vec3::new(7.0, 8.0, 9.0));
    }

    #[test]
    fn errors() {
        let u = ImportErrorKind::Unusable;
        assert_eq!(err("0,0,Q,1,2,3\n"), (u, "row 2, column marker".into()));
        assert_eq!(err("0,0,A,1,2,3\n0,0,A,1,2,3\n"), (u, "row 3, column marker".into()));
        assert_eq!(err("0,0,A,1,2,3\n1,0.1,A,1,2,3\n0,0.2,B,1,2,3\n"), (u, "row 4, column frame".into()));
        assert_eq!(err("0,0,A,1,2,3\n0,0.1,B,1,2,3\n"), (u, "row 3, column time".into()));
        assert_eq!(err("0,0.1,A,1,2,3\n1,0.1,B,1,2,3\n"), (u, "row 3, column time".into()));
        assert_eq!(err("0,0.1,A,1,2,3\n1,0.0,B,1,2,3\n"), (u, "row 3, column time".into()));
        assert_eq!(err("0,0,A,1,,3\n"), (u, "row 2, column y".into()));
        assert_eq!(err("0,0,A,1,2\n"), (u, "row 2".into()));
        assert_eq!(err("0,0,A,1,2,NaN\n"), (u, "row 2, column z".into()));
        assert_eq!(err("0,0,A,1,2,3x\n"), (ImportErrorKind::Malformed, "row 2, column z".into()));
        assert_eq!(err("0,0,A,,,\n"), (u, "frames".into()));
        assert_eq!(err(""), (u, "frames".into()));
        let e = parse(b"frame,time,marker,x,y\n", &tool(&["A", "B", "C"])).unwrap_err();
        assert_eq!(e.kind, ImportErrorKind::Malformed);
    }
}
