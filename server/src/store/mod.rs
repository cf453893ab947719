//! Storage: the SQLite pool, migrations, and one module of queries per
//! resource. Queries use runtime `query_as` with explicit column lists and
//! `$n` placeholders; writing transactions start with `BEGIN IMMEDIATE`.

pub mod file;
pub mod frame_blob;
pub mod jobs;
pub mod models;
pub mod sessions;
pub mod tokens;
pub mod tools;
pub mod trackers;

use sqlx::SqlitePool;
use sqlx::migrate::Migrator;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// The database handle shared by every request and worker.
pub type Db = SqlitePool;

/// The migrations of `migrations/`, embedded at compile time.
pub static MIGRATOR: Migrator = sqlx::migrate!("../migrations");

/// How long a connection waits for a lock before failing with `SQLITE_BUSY`.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(10);

/// The statement that opens every writing transaction: takes the write lock
/// at once, so that concurrent writers queue on `busy_timeout` instead of
/// failing when a read lock cannot be upgraded.
pub const BEGIN_WRITE: &str = "BEGIN IMMEDIATE";

/// Why a storage operation failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A row with this key already exists.
    #[error("{what} {key:?} already exists")]
    Conflict {
        /// The kind of resource, e.g. `tracker`.
        what: &'static str,
        /// Its key.
        key: String,
    },
    /// The row is built in and cannot be replaced.
    #[error("{what} {key:?} is built in and read-only")]
    ReadOnly {
        /// The kind of resource, e.g. `tool`.
        what: &'static str,
        /// Its key.
        key: String,
    },
    /// A referenced row does not exist.
    #[error("{what} {key:?} not found")]
    NotFound {
        /// The kind of resource, e.g. `tracker`.
        what: &'static str,
        /// Its key.
        key: String,
    },
    /// Stored data that does not decode (a bug or a hand-edited database).
    #[error("corrupt stored data: {0}")]
    Corrupt(String),
    /// The database failed.
    #[error("database error: {0}")]
    Database(#[from] sqlx::Error),
    /// A migration failed.
    #[error("migration failed: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// The database directory could not be created.
    #[error("cannot create the database directory: {0}")]
    Io(#[from] std::io::Error),
    /// The database file does not exist and creating it was not asked for.
    #[error(
        "it does not exist: pass --create to create a new, empty database at {} \
         (or check the path: a mistyped --db, an unmounted volume?)", .0.display()
    )]
    Missing(PathBuf),
    /// The file the server opened is no longer the one at its path (see [`file::check`]).
    #[error("{0}")]
    Gone(String),
    /// The database file (or its directory) cannot be used at start-up: not
    /// a regular file, read-only, not readable; the text says which.
    #[error("{0}")]
    Unusable(String),
}

/// The `title` of a job that failed because the database's file system is full.
pub const STORAGE_FULL_TITLE: &str = "insufficient storage";

/// What a client is told when the database's file system is full
/// (docs/reliability.md, "Disk full").
pub const STORAGE_FULL: &str = "insufficient storage: the database's file system is full (SQLITE_FULL / ENOSPC); \
     nothing was stored. Free space on it and retry (no restart needed)";

/// `ENOSPC` ("no space left on device") on Linux and the BSDs.
const ENOSPC: i32 = 28;
/// SQLite's primary result code `SQLITE_FULL`.
const SQLITE_FULL: i64 = 13;

impl StoreError {
    /// Whether this is a full file system: SQLite's `SQLITE_FULL` (any
    /// extended code) or an I/O error `ENOSPC`.
    pub fn is_storage_full(&self) -> bool {
        match self {
            Self::Database(e) => sqlx_is_storage_full(e),
            Self::Migrate(
                sqlx::migrate::MigrateError::Execute(e) | sqlx::migrate::MigrateError::ExecuteMigration(e, _),
            ) => sqlx_is_storage_full(e),
            Self::Io(e) => e.raw_os_error() == Some(ENOSPC),
            _ => false,
        }
    }
}

fn sqlx_is_storage_full(e: &sqlx::Error) -> bool {
    match e {
        sqlx::Error::Database(d) => {
            d.code().and_then(|c| c.parse::<i64>().ok()).is_some_and(|c| c & 0xff == SQLITE_FULL)
        }
        sqlx::Error::Io(io) => io.raw_os_error() == Some(ENOSPC),
        _ => false,
    }
}

/// Whether `e` is a unique-constraint violation.
pub fn is_unique_violation(e: &sqlx::Error) -> bool {
    e.as_database_error().is_some_and(|d| d.is_unique_violation())
}

/// Opens (creating the file and its parent directory if missing) and
/// migrates the database at `path`, then inserts the builtin tools that are
/// absent. WAL journal, `synchronous=NORMAL`, foreign keys on, [`BUSY_TIMEOUT`].
pub async fn connect(path: &Path) -> Result<Db, StoreError> {
    open(path, true).await
}

/// As [`connect`], but a missing file is [`StoreError::Missing`] unless
/// `create` (docs/reliability.md, "Database identity"), and a file that
/// cannot be used (a directory, a read-only file or file system, no
/// permission) is [`StoreError::Unusable`] naming the cause ("Disk full").
/// Records the file's identity for [`file::check`].
pub async fn open(path: &Path, create: bool) -> Result<Db, StoreError> {
    match std::fs::metadata(path) {
        Ok(_) => file::check_usable(path)?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if !create {
                return Err(StoreError::Missing(path.to_path_buf()));
            }
        }
        Err(e) => return Err(StoreError::Unusable(format!("it cannot be read: {e}"))),
    }
    if let Some(parent) = path.parent()
        && !parent.as_os_str().is_empty()
    {
        std::fs::create_dir_all(parent)?;
    }
    let options = SqliteConnectOptions::new()
        .filename(path)
        .create_if_missing(create)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Normal)
        .foreign_keys(true)
        .busy_timeout(BUSY_TIMEOUT);
    let pool = SqlitePoolOptions::new().max_connections(8).connect_with(options).await?;
    if let Err(e) = integrity_check(&pool).await {
        pool.close().await;
        return Err(e);
    }
    MIGRATOR.run(&pool).await?;
    tools::insert_builtins(&pool).await?;
    file::record(&file::path_of(&pool))?;
    Ok(pool)
}

/// `PRAGMA integrity_check`: [`StoreError::Corrupt`] listing the first
/// problems SQLite reports (a corrupt page, index or constraint) unless it answers `ok`.
pub async fn integrity_check(db: &Db) -> Result<(), StoreError> {
    let rows: Vec<(String,)> = sqlx::query_as("PRAGMA integrity_check(20)").fetch_all(db).await?;
    let problems: Vec<String> = rows.into_iter().map(|(r,)| r).filter(|r| r != "ok").collect();
    if problems.is_empty() {
        Ok(())
    } else {
        Err(StoreError::Corrupt(format!("PRAGMA integrity_check failed (restore a backup): {}", problems.join("; "))))
    }
}

/// Whether the database answers and its file is still the one opened (for `/healthz`).
pub async fn ping(db: &Db) -> Result<(), StoreError> {
    file::check(db)?;
    sqlx::query("SELECT 1").execute(db).await?;
    Ok(())
}

/// The current time as RFC 3339 UTC text with milliseconds, e.g.
/// `2026-12-13T19:49:34.123Z`: the format of every timestamp column.
pub fn now_rfc3339() -> String {
    rfc3339(SystemTime::now())
}

/// `t` as RFC 3339 UTC text with milliseconds (times before 1970 clamp to the epoch).
pub fn rfc3339(t: SystemTime) -> String {
    let d = t.duration_since(UNIX_EPOCH).unwrap_or_default();
    let secs = d.as_secs();
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let (y, m, day) = civil_from_days(days);
    format!("{y:04}-{m:02}-{day:02}T{:02}:{:02}:{:02}.{:03}Z", rem / 3600, rem / 60 % 60, rem % 60, d.subsec_millis())
}

/// Proleptic Gregorian (year, month, day) of a day count since 1970-01-01
/// (H. Hinnant, "chrono-compatible low-level date algorithms").
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn integrity_check_refuses_a_database_breaking_its_constraints() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.db");
        let db = connect(&path).await.unwrap();
        integrity_check(&db).await.unwrap();
        let mut conn = db.acquire().await.unwrap();
        sqlx::query("PRAGMA ignore_check_constraints = ON").execute(&mut *conn).await.unwrap();
        sqlx::query("INSERT INTO tokens (name, scope, hash, created_at) VALUES ('x', 'root', 'h', 't')")
            .execute(&mut *conn)
            .await
            .unwrap();
        drop(conn);
        db.close().await;
        let err = connect(&path).await.expect_err("a CHECK violation is refused");
        assert!(matches!(&err, StoreError::Corrupt(m) if m.contains("integrity_check")), "{err}");
    }

    #[test]
    fn timestamps() {
        assert_eq!(rfc3339(UNIX_EPOCH), "1970-01-01T00:00:00.000Z");
        let t = UNIX_EPOCH + Duration::from_millis(1_797_191_374_123);
        assert_eq!(rfc3339(t), "2026-12-13T19:49:34.123Z");
        let leap = UNIX_EPOCH + Duration::from_secs(951_782_400); // 2000-02-29
        assert_eq!(rfc3339(leap), "2000-02-29T00:00:00.000Z");
    }
}
