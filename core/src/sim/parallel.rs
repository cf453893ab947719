//! Deterministic parallel Monte-Carlo driver (docs/design.md "Reproducible
//! randomness"; docs/method.md §5, last paragraph: every simulation is
//! bit-for-bit reproducible from (parameters, seed)).
//!
//! Work is cut into fixed-size chunks of items (repeats, poses); chunk `c`
//! draws from its own `ChaCha8Rng` seeded with `seed` on stream
//! `STREAM_BASE + c`, chunks run on rayon, and the per-chunk results come back
//! in chunk order for the caller to reduce. Neither the chunking nor the
//! reduction order depends on the thread count, so neither does the result.
//! A progress callback is called after every chunk; returning `false` cancels
//! the run with [`Cancelled`].

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::ops::Range;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Progress hook of a simulation: called with the fraction done in `[0, 1]`
/// (non-decreasing, from any worker thread); return `false` to cancel. The
/// server's job runner reports progress and reads cancellation through it.
pub type Progress<'a> = &'a (dyn Fn(f64) -> bool + Sync);

/// The run was cancelled by its progress callback.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("simulation cancelled")]
pub struct Cancelled;

/// First ChaCha stream of the Monte-Carlo chunks. Kept away from the streams
/// 0, 1, 2, … of [`crate::synth::synthesize_markers`] and from its
/// pose streams near `u64::MAX`, so that one seed can drive a synthesized
/// session and a simulation without the two sharing random numbers.
pub const STREAM_BASE: u64 = 1 << 32;

/// One chunk of work: its index, the items it covers, and its random stream.
#[derive(Debug, Clone)]
pub struct Chunk {
    /// Chunk index `c` (0-based, in item order).
    pub index: usize,
    /// The items of this chunk, `c·size .. min((c+1)·size, n)`.
    pub items: Range<usize>,
    seed: u64,
}

impl Chunk {
    /// A fresh generator on this chunk's stream: `ChaCha8Rng::seed_from_u64(seed)`
    /// on stream [`STREAM_BASE`]` + index`. Every call returns the same
    /// sequence, so a chunk can give several models the same random numbers
    /// (common random numbers, which make model comparisons sharper).
    pub fn rng(&self) -> ChaCha8Rng {
        chunk_rng(self.seed, self.index)
    }
}

/// The generator of chunk `index` for `seed` (see [`Chunk::rng`]).
pub fn chunk_rng(seed: u64, index: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(STREAM_BASE + index as u64);
    rng
}

/// Runs `work` on the chunks of `n_items` items, `chunk_size` per chunk (the
/// last one shorter), in parallel on the current rayon pool, and returns the
/// per-chunk results in chunk order.
///
/// `progress` is called after each finished chunk with `done / n_chunks`; when
/// it returns `false` the remaining chunks are skipped and the result is
/// `Err(Cancelled)`. Without cancellation the output depends only on
/// `(n_items, chunk_size, seed)` and `work`, never on the thread count.
///
/// # Panics
/// If `chunk_size` is zero (a programming error).
pub fn run_chunks<T, F>(
    n_items: usize,
    chunk_size: usize,
    seed: u64,
    progress: Option<Progress<'_>>,
    work: F,
) -> Result<Vec<T>, Cancelled>
where
    T: Send,
    F: Fn(&Chunk) -> T + Sync,
{
    assert!(chunk_size > 0, "run_chunks: chunk_size must be positive");
    let n_chunks = n_items.div_ceil(chunk_size);
    let cancelled = AtomicBool::new(false);
    let done = AtomicUsize::new(0);
    // Serialises the callback so that reported fractions never decrease.
    let reported = Mutex::new(0usize);
    let results: Vec<Option<T>> = (0..n_chunks)
        .into_par_iter()
        .map(|c| {
            if cancelled.load(Ordering::Relaxed) {
                return None;
            }
            let chunk = Chunk { index: c, items: c * chunk_size..((c + 1) * chunk_size).min(n_items), seed };
            let out = work(&chunk);
            let finished = done.fetch_add(1, Ordering::AcqRel) + 1;
            if let Some(report) = progress {
                let mut last = reported.lock().unwrap_or_else(|e| e.into_inner());
                *last = (*last).max(finished);
                if !report(*last as f64 / n_chunks as f64) {
                    cancelled.store(true, Ordering::Relaxed);
                }
            }
            Some(out)
        })
        .collect();
    if cancelled.load(Ordering::Relaxed) {
        return Err(Cancelled);
    }
    Ok(results.into_iter().map(|r| r.expect("every chunk ran")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;
    use rand_distr::StandardNormal;

    fn sum_normals(items: usize, seed: u64) -> Vec<f64> {
        run_chunks(items, 7, seed, None, |c| {
            let mut rng = c.rng();
            c.items.clone().map(|_| rng.sample::<f64, _>(StandardNormal)).collect::<Vec<f64>>()
        })
        .unwrap()
        .concat()
    }

    #[test]
    fn identical_for_any_thread_count() {
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let a = pool(1).install(|| sum_normals(1000, 42));
        let b = pool(4).install(|| sum_normals(1000, 42));
        assert_eq!(a.len(), 1000);
        assert_eq!(
            a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_ne!(a, sum_normals(1000, 43));
        // The same chunk stream twice is the same sequence (common random numbers).
        let c = Chunk { index: 3, items: 0..1, seed: 9 };
        assert_eq!(c.rng().random::<u64>(), c.rng().random::<u64>());
    }

    #[test]
    fn progress_is_monotone_and_cancels() {
        let seen = Mutex::new(Vec::new());
        let log = |f: f64| {
            seen.lock().unwrap().push(f);
            true
        };
        run_chunks(100, 10, 1, Some(&log), |c| c.index).unwrap();
        let v = seen.into_inner().unwrap();
        assert_eq!(v.len(), 10);
        assert!(v.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!(*v.last().unwrap(), 1.0);
        let stop = |f: f64| f < 0.3;
        assert_eq!(run_chunks(100, 10, 1, Some(&stop), |c| c.index), Err(Cancelled));
        assert_eq!(run_chunks(0, 10, 1, None, |c| c.index), Ok(vec![]));
    }
}
