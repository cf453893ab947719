//! The wire types of error models and the real-time services (docs/api.md,
//! "Error models", "Real-time services"; docs/method.md §3.8 and §6): stored
//! model records and activation, model references of job parameters and of
//! `/predict`, and the request and answer bodies of `/predict` and
//! `/correct`, with their serde shape. Their validation is in
//! [`super::validation`], the schemas no derive can give in [`super::schema`].

use super::schema::{ErrorModelDoc, measured_markers, predict_targets, visible_ids};
use crate::doc::{Matrix3, Point3};
use crate::tool::ToolSpec;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::collections::BTreeMap;
use trackerr_core::geometry::{Mat3, Rigid, Vec3};
use trackerr_core::model::ErrorModel;
use utoipa::ToSchema;

/// One stored, versioned error model of a tracker (`GET /models/{id}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ModelRecord {
    /// Database id, unique over all trackers.
    pub id: i64,
    /// 1, 2, … per tracker, in order of creation.
    pub version: i64,
    /// The tracker that owns the model.
    pub tracker: String,
    /// Creation time, RFC 3339 UTC.
    pub created_at: String,
    /// How the model was made, e.g. `{"kind": "import"}` or `{"kind": "job", "job_id": 4}`.
    #[schema(value_type = Object)]
    pub source: serde_json::Value,
    /// The model JSON (format of `reference/table3-model.json`).
    #[schema(value_type = ErrorModelDoc)]
    pub model: ErrorModel,
}

/// Body of `PUT /trackers/{tracker}/active-model`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ActivateModel {
    /// A model of this tracker.
    #[schema(minimum = 1)]
    pub model_id: i64,
}

/// Answer of `PUT /trackers/{tracker}/active-model`: the tracker (with its
/// new `active_model_id`) and the model now active.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ActiveModelChanged {
    /// The tracker, as `GET /trackers/{name}`.
    #[serde(flatten)]
    pub tracker: crate::tracker::Tracker,
    /// The model now active, as `GET /models/{id}`.
    pub active_model: ModelRecord,
}

// ---------------------------------------------------------------------------
// Model references

/// A reference to an error model in job parameters and `/predict` (docs/api.md,
/// "Jobs"): `{"model_id": N}`, `{"builtin": "paper-table3"}` or
/// `{"inline": MODEL}`, each optionally with `"label"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawModelRef", into = "RawModelRef")]
pub struct ModelRef {
    /// Where the model comes from.
    pub source: ModelSource,
    /// The name results use for this model; see [`ModelRef::label_or_default`].
    pub label: Option<String>,
}

/// The three kinds of [`ModelRef`].
#[derive(Debug, Clone, PartialEq)]
pub enum ModelSource {
    /// A stored model, by id.
    ModelId(i64),
    /// A model compiled into the server, e.g. `paper-table3`.
    Builtin(String),
    /// A model given in the request (validated when resolved).
    Inline(Box<ErrorModel>),
}

impl ModelRef {
    /// `{"model_id": id}`.
    pub fn model_id(id: i64) -> Self {
        Self { source: ModelSource::ModelId(id), label: None }
    }

    /// `{"builtin": name}`.
    pub fn builtin(name: impl Into<String>) -> Self {
        Self { source: ModelSource::Builtin(name.into()), label: None }
    }

    /// `{"inline": model}`.
    pub fn inline(model: ErrorModel) -> Self {
        Self { source: ModelSource::Inline(Box::new(model)), label: None }
    }

    /// The same reference with a `label`.
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = Some(label.into());
        self
    }

    /// The label results use (docs/api.md, "Jobs"): the given `label`, else the
    /// builtin's name, `model-<id>`, or `inline-<position>`.
    pub fn label_or_default(&self, position: usize) -> String {
        if let Some(label) = &self.label {
            return label.clone();
        }
        match &self.source {
            ModelSource::ModelId(id) => format!("model-{id}"),
            ModelSource::Builtin(name) => name.clone(),
            ModelSource::Inline(_) => format!("inline-{position}"),
        }
    }
}

/// The object form of a [`ModelRef`]: exactly one of the three keys.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModelRef {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    model_id: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    builtin: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    inline: Option<Box<ErrorModel>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    label: Option<String>,
}

impl TryFrom<RawModelRef> for ModelRef {
    type Error = String;

    fn try_from(r: RawModelRef) -> Result<Self, String> {
        let source = match (r.model_id, r.builtin, r.inline) {
            (Some(id), None, None) => ModelSource::ModelId(id),
            (None, Some(name), None) => ModelSource::Builtin(name),
            (None, None, Some(model)) => ModelSource::Inline(model),
            _ => return Err("a model reference needs exactly one of `model_id`, `builtin` or `inline`".into()),
        };
        Ok(Self { source, label: r.label })
    }
}

impl From<ModelRef> for RawModelRef {
    fn from(r: ModelRef) -> Self {
        let mut raw = RawModelRef { model_id: None, builtin: None, inline: None, label: r.label };
        match r.source {
            ModelSource::ModelId(id) => raw.model_id = Some(id),
            ModelSource::Builtin(name) => raw.builtin = Some(name),
            ModelSource::Inline(model) => raw.inline = Some(model),
        }
        raw
    }
}

// ---------------------------------------------------------------------------
// Real-time services

/// A rigid transform `x = R·p + T` (tool to tracker coordinates).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Pose {
    /// `R`, a proper rotation, row major.
    #[schema(value_type = Matrix3)]
    pub rotation: [[f64; 3]; 3],
    /// `T`, mm.
    #[schema(value_type = Point3)]
    pub translation: [f64; 3],
}

impl Pose {
    /// The core transform.
    pub fn to_core(&self) -> Rigid {
        Rigid { rotation: Mat3::from_fn(|r, c| self.rotation[r][c]), translation: Vec3::from(self.translation) }
    }

    /// The wire form of a core transform.
    pub fn from_core(r: &Rigid) -> Self {
        Self { rotation: mat3(&r.rotation), translation: vec3(&r.translation) }
    }
}

/// A tool given by name (a stored tool) or as tool JSON (docs/api.md, "Tools").
#[derive(Debug, Clone, PartialEq)]
pub enum ToolRef {
    /// A stored tool.
    Name(String),
    /// A tool defined in the request (validated like `POST /tools`).
    Spec(Box<ToolSpec>),
}

impl<'de> Deserialize<'de> for ToolRef {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        match serde_json::Value::deserialize(d)? {
            serde_json::Value::String(name) => Ok(Self::Name(name)),
            v @ serde_json::Value::Object(_) => {
                ToolSpec::deserialize(v).map(|s| Self::Spec(Box::new(s))).map_err(D::Error::custom)
            }
            _ => Err(D::Error::custom("`tool` must be a tool name or a tool object")),
        }
    }
}

impl Serialize for ToolRef {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Name(name) => name.serialize(s),
            Self::Spec(spec) => spec.serialize(s),
        }
    }
}

/// Body of `POST /predict`: first-order TRE of targets of a tool at a pose
/// under a model (docs/method.md §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PredictRequest {
    /// Tool name or tool JSON.
    pub tool: ToolRef,
    /// The error model.
    pub model: ModelRef,
    /// The tool's pose in tracker coordinates.
    pub pose: Pose,
    /// Ids of the markers registered (default: every active marker); at least 3, each once.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(schema_with = visible_ids)]
    pub visible: Option<Vec<String>>,
    /// Targets in the tool frame, mm (default: the tool's tip, as `tip`, and its targets); at least one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(schema_with = predict_targets)]
    pub targets: Option<BTreeMap<String, [f64; 3]>>,
}

/// The predicted error at one target, tracker coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TargetError {
    /// `TRE_sys = Σ_i C_i f(θ_i, φ_i)`, mm: the systematic bias.
    #[schema(value_type = Point3)]
    pub bias_mm: [f64; 3],
    /// `Σ_TRE = Σ_i C_i Σ C_iᵀ`, mm², row major: the random part.
    #[schema(value_type = Matrix3)]
    pub covariance_mm2: [[f64; 3]; 3],
    /// `sqrt(|bias|² + tr Σ_TRE)`, mm: expected RMS TRE.
    pub rms_mm: f64,
}

impl From<&trackerr_core::prediction::TargetPrediction> for TargetError {
    fn from(p: &trackerr_core::prediction::TargetPrediction) -> Self {
        Self { bias_mm: vec3(&p.bias), covariance_mm2: mat3(&p.covariance), rms_mm: p.rms }
    }
}

/// Answer of `POST /predict`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct PredictResponse {
    /// The model's label (see model references).
    pub model: String,
    /// Ids of the markers registered.
    pub visible: Vec<String>,
    /// The prediction per target name.
    pub targets: BTreeMap<String, TargetError>,
    /// Visible markers whose θ, φ lie outside the model's `domain`: the
    /// systematic error was evaluated at the clamped angles
    /// (docs/method.md §4, "Domain"); empty when none.
    pub clamped_markers: Vec<String>,
    /// What the caller should know (the clamp, with each marker's angles); empty when nothing.
    pub warnings: Vec<String>,
}

/// Body of `POST /trackers/{tracker}/correct`: one measured frame (docs/method.md §3.8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CorrectRequest {
    /// A stored tool.
    pub tool: String,
    /// Measured position per seen marker id, tracker coordinates, mm; at
    /// least 3. Give either `markers` or `pose`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(schema_with = measured_markers, required = false)]
    pub markers: Option<BTreeMap<String, [f64; 3]>>,
    /// The tool's pose as the tracker reported it, instead of `markers`: it is
    /// corrected as docs/method.md §3.8.1 fixes, with every active marker of
    /// the tool as seen.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<Pose>,
    /// A model of this tracker to use instead of the active one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1)]
    pub model_id: Option<i64>,
}

/// Answer of `POST /trackers/{tracker}/correct`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CorrectResponse {
    /// `x_m − f(θ, φ)` per given marker (the measurement itself when the model has no systematic part).
    #[schema(value_type = BTreeMap<String, Point3>)]
    pub corrected: BTreeMap<String, [f64; 3]>,
    /// Registration of the tool onto the corrected markers.
    pub pose: Pose,
    /// RMS FRE of the corrected markers, mm; 0 for a `pose`, whose markers
    /// are placed at the corrected pose (nothing measured is registered).
    pub fre_mm: f64,
    /// The model used.
    pub model_id: i64,
    /// For a `pose`: the largest distance, over the tool's markers, tip and
    /// targets, between the registration of the corrected markers displaced
    /// by f and the reported pose (its rotation made exact, the nearest
    /// rotation), mm (docs/method.md §3.8.1); absent for `markers`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_residual_mm: Option<f64>,
    /// Correction passes made (0 without a systematic part).
    pub iterations: usize,
    /// Whether the pose settled within the tolerance (always true without a systematic part).
    pub converged: bool,
    /// The RMS FRE the model's random part predicts for this pose and these
    /// markers, mm (docs/method.md §6); `null` for a model without a random part.
    pub expected_fre_mm: Option<f64>,
    /// Given markers whose θ, φ at the corrected pose lie outside the
    /// model's `domain`: their correction used the clamped angles
    /// (docs/method.md §4, "Domain"); empty when none.
    pub clamped_markers: Vec<String>,
    /// Why the frame may not be the tool (an FRE far above `expected_fre_mm`,
    /// a correction that did not settle) and which markers needed the
    /// domain clamp; empty for a plausible frame inside the domain.
    pub warnings: Vec<String>,
}

fn vec3(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn mat3(m: &Mat3) -> [[f64; 3]; 3] {
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn model_refs_round_trip() {
        for v in [
            json!({"model_id": 3}),
            json!({"builtin": "paper-table3", "label": "truth"}),
            json!({"inline": serde_json::to_value(ErrorModel::paper_table3()).unwrap()}),
        ] {
            let r: ModelRef = serde_json::from_value(v.clone()).unwrap();
            assert_eq!(serde_json::to_value(&r).unwrap(), v);
        }
        let r: ModelRef = serde_json::from_value(json!({"model_id": 3})).unwrap();
        assert_eq!(r.label_or_default(0), "model-3");
        assert_eq!(ModelRef::builtin("paper-table3").label_or_default(2), "paper-table3");
        assert_eq!(ModelRef::inline(ErrorModel::paper_table3()).label_or_default(2), "inline-2");
        assert_eq!(ModelRef::model_id(1).with_label("x").label_or_default(0), "x");
        for bad in [json!({}), json!({"model_id": 1, "builtin": "paper-table3"}), json!({"modelid": 1})] {
            assert!(serde_json::from_value::<ModelRef>(bad).is_err());
        }
        assert!(ModelRef::model_id(1).with_label(" ").check_label().is_some());
    }

    #[test]
    fn tool_refs() {
        assert_eq!(serde_json::from_value::<ToolRef>(json!("composite")).unwrap(), ToolRef::Name("composite".into()));
        assert!(serde_json::from_value::<ToolRef>(json!(3)).is_err());
        assert!(serde_json::from_value::<ToolRef>(json!({"name": "x"})).is_err());
    }
}
