//! `trackerr pivot FILE [--format F] [--tool TOOL.json] [--json]` (docs/api.md,
//! "Command line"): pivot calibration (docs/method.md §3.3) of one session file.
//!
//! Pose sessions are calibrated directly; marker sessions need the tool, whose
//! geometry is registered onto every frame with at least three seen markers
//! (docs/method.md §3.1) to give the poses.

use crate::import::{self, Format, ParsedSession};
use std::fmt::Write as _;
use std::path::Path;
use std::str::FromStr;
use trackerr_api::pivot::PivotCalibrationResult;
use trackerr_api::tool::ToolSpec;
use trackerr_core::geometry::Rigid;
use trackerr_core::pivot::{PivotCalibration, pivot_calibration, register_frames};
use trackerr_core::tool::Tool;

/// Runs the pivot calibration of `file` and returns what to print: a
/// human-readable summary, or with `json` the `pivot_calibration` job result
/// (pretty JSON). `format` defaults to one guessed from the extension;
/// `tool` is the tool JSON of `reference/bodies/*.json`, required for marker
/// sessions. Every failure is a message for the user (exit non-zero).
pub fn run(file: &Path, format: Option<&str>, tool: Option<&Path>, json: bool) -> Result<String, String> {
    let tool = tool.map(load_tool).transpose()?;
    let bytes = std::fs::read(file).map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    let format = match format {
        Some(name) => Format::from_str(name).map_err(|e| e.to_string())?,
        None => guess_format(file, &bytes, tool.is_some())?,
    };
    let parsed = import::parse(format, &bytes, tool.as_ref()).map_err(|e| format!("{}: {e}", file.display()))?;
    let session = poses_of(parsed, tool.as_ref()).map_err(|e| format!("{}: {e}", file.display()))?;
    let calibration =
        pivot_calibration(&session.poses).map_err(|e| format!("cannot calibrate {}: {e}", file.display()))?;
    if json {
        serde_json::to_string_pretty(&PivotCalibrationResult::from(&calibration))
            .map_err(|e| format!("cannot encode the result: {e}"))
    } else {
        Ok(summary(file, format, &session, &calibration))
    }
}

/// Reads and validates a tool JSON file (docs/api.md, "Tools").
fn load_tool(path: &Path) -> Result<Tool, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read tool {}: {e}", path.display()))?;
    let spec: ToolSpec =
        serde_json::from_slice(&bytes).map_err(|e| format!("tool {} is not valid tool JSON: {e}", path.display()))?;
    spec.to_core().map_err(|errors| {
        let reasons: Vec<String> = errors.iter().map(ToString::to_string).collect();
        format!("tool {} is refused: {}", path.display(), reasons.join("; "))
    })
}

/// The format implied by the file name: `.json`, `.c3d`, `.n3d`; `.csv` is
/// `csv-poses` without a tool, and with a tool the layout its header names
/// (`frame,time,marker,…` long, `…,m00,…` poses, otherwise wide).
fn guess_format(file: &Path, bytes: &[u8], has_tool: bool) -> Result<Format, String> {
    let ext = file.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("json") => Ok(Format::Json),
        Some("c3d") => Ok(Format::C3d),
        Some("n3d") => Ok(Format::N3d),
        Some("csv") if !has_tool => Ok(Format::CsvPoses),
        Some("csv") => Ok(csv_layout(bytes)),
        _ => Err(format!(
            "cannot tell the format of {} from its extension; pass --format (json, csv-long, csv-wide, csv-poses, c3d, n3d)",
            file.display()
        )),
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

/// The poses to calibrate and where they came from.
struct Session {
    poses: Vec<Rigid>,
    frames: usize,
    markers: bool,
}

/// Poses of a parsed session: as given, or registered from the markers of
/// every frame with at least three seen markers (docs/method.md §3.1).
fn poses_of(parsed: ParsedSession, tool: Option<&Tool>) -> Result<Session, String> {
    match parsed {
        ParsedSession::Poses { frames, .. } => {
            Ok(Session { frames: frames.poses.len(), poses: frames.poses, markers: false })
        }
        ParsedSession::Markers { frames, .. } => {
            let tool = tool.ok_or("a marker session needs the tool: pass --tool TOOL.json")?;
            let (poses, _) = register_frames(&tool.positions(), &frames);
            if poses.is_empty() {
                return Err("no frame has 3 or more seen, non-collinear markers of the tool".into());
            }
            Ok(Session { poses, frames: frames.len(), markers: true })
        }
    }
}

/// The human-readable report.
fn summary(file: &Path, format: Format, session: &Session, c: &PivotCalibration) -> String {
    let mut s = String::new();
    let v = |x: &[f64]| format!("({:.3}, {:.3}, {:.3})", x[0], x[1], x[2]);
    let _ = writeln!(s, "pivot calibration of {} ({format})", file.display());
    if session.markers {
        let _ = writeln!(s, "  {:<17}{} of {} frames (≥ 3 markers seen)", "poses", c.frames_used, session.frames);
    } else {
        let _ = writeln!(s, "  {:<17}{}", "poses", c.frames_used);
    }
    let sd = c.tip_covariance_mm2.diagonal().map(f64::sqrt);
    let _ = writeln!(s, "  {:<17}{} mm, sd {} mm", "tip (tool)", v(c.tip.as_slice()), v(sd.as_slice()));
    let _ = writeln!(s, "  {:<17}{} mm", "divot (tracker)", v(c.divot.as_slice()));
    let _ =
        writeln!(s, "  {:<17}rms {:.3}, mean {:.3}, max {:.3} mm", "PTS", c.pts_rms_mm, c.pts_mean_mm, c.pts_max_mm);
    let _ = writeln!(s, "  {:<17}{:.3} mm (RMS over the 3N components)", "residual", c.component_rms_mm);
    let _ = writeln!(s, "  {:<17}{:.2}", "condition number", c.condition_number);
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
