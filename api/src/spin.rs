//! Result of the `spin_calibration` job (docs/api.md, "Jobs"; docs/method.md
//! §3.3.3), and of `trackerr spin --json`.

use crate::doc::{Matrix4, Point3};
use crate::tool::ToolSpec;
use serde::{Deserialize, Serialize};
use trackerr_core::geometry::{Mat3, Rigid, Vec3};
use trackerr_core::spin::SpinCalibration;
use utoipa::ToSchema;

/// Result of a spin calibration (docs/method.md §3.3.3): the shaft axis of a
/// tool spun about its shaft with its tip in a divot, and with a tip the
/// tool-tip frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SpinCalibrationResult {
    /// `a`, the unit shaft axis in the tool frame: with a tip, from the tip
    /// towards the tool origin; without, its largest-magnitude component positive.
    pub axis: [f64; 3],
    /// `d`, the unit shaft direction in tracker coordinates (the mean of `R_i a`, normalised).
    pub axis_tracker: [f64; 3],
    /// Covariance of `axis`, tool frame, rad², row major (rank 2: nothing along the axis).
    pub axis_covariance_rad2: [[f64; 3]; 3],
    /// RMS angle between the estimated and the true axis, `sqrt(trace)` of the covariance, degrees.
    pub uncertainty_deg: f64,
    /// Per-pose angular noise estimated from the residuals (per tangent component), degrees.
    pub noise_deg: f64,
    /// RMS spin angle about the axis, relative to the circular mean, degrees.
    pub spin_rms_deg: f64,
    /// Smallest arc holding every pose's spin angle, degrees (under 360).
    pub spin_range_deg: f64,
    /// RMS angle between each pose's shaft direction `R_i a` and `axis_tracker`, degrees.
    pub wobble_deg: f64,
    /// Number of poses used.
    pub frames_used: usize,
    /// The tip used (given, or from the pivot calibration), tool frame, mm; absent without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Point3>)]
    pub tip: Option<[f64; 3]>,
    /// With a tip, the tool-tip frame as the 4×4 transform from tip-frame to
    /// tool coordinates, row major, mm: origin at the tip, z along `axis`,
    /// x the tool's x (or, within 30° of the shaft, y) made perpendicular to z.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Matrix4>)]
    pub tip_frame: Option<[[f64; 4]; 4]>,
    /// With a tip and a tool, the tool with `tip` and `shaft_axis` set, ready
    /// to be posted to `/api/v1/tools` (under its name, or another one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool: Option<ToolSpec>,
}

impl SpinCalibrationResult {
    /// The result of calibration `c` of the tool `tool` (as stored or read):
    /// with a tip, `tool` comes back with the tip and the shaft axis set.
    pub fn new(c: &SpinCalibration, tool: Option<&ToolSpec>) -> Self {
        let tool = c.tip.and(tool).map(|spec| ToolSpec {
            tip: c.tip.as_ref().map(vec3),
            shaft_axis: Some(vec3(&c.axis)),
            ..spec.clone()
        });
        Self {
            axis: vec3(&c.axis),
            axis_tracker: vec3(&c.axis_tracker),
            axis_covariance_rad2: mat3(&c.axis_covariance_rad2),
            uncertainty_deg: c.uncertainty_deg,
            noise_deg: c.noise_deg,
            spin_rms_deg: c.spin_rms_deg,
            spin_range_deg: c.spin_range_deg,
            wobble_deg: c.wobble_deg,
            frames_used: c.frames_used,
            tip: c.tip.as_ref().map(vec3),
            tip_frame: c.tip_frame.as_ref().map(mat4),
            tool,
        }
    }
}

impl From<&SpinCalibration> for SpinCalibrationResult {
    /// Without a tool (no `tool` in the result).
    fn from(c: &SpinCalibration) -> Self {
        Self::new(c, None)
    }
}

fn vec3(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn mat3(m: &Mat3) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[(r, c)]))
}

fn mat4(t: &Rigid) -> [[f64; 4]; 4] {
    let mut m = [[0.0, 0.0, 0.0, 1.0]; 4];
    for (r, row) in m.iter_mut().take(3).enumerate() {
        *row = [t.rotation[(r, 0)], t.rotation[(r, 1)], t.rotation[(r, 2)], t.translation[r]];
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use trackerr_core::geometry::rot_x;
    use trackerr_core::spin::spin_calibration;

    #[test]
    fn spin_result_has_the_api_fields_and_the_tool() {
        // Spun about tool z (the shaft), tip 150 mm down the shaft.
        let tip = Vec3::new(0.0, 0.0, -150.0);
        let poses: Vec<Rigid> = (0..12)
            .map(|j| {
                let r = rot_x(170.0) * trackerr_core::geometry::rot_z(15.0 * j as f64);
                Rigid { rotation: r, translation: Vec3::new(0.0, 0.0, -2000.0) - r * tip }
            })
            .collect();
        let cal = spin_calibration(&poses, Some(tip)).unwrap();
        let spec: ToolSpec = serde_json::from_value(serde_json::json!({"name": "pen", "markers": [
            {"id": "a", "position": [0, 0, 0]}, {"id": "b", "position": [30, 0, 0]}, {"id": "c", "position": [0, 30, 0]}
        ]}))
        .unwrap();
        let wire = SpinCalibrationResult::new(&cal, Some(&spec));
        let json = serde_json::to_value(&wire).unwrap();
        for key in [
            "axis",
            "axis_tracker",
            "axis_covariance_rad2",
            "uncertainty_deg",
            "noise_deg",
            "spin_rms_deg",
            "spin_range_deg",
            "wobble_deg",
            "frames_used",
            "tip",
            "tip_frame",
            "tool",
        ] {
            assert!(json.get(key).is_some(), "missing {key}");
        }
        assert!((Vec3::from(wire.axis) - Vec3::z()).norm() < 1e-12, "{:?}", wire.axis);
        assert_eq!(wire.tip_frame.unwrap()[3], [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(wire.tip_frame.unwrap()[2][3], -150.0);
        let tool = wire.tool.as_ref().unwrap();
        assert_eq!((tool.tip, tool.shaft_axis), (Some(vec3(&tip)), Some(wire.axis)));
        assert_eq!(tool.markers, spec.markers);
        assert!(tool.validate().is_empty(), "{:?}", tool.validate());
        let back: SpinCalibrationResult = serde_json::from_value(json).unwrap();
        assert_eq!(back, wire);
        // Without a tip: no tip, frame or tool.
        let bare = SpinCalibrationResult::new(&spin_calibration(&poses, None).unwrap(), Some(&spec));
        let json = serde_json::to_value(&bare).unwrap();
        assert!(["tip", "tip_frame", "tool"].iter().all(|k| json.get(k).is_none()), "{json}");
    }
}
