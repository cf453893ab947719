//! Job queue bounds (docs/reliability.md, "Job queue bounds") over real HTTP:
//! per-token and server-wide caps on queued + running jobs (429 with
//! `Retry-After`), the compute budget at submission (422 naming the params
//! that drive the cost), the wall-clock limit of a running job, and job event
//! streams that end once their token is revoked. Small caps and limits are
//! set in each test's configuration, so every test takes seconds.

use reqwest::Method;
use serde_json::{Value, json};
use std::time::{Duration, Instant};
use trackerr_server::http::auth::CACHE_TTL;
use trackerr_tests::{TestApp, error_fields, expect_problem, long_job, small_job, spawn_app, spawn_app_with};

/// `POST /jobs` with `token` (none: anonymous); the response.
async fn post_job(app: &TestApp, token: Option<&str>, job: &Value) -> reqwest::Response {
    let request = match token {
        Some(t) => app.authed(Method::POST, "/api/v1/jobs", t),
        None => app.client.post(app.url("/api/v1/jobs")),
    };
    request.json(job).send().await.expect("POST /jobs")
}

/// `POST /jobs` expecting 202; the job id.
async fn queued(app: &TestApp, token: Option<&str>, job: &Value) -> i64 {
    let r = post_job(app, token, job).await;
    let status = r.status().as_u16();
    let body: Value = r.json().await.unwrap();
    assert_eq!(status, 202, "{body}");
    body["id"].as_i64().unwrap()
}

/// `POST /jobs` expecting 429 problem+json with a positive `Retry-After`; its detail.
async fn queue_full(app: &TestApp, token: Option<&str>, job: &Value) -> String {
    let r = post_job(app, token, job).await;
    let retry = r.headers().get("retry-after").and_then(|v| v.to_str().ok()).and_then(|v| v.parse::<u64>().ok());
    assert!(retry.is_some_and(|s| s > 0), "Retry-After {retry:?}");
    let problem = expect_problem(r, 429).await;
    problem["detail"].as_str().unwrap().to_string()
}

/// Cancels job `id` (a queued job is cancelled at once).
async fn cancel(app: &TestApp, token: Option<&str>, id: i64) -> Value {
    let path = format!("/api/v1/jobs/{id}/cancel");
    let request = match token {
        Some(t) => app.authed(Method::POST, &path, t),
        None => app.client.post(app.url(&path)),
    };
    let r = request.send().await.unwrap();
    assert_eq!(r.status(), 200);
    r.json().await.unwrap()
}

#[tokio::test]
async fn per_token_and_server_caps_answer_429_with_retry_after() {
    let app = spawn_app_with(|c| {
        c.workers = 1;
        c.max_jobs_per_caller = 2;
        c.max_jobs = 3;
    })
    .await;
    let a = app.create_token("lab", "lab-a").await;
    let b = app.create_token("lab", "lab-b").await;
    let c = app.create_token("lab", "lab-c").await;
    tokio::time::sleep(CACHE_TTL + Duration::from_millis(300)).await;

    // One worker: A's first job runs, every other one waits in the queue.
    let a1 = queued(&app, Some(&a), &long_job()).await;
    let a2 = queued(&app, Some(&a), &small_job()).await;
    let detail = queue_full(&app, Some(&a), &small_job()).await;
    assert!(detail.contains("2 queued or running") && detail.contains("--max-jobs-per-caller"), "{detail}");
    // Another token has its own count, up to the server's.
    let b1 = queued(&app, Some(&b), &small_job()).await;
    let detail = queue_full(&app, Some(&c), &small_job()).await;
    assert!(detail.contains("3 queued or running") && detail.contains("--max-jobs 3"), "{detail}");
    // Refused submissions stored nothing.
    let list: Value = app.authed(Method::GET, "/api/v1/jobs", &c).send().await.unwrap().json().await.unwrap();
    assert_eq!(list["jobs"].as_array().map(Vec::len), Some(3), "{list}");

    // A cancelled job frees its slot at once.
    assert_eq!(cancel(&app, Some(&a), a2).await["status"], "cancelled");
    let a3 = queued(&app, Some(&a), &small_job()).await;
    queue_full(&app, Some(&a), &small_job()).await;
    for id in [a1, a3, b1] {
        cancel(&app, Some(&a), id).await;
    }
    assert_eq!(app.wait_final(Some(&a), a1, Duration::from_secs(20)).await["status"], "cancelled");
    queued(&app, Some(&c), &small_job()).await;
}

#[tokio::test]
async fn anonymous_callers_of_an_open_server_share_one_count() {
    let mut app = spawn_app_with(|c| {
        c.workers = 1;
        c.max_jobs_per_caller = 2;
    })
    .await;
    let first = queued(&app, None, &long_job()).await;
    // Another client (its own connections) is the same anonymous caller.
    let first_client = std::mem::replace(&mut app.client, reqwest::Client::new());
    let second = queued(&app, None, &small_job()).await;
    let detail = queue_full(&app, None, &small_job()).await;
    assert!(detail.contains("--max-jobs-per-caller 2"), "{detail}");
    app.client = first_client;
    queue_full(&app, None, &small_job()).await;
    for id in [first, second] {
        cancel(&app, None, id).await;
    }
    // Until the running job has stopped (it would go on computing after the test).
    app.wait_final(None, first, Duration::from_secs(20)).await;
}

#[tokio::test]
async fn jobs_above_the_compute_budget_are_refused_naming_the_params() {
    let app = spawn_app().await;
    // repeats × n_poses = 1e6 × 5000 calibration poses: hours of computation, within every per-field bound.
    let mut big = small_job();
    big["params"]["repeats"] = json!(1_000_000);
    big["params"]["n_poses"] = json!(5000);
    let problem = expect_problem(post_job(&app, None, &big).await, 422).await;
    assert_eq!(error_fields(&problem), ["repeats", "n_poses"], "{problem}");
    let message = problem["errors"][0]["message"].as_str().unwrap();
    assert!(message.contains("--max-job-seconds") && message.contains("3600 s"), "{message}");
    let list: Value = app.get("/api/v1/jobs").await.json().await.unwrap();
    assert_eq!(list["jobs"].as_array().map(Vec::len), Some(0), "nothing queued: {list}");

    // A smaller budget refuses smaller jobs; the full reproduction names `quick`.
    let app = spawn_app_with(|c| c.max_job_seconds = 1).await;
    let reproduce = json!({"kind": "reproduce_paper", "params": {"quick": false}});
    let problem = expect_problem(post_job(&app, None, &reproduce).await, 422).await;
    assert_eq!(error_fields(&problem), ["quick"], "{problem}");
    let mut visible = big.clone();
    visible["params"]["repeats"] = json!(10_000);
    visible["params"]["n_poses"] = json!(100);
    assert_eq!(error_fields(&expect_problem(post_job(&app, None, &visible).await, 422).await), ["repeats", "n_poses"]);
    let id = queued(&app, None, &small_job()).await;
    assert_eq!(app.run_pending_jobs().await, 1);
    let job = app.job(id).await;
    assert_eq!(job["status"], "succeeded", "{job}");
}

#[tokio::test]
async fn a_job_past_its_time_limit_fails_and_frees_its_worker() {
    let limit = Duration::from_millis(800);
    let app = spawn_app_with(|c| {
        c.workers = 1;
        c.job_time_limit = limit;
    })
    .await;
    let start = Instant::now();
    let id = queued(&app, None, &long_job()).await;
    let job = app.wait_final(None, id, Duration::from_secs(20)).await;
    assert!(start.elapsed() >= limit);
    assert_eq!(job["status"], "failed", "{job}");
    let detail = job["error"]["detail"].as_str().unwrap_or_default();
    assert!(job["error"]["title"] == "time limit exceeded" && detail.contains("time limit of 0.8 s"), "{job}");
    assert!(detail.contains("--job-time-limit-seconds"), "{detail}");
    assert_eq!(app.get(&format!("/api/v1/jobs/{id}/result")).await.status(), 409);
    // The one worker takes the next job at once. (Whether that job then
    // finishes within 0.8 s depends on the other tests sharing the cores.)
    let next = queued(&app, None, &small_job()).await;
    let claimed = Instant::now();
    loop {
        let job: Value = app.get(&format!("/api/v1/jobs/{next}")).await.json().await.unwrap();
        if !job["started_at"].is_null() {
            break;
        }
        assert!(claimed.elapsed() < Duration::from_secs(5), "the worker did not take the next job: {job}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    app.wait_final(None, next, Duration::from_secs(20)).await;
}

/// Reads `response` (an event stream) until it ends, at most `timeout`;
/// the text received and whether it ended.
async fn read_until_end(response: &mut reqwest::Response, timeout: Duration) -> (String, bool) {
    let deadline = tokio::time::Instant::now() + timeout;
    let mut text = String::new();
    loop {
        match tokio::time::timeout_at(deadline, response.chunk()).await {
            Ok(Ok(Some(chunk))) => text.push_str(&String::from_utf8_lossy(&chunk)),
            Ok(Ok(None) | Err(_)) => return (text, true),
            Err(_) => return (text, false),
        }
    }
}

/// The most time an event stream may keep going after its token was
/// revoked: the token cache, one poll of the stream (200 ms), and margin.
fn revocation_bound() -> Duration {
    CACHE_TTL + Duration::from_millis(1200)
}

#[tokio::test]
async fn an_event_stream_ends_within_the_revocation_window() {
    let app = spawn_app_with(|c| c.workers = 1).await;
    let admin = app.create_token("admin", "keeper").await;
    let watcher = app.create_token("reader", "watcher").await;
    tokio::time::sleep(CACHE_TTL + Duration::from_millis(300)).await;
    let id = queued(&app, Some(&admin), &long_job()).await;

    let mut stream = app.authed(Method::GET, &format!("/api/v1/jobs/{id}/events"), &watcher).send().await.unwrap();
    assert_eq!(stream.status(), 200);
    let first = tokio::time::timeout(Duration::from_secs(5), stream.chunk()).await.expect("a first event").unwrap();
    assert!(String::from_utf8_lossy(&first.unwrap_or_default()).contains("event: progress"));
    // Still streaming while the token is valid.
    let (_, ended) = read_until_end(&mut stream, Duration::from_millis(1500)).await;
    assert!(!ended, "the stream ended before the revocation");

    app.revoke_token("watcher").await;
    let revoked = Instant::now();
    let (text, ended) = read_until_end(&mut stream, Duration::from_secs(10)).await;
    let took = revoked.elapsed();
    assert!(ended, "the stream went on for 10 s after its token was revoked");
    assert!(took <= revocation_bound(), "the stream ended {took:?} after the revocation");
    assert!(!text.contains("event: status"), "ended by the revocation, not by the job: {text}");
    // The job itself is untouched, and a new stream with the revoked token is refused.
    let job: Value =
        app.authed(Method::GET, &format!("/api/v1/jobs/{id}"), &admin).send().await.unwrap().json().await.unwrap();
    assert_eq!(job["status"], "running", "{job}");
    let again = app.authed(Method::GET, &format!("/api/v1/jobs/{id}/events"), &watcher).send().await.unwrap();
    assert_eq!(again.status(), 401);
    cancel(&app, Some(&admin), id).await;
    app.wait_final(Some(&admin), id, Duration::from_secs(20)).await;
}

#[tokio::test]
async fn an_anonymous_event_stream_ends_once_the_server_is_no_longer_open() {
    let app = spawn_app_with(|c| c.workers = 1).await;
    let id = queued(&app, None, &long_job()).await;
    let mut stream = app.get(&format!("/api/v1/jobs/{id}/events")).await;
    assert_eq!(stream.status(), 200);
    let (_, ended) = read_until_end(&mut stream, Duration::from_millis(800)).await;
    assert!(!ended, "the stream ended on its own");
    let admin = app.create_token("admin", "first").await;
    let created = Instant::now();
    let (_, ended) = read_until_end(&mut stream, Duration::from_secs(10)).await;
    assert!(ended && created.elapsed() <= revocation_bound(), "ended {ended} after {:?}", created.elapsed());
    cancel(&app, Some(&admin), id).await;
    app.wait_final(Some(&admin), id, Duration::from_secs(20)).await;
}
