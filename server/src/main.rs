//! `trackerr`: the server and the command-line tools (API.md, "Command line").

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
    Serve(ServeArgs),
    /// Pivot calibration of one session file.
    Pivot(PivotArgs),
    /// Run the paper's experiments R1–R7 and print the claim table (REFERENCE.md §7).
    Reproduce(ReproduceArgs),
    /// Create, list or revoke API tokens.
    #[command(subcommand)]
    Token(TokenCommand),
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
        /// SQLite database file.
        #[arg(long, env = "TRACKERR_DB", default_value = config::DEFAULT_DB)]
        db: PathBuf,
    },
    /// List tokens (never the tokens themselves).
    List {
        /// SQLite database file.
        #[arg(long, env = "TRACKERR_DB", default_value = config::DEFAULT_DB)]
        db: PathBuf,
    },
    /// Revoke a token by name.
    Revoke {
        /// Name of the token.
        name: String,
        /// SQLite database file.
        #[arg(long, env = "TRACKERR_DB", default_value = config::DEFAULT_DB)]
        db: PathBuf,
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
    /// SQLite database file (created, with its directory, and migrated).
    #[arg(long, env = "TRACKERR_DB", default_value = config::DEFAULT_DB)]
    db: PathBuf,
    /// Address to listen on; port 0 picks a free port.
    #[arg(long, env = "TRACKERR_BIND", default_value = config::DEFAULT_BIND)]
    bind: String,
    /// Number of job workers [default: the number of cores].
    #[arg(long, env = "TRACKERR_WORKERS", value_parser = clap::value_parser!(u64).range(1..=1024))]
    workers: Option<u64>,
    /// Directory of the built web client, served at `/`.
    #[arg(long, env = "TRACKERR_WEB_DIR", default_value = config::DEFAULT_WEB_DIR)]
    web_dir: PathBuf,
    /// Job queue bounds and compute budget (docs/reliability.md, "Job queue bounds").
    #[command(flatten)]
    job_limits: JobLimitArgs,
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

#[derive(Debug, Args)]
struct PivotArgs {
    /// The session file.
    file: PathBuf,
    /// Its format (json, csv-long, csv-wide, csv-poses, c3d, n3d); guessed from the extension when absent.
    #[arg(long)]
    format: Option<String>,
    /// Tool JSON, needed for marker sessions.
    #[arg(long)]
    tool: Option<PathBuf>,
    /// Print the `pivot_calibration` job result as JSON.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Serve(args) => serve(args),
        Command::Pivot(args) => pivot(args),
        Command::Reproduce(args) => reproduce(args),
        Command::Token(command) => token(command),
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
    let mut config = Config::new(args.db);
    config.bind = args.bind;
    config.web_dir = args.web_dir;
    if let Some(workers) = args.workers {
        config.workers = workers as usize;
    }
    args.job_limits.apply(&mut config);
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
        println!("listening on http://{}", app.local_addr());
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

fn pivot(args: PivotArgs) -> ExitCode {
    report(trackerr_server::cli::pivot::run(&args.file, args.format.as_deref(), args.tool.as_deref(), args.json))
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
    report(run(&db, action))
}
