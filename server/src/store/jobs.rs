//! Queries of the `jobs` table: the queue (docs/design.md, "Job queue").
//!
//! A worker *claims* the oldest queued job with one atomic
//! `UPDATE … WHERE id = (SELECT … LIMIT 1) RETURNING …` that sets it running,
//! stamps `lease_owner` and `lease_expires_at`, and counts the attempt. While
//! it computes, a heartbeat extends the lease, writes progress and stage, and
//! reads `cancel_requested`. Every later write of that run is conditioned on
//! the lease (`status = 'running' AND lease_owner = $owner`), so a worker
//! whose lease was reaped can never overwrite the re-run's state. The *reaper*
//! re-queues running jobs whose lease expired (and fails those interrupted
//! [`MAX_ATTEMPTS`] times, so that a job that kills the server cannot loop).
//!
//! The SQL is portable (`$n` placeholders, no SQLite-only functions);
//! PostgreSQL adds `FOR UPDATE SKIP LOCKED` to the claim's sub-select.

use super::{BEGIN_WRITE, Db, StoreError, now_rfc3339, rfc3339};
use std::time::{Duration, SystemTime};
use trackerr_api::job::{Job, JobError, JobStatus};

/// How long a claim or a heartbeat keeps the job.
pub const LEASE: Duration = Duration::from_secs(30);

/// Runs after which an interrupted job is failed instead of re-queued.
pub const MAX_ATTEMPTS: i64 = 5;

/// The column list of [`JobRow`] (a macro, so that queries stay `&'static str`).
macro_rules! columns {
    () => {
        "id, kind, status, params, progress, stage, result, error, seed, attempts, lease_owner, \
         lease_expires_at, cancel_requested, created_at, started_at, finished_at"
    };
}

/// One row of `jobs`.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct JobRow {
    /// Identifier.
    pub id: i64,
    /// Kind.
    pub kind: String,
    /// `queued`, `running`, `succeeded`, `failed` or `cancelled`.
    pub status: String,
    /// Parameters (JSON text).
    pub params: String,
    /// 0..1.
    pub progress: f64,
    /// Current stage.
    pub stage: Option<String>,
    /// Result JSON text, once succeeded.
    pub result: Option<String>,
    /// `{"title", "detail"}` JSON text, once failed.
    pub error: Option<String>,
    /// The seed, for kinds with randomness.
    pub seed: Option<i64>,
    /// Runs started so far.
    pub attempts: i64,
    /// Worker holding the lease.
    pub lease_owner: Option<String>,
    /// When the lease ends, RFC 3339.
    pub lease_expires_at: Option<String>,
    /// Whether a cancel was asked while it ran.
    pub cancel_requested: bool,
    /// Submission time.
    pub created_at: String,
    /// Start of the last run.
    pub started_at: Option<String>,
    /// End.
    pub finished_at: Option<String>,
}

impl JobRow {
    /// The status as an enum.
    pub fn status(&self) -> Result<JobStatus, StoreError> {
        self.status.parse().map_err(|_| StoreError::Corrupt(format!("job {}: status {:?}", self.id, self.status)))
    }

    /// The wire form (docs/api.md, `GET /jobs/{id}`).
    pub fn to_api(&self) -> Result<Job, StoreError> {
        let params = serde_json::from_str(&self.params)
            .map_err(|e| StoreError::Corrupt(format!("job {} params: {e}", self.id)))?;
        let error: Option<JobError> = self
            .error
            .as_deref()
            .map(serde_json::from_str)
            .transpose()
            .map_err(|e| StoreError::Corrupt(format!("job {} error: {e}", self.id)))?;
        Ok(Job {
            id: self.id,
            kind: self.kind.clone(),
            status: self.status()?,
            progress: self.progress,
            stage: self.stage.clone(),
            params,
            created_at: self.created_at.clone(),
            started_at: self.started_at.clone(),
            finished_at: self.finished_at.clone(),
            error,
        })
    }
}

/// A job a worker has claimed.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct Claimed {
    /// Identifier.
    pub id: i64,
    /// Kind.
    pub kind: String,
    /// Parameters (JSON text).
    pub params: String,
    /// This run's number (1 for the first).
    pub attempts: i64,
}

/// What a heartbeat learnt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Beat {
    /// The lease was extended; `cancel_requested` as stored.
    Held {
        /// Whether a cancel was asked.
        cancel_requested: bool,
    },
    /// The job is no longer ours (reaped, or cancelled while queued again).
    Lost,
}

fn lease_end(from: SystemTime) -> String {
    rfc3339(from + LEASE)
}

/// The caps [`insert`] enforces on queued + running jobs
/// (docs/reliability.md, "Job queue bounds").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Caps {
    /// Most of one caller (`submitted_by`).
    pub per_caller: i64,
    /// Most of all callers together.
    pub total: i64,
}

/// What [`insert`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum Inserted {
    /// The job was queued.
    Queued(Box<JobRow>),
    /// The caller already has `active` queued + running jobs, at or over [`Caps::per_caller`].
    CallerFull {
        /// Its queued + running jobs.
        active: i64,
    },
    /// The server already has `active` queued + running jobs, at or over [`Caps::total`].
    ServerFull {
        /// All queued + running jobs.
        active: i64,
    },
}

/// Queues a job whose params were checked, submitted by `caller` (see
/// `http::auth::Caller::key`), unless that would exceed `caps`. Counting and
/// inserting happen in one write transaction, so concurrent submissions
/// cannot overshoot a cap.
pub async fn insert(
    db: &Db,
    kind: &str,
    params: &serde_json::Value,
    seed: Option<i64>,
    caller: &str,
    caps: Caps,
) -> Result<Inserted, StoreError> {
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let (total, mine): (i64, i64) = sqlx::query_as(
        "SELECT COUNT(*), COALESCE(SUM(CASE WHEN submitted_by = $1 THEN 1 ELSE 0 END), 0) FROM jobs \
         WHERE status IN ('queued', 'running')",
    )
    .bind(caller)
    .fetch_one(&mut *tx)
    .await?;
    if mine >= caps.per_caller {
        return Ok(Inserted::CallerFull { active: mine });
    }
    if total >= caps.total {
        return Ok(Inserted::ServerFull { active: total });
    }
    let row: JobRow = sqlx::query_as(concat!(
        "INSERT INTO jobs (kind, status, params, progress, seed, attempts, cancel_requested, created_at, submitted_by) \
         VALUES ($1, 'queued', $2, 0, $3, 0, 0, $4, $5) RETURNING ",
        columns!()
    ))
    .bind(kind)
    .bind(params.to_string())
    .bind(seed)
    .bind(now_rfc3339())
    .bind(caller)
    .fetch_one(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(Inserted::Queued(Box::new(row)))
}

/// The job `id`, if any.
pub async fn get(db: &Db, id: i64) -> Result<Option<JobRow>, StoreError> {
    Ok(sqlx::query_as(concat!("SELECT ", columns!(), " FROM jobs WHERE id = $1")).bind(id).fetch_optional(db).await?)
}

/// Jobs, newest first, optionally of one status and/or kind, at most `limit`.
pub async fn list(
    db: &Db,
    status: Option<JobStatus>,
    kind: Option<&str>,
    limit: i64,
) -> Result<Vec<JobRow>, StoreError> {
    Ok(sqlx::query_as(concat!(
        "SELECT ",
        columns!(),
        " FROM jobs WHERE ($1 IS NULL OR status = $1) AND ($2 IS NULL OR kind = $2) ORDER BY id DESC LIMIT $3"
    ))
    .bind(status.map(JobStatus::as_str))
    .bind(kind)
    .bind(limit)
    .fetch_all(db)
    .await?)
}

/// Claims the oldest queued job for `owner`: running, leased for [`LEASE`],
/// one more attempt, progress reset. `None` when the queue is empty.
pub async fn claim(db: &Db, owner: &str) -> Result<Option<Claimed>, StoreError> {
    let now = SystemTime::now();
    Ok(sqlx::query_as(
        "UPDATE jobs SET status = 'running', lease_owner = $1, lease_expires_at = $2, attempts = attempts + 1, \
         started_at = $3, progress = 0, stage = NULL \
         WHERE id = (SELECT id FROM jobs WHERE status = 'queued' ORDER BY id LIMIT 1) AND status = 'queued' \
         RETURNING id, kind, params, attempts",
    )
    .bind(owner)
    .bind(lease_end(now))
    .bind(rfc3339(now))
    .fetch_optional(db)
    .await?)
}

/// Extends the lease of `id` held by `owner` and writes its progress.
pub async fn heartbeat(db: &Db, id: i64, owner: &str, progress: f64, stage: Option<&str>) -> Result<Beat, StoreError> {
    let row: Option<(bool,)> = sqlx::query_as(
        "UPDATE jobs SET lease_expires_at = $1, progress = $2, stage = $3 \
         WHERE id = $4 AND status = 'running' AND lease_owner = $5 RETURNING cancel_requested",
    )
    .bind(lease_end(SystemTime::now()))
    .bind(progress.clamp(0.0, 1.0))
    .bind(stage)
    .bind(id)
    .bind(owner)
    .fetch_optional(db)
    .await?;
    Ok(match row {
        Some((cancel_requested,)) => Beat::Held { cancel_requested },
        None => Beat::Lost,
    })
}

/// Stores the result of the run of `id` held by `owner`; `false` when the
/// lease was lost (the result is then dropped).
pub async fn succeed(db: &Db, id: i64, owner: &str, result: &str) -> Result<bool, StoreError> {
    let done = sqlx::query(
        "UPDATE jobs SET status = 'succeeded', progress = 1, result = $1, error = NULL, finished_at = $2, \
         lease_owner = NULL, lease_expires_at = NULL WHERE id = $3 AND status = 'running' AND lease_owner = $4",
    )
    .bind(result)
    .bind(now_rfc3339())
    .bind(id)
    .bind(owner)
    .execute(db)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// Marks the run of `id` held by `owner` failed with `error`.
pub async fn fail(db: &Db, id: i64, owner: &str, error: &JobError) -> Result<bool, StoreError> {
    let text = serde_json::to_string(error).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let done = sqlx::query(
        "UPDATE jobs SET status = 'failed', error = $1, finished_at = $2, lease_owner = NULL, \
         lease_expires_at = NULL WHERE id = $3 AND status = 'running' AND lease_owner = $4",
    )
    .bind(text)
    .bind(now_rfc3339())
    .bind(id)
    .bind(owner)
    .execute(db)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// Marks the run of `id` held by `owner` cancelled (it saw `cancel_requested`).
pub async fn mark_cancelled(db: &Db, id: i64, owner: &str) -> Result<bool, StoreError> {
    let done = sqlx::query(
        "UPDATE jobs SET status = 'cancelled', finished_at = $1, lease_owner = NULL, lease_expires_at = NULL \
         WHERE id = $2 AND status = 'running' AND lease_owner = $3",
    )
    .bind(now_rfc3339())
    .bind(id)
    .bind(owner)
    .execute(db)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// Returns the run of `id` held by `owner` to the queue (graceful shutdown):
/// queued, progress 0, lease cleared. The attempt still counts.
pub async fn release(db: &Db, id: i64, owner: &str) -> Result<bool, StoreError> {
    let done = sqlx::query(
        "UPDATE jobs SET status = 'queued', progress = 0, stage = NULL, lease_owner = NULL, lease_expires_at = NULL \
         WHERE id = $1 AND status = 'running' AND lease_owner = $2",
    )
    .bind(id)
    .bind(owner)
    .execute(db)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// What a cancel request did.
#[derive(Debug, Clone, PartialEq)]
pub enum CancelOutcome {
    /// No such job.
    NotFound,
    /// The job (now cancelled, cancel requested, or already final).
    Job(Box<JobRow>),
}

/// `POST /jobs/{id}/cancel`: a queued job is cancelled at once; a running one
/// gets `cancel_requested` (its worker sees it within a heartbeat and stops);
/// a finished one is left as it is.
pub async fn cancel(db: &Db, id: i64) -> Result<CancelOutcome, StoreError> {
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    sqlx::query(
        "UPDATE jobs SET status = 'cancelled', finished_at = $1, lease_owner = NULL, lease_expires_at = NULL \
         WHERE id = $2 AND status = 'queued'",
    )
    .bind(now_rfc3339())
    .bind(id)
    .execute(&mut *tx)
    .await?;
    sqlx::query("UPDATE jobs SET cancel_requested = 1 WHERE id = $1 AND status = 'running'")
        .bind(id)
        .execute(&mut *tx)
        .await?;
    let row: Option<JobRow> = sqlx::query_as(concat!("SELECT ", columns!(), " FROM jobs WHERE id = $1"))
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?;
    tx.commit().await?;
    Ok(row.map_or(CancelOutcome::NotFound, |r| CancelOutcome::Job(Box::new(r))))
}

/// `(id, lease_owner, lease_expires_at, attempts, cancel_requested)` of a running job.
type RunningRow = (i64, Option<String>, Option<String>, i64, bool);

/// The reaper: running jobs whose lease expired before now (or, with
/// `dead_owners`, whose owner is listed as gone) go back to the queue with
/// progress 0, and those that already ran [`MAX_ATTEMPTS`] times fail.
/// A cancel requested before the interruption is honoured (cancelled).
/// Returns the ids re-queued.
pub async fn reap(db: &Db, dead_owners: &[String]) -> Result<Vec<i64>, StoreError> {
    let now = now_rfc3339();
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let rows: Vec<RunningRow> = sqlx::query_as(
        "SELECT id, lease_owner, lease_expires_at, attempts, cancel_requested FROM jobs WHERE status = 'running'",
    )
    .fetch_all(&mut *tx)
    .await?;
    let mut requeued = Vec::new();
    for (id, owner, expires, attempts, cancel_requested) in rows {
        let expired = expires.as_deref().is_none_or(|e| e < now.as_str());
        let dead = owner.as_ref().is_some_and(|o| dead_owners.contains(o));
        if !(expired || dead) {
            continue;
        }
        if cancel_requested {
            sqlx::query(
                "UPDATE jobs SET status = 'cancelled', finished_at = $1, lease_owner = NULL, lease_expires_at = NULL \
                 WHERE id = $2",
            )
            .bind(&now)
            .bind(id)
            .execute(&mut *tx)
            .await?;
        } else if attempts >= MAX_ATTEMPTS {
            let error = JobError {
                title: "interrupted too often".into(),
                detail: format!(
                    "the job was interrupted {attempts} times (server stopped or crashed while it ran); not retried"
                ),
            };
            sqlx::query(
                "UPDATE jobs SET status = 'failed', error = $1, finished_at = $2, lease_owner = NULL, \
                 lease_expires_at = NULL WHERE id = $3",
            )
            .bind(serde_json::to_string(&error).unwrap_or_default())
            .bind(&now)
            .bind(id)
            .execute(&mut *tx)
            .await?;
        } else {
            sqlx::query(
                "UPDATE jobs SET status = 'queued', progress = 0, stage = NULL, lease_owner = NULL, \
                 lease_expires_at = NULL WHERE id = $1",
            )
            .bind(id)
            .execute(&mut *tx)
            .await?;
            requeued.push(id);
        }
    }
    tx.commit().await?;
    Ok(requeued)
}

/// Owners of the leases of running jobs.
pub async fn lease_owners(db: &Db) -> Result<Vec<String>, StoreError> {
    let rows: Vec<(String,)> =
        sqlx::query_as("SELECT DISTINCT lease_owner FROM jobs WHERE status = 'running' AND lease_owner IS NOT NULL")
            .fetch_all(db)
            .await?;
    Ok(rows.into_iter().map(|r| r.0).collect())
}

/// Number of jobs per (kind, status), for `/metrics`.
pub async fn counts(db: &Db) -> Result<Vec<(String, String, i64)>, StoreError> {
    Ok(sqlx::query_as("SELECT kind, status, COUNT(*) FROM jobs GROUP BY kind, status ORDER BY kind, status")
        .fetch_all(db)
        .await?)
}

/// The row (`what`: `session`, `model`, `tool`) that an earlier run of job
/// `id` created, if it recorded one.
pub async fn output(db: &Db, id: i64, what: &str) -> Result<Option<String>, StoreError> {
    let row: Option<(String,)> = sqlx::query_as("SELECT ref FROM job_outputs WHERE job_id = $1 AND what = $2")
        .bind(id)
        .bind(what)
        .fetch_optional(db)
        .await?;
    Ok(row.map(|r| r.0))
}

/// Records that job `id` created the row `reference` (see [`output`]).
pub async fn record_output(db: &Db, id: i64, what: &str, reference: &str) -> Result<(), StoreError> {
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    sqlx::query(
        "INSERT INTO job_outputs (job_id, what, ref) VALUES ($1, $2, $3) \
         ON CONFLICT (job_id, what) DO UPDATE SET ref = excluded.ref",
    )
    .bind(id)
    .bind(what)
    .bind(reference)
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(())
}
