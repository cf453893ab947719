//! Tools (rigid bodies) on the wire: the JSON of `reference/bodies/*.json`
//! (docs/api.md, "Tools"), its validation and its conversion to
//! [`trackerr_core::tool::Tool`].

use crate::doc::{LengthUnitDoc, Point3};
use crate::problem::FieldError;
use crate::tracker::check_name;
use serde::{Deserialize, Deserializer, Serialize};
use std::collections::{BTreeMap, HashSet};
use trackerr_core::Vec3;
use trackerr_core::tool::{Marker, NORMAL_TOLERANCE, Tool, ToolError};
use utoipa::ToSchema;

/// Longest accepted marker id, in bytes.
pub const MAX_MARKER_ID_LEN: usize = 128;

/// A tool definition as posted to and served by `/api/v1/tools`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ToolSpec {
    /// Unique name, `[A-Za-z0-9._-]{1,64}`.
    #[schema(pattern = "^[A-Za-z0-9._-]{1,64}$", example = "standard-pointer")]
    pub name: String,
    /// Free text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// Length unit of every coordinate; only `"mm"` is accepted (the default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<LengthUnitDoc>, example = "mm")]
    pub units: Option<String>,
    /// The active markers, at least 3 and not collinear, ids unique across
    /// `markers` and `faulty_markers`; sessions follow this order.
    #[schema(min_items = 3)]
    pub markers: Vec<MarkerSpec>,
    /// Markers that belong to the body but are never seen (kept for reference).
    #[serde(default, deserialize_with = "null_as_default", skip_serializing_if = "Vec::is_empty")]
    #[schema(value_type = Option<Vec<MarkerSpec>>)]
    pub faulty_markers: Vec<MarkerSpec>,
    /// Pointer tip in the tool frame, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Point3>)]
    pub tip: Option<[f64; 3]>,
    /// Unit direction of the pointer's shaft in the tool frame, from the tip
    /// towards the tool origin, as a spin calibration gives it
    /// (docs/method.md §3.3.3); unit length within 1e-3.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Point3>)]
    pub shaft_axis: Option<[f64; 3]>,
    /// Named targets in the tool frame (lens, target, trocar…), mm; names not empty.
    #[serde(default, deserialize_with = "null_as_default", skip_serializing_if = "BTreeMap::is_empty")]
    #[schema(schema_with = tool_targets)]
    pub targets: BTreeMap<String, [f64; 3]>,
    /// Largest angle, degrees, between a marker's normal and its line of sight
    /// at which the tracker still sees the marker (an NDI `.rom` file's
    /// maximum marker angle); in (0, 180]. Where the tool is simulated and has
    /// normals, a marker beyond it is not seen (docs/method.md §5).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0, maximum = 180, example = 90)]
    pub max_marker_angle_deg: Option<f64>,
    /// What the NDI `.rom` file the tool was imported from says besides the
    /// geometry, kept as read.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ndi: Option<NdiToolInfo>,
}

/// The metadata of an NDI `.rom` tool definition (docs/api.md, "Tools").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct NdiToolInfo {
    /// Fewest markers the tracker needs to report the tool.
    pub min_markers: u32,
    /// Largest 3-D fit error the tracker accepts for the tool, mm.
    pub max_error_mm: f64,
    /// Manufacturer, as written in the file.
    pub manufacturer: String,
    /// Part number, as written in the file.
    pub part_number: String,
    /// Marker type code of the file (41: passive sphere).
    pub marker_type: u32,
    /// Tool type code of the file (1: reference, 2: pointer, as public parsers read it).
    pub tool_type: u32,
}

/// One marker (IRED) of a tool.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct MarkerSpec {
    /// Identifier, unique within the tool (active and faulty markers together), 1 to 128 bytes.
    #[schema(example = "P1", min_length = 1, max_length = 128)]
    pub id: String,
    /// Position in the tool frame, mm.
    #[schema(value_type = Point3)]
    pub position: [f64; 3],
    /// Unit surface normal in the tool frame; renormalised when within 1e-3 of unit length.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Point3>)]
    pub normal: Option<[f64; 3]>,
}

fn tool_targets() -> utoipa::openapi::RefOr<utoipa::openapi::Schema> {
    crate::doc::named_points("Named targets in the tool frame (lens, target, trocar…), mm; names not empty.", true, 0)
}

fn null_as_default<'de, D: Deserializer<'de>, T: Default + Deserialize<'de>>(d: D) -> Result<T, D::Error> {
    Ok(Option::<T>::deserialize(d)?.unwrap_or_default())
}

fn finite(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl MarkerSpec {
    /// The core marker (normal as given; [`Tool::new`] renormalises it).
    pub fn to_core(&self) -> Marker {
        Marker { id: self.id.clone(), position: Vec3::from(self.position), normal: self.normal.map(Vec3::from) }
    }

    fn check(&self, field: &str, errors: &mut Vec<FieldError>) {
        if self.id.is_empty() || self.id.len() > MAX_MARKER_ID_LEN {
            errors.push(FieldError::new(format!("{field}.id"), format!("must be 1 to {MAX_MARKER_ID_LEN} bytes")));
        }
        if !finite(&self.position) {
            errors.push(FieldError::new(format!("{field}.position"), "must be finite numbers"));
        }
        if let Some(n) = &self.normal {
            let length = n.iter().map(|x| x * x).sum::<f64>().sqrt();
            if !finite(n) {
                errors.push(FieldError::new(format!("{field}.normal"), "must be finite numbers"));
            } else if (length - 1.0).abs() > NORMAL_TOLERANCE {
                errors.push(FieldError::new(
                    format!("{field}.normal"),
                    format!("must be a unit vector (length 1 within {NORMAL_TOLERANCE}), has length {length}"),
                ));
            }
        }
    }
}

impl ToolSpec {
    /// Every reason to refuse this tool (empty when it is acceptable): name,
    /// units, marker count, unique ids, finite numbers, unit normals and
    /// non-collinear markers. Fields are named as in the JSON, e.g. `markers[2].normal`.
    pub fn validate(&self) -> Vec<FieldError> {
        match self.to_core() {
            Ok(_) => Vec::new(),
            Err(errors) => errors,
        }
    }

    /// Validates (see [`ToolSpec::validate`]) and converts to the core tool
    /// made of the active markers, normals renormalised.
    pub fn to_core(&self) -> Result<Tool, Vec<FieldError>> {
        let mut errors: Vec<FieldError> = check_name("name", &self.name).into_iter().collect();
        if let Some(units) = &self.units
            && units != "mm"
        {
            errors.push(FieldError::new("units", format!("only \"mm\" is supported, got {units:?}")));
        }
        if self.markers.len() < 3 {
            errors.push(FieldError::new(
                "markers",
                format!("a tool needs at least 3 markers, got {}", self.markers.len()),
            ));
        }
        let mut ids = HashSet::new();
        let all = self.markers.iter().enumerate().map(|(i, m)| (format!("markers[{i}]"), m));
        let faulty = self.faulty_markers.iter().enumerate().map(|(i, m)| (format!("faulty_markers[{i}]"), m));
        for (field, marker) in all.chain(faulty) {
            marker.check(&field, &mut errors);
            if !ids.insert(marker.id.as_str()) {
                errors.push(FieldError::new(
                    format!("{field}.id"),
                    format!("marker id {:?} appears more than once", marker.id),
                ));
            }
        }
        if let Some(tip) = &self.tip
            && !finite(tip)
        {
            errors.push(FieldError::new("tip", "must be finite numbers"));
        }
        if let Some(axis) = &self.shaft_axis {
            let length = axis.iter().map(|x| x * x).sum::<f64>().sqrt();
            if !finite(axis) {
                errors.push(FieldError::new("shaft_axis", "must be finite numbers"));
            } else if (length - 1.0).abs() > NORMAL_TOLERANCE {
                errors.push(FieldError::new(
                    "shaft_axis",
                    format!("must be a unit vector (length 1 within {NORMAL_TOLERANCE}), has length {length}"),
                ));
            }
        }
        if let Some(angle) = self.max_marker_angle_deg
            && !(angle > 0.0 && angle <= 180.0)
        {
            errors.push(FieldError::new("max_marker_angle_deg", format!("must be in (0, 180] degrees, got {angle}")));
        }
        if let Some(ndi) = &self.ndi
            && !(ndi.max_error_mm.is_finite() && ndi.max_error_mm >= 0.0)
        {
            errors.push(FieldError::new("ndi.max_error_mm", "must be a finite number, at least 0"));
        }
        for (name, target) in &self.targets {
            if name.is_empty() {
                errors.push(FieldError::new("targets", "target names must not be empty"));
            }
            if !finite(target) {
                errors.push(FieldError::new(format!("targets.{name}"), "must be finite numbers"));
            }
        }
        if !errors.is_empty() {
            return Err(errors);
        }
        let markers = self.markers.iter().map(MarkerSpec::to_core).collect();
        let targets = self.targets.iter().map(|(k, v)| (k.clone(), Vec3::from(*v))).collect();
        Tool::new(self.name.clone(), markers, self.tip.map(Vec3::from), targets).map_err(|e| {
            let field = match &e {
                ToolError::DuplicateId(id) | ToolError::NonFinite(id) | ToolError::NotUnitNormal { id, .. } => self
                    .markers
                    .iter()
                    .position(|m| &m.id == id)
                    .map_or("markers".to_string(), |i| format!("markers[{i}]")),
                _ => "markers".to_string(),
            };
            vec![FieldError::new(field, e.to_string())]
        })
    }

    /// The faulty markers as core markers (never seen; for simulations that model them).
    pub fn faulty_markers_core(&self) -> Vec<Marker> {
        self.faulty_markers.iter().map(MarkerSpec::to_core).collect()
    }

    /// The wire form of a core tool, e.g. a refined reference body.
    pub fn from_core(tool: &Tool, description: Option<String>) -> Self {
        let arr = |v: &Vec3| [v.x, v.y, v.z];
        Self {
            name: tool.name.clone(),
            description,
            units: Some("mm".into()),
            markers: tool
                .markers
                .iter()
                .map(|m| MarkerSpec {
                    id: m.id.clone(),
                    position: arr(&m.position),
                    normal: m.normal.as_ref().map(arr),
                })
                .collect(),
            faulty_markers: Vec::new(),
            tip: tool.tip.as_ref().map(arr),
            shaft_axis: None,
            targets: tool.targets.iter().map(|(k, v)| (k.clone(), arr(v))).collect(),
            max_marker_angle_deg: None,
            ndi: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(id: &str, p: [f64; 3], n: Option<[f64; 3]>) -> MarkerSpec {
        MarkerSpec { id: id.into(), position: p, normal: n }
    }

    fn spec(markers: Vec<MarkerSpec>) -> ToolSpec {
        ToolSpec {
            name: "t".into(),
            description: None,
            units: None,
            markers,
            faulty_markers: vec![],
            tip: None,
            shaft_axis: None,
            targets: BTreeMap::new(),
            max_marker_angle_deg: None,
            ndi: None,
        }
    }

    #[test]
    fn max_marker_angle_is_in_0_180() {
        let ok = vec![m("a", [0.0, 0.0, 0.0], None), m("b", [1.0, 0.0, 0.0], None), m("c", [0.0, 1.0, 0.0], None)];
        for (angle, valid) in [(90.0, true), (180.0, true), (0.0, false), (181.0, false), (f64::NAN, false)] {
            let s = ToolSpec { max_marker_angle_deg: Some(angle), ..spec(ok.clone()) };
            let errors = s.validate();
            assert_eq!(errors.is_empty(), valid, "{angle}: {errors:?}");
            if !valid {
                assert_eq!(errors[0].field, "max_marker_angle_deg");
            }
        }
    }

    #[test]
    fn fields_are_named() {
        let ok = vec![m("a", [0.0, 0.0, 0.0], None), m("b", [1.0, 0.0, 0.0], None), m("c", [0.0, 1.0, 0.0], None)];
        assert!(spec(ok.clone()).validate().is_empty());
        let mut bad = ok.clone();
        bad[2].normal = Some([0.0, 0.0, 2.0]);
        assert_eq!(spec(bad).validate()[0].field, "markers[2].normal");
        let mut dup = spec(ok.clone());
        dup.faulty_markers.push(m("a", [5.0, 5.0, 5.0], None));
        assert_eq!(dup.validate()[0].field, "faulty_markers[0].id");
        let line = vec![m("a", [0.0, 0.0, 0.0], None), m("b", [1.0, 0.0, 0.0], None), m("c", [2.0, 0.0, 0.0], None)];
        assert_eq!(spec(line).validate()[0].field, "markers");
        let mut units = spec(ok);
        units.units = Some("m".into());
        units.name = "bad name".into();
        let fields: Vec<_> = units.validate().into_iter().map(|e| e.field).collect();
        assert_eq!(fields, ["name", "units"]);
    }

    #[test]
    fn shaft_axis_is_a_finite_unit_vector() {
        let ok = vec![m("a", [0.0, 0.0, 0.0], None), m("b", [1.0, 0.0, 0.0], None), m("c", [0.0, 1.0, 0.0], None)];
        for (axis, valid) in [
            ([0.0, 0.6, -0.8], true),
            ([0.0, 0.0, 1.0005], true),
            ([0.0, 0.0, 1.01], false),
            ([0.0, 0.0, 0.0], false),
            ([f64::NAN, 0.0, 1.0], false),
        ] {
            let s = ToolSpec { shaft_axis: Some(axis), ..spec(ok.clone()) };
            let errors = s.validate();
            assert_eq!(errors.is_empty(), valid, "{axis:?}: {errors:?}");
            if !valid {
                assert_eq!(errors[0].field, "shaft_axis");
            }
        }
        // Optional on the wire, and absent when not set.
        let json = serde_json::to_value(spec(ok.clone())).unwrap();
        assert!(json.get("shaft_axis").is_none(), "{json}");
        let back: ToolSpec = serde_json::from_value(serde_json::json!({"name": "t", "markers": json["markers"],
            "shaft_axis": [1.0, 0.0, 0.0]}))
        .unwrap();
        assert_eq!(back.shaft_axis, Some([1.0, 0.0, 0.0]));
    }

    #[test]
    fn near_unit_normals_are_normalised() {
        let ms = vec![
            m("a", [0.0, 0.0, 0.0], Some([0.0, 0.0, 1.0005])),
            m("b", [1.0, 0.0, 0.0], None),
            m("c", [0.0, 1.0, 0.0], None),
        ];
        let tool = spec(ms).to_core().unwrap();
        assert!((tool.markers[0].normal.unwrap().norm() - 1.0).abs() < 1e-15);
    }
}
