//! The one error type of the HTTP layer, answered as RFC 9457
//! `application/problem+json`. Internal errors are logged, never sent.

use crate::store::{self, StoreError};
use axum::extract::rejection::BytesRejection;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use trackerr_api::problem::{FieldError, PROBLEM_JSON, Problem};

/// Every way a request can fail. Each variant maps to one status code.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// 400: a body that does not parse, or fields of the wrong type.
    #[error("{0}")]
    BadRequest(String),
    /// 400 naming the fields (body, path or query) that do not parse or have the wrong type.
    #[error("malformed request")]
    Malformed(Vec<FieldError>),
    /// 401: missing or unknown token.
    #[error("{0}")]
    Unauthorized(String),
    /// 403: a token without the needed scope.
    #[error("{0}")]
    Forbidden(String),
    /// 404: unknown resource.
    #[error("{0}")]
    NotFound(String),
    /// 409: duplicate name, read-only resource, or a result not yet available.
    #[error("{0}")]
    Conflict(String),
    /// 413: body over the limit.
    #[error("{0}")]
    PayloadTooLarge(String),
    /// 415: unsupported `Content-Type` or format.
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// 421: the `Host` names another server (DNS rebinding, a misrouted request).
    #[error("{0}")]
    Misdirected(String),
    /// 422: well-formed but unusable; one entry per refused field.
    #[error("validation failed")]
    Validation(Vec<FieldError>),
    /// 422: well-formed but unusable, without a single field to blame.
    #[error("{0}")]
    Unprocessable(String),
    /// 503: the service cannot answer now (e.g. the database is unreachable).
    #[error("{0}")]
    Unavailable(String),
    /// 507: the database's file system is full (SQLite's `SQLITE_FULL`, `ENOSPC`).
    #[error("{0}")]
    InsufficientStorage(String),
    /// 500: a bug or an infrastructure failure. Logged with its cause; the
    /// client only learns that something went wrong.
    #[error("internal error: {0}")]
    Internal(Box<dyn std::error::Error + Send + Sync>),
}

impl ApiError {
    /// 404 for the `what` (e.g. `tracker`) named `key`.
    pub fn not_found(what: &str, key: &str) -> Self {
        Self::NotFound(format!("{what} {key:?} not found"))
    }

    /// 400 naming one field that does not parse or has the wrong type.
    pub fn malformed(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Malformed(vec![FieldError::new(field, message)])
    }

    /// 422 naming one field.
    pub fn field(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Validation(vec![FieldError::new(field, message)])
    }

    /// 500 wrapping any error.
    pub fn internal(e: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Self {
        Self::Internal(e.into())
    }

    /// The status code of this error.
    pub fn status(&self) -> StatusCode {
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

    /// The problem document sent for this error (no internal detail).
    pub fn to_problem(&self) -> Problem {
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

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::Conflict { .. } | StoreError::ReadOnly { .. } => Self::Conflict(e.to_string()),
            StoreError::NotFound { .. } => Self::NotFound(e.to_string()),
            StoreError::Invalid { field, message } => Self::field(field, message),
            ref full if full.is_storage_full() => Self::InsufficientStorage(store::STORAGE_FULL.to_string()),
            StoreError::Gone(message) => Self::Unavailable(message),
            other => Self::Internal(Box::new(other)),
        }
    }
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
