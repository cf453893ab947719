//! Queries of the `tools` table. Records and builtins: [`crate::store::tools`].

use super::{Db, StoreError, is_unique_violation, ts};
use crate::store::tools::{BUILTINS, StoredTool};
use sqlx::postgres::PgRow;
use sqlx::{FromRow, Row};

/// The columns of [`StoredTool`].
macro_rules! columns {
    () => {
        concat!("name, json, builtin, ", ts!("created_at"))
    };
}

impl FromRow<'_, PgRow> for StoredTool {
    fn from_row(r: &PgRow) -> Result<Self, sqlx::Error> {
        Ok(Self {
            name: r.try_get("name")?,
            json: r.try_get("json")?,
            builtin: r.try_get("builtin")?,
            created_at: r.try_get("created_at")?,
        })
    }
}

/// Inserts the [`BUILTINS`](crate::store::tools::BUILTINS) that are absent
/// (an existing row of the same name is left alone).
pub(super) async fn insert_builtins(db: &Db) -> Result<(), StoreError> {
    let mut tx = db.begin().await?;
    for (name, json) in BUILTINS {
        sqlx::query(
            "INSERT INTO tools (name, json, builtin, created_at) VALUES ($1, $2, TRUE, now()) \
             ON CONFLICT (name) DO NOTHING",
        )
        .bind(name)
        .bind(json.trim())
        .execute(&mut *tx)
        .await?;
    }
    tx.commit().await?;
    Ok(())
}

/// Inserts a user tool whose JSON text `json` (already validated) is named
/// `name`. [`StoreError::ReadOnly`] for the name of a builtin,
/// [`StoreError::Conflict`] for any other taken name (also when a
/// concurrent insert wins: SQLSTATE 23505).
pub(super) async fn create(db: &Db, name: &str, json: &str) -> Result<StoredTool, StoreError> {
    let mut tx = db.begin().await?;
    let existing: Option<(bool,)> =
        sqlx::query_as("SELECT builtin FROM tools WHERE name = $1").bind(name).fetch_optional(&mut *tx).await?;
    match existing {
        Some((true,)) => return Err(StoreError::ReadOnly { what: "tool", key: name.to_string() }),
        Some((false,)) => return Err(StoreError::Conflict { what: "tool", key: name.to_string() }),
        None => {}
    }
    let row: StoredTool = sqlx::query_as(concat!(
        "INSERT INTO tools (name, json, builtin, created_at) VALUES ($1, $2, FALSE, now()) RETURNING ",
        columns!()
    ))
    .bind(name)
    .bind(json)
    .fetch_one(&mut *tx)
    .await
    .map_err(|e| {
        if is_unique_violation(&e) { StoreError::Conflict { what: "tool", key: name.to_string() } } else { e.into() }
    })?;
    tx.commit().await?;
    Ok(row)
}

/// Every tool, by name (byte order, as SQLite).
pub(super) async fn list(db: &Db) -> Result<Vec<StoredTool>, StoreError> {
    Ok(sqlx::query_as(concat!("SELECT ", columns!(), " FROM tools ORDER BY name COLLATE \"C\"")).fetch_all(db).await?)
}

/// The tool named `name`, if any.
pub(super) async fn get(db: &Db, name: &str) -> Result<Option<StoredTool>, StoreError> {
    Ok(sqlx::query_as(concat!("SELECT ", columns!(), " FROM tools WHERE name = $1"))
        .bind(name)
        .fetch_optional(db)
        .await?)
}
