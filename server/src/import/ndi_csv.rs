//! `ndi-csv`: the CSV that NDI's Combined API (CAPI) sample application
//! writes while tracking Polaris / Vega / Spectra tools, and NDI Track
//! exports as far as they keep its cell layout.
//!
//! # Layout
//!
//! The first line is a header; the importer checks its first fifteen names
//! (case-insensitive): `#Tools,ToolInfo,Frame#,PortHandle,Face#,
//! TransformStatus,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error` and `Markers` or `#Markers`.
//! What follows them varies between writers (`State,Tx,Ty,Tz` once, or
//! `Marker0.Status,Tx,Ty,Tz` … for every marker of every tool of the first
//! row) and is not read: the rows describe themselves.
//!
//! Each row starts with its tool count, then holds for each tool a block of
//! 14 cells, `ToolInfo, Frame#, PortHandle, Face#, TransformStatus, Q0, Qx,
//! Qy, Qz, Tx, Ty, Tz, Error, Markers`, followed by `Markers` groups of four
//! cells `State, Tx, Ty, Tz`. So the tool count may change from row to row
//! (a tool plugged in mid-recording), and a tool may be absent from some rows.
//! Empty cells after the last block are allowed (spreadsheets pad rows); any
//! other cell there, or a row too short for its counts, is 422 naming the row.
//! Lines end in `\n` or `\r\n`; cells may be quoted (RFC 4180, [`super::csv`]).
//!
//! * `ToolInfo` identifies the tool: the CAPI sample writes `<tool id>
//!   s/n:<serial number>` (e.g. `8700340 s/n:34801403`), other writers may
//!   write e.g. `8700340-34801403`; the importer treats it as an opaque label.
//! * `PortHandle` is the CAPI port handle, written `Port:<n>` by the sample.
//!   A tool of the file is one (`ToolInfo`, `PortHandle`) pair, compared
//!   exactly.
//! * `Frame#` counts tracker frames of the tool's type (passive, active and
//!   active-wireless tools each have their own counter, so tools of one row
//!   may carry different numbers). `Face#` is not read.
//! * `TransformStatus` is `Enabled` (CAPI's name for error code 0) or `OK`
//!   when the pose is valid; `Missing` is followed by eight empty cells (no
//!   pose, no error); any other status (`PartiallyOutOfVolume`,
//!   `OutOfVolume`, `TooFewMarkers`, `Disabled`, …) may carry numbers.
//! * `Q0 Qx Qy Qz` is the rotation quaternion, scalar first, and `Tx Ty Tz`
//!   the translation in mm, of the tool-to-tracker transform
//!   `x = R(q)·p + T`, `R(q)` the usual (Hamilton) rotation matrix.
//! * `Error` is the RMS fit error of the tool's markers the tracker reports, mm.
//! * Each marker has a state (`OK`, `Missing` with empty coordinates,
//!   `OutOfVolume`, `PossiblePhantom`, `Saturated`, `SaturatedOutOfVolume`)
//!   and its position in tracker coordinates, mm.
//!
//! # What this relies on
//!
//! No specification of the export is public, and no public recording was
//! found. The layout above is that of the CSV writer of NDI's CAPI sample
//! application (its `writeCSV` and `toolDataToCSV`, and the status names of
//! its `TransformStatus` and `MarkerStatus`), as vendored in public
//! repositories: the fixed header line, `"<id> s/n:<serial>"`, `Port:<n>`,
//! `Missing,,,,,,,,`, `Enabled` for a valid pose, empty coordinates for a
//! `Missing` marker. NDI Track's own export could not be checked; it is
//! accepted as far as it keeps this cell layout (a `ToolInfo` such as
//! `8700340-34801403` and the status `OK` are). The quaternion convention
//! (scalar first, `R(q)` as below, `T` the translation) is that of
//! `ndiTransformToMatrixd` in ndicapi, the NDI interface library that PLUS
//! and scikit-surgerynditracker build on. The 60 Hz default is the tracking
//! rate of the Polaris Vega and Spectra.
//!
//! # Decisions
//!
//! * **Which tool.** A file with one tool needs no choice. With several,
//!   `ndi_tool=` names one by its `ToolInfo`, its `PortHandle` cell, or that
//!   cell without the `Port:` prefix (so `ndi_tool=2` picks `Port:2`), all
//!   case-insensitive; a missing choice, one naming no tool or several tools
//!   → 422 naming `ndi_tool` and listing the tools found. Only the chosen
//!   tool's cells are read as numbers; the other tools' blocks are only
//!   measured (their `#Tools` and `Markers` counts). At most [`MAX_TOOLS`]
//!   distinct tools per file.
//! * **Markers or poses.** When the chosen tool has marker groups in some
//!   row, the upload is a marker session against the `tool` (required):
//!   marker k of the file is the tool's k-th marker, and the counts must
//!   match (422 naming the first row with markers), unless `columns` selects
//!   the tool's markers from the file's (0-based here; each below the file's
//!   marker count and used once, else 422 naming `columns`; the unused file
//!   markers are listed in `ignored_labels` as `#k`, 1-based like `columns=`).
//!   A row whose nonzero marker count differs from the first one is 422; a
//!   row with no marker group (as written for a missing tool) has none seen.
//!   When the chosen tool never has marker groups, the upload is a pose
//!   session from the quaternion and translation: `|q|` must be 1 within
//!   [`QUATERNION_TOLERANCE`] (422 naming the row), then `q / |q|` gives the
//!   rotation; the last matrix rows are `0 0 0 1`. `columns` with a pose
//!   session → 422.
//! * **Seen.** A frame whose status is not `OK`/`Enabled` is not seen: a pose
//!   session leaves it out, a marker session keeps it with no marker seen.
//!   In a valid frame, a marker is seen when its state is `OK` (any other
//!   state, `OutOfVolume` included, is not). Cells that are read must be
//!   numbers (400 naming row and column, e.g. `row 12, column Qx` or `row 12,
//!   column Marker2.Ty`: markers are numbered from 0 as in the CAPI header),
//!   finite (422) where they are used, and may be empty where they are not.
//! * **Times.** `time = (Frame# − F₀) / rate`, F₀ the chosen tool's frame
//!   number in its first row (kept or not, so that a pose and a marker
//!   session of one file share times), rate `options.frame_rate_hz` or
//!   [`DEFAULT_FRAME_RATE_HZ`]; `frame_rate_hz` of the result is the rate
//!   used. Frame numbers of the chosen tool's rows (Missing ones included)
//!   must strictly increase ([`super::order::FrameOrder`], 422 naming the row).
//! * **Tracker RMS.** `tracker_rms_mm` holds one value per kept frame: the
//!   row's `Error` (finite, not negative) for a valid frame, NaN for a frame
//!   kept in a marker session whose status is not valid (the tracker reported
//!   no error for it; JSON writes NaN as `null`). Pose sessions keep valid
//!   frames only, so all their values are numbers.
//! * **Memory.** Two passes over the body: the first measures every row and
//!   lists the tools (bounded by [`MAX_TOOLS`]); the second reads the chosen
//!   tool and grows the frames one at a time after [`Limits::check_samples`].

use std::borrow::Cow;

use super::csv;
use super::grid::MarkerGrid;
use super::order::{At, FrameOrder};
use super::{ImportError, Limits, Options, POSE_SAMPLES, ParsedSession, check_usable, listing, require_tool};
use trackerr_core::Vec3;
#[cfg(test)]
use trackerr_core::frames::MarkerFrames;
use trackerr_core::frames::PoseFrames;
use trackerr_core::geometry::{Mat3, Rigid};
use trackerr_core::tool::Tool;

/// Frame rate used for the times when the upload gives none: the tracking
/// rate of the NDI Polaris Vega and Spectra, Hz.
pub const DEFAULT_FRAME_RATE_HZ: f64 = 60.0;

/// Largest accepted `| |q| − 1 |` of a pose quaternion: quaternions exported
/// with four decimals are off by about 1e-4.
pub const QUATERNION_TOLERANCE: f64 = 1e-3;

/// Most distinct tools (`ToolInfo`, `PortHandle` pairs) one file may hold.
pub const MAX_TOOLS: usize = 256;

/// The header names checked, after which `Markers` or `#Markers` follows.
const HEADER: [&str; 14] = [
    "#Tools",
    "ToolInfo",
    "Frame#",
    "PortHandle",
    "Face#",
    "TransformStatus",
    "Q0",
    "Qx",
    "Qy",
    "Qz",
    "Tx",
    "Ty",
    "Tz",
    "Error",
];

/// Cells of a tool block before its marker groups.
const TOOL_CELLS: usize = 14;
/// Cells of one marker group.
const MARKER_CELLS: usize = 4;
/// Offsets within a tool block.
const INFO: usize = 0;
const FRAME: usize = 1;
const PORT: usize = 2;
const STATUS: usize = 4;
const POSE: usize = 5;
const MARKERS: usize = 13;
/// Names of the eight pose cells (from offset [`POSE`]).
const POSE_NAMES: [&str; 8] = ["Q0", "Qx", "Qy", "Qz", "Tx", "Ty", "Tz", "Error"];
/// Names of a marker group's coordinate cells.
const AXES: [&str; 3] = ["Tx", "Ty", "Tz"];

/// One tool block of a row: where it starts and how many marker groups follow.
#[derive(Debug, Clone, Copy)]
struct Block {
    /// Index of its `ToolInfo` cell.
    at: usize,
    /// Its marker count.
    markers: usize,
}

/// A tool of the file.
#[derive(Debug)]
struct FileTool {
    /// `ToolInfo` as written.
    info: Vec<u8>,
    /// `PortHandle` as written.
    port: Vec<u8>,
    /// The first (count, row) where it has marker groups.
    markers: Option<(usize, usize)>,
}

impl FileTool {
    fn label(&self) -> String {
        format!("{} ({})", String::from_utf8_lossy(&self.info), String::from_utf8_lossy(&self.port))
    }

    fn is(&self, cells: &[Cow<'_, [u8]>], b: Block) -> bool {
        *cells[b.at + INFO] == *self.info && *cells[b.at + PORT] == *self.port
    }

    fn named(&self, name: &str) -> bool {
        let port = String::from_utf8_lossy(&self.port);
        let bare = port.get(..5).filter(|p| p.eq_ignore_ascii_case("port:")).map(|_| port[5..].trim());
        String::from_utf8_lossy(&self.info).eq_ignore_ascii_case(name)
            || port.eq_ignore_ascii_case(name)
            || bare.is_some_and(|b| b.eq_ignore_ascii_case(name))
    }
}

/// Parses an NDI CSV export: a marker session against `tool` when the chosen
/// tool has marker columns, else a pose session (module docs).
pub fn parse_with(
    bytes: &[u8],
    tool: Option<&Tool>,
    options: &Options,
    limits: &Limits,
) -> Result<ParsedSession, ImportError> {
    let rate = options.frame_rate_hz.unwrap_or(DEFAULT_FRAME_RATE_HZ);
    if !(rate.is_finite() && rate > 0.0) {
        return Err(ImportError::unusable("frame_rate_hz", format!("frame rate {rate} must be a positive number")));
    }
    let tools = scan(bytes)?;
    let chosen = choose(&tools, options.ndi_tool.as_deref())?;
    let reader = Reader { bytes, file_tool: &tools[chosen], rate, limits };
    match tools[chosen].markers {
        None => {
            if options.columns.is_some() {
                return Err(ImportError::unusable(
                    "columns",
                    format!(
                        "columns= selects marker columns, but tool {} has none in this file (a pose session)",
                        tools[chosen].label()
                    ),
                ));
            }
            reader.poses()
        }
        Some((count, row)) => {
            let tool = require_tool(tool)?;
            let columns = columns(options.columns.as_deref(), tool, count, row)?;
            reader.markers(tool, count, &columns)
        }
    }
}

/// The header, checked.
fn header(bytes: &[u8]) -> Result<csv::Lines<'_>, ImportError> {
    let (lines, names) = csv::header(bytes)?;
    let ok = names.len() > HEADER.len()
        && names.iter().zip(HEADER).all(|(n, e)| n.eq_ignore_ascii_case(e))
        && ["Markers", "#Markers"].iter().any(|m| names[HEADER.len()].eq_ignore_ascii_case(m));
    if ok {
        Ok(lines)
    } else {
        Err(ImportError::malformed(
            "row 1",
            format!(
                "header missing or wrong: expected an NDI CSV header starting {},Markers; got {}",
                HEADER.join(","),
                names.join(",")
            ),
        ))
    }
}

/// A count cell (`#Tools`, `Markers`): a non-negative integer, else 400.
fn count(cell: &[u8], row: usize, column: &str) -> Result<usize, ImportError> {
    std::str::from_utf8(cell).ok().and_then(|s| s.parse::<usize>().ok()).ok_or_else(|| {
        ImportError::malformed(
            format!("row {row}, column {column}"),
            format!("{:?} is not a count (a non-negative integer)", String::from_utf8_lossy(cell)),
        )
    })
}

/// The tool blocks of a row, into `out`; a row too short for its counts or
/// with text after its last block → 422 naming the row.
fn layout(cells: &[Cow<'_, [u8]>], row: usize, out: &mut Vec<Block>) -> Result<(), ImportError> {
    out.clear();
    let tools = count(&cells[0], row, "#Tools")?;
    let mut at = 1;
    for k in 0..tools {
        let short = |need: usize| {
            ImportError::unusable(
                format!("row {row}"),
                format!(
                    "ragged row: {} cells, but tool {} of its {tools} needs {need} (14 cells from ToolInfo to \
                     Markers, then State,Tx,Ty,Tz per marker)",
                    cells.len(),
                    k + 1
                ),
            )
        };
        if cells.len() < at + TOOL_CELLS {
            return Err(short(at + TOOL_CELLS));
        }
        let markers = count(&cells[at + MARKERS], row, "Markers")?;
        let end = markers
            .checked_mul(MARKER_CELLS)
            .and_then(|m| m.checked_add(at + TOOL_CELLS))
            .ok_or_else(|| short(usize::MAX))?;
        if cells.len() < end {
            return Err(short(end));
        }
        out.push(Block { at, markers });
        at = end;
    }
    if let Some(k) = cells[at..].iter().position(|c| !c.is_empty()) {
        return Err(ImportError::unusable(
            format!("row {row}"),
            format!(
                "ragged row: cell {} holds {:?} after the row's {tools} tool blocks (only empty cells may follow)",
                at + k + 1,
                String::from_utf8_lossy(&cells[at + k])
            ),
        ));
    }
    Ok(())
}

/// First pass: every row measured, the tools of the file in order of first
/// appearance.
fn scan(bytes: &[u8]) -> Result<Vec<FileTool>, ImportError> {
    let lines = header(bytes)?;
    let mut tools: Vec<FileTool> = Vec::new();
    let mut cells = Vec::new();
    let mut blocks = Vec::new();
    for (row, line) in lines {
        csv::split(line, row, &mut cells)?;
        layout(&cells, row, &mut blocks)?;
        for &b in &blocks {
            let k = match tools.iter().position(|t| t.is(&cells, b)) {
                Some(k) => k,
                None if tools.len() == MAX_TOOLS => {
                    return Err(ImportError::unusable(
                        format!("row {row}"),
                        format!("more than {MAX_TOOLS} distinct tools (ToolInfo, PortHandle) in one file"),
                    ));
                }
                None => {
                    tools.push(FileTool {
                        info: cells[b.at + INFO].to_vec(),
                        port: cells[b.at + PORT].to_vec(),
                        markers: None,
                    });
                    tools.len() - 1
                }
            };
            if b.markers > 0 && tools[k].markers.is_none() {
                tools[k].markers = Some((b.markers, row));
            }
        }
    }
    if tools.is_empty() {
        return Err(ImportError::unusable("frames", "no usable frame: no row of the file holds a tool"));
    }
    Ok(tools)
}

/// The index of the tool `ndi_tool` names, or of the only tool.
fn choose(tools: &[FileTool], ndi_tool: Option<&str>) -> Result<usize, ImportError> {
    let found = || {
        let labels: Vec<String> = tools.iter().map(FileTool::label).collect();
        listing(labels.iter().map(String::as_str))
    };
    match ndi_tool.map(str::trim) {
        None if tools.len() == 1 => Ok(0),
        None => Err(ImportError::unusable(
            "ndi_tool",
            format!(
                "the file holds {} tools: choose one with ndi_tool= (its ToolInfo or PortHandle); tools found: {}",
                tools.len(),
                found()
            ),
        )),
        Some(name) => {
            let mut matches = tools.iter().enumerate().filter(|(_, t)| t.named(name)).map(|(k, _)| k);
            match (matches.next(), matches.next()) {
                (Some(k), None) => Ok(k),
                (None, _) => Err(ImportError::unusable(
                    "ndi_tool",
                    format!("{name:?} names no tool of the file (by ToolInfo or PortHandle); tools found: {}", found()),
                )),
                (Some(_), Some(_)) => Err(ImportError::unusable(
                    "ndi_tool",
                    format!(
                        "{name:?} names several tools of the file; give the other of ToolInfo or PortHandle; tools \
                         found: {}",
                        found()
                    ),
                )),
            }
        }
    }
}

/// For each tool marker, the file marker (0-based) it is taken from.
fn columns(given: Option<&[usize]>, tool: &Tool, count: usize, row: usize) -> Result<Vec<usize>, ImportError> {
    let n = tool.markers.len();
    let Some(columns) = given else {
        if count != n {
            return Err(ImportError::unusable(
                format!("row {row}, column Markers"),
                format!(
                    "the file has {count} markers for this tool and tool {:?} has {n}: marker k of the file is the \
                     tool's k-th marker, so the counts must match; to take the tool's markers from other file \
                     markers, give their 1-based file numbers in tool order with columns=",
                    tool.name
                ),
            ));
        }
        return Ok((0..n).collect());
    };
    super::check_columns(columns, tool, count)?;
    Ok(columns.to_vec())
}

/// A cell that is used: a finite number (400 / 422 naming the column, whose
/// name is built only on error).
fn used(cell: &[u8], row: usize, column: impl FnOnce() -> String) -> Result<f64, ImportError> {
    csv::finite(cell, row, "").or_else(|_| csv::finite(cell, row, &column()))
}

/// A cell that is not used: empty or a number (NaN and ±inf included), else
/// 400 naming the column.
fn unused(cell: &[u8], row: usize, column: impl FnOnce() -> String) -> Result<(), ImportError> {
    if cell.is_empty() {
        return Ok(());
    }
    match used(cell, row, column) {
        Err(e) if e.kind == super::ImportErrorKind::Malformed => Err(e),
        _ => Ok(()),
    }
}

/// Whether a `TransformStatus` is a valid pose.
fn valid(status: &[u8]) -> bool {
    status.eq_ignore_ascii_case(b"OK") || status.eq_ignore_ascii_case(b"Enabled")
}

/// The rotation of quaternion `q` (scalar first), checked for unit length
/// within [`QUATERNION_TOLERANCE`] and normalised.
pub fn rotation_of_quaternion(q: [f64; 4]) -> Result<Mat3, String> {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let off = (norm - 1.0).abs();
    if off.is_nan() || off > QUATERNION_TOLERANCE {
        return Err(format!(
            "quaternion Q0 Qx Qy Qz has length {norm}: a rotation needs unit length within {QUATERNION_TOLERANCE}"
        ));
    }
    Ok(trackerr_core::geometry::rotation_of_unit_quaternion(q.map(|v| v / norm)))
}

/// One row of the chosen tool, its frame header read.
struct ToolRow {
    row: usize,
    block: Block,
    time: f64,
    /// The eight pose cells (`Q0` … `Error`) when the status is valid.
    pose: Option<[f64; 8]>,
}

/// Second pass over the chosen tool's rows.
struct Reader<'a> {
    bytes: &'a [u8],
    file_tool: &'a FileTool,
    rate: f64,
    limits: &'a Limits,
}

impl Reader<'_> {
    /// Calls `each` on every row of the chosen tool with its cells, after
    /// the frame-order rule and the pose cells are checked.
    fn rows(
        &self,
        mut each: impl FnMut(&ToolRow, &[Cow<'_, [u8]>]) -> Result<(), ImportError>,
    ) -> Result<(), ImportError> {
        let lines = header(self.bytes)?;
        let (mut cells, mut blocks) = (Vec::new(), Vec::new());
        let mut order = FrameOrder::new();
        let mut first: Option<i64> = None;
        for (row, line) in lines {
            csv::split(line, row, &mut cells)?;
            layout(&cells, row, &mut blocks)?;
            let mut mine = blocks.iter().filter(|b| self.file_tool.is(&cells, **b));
            let Some(&block) = mine.next() else { continue };
            if mine.next().is_some() {
                return Err(ImportError::unusable(
                    format!("row {row}"),
                    format!("tool {} appears twice in the row", self.file_tool.label()),
                ));
            }
            let at = block.at;
            let frame = csv::frame_number(&cells[at + FRAME], row)?;
            let f0 = *first.get_or_insert(frame);
            let time = (i128::from(frame) - i128::from(f0)) as f64 / self.rate;
            order.next(Some(frame), time, At::Row(row))?;
            let ok = valid(&cells[at + STATUS]);
            let mut v = [0.0; 8];
            for (k, name) in POSE_NAMES.iter().enumerate() {
                let cell = &cells[at + POSE + k];
                if ok {
                    v[k] = used(cell, row, || name.to_string())?;
                } else {
                    unused(cell, row, || name.to_string())?;
                }
            }
            if ok && v[7] < 0.0 {
                return Err(ImportError::unusable(
                    format!("row {row}, column Error"),
                    format!("RMS error {} mm is negative", v[7]),
                ));
            }
            each(&ToolRow { row, block, time, pose: ok.then_some(v) }, &cells)?;
        }
        Ok(())
    }

    /// A pose session: the valid frames of the chosen tool.
    fn poses(&self) -> Result<ParsedSession, ImportError> {
        let capacity = self.limits.reserve_frames(csv::line_estimate(self.bytes), POSE_SAMPLES);
        let mut frames = PoseFrames { times: Vec::with_capacity(capacity), poses: Vec::with_capacity(capacity) };
        let mut rms = Vec::with_capacity(capacity);
        self.rows(|r, _| {
            let Some(v) = r.pose else { return Ok(()) };
            let rotation = rotation_of_quaternion([v[0], v[1], v[2], v[3]])
                .map_err(|why| ImportError::unusable(format!("row {}", r.row), why))?;
            self.limits.check_samples(frames.times.len() + 1, POSE_SAMPLES)?;
            frames.times.push(r.time);
            frames.poses.push(Rigid { rotation, translation: Vec3::new(v[4], v[5], v[6]) });
            rms.push(v[7]);
            Ok(())
        })?;
        if frames.poses.is_empty() {
            return Err(ImportError::unusable(
                "frames",
                format!("no usable frame: tool {} has no valid pose (status OK)", self.file_tool.label()),
            ));
        }
        let last_rows = vec![[0.0, 0.0, 0.0, 1.0]; frames.poses.len()];
        Ok(ParsedSession::Poses { frame_rate_hz: Some(self.rate), frames, last_rows, tracker_rms_mm: rms })
    }

    /// A marker session: every row of the chosen tool, tool marker `i` from
    /// file marker `columns[i]` of the `count` the tool has in the file.
    fn markers(&self, tool: &Tool, count: usize, columns: &[usize]) -> Result<ParsedSession, ImportError> {
        let n = tool.markers.len();
        let mut frames = MarkerGrid::new(n);
        let capacity = self.limits.reserve_frames(csv::line_estimate(self.bytes), n);
        let mut rms = Vec::with_capacity(capacity);
        let mut file: Vec<Option<Vec3>> = vec![None; count];
        let first_row = self.file_tool.markers.map_or(0, |(_, row)| row);
        self.rows(|r, cells| {
            let (row, m) = (r.row, r.block.markers);
            if m != 0 && m != count {
                return Err(ImportError::unusable(
                    format!("row {row}, column Markers"),
                    format!(
                        "tool {} has {m} markers here and {count} in row {first_row}: a tool's marker count may not \
                         change (0 = no marker data)",
                        self.file_tool.label()
                    ),
                ));
            }
            file.fill(None);
            for (k, slot) in file.iter_mut().enumerate().take(m) {
                let at = r.block.at + TOOL_CELLS + MARKER_CELLS * k;
                let seen = r.pose.is_some() && cells[at].eq_ignore_ascii_case(b"OK");
                let mut p = [0.0; 3];
                for (axis, (v, name)) in p.iter_mut().zip(AXES).enumerate() {
                    let cell = &cells[at + 1 + axis];
                    let column = || format!("Marker{k}.{name}");
                    if seen {
                        *v = used(cell, row, column)?;
                    } else {
                        unused(cell, row, column)?;
                    }
                }
                *slot = seen.then(|| Vec3::new(p[0], p[1], p[2]));
            }
            self.limits.check_samples(frames.len() + 1, n)?;
            frames.push(r.time, columns.iter().map(|&c| file[c]));
            rms.push(r.pose.map_or(f64::NAN, |v| v[7]));
            Ok(())
        })?;
        check_usable(&frames)?;
        let ignored_labels = (0..count).filter(|k| !columns.contains(k)).map(|k| format!("#{}", k + 1)).collect();
        Ok(ParsedSession::Markers {
            frame_rate_hz: Some(self.rate),
            frames,
            marker_ids: tool.markers.iter().map(|m| m.id.clone()).collect(),
            ignored_labels,
            tracker_rms_mm: rms,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::test_support::tool;
    use proptest::prelude::*;
    use trackerr_core::geometry::is_rotation;

    /// One tool block of a written row.
    #[derive(Debug, Clone)]
    struct Block {
        info: String,
        port: String,
        frame: i64,
        status: String,
        /// Q0 Qx Qy Qz, Tx Ty Tz, Error; `None` writes the eight cells empty.
        pose: Option<([f64; 4], [f64; 3], f64)>,
        /// State and position of each marker; `None` writes empty cells.
        markers: Vec<(String, Option<[f64; 3]>)>,
    }

    /// How a file is written.
    #[derive(Debug, Clone, Copy, Default)]
    struct Style {
        /// The CAPI sample's per-tool header (`Marker0.Status,Tx,Ty,Tz`, …)
        /// instead of the fixed one.
        per_tool_header: bool,
        crlf: bool,
        /// Quote the ToolInfo cells.
        quoted: bool,
        /// Empty cells appended to every row.
        trailing: usize,
    }

    /// An NDI CSV file of `rows`, as the CAPI sample writes it (numbers in
    /// shortest round-trip form so that they parse back exactly).
    fn write(rows: &[Vec<Block>], style: Style) -> Vec<u8> {
        let eol = if style.crlf { "\r\n" } else { "\n" };
        let mut s = String::from("#Tools");
        if style.per_tool_header {
            for b in rows.first().into_iter().flatten() {
                s.push_str(",ToolInfo,Frame#,PortHandle,Face#,TransformStatus,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error,#Markers");
                for m in 0..b.markers.len() {
                    s.push_str(&format!(",Marker{m}.Status,Tx,Ty,Tz"));
                }
            }
        } else {
            s.push_str(
                ",ToolInfo,Frame#,PortHandle,Face#,TransformStatus,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error,Markers,State,Tx,Ty,Tz",
            );
        }
        s.push_str(eol);
        for row in rows {
            s.push_str(&row.len().to_string());
            for b in row {
                let info = if style.quoted { format!("\"{}\"", b.info.replace('"', "\"\"")) } else { b.info.clone() };
                s.push_str(&format!(",{info},{},{},0,{}", b.frame, b.port, b.status));
                match b.pose {
                    Some((q, t, e)) => {
                        for v in q.iter().chain(&t).chain([&e]) {
                            s.push_str(&format!(",{v}"));
                        }
                    }
                    None => s.push_str(",,,,,,,,"),
                }
                s.push_str(&format!(",{}", b.markers.len()));
                for (state, p) in &b.markers {
                    match p {
                        Some([x, y, z]) => s.push_str(&format!(",{state},{x},{y},{z}")),
                        None => s.push_str(&format!(",{state},,,")),
                    }
                }
            }
            s.push_str(&",".repeat(style.trailing));
            s.push_str(eol);
        }
        s.into_bytes()
    }

    /// A marker layout of `n` markers (that of `test_support::tool`).
    fn geometry(n: usize) -> Vec<Vec3> {
        (0..n).map(|k| Vec3::new(k as f64 * 10.0, (k * k) as f64, 0.0)).collect()
    }

    /// The synthesized pose of frame `j`: a unit quaternion turning about a
    /// tilted axis, a translation drifting in the volume, and an RMS error.
    fn pose_of(j: usize) -> ([f64; 4], [f64; 3], f64) {
        let angle = 0.3 + 0.05 * j as f64;
        let axis = Vec3::new(0.3, -0.5, 0.81).normalize();
        let (s, c) = (angle / 2.0).sin_cos();
        let q = [c, s * axis.x, s * axis.y, s * axis.z];
        let t = [-120.5 + 3.25 * j as f64, 40.0 - (j as f64 * 0.7).sin() * 9.0, -1650.0 - j as f64];
        (q, t, 0.1 + 0.01 * j as f64)
    }

    /// What happens to the tool in frame `j` of the synthesized recording.
    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Event {
        Ok,
        /// `Missing`, no pose, no marker groups.
        Missing,
        /// `PartiallyOutOfVolume` with a pose written: not valid.
        Partial,
        /// Valid, marker 1 `Missing` and marker 2 `OutOfVolume` (with coordinates).
        LostMarkers,
    }

    fn event(j: usize) -> Event {
        match j % 7 {
            3 => Event::Missing,
            5 => Event::LostMarkers,
            6 if j.is_multiple_of(2) => Event::Partial,
            _ => Event::Ok,
        }
    }

    /// The tool's block in frame `j` (tracker frame `frame`), with `n` markers
    /// when `with_markers`, and what the importer must make of it: the marker
    /// positions seen (file order) and the pose if valid.
    fn block(info: &str, port: &str, frame: i64, j: usize, n: usize, with_markers: bool) -> Block {
        let (q, t, e) = pose_of(j);
        let r = rotation_of_quaternion(q).unwrap();
        let ev = event(j);
        let markers = if !with_markers || ev == Event::Missing {
            Vec::new()
        } else {
            geometry(n)
                .iter()
                .enumerate()
                .map(|(k, p)| {
                    let x = r * p + Vec3::from(t);
                    let xyz = Some([x.x, x.y, x.z]);
                    match (ev, k) {
                        (Event::LostMarkers, 1) => ("Missing".to_string(), None),
                        (Event::LostMarkers, 2) => ("OutOfVolume".to_string(), xyz),
                        _ => ("OK".to_string(), xyz),
                    }
                })
                .collect()
        };
        let (status, pose) = match ev {
            Event::Missing => ("Missing", None),
            Event::Partial => ("PartiallyOutOfVolume", Some((q, t, e))),
            Event::Ok | Event::LostMarkers => ("Enabled", Some((q, t, e))),
        };
        Block { info: info.into(), port: port.into(), frame, status: status.into(), pose, markers }
    }

    /// The marker frames the importer must read for the blocks of one tool.
    fn expected_markers(blocks: &[&Block], rate: f64, columns: &[usize]) -> (MarkerFrames, Vec<f64>) {
        let mut frames = MarkerFrames::new(columns.len());
        let mut rms = Vec::new();
        let f0 = blocks[0].frame;
        for b in blocks {
            let valid = b.status == "Enabled" || b.status == "OK";
            let seen = |c: usize| {
                b.markers.get(c).filter(|(state, _)| valid && state == "OK").and_then(|(_, p)| p.map(Vec3::from))
            };
            frames.push((b.frame - f0) as f64 / rate, columns.iter().map(|&c| seen(c)));
            rms.push(if valid { b.pose.unwrap().2 } else { f64::NAN });
        }
        (frames, rms)
    }

    fn same_rms(got: &[f64], want: &[f64]) -> bool {
        got.len() == want.len() && got.iter().zip(want).all(|(g, w)| g == w || (g.is_nan() && w.is_nan()))
    }

    fn opts(ndi_tool: Option<&str>) -> Options {
        Options { ndi_tool: ndi_tool.map(String::from), ..Options::default() }
    }

    fn parse(bytes: &[u8], tool: Option<&Tool>, options: &Options) -> Result<ParsedSession, ImportError> {
        parse_with(bytes, tool, options, &Limits::default())
    }

    fn markers_of(s: ParsedSession) -> (MarkerFrames, Vec<String>, Vec<String>, Vec<f64>, Option<f64>) {
        match s {
            ParsedSession::Markers { frames, marker_ids, ignored_labels, tracker_rms_mm, frame_rate_hz } => {
                (frames.to_frames(), marker_ids, ignored_labels, tracker_rms_mm, frame_rate_hz)
            }
            other => panic!("expected markers, got {other:?}"),
        }
    }

    const STYLUS: &str = "8700340 s/n:34801403";
    const REFERENCE: &str = "8700449 s/n:34802217";

    /// A single-tool recording of 30 frames with 4 markers.
    fn single(n: usize) -> Vec<Vec<Block>> {
        (0..30).map(|j| vec![block(STYLUS, "Port:1", 1000 + 2 * j as i64, j, n, true)]).collect()
    }

    #[test]
    fn single_tool_with_markers_round_trips() {
        let rows = single(4);
        let t = tool(&["A", "B", "C", "D"]);
        let blocks: Vec<&Block> = rows.iter().map(|r| &r[0]).collect();
        let (want, want_rms) = expected_markers(&blocks, DEFAULT_FRAME_RATE_HZ, &[0, 1, 2, 3]);
        // Sanity of the synthesized recording: some frames missing, some markers lost.
        assert!(want.seen.iter().any(|s| !s) && want.seen.iter().filter(|s| **s).count() > 60);
        let styles = [
            Style::default(),
            Style { per_tool_header: true, crlf: true, quoted: true, trailing: 3 },
            Style { crlf: true, ..Style::default() },
        ];
        for style in styles {
            let (frames, ids, ignored, rms, rate) =
                markers_of(parse(&write(&rows, style), Some(&t), &opts(None)).unwrap());
            assert_eq!(frames, want, "{style:?}");
            assert!(same_rms(&rms, &want_rms), "{style:?}");
            assert_eq!(
                (ids, ignored, rate),
                (vec!["A".into(), "B".into(), "C".into(), "D".into()], vec![], Some(60.0))
            );
        }
        // Times from the upload's rate; frame numbers counted from the first row.
        let o = Options { frame_rate_hz: Some(250.0), ..Options::default() };
        let (frames, ..) = markers_of(parse(&write(&rows, Style::default()), Some(&t), &o).unwrap());
        assert_eq!(frames.times[..3], [0.0, 2.0 / 250.0, 4.0 / 250.0]);
        // A missing frame is kept with nothing seen and NaN RMS; a partially
        // out-of-volume frame and markers not OK are not seen.
        assert_eq!((event(3), frames.seen_count(3), rms_at(&rows, &t, 3).is_nan()), (Event::Missing, 0, true));
        assert_eq!((event(6), frames.seen_count(6)), (Event::Partial, 0));
        assert_eq!(frames.frame(5).1, [true, false, false, true]);
        assert_eq!(frames.seen_count(0), 4);
    }

    fn rms_at(rows: &[Vec<Block>], t: &Tool, j: usize) -> f64 {
        markers_of(parse(&write(rows, Style::default()), Some(t), &opts(None)).unwrap()).3[j]
    }

    #[test]
    fn columns_select_file_markers() {
        let rows = single(5);
        let bytes = write(&rows, Style::default());
        let t = tool(&["A", "B", "C"]);
        let blocks: Vec<&Block> = rows.iter().map(|r| &r[0]).collect();
        let o = Options { columns: Some(vec![4, 0, 2]), ..Options::default() };
        let (frames, _, ignored, ..) = markers_of(parse(&bytes, Some(&t), &o).unwrap());
        assert_eq!(frames, expected_markers(&blocks, 60.0, &[4, 0, 2]).0);
        assert_eq!(ignored, ["#2", "#4"]);
        for (columns, why) in [(vec![4, 0, 5], "beyond"), (vec![4, 0, 0], "twice"), (vec![4, 0], "one per tool marker")]
        {
            let e = parse(&bytes, Some(&t), &Options { columns: Some(columns), ..Options::default() }).unwrap_err();
            assert_eq!((e.status(), e.field.as_str()), (422, "columns"), "{why}: {e}");
        }
        // Without columns the counts must match.
        let e = parse(&bytes, Some(&t), &opts(None)).unwrap_err();
        assert_eq!((e.status(), e.field.as_str()), (422, "row 2, column Markers"));
        assert!(e.message.contains("5 markers") && e.message.contains("columns="), "{}", e.message);
    }

    /// Two tools of different types (own frame counters): the stylus with
    /// markers, the reference without; the reference goes missing from the
    /// file in some rows and a third tool is plugged in mid-file.
    fn two_tools() -> Vec<Vec<Block>> {
        (0..40)
            .map(|j| {
                let mut row = Vec::new();
                if j % 9 != 4 {
                    row.push(block(REFERENCE, "Port:2", 77 + j as i64, j + 3, 0, false));
                }
                row.push(block(STYLUS, "Port:1", 5000 + 3 * j as i64, j, 4, true));
                if j >= 25 {
                    row.push(block("8700302 s/n:1", "Port:3", 10 + j as i64, j + 7, 3, true));
                }
                row
            })
            .collect()
    }

    #[test]
    fn several_tools_need_ndi_tool() {
        let rows = two_tools();
        let bytes = write(&rows, Style { quoted: true, crlf: true, ..Style::default() });
        let t = tool(&["A", "B", "C", "D"]);
        let stylus: Vec<&Block> = rows.iter().flat_map(|r| r.iter().filter(|b| b.info == STYLUS)).collect();
        let want = expected_markers(&stylus, 60.0, &[0, 1, 2, 3]);
        for name in [STYLUS, "port:1", "1", " 8700340 S/N:34801403 "] {
            let (frames, .., rms, _) = markers_of(parse(&bytes, Some(&t), &opts(Some(name))).unwrap());
            assert_eq!(frames, want.0, "{name}");
            assert!(same_rms(&rms, &want.1));
        }
        for (name, why) in [(None, "holds 3 tools"), (Some("9"), "names no tool"), (Some("Port:9"), "names no tool")] {
            let e = parse(&bytes, Some(&t), &opts(name)).unwrap_err();
            assert_eq!((e.status(), e.field.as_str()), (422, "ndi_tool"), "{name:?}");
            assert!(e.message.contains(why), "{}", e.message);
            for listed in [STYLUS, REFERENCE, "8700302 s/n:1 (Port:3)", "(Port:1)"] {
                assert!(e.message.contains(listed), "{listed}: {}", e.message);
            }
        }
        // The tool plugged in mid-file: times from its own first frame.
        let late = tool(&["P", "Q", "R"]);
        let (frames, ..) = markers_of(parse(&bytes, Some(&late), &opts(Some("Port:3"))).unwrap());
        assert_eq!(frames.len(), 15);
        assert_eq!(frames.times[..2], [0.0, 1.0 / 60.0]);
        // The reference has no marker columns: a pose session, rows without it skipped.
        let ParsedSession::Poses { frames, last_rows, tracker_rms_mm, frame_rate_hz } =
            parse(&bytes, Some(&t), &opts(Some(REFERENCE))).unwrap()
        else {
            panic!()
        };
        let kept: Vec<usize> =
            (0..40).filter(|j| j % 9 != 4 && matches!(event(j + 3), Event::Ok | Event::LostMarkers)).collect();
        assert_eq!(frames.times, kept.iter().map(|j| *j as f64 / 60.0).collect::<Vec<_>>());
        assert_eq!(tracker_rms_mm, kept.iter().map(|j| pose_of(j + 3).2).collect::<Vec<_>>());
        assert_eq!((last_rows.len(), last_rows[0], frame_rate_hz), (kept.len(), [0.0, 0.0, 0.0, 1.0], Some(60.0)));
        for (pose, j) in frames.poses.iter().zip(&kept) {
            let (q, t, _) = pose_of(j + 3);
            assert_eq!(pose.translation, Vec3::from(t));
            assert!((pose.rotation - rotation_of_quaternion(q).unwrap()).abs().max() <= 1e-15);
            assert!(is_rotation(&pose.rotation, 1e-12));
        }
    }

    #[test]
    fn quaternion_convention_and_tolerance() {
        // 90° about z (q = cos45°, 0, 0, sin45°) takes x to y.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let r = rotation_of_quaternion([h, 0.0, 0.0, h]).unwrap();
        assert!((r * Vec3::x() - Vec3::y()).norm() < 1e-15);
        // Four-decimal quaternions pass and are normalised; 1e-2 off does not.
        let r = rotation_of_quaternion([0.9239, 0.0, 0.0, 0.3827]).unwrap();
        assert!(is_rotation(&r, 1e-14));
        assert!(rotation_of_quaternion([1.01, 0.0, 0.0, 0.0]).is_err());
        assert!(rotation_of_quaternion([0.0; 4]).is_err());
        assert!(rotation_of_quaternion([1e200, 0.0, 0.0, 0.0]).is_err());
    }

    const HEAD: &str =
        "#Tools,ToolInfo,Frame#,PortHandle,Face#,TransformStatus,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error,Markers,State,Tx,Ty,Tz\n";
    const POSE_ROW: &str = "1,T,10,Port:1,0,OK,1,0,0,0,1,2,3,0.2,0";
    const MARKER_ROW: &str = "1,T,10,Port:1,0,OK,1,0,0,0,1,2,3,0.2,3,OK,1,2,3,Missing,,,,OK,4,5,6";

    fn err(rows: &[&str], tool: Option<&Tool>, options: &Options) -> (u16, String) {
        let mut s = HEAD.to_string();
        for r in rows {
            s.push_str(r);
            s.push('\n');
        }
        let e = parse(s.as_bytes(), tool, options).unwrap_err();
        (e.status(), e.field)
    }

    #[test]
    fn refusals_name_status_and_field() {
        let t3 = tool(&["A", "B", "C"]);
        let t = Some(&t3);
        let o = Options::default();
        let e = |rows: &[&str]| err(rows, t, &o);
        let f = |status: u16, field: &str| (status, field.to_string());
        assert_eq!(parse(b"", t, &o).unwrap_err().status(), 400);
        assert_eq!(parse(b"frame,time\n1,2\n", t, &o).unwrap_err().field, "row 1");
        assert_eq!(parse(b"#Tools,ToolInfo,Frame#\n", t, &o).unwrap_err().status(), 400);
        assert_eq!(e(&[]), f(422, "frames"));
        assert_eq!(e(&["0"]), f(422, "frames"));
        assert_eq!(e(&["x,T,10"]), f(400, "row 2, column #Tools"));
        assert_eq!(e(&["-1,T,10"]), f(400, "row 2, column #Tools"));
        assert_eq!(e(&["1,T,10,Port:1,0,OK,1,0,0,0,1,2,3,0.2,two"]), f(400, "row 2, column Markers"));
        assert_eq!(e(&["1,T,10,Port:1,0,OK,1,0,0,0,1,2,3,0.2"]), f(422, "row 2"));
        assert_eq!(e(&["2,T,10,Port:1,0,OK,1,0,0,0,1,2,3,0.2,0"]), f(422, "row 2"));
        assert_eq!(e(&["1,T,10,Port:1,0,OK,1,0,0,0,1,2,3,0.2,2,OK,1,2,3"]), f(422, "row 2"));
        assert_eq!(e(&["1,T,10,Port:1,0,OK,1,0,0,0,1,2,3,0.2,99999999999999999999"]), f(400, "row 2, column Markers"));
        assert_eq!(e(&[&format!("{POSE_ROW},,x")]), f(422, "row 2"));
        assert_eq!(e(&[POSE_ROW, "1,T,11,Port:1,0,OK,1,x,0,0,1,2,3,0.2,0"]), f(400, "row 3, column Qx"));
        assert_eq!(e(&[POSE_ROW, "1,T,11,Port:1,0,OK,1,0,0,0,1,2,,0.2,0"]), f(400, "row 3, column Tz"));
        assert_eq!(e(&[POSE_ROW, "1,T,11,Port:1,0,OK,1,0,0,0,1,2,NaN,0.2,0"]), f(422, "row 3, column Tz"));
        assert_eq!(e(&[POSE_ROW, "1,T,11,Port:1,0,OK,1,0,0,0,1,2,3,-0.2,0"]), f(422, "row 3, column Error"));
        assert_eq!(e(&[POSE_ROW, "1,T,11,Port:1,0,Missing,x,,,,,,,,0"]), f(400, "row 3, column Q0"));
        assert_eq!(e(&[POSE_ROW, "1,T,11,Port:1,0,OK,1,0.1,0,0,1,2,3,0.2,0"]), f(422, "row 3"));
        assert_eq!(e(&[POSE_ROW, "1,T,10,Port:1,0,OK,1,0,0,0,1,2,3,0.2,0"]), f(422, "row 3, column frame"));
        assert_eq!(e(&[POSE_ROW, "1,T,9,Port:1,0,Missing,,,,,,,,,0"]), f(422, "row 3, column frame"));
        assert_eq!(e(&[POSE_ROW, "1,T,11.5,Port:1,0,OK,1,0,0,0,1,2,3,0.2,0"]), f(400, "row 3, column frame"));
        assert_eq!(e(&["1,T,10,Port:1,0,Missing,,,,,,,,,0"]), f(422, "frames"));
        assert_eq!(e(&[&format!("2,{},{}", &POSE_ROW[2..], &POSE_ROW[2..])]), f(422, "row 2"));
        // Marker sessions.
        assert_eq!(err(&[MARKER_ROW], None, &o), f(422, "tool"));
        assert_eq!(
            e(&[MARKER_ROW, "1,T,11,Port:1,0,OK,1,0,0,0,1,2,3,0.2,3,OK,1,y,3,Missing,,,,OK,4,5,6"]),
            f(400, "row 3, column Marker0.Ty")
        );
        assert_eq!(
            e(&[MARKER_ROW, "1,T,11,Port:1,0,OK,1,0,0,0,1,2,3,0.2,3,OK,1,2,3,OK,1,2,,OK,4,5,6"]),
            f(400, "row 3, column Marker1.Tz")
        );
        assert_eq!(
            e(&[MARKER_ROW, "1,T,11,Port:1,0,OK,1,0,0,0,1,2,3,0.2,3,OK,1,2,3,Missing,z,,,OK,4,5,6"]),
            f(400, "row 3, column Marker1.Tx")
        );
        assert_eq!(
            e(&[MARKER_ROW, "1,T,11,Port:1,0,OK,1,0,0,0,1,2,3,0.2,1,OK,1,2,3"]),
            f(422, "row 3, column Markers")
        );
        assert_eq!(e(&["1,T,10,Port:1,0,Missing,,,,,,,,,3,OK,1,2,3,OK,1,2,3,OK,1,2,3"]), f(422, "frames"));
        let four = tool(&["A", "B", "C", "D"]);
        assert_eq!(err(&[MARKER_ROW], Some(&four), &o), f(422, "row 2, column Markers"));
        // Options.
        assert_eq!(err(&[POSE_ROW], t, &Options { columns: Some(vec![0]), ..o.clone() }), f(422, "columns"));
        assert_eq!(err(&[POSE_ROW], t, &opts(Some("U"))), f(422, "ndi_tool"));
        for rate in [0.0, -60.0, f64::NAN, f64::INFINITY] {
            assert_eq!(
                err(&[POSE_ROW], t, &Options { frame_rate_hz: Some(rate), ..o.clone() }),
                f(422, "frame_rate_hz")
            );
        }
        // Limits: frames × markers checked before the grid grows.
        let rows = write(&single(3), Style::default());
        let e = parse_with(&rows, t, &o, &Limits { max_samples: 10 }).unwrap_err();
        assert_eq!((e.status(), e.field.as_str()), (413, "frames"));
        let e = parse_with(
            &[HEAD, POSE_ROW, "\n", &POSE_ROW.replace("10", "11")].concat().into_bytes(),
            t,
            &o,
            &Limits { max_samples: 6 },
        )
        .unwrap_err();
        assert_eq!((e.status(), e.field.as_str()), (413, "frames"));
        // At most MAX_TOOLS distinct tools.
        let many: String = (0..=MAX_TOOLS).map(|k| format!("1,T{k},{k},Port:1,0,OK,1,0,0,0,1,2,3,0.2,0\n")).collect();
        let e = parse(format!("{HEAD}{many}").as_bytes(), t, &opts(Some("T0"))).unwrap_err();
        assert_eq!((e.status(), e.field), (422, format!("row {}", MAX_TOOLS + 2)));
    }

    #[test]
    fn lenient_where_cells_are_not_used() {
        // A missing or invalid frame's pose cells may be empty or any number;
        // a marker not seen may carry coordinates (OutOfVolume) or none.
        let t = tool(&["A", "B", "C"]);
        let body = format!(
            "{HEAD}{MARKER_ROW}\r\n1,T,11,Port:1,0,TooFewMarkers,nan,1,2,,inf,,,,3,OK,1,2,3,OutOfVolume,4,5,6,OK,1,2,3\r\n\
             \"1\",\"T\",12,Port:1,0,ok,1,0,0,0,1,2,3,0,3,OutOfVolume,1,2,3,Saturated,,,,PossiblePhantom,1,2,3,,\r\n"
        );
        let (frames, _, _, rms, _) = markers_of(parse(body.as_bytes(), Some(&t), &opts(None)).unwrap());
        assert_eq!(frames.seen, [true, false, true, false, false, false, false, false, false]);
        assert_eq!(frames.frame(0).0[0], Vec3::new(1.0, 2.0, 3.0));
        assert!(rms[0] == 0.2 && rms[1].is_nan() && rms[2] == 0.0);
    }

    /// Checks an `Ok` of any input for self-consistency.
    fn consistent(s: &ParsedSession) {
        match s {
            ParsedSession::Markers { frames, marker_ids, tracker_rms_mm, frame_rate_hz, .. } => {
                let frames = &frames.to_frames();
                let n = frames.n_markers;
                assert_eq!((marker_ids.len(), tracker_rms_mm.len()), (n, frames.len()));
                assert_eq!((frames.positions.len(), frames.seen.len()), (n * frames.len(), n * frames.len()));
                assert!(frames.seen.iter().any(|s| *s));
                assert!(frames.positions.iter().all(|p| p.iter().all(|c| c.is_finite())));
                assert!(tracker_rms_mm.iter().all(|e| e.is_nan() || (e.is_finite() && *e >= 0.0)));
                assert!(frames.times.windows(2).all(|w| w[0] < w[1]) && frame_rate_hz.is_some());
            }
            ParsedSession::Poses { frames, last_rows, tracker_rms_mm, frame_rate_hz } => {
                let len = frames.times.len();
                assert!(len > 0 && frame_rate_hz.is_some());
                assert_eq!((frames.poses.len(), last_rows.len(), tracker_rms_mm.len()), (len, len, len));
                assert!(
                    frames
                        .poses
                        .iter()
                        .all(|p| is_rotation(&p.rotation, 1e-9) && p.translation.iter().all(|c| c.is_finite()))
                );
                assert!(tracker_rms_mm.iter().all(|e| e.is_finite() && *e >= 0.0));
                assert!(frames.times.windows(2).all(|w| w[0] < w[1]) && frames.times.iter().all(|t| t.is_finite()));
            }
        }
    }

    fn seed() -> &'static [u8] {
        static SEED: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
        SEED.get_or_init(|| {
            let rows: Vec<Vec<Block>> = two_tools().into_iter().take(8).collect();
            write(&rows, Style { quoted: true, trailing: 1, ..Style::default() })
        })
    }

    /// Every way the proptests call the importer.
    fn all_ways(bytes: &[u8]) {
        let t = tool(&["A", "B", "C", "D"]);
        let columns = Options { ndi_tool: Some(STYLUS.into()), columns: Some(vec![3, 1, 0, 2]), ..Options::default() };
        for options in [opts(None), opts(Some(STYLUS)), opts(Some("Port:2")), columns] {
            for tool in [None, Some(&t)] {
                if let Ok(s) = parse_with(bytes, tool, &options, &Limits { max_samples: 4000 }) {
                    consistent(&s);
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

        #[test]
        fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600), head in any::<bool>()) {
            let mut b = if head { HEAD.as_bytes().to_vec() } else { Vec::new() };
            b.extend_from_slice(&bytes);
            all_ways(&b);
        }

        #[test]
        fn mutated_files_never_panic(
            edits in prop::collection::vec((any::<prop::sample::Index>(), 0u8..6, any::<u8>()), 1..6),
            cut in any::<prop::sample::Index>(),
            truncate in any::<bool>(),
        ) {
            let mut b = seed().to_vec();
            for (at, kind, byte) in edits {
                let k = at.index(b.len().max(1)).min(b.len());
                const TOKENS: [&[u8]; 6] = [b",", b"\n", b"\"", b"OK", b"Missing", b"-1e309"];
                match kind {
                    // Digits changed keep the structure and reach the per-frame checks.
                    4 | 5 => {
                        if let Some(d) = b.iter().skip(k).position(u8::is_ascii_digit) {
                            b[k + d] = b'0' + byte % 10;
                        }
                    }
                    0 if k < b.len() => b[k] = byte,
                    1 => b.insert(k, byte),
                    2 if k < b.len() => { b.remove(k); }
                    _ => { let t = TOKENS[byte as usize % TOKENS.len()]; b.splice(k..k, t.iter().copied()); }
                }
            }
            if truncate {
                b.truncate(cut.index(b.len() + 1));
            }
            all_ways(&b);
        }
    }

    #[test]
    fn the_seed_parses() {
        let t = tool(&["A", "B", "C", "D"]);
        consistent(&parse(seed(), Some(&t), &opts(Some(STYLUS))).unwrap());
        consistent(&parse(seed(), None, &opts(Some("Port:2"))).unwrap());
    }
}
