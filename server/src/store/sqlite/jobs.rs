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
//! Lease times are the database's clock ([`db_now!`](super::db_now)), never
//! the application's, so that workers of several processes agree on them.
//!
//! Records: [`crate::store::jobs`].

use super::{BEGIN_WRITE, Db, StoreError, db_now, now_rfc3339};
use crate::store::jobs::{Beat, CancelOutcome, Caps, Claimed, Inserted, JobRow, MAX_ATTEMPTS, interrupted_too_often};
use sqlx::sqlite::SqliteRow;
use sqlx::{FromRow, Row};
use trackerr_api::job::{JobError, JobStatus};

/// The column list of [`JobRow`] (a macro, so that queries stay `&'static str`).
macro_rules! columns {
    () => {
        "id, kind, status, params, progress, stage, result, error, seed, attempts, lease_owner, \
         lease_expires_at, cancel_requested, created_at, started_at, finished_at"
    };
}

/// The end of a lease that starts now, in SQL ([`crate::store::jobs::LEASE`] = 30 s).
macro_rules! lease_end {
    () => {
        db_now!("+30 seconds")
    };
}

crate::store::sql_rows::job_rows!(SqliteRow);

/// Queues a job whose params were checked, submitted by `caller` (see
/// `http::auth::Caller::key`), unless that would exceed `caps`. Counting and
/// inserting happen in one write transaction, so concurrent submissions
/// cannot overshoot a cap.
pub(super) async fn insert(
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
pub(super) async fn claim(db: &Db, owner: &str) -> Result<Option<Claimed>, StoreError> {
    Ok(sqlx::query_as(concat!(
        "UPDATE jobs SET status = 'running', lease_owner = $1, lease_expires_at = ",
        lease_end!(),
        ", attempts = attempts + 1, started_at = ",
        db_now!(),
        ", progress = 0, stage = NULL \
         WHERE id = (SELECT id FROM jobs WHERE status = 'queued' ORDER BY id LIMIT 1) AND status = 'queued' \
         RETURNING id, kind, params, attempts"
    ))
    .bind(owner)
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
        lease_end!(),
        ", progress = $1, stage = $2 WHERE id = $3 AND status = 'running' AND lease_owner = $4 RETURNING cancel_requested"
    ))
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
pub(super) async fn succeed(db: &Db, id: i64, owner: &str, result: &str) -> Result<bool, StoreError> {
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
pub(super) async fn fail(db: &Db, id: i64, owner: &str, error: &JobError) -> Result<bool, StoreError> {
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
pub(super) async fn mark_cancelled(db: &Db, id: i64, owner: &str) -> Result<bool, StoreError> {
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
pub(super) async fn release(db: &Db, id: i64, owner: &str) -> Result<bool, StoreError> {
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

/// `POST /jobs/{id}/cancel`: a queued job is cancelled at once; a running one
/// gets `cancel_requested` (its worker sees it within a heartbeat and stops);
/// a finished one is left as it is.
pub(super) async fn cancel(db: &Db, id: i64) -> Result<CancelOutcome, StoreError> {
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

/// `(id, lease_owner, expired, attempts, cancel_requested)` of a running job,
/// `expired` on the database's clock.
type RunningRow = (i64, Option<String>, bool, i64, bool);

/// See [`crate::store::JobQueue::reap`].
pub(super) async fn reap(db: &Db, dead_owners: &[String]) -> Result<Vec<i64>, StoreError> {
    let now = now_rfc3339();
    let mut tx = db.begin_with(BEGIN_WRITE).await?;
    let rows: Vec<RunningRow> = sqlx::query_as(concat!(
        "SELECT id, lease_owner, lease_expires_at IS NULL OR lease_expires_at < ",
        db_now!(),
        ", attempts, cancel_requested FROM jobs WHERE status = 'running'"
    ))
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
                "UPDATE jobs SET status = 'cancelled', finished_at = $1, lease_owner = NULL, lease_expires_at = NULL \
                 WHERE id = $2",
            )
            .bind(&now)
            .bind(id)
            .execute(&mut *tx)
            .await?;
        } else if attempts >= MAX_ATTEMPTS {
            sqlx::query(
                "UPDATE jobs SET status = 'failed', error = $1, finished_at = $2, lease_owner = NULL, \
                 lease_expires_at = NULL WHERE id = $3",
            )
            .bind(serde_json::to_string(&interrupted_too_often(attempts)).unwrap_or_default())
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
pub(super) async fn lease_owners(db: &Db) -> Result<Vec<String>, StoreError> {
    let rows: Vec<(String,)> =
        sqlx::query_as("SELECT DISTINCT lease_owner FROM jobs WHERE status = 'running' AND lease_owner IS NOT NULL")
            .fetch_all(db)
            .await?;
    Ok(rows.into_iter().map(|r| r.0).collect())
}

/// Number of jobs per (kind, status), for `/metrics`.
pub(super) async fn counts(db: &Db) -> Result<Vec<(String, String, i64)>, StoreError> {
    Ok(sqlx::query_as("SELECT kind, status, COUNT(*) FROM jobs GROUP BY kind, status ORDER BY kind, status")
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
