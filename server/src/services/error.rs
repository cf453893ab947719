//! The domain error (docs/design.md, "Layers"): every way an operation of
//! the server can fail, by class. It knows no HTTP: the `http` layer maps
//! each class to one status and a problem+json body, the job runtime to a
//! failed job's title and detail, the command line to a message. A failure
//! is classed once, here or where it arises, and means the same at every edge.

use crate::store::{self, StoreError};
use trackerr_api::problem::FieldError;

/// Every way an operation can fail. Each variant is one class of failure
/// (the `http` layer answers each with one status code).
#[derive(Debug, thiserror::Error)]
pub enum Error {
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

impl Error {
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

    /// A short name of this error's class, e.g. `not found` (a failed job's `title`).
    pub fn title(&self) -> &'static str {
        match self {
            Self::BadRequest(_) | Self::Malformed(_) => "bad request",
            Self::Unauthorized(_) => "unauthorized",
            Self::Forbidden(_) => "forbidden",
            Self::NotFound(_) => "not found",
            Self::Conflict(_) => "conflict",
            Self::PayloadTooLarge(_) => "too large",
            Self::UnsupportedMediaType(_) => "unsupported media type",
            Self::Misdirected(_) => "misdirected",
            Self::Validation(_) | Self::Unprocessable(_) => "not usable",
            Self::Unavailable(_) => "unavailable",
            Self::InsufficientStorage(_) => store::STORAGE_FULL_TITLE,
            Self::Internal(_) => "internal error",
        }
    }

    /// The message of this error for its user: the fields at fault and what
    /// is wrong with them, or the detail (never an internal cause).
    pub fn message(&self) -> String {
        match self {
            Self::Validation(errors) | Self::Malformed(errors) => {
                errors.iter().map(|e| format!("{}: {}", e.field, e.message)).collect::<Vec<_>>().join("; ")
            }
            Self::Internal(_) => "the server failed to handle the request; the failure was logged".to_string(),
            other => other.to_string(),
        }
    }

    /// 500 wrapping any error.
    pub fn internal(e: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Self {
        Self::Internal(e.into())
    }
}

impl From<StoreError> for Error {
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

impl From<crate::import::ImportError> for Error {
    /// An importer's error, by its kind: 400 and 422 naming its field, 413, 415.
    fn from(e: crate::import::ImportError) -> Self {
        use crate::import::ImportErrorKind;
        match e.kind {
            ImportErrorKind::Malformed => Self::Malformed(vec![FieldError::new(e.field, e.message)]),
            ImportErrorKind::Unusable => Self::Validation(vec![FieldError::new(e.field, e.message)]),
            ImportErrorKind::TooLarge => Self::PayloadTooLarge(e.to_string()),
            ImportErrorKind::UnsupportedFormat => Self::UnsupportedMediaType(e.to_string()),
        }
    }
}
