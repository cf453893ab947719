//! The PostgreSQL backend (docs/design.md, "Storage"): a pool
//! on one database, the schema of `migrations/postgres/`. Queries use runtime
//! `query_as` with explicit column lists and `$n` placeholders, as the SQLite
//! backend does; times are `TIMESTAMPTZ`, written from the database's clock
//! (`now()`) and read back as RFC 3339 UTC text with milliseconds
//! ([`ts!`]), the format of the SQLite backend. One module of queries per
//! table; [`PgStore`] implements [`Store`], [`JobQueue`] and [`Backend`].
//!
//! Several server instances may share the database. The idle-worker wake-up
//! and the activation generation are per instance, as in SQLite, and are
//! carried between instances by `LISTEN/NOTIFY`: a submission (and a release
//! or a reap that re-queues) issues `NOTIFY` on [`JOBS_CHANNEL`] in its
//! transaction, an activation on [`MODELS_CHANNEL`]; each instance's listener
//! task turns the notifications of *other* instances (the payload is the
//! sender's instance id) into a wake-up or a generation bump. The workers'
//! wait keeps its timeout as the fallback when a notification is lost.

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
use super::{Backend, JobQueue, Store, StoreError};
use async_trait::async_trait;
use sqlx::PgPool;
use sqlx::migrate::Migrator;
use sqlx::postgres::{PgConnectOptions, PgDatabaseError, PgListener, PgPoolOptions};
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::Notify;
use tokio::task::JoinHandle;
use trackerr_api::job::{JobError, JobStatus};
use trackerr_api::model::ModelRecord;
use trackerr_api::tracker::{NewTracker, Tracker};
use trackerr_core::model::ErrorModel;

/// The pool the query modules run on.
type Db = PgPool;

/// The PostgreSQL migrations of `migrations/postgres/`, embedded at compile time.
pub static MIGRATOR: Migrator = sqlx::migrate!("../migrations/postgres");

/// The `NOTIFY` channel of queued jobs (payload: the sender's instance id).
pub const JOBS_CHANNEL: &str = "trackerr_jobs";

/// The `NOTIFY` channel of model activations (payload: the sender's instance id).
pub const MODELS_CHANNEL: &str = "trackerr_models";

/// Connections of the pool (the listener holds one of them).
const MAX_CONNECTIONS: u32 = 10;

/// How long the listener waits before connecting again after a failure.
const LISTENER_RETRY: Duration = Duration::from_secs(1);

/// A `TIMESTAMPTZ` column read as RFC 3339 UTC text with milliseconds
/// (`2026-12-13T19:49:34.123Z`, the SQLite backend's format), under its own
/// name; `ts!("m.", "created_at")` reads `m.created_at`.
macro_rules! ts {
    ($col:literal) => {
        ts!("", $col)
    };
    ($prefix:literal, $col:literal) => {
        concat!("to_char(", $prefix, $col, " AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"') AS ", $col)
    };
}
pub(crate) use ts;

/// SQLSTATE `disk_full`.
const DISK_FULL: &str = "53100";

/// Whether `e` is PostgreSQL's `disk_full` (SQLSTATE 53100); `None` when
/// `e` is not a PostgreSQL error (the shared `From<sqlx::Error>` of
/// [`StoreError`] asks each backend).
pub(crate) fn is_disk_full(e: &sqlx::Error) -> Option<bool> {
    let pg = e.as_database_error()?.try_downcast_ref::<PgDatabaseError>()?;
    Some(pg.code() == DISK_FULL)
}

/// Whether `e` is a unique-constraint violation (SQLSTATE 23505).
fn is_unique_violation(e: &sqlx::Error) -> bool {
    e.as_database_error().is_some_and(|d| d.is_unique_violation())
}

/// Whether `location` (what `--db` gives) names a PostgreSQL database: a
/// `postgres://` or `postgresql://` URL.
pub fn is_url(location: &str) -> bool {
    location.starts_with("postgres://") || location.starts_with("postgresql://")
}

/// What one instance shares with its listener task.
#[derive(Debug)]
struct Shared {
    /// This instance's id, the payload of its notifications (so that its
    /// listener can skip its own).
    instance: String,
    queued: Notify,
    changed: tokio::sync::broadcast::Sender<i64>,
    activations: AtomicU64,
}

impl Shared {
    fn activated(&self) {
        self.activations.fetch_add(1, Ordering::AcqRel);
    }
}

/// A PostgreSQL database.
#[derive(Debug)]
pub struct PgStore {
    pool: PgPool,
    shared: Arc<Shared>,
    listener: Mutex<Option<JoinHandle<()>>>,
    location: String,
}

impl PgStore {
    /// Connects to the database at `url`
    /// (`postgres://user:password@host:port/database`, or
    /// `postgres://user@localhost/database?host=/socket/dir` for a Unix
    /// socket), migrates it, inserts the builtin tools that are absent and
    /// starts listening on [`JOBS_CHANNEL`] and [`MODELS_CHANNEL`]. The
    /// database must exist; its tables are created by the migrations.
    pub async fn open(url: &str) -> Result<Self, StoreError> {
        let options = PgConnectOptions::from_str(url)
            .map_err(|e| StoreError::Unusable(format!("not a PostgreSQL URL: {e}")))?
            .application_name("trackerr");
        Self::open_with(options).await
    }

    /// As [`PgStore::open`], with the connection options already parsed.
    pub async fn open_with(options: PgConnectOptions) -> Result<Self, StoreError> {
        let location = describe(&options);
        let pool = PgPoolOptions::new().max_connections(MAX_CONNECTIONS).connect_with(options).await?;
        if let Err(e) = async {
            let migrated: bool =
                sqlx::query_scalar("SELECT to_regclass('_sqlx_migrations') IS NOT NULL").fetch_one(&pool).await?;
            if migrated {
                let applied: Option<i64> =
                    sqlx::query_scalar("SELECT max(version) FROM _sqlx_migrations").fetch_one(&pool).await?;
                super::check_schema_version(applied.unwrap_or(0), &MIGRATOR)?;
            }
            MIGRATOR.run(&pool).await?;
            tools::insert_builtins(&pool).await
        }
        .await
        {
            pool.close().await;
            return Err(e);
        }
        let shared = Arc::new(Shared {
            instance: format!("{:016x}", rand::random::<u64>()),
            queued: Notify::new(),
            changed: tokio::sync::broadcast::channel(crate::store::CHANGES_CAPACITY).0,
            activations: AtomicU64::new(0),
        });
        let listener = match listen(&pool).await {
            Ok(l) => l,
            Err(e) => {
                pool.close().await;
                return Err(e.into());
            }
        };
        let task = tokio::spawn(relay(listener, pool.clone(), shared.clone()));
        Ok(Self { pool, shared, listener: Mutex::new(Some(task)), location })
    }

    /// Tells the other instances, in `tx`, that a job was queued.
    async fn notify_jobs(&self, tx: &mut sqlx::PgConnection) -> Result<(), StoreError> {
        notify(tx, JOBS_CHANNEL, &self.shared.instance).await
    }

    fn stop_listener(&self) {
        if let Some(task) = self.listener.lock().unwrap_or_else(|e| e.into_inner()).take() {
            task.abort();
        }
    }
}

impl Drop for PgStore {
    fn drop(&mut self) {
        self.stop_listener();
    }
}

/// `NOTIFY channel, payload` in the transaction of `conn` (sent at its commit).
async fn notify(conn: &mut sqlx::PgConnection, channel: &str, payload: &str) -> Result<(), StoreError> {
    sqlx::query("SELECT pg_notify($1, $2)").bind(channel).bind(payload).execute(conn).await?;
    Ok(())
}

/// A listener on both channels (its connection is one of the pool's).
async fn listen(pool: &PgPool) -> Result<PgListener, sqlx::Error> {
    let mut listener = PgListener::connect_with(pool).await?;
    listener.listen_all([JOBS_CHANNEL, MODELS_CHANNEL]).await?;
    Ok(listener)
}

/// The listener task: turns the notifications of other instances into a
/// wake-up of one idle worker ([`JOBS_CHANNEL`]) or a bump of the activation
/// generation ([`MODELS_CHANNEL`]). A lost connection may have lost
/// notifications: after reconnecting it bumps the generation and wakes a
/// worker, as if both had arrived. Ends when the pool closes.
async fn relay(mut listener: PgListener, pool: PgPool, shared: Arc<Shared>) {
    loop {
        match listener.try_recv().await {
            Ok(Some(n)) if n.payload() == shared.instance => {}
            Ok(Some(n)) if n.channel() == MODELS_CHANNEL => shared.activated(),
            Ok(Some(_)) => shared.queued.notify_one(),
            Ok(None) => {
                shared.activated();
                shared.queued.notify_one();
            }
            Err(_) if pool.is_closed() => return,
            Err(e) => {
                tracing::warn!(error = %e, "PostgreSQL listener failed; reconnecting");
                loop {
                    tokio::time::sleep(LISTENER_RETRY).await;
                    if pool.is_closed() {
                        return;
                    }
                    match listen(&pool).await {
                        Ok(l) => {
                            listener = l;
                            break;
                        }
                        Err(e) => tracing::warn!(error = %e, "PostgreSQL listener cannot reconnect"),
                    }
                }
                shared.activated();
                shared.queued.notify_one();
            }
        }
    }
}

/// The database of `options` for messages, without the password:
/// `postgres://user@host:port/database` (host a socket directory for a Unix socket).
fn describe(options: &PgConnectOptions) -> String {
    let host = match options.get_socket() {
        Some(socket) => socket.display().to_string(),
        None => options.get_host().to_string(),
    };
    format!(
        "postgres://{}@{host}:{}/{}",
        options.get_username(),
        options.get_port(),
        options.get_database().unwrap_or_default()
    )
}

#[async_trait]
impl Store for PgStore {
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
        let instance = activate.then_some(self.shared.instance.as_str());
        let record = models::insert(&self.pool, tracker, source, model, instance).await?;
        if activate {
            self.shared.activated();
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
        let record = models::activate(&self.pool, tracker, model_id, &self.shared.instance).await?;
        self.shared.activated();
        Ok(record)
    }
    async fn active_model_id(&self, tracker: &str) -> Result<Option<i64>, StoreError> {
        models::active_id(&self.pool, tracker).await
    }
    fn activation_generation(&self) -> u64 {
        self.shared.activations.load(Ordering::Acquire)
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
impl JobQueue for PgStore {
    async fn submit(
        &self,
        kind: &str,
        params: &serde_json::Value,
        seed: Option<i64>,
        caller: &str,
        caps: Caps,
    ) -> Result<Inserted, StoreError> {
        let inserted = jobs::insert(&self.pool, kind, params, seed, caller, caps, &self.shared.instance).await?;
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
        let mut tx = self.pool.begin().await?;
        let released = jobs::release(&mut tx, id, owner).await?;
        if released {
            self.notify_jobs(&mut tx).await?;
        }
        tx.commit().await?;
        if released {
            self.notify_queued();
        }
        Ok(released)
    }
    async fn cancel(&self, id: i64) -> Result<CancelOutcome, StoreError> {
        jobs::cancel(&self.pool, id).await
    }
    async fn reap(&self, dead_owners: &[String]) -> Result<Vec<i64>, StoreError> {
        let mut tx = self.pool.begin().await?;
        let requeued = jobs::reap(&mut tx, dead_owners).await?;
        if !requeued.is_empty() {
            self.notify_jobs(&mut tx).await?;
        }
        tx.commit().await?;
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
        self.shared.queued.notify_one();
    }
    async fn wait_queued(&self, timeout: Duration) {
        let _ = tokio::time::timeout(timeout, self.shared.queued.notified()).await;
    }
    fn notify_changed(&self, id: i64) {
        // No follower: nothing to tell.
        let _ = self.shared.changed.send(id);
    }
    fn changes(&self) -> tokio::sync::broadcast::Receiver<i64> {
        self.shared.changed.subscribe()
    }
}

#[async_trait]
impl Backend for PgStore {
    async fn ping(&self) -> Result<(), StoreError> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }
    /// A server's database is not a file that can be replaced under it: always `Ok`.
    fn check_identity(&self) -> Result<(), StoreError> {
        Ok(())
    }
    fn name(&self) -> &'static str {
        "postgres"
    }
    /// The server's disk is not visible from here: `None` (a full disk still
    /// answers [`StoreError::Full`], SQLSTATE 53100).
    fn free_bytes(&self) -> Option<std::io::Result<u64>> {
        None
    }
    fn location(&self) -> PathBuf {
        PathBuf::from(&self.location)
    }
    async fn close(&self) {
        self.stop_listener();
        self.pool.close().await;
    }
}

pub mod testing;
