//! `vicon`: Vicon Nexus CSV exports, the `Trajectories` section.
//!
//! # Layout
//!
//! What this reader relies on, from Vicon's descriptions of frames and sub
//! frames and from public readers of Nexus exports (a Python loader of the
//! Devices and Trajectories sections, a MATLAB/Python importer tested on
//! Nexus 2.6–2.12, loaders of Nexus 2.16 trajectory exports):
//!
//! A Nexus CSV is a series of sections, each ended by a blank line (or the
//! end of the file). A section is
//!
//! 1. its name alone on a line: `Devices` (force plates, EMG, at the device
//!    rate), `Model Outputs`, `Joints`, `Segments`, `Trajectories`…;
//! 2. its rate in Hz alone on a line (`100`);
//! 3. the names row: each name over the columns that belong to it, written
//!    in its first column with the others empty (`,,Pointer:M1,,,Pointer:M2,,,`);
//! 4. `Frame,Sub Frame,X,Y,Z,X,Y,Z,…`: what each column holds;
//! 5. the units row (`,,mm,mm,mm,…`);
//! 6. one row per sample: frame number, sub frame, values; a marker not seen
//!    in a frame has empty cells.
//!
//! Only the `Trajectories` section is read: every line before it (a
//! `Devices` section, say) is skipped, and so is everything after it. Its
//! data ends at the first blank line, or at a line holding one non-numeric
//! cell (another section's name). Trailing empty columns are allowed.
//!
//! # Decisions
//!
//! - **Columns.** A name owns the columns from its own up to the next name;
//!   among them it needs exactly one `X`, `Y` and `Z` (400 naming the name's
//!   cell otherwise); other columns of a name (derived quantities) are
//!   skipped. A non-empty column before the first name is 400.
//! - **Names.** Matched like OptiTrack's (`super::optitrack::match_names`):
//!   exactly first, then by the part after the last `:` (`Pointer:M1` →
//!   `M1`); two names for one tool marker are 422 naming the names row;
//!   unmatched names, unlabelled trajectories included, are listed in
//!   `ignored_labels`.
//! - **Units.** Each matched column's own unit is honoured: `mm` as is,
//!   `cm` × 10, `m` × 1000; any other, or none, is 422 naming the unit's cell.
//! - **Times and sub frames.** Times are (frame − first frame) / rate, rate
//!   from the section's rate line (also `frame_rate_hz`), so a gap in the
//!   frame numbers stays a gap in time. Trajectories are sampled once per
//!   frame, at sub frame 0 (sub frames number the device samples within a
//!   frame); a trajectory row at another sub frame is 422 naming its cell
//!   rather than a time being guessed for it. Frame numbers strictly increase
//!   ([`super::order`]).
//! - **Cells.** As OptiTrack's: all three empty = not seen, one or two empty
//!   → 422; text that is not a number → 400, NaN/inf → 422, each naming `row
//!   R, column C` (1-based file line and column); data rows must have as many
//!   cells as the `Frame,Sub Frame,…` row (422 otherwise).
//!
//! Parsed in one pass over the byte slice (CRLF or LF, RFC 4180 quoting,
//! [`super::csv`]); the frame grid grows frame by frame after
//! [`Limits::check_samples`].

use std::borrow::Cow;

use super::csv;
use super::grid::MarkerGrid;
use super::optitrack::{length_scale, match_names, positive_rate, read_xyz};
use super::order::{At, FrameOrder};
use super::{ImportError, Limits, ParsedSession, check_usable};
use trackerr_core::Vec3;
use trackerr_core::tool::Tool;

/// Parses a Vicon Nexus CSV export against `tool` within the default
/// [`Limits`].
pub fn parse(bytes: &[u8], tool: &Tool) -> Result<ParsedSession, ImportError> {
    parse_with(bytes, tool, &Limits::default())
}

/// [`parse`] within `limits`: each frame is checked against
/// [`Limits::check_samples`] before the grid grows by it.
pub fn parse_with(bytes: &[u8], tool: &Tool, limits: &Limits) -> Result<ParsedSession, ImportError> {
    let mut lines = csv::Lines::new(bytes);
    let mut cells = Vec::new();
    find_trajectories(&mut lines, &mut cells)?;
    let mut next = |what: &str| {
        lines
            .next()
            .ok_or_else(|| ImportError::malformed("header", format!("the Trajectories section ends before its {what}")))
    };
    let (rate_row, line) = next("rate line")?;
    let (names_row, names_line) = next("names row")?;
    let (frame_row, frame_line) = next("Frame,Sub Frame,… row")?;
    let (units_row, units_line) = next("units row")?;
    csv::split(line, rate_row, &mut cells)?;
    let rate = positive_rate(&cells[0], rate_row, 0)?;
    let mut names = Vec::new();
    csv::split(names_line, names_row, &mut names)?;
    let mut coords = Vec::new();
    csv::split(frame_line, frame_row, &mut coords)?;
    let mut units = Vec::new();
    csv::split(units_line, units_row, &mut units)?;
    let ok =
        coords.len() >= 2 && coords[0].eq_ignore_ascii_case(b"Frame") && coords[1].eq_ignore_ascii_case(b"Sub Frame");
    if !ok {
        return Err(ImportError::malformed(
            format!("row {frame_row}"),
            "expected Frame,Sub Frame,X,Y,Z,… (the Trajectories section: its name, rate, names, \
             Frame,Sub Frame,…, units, data)",
        ));
    }
    let width = coords.len();
    let markers = groups(&names, names_row, &coords, frame_row)?;
    let labels: Vec<String> = markers.iter().map(|m| m.name.clone()).collect();
    let (columns, ignored_labels) = match_names(&labels, tool, &format!("row {names_row}"))?;
    // picked[i]: the file columns (0-based) and their scales of tool marker i.
    let mut picked: Vec<Option<([usize; 3], [f64; 3])>> = Vec::with_capacity(columns.len());
    for c in &columns {
        picked.push(match c {
            None => None,
            Some(k) => {
                let m = &markers[*k];
                let mut scale = [1.0; 3];
                for (s, &col) in scale.iter_mut().zip(&m.columns) {
                    let unit = String::from_utf8_lossy(units.get(col).map(|c| &**c).unwrap_or(b"")).into_owned();
                    *s = length_scale(&unit).ok_or_else(|| {
                        ImportError::unusable(
                            format!("row {units_row}, column {}", col + 1),
                            format!("unit {unit:?} of marker {:?}: expected mm, cm or m", m.name),
                        )
                    })?;
                }
                Some((m.columns, scale))
            }
        });
    }
    let n = tool.markers.len();
    let mut frames = MarkerGrid::new(n);
    let mut order = FrameOrder::new();
    let mut buf: Vec<Option<Vec3>> = vec![None; n];
    let mut first_frame = None;
    let mut previous = units_row;
    for (row, line) in lines {
        // Lines skips blank lines: a gap in the line numbers is one, the end of the section.
        if row != previous + 1 {
            break;
        }
        previous = row;
        csv::split(line, row, &mut cells)?;
        if is_section_name(&cells) {
            break;
        }
        if cells.len() != width {
            return Err(csv::ragged(row, cells.len(), width));
        }
        let frame = csv::frame_number(&cells[0], row)?;
        sub_frame_zero(&cells[1], row)?;
        let first = *first_frame.get_or_insert(frame);
        let t = (i128::from(frame) - i128::from(first)) as f64 / rate;
        if !t.is_finite() {
            return Err(ImportError::unusable(
                format!("row {row}, column frame"),
                format!("frame {frame} at {rate} Hz is out of range"),
            ));
        }
        for (slot, p) in buf.iter_mut().zip(&picked) {
            *slot = match p {
                Some((cols, scale)) => read_xyz(&cells, *cols, *scale, row)?,
                None => None,
            };
        }
        order.next(Some(frame), t, At::Row(row))?;
        limits.check_samples(frames.len() + 1, n)?;
        frames.push(t, buf.iter().copied());
    }
    check_usable(&frames)?;
    Ok(ParsedSession::Markers {
        tracker_rms_mm: Vec::new(),
        frame_rate_hz: Some(rate),
        frames,
        marker_ids: tool.markers.iter().map(|m| m.id.clone()).collect(),
        ignored_labels,
    })
}

/// Skips to the line after the `Trajectories` section name. The first line
/// must be a section name (400 naming it otherwise); no `Trajectories`
/// section → 400 naming the body.
fn find_trajectories<'a>(lines: &mut csv::Lines<'a>, cells: &mut Vec<Cow<'a, [u8]>>) -> Result<(), ImportError> {
    let mut first = true;
    for (row, line) in lines.by_ref() {
        // Lines of other sections are not ours to judge: one we cannot split is skipped.
        let named = csv::split(line, row, cells).is_ok() && is_section_name(cells);
        if first && !named {
            return Err(ImportError::malformed(
                format!("row {row}"),
                "not a Vicon Nexus CSV export: the first line must be a section name (Devices, Trajectories…)",
            ));
        }
        first = false;
        if named && cells[0].eq_ignore_ascii_case(b"Trajectories") {
            return Ok(());
        }
    }
    let why = if first { "empty body: expected a Vicon Nexus CSV export" } else { "no Trajectories section" };
    Err(ImportError::malformed("body", why))
}

/// A line holding a section name: one non-empty cell, not a number, first;
/// the rest empty.
fn is_section_name(cells: &[Cow<'_, [u8]>]) -> bool {
    let Some((first, rest)) = cells.split_first() else { return false };
    let number = std::str::from_utf8(first).ok().is_some_and(|s| s.parse::<f64>().is_ok());
    !first.is_empty() && !number && rest.iter().all(|c| c.is_empty())
}

/// A sub frame cell: an integer (400 otherwise), 0 (422 otherwise).
fn sub_frame_zero(cell: &[u8], row: usize) -> Result<(), ImportError> {
    let field = || format!("row {row}, column Sub Frame");
    match std::str::from_utf8(cell).ok().and_then(|s| s.parse::<i64>().ok()) {
        Some(0) => Ok(()),
        Some(k) => Err(ImportError::unusable(
            field(),
            format!("sub frame {k}: trajectories are sampled once per frame, at sub frame 0 (a device-rate row?)"),
        )),
        None => Err(ImportError::malformed(
            field(),
            format!("{:?} is not an integer sub frame", String::from_utf8_lossy(cell)),
        )),
    }
}

/// A named marker and its X, Y, Z columns.
struct Group {
    name: String,
    /// 0-based.
    columns: [usize; 3],
}

/// The markers of the names row (`names`, line `names_row`) over the
/// columns of `coords` (line `coords_row`).
fn groups(
    names: &[Cow<'_, [u8]>],
    names_row: usize,
    coords: &[Cow<'_, [u8]>],
    coords_row: usize,
) -> Result<Vec<Group>, ImportError> {
    let width = coords.len();
    let starts: Vec<usize> = (2..names.len()).filter(|c| !names[*c].is_empty()).collect();
    if let Some(&c) = starts.iter().find(|c| **c >= width) {
        return Err(ImportError::malformed(
            format!("row {names_row}, column {}", c + 1),
            "a name past the last column of the Frame,Sub Frame,… row",
        ));
    }
    let before = starts.first().copied().unwrap_or(width);
    if let Some(c) = (2..before).find(|c| !coords[*c].is_empty()) {
        return Err(ImportError::malformed(
            format!("row {coords_row}, column {}", c + 1),
            "a column before the first marker name",
        ));
    }
    let mut out = Vec::with_capacity(starts.len());
    for (k, &start) in starts.iter().enumerate() {
        let end = starts.get(k + 1).copied().unwrap_or(width);
        let name = String::from_utf8_lossy(&names[start]).into_owned();
        let mut columns = [0; 3];
        for (axis, slot) in ["X", "Y", "Z"].iter().zip(&mut columns) {
            let mut found = (start..end).filter(|c| coords[*c].eq_ignore_ascii_case(axis.as_bytes()));
            match (found.next(), found.next()) {
                (Some(c), None) => *slot = c,
                _ => {
                    return Err(ImportError::malformed(
                        format!("row {names_row}, column {}", start + 1),
                        format!(
                            "marker {name:?} needs exactly one X, Y and Z column (it has columns {}–{})",
                            start + 1,
                            end
                        ),
                    ));
                }
            }
        }
        out.push(Group { name, columns });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::optitrack::tests::{Recording, assert_matches, check};
    use crate::import::test_support::tool;
    use proptest::prelude::*;

    /// How [`write`] lays the file out.
    #[derive(Clone)]
    struct Style {
        /// `mm`, `cm` or `m`.
        units: &'static str,
        crlf: bool,
        /// A `Devices` section first.
        devices: bool,
        /// A `Model Outputs` section after (no blank line between).
        after: bool,
        /// Names quoted.
        quoted: bool,
        /// Names written as `Pointer:<label>`.
        prefix: bool,
        /// Two trailing empty columns.
        trailing: bool,
    }

    impl Default for Style {
        fn default() -> Self {
            Self {
                units: "mm",
                crlf: false,
                devices: false,
                after: false,
                quoted: false,
                prefix: true,
                trailing: false,
            }
        }
    }

    /// A Nexus-style export of `rec`.
    fn write(rec: &Recording, style: &Style) -> String {
        let div = match style.units {
            "m" => 1000.0,
            "cm" => 10.0,
            _ => 1.0,
        };
        let nl = if style.crlf { "\r\n" } else { "\n" };
        let tail = if style.trailing { ",," } else { "" };
        let mut out = String::new();
        if style.devices {
            out += &format!("Devices{nl}1000{nl},,Force Plate 1 - Force,,,{nl}Frame,Sub Frame,Fx,Fy,Fz{nl},,N,N,N{nl}");
            for j in 0..rec.frames.len().min(3) {
                for s in 0..10 {
                    out += &format!("{},{s},0.5,-1,9.81{nl}", rec.first_frame + j as i64);
                }
            }
            out += nl;
        }
        out += &format!("Trajectories{nl}{}{nl}", rec.rate_hz);
        let name = |l: &str| {
            let n = if style.prefix { format!("Pointer:{l}") } else { l.to_string() };
            if style.quoted { format!("\"{n}\"") } else { n }
        };
        let names: Vec<String> = rec.labels.iter().map(|l| format!("{},,", name(l))).collect();
        out += &format!(",,{}{tail}{nl}", names.join(","));
        out += &format!("Frame,Sub Frame{}{tail}{nl}", ",X,Y,Z".repeat(rec.labels.len()));
        out += &format!(",{}{tail}{nl}", format!(",{u},{u},{u}", u = style.units).repeat(rec.labels.len()));
        for (j, f) in rec.frames.iter().enumerate() {
            out += &format!("{},0", rec.first_frame + j as i64);
            for p in f {
                match p {
                    Some(p) => p.iter().for_each(|v| out += &format!(",{}", v / div)),
                    None => out += ",,,",
                }
            }
            out += tail;
            out += nl;
        }
        if style.after {
            out += &format!(
                "Model Outputs{nl}100{nl},,Pointer:Angle,,{nl}Frame,Sub Frame,X,Y,Z{nl},,deg,deg,deg{nl}7,0,1,2,3{nl}"
            );
        }
        out
    }

    fn err(body: &str) -> ImportError {
        parse(body.as_bytes(), &tool(&["A", "B", "C"])).unwrap_err()
    }

    fn small() -> String {
        write(&Recording::synth(&["A", "B"], 3, 0), &Style::default())
    }

    #[test]
    fn round_trips_with_occlusions_in_every_style() {
        let t = tool(&["A", "B", "C"]);
        let rec = Recording::synth(&["B", "X", "A"], 40, 7);
        for units in ["mm", "cm", "m"] {
            for (crlf, devices, after, quoted, prefix, trailing) in [
                (false, false, false, false, true, false),
                (true, true, true, true, false, true),
                (false, true, false, false, true, true),
            ] {
                let style = Style { units, crlf, devices, after, quoted, prefix, trailing };
                let body = write(&rec, &style);
                let s = parse(body.as_bytes(), &t).unwrap_or_else(|e| panic!("{units} {crlf} {devices}: {e}\n{body}"));
                check(&s, &t);
                assert_matches(&s, &rec, &t, 1e-9);
                let ParsedSession::Markers { frame_rate_hz, ignored_labels, frames, .. } = &s else { panic!() };
                let frames = &frames.to_frames();
                assert_eq!(*frame_rate_hz, Some(100.0));
                assert_eq!(ignored_labels, &[if prefix { "Pointer:X" } else { "X" }]);
                assert_eq!(frames.times[1], 0.01, "(frame - first frame) / rate");
            }
        }
    }

    #[test]
    fn gaps_in_frames_are_gaps_in_time_and_each_column_has_its_unit() {
        let body = "\r\n\r\nTrajectories\r\n50\r\n,,S:A,,,S:B,,,\r\nFrame,Sub Frame,X,Y,Z,X,Y,Z\r\n,,m,m,m,mm,cm,mm\r\n\
                    10,0,1,2,3,4,5,6\r\n13,0,,,,7,8,9\r\n\r\n14,0,1,2,3,4,5,6\r\n";
        let t = tool(&["A", "B", "C"]);
        let s = parse(body.as_bytes(), &t).unwrap();
        check(&s, &t);
        let ParsedSession::Markers { frames, frame_rate_hz, .. } = s else { panic!() };
        let frames = frames.to_frames();
        assert_eq!(frame_rate_hz, Some(50.0));
        assert_eq!(frames.times, [0.0, 0.06], "the blank line ends the section");
        assert_eq!(frames.frame(0).0[..2], [Vec3::new(1000.0, 2000.0, 3000.0), Vec3::new(4.0, 50.0, 6.0)]);
        assert_eq!(frames.frame(1).1, [false, true, false]);
    }

    #[test]
    fn derived_columns_of_a_name_are_skipped() {
        let body = "Trajectories\n100\n,,A,,,,,,B,,\nFrame,Sub Frame,X,Y,Z,X',Y',Z',X,Y,Z\n,,mm,mm,mm,mm/s,mm/s,mm/s,mm,mm,mm\n\
                    1,0,1,2,3,9,9,9,4,5,6\n";
        let t = tool(&["A", "B", "C"]);
        let ParsedSession::Markers { frames, .. } = parse(body.as_bytes(), &t).unwrap() else { panic!() };
        let frames = frames.to_frames();
        assert_eq!(frames.frame(0).0[..2], [Vec3::new(1.0, 2.0, 3.0), Vec3::new(4.0, 5.0, 6.0)]);
    }

    #[test]
    fn refusals_name_status_and_field() {
        let ok = small();
        assert!(parse(ok.as_bytes(), &tool(&["A", "B", "C"])).is_ok());
        // Rows: 1 Trajectories, 2 rate, 3 names, 4 Frame, 5 units, 6.. data.
        let data = ok.find("\n7,").unwrap() + 1;
        let row6 = |s: &str| format!("{}{s}\n", &ok[..data]);
        let cases: Vec<(String, u16, &str)> = vec![
            (String::new(), 400, "body"),
            ("\n\n".into(), 400, "body"),
            ("frame,time,A_x\n0,0,1\n".into(), 400, "row 1"),
            ("Devices\n100\n".into(), 400, "body"),
            (ok[..ok.find("Frame").unwrap()].to_string(), 400, "header"),
            (ok.replace("\n100\n", "\nfast\n"), 400, "row 2, column 1"),
            (ok.replace("\n100\n", "\n-100\n"), 422, "row 2, column 1"),
            (ok.replace("Sub Frame", "Time"), 400, "row 4"),
            (ok.replace(",,Pointer:A", ",,,Pointer:A"), 400, "row 4, column 3"),
            (ok.replace("X,Y,Z,X,Y,Z", "X,Y,Z,X,Y,Y"), 400, "row 3, column 6"),
            (ok.replace(",,Pointer:A", ",,Pointer:A,,,,,,Pointer:Q"), 400, "row 3, column 9"),
            (ok.replace(",,Pointer:A,,,Pointer:B", ",,P:Q,,,P:R"), 422, "row 3"),
            (ok.replace(",,Pointer:A,,,Pointer:B", ",,P:A,,,Q:A"), 422, "row 3"),
            (ok.replace(",,mm,mm,mm,mm", ",,mm,mm,in,mm"), 422, "row 5, column 5"),
            (ok.replace(",,mm,mm,mm,mm", ",,mm,,mm,mm"), 422, "row 5, column 4"),
            (row6("7,0,1,2,3,4,5"), 422, "row 6"),
            (row6("7,0,1,2,x,4,5,6"), 400, "row 6, column 5"),
            (row6("7,0,1,2,3,4,5,inf"), 422, "row 6, column 8"),
            (row6("7,0,1,,3,4,5,6"), 422, "row 6, column 4"),
            (row6("seven,0,1,2,3,4,5,6"), 400, "row 6, column frame"),
            (row6("7,x,1,2,3,4,5,6"), 400, "row 6, column Sub Frame"),
            (row6("7,1,1,2,3,4,5,6"), 422, "row 6, column Sub Frame"),
            (format!("{ok}8,0,1,2,3,4,5,6\n"), 422, "row 9, column frame"),
            (row6("7,0,,,,,,"), 422, "frames"),
            (row6("7,0,\"1,2,3,4,5,6"), 400, "row 6"),
        ];
        for (body, status, field) in cases {
            let e = err(&body);
            assert_eq!((e.status(), e.field.as_str()), (status, field), "{e}\n{body}");
        }
        // Extreme frame numbers: no overflow, finite times.
        let t = tool(&["A", "B", "C"]);
        let s = parse(row6("-9223372036854775808,0,1,2,3,4,5,6\n9223372036854775807,0,1,2,3,4,5,6").as_bytes(), &t)
            .unwrap();
        check(&s, &t);
        let e = err(&ok.replace("\n100\n", "\n1e-320\n"));
        assert_eq!((e.status(), e.field.as_str()), (422, "row 7, column frame"));
        let e = parse_with(ok.as_bytes(), &tool(&["A", "B", "C"]), &Limits { max_samples: 6 }).unwrap_err();
        assert_eq!((e.status(), e.field.as_str()), (413, "frames"));
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let t = tool(&["A", "B", "C"]);
            if let Ok(s) = parse(&bytes, &t) {
                check(&s, &t);
            }
        }

        #[test]
        fn mutated_files_never_panic(
            edits in proptest::collection::vec((any::<usize>(), any::<u8>(), 0u8..3), 1..6),
            style in 0usize..3,
        ) {
            let t = tool(&["A", "B", "C"]);
            let rec = Recording::synth(&["B", "X", "A"], 6, 4);
            let styles = [
                Style::default(),
                Style { units: "m", crlf: true, devices: true, after: true, quoted: true, prefix: false, trailing: true },
                Style { units: "cm", devices: true, ..Style::default() },
            ];
            let mut bytes = write(&rec, &styles[style]).into_bytes();
            for (at, byte, op) in edits {
                let n = bytes.len();
                match op {
                    0 if n > 0 => bytes[at % n] = byte,
                    1 => bytes.truncate(at % (n + 1)),
                    _ => bytes.insert(at % (n + 1), byte),
                }
            }
            if let Ok(s) = parse(&bytes, &t) {
                check(&s, &t);
            }
        }
    }
}
