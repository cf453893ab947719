//! `trackerr pivot FILE [--format F] [--tool TOOL.json|TOOL.rom] [--method M]
//! [--model MODEL.json] [--json]`, each format's options and each method's
//! settings (docs/api.md, "Command line"): pivot calibration (docs/method.md
//! §3.3) of one session file in any upload format, with the calibration
//! error a model predicts for it (§3.9).
//!
//! Pose sessions are calibrated directly; marker sessions need the tool, whose
//! geometry is registered onto every frame with at least three seen markers
//! (docs/method.md §3.1) to give the poses.

use crate::import::{self, Format, ParsedSession};
use crate::services::pivot::{FitPoses, ModelSource, predicted};
use std::fmt::Write as _;
use std::path::Path;
use std::str::FromStr;
use trackerr_api::pivot::PivotCalibrationResult;
use trackerr_api::tool::ToolSpec;
use trackerr_core::geometry::Rigid;
use trackerr_core::model::ErrorModel;
use trackerr_core::pivot::motion::{MIN_SWING_DEG, Motion, check_motion, motion_of};
use trackerr_core::pivot::{PivotFit, PivotMethod, calibrate, register_frames};
use trackerr_core::tool::Tool;

/// What `trackerr pivot` was asked to do.
#[derive(Debug, Clone)]
pub struct PivotInput<'a> {
    /// The session file.
    pub file: &'a Path,
    /// Its format; guessed from the extension and content when absent.
    pub format: Option<&'a str>,
    /// The tool: its JSON (`reference/bodies/*.json`) or an NDI `.rom` file;
    /// required for marker sessions.
    pub tool: Option<&'a Path>,
    /// The per-format options (`--columns`, `--ndi-tool`, `--transform`,
    /// `--relative-to`, `--frame-rate-hz`).
    pub options: import::Options,
    /// The calibration method, with its settings.
    pub method: PivotMethod,
    /// An error model (JSON, as `GET /models/{id}` gives it) to predict the
    /// calibration error with (docs/method.md §3.9); needs the tool.
    pub model: Option<&'a Path>,
    /// With `model`: also a Monte-Carlo of this many samples and this seed.
    pub predict: Option<(usize, u64)>,
    /// Print the `pivot_calibration` job result as JSON.
    pub json: bool,
}

impl<'a> PivotInput<'a> {
    /// The file alone: format guessed, no tool, no options, `algebraic`, no model, a summary.
    pub fn new(file: &'a Path) -> Self {
        Self {
            file,
            format: None,
            tool: None,
            options: import::Options::default(),
            method: PivotMethod::Algebraic,
            model: None,
            predict: None,
            json: false,
        }
    }
}

/// Runs the pivot calibration of the input's file and returns what to print:
/// a human-readable summary, or with `json` the `pivot_calibration` job result
/// (pretty JSON). Every failure is a message for the user (exit non-zero).
pub fn run(input: &PivotInput<'_>) -> Result<String, String> {
    let file = input.file;
    let model = input.model.map(load_model).transpose()?;
    if model.is_some() && input.tool.is_none() {
        return Err("--model needs --tool: the prediction propagates the model through the tool's markers".into());
    }
    if input.predict.is_some() && model.is_none() {
        return Err("--predict-samples and --predict-seed need --model".into());
    }
    let SessionFile { format, session, tool } = read_session(file, input.format, input.tool, &input.options)?;
    let cannot = |e: &dyn std::fmt::Display| format!("cannot calibrate {}: {e}", file.display());
    let motion = motion_of(&session.poses).map_err(|e| cannot(&e))?;
    check_motion(&motion, MIN_SWING_DEG).map_err(|e| cannot(&e))?;
    let fit = calibrate(&session.poses, &input.method).map_err(|e| cannot(&e))?;
    let mut result = PivotCalibrationResult::new(&input.method, &fit, &motion);
    if let (Some((path, model)), Some((_, tool))) = (&model, &tool) {
        let used =
            FitPoses { poses: &session.poses, visible: session.visible.as_deref(), method: &input.method, fit: &fit };
        result.set_prediction(predicted(ModelSource::File(path), model, tool, &used, input.predict));
    }
    if input.json {
        result.pose_frames = session.pose_frames;
        serde_json::to_string_pretty(&result).map_err(|e| format!("cannot encode the result: {e}"))
    } else {
        let mut text = summary(file, format, &session, &input.method, &fit, &motion);
        match (&result.predicted_error, &result.predicted_error_unavailable) {
            (Some(p), _) => {
                let _ = writeln!(text, "predicted: {}", p.summary);
            }
            (None, Some(reason)) => {
                let _ = writeln!(text, "no prediction: {reason}");
            }
            (None, None) => {}
        }
        Ok(text)
    }
}

/// Reads and validates an error model file (docs/method.md §2 and §4); the
/// path, as given, labels the prediction.
fn load_model(path: &Path) -> Result<(String, ErrorModel), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read model {}: {e}", path.display()))?;
    let model: ErrorModel =
        serde_json::from_slice(&bytes).map_err(|e| format!("model {} is not valid model JSON: {e}", path.display()))?;
    model.validate().map_err(|e| format!("model {} is refused: {e}", path.display()))?;
    Ok((path.display().to_string(), model))
}

/// Reads a session file in any upload format (guessed from the file when
/// `format` is absent) and gives its poses: as recorded, or registered from
/// the markers with the tool (`tool`, required for marker sessions); and the tool.
pub(crate) fn read_session(
    file: &Path,
    format: Option<&str>,
    tool: Option<&Path>,
    options: &import::Options,
) -> Result<SessionFile, String> {
    let spec = tool.map(load_tool).transpose()?;
    let tool = spec.as_ref().map(|(_, tool)| tool);
    let bytes = std::fs::read(file).map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    let format = match format {
        Some(name) => Format::from_str(name).map_err(|e| e.to_string())?,
        None => guess_format(file, &bytes, tool.is_some())?,
    };
    let parsed = import::parse_with(format, &bytes, tool, options, &import::Limits::default())
        .map_err(|e| format!("{}: {e}", file.display()))?;
    let session = poses_of(parsed, tool).map_err(|e| format!("{}: {e}", file.display()))?;
    Ok(SessionFile { format, session, tool: spec })
}

/// Reads and validates a tool file: an NDI `.rom` definition (by its
/// extension) or tool JSON (docs/api.md, "Tools"); the tool as written and
/// its geometry.
pub(crate) fn load_tool(path: &Path) -> Result<(ToolSpec, Tool), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read tool {}: {e}", path.display()))?;
    let is_rom = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("rom"));
    let spec: ToolSpec = if is_rom {
        let rom = import::rom::parse(&bytes).map_err(|e| format!("tool {} is refused: {e}", path.display()))?;
        crate::services::tools::spec_from_rom(&rom_tool_name(path), &rom)
    } else {
        serde_json::from_slice(&bytes).map_err(|e| format!("tool {} is not valid tool JSON: {e}", path.display()))?
    };
    let tool = spec.to_core().map_err(|errors| {
        let reasons: Vec<String> = errors.iter().map(ToString::to_string).collect();
        format!("tool {} is refused: {}", path.display(), reasons.join("; "))
    })?;
    Ok((spec, tool))
}

/// A tool name for a `.rom` file: its stem, characters outside
/// `[A-Za-z0-9._-]` replaced by `-`, at most 64 of them.
fn rom_tool_name(path: &Path) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let name: String = stem
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') { c } else { '-' })
        .take(64)
        .collect();
    if name.is_empty() { "rom".to_string() } else { name }
}

/// The format implied by the file name: `.json`, `.c3d`, `.n3d`, `.mha`,
/// `.mhd` and `.nrrd` (PLUS); `.csv` by its first line (NDI `#Tools`,
/// OptiTrack `Format Version`, Vicon `Trajectories` or `Devices`), else
/// `csv-poses` without a tool, and with a tool the layout its header names
/// (`frame,time,marker,…` long, `…,m00,…` poses, otherwise wide).
fn guess_format(file: &Path, bytes: &[u8], has_tool: bool) -> Result<Format, String> {
    let ext = file.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("json") => Ok(Format::Json),
        Some("c3d") => Ok(Format::C3d),
        Some("n3d") => Ok(Format::N3d),
        Some("mha" | "mhd" | "nrrd") => Ok(Format::Plus),
        Some("csv") => {
            Ok(csv_vendor(bytes).unwrap_or_else(|| if has_tool { csv_layout(bytes) } else { Format::CsvPoses }))
        }
        _ => {
            let names: Vec<&str> = Format::ALL.iter().map(|f| f.as_str()).collect();
            Err(format!(
                "cannot tell the format of {} from its extension; pass --format ({})",
                file.display(),
                names.join(", ")
            ))
        }
    }
}

/// The vendor CSV export a first line names, if any.
fn csv_vendor(bytes: &[u8]) -> Option<Format> {
    let text = String::from_utf8_lossy(&bytes[..bytes.len().min(4096)]);
    let first = text.lines().next().unwrap_or("").trim_start_matches('\u{feff}').trim_start_matches('"');
    let starts = |prefix: &str| first.get(..prefix.len()).is_some_and(|p| p.eq_ignore_ascii_case(prefix));
    if starts("#Tools") {
        Some(Format::NdiCsv)
    } else if starts("Format Version") {
        Some(Format::Optitrack)
    } else if starts("Trajectories") || starts("Devices") {
        Some(Format::Vicon)
    } else {
        None
    }
}

/// Which CSV layout a header line names.
fn csv_layout(bytes: &[u8]) -> Format {
    let text = String::from_utf8_lossy(&bytes[..bytes.len().min(4096)]);
    let header: Vec<String> = text
        .lines()
        .next()
        .unwrap_or("")
        .trim_start_matches('\u{feff}')
        .split(',')
        .map(|c| c.trim().to_ascii_lowercase())
        .collect();
    if header.iter().any(|c| c == "m00") {
        Format::CsvPoses
    } else if header.iter().any(|c| c == "marker") {
        Format::CsvLong
    } else {
        Format::CsvWide
    }
}

/// A session file as read: its format, its poses, and the tool given.
pub(crate) struct SessionFile {
    /// The format (given or guessed).
    pub format: Format,
    /// The poses.
    pub session: Session,
    /// The tool as written and its geometry, when given.
    pub tool: Option<(ToolSpec, Tool)>,
}

/// The poses to calibrate and where they came from.
pub(crate) struct Session {
    /// Tool-to-tracker poses.
    pub poses: Vec<Rigid>,
    /// Frames in the file.
    pub frames: usize,
    /// For a marker session, the frame each pose was registered from.
    pub pose_frames: Option<Vec<usize>>,
    /// For a marker session, the tool markers seen in each pose's frame.
    pub visible: Option<Vec<Vec<bool>>>,
}

/// Poses of a parsed session: as given, or registered from the markers of
/// every frame with at least three seen markers (docs/method.md §3.1).
fn poses_of(parsed: ParsedSession, tool: Option<&Tool>) -> Result<Session, String> {
    match parsed {
        ParsedSession::Poses { frames, .. } => {
            Ok(Session { frames: frames.poses.len(), poses: frames.poses, pose_frames: None, visible: None })
        }
        ParsedSession::Markers { frames, .. } => {
            let frames = frames.to_frames();
            let tool = tool.ok_or("a marker session needs the tool: pass --tool TOOL.json (or TOOL.rom)")?;
            let (poses, used) = register_frames(&tool.positions(), &frames);
            if poses.is_empty() {
                return Err("no frame has 3 or more seen, non-collinear markers of the tool".into());
            }
            let visible = used.iter().map(|&j| frames.frame(j).1.to_vec()).collect();
            Ok(Session { poses, frames: frames.len(), pose_frames: Some(used), visible: Some(visible) })
        }
    }
}

/// The human-readable report.
fn summary(file: &Path, format: Format, session: &Session, method: &PivotMethod, c: &PivotFit, m: &Motion) -> String {
    let mut s = String::new();
    let v = |x: &[f64]| format!("({:.3}, {:.3}, {:.3})", x[0], x[1], x[2]);
    let _ = writeln!(s, "pivot calibration of {} ({format}), method {}", file.display(), method.name());
    let poses = session.poses.len();
    if session.pose_frames.is_some() {
        let _ = writeln!(s, "  {:<17}{poses} of {} frames (≥ 3 markers seen)", "poses", session.frames);
    } else {
        let _ = writeln!(s, "  {:<17}{poses}", "poses");
    }
    if !c.outliers.is_empty() {
        let _ = writeln!(s, "  {:<17}{} used, {} left out as outliers", "inliers", c.inliers.len(), c.outliers.len());
    }
    let sd = c.tip_covariance_mm2.diagonal().map(f64::sqrt);
    let _ = writeln!(s, "  {:<17}{} mm, sd {} mm", "tip (tool)", v(c.tip.as_slice()), v(sd.as_slice()));
    let _ = writeln!(s, "  {:<17}{} mm", "divot (tracker)", v(c.divot.as_slice()));
    let _ =
        writeln!(s, "  {:<17}rms {:.3}, mean {:.3}, max {:.3} mm", "PTS", c.pts_rms_mm, c.pts_mean_mm, c.pts_max_mm);
    let _ = writeln!(s, "  {:<17}{:.3} mm (RMS over the 3N components)", "residual", c.component_rms_mm);
    let _ = writeln!(s, "  {:<17}{:.2}", "condition number", c.condition_number);
    let r = m.rotation_spread_deg;
    let _ = writeln!(s, "  {:<17}{:.1}°, {:.1}°, {:.1}° RMS (rank {})", "rotation", r[0], r[1], r[2], m.rank);
    for w in &c.warnings {
        let _ = writeln!(s, "warning: {w}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn format_guessing() {
        let p = Path::new;
        assert_eq!(guess_format(p("a.CSV"), b"frame,time,m00", false), Ok(Format::CsvPoses));
        assert_eq!(guess_format(p("a.csv"), b"frame,time,marker,x,y,z\n", true), Ok(Format::CsvLong));
        assert_eq!(guess_format(p("a.csv"), b"frame,time,P1_x,P1_y,P1_z\n", true), Ok(Format::CsvWide));
        assert_eq!(guess_format(p("a.csv"), b"frame,time,m00,m01\n", true), Ok(Format::CsvPoses));
        assert_eq!(guess_format(p("a.json"), b"", false), Ok(Format::Json));
        assert_eq!(guess_format(p("a.n3d"), b"", true), Ok(Format::N3d));
        assert_eq!(guess_format(p("a.c3d"), b"", true), Ok(Format::C3d));
        assert!(guess_format(p("a.txt"), b"", false).unwrap_err().contains("--format"));
    }
}
