//! API tokens (`trackerr token create|list|revoke`, docs/reliability.md):
//! a token is `trk_` + 64 hex digits of 32 random bytes from the operating
//! system's generator; only its SHA-256 (hex) is stored.

use super::{BEGIN_WRITE, Db, StoreError, now_rfc3339};
use rand::TryRngCore;
use sha2::{Digest, Sha256};

/// Prefix of every token (makes them recognisable in logs and secret scanners).
pub const TOKEN_PREFIX: &str = "trk_";

/// What a token may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Scope {
    /// GET routes plus the real-time services (predict, correct).
    Reader,
    /// Reader plus every write except deletions.
    Lab,
    /// Everything.
    Admin,
}

impl Scope {
    /// The stored name: `admin`, `lab` or `reader`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Admin => "admin",
            Self::Lab => "lab",
            Self::Reader => "reader",
        }
    }

    /// Parses a stored or command-line name.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "admin" => Some(Self::Admin),
            "lab" => Some(Self::Lab),
            "reader" => Some(Self::Reader),
            _ => None,
        }
    }

    /// Whether this scope includes `needed` (admin ⊃ lab ⊃ reader).
    pub fn allows(self, needed: Scope) -> bool {
        self >= needed
    }
}

impl std::fmt::Display for Scope {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A stored token, without the secret.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TokenInfo {
    /// Its name (unique among tokens that are not revoked).
    pub name: String,
    /// Its scope.
    pub scope: Scope,
    /// RFC 3339 creation time.
    pub created_at: String,
    /// Last time a request used it (updated at most about once per second).
    pub last_used_at: Option<String>,
    /// When it was revoked.
    pub revoked_at: Option<String>,
}

/// A token that is not revoked: its digest and scope (what the auth middleware caches).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ActiveToken {
    /// SHA-256 of the token.
    pub digest: [u8; 32],
    /// Its scope.
    pub scope: Scope,
}

/// SHA-256 of `token`.
pub fn digest(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

/// Compares two digests in constant time.
pub fn digests_equal(a: &[u8; 32], b: &[u8; 32]) -> bool {
    let mut diff = 0u8;
    for (x, y) in a.iter().zip(b) {
        diff |= x ^ y;
    }
    std::hint::black_box(diff) == 0
}

/// A fresh random token.
pub fn generate() -> Result<String, StoreError> {
    let mut bytes = [0u8; 32];
    rand::rngs::OsRng
        .try_fill_bytes(&mut bytes)
        .map_err(|e| StoreError::Io(std::io::Error::other(format!("operating system random generator: {e}"))))?;
    Ok(format!("{TOKEN_PREFIX}{}", hex::encode(bytes)))
}

/// Whether `name` is acceptable: the tracker and tool name rule, `[A-Za-z0-9._-]{1,64}`.
pub use trackerr_api::tracker::is_valid_name as valid_name;

/// Creates a token named `name` with `scope` and returns it (the only time it is known).
/// A name already held by a token that is not revoked is a conflict.
pub async fn create(db: &Db, name: &str, scope: Scope) -> Result<String, StoreError> {
    let token = generate()?;
    let hash = hex::encode(digest(&token));
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let existing: Option<(i64,)> = sqlx::query_as("SELECT id FROM tokens WHERE name = $1 AND revoked_at IS NULL")
        .bind(name)
        .fetch_optional(&mut *tx)
        .await?;
    if existing.is_some() {
        return Err(StoreError::Conflict { what: "token", key: name.to_string() });
    }
    sqlx::query("INSERT INTO tokens (name, scope, hash, created_at) VALUES ($1, $2, $3, $4)")
        .bind(name)
        .bind(scope.as_str())
        .bind(&hash)
        .bind(now_rfc3339())
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    Ok(token)
}

fn scope_of(s: &str) -> Result<Scope, StoreError> {
    Scope::parse(s).ok_or_else(|| StoreError::Corrupt(format!("token scope {s:?}")))
}

/// A `tokens` row as listed: name, scope, created, last used, revoked.
type TokenRow = (String, String, String, Option<String>, Option<String>);

/// Every token, oldest first (revoked ones included).
pub async fn list(db: &Db) -> Result<Vec<TokenInfo>, StoreError> {
    let rows: Vec<TokenRow> =
        sqlx::query_as("SELECT name, scope, created_at, last_used_at, revoked_at FROM tokens ORDER BY id")
            .fetch_all(db)
            .await?;
    rows.into_iter()
        .map(|(name, scope, created_at, last_used_at, revoked_at)| {
            Ok(TokenInfo { name, scope: scope_of(&scope)?, created_at, last_used_at, revoked_at })
        })
        .collect()
}

/// Revokes the token named `name` (not found when no unrevoked token has that name).
pub async fn revoke(db: &Db, name: &str) -> Result<(), StoreError> {
    let done = sqlx::query("UPDATE tokens SET revoked_at = $1 WHERE name = $2 AND revoked_at IS NULL")
        .bind(now_rfc3339())
        .bind(name)
        .execute(db)
        .await?;
    if done.rows_affected() == 0 {
        return Err(StoreError::NotFound { what: "token", key: name.to_string() });
    }
    Ok(())
}

/// The tokens that are not revoked.
pub async fn active(db: &Db) -> Result<Vec<ActiveToken>, StoreError> {
    let rows: Vec<(String, String)> =
        sqlx::query_as("SELECT hash, scope FROM tokens WHERE revoked_at IS NULL").fetch_all(db).await?;
    rows.into_iter()
        .map(|(hash, scope)| {
            let mut digest = [0u8; 32];
            hex::decode_to_slice(&hash, &mut digest).map_err(|e| StoreError::Corrupt(format!("token hash: {e}")))?;
            Ok(ActiveToken { digest, scope: scope_of(&scope)? })
        })
        .collect()
}

/// Whether any token is not revoked (then the API requires one).
pub async fn any_active(db: &Db) -> Result<bool, StoreError> {
    let row: (i64,) =
        sqlx::query_as("SELECT EXISTS (SELECT 1 FROM tokens WHERE revoked_at IS NULL)").fetch_one(db).await?;
    Ok(row.0 != 0)
}

/// Records that the token with `digest` was used now.
pub async fn touch(db: &Db, digest: &[u8; 32]) -> Result<(), StoreError> {
    sqlx::query("UPDATE tokens SET last_used_at = $1 WHERE hash = $2")
        .bind(now_rfc3339())
        .bind(hex::encode(digest))
        .execute(db)
        .await?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_random_and_scopes_ordered() {
        let (a, b) = (generate().unwrap(), generate().unwrap());
        assert_ne!(a, b);
        assert!(a.starts_with(TOKEN_PREFIX) && a.len() == TOKEN_PREFIX.len() + 64);
        assert!(digests_equal(&digest(&a), &digest(&a)));
        assert!(!digests_equal(&digest(&a), &digest(&b)));
        assert!(Scope::Admin.allows(Scope::Lab) && Scope::Lab.allows(Scope::Reader));
        assert!(!Scope::Reader.allows(Scope::Lab) && !Scope::Lab.allows(Scope::Admin));
        assert!(valid_name("lab-1.a_b") && !valid_name("") && !valid_name("a b"));
    }
}
