//! Queries of the `jobs` table: the queue (docs/design.md, "Job queue"), with
//! the rules of [`crate::store::jobs`].
//!
//! A worker *claims* with one statement: a CTE picks the oldest job that is
//! queued, or running with a lease that expired on the database's clock (its
//! worker is gone; not one that asked to be cancelled nor one at its last
//! attempt, which the reaper finishes), `FOR UPDATE SKIP LOCKED` so that
//! concurrent claims take different rows without waiting, and the `UPDATE`
//! leases it for [`LEASE`] from `now()`. Every later write of that run is
//! conditioned on the lease (`status = 'running' AND lease_owner = $owner`).
//! Submissions count and insert under a transaction-level advisory lock, so
//! concurrent ones cannot overshoot a cap.

use super::{Db, StoreError, ts};
use crate::store::jobs::{
    Beat, CancelOutcome, Caps, Claimed, Inserted, JobRow, LEASE, MAX_ATTEMPTS, interrupted_too_often,
};
use sqlx::postgres::PgRow;
use sqlx::{FromRow, PgConnection, Row};
use trackerr_api::job::{JobError, JobStatus};

/// The advisory lock key that serialises submissions (`trkr` + 1).
const SUBMIT_LOCK: i64 = 0x7472_6b72_0001;

/// The column list of [`JobRow`] (a macro, so that queries stay `&'static str`).
macro_rules! columns {
    () => {
        concat!(
            "id, kind, status, params, progress, stage, result, error, seed, attempts, lease_owner, ",
            ts!("lease_expires_at"),
            ", cancel_requested, ",
            ts!("created_at"),
            ", ",
            ts!("started_at"),
            ", ",
            ts!("finished_at")
        )
    };
}

/// The end of a lease that starts now, in SQL: `$n` seconds after `now()`
/// (bind [`lease_secs`]).
macro_rules! lease_end {
    ($n:literal) => {
        concat!("now() + $", $n, " * interval '1 second'")
    };
}

/// [`LEASE`] in seconds, the parameter of [`lease_end!`].
fn lease_secs() -> f64 {
    LEASE.as_secs_f64()
}

crate::store::sql_rows::job_rows!(PgRow);

/// Queues a job whose params were checked, submitted by `caller`, unless that
/// would exceed `caps`; the transaction also notifies [`super::JOBS_CHANNEL`]
/// with `instance`.
pub(super) async fn insert(
    db: &Db,
    kind: &str,
    params: &serde_json::Value,
    seed: Option<i64>,
    caller: &str,
    caps: Caps,
    instance: &str,
) -> Result<Inserted, StoreError> {
    let mut tx = db.begin().await?;
    sqlx::query("SELECT pg_advisory_xact_lock($1)").bind(SUBMIT_LOCK).execute(&mut *tx).await?;
    let (total, mine): (i64, i64) = sqlx::query_as(
        "SELECT COUNT(*), COUNT(*) FILTER (WHERE submitted_by = $1) FROM jobs WHERE status IN ('queued', 'running')",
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
         VALUES ($1, 'queued', $2, 0, $3, 0, FALSE, now(), $4) RETURNING ",
        columns!()
    ))
    .bind(kind)
    .bind(params.to_string())
    .bind(seed)
    .bind(caller)
    .fetch_one(&mut *tx)
    .await?;
    super::notify(&mut tx, super::JOBS_CHANNEL, instance).await?;
    tx.commit().await?;
    Ok(Inserted::Queued(Box::new(row)))
}

/// The job `id`, if any.
pub(super) async fn get(db: &Db, id: i64) -> Result<Option<JobRow>, StoreError> {
    Ok(sqlx::query_as(concat!("SELECT ", columns!(), " FROM jobs WHERE id = $1")).bind(id).fetch_optional(db).await?)
}

/// Jobs, newest first, optionally of one status and/or kind, at most `limit`.
pub(super) async fn list(
    db: &Db,
    status: Option<JobStatus>,
    kind: Option<&str>,
    limit: i64,
) -> Result<Vec<JobRow>, StoreError> {
    Ok(sqlx::query_as(concat!(
        "SELECT ",
        columns!(),
        " FROM jobs WHERE ($1::text IS NULL OR status = $1) AND ($2::text IS NULL OR kind = $2) \
         ORDER BY id DESC LIMIT $3"
    ))
    .bind(status.map(JobStatus::as_str))
    .bind(kind)
    .bind(limit)
    .fetch_all(db)
    .await?)
}

/// Claims the oldest queued job, or the oldest running one whose lease
/// expired (see the module), for `owner`. `None` when there is none.
pub(super) async fn claim(db: &Db, owner: &str) -> Result<Option<Claimed>, StoreError> {
    Ok(sqlx::query_as(concat!(
        "WITH next AS (SELECT id FROM jobs \
           WHERE status IN ('queued', 'running') \
             AND (status = 'queued' OR (lease_expires_at < now() AND NOT cancel_requested AND attempts < $3)) \
           ORDER BY id LIMIT 1 FOR UPDATE SKIP LOCKED) \
         UPDATE jobs SET status = 'running', lease_owner = $1, lease_expires_at = ",
        lease_end!(2),
        ", attempts = jobs.attempts + 1, started_at = now(), progress = 0, stage = NULL \
         FROM next WHERE jobs.id = next.id \
         RETURNING jobs.id, jobs.kind, jobs.params, jobs.attempts"
    ))
    .bind(owner)
    .bind(lease_secs())
    .bind(MAX_ATTEMPTS)
    .fetch_optional(db)
    .await?)
}

/// Extends the lease of `id` held by `owner` and writes its progress.
pub(super) async fn heartbeat(
    db: &Db,
    id: i64,
    owner: &str,
    progress: f64,
    stage: Option<&str>,
) -> Result<Beat, StoreError> {
    let row: Option<(bool,)> = sqlx::query_as(concat!(
        "UPDATE jobs SET lease_expires_at = ",
        lease_end!(5),
        ", progress = $1, stage = $2 WHERE id = $3 AND status = 'running' AND lease_owner = $4 \
         RETURNING cancel_requested"
    ))
    .bind(progress.clamp(0.0, 1.0))
    .bind(stage)
    .bind(id)
    .bind(owner)
    .bind(lease_secs())
    .fetch_optional(db)
    .await?;
    Ok(match row {
        Some((cancel_requested,)) => Beat::Held { cancel_requested },
        None => Beat::Lost,
    })
}

/// Stores the result of the run of `id` held by `owner`; `false` when the lease was lost.
pub(super) async fn succeed(db: &Db, id: i64, owner: &str, result: &str) -> Result<bool, StoreError> {
    let done = sqlx::query(
        "UPDATE jobs SET status = 'succeeded', progress = 1, result = $1, error = NULL, finished_at = now(), \
         lease_owner = NULL, lease_expires_at = NULL WHERE id = $2 AND status = 'running' AND lease_owner = $3",
    )
    .bind(result)
    .bind(id)
    .bind(owner)
    .execute(db)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// Marks the run of `id` held by `owner` failed with `error`.
pub(super) async fn fail(db: &Db, id: i64, owner: &str, error: &JobError) -> Result<bool, StoreError> {
    let text = serde_json::to_string(error).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let done = sqlx::query(
        "UPDATE jobs SET status = 'failed', error = $1, finished_at = now(), lease_owner = NULL, \
         lease_expires_at = NULL WHERE id = $2 AND status = 'running' AND lease_owner = $3",
    )
    .bind(text)
    .bind(id)
    .bind(owner)
    .execute(db)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// Marks the run of `id` held by `owner` cancelled (it saw `cancel_requested`).
pub(super) async fn mark_cancelled(db: &Db, id: i64, owner: &str) -> Result<bool, StoreError> {
    let done = sqlx::query(
        "UPDATE jobs SET status = 'cancelled', finished_at = now(), lease_owner = NULL, lease_expires_at = NULL \
         WHERE id = $1 AND status = 'running' AND lease_owner = $2",
    )
    .bind(id)
    .bind(owner)
    .execute(db)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// Returns the run of `id` held by `owner` to the queue, in the caller's
/// transaction: queued, progress 0, lease cleared. The attempt still counts.
pub(super) async fn release(tx: &mut PgConnection, id: i64, owner: &str) -> Result<bool, StoreError> {
    let done = sqlx::query(
        "UPDATE jobs SET status = 'queued', progress = 0, stage = NULL, lease_owner = NULL, lease_expires_at = NULL \
         WHERE id = $1 AND status = 'running' AND lease_owner = $2",
    )
    .bind(id)
    .bind(owner)
    .execute(tx)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// A queued job is cancelled at once; a running one gets `cancel_requested`;
/// a finished one is left as it is.
pub(super) async fn cancel(db: &Db, id: i64) -> Result<CancelOutcome, StoreError> {
    let mut tx = db.begin().await?;
    sqlx::query(
        "UPDATE jobs SET status = 'cancelled', finished_at = now(), lease_owner = NULL, lease_expires_at = NULL \
         WHERE id = $1 AND status = 'queued'",
    )
    .bind(id)
    .execute(&mut *tx)
    .await?;
    sqlx::query("UPDATE jobs SET cancel_requested = TRUE WHERE id = $1 AND status = 'running'")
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

/// `(id, lease_owner, expired, attempts, cancel_requested)` of a running job,
/// `expired` on the database's clock.
type RunningRow = (i64, Option<String>, bool, i64, bool);

/// See [`crate::store::JobQueue::reap`]; in the caller's transaction. The
/// running rows are locked (`FOR UPDATE SKIP LOCKED`: a row another
/// transaction holds, e.g. a heartbeat extending it, is left for the next round).
pub(super) async fn reap(tx: &mut PgConnection, dead_owners: &[String]) -> Result<Vec<i64>, StoreError> {
    let rows: Vec<RunningRow> = sqlx::query_as(
        "SELECT id, lease_owner, lease_expires_at IS NULL OR lease_expires_at < now(), attempts, cancel_requested \
         FROM jobs WHERE status = 'running' ORDER BY id FOR UPDATE SKIP LOCKED",
    )
    .fetch_all(&mut *tx)
    .await?;
    let mut requeued = Vec::new();
    for (id, owner, expired, attempts, cancel_requested) in rows {
        let dead = owner.as_ref().is_some_and(|o| dead_owners.contains(o));
        if !(expired || dead) {
            continue;
        }
        if cancel_requested {
            sqlx::query(
                "UPDATE jobs SET status = 'cancelled', finished_at = now(), lease_owner = NULL, \
                 lease_expires_at = NULL WHERE id = $1 AND status = 'running'",
            )
            .bind(id)
            .execute(&mut *tx)
            .await?;
        } else if attempts >= MAX_ATTEMPTS {
            sqlx::query(
                "UPDATE jobs SET status = 'failed', error = $1, finished_at = now(), lease_owner = NULL, \
                 lease_expires_at = NULL WHERE id = $2 AND status = 'running'",
            )
            .bind(serde_json::to_string(&interrupted_too_often(attempts)).unwrap_or_default())
            .bind(id)
            .execute(&mut *tx)
            .await?;
        } else {
            sqlx::query(
                "UPDATE jobs SET status = 'queued', progress = 0, stage = NULL, lease_owner = NULL, \
                 lease_expires_at = NULL WHERE id = $1 AND status = 'running'",
            )
            .bind(id)
            .execute(&mut *tx)
            .await?;
            requeued.push(id);
        }
    }
    Ok(requeued)
}

/// Owners of the leases of running jobs.
pub(super) async fn lease_owners(db: &Db) -> Result<Vec<String>, StoreError> {
    let rows: Vec<(String,)> =
        sqlx::query_as("SELECT DISTINCT lease_owner FROM jobs WHERE status = 'running' AND lease_owner IS NOT NULL")
            .fetch_all(db)
            .await?;
    Ok(rows.into_iter().map(|r| r.0).collect())
}

/// Number of jobs per (kind, status), for `/metrics`.
pub(super) async fn counts(db: &Db) -> Result<Vec<(String, String, i64)>, StoreError> {
    Ok(sqlx::query_as(
        "SELECT kind, status, COUNT(*) FROM jobs GROUP BY kind, status ORDER BY kind COLLATE \"C\", status COLLATE \"C\"",
    )
    .fetch_all(db)
    .await?)
}

/// The row (`what`: `session`, `model`, `tool`) that an earlier run of job
/// `id` created, if it recorded one.
pub(super) async fn output(db: &Db, id: i64, what: &str) -> Result<Option<String>, StoreError> {
    let row: Option<(String,)> = sqlx::query_as("SELECT ref FROM job_outputs WHERE job_id = $1 AND what = $2")
        .bind(id)
        .bind(what)
        .fetch_optional(db)
        .await?;
    Ok(row.map(|r| r.0))
}

/// Records that job `id` created the row `reference` (see [`output`]).
pub(super) async fn record_output(db: &Db, id: i64, what: &str, reference: &str) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO job_outputs (job_id, what, ref) VALUES ($1, $2, $3) \
         ON CONFLICT (job_id, what) DO UPDATE SET ref = excluded.ref",
    )
    .bind(id)
    .bind(what)
    .bind(reference)
    .execute(db)
    .await?;
    Ok(())
}
