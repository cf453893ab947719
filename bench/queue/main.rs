//! The job queue on each backend (docs/performance.md, "Backends"): claim
//! throughput of no-op jobs with one and two instances, and submit-to-start
//! latency of an idle worker, SQLite and PostgreSQL in one run.
//!
//! ```text
//! eval "$(scripts/postgres start)"     # or any cluster: TRACKERR_TEST_POSTGRES_URL
//! cargo run --release -p trackerr-tests --example queue_bench -- [--jobs N] [--samples N]
//! ```
//!
//! An *instance* is a store handle as `trackerr serve` opens it: its own
//! connection pool and, on PostgreSQL, its own `LISTEN` connection; two
//! instances in this process meet only in the database, as two processes do.
//! *Throughput*: N jobs queued, then W claimers per instance loop over claim →
//! succeed (an empty result) until the queue is empty. *Latency*: one worker
//! waits idle as the server's do (claim, else `wait_queued`); jobs are
//! submitted one at a time, 5 ms apart, through the other instance when there
//! are two; the time from the start of `submit` to the worker's claim
//! returning. Without `TRACKERR_TEST_POSTGRES_URL` only SQLite runs.

use std::time::{Duration, Instant};
use trackerr_server::store::jobs::{Caps, Inserted};
use trackerr_server::store::{self, Db};

const CLAIMERS_PER_INSTANCE: usize = 4;
const CAPS: Caps = Caps { per_caller: i64::MAX, total: i64::MAX };

struct Args {
    jobs: usize,
    samples: usize,
    spacing_ms: u64,
}

fn parse_args() -> Args {
    let mut args = Args { jobs: 4000, samples: 400, spacing_ms: 5 };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = || it.next().and_then(|v| v.parse::<usize>().ok()).expect("a count");
        match a.as_str() {
            "--jobs" => args.jobs = value().clamp(1, 1_000_000),
            "--samples" => args.samples = value().clamp(10, 100_000),
            "--spacing-ms" => args.spacing_ms = value().clamp(1, 1000) as u64,
            other => panic!("unknown argument {other:?}"),
        }
    }
    args
}

async fn submit(db: &Db) -> i64 {
    match db.submit("bench", &serde_json::json!({}), None, "bench", CAPS).await.expect("submit") {
        Inserted::Queued(row) => row.id,
        other => panic!("not queued: {other:?}"),
    }
}

/// Jobs per second claimed and finished by `CLAIMERS_PER_INSTANCE` claimers on each of `instances`.
async fn throughput(instances: &[Db], jobs: usize) -> f64 {
    for _ in 0..jobs {
        submit(&instances[0]).await;
    }
    let start = Instant::now();
    let mut tasks = Vec::new();
    for (i, db) in instances.iter().enumerate() {
        for k in 0..CLAIMERS_PER_INSTANCE {
            let db = db.clone();
            tasks.push(tokio::spawn(async move {
                let owner = format!("bench/{}/{i}/w{k}", std::process::id());
                let mut done = 0usize;
                while let Some(job) = db.claim(&owner).await.expect("claim") {
                    assert!(db.succeed(job.id, &owner, "{}").await.expect("succeed"));
                    done += 1;
                }
                done
            }));
        }
    }
    let mut done = 0;
    for t in tasks {
        done += t.await.unwrap();
    }
    assert_eq!(done, jobs, "every job claimed exactly once");
    jobs as f64 / start.elapsed().as_secs_f64()
}

/// Submit-to-start times of `samples` jobs, `spacing` apart: submitted
/// through the first instance, claimed by an idle worker on the last; and the
/// times of the `submit` calls alone. Both sorted.
async fn latency(instances: &[Db], samples: usize, spacing: Duration) -> (Vec<Duration>, Vec<Duration>) {
    let (submitter, worker_db) = (instances[0].clone(), instances[instances.len() - 1].clone());
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(i64, Instant)>();
    let worker = tokio::spawn(async move {
        let owner = format!("bench/{}/latency", std::process::id());
        let mut claimed = Vec::with_capacity(samples);
        while claimed.len() < samples {
            match worker_db.claim(&owner).await.expect("claim") {
                Some(job) => {
                    claimed.push((job.id, Instant::now()));
                    worker_db.succeed(job.id, &owner, "{}").await.expect("succeed");
                }
                None => worker_db.wait_queued(trackerr_server::jobs::runner::IDLE_POLL).await,
            }
        }
        claimed
    });
    let mut submits = Vec::with_capacity(samples);
    for _ in 0..samples {
        tokio::time::sleep(spacing).await;
        let t = Instant::now();
        let id = submit(&submitter).await;
        submits.push(t.elapsed());
        tx.send((id, t)).unwrap();
    }
    submits.sort();
    let claimed = worker.await.unwrap();
    let mut submitted = std::collections::HashMap::new();
    while let Ok((id, t)) = rx.try_recv() {
        submitted.insert(id, t);
    }
    let mut times: Vec<Duration> = claimed.iter().map(|(id, at)| at.duration_since(submitted[id])).collect();
    times.sort();
    (times, submits)
}

fn pct(sorted: &[Duration], q: f64) -> f64 {
    let i = ((sorted.len() as f64 * q).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i].as_secs_f64() * 1e3
}

async fn open(url: &std::path::Path) -> Db {
    store::open(url, true).await.expect("open the database")
}

#[tokio::main]
async fn main() {
    let args = parse_args();
    let spacing = Duration::from_millis(args.spacing_ms);
    let dir = tempfile::tempdir().unwrap();
    println!("machine: {} cores", std::thread::available_parallelism().map_or(1, |n| n.get()));
    println!(
        "throughput: {} no-op jobs, {CLAIMERS_PER_INSTANCE} claimers per instance; latency: {} jobs {} ms apart",
        args.jobs, args.samples, args.spacing_ms
    );
    println!();
    println!(
        "| backend | instances | claim + finish, jobs/s | submit-to-start p50 ms | p99 ms | submit alone p50 ms |"
    );
    println!("|---|---:|---:|---:|---:|---:|");

    let file = dir.path().join("queue.db");
    let sqlite = open(&file).await;
    let rate = throughput(std::slice::from_ref(&sqlite), args.jobs).await;
    let (lat, sub) = latency(std::slice::from_ref(&sqlite), args.samples, spacing).await;
    println!("| SQLite | 1 | {rate:.0} | {:.2} | {:.2} | {:.2} |", pct(&lat, 0.5), pct(&lat, 0.99), pct(&sub, 0.5));
    sqlite.close().await;

    let Some(pg) = trackerr_server::store::postgres::testing::fresh().await else {
        println!("\n(PostgreSQL skipped: TRACKERR_TEST_POSTGRES_URL unset)");
        return;
    };
    let url = std::path::PathBuf::from(&pg.url);
    for n in [1usize, 2] {
        let mut instances: Vec<Db> = Vec::new();
        for _ in 0..n {
            instances.push(open(&url).await);
        }
        let rate = throughput(&instances, args.jobs).await;
        let (lat, sub) = latency(&instances, args.samples, spacing).await;
        let via = if n == 2 { " (submitted on one, claimed on the other)" } else { "" };
        println!(
            "| PostgreSQL | {n}{via} | {rate:.0} | {:.2} | {:.2} | {:.2} |",
            pct(&lat, 0.5),
            pct(&lat, 0.99),
            pct(&sub, 0.5)
        );
        for db in instances {
            db.close().await;
        }
    }
    drop(pg);
}
