//! The job queue and its workers (docs/design.md, "Job queue"; docs/api.md, "Jobs").
//!
//! * [`queue`]: lease owners, the reaper (at start-up and every
//!   [`queue::REAP_EVERY`]) and the start-up check for leases of dead local
//!   processes.
//! * [`runner`]: the worker loop (claim → run the kind → store the result or
//!   the error) with its heartbeat.
//! * [`progress`]: the [`Progress`] handle a kind reports through.
//! * [`budget`]: the compute estimate of a job from its params, refused at
//!   submission beyond `Config::max_job_seconds` (docs/reliability.md, "Job queue bounds").
//! * [`registry`]: the [`registry::JobKind`] trait and the one list of kinds,
//!   from which the dispatch, the kind names and the OpenAPI union come;
//! * [`kinds`]: one module per job kind: `validate` (before queuing) and `run`
//!   (params → core call → result). Computation runs on rayon via
//!   [`JobContext::compute`], never on a tokio worker.
//!
//! [`start`] spawns the workers; [`Workers::join`] waits for them at shutdown.

pub mod budget;
pub mod kinds;
pub mod metrics;
pub mod progress;
pub mod queue;
pub mod registry;
pub mod runner;

use crate::services::Error;
use crate::store::{Db, StoreError};
pub use progress::{Progress, Stop};
use std::panic::AssertUnwindSafe;
use std::time::Duration;
use tokio::sync::{oneshot, watch};
use tokio::task::JoinHandle;
use trackerr_api::job::JobError;

/// Why a run did not produce a result.
#[derive(Debug)]
pub enum Failure {
    /// The job failed; the error is stored and shown to the user.
    Failed(JobError),
    /// The computation stopped at a checkpoint (cancel or shutdown).
    Stopped(Stop),
}

impl Failure {
    /// A failure with `title` and `detail`.
    pub fn failed(title: impl Into<String>, detail: impl Into<String>) -> Self {
        Self::Failed(JobError { title: title.into(), detail: detail.into() })
    }
}

impl From<Stop> for Failure {
    fn from(s: Stop) -> Self {
        Self::Stopped(s)
    }
}

impl From<Error> for Failure {
    /// A run fails with the same class and message as the request would
    /// have been refused with (internal causes are logged, not stored).
    fn from(e: Error) -> Self {
        if let Error::Internal(cause) = &e {
            tracing::error!(error = %cause, "job internal error");
        }
        Self::failed(e.title(), e.message())
    }
}

impl From<StoreError> for Failure {
    fn from(e: StoreError) -> Self {
        Self::from(Error::from(e))
    }
}

/// What a running kind can reach.
#[derive(Debug, Clone)]
pub struct JobContext {
    /// The database.
    pub db: Db,
    /// The job's id.
    pub job_id: i64,
    /// Its progress handle.
    pub progress: Progress,
}

impl JobContext {
    /// Runs `f` on the rayon pool and awaits its result without blocking a
    /// tokio worker. A panic in `f` becomes a failed job.
    pub async fn compute<T, F>(&self, f: F) -> Result<T, Failure>
    where
        T: Send + 'static,
        F: FnOnce(&Progress) -> Result<T, Failure> + Send + 'static,
    {
        let (tx, rx) = oneshot::channel();
        let progress = self.progress.clone();
        rayon::spawn(move || {
            let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| f(&progress)));
            let _ = tx.send(outcome);
        });
        match rx.await {
            Ok(Ok(result)) => result,
            Ok(Err(panic)) => {
                let what = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                tracing::error!(job = self.job_id, panic = %what, "job computation panicked");
                Err(Failure::failed("internal error", "the computation failed unexpectedly; the failure was logged"))
            }
            Err(_) => Err(Failure::failed("internal error", "the computation ended without a result")),
        }
    }
}

/// The running workers and reaper.
pub struct Workers {
    handles: Vec<JoinHandle<()>>,
}

impl Workers {
    /// Waits (at most `timeout`) for every worker to return its job to the
    /// queue or finish it, after the shutdown flag was raised.
    pub async fn join(self, timeout: Duration) {
        let all = futures::future::join_all(self.handles);
        if tokio::time::timeout(timeout, all).await.is_err() {
            tracing::warn!("job workers still busy after {timeout:?}; their jobs are re-queued by the next reaper");
        }
    }
}

/// Starts `workers` workers (none for 0: jobs then wait for
/// [`runner::try_execute`]) and the reaper on `db`; each run may take at
/// most `time_limit`. They stop claiming when `shutdown` becomes true.
pub fn start(db: &Db, workers: usize, time_limit: Duration, shutdown: &watch::Receiver<bool>) -> Workers {
    let instance = queue::Instance::new();
    let mut handles = Vec::new();
    handles.push(tokio::spawn(queue::reaper(db.clone(), shutdown.clone())));
    for k in 0..workers {
        handles.push(tokio::spawn(runner::worker(db.clone(), instance.owner(k), time_limit, shutdown.clone())));
    }
    tracing::info!(workers, instance = %instance.id(), "job workers started");
    Workers { handles }
}

/// How long shutdown waits for the workers: a running job's
/// [`runner::FINISH_GRACE`] and [`runner::CHECKPOINT_GRACE`], plus the final write.
pub const SHUTDOWN_WAIT: Duration = Duration::from_secs(5);
