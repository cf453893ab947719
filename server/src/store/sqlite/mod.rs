//! The SQLite backend: one file, WAL journal, `synchronous=NORMAL`, foreign
//! keys on, [`BUSY_TIMEOUT`], the journal copied into the file by a
//! background task every [`CHECKPOINT_EVERY`] rather than by the writer that
//! filled it. Queries use runtime `query_as` with explicit
//! column lists and `$n` placeholders; writing transactions start with
//! [`BEGIN_WRITE`]. One module of queries per table; [`SqliteStore`]
//! implements [`Store`], [`JobQueue`] and [`Backend`] with them.
//!
//! The idle-worker wake-up is in-process (a [`Notify`]); workers of other
//! processes on the same file find new jobs by polling.

pub mod backup;
mod file;
mod jobs;
mod models;
mod sessions;
mod tokens;
mod tools;
mod trackers;

use super::jobs::{Beat, CancelOutcome, Caps, Claimed, Inserted, JobRow};
use super::sessions::{NewSession, SessionRow};
use super::tokens::{ActiveToken, Scope, TokenInfo};
use super::tools::StoredTool;
use super::{Backend, ENOSPC, JobQueue, Store, StoreError};
use async_trait::async_trait;
use sqlx::SqlitePool;
use sqlx::migrate::Migrator;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::sync::Notify;
use trackerr_api::job::{JobError, JobStatus};
use trackerr_api::model::ModelRecord;
use trackerr_api::tracker::{NewTracker, Tracker};
use trackerr_core::model::ErrorModel;

pub(crate) use super::now_rfc3339;

/// The pool the query modules run on.
type Db = SqlitePool;

/// The SQLite migrations of `migrations/sqlite/`, embedded at compile time.
pub static MIGRATOR: Migrator = sqlx::migrate!("../migrations/sqlite");

/// How long a connection waits for a lock before failing with `SQLITE_BUSY`.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(10);

/// How often a background task copies the write-ahead log into the database
/// file (`PRAGMA wal_checkpoint(PASSIVE)`). SQLite's own automatic checkpoint
/// is off: it runs in the connection whose commit passed 1000 pages, so a
/// 136 MB upload waited about a second for its frames to be copied twice
/// (docs/performance.md, "Session upload"). With `synchronous=NORMAL` a
/// commit was never synced before its checkpoint either.
pub const CHECKPOINT_EVERY: Duration = Duration::from_secs(1);

/// The statement that opens every writing transaction: takes the write lock
/// at once, so that concurrent writers queue on `busy_timeout` instead of
/// failing when a read lock cannot be upgraded.
pub const BEGIN_WRITE: &str = "BEGIN IMMEDIATE";

/// The database's clock, as RFC 3339 UTC text with milliseconds (the format
/// of every timestamp column): lease times are computed with it in SQL.
macro_rules! db_now {
    () => {
        "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')"
    };
    ($offset:literal) => {
        concat!("strftime('%Y-%m-%dT%H:%M:%fZ', 'now', '", $offset, "')")
    };
}
pub(crate) use db_now;

/// SQLite's primary result code `SQLITE_FULL`.
const SQLITE_FULL: i64 = 13;

/// The one conversion of sqlx errors, shared by both backends (sqlx has one
/// error type): a full disk is [`StoreError::Full`] (SQLite's `SQLITE_FULL`,
/// PostgreSQL's SQLSTATE 53100, or `ENOSPC`), anything else [`StoreError::Database`].
impl From<sqlx::Error> for StoreError {
    fn from(e: sqlx::Error) -> Self {
        let full = match &e {
            sqlx::Error::Database(d) => super::postgres::is_disk_full(&e).unwrap_or_else(|| {
                d.code().and_then(|c| c.parse::<i64>().ok()).is_some_and(|c| c & 0xff == SQLITE_FULL)
            }),
            sqlx::Error::Io(io) => io.raw_os_error() == Some(ENOSPC),
            _ => false,
        };
        if full { Self::Full(Box::new(e)) } else { Self::Database(Box::new(e)) }
    }
}

impl From<sqlx::migrate::MigrateError> for StoreError {
    fn from(e: sqlx::migrate::MigrateError) -> Self {
        match e {
            sqlx::migrate::MigrateError::Execute(inner) | sqlx::migrate::MigrateError::ExecuteMigration(inner, _) => {
                match StoreError::from(inner) {
                    full @ StoreError::Full(_) => full,
                    other => Self::Migrate(Box::new(other)),
                }
            }
            other => Self::Migrate(Box::new(other)),
        }
    }
}

/// Whether `e` is a unique-constraint violation.
fn is_unique_violation(e: &sqlx::Error) -> bool {
    e.as_database_error().is_some_and(|d| d.is_unique_violation())
}

/// A SQLite database file.
#[derive(Debug)]
pub struct SqliteStore {
    pool: SqlitePool,
    queued: Notify,
    changed: tokio::sync::broadcast::Sender<i64>,
    activations: AtomicU64,
    /// The task of [`CHECKPOINT_EVERY`], stopped with the store.
    checkpoints: tokio::task::AbortHandle,
    /// The shared lock that keeps a restore from replacing the file while it is open ([`backup::hold`]).
    _held: std::fs::File,
}

impl SqliteStore {
    /// Opens (creating the file and its parent directory if missing and
    /// `create`) and migrates the database at `path`, then inserts the
    /// builtin tools that are absent. A missing file is
    /// [`StoreError::Missing`] unless `create` (docs/reliability.md,
    /// "Database identity"); a file that cannot be used (a directory, a
    /// read-only file or file system, no permission) is
    /// [`StoreError::Unusable`] naming the cause ("Disk full"); a file that
    /// fails `PRAGMA integrity_check` is [`StoreError::Corrupt`]. Records the
    /// file's identity for [`Backend::check_identity`].
    pub async fn open(path: &Path, create: bool) -> Result<Self, StoreError> {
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
            .busy_timeout(BUSY_TIMEOUT)
            .pragma("wal_autocheckpoint", "0");
        let pool = SqlitePoolOptions::new().max_connections(8).connect_with(options).await?;
        let held = match backup::hold(path) {
            Ok(held) => held,
            Err(e) => {
                pool.close().await;
                return Err(e);
            }
        };
        if let Err(e) = integrity_check(&pool).await {
            pool.close().await;
            return Err(e);
        }
        if let Err(e) = schema_version(&pool).await.and_then(|v| super::check_schema_version(v, &MIGRATOR)) {
            pool.close().await;
            return Err(e);
        }
        MIGRATOR.run(&pool).await?;
        tools::insert_builtins(&pool).await?;
        file::record(&file::path_of(&pool))?;
        let checkpoints = tokio::spawn(checkpoints(pool.clone())).abort_handle();
        Ok(Self {
            pool,
            queued: Notify::new(),
            changed: tokio::sync::broadcast::channel(super::CHANGES_CAPACITY).0,
            activations: AtomicU64::new(0),
            checkpoints,
            _held: held,
        })
    }

    fn activated(&self) {
        self.activations.fetch_add(1, Ordering::AcqRel);
    }
}

impl Drop for SqliteStore {
    fn drop(&mut self) {
        self.checkpoints.abort();
    }
}

/// Every [`CHECKPOINT_EVERY`], copies what the write-ahead log holds into the
/// database file without waiting for readers or writers (a checkpoint that
/// cannot finish is taken up at the next tick; closing the last connection
/// checkpoints too).
async fn checkpoints(pool: SqlitePool) {
    let mut every = tokio::time::interval(CHECKPOINT_EVERY);
    every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        every.tick().await;
        match sqlx::query("PRAGMA wal_checkpoint(PASSIVE)").execute(&pool).await {
            // The store closed: the last connection's close checkpoints.
            Err(_) if pool.is_closed() => return,
            Err(e) => tracing::warn!(error = %e, "write-ahead log checkpoint failed; retried in {CHECKPOINT_EVERY:?}"),
            Ok(_) => {}
        }
    }
}

/// The last migration applied to the database (0 for a new one).
async fn schema_version(db: &Db) -> Result<i64, StoreError> {
    let exists: Option<(String,)> =
        sqlx::query_as("SELECT name FROM sqlite_master WHERE type = 'table' AND name = '_sqlx_migrations'")
            .fetch_optional(db)
            .await?;
    if exists.is_none() {
        return Ok(0);
    }
    let version: Option<i64> = sqlx::query_scalar("SELECT max(version) FROM _sqlx_migrations").fetch_one(db).await?;
    Ok(version.unwrap_or(0))
}

/// `PRAGMA integrity_check`: [`StoreError::Corrupt`] listing the first
/// problems SQLite reports (a corrupt page, index or constraint) unless it answers `ok`.
async fn integrity_check(db: &Db) -> Result<(), StoreError> {
    let rows: Vec<(String,)> = sqlx::query_as("PRAGMA integrity_check(20)").fetch_all(db).await?;
    let problems: Vec<String> = rows.into_iter().map(|(r,)| r).filter(|r| r != "ok").collect();
    if problems.is_empty() {
        Ok(())
    } else {
        Err(StoreError::Corrupt(format!("PRAGMA integrity_check failed (restore a backup): {}", problems.join("; "))))
    }
}

#[async_trait]
impl Store for SqliteStore {
    async fn create_tracker(&self, new: &NewTracker) -> Result<Tracker, StoreError> {
        trackers::create(&self.pool, new).await
    }
    async fn trackers(&self) -> Result<Vec<Tracker>, StoreError> {
        trackers::list(&self.pool).await
    }
    async fn tracker(&self, name: &str) -> Result<Option<Tracker>, StoreError> {
        trackers::get(&self.pool, name).await
    }
    async fn tracker_exists(&self, name: &str) -> Result<bool, StoreError> {
        trackers::exists(&self.pool, name).await
    }

    async fn insert_builtin_tools(&self) -> Result<(), StoreError> {
        tools::insert_builtins(&self.pool).await
    }
    async fn create_tool(&self, name: &str, json: &str) -> Result<StoredTool, StoreError> {
        tools::create(&self.pool, name, json).await
    }
    async fn tools(&self) -> Result<Vec<StoredTool>, StoreError> {
        tools::list(&self.pool).await
    }
    async fn tool(&self, name: &str) -> Result<Option<StoredTool>, StoreError> {
        tools::get(&self.pool, name).await
    }

    async fn insert_session(&self, new: NewSession) -> Result<i64, StoreError> {
        sessions::insert(&self.pool, new).await
    }
    async fn session(&self, id: i64) -> Result<Option<SessionRow>, StoreError> {
        sessions::get(&self.pool, id).await
    }
    async fn sessions_of(&self, tracker: &str) -> Result<Vec<SessionRow>, StoreError> {
        sessions::list_for_tracker(&self.pool, tracker).await
    }
    async fn delete_session(&self, id: i64) -> Result<bool, StoreError> {
        sessions::delete(&self.pool, id).await
    }
    async fn session_with_blob(&self, id: i64) -> Result<Option<(SessionRow, Vec<u8>)>, StoreError> {
        sessions::get_with_blob(&self.pool, id).await
    }

    async fn insert_model(
        &self,
        tracker: &str,
        source: serde_json::Value,
        model: &ErrorModel,
        activate: bool,
    ) -> Result<ModelRecord, StoreError> {
        let record = models::insert(&self.pool, tracker, source, model, activate).await?;
        if activate {
            self.activated();
        }
        Ok(record)
    }
    async fn model(&self, id: i64) -> Result<Option<ModelRecord>, StoreError> {
        models::get(&self.pool, id).await
    }
    async fn models_of(&self, tracker: &str) -> Result<Vec<ModelRecord>, StoreError> {
        models::list_for_tracker(&self.pool, tracker).await
    }
    async fn activate_model(&self, tracker: &str, model_id: i64) -> Result<ModelRecord, StoreError> {
        let record = models::activate(&self.pool, tracker, model_id).await?;
        self.activated();
        Ok(record)
    }
    async fn active_model_id(&self, tracker: &str) -> Result<Option<i64>, StoreError> {
        models::active_id(&self.pool, tracker).await
    }
    fn activation_generation(&self) -> u64 {
        self.activations.load(Ordering::Acquire)
    }

    async fn insert_token(&self, name: &str, scope: Scope, digest: &[u8; 32]) -> Result<(), StoreError> {
        tokens::insert(&self.pool, name, scope, digest).await
    }
    async fn tokens(&self) -> Result<Vec<TokenInfo>, StoreError> {
        tokens::list(&self.pool).await
    }
    async fn revoke_token(&self, name: &str) -> Result<(), StoreError> {
        tokens::revoke(&self.pool, name).await
    }
    async fn active_tokens(&self) -> Result<Vec<ActiveToken>, StoreError> {
        tokens::active(&self.pool).await
    }
    async fn any_active_token(&self) -> Result<bool, StoreError> {
        tokens::any_active(&self.pool).await
    }
    async fn touch_token(&self, digest: &[u8; 32]) -> Result<(), StoreError> {
        tokens::touch(&self.pool, digest).await
    }
}

#[async_trait]
impl JobQueue for SqliteStore {
    async fn submit(
        &self,
        kind: &str,
        params: &serde_json::Value,
        seed: Option<i64>,
        caller: &str,
        caps: Caps,
    ) -> Result<Inserted, StoreError> {
        let inserted = jobs::insert(&self.pool, kind, params, seed, caller, caps).await?;
        if matches!(inserted, Inserted::Queued(_)) {
            self.notify_queued();
        }
        Ok(inserted)
    }
    async fn job(&self, id: i64) -> Result<Option<JobRow>, StoreError> {
        jobs::get(&self.pool, id).await
    }
    async fn jobs(&self, status: Option<JobStatus>, kind: Option<&str>, limit: i64) -> Result<Vec<JobRow>, StoreError> {
        jobs::list(&self.pool, status, kind, limit).await
    }
    async fn claim(&self, owner: &str) -> Result<Option<Claimed>, StoreError> {
        jobs::claim(&self.pool, owner).await
    }
    async fn heartbeat(&self, id: i64, owner: &str, progress: f64, stage: Option<&str>) -> Result<Beat, StoreError> {
        jobs::heartbeat(&self.pool, id, owner, progress, stage).await
    }
    async fn succeed(&self, id: i64, owner: &str, result: &str) -> Result<bool, StoreError> {
        jobs::succeed(&self.pool, id, owner, result).await
    }
    async fn fail(&self, id: i64, owner: &str, error: &JobError) -> Result<bool, StoreError> {
        jobs::fail(&self.pool, id, owner, error).await
    }
    async fn mark_cancelled(&self, id: i64, owner: &str) -> Result<bool, StoreError> {
        jobs::mark_cancelled(&self.pool, id, owner).await
    }
    async fn release(&self, id: i64, owner: &str) -> Result<bool, StoreError> {
        let released = jobs::release(&self.pool, id, owner).await?;
        if released {
            self.notify_queued();
        }
        Ok(released)
    }
    async fn cancel(&self, id: i64) -> Result<CancelOutcome, StoreError> {
        jobs::cancel(&self.pool, id).await
    }
    async fn reap(&self, dead_owners: &[String]) -> Result<Vec<i64>, StoreError> {
        let requeued = jobs::reap(&self.pool, dead_owners).await?;
        if !requeued.is_empty() {
            self.notify_queued();
        }
        Ok(requeued)
    }
    async fn lease_owners(&self) -> Result<Vec<String>, StoreError> {
        jobs::lease_owners(&self.pool).await
    }
    async fn job_counts(&self) -> Result<Vec<(String, String, i64)>, StoreError> {
        jobs::counts(&self.pool).await
    }
    async fn job_output(&self, id: i64, what: &str) -> Result<Option<String>, StoreError> {
        jobs::output(&self.pool, id, what).await
    }
    async fn record_job_output(&self, id: i64, what: &str, reference: &str) -> Result<(), StoreError> {
        jobs::record_output(&self.pool, id, what, reference).await
    }
    fn notify_queued(&self) {
        self.queued.notify_one();
    }
    async fn wait_queued(&self, timeout: Duration) {
        let _ = tokio::time::timeout(timeout, self.queued.notified()).await;
    }
    fn notify_changed(&self, id: i64) {
        // No follower: nothing to tell.
        let _ = self.changed.send(id);
    }
    fn changes(&self) -> tokio::sync::broadcast::Receiver<i64> {
        self.changed.subscribe()
    }
}

#[async_trait]
impl Backend for SqliteStore {
    async fn ping(&self) -> Result<(), StoreError> {
        file::check(&self.pool)?;
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }
    fn check_identity(&self) -> Result<(), StoreError> {
        file::check(&self.pool)
    }
    fn name(&self) -> &'static str {
        "sqlite"
    }
    fn free_bytes(&self) -> Option<std::io::Result<u64>> {
        Some(file::free_bytes(&self.pool))
    }
    fn location(&self) -> PathBuf {
        file::path_of(&self.pool)
    }
    async fn close(&self) {
        self.pool.close().await;
    }
}

#[cfg(test)]
impl SqliteStore {
    /// Ends the lease of job `id` (for the reaper's conformance test).
    pub(crate) async fn expire_lease_for_tests(&self, id: i64) {
        sqlx::query("UPDATE jobs SET lease_expires_at = '2000-01-01T00:00:00.000Z' WHERE id = $1")
            .bind(id)
            .execute(&self.pool)
            .await
            .unwrap();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn integrity_check_refuses_a_database_breaking_its_constraints() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.db");
        let db = SqliteStore::open(&path, true).await.unwrap();
        integrity_check(&db.pool).await.unwrap();
        let mut conn = db.pool.acquire().await.unwrap();
        sqlx::query("PRAGMA ignore_check_constraints = ON").execute(&mut *conn).await.unwrap();
        sqlx::query("INSERT INTO tokens (name, scope, hash, created_at) VALUES ('x', 'root', 'h', 't')")
            .execute(&mut *conn)
            .await
            .unwrap();
        drop(conn);
        db.close().await;
        let err = SqliteStore::open(&path, true).await.expect_err("a CHECK violation is refused");
        assert!(matches!(&err, StoreError::Corrupt(m) if m.contains("integrity_check")), "{err}");
    }

    #[tokio::test]
    async fn lease_times_come_from_the_database_clock() {
        let dir = tempfile::tempdir().unwrap();
        let db = SqliteStore::open(&dir.path().join("t.db"), true).await.unwrap();
        let caps = Caps { per_caller: 10, total: 10 };
        db.submit("pivot_calibration", &serde_json::json!({}), None, "t", caps).await.unwrap();
        let claimed = db.claim("w").await.unwrap().expect("a job");
        let (expires, db_now): (String, String) =
            sqlx::query_as(concat!("SELECT lease_expires_at, ", db_now!(), " FROM jobs WHERE id = $1"))
                .bind(claimed.id)
                .fetch_one(&db.pool)
                .await
                .unwrap();
        // The lease ends LEASE after the database's now (same text format, so the strings order like the times).
        assert!(expires > db_now, "{expires} vs {db_now}");
        let later: (String,) =
            sqlx::query_as(concat!("SELECT ", db_now!("+31 seconds"))).fetch_one(&db.pool).await.unwrap();
        assert!(expires < later.0, "{expires} vs {}", later.0);
        db.close().await;
    }
}
