//! Error models on the wire (docs/api.md, "Error models"), model references of job
//! parameters and of `/predict`, and the bodies of the real-time services
//! (docs/api.md, "Real-time services"; docs/method.md §3.8 and §6).
//!
//! The model JSON itself is [`trackerr_core::model::ErrorModel`] with its
//! serde shape (`reference/table3-model.json`); the `*Doc` types below only
//! describe that shape in the OpenAPI document.

use crate::doc::{LengthUnitDoc, Matrix3, Point3, Range2};
use crate::problem::FieldError;
use crate::tool::ToolSpec;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::borrow::Cow;
use std::collections::BTreeMap;
use trackerr_core::geometry::{Mat3, Rigid, Vec3};
use trackerr_core::model::ErrorModel;
use utoipa::openapi::{RefOr, schema::Schema};
use utoipa::{PartialSchema, ToSchema};

/// Longest accepted model label, in bytes.
pub const MAX_LABEL_LEN: usize = 128;
/// Longest accepted model `name`, in bytes.
pub const MAX_MODEL_NAME_LEN: usize = 128;
/// Longest accepted model `description`, in bytes.
pub const MAX_MODEL_DESCRIPTION_LEN: usize = 10_000;

/// Largest magnitude of a random-part covariance entry, mm². The FLE of an
/// optical tracker is about 0.1–0.3 mm RMS (σ² ≈ 0.01–0.1 mm²); 100 mm²
/// (σ = 10 mm) is far beyond any working tracker, and bounding the entries
/// keeps every simulated position and sum of squares finite (a 1e300 mm²
/// covariance makes the simulations produce only `null`s).
pub const MAX_COVARIANCE_MM2: f64 = 100.0;
/// Largest magnitude of the systematic error `f(θ, φ)` anywhere on the
/// model's domain, mm: the paper's systematic errors are below 1 mm, and
/// 100 mm is more than the size of a marker body, so a larger value is a
/// mistake (e.g. coefficients in the wrong unit), not a tracker.
pub const MAX_SYSTEMATIC_MM: f64 = 100.0;
/// Largest magnitude of a domain bound, degrees: θ and φ are angles of the
/// marker normal to the camera, within ±180°.
pub const MAX_DOMAIN_DEG: f64 = 180.0;

/// Points of each axis of the grid on which [`physical_bounds`] evaluates
/// the systematic function.
const SYSTEMATIC_GRID: usize = 13;

/// The refusals of a model that [`ErrorModel::validate`] accepts but whose
/// numbers are beyond the physical bounds above ([`MAX_COVARIANCE_MM2`],
/// [`MAX_SYSTEMATIC_MM`] on a grid of the domain, [`MAX_DOMAIN_DEG`]).
pub fn physical_bounds(model: &ErrorModel) -> Vec<FieldError> {
    let mut errors = Vec::new();
    if let Some(r) = &model.random {
        for (i, row) in r.covariance.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                if v.abs() > MAX_COVARIANCE_MM2 {
                    errors.push(FieldError::new(
                        format!("random.covariance[{i}][{j}]"),
                        format!("must be at most {MAX_COVARIANCE_MM2} mm² in magnitude (σ ≤ 10 mm), got {v:e}"),
                    ));
                }
            }
        }
    }
    if let Some(s) = &model.systematic {
        let d = &s.domain;
        if d.theta.iter().chain(&d.phi).any(|v| v.abs() > MAX_DOMAIN_DEG) {
            errors.push(FieldError::new("systematic.domain", format!("angles must be within ±{MAX_DOMAIN_DEG}°")));
            return errors;
        }
        let at = |r: &[f64; 2], k: usize| r[0] + (r[1] - r[0]) * k as f64 / (SYSTEMATIC_GRID - 1) as f64;
        let largest = (0..SYSTEMATIC_GRID)
            .flat_map(|a| (0..SYSTEMATIC_GRID).map(move |b| (a, b)))
            .map(|(a, b)| s.eval(at(&d.theta, a), at(&d.phi, b)).amax())
            .fold(0.0, |m: f64, v| if v.is_nan() { f64::INFINITY } else { m.max(v) });
        if largest > MAX_SYSTEMATIC_MM {
            errors.push(FieldError::new(
                "systematic.coefficients",
                format!("f(θ, φ) reaches {largest:e} mm on the domain; at most {MAX_SYSTEMATIC_MM} mm is accepted"),
            ));
        }
    }
    errors
}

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

/// Every reason to refuse a model for import or use (empty when acceptable):
/// [`ErrorModel::validate`], the [`physical_bounds`], and length limits of
/// `name` and `description`.
/// Fields are named as in the model JSON, e.g. `systematic.coefficients.x[3]`.
pub fn validate_model(model: &ErrorModel) -> Vec<FieldError> {
    let mut errors = Vec::new();
    if model.name.as_ref().is_some_and(|n| n.len() > MAX_MODEL_NAME_LEN) {
        errors.push(FieldError::new("name", format!("must be at most {MAX_MODEL_NAME_LEN} bytes")));
    }
    if model.description.as_ref().is_some_and(|d| d.len() > MAX_MODEL_DESCRIPTION_LEN) {
        errors.push(FieldError::new("description", format!("must be at most {MAX_MODEL_DESCRIPTION_LEN} bytes")));
    }
    match model.validate() {
        Err(e) => errors.push(FieldError::new(e.field, e.message)),
        Ok(()) => errors.extend(physical_bounds(model)),
    }
    errors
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

    /// The refusal of a given label that is empty or longer than [`MAX_LABEL_LEN`].
    pub fn check_label(&self) -> Option<FieldError> {
        let label = self.label.as_ref()?;
        (label.trim().is_empty() || label.len() > MAX_LABEL_LEN)
            .then(|| FieldError::new("label", format!("must be 1 to {MAX_LABEL_LEN} bytes, not blank")))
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

/// A reference to an error model: `{"model_id": N}`, `{"builtin": "paper-table3"}` or
/// `{"inline": MODEL}`, each optionally with `"label"` (schema of [`ModelRef`]).
#[allow(dead_code)]
#[derive(ToSchema)]
#[serde(untagged, deny_unknown_fields)]
#[schema(as = ModelRef)]
enum ModelRefDoc {
    /// A stored model.
    ModelId {
        /// Model id.
        #[schema(minimum = 1)]
        model_id: i64,
        /// Name used in results (default `model-<id>`); 1 to 128 bytes, not blank.
        #[schema(min_length = 1, max_length = 128, pattern = r"\S")]
        label: Option<String>,
    },
    /// A builtin model.
    Builtin {
        /// `paper-table3`.
        #[schema(example = "paper-table3")]
        builtin: String,
        /// Name used in results (default: the builtin's name); 1 to 128 bytes, not blank.
        #[schema(min_length = 1, max_length = 128, pattern = r"\S")]
        label: Option<String>,
    },
    /// A model in the request.
    Inline {
        /// The model JSON.
        inline: Box<ErrorModelDoc>,
        /// Name used in results (default `inline-<n>`, n its position); 1 to 128 bytes, not blank.
        #[schema(min_length = 1, max_length = 128, pattern = r"\S")]
        label: Option<String>,
    },
}

impl PartialSchema for ModelRef {
    /// [`ModelRefDoc`]'s, each alternative closed (`additionalProperties:
    /// false`, as the reference refuses unknown keys).
    fn schema() -> RefOr<Schema> {
        use utoipa::openapi::schema::AdditionalProperties;
        let mut schema = ModelRefDoc::schema();
        if let RefOr::T(Schema::OneOf(one_of)) = &mut schema {
            for item in &mut one_of.items {
                if let RefOr::T(Schema::Object(object)) = item {
                    object.additional_properties = Some(Box::new(AdditionalProperties::FreeForm(false)));
                }
            }
        }
        schema
    }
}

impl ToSchema for ModelRef {
    fn name() -> Cow<'static, str> {
        ModelRefDoc::name()
    }

    fn schemas(schemas: &mut Vec<(String, RefOr<Schema>)>) {
        ModelRefDoc::schemas(schemas);
    }
}

// ---------------------------------------------------------------------------
// Schema-only mirror of the model JSON (trackerr_core::model::ErrorModel).

/// An error model (format of `reference/table3-model.json`): a systematic
/// part `f(θ, φ)` and/or a random part; either may be `null`.
#[allow(dead_code)]
#[derive(ToSchema)]
#[schema(as = ErrorModel)]
pub struct ErrorModelDoc {
    /// Optional name, e.g. `paper-table3`; at most 128 bytes.
    #[schema(max_length = 128)]
    name: Option<String>,
    /// Optional description; at most 10,000 bytes.
    #[schema(max_length = 10000)]
    description: Option<String>,
    /// Units; default `{"length": "mm", "angle": "deg"}`, the only ones accepted.
    #[serde(default)]
    units: UnitsDoc,
    /// The systematic function (paper eq. 17), or `null`.
    systematic: Option<SystematicDoc>,
    /// The random part (paper §6.1.1), or `null`.
    random: Option<RandomDoc>,
}

/// Units of a model.
#[allow(dead_code)]
#[derive(ToSchema)]
#[schema(as = ModelUnits)]
struct UnitsDoc {
    /// `mm`.
    length: LengthUnitDoc,
    /// `deg`.
    angle: AngleUnitDoc,
}

/// The unit of angles accepted: only `"deg"`.
#[allow(dead_code)]
#[derive(ToSchema)]
#[schema(as = AngleUnit)]
enum AngleUnitDoc {
    /// Degrees.
    #[serde(rename = "deg")]
    Deg,
}

/// Kind of a systematic part: only `"polynomial"`.
#[allow(dead_code)]
#[derive(ToSchema)]
#[schema(as = SystematicKind)]
enum SystematicKindDoc {
    /// A polynomial in θ, φ.
    #[serde(rename = "polynomial")]
    Polynomial,
}

/// Kind of a random part: only `"normal"`.
#[allow(dead_code)]
#[derive(ToSchema)]
#[schema(as = RandomKind)]
enum RandomKindDoc {
    /// Zero-mean normal.
    #[serde(rename = "normal")]
    Normal,
}

/// `f(θ, φ) = Σ_t c_{k,t} θ^a φ^b` per tracker axis k, angles in degrees.
#[allow(dead_code)]
#[derive(ToSchema)]
#[schema(as = SystematicPart)]
struct SystematicDoc {
    /// `polynomial`.
    kind: SystematicKindDoc,
    /// The terms, named by exponents, in coefficient order; each term once.
    #[schema(min_items = 1)]
    terms: Vec<TermDoc>,
    /// One coefficient per term, per axis (mm / deg^(a+b)).
    coefficients: AxisCoefficientsDoc,
    /// Angles (degrees) over which the function was fitted.
    domain: DomainDoc,
}

/// One polynomial term `θ^theta φ^phi`.
#[allow(dead_code)]
#[derive(ToSchema)]
#[schema(as = PolynomialTerm)]
struct TermDoc {
    /// Exponent of θ (0..6).
    #[schema(minimum = 0, maximum = 6)]
    theta: u32,
    /// Exponent of φ (0..6).
    #[schema(minimum = 0, maximum = 6)]
    phi: u32,
}

/// Coefficients per tracker axis, one per term.
#[allow(dead_code)]
#[derive(ToSchema)]
#[schema(as = AxisCoefficients)]
struct AxisCoefficientsDoc {
    /// X.
    #[schema(min_items = 1)]
    x: Vec<f64>,
    /// Y.
    #[schema(min_items = 1)]
    y: Vec<f64>,
    /// Z.
    #[schema(min_items = 1)]
    z: Vec<f64>,
}

/// `[min, max]` of θ and φ, degrees.
#[allow(dead_code)]
#[derive(ToSchema)]
#[schema(as = AngleDomain)]
struct DomainDoc {
    /// θ range, min < max.
    #[schema(value_type = Range2)]
    theta: [f64; 2],
    /// φ range, min < max.
    #[schema(value_type = Range2)]
    phi: [f64; 2],
}

/// Zero-mean normal FLE, full covariance in tracker coordinates.
#[allow(dead_code)]
#[derive(ToSchema)]
#[schema(as = RandomPart)]
struct RandomDoc {
    /// `normal`.
    kind: RandomKindDoc,
    /// 3×3 covariance, row major, mm²: symmetric, positive semi-definite.
    #[schema(value_type = Matrix3)]
    covariance: [[f64; 3]; 3],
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

/// A tool: the name of a stored tool, or tool JSON (schema of [`ToolRef`]).
#[allow(dead_code)]
#[derive(ToSchema)]
#[serde(untagged)]
#[schema(as = ToolRef)]
enum ToolRefDoc {
    /// The name of a stored tool.
    Name(String),
    /// Tool JSON.
    Spec(ToolSpec),
}

impl PartialSchema for ToolRef {
    fn schema() -> RefOr<Schema> {
        ToolRefDoc::schema()
    }
}

impl ToSchema for ToolRef {
    fn name() -> Cow<'static, str> {
        ToolRefDoc::name()
    }

    fn schemas(schemas: &mut Vec<(String, RefOr<Schema>)>) {
        ToolRefDoc::schemas(schemas);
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

fn visible_ids() -> RefOr<Schema> {
    use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, SchemaType, Type};
    ArrayBuilder::new()
        .schema_type(SchemaType::from_iter([Type::Array, Type::Null]))
        .items(ObjectBuilder::new().schema_type(Type::String))
        .min_items(Some(3))
        .unique_items(true)
        .description(Some("Ids of the markers registered (default: every active marker); at least 3, each once."))
        .into()
}

fn predict_targets() -> RefOr<Schema> {
    let description =
        "Targets in the tool frame, mm (default: the tool's tip, as `tip`, and its targets); at least one.";
    crate::doc::named_points(description, true, 1)
}

fn measured_markers() -> RefOr<Schema> {
    crate::doc::named_points("Measured position per seen marker id, tracker coordinates, mm; at least 3.", false, 3)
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
}

/// Body of `POST /trackers/{tracker}/correct`: one measured frame (docs/method.md §3.8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CorrectRequest {
    /// A stored tool.
    pub tool: String,
    /// Measured position per seen marker id, tracker coordinates, mm; at least 3.
    #[schema(schema_with = measured_markers)]
    pub markers: BTreeMap<String, [f64; 3]>,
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
    /// RMS FRE of the corrected markers, mm.
    pub fre_mm: f64,
    /// The model used.
    pub model_id: i64,
    /// Correction passes made (0 without a systematic part).
    pub iterations: usize,
    /// Whether the pose settled within the tolerance (always true without a systematic part).
    pub converged: bool,
    /// The RMS FRE the model's random part predicts for this pose and these
    /// markers, mm (docs/method.md §6); `null` for a model without a random part.
    pub expected_fre_mm: Option<f64>,
    /// Why the frame may not be the tool (an FRE far above `expected_fre_mm`,
    /// a correction that did not settle); empty for a plausible frame.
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
