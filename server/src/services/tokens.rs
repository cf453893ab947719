//! API tokens (`trackerr token create|list|revoke`, docs/reliability.md):
//! a token is `trk_` + 64 hex digits of 32 random bytes from the operating
//! system's generator; only its SHA-256 is stored.

use crate::store::tokens::Scope;
use crate::store::{Db, StoreError};
use rand::TryRngCore;
use sha2::{Digest, Sha256};
use std::time::Duration;

/// How long the authentication layer trusts its cache of active tokens: a
/// token created or revoked elsewhere (`trackerr token`) takes effect within it.
pub const CACHE_TTL: Duration = Duration::from_secs(1);

/// Prefix of every token (makes them recognisable in logs and secret scanners).
pub const TOKEN_PREFIX: &str = "trk_";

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

/// Creates a token named `name` with `scope` and returns it (the only time it
/// is known). A name already held by a token that is not revoked is a conflict.
pub async fn create(db: &Db, name: &str, scope: Scope) -> Result<String, StoreError> {
    let token = generate()?;
    db.insert_token(name, scope, &digest(&token)).await?;
    Ok(token)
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
