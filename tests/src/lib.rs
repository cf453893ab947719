//! The harness of the end-to-end tests (the one test binary `tests/api`, a
//! module per area): a real server on `127.0.0.1:0` with a fresh database in a
//! temporary directory, reached over real HTTP, with a handle on the store it
//! uses, a deterministic drain of its job queue and a shutdown handle.
//!
//! A server starts without job workers: a test queues jobs over HTTP and runs
//! them with [`TestApp::run_pending_jobs`], one after the other, to their end.
//! A test of the workers themselves (progress, cancelling a running job, time
//! limits, caps counting running jobs) sets `workers` in its configuration and
//! follows the jobs over HTTP ([`TestApp::wait_final`]).

pub mod formats;

use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use tempfile::TempDir;
use tokio::sync::{oneshot, watch};
use tokio::task::JoinHandle;
use trackerr_server::app::{Application, SHUTDOWN_GRACE};
use trackerr_server::config::Config;
use trackerr_server::jobs::{SHUTDOWN_WAIT, queue::Instance, runner};
use trackerr_server::store::Db;
use trackerr_server::store::postgres::testing::TestDb;

/// A running server. [`TestApp::shutdown`] stops it and waits until it has
/// stopped; dropping it starts the same shutdown without waiting (and removes
/// its temporary directory).
pub struct TestApp {
    /// Base URL, e.g. `http://127.0.0.1:40123` (no trailing slash).
    pub address: String,
    /// A client for the server.
    pub client: reqwest::Client,
    /// The store the server uses (the same handle, not a second connection):
    /// for setting up what the API cannot, and for looking behind it.
    pub store: Db,
    /// The temporary directory holding the database unless the configuration
    /// moved it (kept alive by this guard).
    pub dir: TempDir,
    db_path: PathBuf,
    workers: usize,
    job_time_limit: Duration,
    job_owner: String,
    stopping: watch::Receiver<bool>,
    stop: oneshot::Sender<()>,
    server: JoinHandle<std::io::Result<()>>,
    /// The OpenIGTLink listener's address, when the configuration turned it on.
    pub igtl: Option<std::net::SocketAddr>,
    /// The PostgreSQL database of a [`spawn_postgres_app_with`] server, dropped last.
    postgres: Option<TestDb>,
}

impl TestApp {
    /// `address` + `path`, e.g. `app.url("/api/v1/tools")`.
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.address)
    }

    /// The server's `host:port`, e.g. `127.0.0.1:40123` (for raw TCP clients).
    pub fn socket_addr(&self) -> String {
        self.address.trim_start_matches("http://").to_string()
    }

    /// `GET path`.
    pub async fn get(&self, path: &str) -> reqwest::Response {
        self.client.get(self.url(path)).send().await.expect("GET request")
    }

    /// `POST path` with a JSON body.
    pub async fn post_json(&self, path: &str, body: &Value) -> reqwest::Response {
        self.client.post(self.url(path)).json(body).send().await.expect("POST request")
    }

    /// A request to `path` with `Authorization: Bearer token`.
    pub fn authed(&self, method: reqwest::Method, path: &str, token: &str) -> reqwest::RequestBuilder {
        self.client.request(method, self.url(path)).bearer_auth(token)
    }

    /// Creates an API token in the server's store through
    /// `trackerr_server::services::tokens` and returns it. The server sees it
    /// within `trackerr_server::http::auth::CACHE_TTL`.
    pub async fn create_token(&self, scope: &str, name: &str) -> String {
        let scope = trackerr_server::store::tokens::Scope::parse(scope).expect("a known scope");
        trackerr_server::services::tokens::create(&self.store, name, scope).await.expect("the token is created")
    }

    /// Revokes the token named `name` in the server's store.
    pub async fn revoke_token(&self, name: &str) {
        self.store.revoke_token(name).await.expect("the token is revoked");
    }

    /// The number of sessions of `tracker` (`GET /api/v1/trackers/{tracker}/sessions`).
    pub async fn session_count(&self, tracker: &str) -> usize {
        let list: Value = self.get(&format!("/api/v1/trackers/{tracker}/sessions")).await.json().await.unwrap();
        list.as_array().expect("a list of sessions").len()
    }

    /// The database file of this server.
    pub fn db_path(&self) -> &Path {
        &self.db_path
    }

    /// Runs the queued jobs, one after the other, each to its end (result,
    /// failure or cancellation stored), as a worker does
    /// (`trackerr_server::jobs::runner::try_execute`), until none is queued;
    /// returns how many ran. Only on a server without workers (the default),
    /// so that nothing else claims them.
    pub async fn run_pending_jobs(&self) -> usize {
        assert_eq!(self.workers, 0, "run_pending_jobs drains the queue of a server without workers");
        let mut ran = 0;
        while runner::try_execute(&self.store, &self.job_owner, self.job_time_limit, &self.stopping)
            .await
            .expect("the queue answers")
        {
            ran += 1;
        }
        ran
    }

    /// `GET /api/v1/jobs/{id}`, expecting 200; the job.
    pub async fn job(&self, id: i64) -> Value {
        let r = self.get(&format!("/api/v1/jobs/{id}")).await;
        assert_eq!(r.status(), 200, "GET job {id}");
        r.json().await.expect("a job")
    }

    /// `POST /api/v1/jobs` of `kind` with `params`, expecting 202 with its
    /// `Location`; the job, queued (or already running on a server with workers).
    pub async fn submit_job(&self, kind: &str, params: Value) -> Value {
        let r = self.post_json("/api/v1/jobs", &json!({"kind": kind, "params": params})).await;
        let status = r.status().as_u16();
        let location = r.headers().get("location").map(|v| v.to_str().unwrap().to_string());
        let job: Value = r.json().await.unwrap();
        assert_eq!(status, 202, "{job}");
        let id = job["id"].as_i64().unwrap();
        assert_eq!(location.as_deref(), Some(format!("/api/v1/jobs/{id}").as_str()));
        assert_eq!(job["kind"], kind);
        let expected: &[&str] = if self.workers == 0 { &["queued"] } else { &["queued", "running"] };
        assert!(expected.contains(&job["status"].as_str().unwrap()), "{job}");
        job
    }

    /// Submits a job, runs the queue ([`TestApp::run_pending_jobs`]) and
    /// expects the job to have succeeded with progress 1; the job and its result.
    pub async fn run_job(&self, kind: &str, params: Value) -> (Value, Value) {
        let id = self.submit_job(kind, params).await["id"].as_i64().unwrap();
        assert!(self.run_pending_jobs().await >= 1, "job {id} did not run");
        let done = self.job(id).await;
        assert_eq!(done["status"], "succeeded", "{done}");
        assert_eq!(done["progress"], 1.0);
        assert!(done["finished_at"].is_string(), "{done}");
        let r = self.get(&format!("/api/v1/jobs/{id}/result")).await;
        assert_eq!(r.status(), 200);
        (done, r.json().await.unwrap())
    }

    /// Polls job `id` (with `token`, if any) until it is final, at most
    /// `timeout`: for a server with workers.
    pub async fn wait_final(&self, token: Option<&str>, id: i64, timeout: Duration) -> Value {
        let start = Instant::now();
        let path = format!("/api/v1/jobs/{id}");
        loop {
            let request = match token {
                Some(t) => self.authed(reqwest::Method::GET, &path, t),
                None => self.client.get(self.url(&path)),
            };
            let job: Value = request.send().await.unwrap().json().await.unwrap();
            if ["succeeded", "failed", "cancelled"].contains(&job["status"].as_str().unwrap()) {
                return job;
            }
            assert!(start.elapsed() < timeout, "job {id} not final after {timeout:?}: {job}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Stops the server as `trackerr serve` stops on SIGTERM (no new
    /// connections, open requests finish, workers stop, the store is closed)
    /// and waits until it has.
    pub async fn shutdown(self) {
        let Self { client, stop, server, .. } = self;
        // The client's idle connections are closed by the server anyway.
        drop(client);
        let _ = stop.send(());
        let stopped = tokio::time::timeout(SHUTDOWN_GRACE + SHUTDOWN_WAIT + Duration::from_secs(5), server)
            .await
            .expect("the server stops in time");
        stopped.expect("the server task did not panic").expect("the server stopped without an I/O error");
    }
}

/// Starts a server with the default test configuration (no job workers), a
/// fresh database and no web client.
pub async fn spawn_app() -> TestApp {
    spawn_app_with(|_| {}).await
}

/// Starts a server like [`spawn_app`] after `configure` adjusted its configuration.
pub async fn spawn_app_with(configure: impl FnOnce(&mut Config)) -> TestApp {
    let dir = tempfile::tempdir().expect("temporary directory");
    let mut config = Config::for_tests(dir.path().join("trackerr.db"));
    config.workers = 0;
    configure(&mut config);
    let app = Application::build(config).await.expect("the application builds");
    let address = format!("http://{}", app.local_addr());
    let igtl = app.igtl().map(|(addr, _)| addr);
    let state = app.state();
    let (store, stopping) = (state.db.clone(), state.shutdown.clone());
    let (db_path, workers, job_time_limit) =
        (state.config.db_path.clone(), state.config.workers, state.config.job_time_limit);
    let (stop, stopped) = oneshot::channel::<()>();
    // Resolves on `shutdown` and when the `TestApp` is dropped.
    let server = tokio::spawn(app.run_until_stopped(async move {
        let _ = stopped.await;
    }));
    TestApp {
        address,
        client: reqwest::Client::new(),
        store,
        dir,
        db_path,
        workers,
        job_time_limit,
        job_owner: Instance::new().owner(0),
        stopping,
        stop,
        server,
        igtl,
        postgres: None,
    }
}

/// Starts a server like [`spawn_app_with`] (configured by `configure`) on a fresh database of the PostgreSQL
/// test cluster (`TRACKERR_TEST_POSTGRES_URL`, which `scripts/test` starts
/// with `scripts/postgres`); `None`, after printing why, when no cluster is
/// configured, and a panic instead when `TRACKERR_REQUIRE_POSTGRES=1`.
pub async fn spawn_postgres_app_with(configure: impl FnOnce(&mut Config)) -> Option<TestApp> {
    let db = trackerr_server::store::postgres::testing::fresh().await?;
    let url = db.url.clone();
    let mut app = spawn_app_with(move |config| {
        configure(config);
        config.db_path = url.into();
    })
    .await;
    app.postgres = Some(db);
    let health: Value = app.get("/healthz").await.json().await.expect("/healthz answers JSON");
    assert_eq!(health["backend"], "postgres", "the server under test runs on PostgreSQL: {health}");
    Some(app)
}

/// Two tests of one flow, `NAME::sqlite` and `NAME::postgres` (docs/design.md,
/// "Storage"): the async fn `BODY(app: TestApp)` against a server on a fresh
/// SQLite file ([`spawn_app_with`]) and on a fresh database of the PostgreSQL
/// test cluster ([`spawn_postgres_app_with`], skipped without one), both
/// configured by the optional closure.
///
/// `trackerr_tests::on_each_backend!(lab_flow => lab_flow_on);`
/// `trackerr_tests::on_each_backend!(events => events_on, |c| c.workers = 1);`
#[macro_export]
macro_rules! on_each_backend {
    ($name:ident => $body:ident) => {
        $crate::on_each_backend!($name => $body, |_| {});
    };
    ($name:ident => $body:ident, $configure:expr) => {
        mod $name {
            #[tokio::test]
            async fn sqlite() {
                super::$body($crate::spawn_app_with($configure).await).await;
            }

            #[tokio::test]
            async fn postgres() {
                if let Some(app) = $crate::spawn_postgres_app_with($configure).await {
                    super::$body(app).await;
                }
            }
        }
    };
}

/// The repository root (for `reference/` and `testdata/`).
pub fn repo_root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// A file of the repository parsed as JSON, e.g. `read_json("reference/bodies/composite.json")`.
pub fn read_json(relative: &str) -> Value {
    let path = repo_root().join(relative);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()))
}

/// The builtin composite tool (`reference/bodies/composite.json`).
pub fn composite() -> trackerr_core::tool::Tool {
    let spec: trackerr_api::tool::ToolSpec =
        serde_json::from_value(read_json("reference/bodies/composite.json")).unwrap();
    spec.to_core().unwrap()
}

/// An n3d file: header `<B h h I f>` in 256 bytes, then float32 x, y, z per
/// marker per frame (`None`: the marker not seen, the Optotrak's −3.697e28).
pub fn n3d(frames: &[Vec<Option<[f32; 3]>>], rate: f32) -> Vec<u8> {
    let markers = frames[0].len();
    let mut out = vec![0u8; 256];
    out[0] = 32;
    out[1..3].copy_from_slice(&(markers as i16).to_le_bytes());
    out[3..5].copy_from_slice(&3i16.to_le_bytes());
    out[5..9].copy_from_slice(&(frames.len() as u32).to_le_bytes());
    out[9..13].copy_from_slice(&rate.to_le_bytes());
    for f in frames {
        for p in f {
            for v in p.unwrap_or([-3.697e28; 3]) {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    out
}

/// A `simulate_calibration` job (`kind` and `params`) that runs for minutes:
/// a Monte-Carlo with many repeats, estimated well within the default compute budget.
pub fn long_job() -> Value {
    json!({"kind": "simulate_calibration", "params": {"tool": "standard-pointer",
           "models": [{"builtin": "paper-table3"}], "n_poses": 100, "repeats": 1_000_000, "seed": 3}})
}

/// A `simulate_calibration` job (`kind` and `params`) that runs in well under a second.
pub fn small_job() -> Value {
    json!({"kind": "simulate_calibration", "params": {"tool": "standard-pointer",
           "models": [{"builtin": "paper-table3"}], "n_poses": 20, "repeats": 16, "seed": 1}})
}

/// Asserts that `response` is a problem+json answer with `status`, and returns its body.
pub async fn expect_problem(response: reqwest::Response, status: u16) -> Value {
    assert_eq!(response.status().as_u16(), status, "unexpected status for {}", response.url());
    let content_type = response.headers().get("content-type").and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
    assert!(content_type.starts_with("application/problem+json"), "content type {content_type:?}");
    let body: Value = response.json().await.expect("problem body is JSON");
    assert_eq!(body["status"], status, "{body}");
    for field in ["type", "title", "detail"] {
        assert!(body[field].is_string(), "problem without {field}: {body}");
    }
    body
}

/// The `field`s of a problem's `errors`.
pub fn error_fields(problem: &Value) -> Vec<String> {
    problem["errors"]
        .as_array()
        .map(|errors| errors.iter().filter_map(|e| e["field"].as_str().map(str::to_string)).collect())
        .unwrap_or_default()
}
