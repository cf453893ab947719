//! Bearer tokens, scopes and request limits (docs/reliability.md) over real HTTP.

use reqwest::Method;
use serde_json::{Value, json};
use std::time::Duration;
use trackerr_server::http::auth::CACHE_TTL;
use trackerr_tests::{TestApp, expect_problem, small_job, spawn_app};

/// Longer than the token cache: a token change is visible after this.
fn after_cache() -> Duration {
    CACHE_TTL + Duration::from_millis(300)
}

fn predict_body() -> Value {
    json!({"tool": "composite", "model": {"builtin": "paper-table3"},
           "pose": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "translation": [0, 0, -2200]}})
}

async fn status(app: &TestApp, method: Method, path: &str, token: &str, body: Option<&Value>) -> u16 {
    let mut request = app.authed(method, path, token);
    if let Some(body) = body {
        request = request.json(body);
    }
    request.send().await.expect("request").status().as_u16()
}

async fn expect_401(response: reqwest::Response) {
    let challenge = response.headers().get("www-authenticate").and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
    assert!(challenge.starts_with("Bearer"), "WWW-Authenticate {challenge:?}");
    expect_problem(response, 401).await;
}

#[tokio::test]
async fn without_tokens_the_api_is_open_and_with_one_it_needs_it() {
    let app = spawn_app().await;
    assert_eq!(app.get("/api/v1/trackers").await.status(), 200);
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": "open"})).await.status(), 201);

    let admin = app.create_token("admin", "ops").await;
    tokio::time::sleep(after_cache()).await;
    expect_401(app.get("/api/v1/trackers").await).await;
    expect_401(app.authed(Method::GET, "/api/v1/trackers", "trk_0000").send().await.unwrap()).await;
    let wrong_scheme = app.client.get(app.url("/api/v1/trackers")).header("authorization", format!("Basic {admin}"));
    expect_401(wrong_scheme.send().await.unwrap()).await;
    expect_401(app.get("/api/v1/no-such-route").await).await;
    assert_eq!(status(&app, Method::GET, "/api/v1/trackers", &admin, None).await, 200);

    // Open: health, spec, interactive docs, metrics and the web client.
    assert_eq!(app.get("/healthz").await.status(), 200);
    assert_eq!(app.get("/api/v1/openapi.json").await.status(), 200);
    assert_eq!(app.get("/docs/").await.status(), 200);
    assert_eq!(app.get("/metrics").await.status(), 200);
    assert_ne!(app.get("/").await.status(), 401);
}

trackerr_tests::on_each_backend!(scopes => scopes_on);

async fn scopes_on(app: TestApp) {
    let admin = app.create_token("admin", "ops").await;
    let lab = app.create_token("lab", "lab-1").await;
    let reader = app.create_token("reader", "nav").await;

    // reader: reads and the real-time services only.
    assert_eq!(status(&app, Method::GET, "/api/v1/tools", &reader, None).await, 200);
    assert_eq!(status(&app, Method::POST, "/api/v1/predict", &reader, Some(&predict_body())).await, 200);
    let refused = app.authed(Method::POST, "/api/v1/trackers", &reader).json(&json!({"name": "cam"})).send().await;
    let problem = expect_problem(refused.unwrap(), 403).await;
    assert!(problem["detail"].as_str().unwrap().contains("lab"), "{problem}");
    assert_eq!(status(&app, Method::POST, "/api/v1/jobs", &reader, Some(&small_job())).await, 403);

    // lab: writes (trackers, jobs, cancel) but not deletions.
    assert_eq!(status(&app, Method::POST, "/api/v1/trackers", &lab, Some(&json!({"name": "cam"}))).await, 201);
    // The tracker exists, so correct reaches the handler (422/404 are its own answers, not auth).
    let correct = json!({"tool": "composite", "markers": {}});
    let s = status(&app, Method::POST, "/api/v1/trackers/cam/correct", &reader, Some(&correct)).await;
    assert!(![401, 403].contains(&s), "reader may correct: {s}");
    let job = app.authed(Method::POST, "/api/v1/jobs", &lab).json(&small_job()).send().await.unwrap();
    assert_eq!(job.status(), 202);
    let job: Value = job.json().await.unwrap();
    let cancel = format!("/api/v1/jobs/{}/cancel", job["id"]);
    assert_eq!(status(&app, Method::POST, &cancel, &lab, None).await, 200, "lab may cancel");
    assert_eq!(status(&app, Method::DELETE, "/api/v1/sessions/999", &lab, None).await, 403);

    // admin: everything (an unknown session is the handler's 404).
    assert_eq!(status(&app, Method::DELETE, "/api/v1/sessions/999", &admin, None).await, 404);
    assert_eq!(status(&app, Method::POST, "/api/v1/trackers", &admin, Some(&json!({"name": "cam2"}))).await, 201);
}

#[tokio::test]
async fn revocation_takes_effect_within_the_cache_window_and_use_is_recorded() {
    let app = spawn_app().await;
    let keep = app.create_token("admin", "keep").await;
    let gone = app.create_token("lab", "gone").await;
    assert_eq!(status(&app, Method::GET, "/api/v1/trackers", &gone, None).await, 200);
    app.revoke_token("gone").await;
    tokio::time::sleep(after_cache()).await;
    expect_401(app.authed(Method::GET, "/api/v1/trackers", &gone).send().await.unwrap()).await;
    assert_eq!(status(&app, Method::GET, "/api/v1/trackers", &keep, None).await, 200);

    // Use is recorded in the background.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let listed = app.store.tokens().await.unwrap();
    let gone = listed.iter().find(|t| t.name == "gone").unwrap();
    assert!(gone.revoked_at.is_some() && gone.last_used_at.is_some(), "{gone:?}");

    // Revoking the last token opens the API again.
    app.revoke_token("keep").await;
    tokio::time::sleep(after_cache()).await;
    assert_eq!(app.get("/api/v1/trackers").await.status(), 200);
}

#[tokio::test]
async fn existing_body_and_job_limits_answer_problems() {
    // Per-route limits: 1 MiB outside uploads → 413; job bounds → 422 (load
    // shedding and the timeout are tested in server/src/http/limits.rs).
    let app = spawn_app().await;
    let big = json!({"name": "x", "notes": "a".repeat(1_100_000)});
    expect_problem(app.post_json("/api/v1/trackers", &big).await, 413).await;
    let mut job = small_job();
    job["params"]["repeats"] = json!(1_000_001);
    expect_problem(app.post_json("/api/v1/jobs", &job).await, 422).await;
}
