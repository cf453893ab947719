//! `trackerr`: the server and the command-line tools (docs/api.md, "Command line").

use clap::{Args, Parser, Subcommand};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use trackerr_server::app::Application;
use trackerr_server::config::{self, Config};

/// Analysis server for optical tracking errors.
#[derive(Debug, Parser)]
#[command(name = "trackerr", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the HTTP server.
    Serve(Box<ServeArgs>),
    /// Pivot calibration of one session file.
    Pivot(Box<PivotArgs>),
    /// Spin calibration (shaft axis, tool-tip frame) of one session file.
    Spin(SpinArgs),
    /// Run the paper's experiments R1–R7 and print the claim table (docs/method.md §7).
    Reproduce(ReproduceArgs),
    /// Create, list or revoke API tokens.
    #[command(subcommand)]
    Token(TokenCommand),
    /// Write a consistent, checked copy of a (running) SQLite database.
    Backup(BackupArgs),
    /// Replace a SQLite database by a checked backup (not while a server holds it).
    Restore(RestoreArgs),
}

#[derive(Debug, Args)]
struct BackupArgs {
    #[command(flatten)]
    db: DbArg,
    /// The backup file to write (replaced atomically when it exists).
    #[arg(long)]
    to: PathBuf,
}

#[derive(Debug, Args)]
struct RestoreArgs {
    /// The backup file.
    #[arg(long)]
    from: PathBuf,
    #[command(flatten)]
    db: DbArg,
    /// Replace an existing database (kept beside it as `<db>.before-restore-<seconds>`).
    #[arg(long)]
    replace: bool,
}

#[derive(Debug, Subcommand)]
enum TokenCommand {
    /// Create a token and print it once (only its hash is stored).
    Create {
        /// admin, lab or reader.
        #[arg(long)]
        scope: String,
        /// Name of the token.
        #[arg(long)]
        name: String,
        #[command(flatten)]
        db: TokenDb,
    },
    /// List tokens (never the tokens themselves).
    List {
        #[command(flatten)]
        db: TokenDb,
    },
    /// Revoke a token by name.
    Revoke {
        /// Name of the token.
        name: String,
        #[command(flatten)]
        db: TokenDb,
    },
}

#[derive(Debug, Args)]
struct ReproduceArgs {
    /// Smaller repeat and pose counts (under 30 s); the criteria are unchanged.
    #[arg(long)]
    quick: bool,
    /// Print the `reproduce_paper` job result as JSON.
    #[arg(long)]
    json: bool,
    /// Seed of every simulation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Debug, Args)]
struct ServeArgs {
    #[command(flatten)]
    db: DbArg,
    /// What this instance does: all (API and job workers), api (no job workers) or worker
    /// (job workers; the listener serves only /healthz and /metrics).
    #[arg(long, env = "TRACKERR_ROLE", default_value = "all", value_parser = clap::value_parser!(config::Role))]
    role: config::Role,
    /// Address to listen on; port 0 picks a free port.
    #[arg(long, env = "TRACKERR_BIND", default_value = config::DEFAULT_BIND)]
    bind: String,
    /// Number of job workers [default: the number of cores].
    #[arg(long, env = "TRACKERR_WORKERS", value_parser = clap::value_parser!(u64).range(1..=1024))]
    workers: Option<u64>,
    /// Directory of the built web client, served at `/`.
    #[arg(long, env = "TRACKERR_WEB_DIR", default_value = config::DEFAULT_WEB_DIR)]
    web_dir: PathBuf,
    // docs/reliability.md, "Host and Origin", "Database identity", "Disk full", "/correct plausibility".
    /// A host name (`name` or `name:port`) the server is reached under besides its address; repeatable.
    #[arg(long = "public-name", env = "TRACKERR_PUBLIC_NAME", value_delimiter = ',')]
    public_names: Vec<String>,
    /// Create the database if it does not exist (always done for the default path).
    #[arg(long, env = "TRACKERR_CREATE")]
    create: bool,
    /// Free bytes on the database's file system below which /healthz answers 503.
    #[arg(long, env = "TRACKERR_MIN_FREE_DISK", default_value_t = config::DEFAULT_MIN_FREE_DISK)]
    min_free_disk: u64,
    /// RMS FRE (mm) above which /correct refuses a frame with 422.
    #[arg(long, env = "TRACKERR_CORRECT_MAX_FRE_MM", default_value_t = config::DEFAULT_CORRECT_MAX_FRE_MM,
          value_parser = positive)]
    correct_max_fre_mm: f64,
    /// Largest absolute marker coordinate (mm) /correct accepts.
    #[arg(long, env = "TRACKERR_MAX_COORDINATE_MM", default_value_t = config::DEFAULT_MAX_COORDINATE_MM,
          value_parser = positive)]
    max_coordinate_mm: f64,
    /// Ratio of the RMS FRE to the one the model predicts above which /correct adds a warning.
    #[arg(long, env = "TRACKERR_CORRECT_WARN_FRE_RATIO", default_value_t = config::DEFAULT_CORRECT_WARN_FRE_RATIO,
          value_parser = positive)]
    correct_warn_fre_ratio: f64,
    /// PEM certificate chain: serve HTTPS only (TLS 1.2 and 1.3), reloaded on SIGHUP.
    #[arg(long, env = "TRACKERR_TLS_CERT", value_name = "FILE", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "TRACKERR_TLS_KEY", value_name = "FILE", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Address of a TLS-terminating proxy in front of this plain-HTTP listener (repeatable): its requests
    /// must say they arrived over HTTPS; other non-loopback peers are refused.
    #[arg(long = "behind-proxy", env = "TRACKERR_BEHIND_PROXY", value_name = "ADDRESS", value_delimiter = ',')]
    behind_proxy: Vec<std::net::IpAddr>,
    #[command(flatten)]
    requests: RequestArgs,
    #[command(flatten)]
    memory: MemoryArgs,
    #[command(flatten)]
    conn: ConnArgs,
    /// Job queue bounds and compute budget (docs/reliability.md, "Job queue bounds").
    #[command(flatten)]
    job_limits: JobLimitArgs,
    #[command(flatten)]
    igtl: IgtlArgs,
}

/// The OpenIGTLink service (README, "OpenIGTLink"); off unless --igtl is given.
#[derive(Debug, Args)]
struct IgtlArgs {
    /// Serve OpenIGTLink on this address (e.g. 127.0.0.1:18944): frames in, corrected poses and errors out.
    #[arg(long, env = "TRACKERR_IGTL", value_name = "ADDRESS")]
    igtl: Option<String>,
    /// Relay this OpenIGTLink server (e.g. PLUS at 127.0.0.1:18944) to the --igtl clients, adding the answers.
    #[arg(long, env = "TRACKERR_IGTL_UPSTREAM", value_name = "HOST:PORT", requires = "igtl")]
    igtl_upstream: Option<String>,
    /// Tracker whose active model answers (a frame's metadata `tracker` overrides it).
    #[arg(long, env = "TRACKERR_IGTL_TRACKER", value_name = "NAME", requires = "igtl")]
    igtl_tracker: Option<String>,
    /// DEVICE=TOOL or DEVICE=TOOL,CORR_NAME,ERR_NAME: the stored tool of a device and its reply names; repeatable.
    #[arg(long = "igtl-map", env = "TRACKERR_IGTL_MAP", value_name = "MAP", requires = "igtl", value_delimiter = ';')]
    igtl_map: Vec<trackerr_server::igtl_service::devices::DeviceMap>,
    /// Allow a non-loopback --igtl address (the protocol has no authentication); needs --igtl-allow.
    #[arg(long, env = "TRACKERR_IGTL_ALLOW_REMOTE", requires = "igtl_allow")]
    igtl_allow_remote: bool,
    /// Client address or ADDRESS/PREFIX network a non-loopback --igtl listener accepts; repeatable.
    #[arg(
        long = "igtl-allow",
        env = "TRACKERR_IGTL_ALLOW",
        value_name = "ADDRESS",
        value_delimiter = ',',
        requires = "igtl"
    )]
    igtl_allow: Vec<trackerr_server::igtl_service::allow::AllowRule>,
    /// Send every answer's /predict JSON as a STRING too (else only for frames with metadata json=1).
    #[arg(long, env = "TRACKERR_IGTL_JSON", requires = "igtl")]
    igtl_json: bool,
    /// Refused messages (bad CRC, bad body, unknown type) after which a connection is closed.
    #[arg(long, env = "TRACKERR_IGTL_MAX_ERRORS", value_name = "N",
          default_value_t = trackerr_server::igtl_service::DEFAULT_MAX_ERRORS,
          value_parser = clap::value_parser!(u32).range(1..))]
    igtl_max_errors: u32,
}

impl IgtlArgs {
    /// The service's settings, when --igtl is given.
    fn config(self) -> Option<trackerr_server::igtl_service::IgtlConfig> {
        let mut c = trackerr_server::igtl_service::IgtlConfig::new(self.igtl?);
        c.upstream = self.igtl_upstream;
        c.tracker = self.igtl_tracker;
        c.devices = self.igtl_map;
        c.allow_remote = self.igtl_allow_remote;
        c.allow = self.igtl_allow;
        c.json = self.igtl_json;
        c.max_errors = self.igtl_max_errors;
        Some(c)
    }
}

/// Request bodies, concurrency and the response timeout (docs/reliability.md, "Limits").
#[derive(Debug, Args)]
struct RequestArgs {
    /// Largest request body outside session uploads, bytes (413 beyond).
    #[arg(long, env = "TRACKERR_BODY_LIMIT", value_name = "BYTES", default_value_t = config::DEFAULT_BODY_LIMIT as u64,
          value_parser = clap::value_parser!(u64).range(1024..=(1 << 30)))]
    body_limit: u64,
    /// Largest session upload body, bytes (413 beyond).
    #[arg(long, env = "TRACKERR_UPLOAD_LIMIT", value_name = "BYTES", default_value_t = config::DEFAULT_UPLOAD_LIMIT as u64,
          value_parser = clap::value_parser!(u64).range(1024..=(16 << 30)))]
    upload_limit: u64,
    /// Requests handled at once outside the real-time routes (503 beyond, never queued).
    #[arg(long, env = "TRACKERR_MAX_IN_FLIGHT", value_name = "N",
          default_value_t = config::DEFAULT_MAX_IN_FLIGHT as u64,
          value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    max_in_flight: u64,
    /// Seconds to produce a response head, uploads and event streams excepted (503 beyond).
    #[arg(long, env = "TRACKERR_REQUEST_TIMEOUT", value_name = "SECONDS",
          default_value_t = config::DEFAULT_REQUEST_TIMEOUT.as_secs(),
          value_parser = clap::value_parser!(u64).range(1..=3600))]
    request_timeout: u64,
}

impl RequestArgs {
    /// Sets the request limits of `config`.
    fn apply(&self, config: &mut Config) {
        config.body_limit = self.body_limit as usize;
        config.upload_limit = self.upload_limit as usize;
        config.max_in_flight = self.max_in_flight as usize;
        config.request_timeout = std::time::Duration::from_secs(self.request_timeout);
    }
}

/// Memory limits of uploads and tools (docs/reliability.md, "Memory").
#[derive(Debug, Args)]
struct MemoryArgs {
    /// Largest `frames × tool markers` samples of one session upload (413 beyond).
    #[arg(long, env = "TRACKERR_MAX_UPLOAD_SAMPLES", default_value_t = config::DEFAULT_MAX_UPLOAD_SAMPLES,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    max_upload_samples: usize,
    /// Most markers (active and faulty) of one tool (422 beyond).
    #[arg(long, env = "TRACKERR_MAX_TOOL_MARKERS", default_value_t = config::DEFAULT_MAX_TOOL_MARKERS,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(3..))]
    max_tool_markers: usize,
}

impl MemoryArgs {
    /// Sets the memory limits of `config`.
    fn apply(&self, config: &mut Config) {
        config.max_upload_samples = self.max_upload_samples;
        config.max_tool_markers = self.max_tool_markers;
    }
}

/// A finite number above 0 (the /correct bounds).
fn positive(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("{text:?} is not a finite number above 0")),
    }
}

/// The database of `serve` and `token`: `--db`, else `TRACKERR_DB`, else
/// `TRACKERR_DATABASE_URL`, else [`config::DEFAULT_DB`].
#[derive(Debug, Args)]
struct DbArg {
    /// SQLite database file (created, with its directory, and migrated), `sqlite:` URL, or the
    /// `postgres://user:password@host/database` URL of an existing PostgreSQL database (migrated)
    /// [env: TRACKERR_DB or TRACKERR_DATABASE_URL] [default: data/trackerr.db]
    #[arg(long = "db", value_name = "PATH_OR_URL")]
    db: Option<PathBuf>,
}

impl DbArg {
    /// The database to open; an error when the two variables disagree.
    fn location(&self) -> Result<PathBuf, String> {
        if let Some(db) = &self.db {
            return Ok(db.clone());
        }
        let var = |name| std::env::var_os(name).filter(|v| !v.is_empty()).map(PathBuf::from);
        match (var("TRACKERR_DB"), var("TRACKERR_DATABASE_URL")) {
            (Some(a), Some(b)) if a != b => Err(format!(
                "TRACKERR_DB ({}) and TRACKERR_DATABASE_URL ({}) name different databases; set one",
                trackerr_server::store::describe(&a),
                trackerr_server::store::describe(&b)
            )),
            (Some(db), _) | (None, Some(db)) => Ok(db),
            (None, None) => Ok(PathBuf::from(config::DEFAULT_DB)),
        }
    }
}

/// The database of a `token` command.
#[derive(Debug, Args)]
struct TokenDb {
    #[command(flatten)]
    db: DbArg,
    /// Create the database if it does not exist (always done for the default path).
    #[arg(long, env = "TRACKERR_CREATE")]
    create: bool,
}

/// Connections and slow clients (docs/reliability.md, "Connections and slow clients").
#[derive(Debug, Args)]
struct ConnArgs {
    /// Seconds a client has to send a request head; idle connections are closed after it too.
    #[arg(long, env = "TRACKERR_HEADER_READ_TIMEOUT", value_name = "SECONDS",
          default_value_t = config::DEFAULT_HEADER_READ_TIMEOUT.as_secs(),
          value_parser = clap::value_parser!(u64).range(1..=3600))]
    header_read_timeout: u64,
    /// Seconds a request body may deliver no byte before it is answered 408.
    #[arg(long, env = "TRACKERR_BODY_IDLE_TIMEOUT", value_name = "SECONDS",
          default_value_t = config::DEFAULT_BODY_IDLE_TIMEOUT.as_secs(),
          value_parser = clap::value_parser!(u64).range(1..=3600))]
    body_idle_timeout: u64,
    /// Slowest average request body rate accepted after the grace period, bytes/s (0: no minimum).
    #[arg(long, env = "TRACKERR_BODY_MIN_RATE", value_name = "BYTES_PER_S",
          default_value_t = config::DEFAULT_BODY_MIN_RATE)]
    body_min_rate: u64,
    /// Seconds of waiting for body bytes before the minimum rate applies.
    #[arg(long, env = "TRACKERR_BODY_RATE_GRACE", value_name = "SECONDS",
          default_value_t = config::DEFAULT_BODY_RATE_GRACE.as_secs(),
          value_parser = clap::value_parser!(u64).range(0..=3600))]
    body_rate_grace: u64,
    /// Open connections allowed from one IP address; beyond, 503 and closed.
    #[arg(long, env = "TRACKERR_MAX_CONNECTIONS_PER_ADDRESS", value_name = "N",
          default_value_t = config::DEFAULT_MAX_CONNECTIONS_PER_ADDRESS as u64,
          value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    max_connections_per_address: u64,
    /// Real-time requests (/correct, /predict, the model poll, /healthz) handled at once; beyond, 503.
    #[arg(long, env = "TRACKERR_MAX_IN_FLIGHT_REALTIME", value_name = "N",
          default_value_t = config::DEFAULT_MAX_IN_FLIGHT_REALTIME as u64,
          value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    max_in_flight_realtime: u64,
    /// Longest request target (URI) answered, bytes; beyond, 414.
    #[arg(long, env = "TRACKERR_MAX_URI_BYTES", value_name = "BYTES",
          default_value_t = config::DEFAULT_MAX_URI_BYTES as u64,
          value_parser = clap::value_parser!(u64).range(64..=65_534))]
    max_uri_bytes: u64,
    /// Largest request header section answered, bytes; beyond, 431.
    #[arg(long, env = "TRACKERR_MAX_HEADER_BYTES", value_name = "BYTES",
          default_value_t = config::DEFAULT_MAX_HEADER_BYTES as u64,
          value_parser = clap::value_parser!(u64).range(1024..=400_000))]
    max_header_bytes: u64,
}

impl ConnArgs {
    /// Sets the connection limits of `config`.
    fn apply(&self, config: &mut Config) {
        use std::time::Duration;
        config.header_read_timeout = Duration::from_secs(self.header_read_timeout);
        config.body_idle_timeout = Duration::from_secs(self.body_idle_timeout);
        config.body_min_rate = self.body_min_rate;
        config.body_rate_grace = Duration::from_secs(self.body_rate_grace);
        config.max_connections_per_address = self.max_connections_per_address as usize;
        config.max_in_flight_realtime = self.max_in_flight_realtime as usize;
        config.max_uri_bytes = self.max_uri_bytes as usize;
        config.max_header_bytes = self.max_header_bytes as usize;
    }
}

/// The job queue bounds of `serve` (docs/reliability.md, "Job queue bounds").
#[derive(Debug, Args)]
struct JobLimitArgs {
    /// Most queued + running jobs of one token (all anonymous callers of an open server share one count).
    #[arg(long, env = "TRACKERR_MAX_JOBS_PER_CALLER", default_value_t = config::DEFAULT_MAX_JOBS_PER_CALLER as u64,
          value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    max_jobs_per_caller: u64,
    /// Most queued + running jobs of all callers together.
    #[arg(long, env = "TRACKERR_MAX_JOBS", default_value_t = config::DEFAULT_MAX_JOBS as u64,
          value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    max_jobs: u64,
    /// Largest estimated compute time of one job, seconds; larger jobs are refused at submission.
    #[arg(long, env = "TRACKERR_MAX_JOB_SECONDS", default_value_t = config::DEFAULT_MAX_JOB_SECONDS,
          value_parser = clap::value_parser!(u64).range(1..=31_536_000))]
    max_job_seconds: u64,
    /// Wall-clock seconds one run of a job may take; then it fails.
    #[arg(long, env = "TRACKERR_JOB_TIME_LIMIT_SECONDS", default_value_t = config::DEFAULT_JOB_TIME_LIMIT.as_secs(),
          value_parser = clap::value_parser!(u64).range(1..=31_536_000))]
    job_time_limit_seconds: u64,
}

impl JobLimitArgs {
    /// Sets the job limits of `config`.
    fn apply(&self, config: &mut Config) {
        config.max_jobs_per_caller = self.max_jobs_per_caller as usize;
        config.max_jobs = self.max_jobs as usize;
        config.max_job_seconds = self.max_job_seconds;
        config.job_time_limit = std::time::Duration::from_secs(self.job_time_limit_seconds);
    }
}

/// The per-format options of a session file (docs/api.md, "Sessions"), as the upload takes them.
#[derive(Debug, Args)]
struct ImportArgs {
    /// n3d and ndi-csv: the file's marker numbers (1-based) of the tool's markers, in tool order.
    #[arg(long, value_delimiter = ',')]
    columns: Option<Vec<usize>>,
    /// ndi-csv: which tool of a multi-tool file.
    #[arg(long)]
    ndi_tool: Option<String>,
    /// plus: the transform to import, e.g. StylusToTracker.
    #[arg(long)]
    transform: Option<String>,
    /// plus: take the transform relative to this one, e.g. Reference.
    #[arg(long)]
    relative_to: Option<String>,
    /// Frame rate, Hz (ndi-csv: the rate of its frame counter, 60 by default).
    #[arg(long)]
    frame_rate_hz: Option<f64>,
}

impl ImportArgs {
    /// The importer's options (`--columns` made 0-based), or why not.
    fn options(self) -> Result<trackerr_server::import::Options, String> {
        if self.columns.as_ref().is_some_and(|c| c.contains(&0)) {
            return Err("--columns: marker numbers start at 1".into());
        }
        Ok(trackerr_server::import::Options {
            columns: self.columns.map(|c| c.iter().map(|k| k - 1).collect()),
            ndi_tool: self.ndi_tool,
            transform: self.transform,
            relative_to: self.relative_to,
            frame_rate_hz: self.frame_rate_hz,
        })
    }
}

#[derive(Debug, Args)]
struct PivotArgs {
    /// The session file.
    file: PathBuf,
    /// Its format (json, csv-long, csv-wide, csv-poses, c3d, n3d, ndi-csv, plus, optitrack, vicon);
    /// guessed from the extension (and a CSV file's first line) when absent.
    #[arg(long)]
    format: Option<String>,
    /// The tool: its JSON, or an NDI `.rom` file; needed for marker sessions.
    #[arg(long)]
    tool: Option<PathBuf>,
    #[command(flatten)]
    import: ImportArgs,
    /// The method: algebraic (default), sphere, ransac or iterative (docs/method.md §3.3).
    #[arg(long, default_value = "algebraic", value_parser = ["algebraic", "sphere", "ransac", "iterative"])]
    method: String,
    /// ransac: models tried (default 10).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    iterations: Option<u32>,
    /// ransac: inlier threshold, mm (default 4).
    #[arg(long)]
    threshold_mm: Option<f64>,
    /// ransac: consensus fraction (default 0.25).
    #[arg(long)]
    consensus: Option<f64>,
    /// ransac: seed of the pose sampler (default 0).
    #[arg(long)]
    seed: Option<u64>,
    /// ransac: stop at the first model that reaches consensus.
    #[arg(long)]
    early_exit: bool,
    /// iterative: drop poses k·σ or more from the mean residual (default 3).
    #[arg(long)]
    k_sigma: Option<f64>,
    /// iterative: at most this many solves (default 100).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    max_iterations: Option<u32>,
    /// An error model (JSON) to predict the calibration error with (docs/method.md §3.9); needs --tool.
    #[arg(long)]
    model: Option<PathBuf>,
    /// With --model: also a Monte-Carlo of this many samples.
    #[arg(long, value_parser = clap::value_parser!(u32).range(2..=1_000_000))]
    predict_samples: Option<u32>,
    /// The Monte-Carlo's seed (default 0).
    #[arg(long, requires = "predict_samples")]
    predict_seed: Option<u64>,
    /// Print the `pivot_calibration` job result as JSON.
    #[arg(long)]
    json: bool,
}

impl PivotArgs {
    /// The method with its settings; settings of another method are refused.
    fn method(&self) -> Result<trackerr_core::pivot::PivotMethod, String> {
        use trackerr_core::pivot::{PivotMethod, iterative::IterativeOptions, ransac::RansacOptions};
        let ransac_flags = self.iterations.is_some()
            || self.threshold_mm.is_some()
            || self.consensus.is_some()
            || self.seed.is_some()
            || self.early_exit;
        let iterative_flags = self.k_sigma.is_some() || self.max_iterations.is_some();
        if ransac_flags && self.method != "ransac" {
            return Err(
                "--iterations, --threshold-mm, --consensus, --seed and --early-exit need --method ransac".into()
            );
        }
        if iterative_flags && self.method != "iterative" {
            return Err("--k-sigma and --max-iterations need --method iterative".into());
        }
        let positive = |name: &str, v: Option<f64>| match v {
            Some(x) if !(x.is_finite() && x > 0.0) => Err(format!("{name} must be a positive number")),
            _ => Ok(()),
        };
        positive("--threshold-mm", self.threshold_mm)?;
        positive("--k-sigma", self.k_sigma)?;
        if self.consensus.is_some_and(|c| !(0.0..1.0).contains(&c)) {
            return Err("--consensus must be a fraction in [0, 1)".into());
        }
        Ok(match self.method.as_str() {
            "sphere" => PivotMethod::Sphere,
            "ransac" => {
                let d = RansacOptions::default();
                PivotMethod::Ransac(RansacOptions {
                    iterations: self.iterations.map_or(d.iterations, |n| n as usize),
                    threshold_mm: self.threshold_mm.unwrap_or(d.threshold_mm),
                    consensus: self.consensus.unwrap_or(d.consensus),
                    seed: self.seed.unwrap_or(d.seed),
                    early_exit: self.early_exit,
                })
            }
            "iterative" => {
                let d = IterativeOptions::default();
                PivotMethod::Iterative(IterativeOptions {
                    k_sigma: self.k_sigma.unwrap_or(d.k_sigma),
                    max_iterations: self.max_iterations.map_or(d.max_iterations, |n| n as usize),
                })
            }
            _ => PivotMethod::Algebraic,
        })
    }
}

#[derive(Debug, Args)]
struct SpinArgs {
    /// The session file: the tool spun about its shaft with its tip in a divot.
    file: PathBuf,
    /// Its format (json, csv-long, csv-wide, csv-poses, c3d, n3d, ndi-csv, plus, optitrack, vicon);
    /// guessed from the extension (and a CSV file's first line) when absent, as for `pivot`.
    #[arg(long)]
    format: Option<String>,
    /// The tool: its JSON, or an NDI `.rom` file; needed for marker sessions and --tool-out.
    #[arg(long)]
    tool: Option<PathBuf>,
    /// The tip in the tool frame, mm, as X,Y,Z (e.g. from `trackerr pivot`).
    #[arg(long, value_parser = trackerr_server::cli::spin::parse_point, allow_hyphen_values = true,
          conflicts_with = "pivot_json")]
    tip: Option<[f64; 3]>,
    /// The `trackerr pivot --json` output (or a pivot_calibration job result) whose tip is used.
    #[arg(long)]
    pivot_json: Option<PathBuf>,
    #[command(flatten)]
    import: ImportArgs,
    /// Print the `spin_calibration` job result as JSON.
    #[arg(long)]
    json: bool,
    /// Write the tool JSON with the tip and the shaft axis set to this file (needs --tool and a tip).
    #[arg(long)]
    tool_out: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Serve(args) => serve(*args),
        Command::Pivot(args) => pivot(args),
        Command::Spin(args) => spin(args),
        Command::Reproduce(args) => reproduce(args),
        Command::Token(command) => token(command),
        Command::Backup(args) => {
            report(args.db.location().and_then(|db| trackerr_server::cli::backup::backup(&db, &args.to)))
        }
        Command::Restore(args) => report(
            args.db.location().and_then(|db| trackerr_server::cli::backup::restore(&args.from, &db, args.replace)),
        ),
    }
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,sqlx=warn,tower_http=warn"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi).init();
}

fn serve(args: ServeArgs) -> ExitCode {
    init_tracing();
    let db = match args.db.location() {
        Ok(db) => db,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let mut config = Config::new(db);
    config.role = args.role;
    config.bind = args.bind;
    config.web_dir = args.web_dir;
    if let Some(workers) = args.workers {
        config.workers = workers as usize;
    }
    args.requests.apply(&mut config);
    args.memory.apply(&mut config);
    config.public_names = args.public_names;
    config.tls_cert = args.tls_cert;
    config.tls_key = args.tls_key;
    config.behind_proxy = args.behind_proxy;
    config.create = args.create;
    config.min_free_disk = args.min_free_disk;
    config.correct_max_fre_mm = args.correct_max_fre_mm;
    config.max_coordinate_mm = args.max_coordinate_mm;
    config.correct_warn_fre_ratio = args.correct_warn_fre_ratio;
    args.conn.apply(&mut config);
    args.job_limits.apply(&mut config);
    config.igtl = args.igtl.config();
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(runtime) => runtime,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    runtime.block_on(async move {
        let app = match Application::build(config).await {
            Ok(app) => app,
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::FAILURE;
            }
        };
        println!("listening on {}", app.url());
        if let Some((addr, description)) = app.igtl() {
            if !addr.ip().is_loopback() {
                tracing::warn!("{description}");
            }
            println!("{description}");
        }
        let _ = std::io::stdout().flush();
        match app.run_until_stopped(shutdown_signal()).await {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        }
    })
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::error!("cannot listen for Ctrl-C: {e}");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut signal) => {
                signal.recv().await;
            }
            Err(e) => {
                tracing::error!("cannot listen for SIGTERM: {e}");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
}

fn pivot(args: Box<PivotArgs>) -> ExitCode {
    let args = *args;
    let (method, options) = match args.method().and_then(|m| Ok((m, args.import.options()?))) {
        Ok(both) => both,
        Err(e) => return report(Err(e)),
    };
    let input = trackerr_server::cli::pivot::PivotInput {
        file: &args.file,
        format: args.format.as_deref(),
        tool: args.tool.as_deref(),
        options,
        method,
        model: args.model.as_deref(),
        predict: args.predict_samples.map(|n| (n as usize, args.predict_seed.unwrap_or(0))),
        json: args.json,
    };
    report(trackerr_server::cli::pivot::run(&input))
}

fn spin(args: SpinArgs) -> ExitCode {
    let options = match args.import.options() {
        Ok(options) => options,
        Err(e) => return report(Err(e)),
    };
    let input = trackerr_server::cli::spin::SpinInput {
        file: &args.file,
        format: args.format.as_deref(),
        tool: args.tool.as_deref(),
        tip: args.tip,
        pivot_json: args.pivot_json.as_deref(),
        options,
        json: args.json,
        tool_out: args.tool_out.as_deref(),
    };
    report(trackerr_server::cli::spin::run(&input))
}

/// Prints a subcommand's output (ending in a newline) and exits 0, or prints
/// its error to stderr and exits 2.
fn report(result: Result<String, String>) -> ExitCode {
    match result {
        Ok(out) => {
            print!("{out}");
            if !out.ends_with('\n') {
                println!();
            }
            ExitCode::SUCCESS
        }
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::from(2)
        }
    }
}

/// Exit code non-zero only when the run fails, not when a claim does not hold.
fn reproduce(args: ReproduceArgs) -> ExitCode {
    report(trackerr_server::cli::reproduce::run(args.quick, args.json, args.seed))
}

fn token(command: TokenCommand) -> ExitCode {
    use trackerr_server::cli::token::{Action, run};
    let (db, action) = match command {
        TokenCommand::Create { scope, name, db } => (db, Action::Create { scope, name }),
        TokenCommand::List { db } => (db, Action::List),
        TokenCommand::Revoke { name, db } => (db, Action::Revoke { name }),
    };
    report(db.db.location().and_then(|location| run(&location, db.create, action)))
}
