//! Model references and the builtin models (docs/api.md, "Error models" and
//! "Jobs"): what a job or a real-time request names, resolved to a model.

use crate::store::{Db, StoreError};
use std::sync::LazyLock;
use trackerr_api::model::{ModelRecord, ModelRef, ModelSource, validate_model};
use trackerr_core::model::ErrorModel;

/// The models compiled into the server, by name: read-only, usable in every
/// model reference as `{"builtin": NAME}`.
pub static BUILTINS: LazyLock<Vec<(&'static str, ErrorModel)>> =
    LazyLock::new(|| vec![("paper-table3", ErrorModel::paper_table3())]);

/// The builtin model named `name`, if any.
pub fn builtin(name: &str) -> Option<&'static ErrorModel> {
    BUILTINS.iter().find(|(n, _)| *n == name).map(|(_, m)| m)
}

/// Why a model reference (or an activation) cannot be resolved.
#[derive(Debug, thiserror::Error)]
pub enum ResolveError {
    /// 404: an unknown tracker, model id or builtin name.
    #[error("{what} {key:?} not found")]
    NotFound {
        /// `tracker`, `model` or `builtin model`.
        what: &'static str,
        /// Its key.
        key: String,
    },
    /// 422: the reference is unusable; `field` is relative to the reference
    /// (e.g. `inline.systematic.coefficients.x[3]`, `model_id`, `label`).
    #[error("{field}: {message}")]
    Invalid {
        /// Path of the field at fault, relative to the reference.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// The database failed.
    #[error(transparent)]
    Store(StoreError),
}

impl From<StoreError> for ResolveError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::NotFound { what, key } => Self::NotFound { what, key },
            StoreError::Invalid { field, message } => Self::Invalid { field: field.into(), message },
            other => Self::Store(other),
        }
    }
}

impl ResolveError {
    fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid { field: field.into(), message: message.into() }
    }

    /// The same error with `prefix.` before the field (e.g. `params.models[2]`),
    /// for callers that embed the reference in a larger body.
    pub fn prefixed(self, prefix: &str) -> Self {
        match self {
            Self::Invalid { field, message } if !prefix.is_empty() => {
                Self::Invalid { field: format!("{prefix}.{field}"), message }
            }
            other => other,
        }
    }
}

/// Resolves a model reference to its label and model (docs/api.md, "Jobs").
/// Labels default to the builtin's name, `model-<id>`, or `inline-<position>`.
/// With `tracker`, a stored model must belong to it (else 422 on `model_id`).
/// An inline model is validated (422 naming `inline.<field>`); an unknown
/// builtin or model id is [`ResolveError::NotFound`].
pub async fn resolve(
    db: &Db,
    tracker: Option<&str>,
    reference: &ModelRef,
    position: usize,
) -> Result<(String, ErrorModel), ResolveError> {
    if let Some(e) = reference.check_label() {
        return Err(ResolveError::invalid(e.field, e.message));
    }
    let label = reference.label_or_default(position);
    let model = match &reference.source {
        ModelSource::Builtin(name) => {
            builtin(name).cloned().ok_or_else(|| ResolveError::NotFound { what: "builtin model", key: name.clone() })?
        }
        ModelSource::ModelId(id) => {
            let record =
                db.model(*id).await?.ok_or_else(|| ResolveError::NotFound { what: "model", key: id.to_string() })?;
            check_owner(tracker, &record)?;
            record.model
        }
        ModelSource::Inline(model) => {
            if let Some(e) = validate_model(model).into_iter().next() {
                return Err(ResolveError::invalid(format!("inline.{}", e.field), e.message));
            }
            (**model).clone()
        }
    };
    Ok((label, model))
}

/// 422 on `model_id` when `record` does not belong to `tracker` (if given).
pub fn check_owner(tracker: Option<&str>, record: &ModelRecord) -> Result<(), ResolveError> {
    match tracker {
        Some(t) if t != record.tracker => Err(ResolveError::invalid(
            "model_id",
            format!("model {} belongs to tracker {:?}, not {t:?}", record.id, record.tracker),
        )),
        _ => Ok(()),
    }
}

impl From<ResolveError> for super::Error {
    fn from(e: ResolveError) -> Self {
        match e {
            ResolveError::NotFound { what, key } => super::Error::not_found(what, &key),
            ResolveError::Invalid { field, message } => super::Error::field(field, message),
            ResolveError::Store(e) => e.into(),
        }
    }
}
