//! The domain error ([`crate::services::Error`], here called [`ApiError`])
//! answered as RFC 9457 `application/problem+json`: one status per class.
//! Internal errors are logged, never sent.

use axum::extract::rejection::BytesRejection;
use axum::http::{HeaderValue, StatusCode, header};

pub use crate::services::Error as ApiError;
use axum::response::{IntoResponse, Response};
use trackerr_api::problem::{FieldError, PROBLEM_JSON, Problem};

/// How the domain error is answered over HTTP.
pub trait ToProblem {
    /// The status code of this error's class.
    fn status(&self) -> StatusCode;
    /// The problem document sent for this error (no internal detail).
    fn to_problem(&self) -> Problem;
}

impl ToProblem for ApiError {
    fn status(&self) -> StatusCode {
        match self {
            Self::BadRequest(_) | Self::Malformed(_) => StatusCode::BAD_REQUEST,
            Self::Unauthorized(_) => StatusCode::UNAUTHORIZED,
            Self::Forbidden(_) => StatusCode::FORBIDDEN,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::Conflict(_) => StatusCode::CONFLICT,
            Self::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            Self::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::Misdirected(_) => StatusCode::MISDIRECTED_REQUEST,
            Self::Validation(_) | Self::Unprocessable(_) => StatusCode::UNPROCESSABLE_ENTITY,
            Self::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            Self::InsufficientStorage(_) => StatusCode::INSUFFICIENT_STORAGE,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    fn to_problem(&self) -> Problem {
        let status = self.status();
        let (detail, errors) = match self {
            Self::Validation(errors) | Self::Malformed(errors) => {
                let detail = match errors.as_slice() {
                    [one] => format!("invalid field {}: {}", one.field, one.message),
                    many => format!("{} invalid fields", many.len()),
                };
                (detail, errors.clone())
            }
            Self::Internal(_) => {
                ("the server failed to handle the request; the failure was logged".to_string(), vec![])
            }
            other => (other.to_string(), vec![]),
        };
        problem(status, detail, errors)
    }
}

/// A problem document for `status`: `type` is `urn:trackerr:problem:<slug>`,
/// `title` the status's reason phrase.
pub fn problem(status: StatusCode, detail: impl Into<String>, errors: Vec<FieldError>) -> Problem {
    let title = status.canonical_reason().unwrap_or("Error").to_string();
    let slug = match status.as_u16() {
        422 => "validation".to_string(),
        _ => title.to_ascii_lowercase().replace([' ', '\''], "-"),
    };
    Problem {
        type_: format!("urn:trackerr:problem:{slug}"),
        title,
        status: status.as_u16(),
        detail: detail.into(),
        errors,
    }
}

/// The response carrying `problem` as `application/problem+json`.
pub fn problem_response(problem: &Problem) -> Response {
    let status = StatusCode::from_u16(problem.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    let body = serde_json::to_vec(problem).unwrap_or_default();
    let mut response = (status, body).into_response();
    response.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    response
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        match &self {
            Self::Internal(e) => tracing::error!(error = %e, source = ?e.source(), "internal error"),
            Self::Unavailable(e) => tracing::warn!(error = %e, "service unavailable"),
            Self::InsufficientStorage(e) => tracing::error!(error = %e, "insufficient storage"),
            _ => {}
        }
        problem_response(&self.to_problem())
    }
}

/// `response` with `Retry-After: secs`: the 429 and 503 answers a client may
/// simply retry (a full job queue, shed load).
pub fn with_retry_after(mut response: Response, secs: u64) -> Response {
    response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(secs));
    response
}

impl From<BytesRejection> for ApiError {
    fn from(r: BytesRejection) -> Self {
        if r.status() == StatusCode::PAYLOAD_TOO_LARGE {
            Self::PayloadTooLarge(r.body_text())
        } else {
            Self::BadRequest(r.body_text())
        }
    }
}
