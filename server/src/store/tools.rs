//! Queries of the `tools` table, and the builtin canonical bodies of
//! `reference/bodies/`, inserted at every start when absent.

use super::{BEGIN_WRITE, Db, StoreError, is_unique_violation, now_rfc3339};
use trackerr_api::tool::ToolSpec;

/// The canonical bodies (name, JSON text), compiled in. Read-only in every database.
pub const BUILTINS: [(&str, &str); 4] = [
    ("collar-bumpy", include_str!("../../../reference/bodies/collar-bumpy.json")),
    ("collar-flat", include_str!("../../../reference/bodies/collar-flat.json")),
    ("composite", include_str!("../../../reference/bodies/composite.json")),
    ("standard-pointer", include_str!("../../../reference/bodies/standard-pointer.json")),
];

/// One row of `tools`.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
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

/// Inserts the [`BUILTINS`] that are absent (an existing row of the same name is left alone).
pub async fn insert_builtins(db: &Db) -> Result<(), StoreError> {
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let now = now_rfc3339();
    for (name, json) in BUILTINS {
        sqlx::query(
            "INSERT INTO tools (name, json, builtin, created_at) VALUES ($1, $2, 1, $3) ON CONFLICT (name) DO NOTHING",
        )
        .bind(name)
        .bind(json.trim())
        .bind(&now)
        .execute(&mut *tx)
        .await?;
    }
    tx.commit().await?;
    Ok(())
}

/// Inserts a user tool whose JSON text `json` (already validated) is named
/// `name`. [`StoreError::ReadOnly`] for the name of a builtin,
/// [`StoreError::Conflict`] for any other taken name.
pub async fn create(db: &Db, name: &str, json: &str) -> Result<StoredTool, StoreError> {
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let existing: Option<(bool,)> =
        sqlx::query_as("SELECT builtin FROM tools WHERE name = $1").bind(name).fetch_optional(&mut *tx).await?;
    match existing {
        Some((true,)) => return Err(StoreError::ReadOnly { what: "tool", key: name.to_string() }),
        Some((false,)) => return Err(StoreError::Conflict { what: "tool", key: name.to_string() }),
        None => {}
    }
    let row: StoredTool = sqlx::query_as(
        "INSERT INTO tools (name, json, builtin, created_at) VALUES ($1, $2, 0, $3) \
         RETURNING name, json, builtin, created_at",
    )
    .bind(name)
    .bind(json)
    .bind(now_rfc3339())
    .fetch_one(&mut *tx)
    .await
    .map_err(|e| {
        if is_unique_violation(&e) { StoreError::Conflict { what: "tool", key: name.to_string() } } else { e.into() }
    })?;
    tx.commit().await?;
    Ok(row)
}

/// Every tool, by name.
pub async fn list(db: &Db) -> Result<Vec<StoredTool>, StoreError> {
    Ok(sqlx::query_as("SELECT name, json, builtin, created_at FROM tools ORDER BY name").fetch_all(db).await?)
}

/// The tool named `name`, if any.
pub async fn get(db: &Db, name: &str) -> Result<Option<StoredTool>, StoreError> {
    Ok(sqlx::query_as("SELECT name, json, builtin, created_at FROM tools WHERE name = $1")
        .bind(name)
        .fetch_optional(db)
        .await?)
}

/// The parsed tool named `name`, if any (for sessions and jobs).
pub async fn get_spec(db: &Db, name: &str) -> Result<Option<ToolSpec>, StoreError> {
    get(db, name).await?.map(|t| t.spec()).transpose()
}
