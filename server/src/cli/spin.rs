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

use super::pivot::{SessionFile, read_session};
use crate::import::{self, Format};
use std::fmt::Write as _;
use std::path::Path;
use trackerr_api::spin::SpinCalibrationResult;
use trackerr_core::Vec3;
use trackerr_core::spin::spin_calibration;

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
    let SessionFile { format, session, tool: spec } = read_session(file, input.format, input.tool, &input.options)?;
    let (poses, frames, markers) = (session.poses, session.frames, session.pose_frames.is_some());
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
    fn points() {
        assert_eq!(parse_point("1, -2.5,3e2"), Ok([1.0, -2.5, 300.0]));
        assert!(parse_point("1,2").unwrap_err().contains("3 numbers"));
        assert!(parse_point("1,2,x").unwrap_err().contains("not a number"));
        assert!(parse_point("1,2,inf").unwrap_err().contains("finite"));
    }
}
