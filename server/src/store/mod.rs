//! Storage behind two traits (docs/design.md, "Storage"): a [`Store`] for
//! trackers, tools, sessions, models and tokens, and a [`JobQueue`] for the
//! job queue. A backend implements both ([`Backend`]); the rest of the server
//! holds a [`Db`], a shared handle on one, and never names the database
//! library. Two backends: SQLite ([`sqlite`], the default: a file) and
//! PostgreSQL ([`postgres`], chosen by a `postgres://` URL; see [`open`]);
//! both run the same conformance suite (`conformance`, in the tests).
//!
//! The records stored and returned are in [`jobs`], [`sessions`], [`tokens`]
//! and [`tools`]; the session frames' blob layout is [`frame_blob`].

pub mod frame_blob;
pub mod jobs;
pub mod postgres;
pub mod sessions;
mod sql_rows;
pub mod sqlite;
pub mod tokens;
pub mod tools;

#[cfg(test)]
mod conformance;

use async_trait::async_trait;
use jobs::{Beat, CancelOutcome, Caps, Claimed, Inserted, JobRow};
use sessions::{LoadedSession, NewSession, SessionRow};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokens::{ActiveToken, Scope, TokenInfo};
use tools::StoredTool;
use trackerr_api::job::{JobError, JobStatus};
use trackerr_api::model::ModelRecord;
use trackerr_api::tool::ToolSpec;
use trackerr_api::tracker::{NewTracker, Tracker};
use trackerr_core::model::ErrorModel;

/// The storage handle shared by every request and worker.
pub type Db = Arc<dyn Backend>;

/// Trackers, tools, sessions, models and tokens. Every write is one
/// transaction; a method that names a missing parent answers
/// [`StoreError::NotFound`].
#[async_trait]
pub trait Store: Send + Sync {
    /// Inserts a tracker (already validated); [`StoreError::Conflict`] when the name is taken.
    async fn create_tracker(&self, new: &NewTracker) -> Result<Tracker, StoreError>;
    /// Every tracker, by name.
    async fn trackers(&self) -> Result<Vec<Tracker>, StoreError>;
    /// The tracker named `name`, if any.
    async fn tracker(&self, name: &str) -> Result<Option<Tracker>, StoreError>;
    /// Whether a tracker named `name` exists.
    async fn tracker_exists(&self, name: &str) -> Result<bool, StoreError>;

    /// Inserts the builtin tools ([`tools::BUILTINS`]) that are absent; an
    /// existing row of the same name is left alone.
    async fn insert_builtin_tools(&self) -> Result<(), StoreError>;
    /// Inserts a user tool whose JSON text `json` (already validated) is named
    /// `name`: [`StoreError::ReadOnly`] for a builtin's name,
    /// [`StoreError::Conflict`] for any other taken name.
    async fn create_tool(&self, name: &str, json: &str) -> Result<StoredTool, StoreError>;
    /// Every tool, by name.
    async fn tools(&self) -> Result<Vec<StoredTool>, StoreError>;
    /// The tool named `name`, if any.
    async fn tool(&self, name: &str) -> Result<Option<StoredTool>, StoreError>;
    /// The parsed tool named `name`, if any.
    async fn tool_spec(&self, name: &str) -> Result<Option<ToolSpec>, StoreError> {
        self.tool(name).await?.map(|t| t.spec()).transpose()
    }

    /// Stores `new` and returns its id; [`StoreError::NotFound`] when its
    /// tracker or tool does not exist.
    async fn insert_session(&self, new: NewSession) -> Result<i64, StoreError>;
    /// The metadata of session `id`, if any.
    async fn session(&self, id: i64) -> Result<Option<SessionRow>, StoreError>;
    /// The sessions of `tracker`, oldest first.
    async fn sessions_of(&self, tracker: &str) -> Result<Vec<SessionRow>, StoreError>;
    /// Deletes session `id`; `false` when there was none.
    async fn delete_session(&self, id: i64) -> Result<bool, StoreError>;
    /// The metadata and the encoded frames ([`frame_blob`]) of session `id`, if any.
    async fn session_with_blob(&self, id: i64) -> Result<Option<(SessionRow, Vec<u8>)>, StoreError>;
    /// Session `id` with its decoded frames; [`StoreError::NotFound`] when absent.
    async fn load_session(&self, id: i64) -> Result<LoadedSession, StoreError> {
        let (meta, blob) = self
            .session_with_blob(id)
            .await?
            .ok_or_else(|| StoreError::NotFound { what: "session", key: id.to_string() })?;
        let data = sessions::session_data(&meta, &blob)?;
        Ok(LoadedSession { meta, data })
    }

    /// Stores `model` (already validated) as the next version of `tracker`'s
    /// models (`max(version) + 1`), made as `source` describes; with
    /// `activate` it also becomes the tracker's active model.
    async fn insert_model(
        &self,
        tracker: &str,
        source: serde_json::Value,
        model: &ErrorModel,
        activate: bool,
    ) -> Result<ModelRecord, StoreError>;
    /// The model with this id, if any.
    async fn model(&self, id: i64) -> Result<Option<ModelRecord>, StoreError>;
    /// Every model of `tracker`, by version; [`StoreError::NotFound`] for an unknown tracker.
    async fn models_of(&self, tracker: &str) -> Result<Vec<ModelRecord>, StoreError>;
    /// Makes model `model_id` the active model of `tracker` and returns it:
    /// [`StoreError::NotFound`] for an unknown tracker or model,
    /// [`StoreError::Invalid`] on `model_id` for a model of another tracker.
    async fn activate_model(&self, tracker: &str, model_id: i64) -> Result<ModelRecord, StoreError>;
    /// The id of `tracker`'s active model, `None` when none is active;
    /// [`StoreError::NotFound`] for an unknown tracker.
    async fn active_model_id(&self, tracker: &str) -> Result<Option<i64>, StoreError>;
    /// Changes after every activation committed through this handle: a cache
    /// of active model ids that read it *before* reading the store stays
    /// valid while it is unchanged.
    fn activation_generation(&self) -> u64;

    /// Stores a token named `name` with `scope` whose SHA-256 is `digest`; a
    /// name already held by a token that is not revoked is a conflict.
    async fn insert_token(&self, name: &str, scope: Scope, digest: &[u8; 32]) -> Result<(), StoreError>;
    /// Every token, oldest first (revoked ones included).
    async fn tokens(&self) -> Result<Vec<TokenInfo>, StoreError>;
    /// Revokes the token named `name` (not found when no unrevoked token has that name).
    async fn revoke_token(&self, name: &str) -> Result<(), StoreError>;
    /// The tokens that are not revoked.
    async fn active_tokens(&self) -> Result<Vec<ActiveToken>, StoreError>;
    /// Whether any token is not revoked (then the API requires one).
    async fn any_active_token(&self) -> Result<bool, StoreError>;
    /// Records that the token with `digest` was used now.
    async fn touch_token(&self, digest: &[u8; 32]) -> Result<(), StoreError>;
}

/// The job queue (docs/design.md, "Job queue"; the rules in [`jobs`]). Lease
/// times come from the database's clock. Every write of a run is conditioned
/// on `owner` still holding the lease: `false` (or [`Beat::Lost`]) when it does not.
#[async_trait]
pub trait JobQueue: Send + Sync {
    /// Queues a job whose params were checked, submitted by `caller`, unless
    /// that would exceed `caps` (counted and inserted atomically).
    async fn submit(
        &self,
        kind: &str,
        params: &serde_json::Value,
        seed: Option<i64>,
        caller: &str,
        caps: Caps,
    ) -> Result<Inserted, StoreError>;
    /// The job `id`, if any.
    async fn job(&self, id: i64) -> Result<Option<JobRow>, StoreError>;
    /// Jobs, newest first, optionally of one status and/or kind, at most `limit`.
    async fn jobs(&self, status: Option<JobStatus>, kind: Option<&str>, limit: i64) -> Result<Vec<JobRow>, StoreError>;
    /// Claims the oldest queued job for `owner`: running, leased for
    /// [`jobs::LEASE`], one more attempt, progress reset. `None` when the
    /// queue is empty. Concurrent claims never get the same job.
    async fn claim(&self, owner: &str) -> Result<Option<Claimed>, StoreError>;
    /// Extends the lease of `id` held by `owner` and writes its progress.
    async fn heartbeat(&self, id: i64, owner: &str, progress: f64, stage: Option<&str>) -> Result<Beat, StoreError>;
    /// Stores the result of the run of `id` held by `owner`.
    async fn succeed(&self, id: i64, owner: &str, result: &str) -> Result<bool, StoreError>;
    /// Marks the run of `id` held by `owner` failed with `error`.
    async fn fail(&self, id: i64, owner: &str, error: &JobError) -> Result<bool, StoreError>;
    /// Marks the run of `id` held by `owner` cancelled (it saw `cancel_requested`).
    async fn mark_cancelled(&self, id: i64, owner: &str) -> Result<bool, StoreError>;
    /// Returns the run of `id` held by `owner` to the queue (graceful
    /// shutdown): queued, progress 0, lease cleared; the attempt still counts.
    async fn release(&self, id: i64, owner: &str) -> Result<bool, StoreError>;
    /// A queued job is cancelled at once; a running one gets
    /// `cancel_requested`; a finished one is left as it is.
    async fn cancel(&self, id: i64) -> Result<CancelOutcome, StoreError>;
    /// The reaper: running jobs whose lease expired (or whose owner is in
    /// `dead_owners`) go back to the queue with progress 0; those that ran
    /// [`jobs::MAX_ATTEMPTS`] times fail; a cancel requested before the
    /// interruption is honoured. Returns the ids re-queued.
    async fn reap(&self, dead_owners: &[String]) -> Result<Vec<i64>, StoreError>;
    /// Owners of the leases of running jobs.
    async fn lease_owners(&self) -> Result<Vec<String>, StoreError>;
    /// Number of jobs per (kind, status), for `/metrics`.
    async fn job_counts(&self) -> Result<Vec<(String, String, i64)>, StoreError>;
    /// The row (`what`: `session`, `model`, `tool`) that an earlier run of
    /// job `id` created, if it recorded one.
    async fn job_output(&self, id: i64, what: &str) -> Result<Option<String>, StoreError>;
    /// Records that job `id` created the row `reference` (see [`JobQueue::job_output`]).
    async fn record_job_output(&self, id: i64, what: &str, reference: &str) -> Result<(), StoreError>;
    /// Tells idle workers that a job was queued.
    fn notify_queued(&self);
    /// Waits until [`JobQueue::notify_queued`] is called or `timeout` passes
    /// (the idle worker's wake-up).
    async fn wait_queued(&self, timeout: Duration);
    /// Tells this process's followers of job `id` (its event streams) that
    /// the job changed: claimed, progressed, finished or cancelled here.
    /// Changes made by other instances reach them by polling only.
    fn notify_changed(&self, id: i64);
    /// The ids given to [`JobQueue::notify_changed`] from now on.
    fn changes(&self) -> tokio::sync::broadcast::Receiver<i64>;
}

/// How many job changes a slow follower may fall behind before it is told
/// it lagged (it then re-reads its job, as on a change).
pub const CHANGES_CAPACITY: usize = 64;

/// A storage backend: both traits, plus what the server asks of the database as a whole.
#[async_trait]
pub trait Backend: Store + JobQueue + std::fmt::Debug {
    /// Whether the database answers and is still the one opened (for `/healthz`).
    async fn ping(&self) -> Result<(), StoreError>;
    /// [`StoreError::Gone`] unless the database is still the one opened (a
    /// file backend: same device and inode at its path; docs/reliability.md,
    /// "Database identity"). Cheap: called before every claim and write of a result.
    fn check_identity(&self) -> Result<(), StoreError>;
    /// Free bytes where the database grows, when the backend can tell (docs/reliability.md, "Disk full").
    fn free_bytes(&self) -> Option<std::io::Result<u64>>;
    /// Where the data lives, for messages (a file path).
    fn location(&self) -> PathBuf;
    /// The backend's name, as `/healthz` reports it: `sqlite` or `postgres`.
    fn name(&self) -> &'static str;
    /// Closes the connections (waits for those in use).
    async fn close(&self);
}

/// Opens the database that `location` (what `--db` gives) names: a
/// `postgres://` or `postgresql://` URL is a PostgreSQL database (see
/// [`postgres::PgStore::open`]; it must exist, `create` does not apply); a
/// path, or a `sqlite:` URL (`sqlite:data/t.db`, `sqlite:///abs/t.db`), is a
/// SQLite file (see [`sqlite::SqliteStore::open`]).
pub async fn open(location: &Path, create: bool) -> Result<Db, StoreError> {
    let text = location.to_str().unwrap_or_default();
    if postgres::is_url(text) {
        return Ok(Arc::new(postgres::PgStore::open(text).await?));
    }
    Ok(Arc::new(sqlite::SqliteStore::open(&sqlite_path(location), create).await?))
}

/// What `trackerr backup` and `restore` say about a PostgreSQL database.
pub const POSTGRES_BACKUP: &str = "a PostgreSQL database is backed up with PostgreSQL's own tools: \
     pg_dump --format=custom --file=trackerr.dump URL, and restored with pg_restore --clean --if-exists --dbname=URL trackerr.dump \
     (docs/deploy.md, \"Backups\")";

/// `trackerr backup`: a consistent, checked copy of the live SQLite
/// database at `location` in `to` ([`sqlite::backup::backup`]).
pub async fn backup(location: &Path, to: &Path) -> Result<sqlite::backup::Copied, StoreError> {
    sqlite::backup::backup(&sqlite_file(location)?, to).await
}

/// `trackerr restore`: the SQLite database at `location` replaced by the
/// checked backup `from` ([`sqlite::backup::restore`]).
pub async fn restore(from: &Path, location: &Path, replace: bool) -> Result<sqlite::backup::Copied, StoreError> {
    sqlite::backup::restore(from, &sqlite_file(location)?, replace).await
}

/// The SQLite file of `location`; for a PostgreSQL URL, what to use instead ([`POSTGRES_BACKUP`]).
fn sqlite_file(location: &Path) -> Result<PathBuf, StoreError> {
    if postgres::is_url(location.to_str().unwrap_or_default()) {
        return Err(StoreError::Unusable(POSTGRES_BACKUP.into()));
    }
    Ok(sqlite_path(location))
}

/// The file a SQLite location names: the path after `sqlite://` or `sqlite:`
/// (without a `?query`), or `location` itself.
fn sqlite_path(location: &Path) -> PathBuf {
    let Some(url) = location.to_str().and_then(|t| t.strip_prefix("sqlite:")) else {
        return location.to_path_buf();
    };
    let path = url.strip_prefix("//").unwrap_or(url);
    PathBuf::from(path.split_once('?').map_or(path, |(p, _)| p))
}

/// Where `location` (what `--db` gives) points, for messages: a PostgreSQL
/// URL without its password, anything else as it is.
pub fn describe(location: &Path) -> String {
    let text = location.display().to_string();
    if !postgres::is_url(&text) {
        return text;
    }
    let Some((scheme, rest)) = text.split_once("://") else { return text };
    match rest.split_once('@') {
        Some((user, host)) if user.contains(':') => {
            format!("{scheme}://{}:***@{host}", user.split_once(':').map_or(user, |(u, _)| u))
        }
        _ => text,
    }
}

/// As [`open`], creating a SQLite file if missing.
pub async fn connect(path: &Path) -> Result<Db, StoreError> {
    open(path, true).await
}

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
    /// The stored data refuses the request: `field` of the request is at
    /// fault (e.g. activating a model of another tracker: `model_id`).
    #[error("{field}: {message}")]
    Invalid {
        /// The request field at fault.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The database failed (the backend's error, as text and source).
    #[error("database error: {0}")]
    Database(Box<dyn std::error::Error + Send + Sync>),
    /// The database's file system is full (SQLite's `SQLITE_FULL`,
    /// PostgreSQL's `disk_full` (SQLSTATE 53100), `ENOSPC`).
    #[error("database error: {0}")]
    Full(Box<dyn std::error::Error + Send + Sync>),
    /// A migration failed.
    #[error("migration failed: {0}")]
    Migrate(Box<dyn std::error::Error + Send + Sync>),
    /// The database directory could not be created.
    #[error("cannot create the database directory: {0}")]
    Io(#[from] std::io::Error),
    /// The database file does not exist and creating it was not asked for.
    #[error(
        "it does not exist: pass --create to create a new, empty database at {} \
         (or check the path: a mistyped --db, an unmounted volume?)", .0.display()
    )]
    Missing(PathBuf),
    /// The file the server opened is no longer the one at its path (see [`Backend::check_identity`]).
    #[error("{0}")]
    Gone(String),
    /// The database file (or its directory) cannot be used at start-up: not
    /// a regular file, read-only, not readable; the text says which.
    #[error("{0}")]
    Unusable(String),
    /// The database's schema is newer than this binary's migrations
    /// (docs/deploy.md, "Upgrades"): a downgrade, refused.
    #[error(
        "its schema is at version {database}, newer than version {binary}, the last this trackerr knows: \
         it was written by a newer trackerr and a downgrade is refused; run that version again \
         (or restore a backup taken with this one)"
    )]
    Newer {
        /// The last migration the database records.
        database: i64,
        /// The last migration of this binary.
        binary: i64,
    },
}

/// Refuses a database whose last applied migration (`database`) is newer than
/// the last of `migrator` ([`StoreError::Newer`]): migrations only go forward.
pub fn check_schema_version(database: i64, migrator: &sqlx::migrate::Migrator) -> Result<(), StoreError> {
    let binary = migrator.iter().map(|m| m.version).max().unwrap_or(0);
    if database > binary { Err(StoreError::Newer { database, binary }) } else { Ok(()) }
}

/// The `title` of a job that failed because the database's file system is full.
pub const STORAGE_FULL_TITLE: &str = "insufficient storage";

/// What a client is told when the database's file system is full
/// (docs/reliability.md, "Disk full").
pub const STORAGE_FULL: &str = "insufficient storage: the database's file system is full (SQLITE_FULL / ENOSPC); \
     nothing was stored. Free space on it and retry (no restart needed)";

/// `ENOSPC` ("no space left on device") on Linux and the BSDs.
pub(crate) const ENOSPC: i32 = 28;

impl StoreError {
    /// Whether this is a full file system: [`StoreError::Full`] or an I/O error `ENOSPC`.
    pub fn is_storage_full(&self) -> bool {
        match self {
            Self::Full(_) => true,
            Self::Io(e) => e.raw_os_error() == Some(ENOSPC),
            _ => false,
        }
    }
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

    #[test]
    fn locations() {
        assert_eq!(sqlite_path(Path::new("data/t.db")), Path::new("data/t.db"));
        assert_eq!(sqlite_path(Path::new("sqlite:data/t.db")), Path::new("data/t.db"));
        assert_eq!(sqlite_path(Path::new("sqlite:///abs/t.db?mode=rwc")), Path::new("/abs/t.db"));
        assert!(postgres::is_url("postgres://h/db") && postgres::is_url("postgresql://h/db"));
        assert!(!postgres::is_url("data/postgres.db"));
        assert_eq!(describe(Path::new("postgres://u:secret@h/db")), "postgres://u:***@h/db");
        assert_eq!(describe(Path::new("postgres://u@h/db")), "postgres://u@h/db");
        assert_eq!(describe(Path::new("data/t.db")), "data/t.db");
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
