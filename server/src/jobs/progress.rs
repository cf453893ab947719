//! The [`Progress`] handle: what a running job's computation reports (fraction
//! done, stage) and asks (`is_cancelled`). The worker's heartbeat reads it at
//! least every second, writes it to the database and sets the cancel flag from
//! the job's `cancel_requested` column, or the stop flag at shutdown.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// Why a computation stopped early at a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// The job was cancelled (`POST /jobs/{id}/cancel`).
    Cancelled,
    /// The server is shutting down (or lost the lease): the job goes back to
    /// the queue and runs again from the start.
    Interrupted,
}

#[derive(Debug, Default)]
struct Inner {
    /// f64 bits of the fraction done.
    fraction: AtomicU64,
    stage: Mutex<Option<String>>,
    /// Bumped on every change, so that the heartbeat knows when to write.
    version: AtomicU64,
    cancelled: AtomicBool,
    interrupted: AtomicBool,
}

/// A cheap, cloneable handle shared by the computation (on rayon) and the
/// heartbeat (on tokio).
#[derive(Debug, Clone, Default)]
pub struct Progress {
    inner: Arc<Inner>,
}

impl Progress {
    /// A fresh handle: 0 %, no stage, not cancelled.
    pub fn new() -> Self {
        Self::default()
    }

    /// Enters `stage` at `fraction` (0..1) done.
    pub fn stage(&self, stage: &str, fraction: f64) {
        *self.inner.stage.lock().unwrap_or_else(|e| e.into_inner()) = Some(stage.to_string());
        self.set(fraction);
    }

    /// Sets the fraction done (clamped to 0..1; NaN is ignored).
    pub fn set(&self, fraction: f64) {
        if fraction.is_nan() {
            return;
        }
        self.inner.fraction.store(fraction.clamp(0.0, 1.0).to_bits(), Ordering::Relaxed);
        self.inner.version.fetch_add(1, Ordering::Release);
    }

    /// The progress callback of a core simulation (fraction `f` of its work
    /// done; `false` cancels) for a stage spanning `lo..1`: sets `lo + (1 − lo)·f`.
    pub fn hook(&self, lo: f64) -> impl Fn(f64) -> bool + '_ {
        move |f| {
            self.set(lo + (1.0 - lo) * f);
            !self.is_cancelled()
        }
    }

    /// The fraction done.
    pub fn fraction(&self) -> f64 {
        f64::from_bits(self.inner.fraction.load(Ordering::Relaxed))
    }

    /// The current stage.
    pub fn current_stage(&self) -> Option<String> {
        self.inner.stage.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// A counter that changes whenever fraction or stage do.
    pub fn version(&self) -> u64 {
        self.inner.version.load(Ordering::Acquire)
    }

    /// Whether the job was asked to stop (cancelled, or the server is stopping).
    pub fn is_cancelled(&self) -> bool {
        self.inner.cancelled.load(Ordering::Relaxed) || self.inner.interrupted.load(Ordering::Relaxed)
    }

    /// A checkpoint: `Err` when the computation should stop now.
    pub fn check(&self) -> Result<(), Stop> {
        if self.inner.cancelled.load(Ordering::Relaxed) {
            Err(Stop::Cancelled)
        } else if self.inner.interrupted.load(Ordering::Relaxed) {
            Err(Stop::Interrupted)
        } else {
            Ok(())
        }
    }

    /// Flags the job cancelled (the heartbeat read `cancel_requested`).
    pub fn cancel(&self) {
        self.inner.cancelled.store(true, Ordering::Relaxed);
    }

    /// Flags the job interrupted (shutdown, the lease was lost, or its time
    /// limit passed): the computation returns at its next checkpoint.
    pub fn interrupt(&self) {
        self.inner.interrupted.store(true, Ordering::Relaxed);
    }

    /// Whether [`Progress::cancel`] was called.
    pub fn cancel_seen(&self) -> bool {
        self.inner.cancelled.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_and_stops() {
        let p = Progress::new();
        let v0 = p.version();
        p.stage("loading", 0.1);
        assert_eq!(p.current_stage().as_deref(), Some("loading"));
        assert!(p.version() > v0);
        assert!(p.hook(0.2)(0.125), "not cancelled: the hook goes on");
        assert!((p.fraction() - 0.3).abs() < 1e-12);
        p.set(7.0);
        assert_eq!(p.fraction(), 1.0);
        assert_eq!(p.check(), Ok(()));
        p.interrupt();
        assert_eq!(p.check(), Err(Stop::Interrupted));
        p.cancel();
        assert_eq!(p.check(), Err(Stop::Cancelled));
        assert!(p.is_cancelled());
    }
}
