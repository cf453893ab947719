//! Helpers of the end-to-end tests: a real server on `127.0.0.1:0` with a
//! fresh database in a temporary directory, reached over real HTTP.

use serde_json::Value;
use std::path::{Path, PathBuf};
use tempfile::TempDir;
use trackerr_server::app::Application;
use trackerr_server::config::Config;

/// A running server. Dropping it removes its temporary directory; the server
/// task ends with the test's runtime.
pub struct TestApp {
    /// Base URL, e.g. `http://127.0.0.1:40123` (no trailing slash).
    pub address: String,
    /// A client for the server.
    pub client: reqwest::Client,
    /// The temporary directory holding the database (kept alive by this guard).
    pub dir: TempDir,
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

    /// Creates an API token in this server's database through
    /// `trackerr_server::services::tokens` and returns it. Running servers see it
    /// within `trackerr_server::http::auth::CACHE_TTL`.
    pub async fn create_token(&self, scope: &str, name: &str) -> String {
        let scope = trackerr_server::store::tokens::Scope::parse(scope).expect("a known scope");
        let db = trackerr_server::store::connect(&self.db_path()).await.expect("the database opens");
        let token = trackerr_server::services::tokens::create(&db, name, scope).await.expect("the token is created");
        db.close().await;
        token
    }

    /// Revokes the token named `name` in this server's database.
    pub async fn revoke_token(&self, name: &str) {
        let db = trackerr_server::store::connect(&self.db_path()).await.expect("the database opens");
        db.revoke_token(name).await.expect("the token is revoked");
        db.close().await;
    }

    /// The database file of this server.
    pub fn db_path(&self) -> PathBuf {
        self.dir.path().join("trackerr.db")
    }
}

/// Starts a server with the default configuration, a fresh database and no web client.
pub async fn spawn_app() -> TestApp {
    spawn_app_with(|_| {}).await
}

/// Starts a server like [`spawn_app`] after `configure` adjusted its configuration.
pub async fn spawn_app_with(configure: impl FnOnce(&mut Config)) -> TestApp {
    let dir = tempfile::tempdir().expect("temporary directory");
    let mut config = Config::for_tests(dir.path().join("trackerr.db"));
    config.workers = 2;
    configure(&mut config);
    let app = Application::build(config).await.expect("the application builds");
    let address = format!("http://{}", app.local_addr());
    tokio::spawn(app.run_until_stopped(std::future::pending()));
    TestApp { address, client: reqwest::Client::new(), dir }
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
