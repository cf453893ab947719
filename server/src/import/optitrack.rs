//! `optitrack`: OptiTrack Motive CSV exports, format 1.2x (Motive 2 and 3).
//!
//! # Layout
//!
//! What this reader relies on, from OptiTrack's Motive documentation ("Data
//! Export: CSV", the current pages and the older wiki) and from public
//! readers of the format (rOpenSci pathviewr's `read_motive_csv`, a
//! plain-Python reader of formats 1.2 and 1.21, and loaders of 1.23–1.25
//! exports):
//!
//! 1. One line of key/value pairs: `Format Version,1.23,Take Name,…,Capture
//!    Frame Rate,120.000000,Export Frame Rate,120.000000,…,Rotation Type,
//!    Quaternion,Length Units,Millimeters,Coordinate Space,Global`. Keys sit
//!    in odd cells, their values right after; values may be empty
//!    (`Take Notes,,`).
//! 2. Usually a blank line.
//! 3. Rows describing the columns, one cell per column, the row's name in
//!    its second cell (some tools write it in the first): `Type` (`Rigid
//!    Body`, `Rigid Body Marker`, `Marker`, `Bone`, `Bone Marker`…), `Name`
//!    (`Tool`, `Tool:Marker1`, `Unlabeled 1000`…), `ID`, from later 1.2x
//!    versions `Parent`, and a row without a name giving the quantity of each
//!    column (`Rotation`, `Position`, `Mean Marker Error`, `Marker
//!    Quality`…).
//! 4. `Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,…`: the axis of each column (empty
//!    under error and quality columns). Some exports have a `TimeCode`
//!    column third; it has no type and is skipped like every column not read.
//! 5. One row per frame: the frame number, the time in seconds, the values;
//!    an occluded marker has empty cells.
//!
//! `Type`, `Name` and the quantity row are required (400 naming the `Frame`
//! row otherwise), `ID` and `Parent` optional; any other header row, or one
//! twice, is 400 naming it. Columns are found by what the header rows say of
//! each one, never by position, so rigid-body columns, quality columns, bones and time codes
//! anywhere in the file are skipped.
//!
//! # Decisions
//!
//! - **Which columns are markers.** Only columns of `Type` `Marker` with
//!   quantity `Position` and axes `X`, `Y`, `Z` in that order. These are the
//!   reconstructed 3D positions of the markers, labelled (`Tool:Marker1`) or
//!   not (`Unlabeled 1000`). `Rigid Body Marker` and `Bone Marker` columns are
//!   not read: Motive's documentation calls them marker constraints, the
//!   positions where the solved asset expects its markers (they keep the last
//!   solved place through occlusions). They are fitted values, and an error
//!   model built from them would leave out the tracker's own marker error. A
//!   file with no `Marker` columns is 422 naming the `Type` row, saying why.
//! - **Names.** A name is matched to the tool's marker ids exactly first,
//!   then by the part after its last `:` (`Tool:Marker1` → `Marker1`). An
//!   exact match takes precedence. Two names that would name the same
//!   tool marker (`Tool:Marker1` and `Other:Marker1`, or `Marker1` and
//!   `Tool:Marker1`) are refused, 422 naming the `Name` row, instead of one
//!   being picked. `Marker` names that match no tool marker, unlabelled
//!   markers included, are listed in `ignored_labels`; other column types are
//!   not labels of measured markers and are not listed.
//! - **Units.** `Length Units` is required: `Millimeters` as is,
//!   `Centimeters` × 10, `Meters` × 1000; anything else, or no `Length
//!   Units`, is 422 (a wrong guess would scale the whole session).
//! - **Version.** `Format Version` must be 1.2 or 1.2x; other versions are
//!   422 (1.1 and earlier have another layout).
//! - **Times and rate.** Times are the `Time (Seconds)` column; frame numbers
//!   and times strictly increase ([`super::order`]). `frame_rate_hz` is
//!   `Export Frame Rate` (none when the key is absent; not a positive number
//!   is 400 or 422 naming the cell).
//! - **Cells.** A marker with all three cells empty was not seen; one or two
//!   empty is 422. Text that is not a number is 400 and NaN/inf 422, both
//!   naming `row R, column C` (1-based file line and column). Data rows must
//!   have as many cells as the `Frame,Time (Seconds),…` row (422 otherwise).
//!
//! Parsed in one pass over the byte slice (CRLF or LF, RFC 4180 quoting,
//! [`super::csv`]); the frame grid grows frame by frame after
//! [`Limits::check_samples`].

use std::borrow::Cow;

use super::csv;
use super::grid::MarkerGrid;
use super::order::{At, FrameOrder};
use super::{ImportError, Limits, ParsedSession, check_usable, match_labels};
use trackerr_core::Vec3;
use trackerr_core::tool::Tool;

/// Parses an OptiTrack Motive CSV export against `tool` within the default
/// [`Limits`].
pub fn parse(bytes: &[u8], tool: &Tool) -> Result<ParsedSession, ImportError> {
    parse_with(bytes, tool, &Limits::default())
}

/// [`parse`] within `limits`: each frame is checked against
/// [`Limits::check_samples`] before the grid grows by it.
pub fn parse_with(bytes: &[u8], tool: &Tool, limits: &Limits) -> Result<ParsedSession, ImportError> {
    let mut lines = csv::Lines::new(bytes);
    let info = Info::read(&mut lines)?;
    let header = Header::read(&mut lines)?;
    let triples = header.marker_triples()?;
    let names: Vec<String> = triples.iter().map(|t| t.name.clone()).collect();
    let (columns, ignored_labels) = match_names(&names, tool, &format!("row {}", header.name_row))?;
    // picked[i]: the file columns (0-based) of tool marker i.
    let picked: Vec<Option<[usize; 3]>> = columns.iter().map(|c| c.map(|k| triples[k].columns)).collect();
    let width = header.width;
    let n = tool.markers.len();
    let mut frames = MarkerGrid::new(n);
    let mut order = FrameOrder::new();
    let mut buf: Vec<Option<Vec3>> = vec![None; n];
    let mut cells = Vec::with_capacity(width);
    let scale = [info.scale; 3];
    for (row, line) in lines {
        csv::split(line, row, &mut cells)?;
        if cells.len() != width {
            return Err(csv::ragged(row, cells.len(), width));
        }
        let frame = csv::frame_number(&cells[0], row)?;
        let t = csv::finite(&cells[1], row, "time")?;
        for (slot, cols) in buf.iter_mut().zip(&picked) {
            *slot = match cols {
                Some(cols) => read_xyz(&cells, *cols, scale, row)?,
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
        frame_rate_hz: info.frame_rate_hz,
        frames,
        marker_ids: tool.markers.iter().map(|m| m.id.clone()).collect(),
        ignored_labels,
    })
}

/// What the first line says.
struct Info {
    /// Millimetres per unit of the file.
    scale: f64,
    /// `Export Frame Rate`.
    frame_rate_hz: Option<f64>,
}

impl Info {
    /// Reads the key/value line (the first non-blank line).
    fn read(lines: &mut csv::Lines<'_>) -> Result<Self, ImportError> {
        let (row, line) = lines
            .next()
            .ok_or_else(|| ImportError::malformed("body", "empty body: expected an OptiTrack Motive CSV export"))?;
        let mut cells = Vec::new();
        csv::split(line, row, &mut cells)?;
        if !cells.first().is_some_and(|c| c.eq_ignore_ascii_case(b"Format Version")) {
            return Err(ImportError::malformed(
                format!("row {row}"),
                "not an OptiTrack Motive CSV export: the first line must start with Format Version \
                 (export with Header Information on)",
            ));
        }
        // (key, value, 0-based column of the value)
        let value = |key: &str| {
            (0..cells.len())
                .step_by(2)
                .find(|k| cells[*k].eq_ignore_ascii_case(key.as_bytes()))
                .map(|k| (cells.get(k + 1).map(|c| &**c).unwrap_or(b""), k + 1))
        };
        let (version, at) = value("Format Version").unwrap_or((b"", 1));
        if !is_version_1_2x(version) {
            return Err(ImportError::unusable(
                format!("row {row}, column {}", at + 1),
                format!(
                    "Format Version {:?} is not supported: export as format 1.2x (Motive 2 and 3)",
                    String::from_utf8_lossy(version)
                ),
            ));
        }
        let scale = match value("Length Units") {
            None => {
                return Err(ImportError::unusable(
                    format!("row {row}"),
                    "no Length Units on the first line: the units of the positions are unknown",
                ));
            }
            Some((units, at)) => length_scale(&String::from_utf8_lossy(units)).ok_or_else(|| {
                ImportError::unusable(
                    format!("row {row}, column {}", at + 1),
                    format!(
                        "Length Units {:?}: expected Millimeters, Centimeters or Meters",
                        String::from_utf8_lossy(units)
                    ),
                )
            })?,
        };
        let frame_rate_hz = match value("Export Frame Rate") {
            None => None,
            Some((rate, at)) => Some(positive_rate(rate, row, at)?),
        };
        Ok(Self { scale, frame_rate_hz })
    }
}

/// `1.2` or `1.2` followed by digits (`1.21`, `1.23`, `1.25`).
fn is_version_1_2x(v: &[u8]) -> bool {
    v.strip_prefix(b"1.2").is_some_and(|rest| rest.iter().all(u8::is_ascii_digit))
}

/// A frame rate cell (0-based column `at`): a positive finite number; 400
/// when it is no number, 422 when it is not positive and finite.
pub(crate) fn positive_rate(cell: &[u8], row: usize, at: usize) -> Result<f64, ImportError> {
    let column = (at + 1).to_string();
    let rate = csv::finite(cell, row, &column)?;
    if rate > 0.0 {
        Ok(rate)
    } else {
        Err(ImportError::unusable(
            format!("row {row}, column {column}"),
            format!("frame rate {rate}: must be a positive number of Hz"),
        ))
    }
}

/// A header row: its line number and cells.
type Row<'a> = (usize, Vec<Cow<'a, [u8]>>);

/// The rows between the first line and the data.
struct Header<'a> {
    /// `Type` row: (line number, cells).
    types: Row<'a>,
    /// Line number of the `Name` row.
    name_row: usize,
    /// `Name` row cells.
    names: Vec<Cow<'a, [u8]>>,
    /// The row of quantities (`Position`, `Rotation`…).
    quantities: Vec<Cow<'a, [u8]>>,
    /// `Frame,Time (Seconds),X,Y,Z,…`: (line number, cells).
    axes: Row<'a>,
    /// Cells of every data row.
    width: usize,
}

/// The header row kinds, in file order.
const ROWS: [&str; 5] = ["Type", "Name", "ID", "Parent", ""];

impl<'a> Header<'a> {
    /// Reads the header rows up to and including `Frame,Time (Seconds),…`.
    fn read(lines: &mut csv::Lines<'a>) -> Result<Self, ImportError> {
        let mut found: [Option<Row<'a>>; 5] = Default::default();
        let axes = loop {
            let Some((row, line)) = lines.next() else {
                return Err(ImportError::malformed(
                    "header",
                    "no Frame,Time (Seconds),… row: expected the Type, Name, ID and Position rows, then \
                     Frame,Time (Seconds),X,Y,Z,…",
                ));
            };
            let mut cells = Vec::new();
            csv::split(line, row, &mut cells)?;
            if cells[0].eq_ignore_ascii_case(b"Frame") {
                break (row, cells);
            }
            let tag: &[u8] = if cells[0].is_empty() { cells.get(1).map(|c| &**c).unwrap_or(b"") } else { &cells[0] };
            let kind = ROWS.iter().position(|r| tag.eq_ignore_ascii_case(r.as_bytes())).ok_or_else(|| {
                ImportError::malformed(
                    format!("row {row}"),
                    format!(
                        "unexpected header row {:?}: expected Type, Name, ID, Parent, the Position/Rotation row, then \
                         Frame,Time (Seconds),…",
                        String::from_utf8_lossy(tag)
                    ),
                )
            })?;
            if found[kind].is_some() {
                let what = if ROWS[kind].is_empty() { "Position/Rotation" } else { ROWS[kind] };
                return Err(ImportError::malformed(format!("row {row}"), format!("a second {what} row")));
            }
            found[kind] = Some((row, cells));
        };
        let (axes_row, axis_cells) = &axes;
        if !axis_cells.get(1).is_some_and(|c| c.len() >= 4 && c[..4].eq_ignore_ascii_case(b"Time")) {
            return Err(ImportError::malformed(
                format!("row {axes_row}, column 2"),
                "expected Time (Seconds) after Frame",
            ));
        }
        let [types, names, _, _, quantities] = found;
        let missing = |what: &str| {
            ImportError::malformed(format!("row {axes_row}"), format!("no {what} row before Frame,Time (Seconds),…"))
        };
        let types = types.ok_or_else(|| missing("Type"))?;
        let (name_row, names) = names.ok_or_else(|| missing("Name"))?;
        let (_, quantities) = quantities.ok_or_else(|| missing("Position/Rotation"))?;
        let width = axis_cells.len();
        Ok(Self { types, name_row, names, quantities, width, axes })
    }

    /// The `Marker` position triples, in file order.
    fn marker_triples(&self) -> Result<Vec<Triple>, ImportError> {
        let cell =
            |cells: &[Cow<'_, [u8]>], c: usize| -> Vec<u8> { cells.get(c).map(|c| c.to_vec()).unwrap_or_default() };
        let is = |cells: &[Cow<'_, [u8]>], c: usize, what: &str| {
            cells.get(c).is_some_and(|v| v.eq_ignore_ascii_case(what.as_bytes()))
        };
        let (type_row, types) = &self.types;
        let (axes_row, axes) = &self.axes;
        let mut triples = Vec::new();
        let mut constraints = 0;
        let mut c = 2;
        while c < self.width {
            if is(types, c, "Rigid Body Marker") || is(types, c, "Bone Marker") {
                constraints += 1;
            }
            if !(is(types, c, "Marker") && is(&self.quantities, c, "Position")) {
                c += 1;
                continue;
            }
            let name = cell(&self.names, c);
            if name.is_empty() {
                return Err(ImportError::malformed(
                    format!("row {}, column {}", self.name_row, c + 1),
                    "a Marker column without a name",
                ));
            }
            for (k, axis) in ["X", "Y", "Z"].iter().enumerate() {
                let at = c + k;
                let same = at < self.width
                    && is(types, at, "Marker")
                    && is(&self.quantities, at, "Position")
                    && cell(&self.names, at) == name;
                if !same || !is(axes, at, axis) {
                    return Err(ImportError::malformed(
                        format!("row {axes_row}, column {}", at + 1),
                        format!(
                            "marker {:?}: expected its Position {axis} column here (X, Y, Z in order)",
                            String::from_utf8_lossy(&name)
                        ),
                    ));
                }
            }
            triples.push(Triple { name: String::from_utf8_lossy(&name).into_owned(), columns: [c, c + 1, c + 2] });
            c += 3;
        }
        if triples.is_empty() {
            let why = if constraints > 0 {
                " (the Rigid Body Marker and Bone Marker columns are Motive's solved marker constraints, \
                 not measured markers, and are not read)"
            } else {
                ""
            };
            return Err(ImportError::unusable(
                format!("row {type_row}"),
                format!("no Marker position columns: export with the Markers option on{why}"),
            ));
        }
        Ok(triples)
    }
}

/// One marker's three position columns.
struct Triple {
    /// As in the `Name` row.
    name: String,
    /// 0-based X, Y, Z columns.
    columns: [usize; 3],
}

/// Millimetres per unit of a length unit name (OptiTrack's `Millimeters`,
/// `Centimeters`, `Meters`, Vicon's `mm`…; case-insensitive, British
/// spellings too); `None` for anything else.
pub(crate) fn length_scale(units: &str) -> Option<f64> {
    match units.trim().to_ascii_lowercase().as_str() {
        "mm" | "millimeters" | "millimetres" => Some(1.0),
        "cm" | "centimeters" | "centimetres" => Some(10.0),
        "m" | "meters" | "metres" => Some(1000.0),
        _ => None,
    }
}

/// Matches motion-capture marker names to the tool's marker ids (OptiTrack,
/// Vicon): a name matches a tool id exactly, or else by the part after its
/// last `:` (`Subject:Marker1` → `Marker1`). Two names for one tool marker
/// are 422 naming `field`, as is no name matching any marker (the listing of
/// [`match_labels`]). Returns, per tool marker, the index of its name, and
/// the names that match none (in file order).
pub(crate) fn match_names(
    names: &[String],
    tool: &Tool,
    field: &str,
) -> Result<(Vec<Option<usize>>, Vec<String>), ImportError> {
    let key = |name: &str| -> String {
        if tool.index_of(name).is_some() {
            return name.to_string();
        }
        match name.rsplit_once(':') {
            Some((_, suffix)) if tool.index_of(suffix).is_some() => suffix.to_string(),
            _ => name.to_string(),
        }
    };
    let keys: Vec<String> = names.iter().map(|n| key(n)).collect();
    let mut owner: Vec<Option<usize>> = vec![None; tool.markers.len()];
    for (k, key) in keys.iter().enumerate() {
        if let Some(i) = tool.index_of(key) {
            if let Some(j) = owner[i] {
                return Err(ImportError::unusable(
                    field,
                    format!(
                        "{:?} and {:?} both name marker {:?} of tool {:?} (names match exactly, or by the part \
                         after the last ':'); rename or remove one",
                        names[j], names[k], tool.markers[i].id, tool.name
                    ),
                ));
            }
            owner[i] = Some(k);
        }
    }
    match_labels(&keys, tool, field)
}

/// Reads a marker's three cells (0-based `columns` of `cells`, row `row`),
/// each times its millimetres per unit: all empty → not seen (`None`); one
/// or two empty → 422; text that is not a number → 400, NaN/inf or a value
/// out of range once scaled → 422; each naming `row R, column C` (1-based).
pub(crate) fn read_xyz(
    cells: &[Cow<'_, [u8]>],
    columns: [usize; 3],
    scale: [f64; 3],
    row: usize,
) -> Result<Option<Vec3>, ImportError> {
    let c = columns.map(|k| cells.get(k).map(|c| &**c).unwrap_or(b""));
    match c.iter().filter(|c| c.is_empty()).count() {
        3 => Ok(None),
        0 => {
            let mut v = [0.0; 3];
            for k in 0..3 {
                let column = (columns[k] + 1).to_string();
                let x = csv::finite(c[k], row, &column)? * scale[k];
                if !x.is_finite() {
                    return Err(ImportError::unusable(
                        format!("row {row}, column {column}"),
                        "out of range once converted to millimetres",
                    ));
                }
                v[k] = x;
            }
            Ok(Some(Vec3::new(v[0], v[1], v[2])))
        }
        _ => {
            let k = c.iter().position(|c| c.is_empty()).unwrap_or(0);
            Err(ImportError::unusable(
                format!("row {row}, column {}", columns[k] + 1),
                "a marker needs all three coordinates or none (empty = not seen)",
            ))
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::import::ImportErrorKind;
    use crate::import::test_support::tool;
    use proptest::prelude::*;

    /// A synthesized recording: per frame, per label, a position in mm.
    pub(crate) struct Recording {
        pub labels: Vec<String>,
        pub first_frame: i64,
        pub rate_hz: f64,
        pub frames: Vec<Vec<Option<[f64; 3]>>>,
    }

    impl Recording {
        /// `labels` moving on small circles, `frames` frames at 100 Hz from
        /// frame 7, each label occluded every `occlude`-th frame (shifted
        /// per label).
        pub(crate) fn synth(labels: &[&str], frames: usize, occlude: usize) -> Self {
            let frames = (0..frames)
                .map(|j| {
                    (0..labels.len())
                        .map(|k| {
                            if occlude > 0 && (j + k) % occlude == 0 {
                                return None;
                            }
                            let a = j as f64 * 0.1 + k as f64;
                            Some([100.0 * k as f64 + 5.0 * a.cos(), -50.0 + 5.0 * a.sin(), 1500.25 + 0.125 * j as f64])
                        })
                        .collect()
                })
                .collect();
            Self { labels: labels.iter().map(|s| s.to_string()).collect(), first_frame: 7, rate_hz: 100.0, frames }
        }

        pub(crate) fn time(&self, j: usize) -> f64 {
            j as f64 / self.rate_hz
        }
    }

    /// How [`write`] lays the file out.
    #[derive(Clone)]
    pub(crate) struct Style {
        /// `Millimeters`, `Centimeters` or `Meters`.
        pub units: &'static str,
        pub crlf: bool,
        /// A rigid body (rotation, position, mean error) first and
        /// a `Rigid Body Marker` triple plus quality column per label.
        pub rigid_body: bool,
        /// A `Parent` row (later 1.2x).
        pub parent: bool,
        /// The `Name` row cells quoted.
        pub quoted: bool,
        /// Labels written as `Tool:<label>`.
        pub prefix: bool,
    }

    impl Default for Style {
        fn default() -> Self {
            Self { units: "Millimeters", crlf: false, rigid_body: false, parent: false, quoted: false, prefix: false }
        }
    }

    /// A Motive 1.23-style export of `rec`.
    pub(crate) fn write(rec: &Recording, style: &Style) -> String {
        let div = match style.units {
            "Meters" => 1000.0,
            "Centimeters" => 10.0,
            _ => 1.0,
        };
        // Per column: (type, name, quantity, axis).
        let mut cols: Vec<(&str, String, &str, &str)> = Vec::new();
        if style.rigid_body {
            for a in ["X", "Y", "Z", "W"] {
                cols.push(("Rigid Body", "Tool".into(), "Rotation", a));
            }
            for a in ["X", "Y", "Z"] {
                cols.push(("Rigid Body", "Tool".into(), "Position", a));
            }
            cols.push(("Rigid Body", "Tool".into(), "Mean Marker Error", ""));
        }
        let name = |l: &str| if style.prefix { format!("Tool:{l}") } else { l.to_string() };
        for l in &rec.labels {
            if style.rigid_body {
                for a in ["X", "Y", "Z"] {
                    cols.push(("Rigid Body Marker", name(l), "Position", a));
                }
                cols.push(("Rigid Body Marker", name(l), "Marker Quality", ""));
            }
            for a in ["X", "Y", "Z"] {
                cols.push(("Marker", name(l), "Position", a));
            }
        }
        let nl = if style.crlf { "\r\n" } else { "\n" };
        let mut out = format!(
            "Format Version,1.23,Take Name,Take 1,Take Notes,,Capture Frame Rate,{r:.6},Export Frame Rate,{r:.6},\
             Capture Start Time,2024-01-01 10.00.00.000 AM,Total Frames in Take,{n},Total Exported Frames,{n},\
             Rotation Type,Quaternion,Length Units,{u},Coordinate Space,Global{nl}{nl}",
            r = rec.rate_hz,
            n = rec.frames.len(),
            u = style.units,
        );
        let row = |first: &str, cells: Vec<String>| format!(",{first},{}{nl}", cells.join(","));
        out += &row("Type", cols.iter().map(|c| c.0.to_string()).collect());
        let q = |s: &str| if style.quoted { format!("\"{s}\"") } else { s.to_string() };
        out += &row("Name", cols.iter().map(|c| q(&c.1)).collect());
        out += &row("ID", (0..cols.len()).map(|k| format!("\"1:{}\"", k / 3)).collect());
        if style.parent {
            out += &row(
                "Parent",
                cols.iter().map(|c| if c.0 == "Rigid Body" { String::new() } else { "Tool".into() }).collect(),
            );
        }
        out += &row("", cols.iter().map(|c| c.2.to_string()).collect());
        out += &format!("Frame,Time (Seconds),{}{nl}", cols.iter().map(|c| c.3).collect::<Vec<_>>().join(","));
        for (j, f) in rec.frames.iter().enumerate() {
            let mut cells = vec![(rec.first_frame + j as i64).to_string(), format!("{:.6}", rec.time(j))];
            let mut m = 0;
            let mut k = 0;
            while k < cols.len() {
                let (ty, _, quantity, _) = &cols[k];
                if *ty == "Marker" {
                    match f[m] {
                        Some(p) => cells.extend(p.iter().map(|v| format!("{}", v / div))),
                        None => cells.extend(["".into(), "".into(), "".into()]),
                    }
                    m += 1;
                    k += 3;
                } else {
                    cells.push(if *quantity == "Rotation" && cols[k].3 == "W" { "1".into() } else { "0.5".into() });
                    k += 1;
                }
            }
            out += &cells.join(",");
            out += nl;
        }
        out
    }

    /// A successful parse is self-consistent.
    pub(crate) fn check(s: &ParsedSession, tool: &Tool) {
        let ParsedSession::Markers { frames, marker_ids, frame_rate_hz, .. } = s else { panic!("not markers") };
        let frames = frames.to_frames();
        assert!(!frames.is_empty());
        assert_eq!(frames.n_markers, tool.markers.len());
        assert_eq!(marker_ids.len(), frames.n_markers);
        assert_eq!(frames.positions.len(), frames.len() * frames.n_markers);
        assert_eq!(frames.seen.len(), frames.positions.len());
        assert!(frames.seen.iter().any(|s| *s));
        assert!(frames.times.iter().all(|t| t.is_finite()));
        assert!(frames.times.windows(2).all(|w| w[0] < w[1]));
        assert!(frames.positions.iter().all(|p| p.iter().all(|c| c.is_finite())));
        assert!(frame_rate_hz.is_none_or(|r| r.is_finite() && r > 0.0));
    }

    /// The parse of `body` equals `rec` (labels = tool ids) within `tol` mm.
    pub(crate) fn assert_matches(s: &ParsedSession, rec: &Recording, tool: &Tool, tol: f64) {
        let ParsedSession::Markers { frames, .. } = s else { panic!() };
        let frames = frames.to_frames();
        assert_eq!(frames.len(), rec.frames.len());
        for (j, f) in rec.frames.iter().enumerate() {
            assert!((frames.times[j] - rec.time(j)).abs() < 1e-6, "frame {j}: {} vs {}", frames.times[j], rec.time(j));
            let (p, seen) = frames.frame(j);
            for (k, label) in rec.labels.iter().enumerate() {
                let Some(i) = tool.index_of(label) else { continue };
                assert_eq!(seen[i], f[k].is_some(), "frame {j} marker {label}");
                if let Some(want) = f[k] {
                    let d = (p[i] - Vec3::from(want)).norm();
                    assert!(d <= tol, "frame {j} marker {label}: {:?} vs {want:?}", p[i]);
                }
            }
        }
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
        for units in ["Millimeters", "Centimeters", "Meters"] {
            for (crlf, rigid_body, parent, quoted, prefix) in
                [(false, false, false, false, false), (true, true, true, true, true), (false, true, false, false, true)]
            {
                let style = Style { units, crlf, rigid_body, parent, quoted, prefix };
                let body = write(&rec, &style);
                let s = parse(body.as_bytes(), &t).unwrap_or_else(|e| panic!("{units} {crlf} {rigid_body}: {e}"));
                check(&s, &t);
                // Printed with up to 17 digits, divided and multiplied back.
                assert_matches(&s, &rec, &t, 1e-9);
                let ParsedSession::Markers { frame_rate_hz, marker_ids, ignored_labels, .. } = &s else { panic!() };
                assert_eq!(*frame_rate_hz, Some(100.0));
                assert_eq!(marker_ids, &["A", "B", "C"]);
                let x = if prefix { "Tool:X" } else { "X" };
                assert_eq!(ignored_labels, &[x], "rigid-body marker columns are not labels");
            }
        }
    }

    #[test]
    fn units_are_converted_exactly_where_exact() {
        let t = tool(&["A", "B", "C"]);
        let head = "Format Version,1.21,Length Units,Meters,Export Frame Rate,240\n\
                    ,Type,Marker,Marker,Marker\n,Name,A,A,A\n,,Position,Position,Position\nFrame,Time (Seconds),X,Y,Z\n";
        let s = parse(format!("{head}0,0,0.5,-0.25,2\n").as_bytes(), &t).unwrap();
        let ParsedSession::Markers { frames, frame_rate_hz, .. } = s else { panic!() };
        let frames = frames.to_frames();
        assert_eq!(frames.positions[0], Vec3::new(500.0, -250.0, 2000.0));
        assert_eq!(frame_rate_hz, Some(240.0));
        let cm = head.replace("Meters", "Centimeters");
        let ParsedSession::Markers { frames, .. } = parse(format!("{cm}0,0,0.5,-0.25,2\n").as_bytes(), &t).unwrap()
        else {
            panic!()
        };
        let frames = frames.to_frames();
        assert_eq!(frames.positions[0], Vec3::new(5.0, -2.5, 20.0));
    }

    #[test]
    fn time_code_column_and_name_in_first_cell() {
        // A TimeCode third column, and header-row names in the first cell.
        let body = "Format Version,1.24,Length Units,Millimeters\n\nType,,,Marker,Marker,Marker\n\
                    Name,,,Tool:B,Tool:B,Tool:B\nID,,,1,1,1\n,,,Position,Position,Position\n\
                    Frame,Time (Seconds),TimeCode,X,Y,Z\n5,0.5,10:00:00:01,1,2,3\n6,0.6,10:00:00:02,,,\n";
        let t = tool(&["A", "B", "C"]);
        let s = parse(body.as_bytes(), &t).unwrap();
        check(&s, &t);
        let ParsedSession::Markers { frames, frame_rate_hz, .. } = s else { panic!() };
        let frames = frames.to_frames();
        assert_eq!(frame_rate_hz, None);
        assert_eq!(frames.times, [0.5, 0.6]);
        let z = Vec3::zeros();
        assert_eq!(frames.frame(0), (&[z, Vec3::new(1.0, 2.0, 3.0), z][..], &[false, true, false][..]));
        assert_eq!(frames.frame(1).1, [false, false, false]);
    }

    #[test]
    fn names_match_exactly_then_after_the_last_colon() {
        let t = tool(&["A", "Tool:B", "C"]);
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let (cols, ignored) = match_names(&names(&["x:y:A", "Tool:B", "B", "Q"]), &t, "f").unwrap();
        assert_eq!(cols, [Some(0), Some(1), None]);
        assert_eq!(ignored, ["B", "Q"]);
        let e = match_names(&names(&["S1:A", "S2:A"]), &t, "row 4").unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 4"));
        assert!(e.message.contains(r#""S1:A" and "S2:A" both name marker "A""#), "{}", e.message);
        let e = match_names(&names(&["A", "Tool:A"]), &t, "row 4").unwrap_err();
        assert_eq!(e.kind, ImportErrorKind::Unusable);
        let e = match_names(&names(&["Unlabeled 1000"]), &t, "row 4").unwrap_err();
        assert!(e.message.contains("labels found: \"Unlabeled 1000\""), "{}", e.message);
    }

    #[test]
    fn refusals_name_status_and_field() {
        let ok = small();
        assert!(parse(ok.as_bytes(), &tool(&["A", "B", "C"])).is_ok());
        // Rows: 1 info, 3 Type, 4 Name, 5 ID, 6 Position, 7 Frame, 8.. data.
        let data = ok.find("\n7,").unwrap() + 1;
        let row8 = |s: &str| format!("{}{s}\n", &ok[..data]);
        let cases: Vec<(String, u16, &str)> = vec![
            (String::new(), 400, "body"),
            ("frame,time,A_x\n".into(), 400, "row 1"),
            (ok.replace("1.23", "1.1"), 422, "row 1, column 2"),
            (ok.replace("Length Units,Millimeters,", ""), 422, "row 1"),
            (ok.replace("Millimeters", "Inches"), 422, "row 1, column 20"),
            (ok.replace("Export Frame Rate,100.000000", "Export Frame Rate,x"), 400, "row 1, column 10"),
            (ok.replace("Export Frame Rate,100.000000", "Export Frame Rate,0"), 422, "row 1, column 10"),
            (ok.replace(",Name,", ",Label,"), 400, "row 4"),
            (ok.replace(",ID,", ",Type,"), 400, "row 5"),
            (ok.replace(",Name,", ",,"), 400, "row 6"),
            (ok.replace("Frame,Time (Seconds)", "Frame,Seconds"), 400, "row 7, column 2"),
            (ok[..ok.find("Frame,").unwrap()].to_string(), 400, "header"),
            (ok.replacen(",Name,A,A,A,", ",Name,A,A,Q,", 1), 400, "row 7, column 5"),
            (ok.replace("X,Y,Z,X,Y,Z", "X,Z,Y,X,Y,Z"), 400, "row 7, column 4"),
            (ok.replace(",Name,A,A,A", ",Name,,,"), 400, "row 4, column 3"),
            (ok.replace("Marker", "Rigid Body Marker"), 422, "row 3"),
            (ok.replace(",A,A,A,B,B,B", ",P,P,P,Q,Q,Q"), 422, "row 4"),
            (ok.replace(",A,A,A,B,B,B", ",S:A,S:A,S:A,T:A,T:A,T:A"), 422, "row 4"),
            (row8("7,0,1,2,3,4,5"), 422, "row 8"),
            (row8("7,0,1,2,3,4,5,6,7"), 422, "row 8"),
            (row8("7,0,1,2,x,4,5,6"), 400, "row 8, column 5"),
            (row8("7,0,1,2,3,4,5,NaN"), 422, "row 8, column 8"),
            (row8("7,0,1,,3,4,5,6"), 422, "row 8, column 4"),
            (row8("7.5,0,1,2,3,4,5,6"), 400, "row 8, column frame"),
            (row8("7,zero,1,2,3,4,5,6"), 400, "row 8, column time"),
            (format!("{ok}8,0.5,1,2,3,4,5,6\n"), 422, "row 11, column frame"),
            (format!("{ok}20,0.001,1,2,3,4,5,6\n"), 422, "row 11, column time"),
            (row8("7,0,,,,,,"), 422, "frames"),
            (row8("7,0,1,2,\"3,4,5,6"), 400, "row 8"),
        ];
        for (body, status, field) in cases {
            let e = err(&body);
            assert_eq!((e.status(), e.field.as_str()), (status, field), "{e}\n{body}");
        }
        // Metres: a finite value that overflows once scaled.
        let big = ok.replace("Millimeters", "Meters");
        let data = big.find("\n7,").unwrap() + 1;
        let e = err(&format!("{}7,0,1e308,2,3,4,5,6\n", &big[..data]));
        assert_eq!((e.status(), e.field.as_str()), (422, "row 8, column 3"));
        let e = parse_with(ok.as_bytes(), &tool(&["A", "B", "C"]), &Limits { max_samples: 6 }).unwrap_err();
        assert_eq!((e.status(), e.field.as_str()), (413, "frames"));
    }

    #[test]
    fn rigid_body_markers_alone_say_why() {
        let e = err(&small().replace("Marker", "Rigid Body Marker"));
        assert!(e.message.contains("marker constraints"), "{}", e.message);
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
            let styles = [Style::default(), Style { crlf: true, rigid_body: true, parent: true, quoted: true, prefix: true, units: "Meters" }, Style { units: "Centimeters", ..Style::default() }];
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
