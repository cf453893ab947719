//! `trackerr backup` and `trackerr restore` (docs/deploy.md, "Backups").

use crate::store::{self, sqlite::backup::Copied};
use std::path::Path;

/// Runs `work` on a current-thread runtime; its error as the message to print.
fn block_on<T>(work: impl std::future::Future<Output = Result<T, String>>) -> Result<T, String> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?
        .block_on(work)
}

fn describe(copied: &Copied) -> String {
    format!("{} ({} bytes, schema version {})", copied.path.display(), copied.bytes, copied.schema_version)
}

/// Backs up the database at `db` to `to`; what to print, or the error.
pub fn backup(db: &Path, to: &Path) -> Result<String, String> {
    block_on(async {
        let copied = store::backup(db, to)
            .await
            .map_err(|e| format!("cannot back up {} to {}: {e}", store::describe(db), to.display()))?;
        Ok(format!("backed up {} to {}\n", store::describe(db), describe(&copied)))
    })
}

/// Restores the backup `from` into `db` (over an existing one only with `replace`).
pub fn restore(from: &Path, db: &Path, replace: bool) -> Result<String, String> {
    block_on(async {
        let copied = store::restore(from, db, replace)
            .await
            .map_err(|e| format!("cannot restore {} into {}: {e}", from.display(), store::describe(db)))?;
        let mut out = format!("restored {} into {}\n", from.display(), describe(&copied));
        if let Some(kept) = &copied.kept {
            out.push_str(&format!("the database it replaced is kept as {}\n", kept.display()));
        }
        Ok(out)
    })
}
