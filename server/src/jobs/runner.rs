//! The worker loop: claim the oldest queued job, run its kind (the computation
//! on rayon, see [`super::JobContext::compute`]) while a heartbeat keeps the
//! lease and flushes progress, then store the result, the error or the
//! cancellation — each write conditioned on still holding the lease.
//!
//! Cancellation: the heartbeat reads `cancel_requested` and flags the
//! [`Progress`]; the runner then stops waiting for the run at once (the
//! computation's remaining work, if any, is discarded) and marks the job
//! cancelled. Shutdown: no new claims; a running job gets [`FINISH_GRACE`] to
//! finish, then its progress is flagged interrupted (kinds return at their
//! next checkpoint) and after [`CHECKPOINT_GRACE`] more it is returned to the
//! queue (status `queued`, progress 0) regardless.
//!
//! Time limit: a run still going after the worker's time limit
//! (`Config::job_time_limit`, docs/reliability.md "Job queue bounds") is stopped the
//! same way (its progress flagged, the rest of its work discarded) and ends
//! `failed` with "time limit of N s exceeded" ([`time_limit_error`]).

use super::metrics;
use super::progress::{Progress, Stop};
use super::{Failure, JobContext, registry};
use crate::store::{self, Db, jobs::Beat};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tokio::sync::watch;
use trackerr_api::job::JobError;

/// How often an idle worker looks for queued jobs (besides being woken).
pub const IDLE_POLL: Duration = Duration::from_millis(500);
/// Progress is written at most this often...
pub const HEARTBEAT_MIN: Duration = Duration::from_millis(250);
/// ...and the lease extended (and `cancel_requested` read) at least this often.
pub const HEARTBEAT_MAX: Duration = Duration::from_secs(1);
/// At shutdown, how long a running job may take to finish on its own.
pub const FINISH_GRACE: Duration = Duration::from_secs(2);
/// After [`FINISH_GRACE`], how long to wait for a checkpoint before re-queuing.
pub const CHECKPOINT_GRACE: Duration = Duration::from_secs(1);

/// The error of a job stopped after running for `limit`.
pub fn time_limit_error(limit: Duration) -> JobError {
    JobError {
        title: "time limit exceeded".into(),
        detail: format!(
            "time limit of {} s exceeded: the job ran longer than this server allows (--job-time-limit-seconds); \
             submit a smaller job",
            limit.as_secs_f64()
        ),
    }
}

/// One worker, until shutdown; each run it claims may take at most `time_limit`.
pub async fn worker(db: Db, owner: String, time_limit: Duration, mut shutdown: watch::Receiver<bool>) {
    loop {
        if *shutdown.borrow() {
            return;
        }
        // Never claim from a database file that was deleted or replaced
        // (docs/reliability.md, "Database identity").
        if let Err(e) = db.check_identity() {
            tracing::error!(error = %e, "not claiming jobs");
            tokio::time::sleep(Duration::from_secs(1)).await;
            continue;
        }
        match db.claim(&owner).await {
            Ok(Some(job)) => run_one(&db, &owner, job, time_limit, &shutdown).await,
            Ok(None) => {
                tokio::select! {
                    () = db.wait_queued(IDLE_POLL) => {}
                    _ = shutdown.wait_for(|s| *s) => return,
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, "cannot claim a job");
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    }
}

/// One step of a worker: claims the oldest queued job, if any, and runs it
/// to its end (result, failure or cancellation stored). Returns whether a
/// job was run. Tests drain the queue with it, deterministically, on a
/// server started with no workers (`Config::workers = 0`).
pub async fn try_execute(
    db: &Db,
    owner: &str,
    time_limit: Duration,
    shutdown: &watch::Receiver<bool>,
) -> Result<bool, store::StoreError> {
    db.check_identity()?;
    match db.claim(owner).await? {
        Some(job) => {
            run_one(db, owner, job, time_limit, shutdown).await;
            Ok(true)
        }
        None => Ok(false),
    }
}

enum Outcome {
    Done(Result<serde_json::Value, Failure>),
    CancelledNow,
    TimedOut,
    Lost,
    Abandoned,
}

async fn run_one(
    db: &Db,
    owner: &str,
    job: store::jobs::Claimed,
    time_limit: Duration,
    shutdown: &watch::Receiver<bool>,
) {
    let started = Instant::now();
    let progress = Progress::new();
    let lost = Arc::new(AtomicBool::new(false));
    tracing::info!(job = job.id, kind = %job.kind, attempt = job.attempts, "job started");
    db.notify_changed(job.id);
    let heartbeat = tokio::spawn(heartbeat(db.clone(), job.id, owner.to_string(), progress.clone(), lost.clone()));
    let ctx = JobContext { db: db.clone(), job_id: job.id, progress: progress.clone() };
    let params: serde_json::Value = serde_json::from_str(&job.params).unwrap_or(serde_json::Value::Null);
    let run = registry::run(&job.kind, &ctx, params);
    tokio::pin!(run);
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut stopping_since: Option<Instant> = None;
    let outcome = loop {
        tokio::select! {
            r = &mut run => break Outcome::Done(r),
            _ = tick.tick() => {}
        }
        if lost.load(Ordering::Relaxed) {
            break Outcome::Lost;
        }
        if progress.cancel_seen() {
            break Outcome::CancelledNow;
        }
        if started.elapsed() >= time_limit {
            // Stops the computation at its next checkpoint; its result is discarded.
            progress.interrupt();
            break Outcome::TimedOut;
        }
        if *shutdown.borrow() {
            let since = *stopping_since.get_or_insert_with(Instant::now);
            if since.elapsed() >= FINISH_GRACE {
                progress.interrupt();
            }
            if since.elapsed() >= FINISH_GRACE + CHECKPOINT_GRACE {
                break Outcome::Abandoned;
            }
        }
    };
    heartbeat.abort();
    let id = job.id;
    // Nothing is stored into a database file that was deleted or replaced:
    // the outcome is dropped (docs/reliability.md, "Database identity").
    if let Err(e) = db.check_identity() {
        tracing::error!(job = id, error = %e, "the job's outcome was dropped");
        return;
    }
    let written = match outcome {
        Outcome::Done(Ok(result)) => {
            // A `serde_json::Value` always encodes (no NaN can be in one).
            metrics::observe(&job.kind, started.elapsed().as_secs_f64());
            db.succeed(id, owner, &result.to_string()).await.map(|ok| (ok, "succeeded"))
        }
        Outcome::Done(Err(Failure::Failed(error))) => {
            metrics::observe(&job.kind, started.elapsed().as_secs_f64());
            db.fail(id, owner, &error).await.map(|ok| (ok, "failed"))
        }
        Outcome::TimedOut => {
            metrics::observe(&job.kind, started.elapsed().as_secs_f64());
            tracing::warn!(job = id, kind = %job.kind, limit = ?time_limit, "job exceeded its time limit");
            db.fail(id, owner, &time_limit_error(time_limit)).await.map(|ok| (ok, "failed"))
        }
        Outcome::Done(Err(Failure::Stopped(Stop::Cancelled))) | Outcome::CancelledNow => {
            db.mark_cancelled(id, owner).await.map(|ok| (ok, "cancelled"))
        }
        Outcome::Done(Err(Failure::Stopped(Stop::Interrupted))) | Outcome::Abandoned => {
            db.release(id, owner).await.map(|ok| (ok, "re-queued"))
        }
        Outcome::Lost => Ok((false, "lease lost")),
    };
    match written {
        Ok((true, what)) => {
            db.notify_changed(id);
            tracing::info!(job = id, kind = %job.kind, elapsed = ?started.elapsed(), "job {what}")
        }
        Ok((false, what)) => {
            tracing::warn!(job = id, "job {what}: the lease was no longer held; the outcome was dropped")
        }
        Err(e) if e.is_storage_full() => fail_for_storage(db, id, owner, &job.kind).await,
        Err(e) => tracing::error!(job = id, error = %e, "cannot store the job's outcome; the reaper will re-queue it"),
    }
}

/// The outcome of job `id` did not fit on the database's file system (a
/// result is larger than its error): ends the job failed with that cause
/// (docs/reliability.md, "Disk full"), or leaves it to the reaper when even
/// that does not fit.
async fn fail_for_storage(db: &Db, id: i64, owner: &str, kind: &str) {
    let error =
        trackerr_api::job::JobError { title: store::STORAGE_FULL_TITLE.into(), detail: store::STORAGE_FULL.into() };
    match db.fail(id, owner, &error).await {
        Ok(_) => {
            db.notify_changed(id);
            tracing::error!(job = id, kind, "job failed: its result does not fit on the database's file system")
        }
        Err(e) => tracing::error!(job = id, error = %e, "cannot store the job's outcome; the reaper will re-queue it"),
    }
}

/// Keeps the lease of job `id` while it runs: writes progress when it
/// changed (at most every [`HEARTBEAT_MIN`]) and at least every
/// [`HEARTBEAT_MAX`], reads `cancel_requested`. Aborted by the runner.
async fn heartbeat(db: Db, id: i64, owner: String, progress: Progress, lost: Arc<AtomicBool>) {
    let mut last_version = u64::MAX;
    let mut last_write = Instant::now();
    loop {
        tokio::time::sleep(HEARTBEAT_MIN).await;
        let version = progress.version();
        if version == last_version && last_write.elapsed() < HEARTBEAT_MAX - HEARTBEAT_MIN {
            continue;
        }
        let stage = progress.current_stage();
        match db.heartbeat(id, &owner, progress.fraction(), stage.as_deref()).await {
            Ok(Beat::Held { cancel_requested }) => {
                if version != last_version {
                    db.notify_changed(id);
                }
                last_version = version;
                last_write = Instant::now();
                if cancel_requested {
                    progress.cancel();
                }
            }
            Ok(Beat::Lost) => {
                lost.store(true, Ordering::Relaxed);
                progress.interrupt();
                return;
            }
            Err(e) => tracing::warn!(job = id, error = %e, "heartbeat failed"),
        }
    }
}
