//! Session importers, one module per upload format (docs/api.md, "Sessions").
//!
//! [`parse`] turns an uploaded body into a [`ParsedSession`]: raw marker
//! frames in the tool's marker order, or tool poses. Every importer parses
//! straight from the byte slice, keeps every number exactly as uploaded
//! (`str::parse::<f64>`, correctly rounded), and reports problems as an
//! [`ImportError`] whose [`ImportErrorKind`] maps onto an HTTP status:
//! [`Malformed`](ImportErrorKind::Malformed) → 400 (empty body, missing
//! header, text that is not a number, truncated binary),
//! [`Unusable`](ImportErrorKind::Unusable) → 422 (NaN/inf, ragged rows,
//! frames out of order, unknown marker ids, non-rotations, no usable frame),
//! [`TooLarge`](ImportErrorKind::TooLarge) → 413 (more samples than
//! [`Limits::max_samples`]) and
//! [`UnsupportedFormat`](ImportErrorKind::UnsupportedFormat) → 415.
//!
//! Row numbers in CSV error fields are 1-based line numbers of the uploaded
//! file (the header is row 1).
//!
//! # Memory
//!
//! Every importer allocates in proportion to what it has verified: the frame
//! grid (`frames × tool markers` samples, a pose frame counting as
//! [`POSE_SAMPLES`]) is reserved only after [`Limits::check_samples`] and
//! grows frame by frame; frame counts declared in C3D and N3D headers are
//! used only once the body is known to hold that many frames.
//!
//! # Frame order
//!
//! One rule for every format, enforced by [`order::FrameOrder`]: frame times
//! strictly increase, and so do frame numbers where the format has them
//! (`csv-long`, `csv-wide`, `csv-poses`); otherwise 422 naming the row or
//! the JSON path (`frames[3].t`). C3D and N3D times are frame index / rate,
//! increasing by construction.

use std::fmt;
use std::io::BufRead;
use std::str::FromStr;

use grid::MarkerGrid;
use trackerr_core::frames::PoseFrames;
use trackerr_core::tool::Tool;

pub mod c3d;
mod csv;
pub mod csv_long;
pub mod csv_poses;
pub mod csv_wide;
pub mod grid;
pub mod json;
pub mod n3d;
pub mod ndi_csv;
pub mod optitrack;
pub mod order;
pub mod plus;
pub mod rom;
pub mod stream;
pub mod vicon;

/// The samples a pose frame counts for in [`Limits::max_samples`]: its 16
/// numbers are about as many as 6 marker positions of 3.
pub const POSE_SAMPLES: usize = 6;

/// What an import may allocate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest `frames × tool markers` grid of one upload (a pose frame counts
    /// as [`POSE_SAMPLES`]); beyond, 413 naming `frames`.
    pub max_samples: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self { max_samples: crate::config::DEFAULT_MAX_UPLOAD_SAMPLES }
    }
}

impl Limits {
    /// Ok when `frames` frames of `per_frame` samples each fit in
    /// [`Limits::max_samples`]; otherwise the 413 naming `frames`.
    pub fn check_samples(&self, frames: usize, per_frame: usize) -> Result<(), ImportError> {
        let samples = frames.checked_mul(per_frame.max(1));
        if samples.is_some_and(|s| s <= self.max_samples) {
            return Ok(());
        }
        Err(ImportError::new(
            ImportErrorKind::TooLarge,
            "frames",
            format!(
                "{frames} frames of {per_frame} samples (frames × tool markers) exceed the limit of {} samples \
                 (--max-upload-samples); split the session",
                self.max_samples
            ),
        ))
    }

    /// How many frames of `per_frame` samples to reserve for a body that
    /// could hold `estimate` of them: never beyond what the limit allows.
    pub fn reserve_frames(&self, estimate: usize, per_frame: usize) -> usize {
        estimate.min(self.max_samples / per_frame.max(1) + 1)
    }
}

/// An upload format of `format=` (docs/api.md, "Sessions").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, utoipa::ToSchema)]
#[schema(rename_all = "kebab-case")]
pub enum Format {
    /// `json`: the `markers` or `poses` JSON document.
    Json,
    /// `csv-long`: one row per (frame, marker).
    CsvLong,
    /// `csv-wide`: one row per frame, three columns per marker.
    CsvWide,
    /// `csv-poses`: one row per frame, a row-major 4×4 tool-to-tracker matrix.
    CsvPoses,
    /// `c3d`: a C3D file.
    C3d,
    /// `n3d`: an NDI Optotrak `.n3d` file.
    N3d,
    /// `ndi-csv`: an NDI Combined API / NDI Track CSV export.
    NdiCsv,
    /// `plus`: a PLUS toolkit sequence file (`.mha`, `.mhd`, `.nrrd`).
    Plus,
    /// `optitrack`: an OptiTrack Motive CSV export (format 1.2x).
    Optitrack,
    /// `vicon`: a Vicon Nexus trajectories CSV export.
    Vicon,
}

impl Format {
    /// Every format, in the order of docs/api.md.
    pub const ALL: [Format; 10] = [
        Format::Json,
        Format::CsvLong,
        Format::CsvWide,
        Format::CsvPoses,
        Format::C3d,
        Format::N3d,
        Format::NdiCsv,
        Format::Plus,
        Format::Optitrack,
        Format::Vicon,
    ];

    /// The `format=` name of this format.
    pub fn as_str(self) -> &'static str {
        match self {
            Format::Json => "json",
            Format::CsvLong => "csv-long",
            Format::CsvWide => "csv-wide",
            Format::CsvPoses => "csv-poses",
            Format::C3d => "c3d",
            Format::N3d => "n3d",
            Format::NdiCsv => "ndi-csv",
            Format::Plus => "plus",
            Format::Optitrack => "optitrack",
            Format::Vicon => "vicon",
        }
    }

    /// The format a Content-Type implies on its own: `application/json` →
    /// [`Format::Json`]. `text/csv` is ambiguous (three CSV layouts) and
    /// `application/octet-stream` could be C3D or N3D, so both give `None` and
    /// the caller needs `format=`. Parameters such as `; charset=utf-8` are
    /// ignored; media types compare case-insensitively.
    pub fn from_content_type(content_type: &str) -> Option<Format> {
        let media = content_type.split(';').next().unwrap_or("").trim();
        if media.eq_ignore_ascii_case("application/json") { Some(Format::Json) } else { None }
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The error of parsing an unknown format name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownFormat(pub String);

impl fmt::Display for UnknownFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = Format::ALL.iter().map(|f| f.as_str()).collect();
        write!(f, "unknown format {:?}: expected one of {}", self.0, names.join(", "))
    }
}

impl std::error::Error for UnknownFormat {}

impl From<UnknownFormat> for ImportError {
    fn from(e: UnknownFormat) -> Self {
        ImportError::new(ImportErrorKind::UnsupportedFormat, "format", e.to_string())
    }
}

impl FromStr for Format {
    type Err = UnknownFormat;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Format::ALL
            .into_iter()
            .find(|f| f.as_str().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| UnknownFormat(s.into()))
    }
}

/// A parsed upload.
#[derive(Debug, Clone, PartialEq)]
pub enum ParsedSession {
    /// Raw marker positions, mm, columns in the tool's marker order.
    Markers {
        /// Frame rate stated by the file (json `frame_rate_hz`, C3D
        /// `POINT:RATE`, N3D header), if any.
        frame_rate_hz: Option<f64>,
        /// The frames; `frames.n_markers()` is the tool's marker count.
        frames: MarkerGrid,
        /// The tool's marker ids, in column order.
        marker_ids: Vec<String>,
        /// Labels of the file that match no tool marker and were skipped
        /// (labelled binary and motion-capture formats; csv-long, csv-wide
        /// and JSON refuse unknown ids).
        ignored_labels: Vec<String>,
        /// Per frame, the RMS fit error the tracker itself reported, mm
        /// (NDI CSV `Error`); empty for formats without one.
        tracker_rms_mm: Vec<f64>,
    },
    /// Tool poses (tool-to-tracker).
    Poses {
        /// Frame rate stated by the file, if any.
        frame_rate_hz: Option<f64>,
        /// The poses.
        frames: PoseFrames,
        /// The last row of each uploaded 4×4 matrix as given (`0 0 0 1`
        /// within the tolerance), so that a stored session keeps all 16 values.
        last_rows: Vec<[f64; 4]>,
        /// Per frame, the RMS fit error the tracker itself reported, mm
        /// (NDI CSV `Error`); empty for formats without one.
        tracker_rms_mm: Vec<f64>,
    },
}

impl ParsedSession {
    /// Number of frames.
    pub fn len(&self) -> usize {
        match self {
            ParsedSession::Markers { frames, .. } => frames.len(),
            ParsedSession::Poses { frames, .. } => frames.times.len(),
        }
    }

    /// Whether there is no frame (never true for a successful parse).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Per frame, the RMS error the tracker reported (empty for most formats).
    pub fn tracker_rms_mm(&self) -> &[f64] {
        match self {
            ParsedSession::Markers { tracker_rms_mm, .. } | ParsedSession::Poses { tracker_rms_mm, .. } => {
                tracker_rms_mm
            }
        }
    }

    /// The frame rate stated by the file, if any.
    pub fn frame_rate_hz(&self) -> Option<f64> {
        match self {
            ParsedSession::Markers { frame_rate_hz, .. } | ParsedSession::Poses { frame_rate_hz, .. } => *frame_rate_hz,
        }
    }
}

/// Which HTTP status an import error maps onto.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ImportErrorKind {
    /// 400: the body is not a well-formed file of the format.
    Malformed,
    /// 422: well formed, but the content cannot be used.
    Unusable,
    /// 413: more samples than [`Limits::max_samples`].
    TooLarge,
    /// 415: the format is not supported.
    UnsupportedFormat,
}

/// Why an upload was refused, naming where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImportError {
    /// The HTTP-facing class of the error.
    pub kind: ImportErrorKind,
    /// Where: `"row 12"`, `"row 12, column x"`, `"frames[3].positions[1]"`,
    /// `"POINT:UNITS"`, `"body"`, `"header"`…
    pub field: String,
    /// What is wrong, for a human.
    pub message: String,
}

impl ImportError {
    /// A new error.
    pub fn new(kind: ImportErrorKind, field: impl Into<String>, message: impl Into<String>) -> Self {
        Self { kind, field: field.into(), message: message.into() }
    }

    /// A 400 error.
    pub fn malformed(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::new(ImportErrorKind::Malformed, field, message)
    }

    /// A 422 error.
    pub fn unusable(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::new(ImportErrorKind::Unusable, field, message)
    }

    /// The HTTP status code of this error.
    pub fn status(&self) -> u16 {
        match self.kind {
            ImportErrorKind::Malformed => 400,
            ImportErrorKind::Unusable => 422,
            ImportErrorKind::TooLarge => 413,
            ImportErrorKind::UnsupportedFormat => 415,
        }
    }
}

impl fmt::Display for ImportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() { f.write_str(&self.message) } else { write!(f, "{}: {}", self.field, self.message) }
    }
}

impl std::error::Error for ImportError {}

/// The per-format parameters of an upload (docs/api.md, "Sessions"); each
/// format reads the ones it knows and the caller refuses the others.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Options {
    /// `n3d` and `ndi-csv`: the file's marker numbers (0-based here) of the
    /// tool's markers, in tool order.
    pub columns: Option<Vec<usize>>,
    /// `ndi-csv`: which tool of a multi-tool file.
    pub ndi_tool: Option<String>,
    /// `plus`: the transform name, e.g. `StylusToTracker`.
    pub transform: Option<String>,
    /// `plus`: the reference the pose is taken relative to, e.g. `Reference`
    /// (`inv(ReferenceToTracker) · StylusToTracker`).
    pub relative_to: Option<String>,
    /// The frame rate given with the upload, Hz: formats whose times come
    /// from frame counters (`ndi-csv`) use it for the times.
    pub frame_rate_hz: Option<f64>,
}

/// Parses an upload of `format` within the default [`Limits`] and with no
/// per-format [`Options`]. Marker formats need the `tool` (columns are
/// mapped onto its marker order); pose formats ignore it.
pub fn parse(format: Format, bytes: &[u8], tool: Option<&Tool>) -> Result<ParsedSession, ImportError> {
    parse_with(format, bytes, tool, &Options::default(), &Limits::default())
}

/// [`parse`] with `options` within `limits`.
pub fn parse_with(
    format: Format,
    bytes: &[u8],
    tool: Option<&Tool>,
    options: &Options,
    limits: &Limits,
) -> Result<ParsedSession, ImportError> {
    match format {
        Format::CsvPoses => csv_poses::parse_with(bytes, limits),
        Format::Json => json::parse_with(bytes, tool, limits),
        Format::CsvLong => csv_long::parse_with(bytes, require_tool(tool)?, limits),
        Format::CsvWide => csv_wide::parse_with(bytes, require_tool(tool)?, limits),
        Format::C3d => c3d::parse_with(bytes, require_tool(tool)?, limits),
        Format::N3d => match &options.columns {
            Some(columns) => n3d::parse_columns_with(bytes, require_tool(tool)?, columns, limits),
            None => n3d::parse_with(bytes, require_tool(tool)?, limits),
        },
        Format::NdiCsv => ndi_csv::parse_with(bytes, tool, options, limits),
        Format::Plus => plus::parse_with(bytes, options, limits),
        Format::Optitrack => optitrack::parse_with(bytes, require_tool(tool)?, limits),
        Format::Vicon => vicon::parse_with(bytes, require_tool(tool)?, limits),
    }
}

/// [`parse_with`] reading the body from `reader` (a streamed upload,
/// [`stream::ChunkReader`]). The CSV layouts (`csv-wide`, `csv-long`,
/// `csv-poses`) are parsed line by line, and `n3d` and `c3d` frame by frame,
/// as the body arrives, so the body is never whole in memory; the other
/// formats read it whole first (documents parsed as a whole, or located by
/// their content).
pub fn parse_reader(
    format: Format,
    mut reader: impl BufRead,
    tool: Option<&Tool>,
    options: &Options,
    limits: &Limits,
) -> Result<ParsedSession, ImportError> {
    match format {
        Format::CsvPoses => csv_poses::parse_reader(reader, limits),
        Format::CsvLong => csv_long::parse_reader(reader, require_tool(tool)?, limits),
        Format::CsvWide => csv_wide::parse_reader(reader, require_tool(tool)?, limits),
        Format::N3d => n3d::parse_reader(reader, require_tool(tool)?, options.columns.as_deref(), limits),
        Format::C3d => c3d::parse_reader(reader, require_tool(tool)?, limits),
        _ => {
            let mut bytes = Vec::new();
            reader.read_to_end(&mut bytes).map_err(stream::body_error)?;
            parse_with(format, &bytes, tool, options, limits)
        }
    }
}

/// Checks `columns=` (0-based file marker numbers of the tool's markers, in
/// tool order) against a tool of `tool_markers` markers and a file of
/// `file_markers`: one per tool marker, each in the file, none twice; else
/// 422 naming `columns` (n3d and NDI CSV, whose markers have no labels).
pub(crate) fn check_columns(columns: &[usize], tool: &Tool, file_markers: usize) -> Result<(), ImportError> {
    if columns.len() != tool.markers.len() || columns.iter().any(|c| *c >= file_markers) {
        return Err(ImportError::unusable(
            "columns",
            format!(
                "one file marker number per tool marker ({} for tool {:?}), each from 1 to the file's {file_markers} \
                 markers",
                tool.markers.len(),
                tool.name
            ),
        ));
    }
    for (i, c) in columns.iter().enumerate() {
        if let Some(first) = columns[..i].iter().position(|d| d == c) {
            return Err(ImportError::unusable(
                "columns",
                format!(
                    "file marker {} is given twice (for tool markers {} and {}): each file marker may be one tool \
                     marker only",
                    c + 1,
                    first + 1,
                    i + 1
                ),
            ));
        }
    }
    Ok(())
}

/// How many labels or ids an error message lists before "and N more".
const LISTED: usize = 24;

/// `items` quoted and comma separated, at most [`LISTED`] of them.
pub(crate) fn listing<'a>(items: impl ExactSizeIterator<Item = &'a str>) -> String {
    let total = items.len();
    let mut out: Vec<String> = items.take(LISTED).map(|s| format!("{s:?}")).collect();
    if total > LISTED {
        out.push(format!("and {} more", total - LISTED));
    }
    if out.is_empty() { "none".to_string() } else { out.join(", ") }
}

/// Labels matched to the tool's marker ids (C3D, OptiTrack, Vicon): for each
/// tool marker the index of its label, and the labels that match none (to
/// list as `ignored_labels`). A label naming a marker twice, or no label
/// matching any marker, is 422 naming `field` (the second listing the labels
/// found and the ids wanted).
pub(crate) fn match_labels(
    labels: &[String],
    tool: &Tool,
    field: &str,
) -> Result<(Vec<Option<usize>>, Vec<String>), ImportError> {
    let mut columns: Vec<Option<usize>> = vec![None; tool.markers.len()];
    let mut ignored = Vec::new();
    for (k, label) in labels.iter().enumerate() {
        match tool.index_of(label) {
            Some(i) if columns[i].is_some() => {
                return Err(ImportError::unusable(
                    field,
                    format!("label {label:?} names points {} and {}", columns[i].unwrap_or(0) + 1, k + 1),
                ));
            }
            Some(i) => columns[i] = Some(k),
            None => ignored.push(label.clone()),
        }
    }
    if columns.iter().all(Option::is_none) {
        return Err(ImportError::unusable(
            field,
            format!(
                "no label matches a marker id of tool {:?}: labels found: {}; marker ids wanted: {}",
                tool.name,
                listing(labels.iter().map(String::as_str)),
                listing(tool.markers.iter().map(|m| m.id.as_str())),
            ),
        ));
    }
    Ok((columns, ignored))
}

/// The tool, or the 422 of a marker format uploaded without one.
pub(crate) fn require_tool(tool: Option<&Tool>) -> Result<&Tool, ImportError> {
    tool.ok_or_else(|| ImportError::unusable("tool", "tool required: marker sessions are mapped onto a tool's markers"))
}

/// The 422 of a marker session in which no marker was ever seen.
pub(crate) fn check_usable(frames: &MarkerGrid) -> Result<(), ImportError> {
    if frames.seen_count() > 0 {
        Ok(())
    } else {
        Err(ImportError::unusable("frames", "no usable frame: no frame has a seen marker of the tool"))
    }
}

#[cfg(test)]
pub(crate) mod test_support {
    //! A small tool for the unit tests.
    use std::collections::BTreeMap;
    use trackerr_core::Vec3;
    use trackerr_core::tool::{Marker, Tool};

    /// A tool with markers `ids` on a non-collinear layout.
    pub fn tool(ids: &[&str]) -> Tool {
        let markers = ids
            .iter()
            .enumerate()
            .map(|(k, id)| Marker {
                id: (*id).into(),
                position: Vec3::new(k as f64 * 10.0, (k * k) as f64, 0.0),
                normal: None,
            })
            .collect();
        Tool::new("t", markers, None, BTreeMap::new()).unwrap()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn format_schema_lists_the_format_names() {
        let schema = serde_json::to_value(<Format as utoipa::PartialSchema>::schema()).unwrap();
        let names: Vec<&str> = Format::ALL.iter().map(|f| f.as_str()).collect();
        assert_eq!(schema["enum"], serde_json::json!(names), "{schema}");
    }

    #[test]
    fn format_names_round_trip() {
        for f in Format::ALL {
            assert_eq!(f.to_string().parse::<Format>().unwrap(), f);
        }
        assert!("xml".parse::<Format>().is_err());
        let e: ImportError = "xml".parse::<Format>().unwrap_err().into();
        assert_eq!(e.status(), 415);
    }

    #[test]
    fn content_types() {
        assert_eq!(Format::from_content_type("application/json; charset=utf-8"), Some(Format::Json));
        assert_eq!(Format::from_content_type("text/csv"), None);
        assert_eq!(Format::from_content_type("application/octet-stream"), None);
    }

    #[test]
    fn marker_formats_need_a_tool() {
        for f in [Format::CsvLong, Format::CsvWide, Format::C3d, Format::N3d, Format::Optitrack, Format::Vicon] {
            let e = parse(f, b"x", None).unwrap_err();
            assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "tool"));
        }
    }
}
