//! Server configuration: what `trackerr serve` takes from its flags and
//! environment (API.md, "Command line").

use std::path::PathBuf;

/// Default database path, relative to the working directory.
pub const DEFAULT_DB: &str = "data/trackerr.db";
/// Default listen address.
pub const DEFAULT_BIND: &str = "127.0.0.1:8080";
/// Default directory of the built web client.
pub const DEFAULT_WEB_DIR: &str = "web-client/dist";
/// Default request body limit outside upload routes: 1 MiB.
pub const DEFAULT_BODY_LIMIT: usize = 1 << 20;
/// Default body limit of session uploads: 512 MiB.
pub const DEFAULT_UPLOAD_LIMIT: usize = 512 << 20;

// --- Job limits (docs/reliability.md, "Job queue bounds").
/// Default most queued + running jobs of one caller (a token; all anonymous
/// callers of an open server together): a lab's parameter sweep fits, one
/// client cannot occupy the queue.
pub const DEFAULT_MAX_JOBS_PER_CALLER: usize = 20;
/// Default most queued + running jobs of all callers together.
pub const DEFAULT_MAX_JOBS: usize = 200;
/// Default largest estimated compute time of one job, seconds (one hour:
/// the full `reproduce_paper` at default settings, the largest job a lab
/// runs routinely, is estimated well below; see `jobs::budget`).
pub const DEFAULT_MAX_JOB_SECONDS: u64 = 3600;
/// Default wall-clock limit of one run of a job: twice the estimate budget,
/// so that a job within its estimate still finishes on a loaded machine.
pub const DEFAULT_JOB_TIME_LIMIT: std::time::Duration = std::time::Duration::from_secs(2 * DEFAULT_MAX_JOB_SECONDS);
// --- End of job limits.

/// Everything [`crate::app::Application::build`] needs.
#[derive(Debug, Clone)]
pub struct Config {
    /// SQLite database file; created (with its parent directory) and migrated at start.
    pub db_path: PathBuf,
    /// Address to listen on, e.g. `127.0.0.1:8080`; port 0 picks a free port.
    pub bind: String,
    /// Number of job workers.
    pub workers: usize,
    /// Directory of the built web client, served at `/` when it holds an `index.html`.
    pub web_dir: PathBuf,
    /// Largest request body accepted outside upload routes, in bytes.
    pub body_limit: usize,
    /// Largest session upload accepted, in bytes.
    pub upload_limit: usize,
    /// Time a handler may take to answer (not for job event streams and session uploads).
    pub request_timeout: std::time::Duration,
    /// Requests handled at once; beyond, 503 at once.
    pub max_in_flight: usize,
    /// Require a token on `/api/v1` even while none exists (then every call is
    /// 401). [`crate::app::Application::build`] sets it on a non-loopback address.
    pub require_token: bool,
    // --- Job limits (docs/reliability.md, "Job queue bounds").
    /// Most queued + running jobs of one caller; beyond, `POST /jobs` is 429.
    pub max_jobs_per_caller: usize,
    /// Most queued + running jobs of all callers; beyond, `POST /jobs` is 429.
    pub max_jobs: usize,
    /// Largest estimated compute time of a job (`jobs::budget`), seconds; beyond, `POST /jobs` is 422.
    pub max_job_seconds: u64,
    /// Wall-clock time one run of a job may take; beyond, it ends `failed`.
    pub job_time_limit: std::time::Duration,
    // --- End of job limits.
}

impl Config {
    /// The defaults of `trackerr serve`, with the database at `db_path`.
    pub fn new(db_path: impl Into<PathBuf>) -> Self {
        Self {
            db_path: db_path.into(),
            bind: DEFAULT_BIND.to_string(),
            workers: default_workers(),
            web_dir: PathBuf::from(DEFAULT_WEB_DIR),
            body_limit: DEFAULT_BODY_LIMIT,
            upload_limit: DEFAULT_UPLOAD_LIMIT,
            request_timeout: crate::http::limits::DEFAULT_REQUEST_TIMEOUT,
            max_in_flight: crate::http::limits::DEFAULT_MAX_IN_FLIGHT,
            require_token: false,
            // --- Job limits.
            max_jobs_per_caller: DEFAULT_MAX_JOBS_PER_CALLER,
            max_jobs: DEFAULT_MAX_JOBS,
            max_job_seconds: DEFAULT_MAX_JOB_SECONDS,
            job_time_limit: DEFAULT_JOB_TIME_LIMIT,
            // --- End of job limits.
        }
    }

    /// A configuration for tests: the database at `db_path`, listening on
    /// `127.0.0.1:0` (a free port), no web client directory.
    pub fn for_tests(db_path: impl Into<PathBuf>) -> Self {
        let db_path = db_path.into();
        let web_dir = db_path.with_file_name("no-web-client");
        Self { bind: "127.0.0.1:0".to_string(), web_dir, ..Self::new(db_path) }
    }
}

impl Default for Config {
    fn default() -> Self {
        Self::new(DEFAULT_DB)
    }
}

/// The number of available cores (at least 1): the default worker count.
pub fn default_workers() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
