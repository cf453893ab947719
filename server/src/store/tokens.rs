//! The token records a backend's [`Store`](super::Store) keeps: a name, a
//! scope and the SHA-256 of the secret, never the secret (docs/reliability.md;
//! made by [`crate::services::tokens`]).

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
