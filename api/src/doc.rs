//! Schema-only types of the OpenAPI document: fixed-length number arrays
//! (`[f64; 3]`, 3×3 and 4×4 matrices), which the derive cannot bound inside
//! maps and nested arrays. Use them with `#[schema(value_type = ...)]`.

use std::borrow::Cow;
use utoipa::openapi::schema::{ArrayBuilder, KnownFormat, ObjectBuilder, SchemaFormat, Type};
use utoipa::openapi::{RefOr, Schema};
use utoipa::{PartialSchema, ToSchema};

fn number() -> ObjectBuilder {
    ObjectBuilder::new().schema_type(Type::Number).format(Some(SchemaFormat::KnownFormat(KnownFormat::Double)))
}

fn array_of(item: impl Into<RefOr<Schema>>, n: usize, description: &str) -> RefOr<Schema> {
    let item: RefOr<Schema> = item.into();
    ArrayBuilder::new().items(item).min_items(Some(n)).max_items(Some(n)).description(Some(description)).into()
}

/// The units of length accepted: only `"mm"`.
#[derive(ToSchema)]
#[schema(as = LengthUnit)]
#[allow(dead_code)]
pub enum LengthUnitDoc {
    /// Millimetres.
    #[serde(rename = "mm")]
    Mm,
}

/// A map of names (not empty) to [`Point3`]s, or `null` when `nullable`,
/// with at least `min` entries.
pub fn named_points(description: &str, nullable: bool, min: usize) -> RefOr<Schema> {
    use utoipa::openapi::schema::{AdditionalProperties, SchemaType};
    let schema_type = if nullable { SchemaType::from_iter([Type::Object, Type::Null]) } else { Type::Object.into() };
    ObjectBuilder::new()
        .schema_type(schema_type)
        .description(Some(description))
        .additional_properties(Some(AdditionalProperties::RefOr(RefOr::Ref(utoipa::openapi::Ref::from_schema_name(
            "Point3",
        )))))
        .property_names(Some(ObjectBuilder::new().schema_type(Type::String).min_length(Some(1))))
        .min_properties((min > 0).then_some(min))
        .into()
}

macro_rules! fixed_array {
    ($(#[$doc:meta])* $ty:ident, $name:literal, $schema:expr) => {
        $(#[$doc])*
        pub struct $ty;

        impl PartialSchema for $ty {
            fn schema() -> RefOr<Schema> {
                $schema
            }
        }

        impl ToSchema for $ty {
            fn name() -> Cow<'static, str> {
                Cow::Borrowed($name)
            }
        }
    };
}

fixed_array!(
    /// `[x, y, z]`.
    Point3,
    "Point3",
    array_of(number(), 3, "`[x, y, z]`: exactly 3 numbers")
);
fixed_array!(
    /// `[min, max]`.
    Range2,
    "Range2",
    array_of(number(), 2, "`[min, max]`: exactly 2 numbers")
);
fixed_array!(
    /// A 3×3 matrix, row major.
    Matrix3,
    "Matrix3",
    array_of(array_of(number(), 3, "3 numbers"), 3, "3 rows of 3 numbers, row major")
);
fixed_array!(
    /// A 4×4 matrix, row major.
    Matrix4,
    "Matrix4",
    array_of(array_of(number(), 4, "4 numbers"), 4, "4 rows of 4 numbers, row major")
);
