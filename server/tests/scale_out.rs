//! Two real `trackerr serve` processes on one PostgreSQL database (README,
//! "Scale out"; docs/design.md, "Storage"): jobs run exactly once across
//! them, a `kill -9` is survived by lease expiry with the same result, an
//! activation through one is served by the other within the cache bound,
//! concurrent activations number the versions without gap, a live lease is
//! never reaped, and `--role` splits the API from the workers.
//!
//! Each test takes a fresh database of the test cluster
//! (`TRACKERR_TEST_POSTGRES_URL`, started by `scripts/test`); without one
//! they are skipped, unless `TRACKERR_REQUIRE_POSTGRES=1` (CI).

use serde_json::{Value, json};
use sqlx::{Connection, PgConnection, Row};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};
use trackerr_server::store::postgres::testing::{TestDb, fresh};

mod common;

/// One `trackerr serve` process.
struct Instance {
    child: Child,
    base: String,
    client: reqwest::Client,
}

impl Instance {
    /// Starts `trackerr serve` on `db` with `args` and waits for its address.
    fn start(db: &TestDb, args: &[&str]) -> Self {
        Self::ready(Self::spawn(db, args))
    }

    /// Starts `trackerr serve` on `db` with `args`.
    fn spawn(db: &TestDb, args: &[&str]) -> Child {
        let mut all =
            vec!["--bind", "127.0.0.1:0", "--db", &db.url, "--max-jobs", "1000", "--max-jobs-per-caller", "1000"];
        all.extend_from_slice(args);
        common::spawn_serve(&all, "warn", Stdio::inherit())
    }

    /// The instance of `child` once it listens (its schema migrated, its builtin tools stored).
    fn ready(mut child: Child) -> Self {
        let base = common::listening(&mut child);
        Self { child, base, client: reqwest::Client::new() }
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn get(&self, path: &str) -> reqwest::Response {
        self.client.get(self.url(path)).send().await.expect("GET")
    }

    async fn get_json(&self, path: &str) -> Value {
        let r = self.get(path).await;
        assert_eq!(r.status(), 200, "GET {path}");
        r.json().await.expect("JSON")
    }

    async fn send_json(&self, method: reqwest::Method, path: &str, body: &Value, status: u16) -> Value {
        let r = self.client.request(method.clone(), self.url(path)).json(body).send().await.expect("request");
        let got = r.status().as_u16();
        let text = r.text().await.unwrap_or_default();
        assert_eq!(got, status, "{method} {path}: {text}");
        serde_json::from_str(&text).unwrap_or(Value::Null)
    }

    async fn post(&self, path: &str, body: &Value, status: u16) -> Value {
        self.send_json(reqwest::Method::POST, path, body, status).await
    }

    /// Submits a job; its id.
    async fn submit(&self, kind: &str, params: Value) -> i64 {
        let job = self.post("/api/v1/jobs", &json!({"kind": kind, "params": params}), 202).await;
        job["id"].as_i64().expect("job id")
    }

    /// Runs of `kind` this process finished (`trackerr_job_duration_seconds_count`).
    async fn runs(&self, kind: &str) -> u64 {
        let text = self.get("/metrics").await.text().await.unwrap();
        let prefix = format!("trackerr_job_duration_seconds_count{{kind=\"{kind}\"}} ");
        text.lines().find_map(|l| l.strip_prefix(&prefix)).map_or(0, |n| n.trim().parse().unwrap())
    }

    /// SIGKILL, no chance to release anything.
    fn kill_9(&mut self) {
        self.child.kill().expect("kill -9");
        self.child.wait().expect("reap");
    }
}

impl Drop for Instance {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A connection to the shared database, to count what the jobs stored.
async fn sql(db: &TestDb) -> PgConnection {
    PgConnection::connect(&db.url).await.expect("connect to the test database")
}

/// (status, attempts) of every job, by id.
async fn job_rows(conn: &mut PgConnection) -> Vec<(i64, String, i64)> {
    sqlx::query("SELECT id, status, attempts FROM jobs ORDER BY id")
        .fetch_all(conn)
        .await
        .unwrap()
        .iter()
        .map(|r| (r.get("id"), r.get("status"), r.get("attempts")))
        .collect()
}

/// Waits until job `id` is final on `via`; the job.
async fn wait_final(via: &Instance, id: i64, timeout: Duration) -> Value {
    let deadline = Instant::now() + timeout;
    loop {
        let job = via.get_json(&format!("/api/v1/jobs/{id}")).await;
        if ["succeeded", "failed", "cancelled"].contains(&job["status"].as_str().unwrap()) {
            return job;
        }
        assert!(Instant::now() < deadline, "job {id} not final after {timeout:?}: {job}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Waits until job `id` runs with some progress.
async fn wait_running(via: &Instance, id: i64) {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let job = via.get_json(&format!("/api/v1/jobs/{id}")).await;
        if job["status"] == "running" && job["progress"].as_f64().unwrap() > 0.0 {
            return;
        }
        assert_ne!(job["status"], "succeeded", "the job ended before the test could interrupt it: {job}");
        assert!(Instant::now() < deadline, "job {id} never ran: {job}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Makes model `id` the active model of tracker `cam` through `via`.
async fn activate(via: &Instance, id: i64) {
    via.send_json(reqwest::Method::PUT, "/api/v1/trackers/cam/active-model", &json!({"model_id": id}), 200).await;
}

/// A Monte-Carlo job that runs for tens of seconds (its duration scales with `repeats`).
fn slow_params() -> Value {
    json!({"tool": "standard-pointer", "models": [{"builtin": "paper-table3"}], "n_poses": 100,
           "repeats": 600_000, "seed": 7})
}

/// A tiny synthetic session of tracker `t`: the job stores one session.
fn synth_params(seed: u64) -> Value {
    json!({"tracker": "t", "tool": "standard-pointer", "truth": {"builtin": "paper-table3"},
           "motion": {"kind": "pivot", "frames": 20, "frame_rate_hz": 30}, "seed": seed})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn two_hundred_jobs_across_two_instances_run_exactly_once() {
    let Some(db) = fresh().await else { return };
    // Both start at once on the empty database: migrations and the builtin
    // tools are written by whichever comes first, once.
    let (a, b) = (Instance::spawn(&db, &["--workers", "2"]), Instance::spawn(&db, &["--workers", "2"]));
    let (a, b) = (Instance::ready(a), Instance::ready(b));
    assert_eq!(b.get_json("/api/v1/tools/composite").await["name"], "composite");
    a.post("/api/v1/trackers", &json!({"name": "t"}), 201).await;

    let (a, b) = (std::sync::Arc::new(a), std::sync::Arc::new(b));
    // Sixteen clients, each submitting its share through both instances in turn.
    let mut clients = Vec::new();
    for c in 0..16u64 {
        let (a, b) = (a.clone(), b.clone());
        clients.push(tokio::spawn(async move {
            for k in (c..200).step_by(16) {
                let via = if k % 2 == 0 { &a } else { &b };
                via.submit("synthesize_session", synth_params(k)).await;
            }
        }));
    }
    for c in clients {
        c.await.unwrap();
    }
    let mut conn = sql(&db).await;
    let deadline = Instant::now() + Duration::from_secs(600);
    loop {
        let rows = job_rows(&mut conn).await;
        if rows.iter().all(|(_, status, _)| status == "succeeded") && rows.len() == 200 {
            break;
        }
        assert!(Instant::now() < deadline, "not all jobs finished: {:?}", rows.iter().filter(|r| r.1 != "succeeded"));
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let rows = job_rows(&mut conn).await;
    assert!(rows.iter().all(|(_, _, attempts)| *attempts == 1), "each job claimed once: {rows:?}");
    // What they stored: one session each, no more.
    let sessions: i64 = sqlx::query_scalar("SELECT count(*) FROM sessions").fetch_one(&mut conn).await.unwrap();
    assert_eq!(sessions, 200);
    let outputs: i64 = sqlx::query_scalar("SELECT count(DISTINCT job_id) FROM job_outputs WHERE what = 'session'")
        .fetch_one(&mut conn)
        .await
        .unwrap();
    assert_eq!(outputs, 200);
    let (ran_a, ran_b) = (a.runs("synthesize_session").await, b.runs("synthesize_session").await);
    eprintln!("instance A ran {ran_a} jobs, instance B {ran_b}");
    assert_eq!(ran_a + ran_b, 200, "each job ran once in one of the two processes");
    assert!(ran_a > 0 && ran_b > 0, "both instances ran jobs: {ran_a} and {ran_b}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_killed_instance_s_job_is_taken_over_after_its_lease_and_live_leases_are_kept() {
    let Some(db) = fresh().await else { return };
    let mut conn = sql(&db).await;
    let mut a = Instance::start(&db, &["--workers", "1"]);
    let job = a.submit("simulate_calibration", slow_params()).await;
    wait_running(&a, job).await;

    // B starts while A holds the lease: B's start-up reaper pass (with its
    // dead-process check), its periodic pass and its idle worker's claims
    // must all leave the job to A.
    let b = Instance::start(&db, &["--workers", "2"]);
    let reference = b.submit("simulate_calibration", slow_params()).await;
    let watch_until = Instant::now() + trackerr_server::jobs::queue::REAP_EVERY + Duration::from_secs(1);
    while Instant::now() < watch_until {
        let (status, attempts): (String, i64) = sqlx::query_as("SELECT status, attempts FROM jobs WHERE id = $1")
            .bind(job)
            .fetch_one(&mut conn)
            .await
            .unwrap();
        assert_eq!((status.as_str(), attempts), ("running", 1), "the job stays with A while A's lease is live");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    // kill -9 A mid-run: the job keeps A's lease until it expires, then B takes it.
    let lease_end: String = sqlx::query_scalar(
        "SELECT to_char(lease_expires_at AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS') FROM jobs WHERE id = $1",
    )
    .bind(job)
    .fetch_one(&mut conn)
    .await
    .unwrap();
    a.kill_9();
    let killed = Instant::now();
    let taken_over = loop {
        let (attempts, started_after_lease): (i64, Option<bool>) =
            sqlx::query_as("SELECT attempts, started_at >= $2::timestamp AT TIME ZONE 'UTC' FROM jobs WHERE id = $1")
                .bind(job)
                .bind(&lease_end)
                .fetch_one(&mut conn)
                .await
                .unwrap();
        if attempts == 2 {
            assert_eq!(started_after_lease, Some(true), "taken over only after the lease ({lease_end}) expired");
            break killed.elapsed();
        }
        assert!(killed.elapsed() < Duration::from_secs(120), "never taken over");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    eprintln!("taken over {taken_over:?} after kill -9 (lease {:?})", trackerr_server::store::jobs::LEASE);

    let interrupted = wait_final(&b, job, Duration::from_secs(600)).await;
    let uninterrupted = wait_final(&b, reference, Duration::from_secs(600)).await;
    assert_eq!(
        (interrupted["status"].as_str(), uninterrupted["status"].as_str()),
        (Some("succeeded"), Some("succeeded"))
    );
    eprintln!("uninterrupted run: {} to {}", uninterrupted["started_at"], uninterrupted["finished_at"]);
    let r1 = b.get(&format!("/api/v1/jobs/{job}/result")).await.bytes().await.unwrap();
    let r2 = b.get(&format!("/api/v1/jobs/{reference}/result")).await.bytes().await.unwrap();
    assert!(r1 == r2, "the interrupted run's result equals the uninterrupted run's, byte for byte");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn an_activation_through_one_instance_is_served_by_the_other_within_the_bound() {
    let Some(db) = fresh().await else { return };
    let a = Instance::start(&db, &["--role", "api"]);
    let b = Instance::start(&db, &["--role", "api"]);
    a.post("/api/v1/trackers", &json!({"name": "cam"}), 201).await;
    let model = serde_json::from_str::<Value>(include_str!("../../reference/table3-model.json")).unwrap();
    let v1 = a.post("/api/v1/trackers/cam/models", &model, 201).await["id"].as_i64().unwrap();
    let v2 = a.post("/api/v1/trackers/cam/models", &model, 201).await["id"].as_i64().unwrap();
    activate(&a, v1).await;

    // A frame of the composite tool at its nominal marker positions.
    let tool = b.get_json("/api/v1/tools/composite").await;
    let markers: serde_json::Map<String, Value> = tool["markers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["id"].as_str().unwrap().into(), m["position"].clone()))
        .collect();
    let frame = json!({"tool": "composite", "markers": markers});
    let poll = |instance: &Instance| {
        let r = instance.client.get(instance.url("/api/v1/trackers/cam/model")).send();
        async move {
            let r = r.await.unwrap();
            let etag = r.headers()["etag"].to_str().unwrap().to_string();
            (etag, r.json::<Value>().await.unwrap()["id"].as_i64().unwrap())
        }
    };

    // The ETag of the poll is the same on every instance.
    let (tag_a, id_a) = poll(&a).await;
    let (tag_b, id_b) = poll(&b).await;
    assert_eq!((id_a, id_b), (v1, v1));
    assert_eq!(tag_a, tag_b, "one ETag for one model on every instance");
    let r = b.client.get(b.url("/api/v1/trackers/cam/model")).header("if-none-match", &tag_a).send().await.unwrap();
    assert_eq!(r.status(), 304);

    // B's caches are fresh (just read): only a notification can make B see
    // the change sooner than the one-second fallback.
    assert_eq!(b.post("/api/v1/trackers/cam/correct", &frame, 200).await["model_id"], v1);
    activate(&a, v2).await;
    let activated = Instant::now();
    let (mut polled, mut corrected) = (None, None);
    while polled.is_none() || corrected.is_none() {
        if polled.is_none() && poll(&b).await.1 == v2 {
            polled = Some(activated.elapsed());
        }
        if corrected.is_none() && b.post("/api/v1/trackers/cam/correct", &frame, 200).await["model_id"] == v2 {
            corrected = Some(activated.elapsed());
        }
        assert!(activated.elapsed() < Duration::from_secs(5), "B never served the new model");
    }
    let (polled, corrected) = (polled.unwrap(), corrected.unwrap());
    eprintln!("activation through A seen by B: model poll after {polled:?}, /correct after {corrected:?}");
    // The documented bound is 100 ms on a healthy database; a loaded CI
    // machine gets slack, but far less than the 1 s fallback.
    let bound = Duration::from_millis(500);
    assert!(polled < bound && corrected < bound, "seen after {polled:?} and {corrected:?}, bound {bound:?}");
    let (tag_a, _) = poll(&a).await;
    let (tag_b, _) = poll(&b).await;
    assert_eq!(tag_a, tag_b);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_activating_fits_on_two_instances_number_versions_without_gap() {
    let Some(db) = fresh().await else { return };
    let a = Instance::start(&db, &["--workers", "2"]);
    let b = Instance::start(&db, &["--workers", "2"]);
    a.post("/api/v1/trackers", &json!({"name": "t"}), 201).await;
    let pointer = a.submit("synthesize_session", json!({"tracker": "t", "tool": "standard-pointer",
        "truth": {"builtin": "paper-table3"}, "motion": {"kind": "pivot", "frames": 1000, "frame_rate_hz": 30}, "seed": 1})).await;
    let composite = a.submit("synthesize_session", json!({"tracker": "t", "tool": "composite",
        "truth": {"builtin": "paper-table3"}, "motion": {"kind": "pivot", "frames": 1000, "frame_rate_hz": 30}, "seed": 2})).await;
    let mut sessions = Vec::new();
    for id in [pointer, composite] {
        assert_eq!(wait_final(&a, id, Duration::from_secs(300)).await["status"], "succeeded");
        sessions.push(a.get_json(&format!("/api/v1/jobs/{id}/result")).await["session"].as_i64().unwrap());
    }
    let fit =
        json!({"tracker": "t", "random_session": sessions[0], "systematic_session": sessions[1], "activate": true});
    let n = 8;
    let mut ids = Vec::new();
    for k in 0..n {
        let via = if k % 2 == 0 { &a } else { &b };
        ids.push(via.submit("fit_error_model", fit.clone()).await);
    }
    let mut versions = Vec::new();
    for id in ids {
        let job = wait_final(&b, id, Duration::from_secs(600)).await;
        assert_eq!(job["status"], "succeeded", "{job}");
        let result = b.get_json(&format!("/api/v1/jobs/{id}/result")).await;
        assert_eq!(result["activated"], true);
        versions.push(result["version"].as_i64().unwrap());
    }
    versions.sort_unstable();
    assert_eq!(versions, (1..=n).collect::<Vec<_>>(), "versions 1..{n}, no gap, no duplicate");
    let stored = b.get_json("/api/v1/trackers/t/models").await;
    let stored = stored.as_array().unwrap();
    assert_eq!(stored.len(), n as usize);
    // Each fit inserts and activates in one transaction under the tracker's
    // lock, so the last to commit, which is active, holds the highest version.
    let active = b.get_json("/api/v1/trackers/t").await["active_model_id"].as_i64().unwrap();
    let newest = stored.iter().max_by_key(|m| m["version"].as_i64().unwrap()).unwrap();
    assert_eq!(newest["id"], active, "the active model is the last version");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn roles_split_the_api_from_the_workers() {
    let Some(db) = fresh().await else { return };
    let api = Instance::start(&db, &["--role", "api"]);
    let health = api.get_json("/healthz").await;
    assert_eq!((health["backend"].as_str(), health["role"].as_str()), (Some("postgres"), Some("api")));
    api.post("/api/v1/trackers", &json!({"name": "t"}), 201).await;

    // No worker anywhere: the job stays queued.
    let job = api.submit("synthesize_session", synth_params(1)).await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert_eq!(api.get_json(&format!("/api/v1/jobs/{job}")).await["status"], "queued", "an api instance runs no jobs");

    // A worker instance runs it, and serves only /healthz and /metrics.
    let worker = Instance::start(&db, &["--role", "worker", "--workers", "1"]);
    let health = worker.get_json("/healthz").await;
    assert_eq!(health["role"], "worker");
    assert_eq!(worker.get("/metrics").await.status(), 200);
    for path in ["/api/v1/jobs", "/api/v1/openapi.json", "/", "/docs"] {
        let r = worker.get(path).await;
        assert_eq!(r.status(), 404, "{path}");
        let p: Value = r.json().await.unwrap();
        assert!(p["detail"].as_str().unwrap().contains("--role worker"), "{p}");
    }
    assert_eq!(wait_final(&api, job, Duration::from_secs(120)).await["status"], "succeeded");
    assert_eq!(worker.runs("synthesize_session").await, 1);

    // A cancel through the api instance reaches the job on the worker instance within a second.
    let long = api.submit("simulate_calibration", slow_params()).await;
    wait_running(&api, long).await;
    let asked = Instant::now();
    let r = api.client.post(api.url(&format!("/api/v1/jobs/{long}/cancel"))).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let job = wait_final(&api, long, Duration::from_secs(30)).await;
    let took = asked.elapsed();
    assert_eq!(job["status"], "cancelled");
    eprintln!("cancel through the api instance ended the job on the worker after {took:?}");
    assert!(took < Duration::from_secs(2), "cancel reached the worker after {took:?} (1 s heartbeat + slack)");
}
