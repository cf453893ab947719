//! Request extractors whose rejections are [`ApiError`]s naming the field at
//! fault, so that every refused path, query or body is answered with
//! problem+json (`errors: [{"field", "message"}]`).
//!
//! JSON bodies follow JSON Schema's number model: a number with a zero
//! fractional part (`300.0`, `1e3`) is an integer, so it is accepted where an
//! integer is expected, as the OpenAPI document's `"type": "integer"` says.

use super::error::ApiError;
use axum::body::Bytes;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{FromRequest, FromRequestParts, Path, Query, RawPathParams, Request};
use axum::http::request::Parts;
use axum::http::{HeaderMap, header};
use serde::de::DeserializeOwned;
use serde_json::Value;

/// A JSON body parsed as `T`, with problem+json rejections: 415 without a
/// JSON `Content-Type`, 413 over the body limit, 400 for a body that does not
/// parse (field `body`) or a field of the wrong type, unknown or missing
/// (field named as in the body, e.g. `markers[2].position`).
#[derive(Debug, Clone, Copy, Default)]
pub struct ApiJson<T>(pub T);

/// A JSON body parsed as `T` that also keeps its text, for resources stored
/// exactly as given (tools). Rejections as for [`ApiJson`].
#[derive(Debug, Clone)]
pub struct RawJson<T> {
    /// The parsed body.
    pub value: T,
    /// The body text, surrounding whitespace trimmed.
    pub text: String,
}

/// The media type of the request's `Content-Type`, lower case, parameters
/// such as `; charset=utf-8` dropped (empty when there is none).
pub fn media_type(headers: &HeaderMap) -> String {
    let value = headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("");
    value.split(';').next().unwrap_or("").trim().to_ascii_lowercase()
}

/// Whether `headers` declare a JSON body (`application/json` or `application/*+json`).
pub fn is_json_content_type(headers: &HeaderMap) -> bool {
    let essence = media_type(headers);
    essence == "application/json" || (essence.starts_with("application/") && essence.ends_with("+json"))
}

/// The text of a JSON request body: 415 without a JSON `Content-Type`, 413
/// over the limit, 400 when it is not UTF-8.
async fn json_text<S: Send + Sync>(req: Request, state: &S) -> Result<String, ApiError> {
    if !is_json_content_type(req.headers()) {
        return Err(ApiError::UnsupportedMediaType("expected a request with `Content-Type: application/json`".into()));
    }
    let bytes = Bytes::from_request(req, state).await?;
    String::from_utf8(bytes.into()).map_err(|e| ApiError::malformed("body", format!("not UTF-8: {e}")))
}

/// Parses JSON text as `T` (see [`from_json_value`]); 400 naming `body` when
/// it is not JSON.
pub fn from_json_text<T: DeserializeOwned>(text: &str) -> Result<T, ApiError> {
    let value: Value =
        serde_json::from_str(text).map_err(|e| ApiError::malformed("body", format!("not valid JSON: {e}")))?;
    from_json_value(value, "")
}

pub use crate::services::json::{from_json_value, integral_numbers_as_integers};

impl<T: DeserializeOwned, S: Send + Sync> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let text = json_text(req, state).await?;
        Ok(Self(from_json_text(&text)?))
    }
}

impl<T: DeserializeOwned, S: Send + Sync> FromRequest<S> for RawJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let text = json_text(req, state).await?;
        let value = from_json_text(&text)?;
        Ok(Self { value, text: text.trim().to_string() })
    }
}

/// `axum::extract::Path` whose rejection is a 400 naming the path parameter.
#[derive(Debug, Clone, Copy, Default)]
pub struct ApiPath<T>(pub T);

impl<T: DeserializeOwned + Send, S: Send + Sync> FromRequestParts<S> for ApiPath<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        match Path::<T>::from_request_parts(parts, state).await {
            Ok(Path(value)) => Ok(Self(value)),
            Err(rejection) => Err(path_error(rejection, parts, state).await),
        }
    }
}

fn describe_type(expected: &str) -> String {
    match expected {
        "i64" | "u64" | "i32" | "u32" | "usize" => "a 64-bit integer".to_string(),
        other => format!("of type {other}"),
    }
}

async fn path_error<S: Send + Sync>(rejection: PathRejection, parts: &mut Parts, state: &S) -> ApiError {
    use axum::extract::path::ErrorKind;
    let PathRejection::FailedToDeserializePathParams(e) = rejection else {
        return ApiError::internal(rejection.body_text());
    };
    // The name of a route's only parameter, for errors that do not carry it.
    let only_key = match RawPathParams::from_request_parts(parts, state).await {
        Ok(params) => match params.iter().collect::<Vec<_>>().as_slice() {
            [(key, _)] => (*key).to_string(),
            _ => "path".to_string(),
        },
        Err(_) => "path".to_string(),
    };
    match e.kind() {
        ErrorKind::ParseErrorAtKey { key, value, expected_type } => {
            ApiError::malformed(key.clone(), format!("{value:?} is not {}", describe_type(expected_type)))
        }
        ErrorKind::ParseError { value, expected_type } => {
            ApiError::malformed(only_key, format!("{value:?} is not {}", describe_type(expected_type)))
        }
        ErrorKind::InvalidUtf8InPathParam { key } => ApiError::malformed(key.clone(), "not UTF-8 once percent-decoded"),
        ErrorKind::UnsupportedType { .. } => ApiError::internal(e.body_text()),
        _ => ApiError::malformed(only_key, e.body_text()),
    }
}

/// `axum::extract::Query` whose rejection is a 400 naming the query parameter.
#[derive(Debug, Clone, Copy, Default)]
pub struct ApiQuery<T>(pub T);

impl<T: DeserializeOwned, S: Send + Sync> FromRequestParts<S> for ApiQuery<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        Query::<T>::try_from_uri(&parts.uri).map(|Query(q)| Self(q)).map_err(query_error)
    }
}

/// The 400 of a query that does not deserialise: axum's text is
/// `Failed to deserialize query string: <param>: <reason>` (or the reason
/// alone, naming the parameter in backticks).
pub fn query_error(rejection: QueryRejection) -> ApiError {
    let text = rejection.body_text();
    let reason = text.strip_prefix("Failed to deserialize query string: ").unwrap_or(&text);
    let is_name = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_');
    let (field, message) = match reason.split_once(": ") {
        Some((name, message)) if is_name(name) => (name.to_string(), message.to_string()),
        _ => {
            let named = reason.split('`').nth(1).filter(|n| is_name(n));
            (named.unwrap_or("query").to_string(), reason.to_string())
        }
    };
    ApiError::malformed(field, message)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;
    use serde_json::json;
    use trackerr_api::problem::FieldError;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        position: [f64; 3],
        count: u32,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Outer {
        id: i64,
        markers: Vec<Inner>,
    }

    fn fields(e: ApiError) -> Vec<FieldError> {
        match e {
            ApiError::Malformed(errors) => errors,
            other => panic!("expected a 400 naming fields, got {other:?}"),
        }
    }

    #[test]
    fn integral_floats_are_integers() {
        let o: Outer =
            from_json_value(json!({"id": 300.0, "markers": [{"position": [1, 2.5, 3], "count": 1e2}]}), "").unwrap();
        assert_eq!((o.id, o.markers[0].count, o.markers[0].position), (300, 100, [1.0, 2.5, 3.0]));
        let mut big = json!([1e300, -0.0, 1.5, 18446744073709549568.0]);
        integral_numbers_as_integers(&mut big);
        assert_eq!(big, json!([1e300, 0, 1.5, 18446744073709549568u64]));
    }

    #[test]
    fn errors_name_the_field() {
        let cases = [
            (json!({"id": "x", "markers": []}), "id"),
            (json!({"markers": []}), "id"),
            (json!({"id": 1, "markers": [{"position": [1, 2], "count": 1}]}), "markers[0].position"),
            (json!({"id": 1, "markers": [{"position": [1, 2, 3]}]}), "markers[0].count"),
            (json!({"id": 1, "markers": [], "extra": 1}), "extra"),
            (json!({"id": 1, "markers": [{"position": [1, 2, 3], "count": 1, "x": 0}]}), "markers[0].x"),
            (json!({"id": 1.5, "markers": []}), "id"),
            (json!([]), "body"),
        ];
        for (value, field) in cases {
            let e = fields(from_json_value::<Outer>(value.clone(), "").unwrap_err());
            assert_eq!(e[0].field, field, "{value}");
        }
        let e = fields(from_json_value::<Outer>(json!({"id": 1}), "params").unwrap_err());
        assert_eq!(e[0].field, "params.markers");
        let e = fields(from_json_value::<Vec<Inner>>(json!([{"position": 1, "count": 1}]), "params").unwrap_err());
        assert_eq!(e[0].field, "params[0].position");
        assert_eq!(fields(from_json_text::<Outer>("{nope").unwrap_err())[0].field, "body");
    }
}
