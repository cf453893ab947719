//! Trackers: one physical tracking system, owner of error models
//! (docs/api.md, "Trackers").

use crate::problem::FieldError;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// The pattern every tracker and tool name must match.
pub const NAME_PATTERN: &str = "^[A-Za-z0-9._-]{1,64}$";

/// Whether `name` matches [`NAME_PATTERN`]: 1 to 64 ASCII letters, digits, `.`, `_` or `-`.
pub fn is_valid_name(name: &str) -> bool {
    (1..=64).contains(&name.len()) && name.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// The field error for a name that does not match [`NAME_PATTERN`], if it does not.
pub fn check_name(field: &str, name: &str) -> Option<FieldError> {
    (!is_valid_name(name))
        .then(|| FieldError::new(field, "must be 1 to 64 characters of A-Z, a-z, 0-9, '.', '_' or '-'"))
}

/// Longest accepted free-text field (vendor, model, serial, notes), in bytes.
pub const MAX_TEXT_LEN: usize = 10_000;

/// Body of `POST /api/v1/trackers`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, ToSchema)]
pub struct NewTracker {
    /// Unique name, `[A-Za-z0-9._-]{1,64}`.
    #[schema(pattern = "^[A-Za-z0-9._-]{1,64}$", example = "certus-1")]
    pub name: String,
    /// Manufacturer, e.g. `NDI`; at most 10,000 bytes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(max_length = 10000)]
    pub vendor: Option<String>,
    /// Product, e.g. `Optotrak Certus`; at most 10,000 bytes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(max_length = 10000)]
    pub model: Option<String>,
    /// Serial number; at most 10,000 bytes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(max_length = 10000)]
    pub serial: Option<String>,
    /// Free text; at most 10,000 bytes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(max_length = 10000)]
    pub notes: Option<String>,
}

impl NewTracker {
    /// A new tracker with only a name.
    pub fn named(name: impl Into<String>) -> Self {
        Self { name: name.into(), ..Self::default() }
    }

    /// Every reason to refuse this tracker (empty when it is acceptable).
    pub fn validate(&self) -> Vec<FieldError> {
        let mut errors: Vec<FieldError> = check_name("name", &self.name).into_iter().collect();
        for (field, value) in
            [("vendor", &self.vendor), ("model", &self.model), ("serial", &self.serial), ("notes", &self.notes)]
        {
            if value.as_ref().is_some_and(|v| v.len() > MAX_TEXT_LEN) {
                errors.push(FieldError::new(field, format!("must be at most {MAX_TEXT_LEN} bytes")));
            }
        }
        errors
    }
}

/// A stored tracker, as `GET /api/v1/trackers/{name}` returns it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Tracker {
    /// Unique name.
    pub name: String,
    /// Manufacturer.
    pub vendor: Option<String>,
    /// Product.
    pub model: Option<String>,
    /// Serial number.
    pub serial: Option<String>,
    /// Free text.
    pub notes: Option<String>,
    /// Creation time, RFC 3339 UTC.
    #[schema(example = "2026-12-13T19:49:34.123Z")]
    pub created_at: String,
    /// Id of the active error model, `null` until one is activated.
    pub active_model_id: Option<i64>,
}
