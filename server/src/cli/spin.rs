//! `trackerr spin FILE [--format F] [--tool TOOL.json|TOOL.rom]
//! [--tip X,Y,Z | --pivot-json PIVOT.json] [--json] [--tool-out OUT.json]`
//! and each format's options (docs/api.md, "Command line"): spin calibration
//! (docs/method.md §3.3.3) of one session file in any upload format.
//!
//! Pose sessions are calibrated directly; marker sessions need the tool,
//! whose geometry is registered onto every frame with at least three seen
//! markers (docs/method.md §3.1) to give the poses. The tip, given or read
//! from the `trackerr pivot --json` output (or a `pivot_calibration` job
//! result), orients the axis and gives the tool-tip frame; with the tool it
//! also gives the calibrated tool, which `--tool-out` writes.

use crate::import::{self, Format, ParsedSession};
use std::fmt::Write as _;
use std::path::Path;
use std::str::FromStr;
use trackerr_api::spin::SpinCalibrationResult;
use trackerr_api::tool::ToolSpec;
use trackerr_core::Vec3;
use trackerr_core::geometry::Rigid;
use trackerr_core::pivot::register_frames;
use trackerr_core::spin::spin_calibration;
use trackerr_core::tool::Tool;

/// What `trackerr spin` was asked to do.
#[derive(Debug, Clone)]
pub struct SpinInput<'a> {
    /// The session file.
    pub file: &'a Path,
    /// Its format; without it, the file's extension when that is a format's
    /// name (`json`, `c3d`, `n3d`).
    pub format: Option<&'a str>,
    /// The tool: its JSON (`reference/bodies/*.json`) or an NDI `.rom` file;
    /// required for marker sessions and for `tool_out`.
    pub tool: Option<&'a Path>,
    /// The tip in the tool frame, mm. Not with `pivot_json`.
    pub tip: Option<[f64; 3]>,
    /// A pivot calibration result (`trackerr pivot --json`, or a
    /// `pivot_calibration` job's result) whose `tip` is used. Not with `tip`.
    pub pivot_json: Option<&'a Path>,
    /// The per-format options (`--columns`, `--ndi-tool`, `--transform`,
    /// `--relative-to`, `--frame-rate-hz`).
    pub options: import::Options,
    /// Print the `spin_calibration` job result as JSON.
    pub json: bool,
    /// Write the tool JSON with the tip and the shaft axis set here (needs
    /// the tool and a tip).
    pub tool_out: Option<&'a Path>,
}

impl<'a> SpinInput<'a> {
    /// The file alone: no tool, no tip, no options, a summary.
    pub fn new(file: &'a Path) -> Self {
        Self {
            file,
            format: None,
            tool: None,
            tip: None,
            pivot_json: None,
            options: import::Options::default(),
            json: false,
            tool_out: None,
        }
    }
}

/// `X,Y,Z` (three finite numbers, mm), as `--tip` takes it.
pub fn parse_point(text: &str) -> Result<[f64; 3], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>().map_err(|e| format!("{v:?} is not a number: {e}")))
        .collect::<Result<_, _>>()?;
    match <[f64; 3]>::try_from(values) {
        Ok(p) if p.iter().all(|v| v.is_finite()) => Ok(p),
        Ok(_) => Err("the coordinates must be finite".into()),
        Err(v) => Err(format!("expected X,Y,Z (3 numbers), got {}", v.len())),
    }
}

/// Runs the spin calibration of the input's file and returns what to print:
/// a human-readable summary, or with `json` the `spin_calibration` job result
/// (pretty JSON). With `tool_out`, first writes the calibrated tool there.
/// Every failure is a message for the user (exit non-zero).
pub fn run(input: &SpinInput<'_>) -> Result<String, String> {
    let file = input.file;
    let tip = match (input.tip, input.pivot_json) {
        (Some(_), Some(_)) => return Err("give the tip either with --tip or with --pivot-json, not both".into()),
        (tip, None) => tip,
        (None, Some(path)) => Some(pivot_tip(path)?),
    };
    if input.tool_out.is_some() && (input.tool.is_none() || tip.is_none()) {
        return Err("--tool-out needs the tool (--tool) and the tip (--tip or --pivot-json)".into());
    }
    let spec = input.tool.map(read_tool).transpose()?;
    let tool = spec.as_ref().map(|(_, tool)| tool);
    let bytes = std::fs::read(file).map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    let format = match input.format {
        Some(name) => Format::from_str(name).map_err(|e| e.to_string())?,
        None => format_of_extension(file)?,
    };
    let parsed = import::parse_with(format, &bytes, tool, &input.options, &import::Limits::default())
        .map_err(|e| format!("{}: {e}", file.display()))?;
    let (poses, frames, markers) = poses_of(parsed, tool).map_err(|e| format!("{}: {e}", file.display()))?;
    let calibration = spin_calibration(&poses, tip.map(Vec3::from))
        .map_err(|e| format!("cannot calibrate {}: {e}", file.display()))?;
    let result = SpinCalibrationResult::new(&calibration, spec.as_ref().map(|(s, _)| s));
    let mut written = None;
    if let (Some(out), Some(tool)) = (input.tool_out, &result.tool) {
        let text = serde_json::to_string_pretty(tool).map_err(|e| format!("cannot encode the tool: {e}"))?;
        std::fs::write(out, text + "\n").map_err(|e| format!("cannot write {}: {e}", out.display()))?;
        written = Some(out);
    }
    if input.json {
        serde_json::to_string_pretty(&result).map_err(|e| format!("cannot encode the result: {e}"))
    } else {
        let mut s = summary(file, format, frames, markers, &result);
        if let Some(out) = written {
            let _ = writeln!(s, "tool with tip and shaft axis written to {}", out.display());
        }
        Ok(s)
    }
}

/// The format named by the file's extension (`.json`, `.c3d`, `.n3d`).
// `trackerr pivot` guesses more (CSV layouts, PLUS files); its guess is
// private to cli/pivot.rs, so this asks for --format instead.
fn format_of_extension(file: &Path) -> Result<Format, String> {
    let ext = file.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    ext.and_then(|e| Format::from_str(&e).ok()).ok_or_else(|| {
        let names: Vec<&str> = Format::ALL.iter().map(|f| f.as_str()).collect();
        format!("cannot tell the format of {} from its extension; pass --format ({})", file.display(), names.join(", "))
    })
}

/// The `tip` of a pivot calibration result file.
fn pivot_tip(path: &Path) -> Result<[f64; 3], String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let json: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| format!("{} is not JSON: {e}", path.display()))?;
    serde_json::from_value::<[f64; 3]>(json["tip"].clone())
        .ok()
        .filter(|tip| tip.iter().all(|v| v.is_finite()))
        .ok_or_else(|| format!("{} has no \"tip\" of 3 numbers (the output of trackerr pivot --json)", path.display()))
}

/// Reads and validates a tool file: an NDI `.rom` definition (by its
/// extension; named after the file when that is a valid name, else `rom`)
/// or tool JSON (docs/api.md, "Tools").
fn read_tool(path: &Path) -> Result<(ToolSpec, Tool), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read tool {}: {e}", path.display()))?;
    let is_rom = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("rom"));
    let spec: ToolSpec = if is_rom {
        let rom = import::rom::parse(&bytes).map_err(|e| format!("tool {} is refused: {e}", path.display()))?;
        let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let name = if trackerr_api::tracker::check_name("name", &stem).is_none() { stem } else { "rom".into() };
        crate::services::tools::spec_from_rom(&name, &rom)
    } else {
        serde_json::from_slice(&bytes).map_err(|e| format!("tool {} is not valid tool JSON: {e}", path.display()))?
    };
    let tool = spec.to_core().map_err(|errors| {
        let reasons: Vec<String> = errors.iter().map(ToString::to_string).collect();
        format!("tool {} is refused: {}", path.display(), reasons.join("; "))
    })?;
    Ok((spec, tool))
}

/// Poses of a parsed session — as given, or registered from the markers of
/// every frame with at least three seen markers (docs/method.md §3.1) — with
/// the number of frames and whether they were markers.
fn poses_of(parsed: ParsedSession, tool: Option<&Tool>) -> Result<(Vec<Rigid>, usize, bool), String> {
    match parsed {
        ParsedSession::Poses { frames, .. } => Ok((frames.poses.clone(), frames.poses.len(), false)),
        ParsedSession::Markers { frames, .. } => {
            let tool = tool.ok_or("a marker session needs the tool: pass --tool TOOL.json (or TOOL.rom)")?;
            let (poses, _) = register_frames(&tool.positions(), &frames);
            if poses.is_empty() {
                return Err("no frame has 3 or more seen, non-collinear markers of the tool".into());
            }
            Ok((poses, frames.len(), true))
        }
    }
}

/// The human-readable report.
fn summary(file: &Path, format: Format, frames: usize, markers: bool, r: &SpinCalibrationResult) -> String {
    let mut s = String::new();
    let v = |x: &[f64]| format!("({:.4}, {:.4}, {:.4})", x[0], x[1], x[2]);
    let _ = writeln!(s, "spin calibration of {} ({format})", file.display());
    if markers {
        let _ = writeln!(s, "  {:<17}{} of {frames} frames (≥ 3 markers seen)", "poses", r.frames_used);
    } else {
        let _ = writeln!(s, "  {:<17}{}", "poses", r.frames_used);
    }
    let _ = writeln!(s, "  {:<17}{}, ± {:.3}° RMS", "axis (tool)", v(&r.axis), r.uncertainty_deg);
    let _ = writeln!(s, "  {:<17}{}", "axis (tracker)", v(&r.axis_tracker));
    let _ = writeln!(s, "  {:<17}range {:.1}°, RMS {:.1}°", "spin", r.spin_range_deg, r.spin_rms_deg);
    let _ = writeln!(s, "  {:<17}{:.3}° RMS", "wobble", r.wobble_deg);
    let _ = writeln!(s, "  {:<17}{:.3}° per pose", "noise", r.noise_deg);
    if let (Some(tip), Some(f)) = (r.tip, r.tip_frame) {
        let _ = writeln!(s, "  {:<17}({:.3}, {:.3}, {:.3}) mm", "tip (tool)", tip[0], tip[1], tip[2]);
        let column = |c: usize| v(&[f[0][c], f[1][c], f[2][c]]);
        let _ = writeln!(s, "  {:<17}x {}, y {}, z {} (tool frame)", "tip frame", column(0), column(1), column(2));
    } else {
        let _ = writeln!(s, "  (no tip: the axis sign is arbitrary; pass --tip or --pivot-json for the tip frame)");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_and_extensions() {
        assert_eq!(parse_point("1, -2.5,3e2"), Ok([1.0, -2.5, 300.0]));
        assert!(parse_point("1,2").unwrap_err().contains("3 numbers"));
        assert!(parse_point("1,2,x").unwrap_err().contains("not a number"));
        assert!(parse_point("1,2,inf").unwrap_err().contains("finite"));
        assert_eq!(format_of_extension(Path::new("a.JSON")), Ok(Format::Json));
        assert_eq!(format_of_extension(Path::new("a.n3d")), Ok(Format::N3d));
        assert!(format_of_extension(Path::new("a.csv")).unwrap_err().contains("--format"));
    }
}
