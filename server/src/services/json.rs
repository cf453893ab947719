//! JSON values to typed values, following JSON Schema's number model (a
//! number with a zero fractional part, `300.0` or `1e3`, is an integer, as
//! the OpenAPI document's `"type": "integer"` says), with errors that name
//! the field at fault (docs/api.md, "Errors").

use super::Error;
use serde::de::DeserializeOwned;
use serde_json::{Number, Value};

/// Deserialises `value` as `T` after turning integral numbers into integers;
/// 400 naming the field at fault, `prefix` (e.g. `params.`) in front of its path.
pub fn from_json_value<T: DeserializeOwned>(mut value: Value, prefix: &str) -> Result<T, Error> {
    integral_numbers_as_integers(&mut value);
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        let message = e.inner().to_string();
        Error::malformed(field_of(prefix, &path, &message), message)
    })
}

/// The field a deserialisation error at `path` is about: the path itself, or
/// for a missing field (reported at its parent) the field's own path.
fn field_of(prefix: &str, path: &str, message: &str) -> String {
    let at = if path == "." { "" } else { path };
    let named = ["missing field `", "unknown field `", "duplicate field `"]
        .iter()
        .find_map(|start| message.strip_prefix(start))
        .and_then(|rest| rest.split('`').next());
    let full = match (at, named) {
        (p, Some(name)) if p == name || p.ends_with(&format!(".{name}")) => p.to_string(),
        ("", Some(name)) => name.to_string(),
        (p, Some(name)) => format!("{p}.{name}"),
        (p, None) => p.to_string(),
    };
    match (prefix.trim_end_matches('.'), full.as_str()) {
        ("", "") => "body".to_string(),
        (p, "") => p.to_string(),
        ("", f) => f.to_string(),
        (p, f) if f.starts_with('[') => format!("{p}{f}"),
        (p, f) => format!("{p}.{f}"),
    }
}

/// Replaces every floating-point number with a zero fractional part that
/// fits a 64-bit integer by that integer (JSON Schema: `1.0` is an integer).
pub fn integral_numbers_as_integers(value: &mut Value) {
    const TWO_63: f64 = 9_223_372_036_854_775_808.0;
    match value {
        Value::Number(n) if n.is_f64() => {
            let Some(f) = n.as_f64() else { return };
            if f.fract() != 0.0 {
                return;
            }
            if (-TWO_63..TWO_63).contains(&f) {
                *n = Number::from(f as i64);
            } else if (0.0..2.0 * TWO_63).contains(&f) {
                *n = Number::from(f as u64);
            }
        }
        Value::Array(items) => items.iter_mut().for_each(integral_numbers_as_integers),
        Value::Object(map) => map.values_mut().for_each(integral_numbers_as_integers),
        _ => {}
    }
}
