//! Results of the `pivot_calibration` and `reference_body` jobs (docs/api.md,
//! "Jobs"; docs/method.md §3.2–§3.3), and of `trackerr pivot --json`.

use crate::tool::ToolSpec;
use serde::{Deserialize, Serialize};
use trackerr_core::geometry::{Mat3, Vec3};
use trackerr_core::pivot::PivotCalibration;
use trackerr_core::reference_body::ReferenceBody;
use trackerr_core::tool::Tool;
use utoipa::ToSchema;

/// Result of a pivot calibration (paper §5.2.2 eq. 6–7, docs/method.md §3.3):
/// the least-squares solution of `[R_i | −I]·[p; q] = −T_i`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct PivotCalibrationResult {
    /// `p`, the tip in the tool frame, mm.
    pub tip: [f64; 3],
    /// `q`, the divot (pivot point) in tracker coordinates, mm.
    pub divot: [f64; 3],
    /// RMS over poses of the pointer tip spread `|PTS_i| = |R_i p + T_i − q|`, mm.
    pub pts_rms_mm: f64,
    /// Mean of `|PTS_i|`, mm.
    pub pts_mean_mm: f64,
    /// Largest `|PTS_i|`, mm.
    pub pts_max_mm: f64,
    /// RMS over all 3N scalar components of the residual (scikit-surgery's "residual"), mm.
    pub component_rms_mm: f64,
    /// Largest over smallest singular value of the stacked 3N×6 system.
    pub condition_number: f64,
    /// Tip block of `σ̂² (AᵀA)⁻¹`, `σ̂² = |r|² / (3N − 6)`, mm², row major.
    pub tip_covariance_mm2: [[f64; 3]; 3],
    /// Number of poses used.
    pub frames_used: usize,
    /// Human-readable warnings (e.g. poor conditioning); empty when none.
    pub warnings: Vec<String>,
}

impl From<&PivotCalibration> for PivotCalibrationResult {
    fn from(c: &PivotCalibration) -> Self {
        Self {
            tip: vec3(&c.tip),
            divot: vec3(&c.divot),
            pts_rms_mm: c.pts_rms_mm,
            pts_mean_mm: c.pts_mean_mm,
            pts_max_mm: c.pts_max_mm,
            component_rms_mm: c.component_rms_mm,
            condition_number: c.condition_number,
            tip_covariance_mm2: mat3(&c.tip_covariance_mm2),
            frames_used: c.frames_used,
            warnings: c.warnings.iter().map(ToString::to_string).collect(),
        }
    }
}

impl From<PivotCalibration> for PivotCalibrationResult {
    fn from(c: PivotCalibration) -> Self {
        Self::from(&c)
    }
}

/// Result of a reference-body refinement (paper §5.2.1, docs/method.md §3.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ReferenceBodyResult {
    /// The refined tool: the nominal tool with refined marker positions, in the nominal tool frame.
    pub tool: ToolSpec,
    /// Averaging passes made.
    pub iterations: usize,
    /// Largest per-marker change of the last pass, mm.
    pub max_change_mm: f64,
    /// Whether the last change fell below the tolerance (otherwise `max_iterations` stopped it).
    pub converged: bool,
    /// Frames with at least 3 seen markers that took part.
    pub frames_used: usize,
    /// Mean over frames of the per-frame RMS FRE against the nominal body, mm.
    pub nominal_fre_rms_mm: f64,
    /// Mean over frames of the per-frame RMS FRE against the refined body, mm.
    pub fre_rms_mm: f64,
}

impl ReferenceBodyResult {
    /// The result for a refinement of the tool `nominal` (as posted), keeping
    /// its name, description, faulty markers, tip and targets and replacing
    /// the active markers' positions by the refined ones (same order).
    pub fn with_spec(nominal: &ToolSpec, body: &ReferenceBody) -> Self {
        let mut tool = nominal.clone();
        for (marker, p) in tool.markers.iter_mut().zip(&body.positions) {
            marker.position = vec3(p);
        }
        Self::from_parts(tool, body)
    }

    fn from_parts(tool: ToolSpec, body: &ReferenceBody) -> Self {
        Self {
            tool,
            iterations: body.iterations,
            max_change_mm: body.max_change_mm,
            converged: body.converged,
            frames_used: body.frames_used,
            nominal_fre_rms_mm: body.nominal_fre_rms_mm,
            fre_rms_mm: body.fre_rms_mm,
        }
    }
}

impl From<(&Tool, &ReferenceBody)> for ReferenceBodyResult {
    /// From the core nominal tool and its refinement (no description or faulty
    /// markers: use [`ReferenceBodyResult::with_spec`] to keep them).
    fn from((tool, body): (&Tool, &ReferenceBody)) -> Self {
        Self::from_parts(ToolSpec::from_core(&body.apply_to(tool), None), body)
    }
}

fn vec3(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn mat3(m: &Mat3) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[(r, c)]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use trackerr_core::geometry::{Rigid, rot_x, rot_y};
    use trackerr_core::pivot::pivot_calibration;

    #[test]
    fn pivot_result_has_the_api_fields() {
        let tip = Vec3::new(0.0, -130.0, 0.0);
        let poses: Vec<Rigid> = (0..30)
            .map(|j| {
                let r = rot_x(3.0 * (j as f64 * 0.4).sin()) * rot_y(3.0 * (j as f64 * 0.9).cos());
                let wobble = Vec3::new((j as f64).sin(), (j as f64 * 1.3).cos(), 0.0) * 0.1;
                Rigid { rotation: r, translation: Vec3::new(-235.0, -140.0, -2206.0) - r * tip + wobble }
            })
            .collect();
        let cal = pivot_calibration(&poses).unwrap();
        let wire = PivotCalibrationResult::from(&cal);
        let json = serde_json::to_value(&wire).unwrap();
        for key in [
            "tip",
            "divot",
            "pts_rms_mm",
            "pts_mean_mm",
            "pts_max_mm",
            "component_rms_mm",
            "condition_number",
            "tip_covariance_mm2",
            "frames_used",
            "warnings",
        ] {
            assert!(json.get(key).is_some(), "missing {key}");
        }
        assert_eq!(json["tip_covariance_mm2"].as_array().unwrap().len(), 3);
        assert_eq!(wire.tip_covariance_mm2[0][1], cal.tip_covariance_mm2[(0, 1)]);
        // ±3° swings: poorly conditioned, and the warning is on the wire as text.
        assert!(wire.warnings[0].contains("poorly conditioned"), "{:?}", wire.warnings);
        let back: PivotCalibrationResult = serde_json::from_value(json).unwrap();
        assert_eq!(back, wire);
    }
}
