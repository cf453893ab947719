//! Queries of the `tokens` table: only a token's SHA-256 (hex) is stored.
//! Records: [`crate::store::tokens`].

use super::{Db, StoreError, ts};
use crate::store::tokens::{ActiveToken, Scope, TokenInfo};

/// Stores a token named `name` with `scope` and SHA-256 `digest`. A name
/// already held by a token that is not revoked is a conflict; concurrent
/// inserts of one name are serialised by an advisory lock on the name.
pub(super) async fn insert(db: &Db, name: &str, scope: Scope, digest: &[u8; 32]) -> Result<(), StoreError> {
    let hash = hex::encode(digest);
    let mut tx = db.begin().await?;
    sqlx::query("SELECT pg_advisory_xact_lock(hashtext('trackerr token ' || $1))").bind(name).execute(&mut *tx).await?;
    let existing: Option<(i64,)> = sqlx::query_as("SELECT id FROM tokens WHERE name = $1 AND revoked_at IS NULL")
        .bind(name)
        .fetch_optional(&mut *tx)
        .await?;
    if existing.is_some() {
        return Err(StoreError::Conflict { what: "token", key: name.to_string() });
    }
    sqlx::query("INSERT INTO tokens (name, scope, hash, created_at) VALUES ($1, $2, $3, now())")
        .bind(name)
        .bind(scope.as_str())
        .bind(&hash)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    Ok(())
}

fn scope_of(s: &str) -> Result<Scope, StoreError> {
    Scope::parse(s).ok_or_else(|| StoreError::Corrupt(format!("token scope {s:?}")))
}

/// A `tokens` row as listed: name, scope, created, last used, revoked.
type TokenRow = (String, String, String, Option<String>, Option<String>);

/// Every token, oldest first (revoked ones included).
pub(super) async fn list(db: &Db) -> Result<Vec<TokenInfo>, StoreError> {
    let rows: Vec<TokenRow> = sqlx::query_as(concat!(
        "SELECT name, scope, ",
        ts!("created_at"),
        ", ",
        ts!("last_used_at"),
        ", ",
        ts!("revoked_at"),
        " FROM tokens ORDER BY id"
    ))
    .fetch_all(db)
    .await?;
    rows.into_iter()
        .map(|(name, scope, created_at, last_used_at, revoked_at)| {
            Ok(TokenInfo { name, scope: scope_of(&scope)?, created_at, last_used_at, revoked_at })
        })
        .collect()
}

/// Revokes the token named `name` (not found when no unrevoked token has that name).
pub(super) async fn revoke(db: &Db, name: &str) -> Result<(), StoreError> {
    let done = sqlx::query("UPDATE tokens SET revoked_at = now() WHERE name = $1 AND revoked_at IS NULL")
        .bind(name)
        .execute(db)
        .await?;
    if done.rows_affected() == 0 {
        return Err(StoreError::NotFound { what: "token", key: name.to_string() });
    }
    Ok(())
}

/// The tokens that are not revoked.
pub(super) async fn active(db: &Db) -> Result<Vec<ActiveToken>, StoreError> {
    let rows: Vec<(String, String)> =
        sqlx::query_as("SELECT hash, scope FROM tokens WHERE revoked_at IS NULL ORDER BY id").fetch_all(db).await?;
    rows.into_iter()
        .map(|(hash, scope)| {
            let mut digest = [0u8; 32];
            hex::decode_to_slice(&hash, &mut digest).map_err(|e| StoreError::Corrupt(format!("token hash: {e}")))?;
            Ok(ActiveToken { digest, scope: scope_of(&scope)? })
        })
        .collect()
}

/// Whether any token is not revoked (then the API requires one).
pub(super) async fn any_active(db: &Db) -> Result<bool, StoreError> {
    let (any,): (bool,) =
        sqlx::query_as("SELECT EXISTS (SELECT 1 FROM tokens WHERE revoked_at IS NULL)").fetch_one(db).await?;
    Ok(any)
}

/// Records that the token with `digest` was used now.
pub(super) async fn touch(db: &Db, digest: &[u8; 32]) -> Result<(), StoreError> {
    sqlx::query("UPDATE tokens SET last_used_at = now() WHERE hash = $1").bind(hex::encode(digest)).execute(db).await?;
    Ok(())
}
