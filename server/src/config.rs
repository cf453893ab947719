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

/// Default cap on the `frames × tool markers` samples of one session upload
/// (a pose frame counts as [`crate::import::POSE_SAMPLES`]): 16 million, a
/// 22-marker tool at 60 Hz for three hours; about 400 MB of parsed frames.
pub const DEFAULT_MAX_UPLOAD_SAMPLES: usize = 16_000_000;
/// Default cap on the markers of one tool (`markers` and `faulty_markers`
/// together): 256.
pub const DEFAULT_MAX_TOOL_MARKERS: usize = 256;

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
    /// Largest `frames × tool markers` grid of one session upload; beyond, 413 naming `frames`.
    pub max_upload_samples: usize,
    /// Most markers (active and faulty) a tool may have; beyond, 422 naming `markers`.
    pub max_tool_markers: usize,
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
            max_upload_samples: DEFAULT_MAX_UPLOAD_SAMPLES,
            max_tool_markers: DEFAULT_MAX_TOOL_MARKERS,
        }
    }

    /// What a session upload may allocate under this configuration.
    pub fn import_limits(&self) -> crate::import::Limits {
        crate::import::Limits { max_samples: self.max_upload_samples }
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
