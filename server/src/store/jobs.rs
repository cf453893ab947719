//! The job queue's records (docs/design.md, "Job queue"): what a backend's
//! [`JobQueue`](super::JobQueue) stores and returns.
//!
//! A worker *claims* the oldest queued job: it becomes running, leased to the
//! worker for [`LEASE`] (on the database's clock), with one more attempt.
//! While it computes, a heartbeat extends the lease, writes progress and
//! stage, and reads `cancel_requested`. Every later write of that run is
//! conditioned on the lease (`status = 'running' AND lease_owner = owner`), so
//! a worker whose lease was reaped can never overwrite the re-run's state. The
//! *reaper* re-queues running jobs whose lease expired (and fails those
//! interrupted [`MAX_ATTEMPTS`] times, so that a job that kills the server
//! cannot loop).

use super::StoreError;
use std::time::Duration;
use trackerr_api::job::{Job, JobError, JobStatus};

/// How long a claim or a heartbeat keeps the job.
pub const LEASE: Duration = Duration::from_secs(30);

/// Runs after which an interrupted job is failed instead of re-queued.
pub const MAX_ATTEMPTS: i64 = 5;

/// The error stored for a job interrupted `attempts` times (see [`MAX_ATTEMPTS`]).
pub fn interrupted_too_often(attempts: i64) -> JobError {
    JobError {
        title: "interrupted too often".into(),
        detail: format!(
            "the job was interrupted {attempts} times (server stopped or crashed while it ran); not retried"
        ),
    }
}

/// One row of `jobs`.
#[derive(Debug, Clone, PartialEq)]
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
#[derive(Debug, Clone, PartialEq)]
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

/// The caps [`JobQueue::submit`](super::JobQueue::submit) enforces on queued + running jobs
/// (docs/reliability.md, "Job queue bounds").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Caps {
    /// Most of one caller (`submitted_by`).
    pub per_caller: i64,
    /// Most of all callers together.
    pub total: i64,
}

/// What [`JobQueue::submit`](super::JobQueue::submit) did.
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

/// What a cancel request did.
#[derive(Debug, Clone, PartialEq)]
pub enum CancelOutcome {
    /// No such job.
    NotFound,
    /// The job (now cancelled, cancel requested, or already final).
    Job(Box<JobRow>),
}
