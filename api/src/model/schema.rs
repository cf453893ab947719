//! The hand-written parts of the OpenAPI document (docs/api.md) for the types
//! of [`super::wire`] whose wire shape no derive can describe:
//!
//! * the model JSON is [`trackerr_core::model::ErrorModel`], a type of the
//!   pure core crate, which has no `utoipa` dependency, and the orphan rule
//!   forbids implementing `ToSchema` for it here: [`ErrorModelDoc`] and the
//!   types below it mirror its serde shape (`reference/table3-model.json`);
//! * [`ModelRef`] and [`ToolRef`] (de)serialise by hand (`try_from`/`into`
//!   a raw object, a name or an object), so their schemas come from the
//!   `*Doc` enums that spell those alternatives out;
//! * `schema_with` functions for the fields whose schema the field attributes
//!   do not give: a nullable array of unique ids, and maps from names to
//!   points (`crate::doc::named_points`).
//!
//! `docs/openapi.json` is generated from these; the server's `openapi` test
//! compares the two.

use super::wire::{ModelRef, ToolRef};
use crate::doc::{LengthUnitDoc, Matrix3, Range2};
use crate::tool::ToolSpec;
use std::borrow::Cow;
use utoipa::openapi::{RefOr, schema::Schema};
use utoipa::{PartialSchema, ToSchema};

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

/// A tool: the name of a stored tool, or tool JSON (schema of [`ToolRef`]).
// Never built (it only describes the schema), so its variants' sizes do not matter.
#[allow(dead_code, clippy::large_enum_variant)]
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

pub(super) fn visible_ids() -> RefOr<Schema> {
    use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, SchemaType, Type};
    ArrayBuilder::new()
        .schema_type(SchemaType::from_iter([Type::Array, Type::Null]))
        .items(ObjectBuilder::new().schema_type(Type::String))
        .min_items(Some(3))
        .unique_items(true)
        .description(Some("Ids of the markers registered (default: every active marker); at least 3, each once."))
        .into()
}

pub(super) fn predict_targets() -> RefOr<Schema> {
    let description =
        "Targets in the tool frame, mm (default: the tool's tip, as `tip`, and its targets); at least one.";
    crate::doc::named_points(description, true, 1)
}

pub(super) fn measured_markers() -> RefOr<Schema> {
    crate::doc::named_points("Measured position per seen marker id, tracker coordinates, mm; at least 3.", false, 3)
}
