//! Request extractors whose rejections are [`ApiError`]s, so that every
//! refused body is answered with problem+json.

use super::error::ApiError;
use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::{HeaderMap, header};
use serde::de::DeserializeOwned;

/// `axum::Json` with problem+json rejections: 415 without a JSON
/// `Content-Type`, 400 for bodies that do not parse or have fields of the
/// wrong type, 413 over the body limit.
#[derive(Debug, Clone, Copy, Default, FromRequest)]
#[from_request(via(axum::Json), rejection(ApiError))]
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

/// Whether `headers` declare a JSON body (`application/json` or `application/*+json`).
pub fn is_json_content_type(headers: &HeaderMap) -> bool {
    let Some(value) = headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()) else {
        return false;
    };
    let essence = value.split(';').next().unwrap_or("").trim().to_ascii_lowercase();
    essence == "application/json" || (essence.starts_with("application/") && essence.ends_with("+json"))
}

impl<T: DeserializeOwned, S: Send + Sync> FromRequest<S> for RawJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        if !is_json_content_type(req.headers()) {
            return Err(ApiError::UnsupportedMediaType(
                "expected a request with `Content-Type: application/json`".into(),
            ));
        }
        let bytes = Bytes::from_request(req, state).await?;
        let text = std::str::from_utf8(&bytes).map_err(|e| ApiError::BadRequest(format!("body is not UTF-8: {e}")))?;
        let value = serde_json::from_str(text)
            .map_err(|e| ApiError::BadRequest(format!("failed to parse the JSON body: {e}")))?;
        Ok(Self { value, text: text.trim().to_string() })
    }
}
