//! `csv-wide`: header `frame,time,<id>_x,<id>_y,<id>_z,...`, one row per
//! frame. A marker whose three cells are all empty was not seen; one or two
//! empty cells → 422 naming row and column. Every `<id>` must be a marker of
//! the tool (422 naming the column otherwise); tool markers without columns
//! are never seen. Frames follow the one frame-order rule of [`super`]
//! (frame numbers and times strictly increase). Parsed in one pass over the
//! body, no per-cell allocation (unless a quoted cell holds `""`).

use super::csv;
use super::grid::MarkerGrid;
use super::order::{At, FrameOrder};
use super::{ImportError, Limits, ParsedSession, check_usable};
use std::io::BufRead;
use trackerr_core::Vec3;
use trackerr_core::tool::Tool;

/// One marker's three columns.
struct Triple {
    /// Tool marker index.
    index: usize,
    /// Column names `<id>_x`, `<id>_y`, `<id>_z`.
    names: [String; 3],
}

/// Parses a `csv-wide` body against `tool` within the default [`Limits`].
pub fn parse(bytes: &[u8], tool: &Tool) -> Result<ParsedSession, ImportError> {
    parse_with(bytes, tool, &Limits::default())
}

/// [`parse`] within `limits`: each frame is checked against
/// [`Limits::check_samples`] before the grid grows by it.
pub fn parse_with(bytes: &[u8], tool: &Tool, limits: &Limits) -> Result<ParsedSession, ImportError> {
    parse_reader(bytes, tool, limits)
}

/// [`parse_with`] reading the body from `reader`, line by line in one pass
/// (a streamed upload is never whole in memory).
pub fn parse_reader(reader: impl BufRead, tool: &Tool, limits: &Limits) -> Result<ParsedSession, ImportError> {
    let mut lines = csv::LineReader::new(reader);
    let names = lines.header()?;
    csv::expect_header(&names, &["frame", "time"], false)?;
    let triples = columns(&names[2..], tool)?;
    let width = names.len();
    let n = tool.markers.len();
    let mut frames = MarkerGrid::new(n);
    let mut order = FrameOrder::new();
    let mut buf: Vec<Option<Vec3>> = vec![None; n];
    let (mut plain, mut spare) = (Vec::new(), Vec::with_capacity(width));
    while let Some((row, line)) = lines.next_line()? {
        let mut cells = csv::recycle(spare);
        csv::split_numbers(line, row, &mut cells, &mut plain)?;
        if cells.len() != width {
            return Err(csv::ragged(row, cells.len(), width));
        }
        let frame = csv::frame_number(&cells[0], row)?;
        let t = csv::finite_plain(plain[1], &cells[1], row, "time")?;
        buf.fill(None);
        for (k, triple) in triples.iter().enumerate() {
            let at = 2 + 3 * k;
            let c: [&[u8]; 3] = [&cells[at], &cells[at + 1], &cells[at + 2]];
            let empty = c.iter().filter(|c| c.is_empty()).count();
            match empty {
                3 => {}
                0 => {
                    let mut v = [0.0; 3];
                    for k in 0..3 {
                        v[k] = csv::finite_plain(plain[at + k], c[k], row, &triple.names[k])?;
                    }
                    buf[triple.index] = Some(Vec3::new(v[0], v[1], v[2]));
                }
                _ => {
                    let k = c.iter().position(|c| c.is_empty()).unwrap_or(0);
                    return Err(ImportError::unusable(
                        format!("row {row}, column {}", triple.names[k]),
                        "a marker needs all three coordinates or none (empty = not seen)",
                    ));
                }
            }
        }
        order.next(Some(frame), t, At::Row(row))?;
        limits.check_samples(frames.len() + 1, n)?;
        frames.push(t, buf.iter().copied());
        spare = csv::recycle(cells);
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

/// Maps the coordinate columns (after `frame,time`) onto tool markers.
/// Columns not in `<id>_x,<id>_y,<id>_z` triples, or a marker twice → 400;
/// an id that is not a tool marker → 422.
fn columns(names: &[String], tool: &Tool) -> Result<Vec<Triple>, ImportError> {
    if !names.len().is_multiple_of(3) {
        return Err(ImportError::malformed("row 1", "coordinate columns must come in <id>_x,<id>_y,<id>_z triples"));
    }
    let mut used = vec![false; tool.markers.len()];
    let mut triples = Vec::with_capacity(names.len() / 3);
    for (k, chunk) in names.chunks(3).enumerate() {
        let id = chunk[0].rsplit_once('_').map(|(id, _)| id).unwrap_or("");
        for (name, axis) in chunk.iter().zip(["x", "y", "z"]) {
            let ok = name.rsplit_once('_').is_some_and(|(i, a)| i == id && a.eq_ignore_ascii_case(axis));
            if !ok || id.is_empty() {
                return Err(ImportError::malformed(
                    format!("row 1, column {}", 3 + 3 * k),
                    format!("expected {id}_{axis}, got {name:?} (columns must be <id>_x,<id>_y,<id>_z triples)"),
                ));
            }
        }
        let index = tool.index_of(id).ok_or_else(|| {
            ImportError::unusable(
                format!("row 1, column {}", chunk[0]),
                format!("marker id {id:?} is not a marker of tool {:?}", tool.name),
            )
        })?;
        if std::mem::replace(&mut used[index], true) {
            return Err(ImportError::malformed(format!("row 1, column {}", chunk[0]), format!("marker {id:?} twice")));
        }
        triples.push(Triple { index, names: [chunk[0].clone(), chunk[1].clone(), chunk[2].clone()] });
    }
    Ok(triples)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::ImportErrorKind;
    use crate::import::test_support::tool;

    const HEAD: &str = "frame,time,B_x,B_y,B_z,A_x,A_y,A_z\n";

    fn err(body: &str) -> ImportError {
        parse(body.as_bytes(), &tool(&["A", "B", "C"])).unwrap_err()
    }

    #[test]
    fn happy_path_maps_columns_to_tool_order() {
        let body = format!("{HEAD}0,0.0,1.5,2,3,0.1,0.2,0.30000000000000004\r\n1,0.5,,,,4,5,6\n");
        let ParsedSession::Markers { frames, marker_ids, frame_rate_hz, .. } =
            parse(body.as_bytes(), &tool(&["A", "B", "C"])).unwrap()
        else {
            panic!()
        };
        let frames = frames.to_frames();
        assert_eq!(marker_ids, ["A", "B", "C"]);
        assert_eq!(frame_rate_hz, None);
        assert_eq!(frames.times, [0.0, 0.5]);
        let (p, s) = frames.frame(0);
        assert_eq!(s, [true, true, false]);
        assert_eq!(p[0], Vec3::new(0.1, 0.2, 0.30000000000000004));
        assert_eq!(p[1], Vec3::new(1.5, 2.0, 3.0));
        assert_eq!(frames.frame(1).1, [true, false, false]);
    }

    #[test]
    fn errors_name_row_and_column() {
        let e = err(&format!("{HEAD}0,0,1,,3,1,2,3\n"));
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 2, column B_y"));
        let e = err(&format!("{HEAD}0,0,1,2,3,1,2\n"));
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 2"));
        let e = err(&format!("{HEAD}0,0,1,2,3,1,2,z\n"));
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Malformed, "row 2, column A_z"));
        let e = err(&format!("{HEAD}0,0,1,2,3,1,2,-inf\n"));
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 2, column A_z"));
        let e = err(&format!("{HEAD}0,0,1,2,3,1,2,3\n0,1,1,2,3,1,2,3\n"));
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 3, column frame"));
        // Reversed frames (numbers and times) are refused like duplicates.
        let e = err(&format!("{HEAD}1,1,1,2,3,1,2,3\n0,0,1,2,3,1,2,3\n"));
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 3, column frame"));
        let e = err(&format!("{HEAD}0,1,1,2,3,1,2,3\n1,0.5,1,2,3,1,2,3\n"));
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 3, column time"));
        let e = err(&format!("{HEAD}0,0,,,,,,\n"));
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "frames"));
        let e = err("frame,time,Q_x,Q_y,Q_z\n0,0,1,2,3\n");
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 1, column Q_x"));
        let e = err("frame,time,A_x,A_z,A_y\n0,0,1,2,3\n");
        assert_eq!(e.kind, ImportErrorKind::Malformed);
        let e = err("frame,time,A_x,A_y\n");
        assert_eq!(e.kind, ImportErrorKind::Malformed);
        let e = err("");
        assert_eq!(e.kind, ImportErrorKind::Malformed);
        let e = err("x,y\n");
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Malformed, "row 1"));
    }
}
