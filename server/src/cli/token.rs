//! `trackerr token create|list|revoke` (docs/api.md, "Command line"; docs/reliability.md).

use crate::store::{self, StoreError, tokens};
use std::path::Path;

/// What `token` was asked to do.
#[derive(Debug, Clone)]
pub enum Action {
    /// Create a token and print it once.
    Create {
        /// `admin`, `lab` or `reader`.
        scope: String,
        /// Its name.
        name: String,
    },
    /// Print every token (never the secret).
    List,
    /// Revoke the token named so.
    Revoke {
        /// Its name.
        name: String,
    },
}

/// Runs `action` on the database at `db_path` and returns what to print, or
/// the error message. A missing database is created (and migrated) only with
/// `create` or at the default path [`crate::config::DEFAULT_DB`], as for `serve`.
pub fn run(db_path: &Path, create: bool, action: Action) -> Result<String, String> {
    if let Action::Create { scope, name } = &action {
        if tokens::Scope::parse(scope).is_none() {
            return Err(format!("unknown scope {scope:?}: expected admin, lab or reader"));
        }
        if !crate::services::tokens::valid_name(name) {
            return Err(format!("invalid token name {name:?}: expected [A-Za-z0-9._-]{{1,64}}"));
        }
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    runtime.block_on(async move {
        let create = create || db_path == Path::new(crate::config::DEFAULT_DB);
        let db = store::open(db_path, create)
            .await
            .map_err(|e| format!("cannot open the database {}: {e}", store::describe(db_path)))?;
        let out = execute(&db, action).await;
        db.close().await;
        out
    })
}

async fn execute(db: &store::Db, action: Action) -> Result<String, String> {
    match action {
        Action::Create { scope, name } => {
            let scope = tokens::Scope::parse(&scope).expect("checked above");
            match crate::services::tokens::create(db, &name, scope).await {
                Ok(token) => Ok(format!("{token}\n")),
                Err(StoreError::Conflict { .. }) => {
                    Err(format!("a token named {name:?} already exists; revoke it first or choose another name"))
                }
                Err(e) => Err(e.to_string()),
            }
        }
        Action::List => {
            let all = db.tokens().await.map_err(|e| e.to_string())?;
            let mut out =
                format!("{:<24} {:<7} {:<25} {:<25} {}\n", "NAME", "SCOPE", "CREATED", "LAST USED", "REVOKED");
            for t in all {
                out.push_str(&format!(
                    "{:<24} {:<7} {:<25} {:<25} {}\n",
                    t.name,
                    t.scope,
                    t.created_at,
                    t.last_used_at.as_deref().unwrap_or("-"),
                    t.revoked_at.as_deref().unwrap_or("-")
                ));
            }
            Ok(out)
        }
        Action::Revoke { name } => match db.revoke_token(&name).await {
            Ok(()) => Ok(format!(
                "revoked {name} (takes effect on running servers within {} s)\n",
                crate::services::tokens::CACHE_TTL.as_secs()
            )),
            Err(StoreError::NotFound { .. }) => Err(format!("no active token named {name:?}")),
            Err(e) => Err(e.to_string()),
        },
    }
}
