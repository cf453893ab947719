//! Server configuration: what `trackerr serve` takes from its flags and
//! environment (docs/api.md, "Command line").

use std::path::PathBuf;
use std::time::Duration;

// Defaults of the HTTP limits (docs/reliability.md, "Limits"), kept here so that the
// configuration depends on no layer.

/// Default longest wait for the next body byte.
pub const DEFAULT_BODY_IDLE_TIMEOUT: Duration = Duration::from_secs(10);

/// Default slowest average body rate accepted after the grace period, bytes/s.
pub const DEFAULT_BODY_MIN_RATE: u64 = 1024;

/// Default waiting time before the minimum rate applies.
pub const DEFAULT_BODY_RATE_GRACE: Duration = Duration::from_secs(10);

/// Default time a client has to send a request head.
pub const DEFAULT_HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);

/// Default number of open connections allowed from one IP address.
pub const DEFAULT_MAX_CONNECTIONS_PER_ADDRESS: usize = 64;

/// Default longest request target, bytes.
pub const DEFAULT_MAX_URI_BYTES: usize = 8 * 1024;

/// Default largest header section, bytes (each field counted as `name: value\r\n`).
pub const DEFAULT_MAX_HEADER_BYTES: usize = 32 * 1024;

/// Default bound on requests being handled at once.
pub const DEFAULT_MAX_IN_FLIGHT: usize = 256;

/// Default bound on real-time requests (see [`is_realtime`]) handled at once.
pub const DEFAULT_MAX_IN_FLIGHT_REALTIME: usize = 64;

/// Default time a handler may take to produce its response head.
pub const DEFAULT_REQUEST_TIMEOUT: Duration = Duration::from_secs(30);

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
// Host and Origin, database identity, disk full, /correct plausibility.
/// Default free space below which `/healthz` reports the database's file
/// system as (nearly) full: 16 MiB (docs/reliability.md, "Disk full").
pub const DEFAULT_MIN_FREE_DISK: u64 = 16 << 20;
/// Default hard limit of the RMS FRE of `/correct`, mm: frames above are
/// refused with 422 (docs/reliability.md, "/correct plausibility").
pub const DEFAULT_CORRECT_MAX_FRE_MM: f64 = 10.0;
/// Default bound of a marker coordinate of `/correct`, mm (100 m): beyond,
/// the coordinate is refused naming the marker.
pub const DEFAULT_MAX_COORDINATE_MM: f64 = 1e5;
/// Default ratio of the RMS FRE of `/correct` to the one the model predicts
/// above which the answer carries a warning (docs/reliability.md, "/correct plausibility").
pub const DEFAULT_CORRECT_WARN_FRE_RATIO: f64 = 3.0;
// Job limits (docs/reliability.md, "Job queue bounds").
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

/// What one server process does (`trackerr serve --role`; README, "Scale out").
/// Several instances may share one PostgreSQL database in any mix of roles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// The HTTP API, the web client and job workers (the default).
    #[default]
    All,
    /// The HTTP API and the web client, no job workers: jobs submitted here
    /// run on the instances that have workers.
    Api,
    /// Job workers only; the HTTP listener serves `/healthz` and `/metrics`.
    Worker,
}

impl Role {
    /// The name `--role` takes and `/healthz` reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::All => "all",
            Self::Api => "api",
            Self::Worker => "worker",
        }
    }

    /// Whether this instance runs job workers.
    pub fn runs_jobs(self) -> bool {
        self != Self::Api
    }

    /// Whether this instance serves the API and the web client.
    pub fn serves_api(self) -> bool {
        self != Self::Worker
    }
}

impl std::str::FromStr for Role {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "all" => Ok(Self::All),
            "api" => Ok(Self::Api),
            "worker" => Ok(Self::Worker),
            _ => Err(format!("{text:?} is not a role: expected all, api or worker")),
        }
    }
}

/// Everything [`crate::app::Application::build`] needs.
#[derive(Debug, Clone)]
pub struct Config {
    /// SQLite database file; created (with its parent directory) and migrated at start.
    pub db_path: PathBuf,
    /// Address to listen on, e.g. `127.0.0.1:8080`; port 0 picks a free port.
    pub bind: String,
    /// Number of job workers (none when [`Config::role`] is [`Role::Api`]).
    pub workers: usize,
    /// What this instance does: API, workers or both.
    pub role: Role,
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
    // docs/reliability.md, "Host and Origin", "Database identity", "Disk full", "/correct plausibility".
    /// Host names (optionally `name:port`) under which the server is reached
    /// besides its bound address (`--public-name`); see `http::origin`.
    pub public_names: Vec<String>,
    /// The address actually bound (the real port for port 0); set by
    /// [`crate::app::Application::build`].
    pub local_addr: Option<std::net::SocketAddr>,
    /// Create the database when `db_path` does not exist (`--create`); without
    /// it only [`DEFAULT_DB`] is created.
    pub create: bool,
    /// Free bytes on the database's file system below which `/healthz` is 503.
    pub min_free_disk: u64,
    /// RMS FRE (mm) above which `/correct` refuses a frame with 422.
    pub correct_max_fre_mm: f64,
    /// Largest absolute marker coordinate (mm) `/correct` accepts.
    pub max_coordinate_mm: f64,
    /// Ratio of the RMS FRE to the model's expected one above which `/correct` warns.
    pub correct_warn_fre_ratio: f64,
    // Connections and slow clients (docs/reliability.md, "Connections and slow clients").
    /// Time a client has to send a request head (and, on a fresh connection,
    /// its first bytes); a connection idle between requests for this long is closed too.
    pub header_read_timeout: std::time::Duration,
    /// A request body that delivers no byte for this long fails with 408.
    pub body_idle_timeout: std::time::Duration,
    /// Slowest average body rate accepted after [`Config::body_rate_grace`], bytes/s (0: no minimum).
    pub body_min_rate: u64,
    /// Time spent waiting for body bytes before [`Config::body_min_rate`] applies.
    pub body_rate_grace: std::time::Duration,
    /// Open connections allowed from one peer IP address; beyond, new ones get 503 and are closed.
    pub max_connections_per_address: usize,
    /// Requests handled at once on the real-time routes (`/correct`,
    /// `/predict`, the model poll, `/healthz`), a pool apart from [`Config::max_in_flight`].
    pub max_in_flight_realtime: usize,
    /// Longest request target (URI) answered, bytes; beyond, 414 problem+json.
    pub max_uri_bytes: usize,
    /// Largest request header section answered, bytes; beyond, 431 problem+json.
    pub max_header_bytes: usize,
    // Job limits (docs/reliability.md, "Job queue bounds").
    // TLS (docs/reliability.md, "TLS").
    /// PEM certificate chain of the listener (`--tls-cert`); with [`Config::tls_key`], HTTPS only.
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of [`Config::tls_cert`] (`--tls-key`).
    pub tls_key: Option<PathBuf>,
    /// Addresses of the TLS-terminating proxies in front of a plain-HTTP
    /// listener (`--behind-proxy`): their requests must say they arrived over
    /// HTTPS (`X-Forwarded-Proto` or `Forwarded`), other peers are refused
    /// unless on loopback. Allows a non-loopback bind without TLS.
    pub behind_proxy: Vec<std::net::IpAddr>,
    /// Most queued + running jobs of one caller; beyond, `POST /jobs` is 429.
    pub max_jobs_per_caller: usize,
    /// Most queued + running jobs of all callers; beyond, `POST /jobs` is 429.
    pub max_jobs: usize,
    /// Largest estimated compute time of a job (`jobs::budget`), seconds; beyond, `POST /jobs` is 422.
    pub max_job_seconds: u64,
    /// Wall-clock time one run of a job may take; beyond, it ends `failed`.
    pub job_time_limit: std::time::Duration,
    /// The OpenIGTLink service (`--igtl`), off when `None`.
    pub igtl: Option<crate::igtl_service::IgtlConfig>,
}

impl Config {
    /// The defaults of `trackerr serve`, with the database at `db_path`.
    pub fn new(db_path: impl Into<PathBuf>) -> Self {
        Self {
            db_path: db_path.into(),
            bind: DEFAULT_BIND.to_string(),
            workers: default_workers(),
            role: Role::All,
            web_dir: PathBuf::from(DEFAULT_WEB_DIR),
            body_limit: DEFAULT_BODY_LIMIT,
            upload_limit: DEFAULT_UPLOAD_LIMIT,
            request_timeout: DEFAULT_REQUEST_TIMEOUT,
            max_in_flight: DEFAULT_MAX_IN_FLIGHT,
            require_token: false,
            public_names: Vec::new(),
            local_addr: None,
            create: false,
            min_free_disk: DEFAULT_MIN_FREE_DISK,
            correct_max_fre_mm: DEFAULT_CORRECT_MAX_FRE_MM,
            max_coordinate_mm: DEFAULT_MAX_COORDINATE_MM,
            correct_warn_fre_ratio: DEFAULT_CORRECT_WARN_FRE_RATIO,
            max_upload_samples: DEFAULT_MAX_UPLOAD_SAMPLES,
            max_tool_markers: DEFAULT_MAX_TOOL_MARKERS,
            header_read_timeout: DEFAULT_HEADER_READ_TIMEOUT,
            body_idle_timeout: DEFAULT_BODY_IDLE_TIMEOUT,
            body_min_rate: DEFAULT_BODY_MIN_RATE,
            body_rate_grace: DEFAULT_BODY_RATE_GRACE,
            max_connections_per_address: DEFAULT_MAX_CONNECTIONS_PER_ADDRESS,
            max_in_flight_realtime: DEFAULT_MAX_IN_FLIGHT_REALTIME,
            max_uri_bytes: DEFAULT_MAX_URI_BYTES,
            max_header_bytes: DEFAULT_MAX_HEADER_BYTES,
            tls_cert: None,
            tls_key: None,
            behind_proxy: Vec::new(),
            max_jobs_per_caller: DEFAULT_MAX_JOBS_PER_CALLER,
            max_jobs: DEFAULT_MAX_JOBS,
            max_job_seconds: DEFAULT_MAX_JOB_SECONDS,
            job_time_limit: DEFAULT_JOB_TIME_LIMIT,
            igtl: None,
        }
    }

    /// What a session upload may allocate under this configuration.
    pub fn import_limits(&self) -> crate::import::Limits {
        crate::import::Limits { max_samples: self.max_upload_samples }
    }

    /// A configuration for tests: the database at `db_path` (created when
    /// missing), listening on `127.0.0.1:0` (a free port), no web client directory.
    pub fn for_tests(db_path: impl Into<PathBuf>) -> Self {
        let db_path = db_path.into();
        let web_dir = db_path.with_file_name("no-web-client");
        Self { bind: "127.0.0.1:0".to_string(), web_dir, create: true, ..Self::new(db_path) }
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
