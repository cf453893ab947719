//! The tool records a backend's [`Store`](super::Store) keeps, and the
//! builtin canonical bodies of `reference/bodies/` (docs/method.md §5),
//! inserted at every start when absent.

use super::StoreError;
use trackerr_api::tool::ToolSpec;

/// The canonical bodies (name, JSON text), compiled in. Read-only in every database.
pub const BUILTINS: [(&str, &str); 4] = [
    ("collar-bumpy", include_str!("../../../reference/bodies/collar-bumpy.json")),
    ("collar-flat", include_str!("../../../reference/bodies/collar-flat.json")),
    ("composite", include_str!("../../../reference/bodies/composite.json")),
    ("standard-pointer", include_str!("../../../reference/bodies/standard-pointer.json")),
];

/// One row of `tools`.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredTool {
    /// Unique name.
    pub name: String,
    /// The tool JSON exactly as given.
    pub json: String,
    /// Whether this is a canonical, read-only body.
    pub builtin: bool,
    /// Creation time, RFC 3339 UTC.
    pub created_at: String,
}

impl StoredTool {
    /// The parsed tool JSON.
    pub fn spec(&self) -> Result<ToolSpec, StoreError> {
        serde_json::from_str(&self.json).map_err(|e| StoreError::Corrupt(format!("tool {:?}: {e}", self.name)))
    }
}
