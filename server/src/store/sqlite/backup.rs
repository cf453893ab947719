//! Backup and restore of a SQLite database (docs/deploy.md, "Backups").
//!
//! A *backup* is `VACUUM INTO` a temporary file next to the destination,
//! through a connection of its own: SQLite writes a consistent snapshot (one
//! read transaction), so a server may go on writing meanwhile; a session
//! upload is one transaction, so a snapshot holds it whole or not at all. The
//! copy must pass `PRAGMA integrity_check` and be a trackerr database before
//! it is synced and renamed into place.
//!
//! A *restore* checks the file the same way, and that this binary knows its
//! schema (no downgrade, [`StoreError::Newer`]), then replaces the database only
//! while no process holds it: a server holds a shared `flock` on its database
//! file while it runs ([`hold`]), the restore takes it exclusively or
//! refuses. The database it replaces is checkpointed and kept beside it
//! (`<db>.before-restore-<unix seconds>`), so a restore loses nothing.

use super::{MIGRATOR, integrity_check, schema_version};
use crate::store::StoreError;
use sqlx::sqlite::{SqliteConnectOptions, SqlitePoolOptions};
use sqlx::{Connection, SqliteConnection};
use std::fs::File;
use std::path::{Path, PathBuf};

/// What a backup or a restore did, for the command's output.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Copied {
    /// The file written.
    pub path: PathBuf,
    /// Its size in bytes.
    pub bytes: u64,
    /// The schema version it carries (the last migration applied).
    pub schema_version: i64,
    /// Where the replaced database was kept (restore over an existing one).
    pub kept: Option<PathBuf>,
}

/// Takes a shared lock on the database file at `path`, held for as long as
/// the returned file is open: a restore refuses to replace it meanwhile.
///
/// # Errors
/// [`StoreError::Unusable`] when a restore holds the file.
pub fn hold(path: &Path) -> Result<File, StoreError> {
    let file = File::open(path)?;
    match file.try_lock_shared() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => {
            Err(StoreError::Unusable("a `trackerr restore` is replacing it; start the server after it ends".into()))
        }
        Err(std::fs::TryLockError::Error(e)) => Err(e.into()),
    }
}

/// A temporary path next to `path` (same directory, so the rename is atomic).
fn beside(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(suffix);
    path.with_file_name(name)
}

/// The schema version of the database at `path` after checking that it is
/// sound (`integrity_check`), a trackerr database, and, with `known`, not
/// newer than this binary.
async fn check(path: &Path, known: bool) -> Result<i64, StoreError> {
    let options = SqliteConnectOptions::new().filename(path).read_only(true).create_if_missing(false);
    let pool = SqlitePoolOptions::new().max_connections(1).connect_with(options).await?;
    let checked = async {
        integrity_check(&pool).await?;
        let tables: Vec<(String,)> = sqlx::query_as(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name IN ('_sqlx_migrations', 'jobs', 'sessions')",
        )
        .fetch_all(&pool)
        .await?;
        if tables.len() != 3 {
            return Err(StoreError::Corrupt("not a trackerr database (no migrations, jobs or sessions table)".into()));
        }
        let version = schema_version(&pool).await?;
        if known {
            crate::store::check_schema_version(version, &MIGRATOR)?;
        }
        Ok(version)
    }
    .await;
    pool.close().await;
    checked
}

/// Syncs `path` to disk.
fn sync(path: &Path) -> Result<(), StoreError> {
    File::open(path)?.sync_all()?;
    Ok(())
}

/// Syncs the directory of `path` (makes a rename in it durable).
fn sync_dir(path: &Path) -> Result<(), StoreError> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    File::open(dir)?.sync_all()?;
    Ok(())
}

/// Writes a consistent, checked copy of the live database at `db` to `to`
/// (replaced atomically if it exists).
pub async fn backup(db: &Path, to: &Path) -> Result<Copied, StoreError> {
    if !db.exists() {
        return Err(StoreError::Missing(db.to_path_buf()));
    }
    if to.exists() && std::fs::canonicalize(to)? == std::fs::canonicalize(db)? {
        return Err(StoreError::Unusable("the backup would overwrite the database itself".into()));
    }
    let tmp = beside(to, ".partial");
    let _ = std::fs::remove_file(&tmp);
    let result = async {
        let options = SqliteConnectOptions::new().filename(db).create_if_missing(false);
        let mut conn = SqliteConnection::connect_with(&options).await?;
        let tmp_text = tmp.to_str().ok_or_else(|| StoreError::Unusable("the backup path is not UTF-8".into()))?;
        let vacuumed = sqlx::query("VACUUM INTO $1").bind(tmp_text).execute(&mut conn).await;
        conn.close().await.ok();
        vacuumed?;
        let schema_version = check(&tmp, false).await?;
        sync(&tmp)?;
        std::fs::rename(&tmp, to)?;
        sync_dir(to)?;
        Ok(Copied { path: to.to_path_buf(), bytes: std::fs::metadata(to)?.len(), schema_version, kept: None })
    }
    .await;
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Replaces the database at `db` with the backup `from`, after checking it;
/// refused while a server holds `db`, and over an existing database unless
/// `replace` (which keeps the old one beside it).
pub async fn restore(from: &Path, db: &Path, replace: bool) -> Result<Copied, StoreError> {
    if !from.exists() {
        return Err(StoreError::Missing(from.to_path_buf()));
    }
    let schema_version = check(from, true).await?;
    let existing = db.exists();
    if existing && !replace {
        return Err(StoreError::Unusable(
            "a database exists there; give --replace to replace it (it is kept beside it)".into(),
        ));
    }
    // Held until the end: no server may open the database meanwhile.
    let lock = if existing {
        let file = File::open(db)?;
        match file.try_lock() {
            Ok(()) => Some(file),
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(StoreError::Unusable("a running trackerr server holds it; stop the server first".into()));
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(e.into()),
        }
    } else {
        None
    };
    let tmp = beside(db, ".restore-partial");
    std::fs::copy(from, &tmp)?;
    sync(&tmp)?;
    let mut kept = None;
    if existing {
        // Fold the write-ahead log into the file before moving it aside.
        let options = SqliteConnectOptions::new().filename(db).create_if_missing(false);
        let mut conn = SqliteConnection::connect_with(&options).await?;
        sqlx::query("PRAGMA wal_checkpoint(TRUNCATE)").execute(&mut conn).await?;
        conn.close().await?;
        let seconds = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let aside = beside(db, &format!(".before-restore-{seconds}"));
        std::fs::rename(db, &aside)?;
        kept = Some(aside);
    }
    for suffix in ["-wal", "-shm"] {
        match std::fs::remove_file(beside(db, suffix)) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e.into()),
            _ => {}
        }
    }
    std::fs::rename(&tmp, db)?;
    sync_dir(db)?;
    drop(lock);
    Ok(Copied { path: db.to_path_buf(), bytes: std::fs::metadata(db)?.len(), schema_version, kept })
}
