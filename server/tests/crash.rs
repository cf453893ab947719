//! A `kill -9` of the real server loses no job: a restarted server on the same
//! database re-runs the interrupted job and the queued one, and their results
//! are byte for byte those of an uninterrupted run on a fresh database.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A running `trackerr serve`.
struct Server {
    child: Child,
    addr: String,
}

impl Server {
    fn start(db: &Path, workers: u32) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_trackerr"))
            .args(["serve", "--bind", "127.0.0.1:0", "--workers", &workers.to_string(), "--db"])
            .arg(db)
            .env_remove("TRACKERR_DB")
            .env_remove("TRACKERR_BIND")
            .env_remove("TRACKERR_WORKERS")
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start trackerr");
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        stdout.read_line(&mut line).expect("read stdout");
        let addr = line.trim().strip_prefix("listening on http://").unwrap_or_else(|| panic!("{line:?}")).to_string();
        Self { child, addr }
    }

    /// One HTTP/1.1 request; (status, body).
    fn request(&self, method: &str, path: &str, body: Option<&serde_json::Value>) -> (u16, String) {
        let mut stream = TcpStream::connect(&self.addr).expect("connect");
        stream.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        let body = body.map(|b| b.to_string()).unwrap_or_default();
        write!(
            stream,
            "{method} {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\nContent-Type: application/json\r\n\
             Content-Length: {}\r\n\r\n{body}",
            self.addr,
            body.len()
        )
        .unwrap();
        let mut response = String::new();
        stream.read_to_string(&mut response).expect("read response");
        let (head, body) = response.split_once("\r\n\r\n").expect("headers end");
        let status = head.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("status code");
        (status, body.to_string())
    }

    fn json(&self, method: &str, path: &str, body: Option<&serde_json::Value>) -> (u16, serde_json::Value) {
        let (status, text) = self.request(method, path, body);
        (status, serde_json::from_str(&text).unwrap_or_else(|e| panic!("{method} {path}: {e}: {text:?}")))
    }

    fn job(&self, id: i64) -> serde_json::Value {
        self.json("GET", &format!("/api/v1/jobs/{id}"), None).1
    }

    fn wait_succeeded(&self, id: i64, timeout: Duration) -> serde_json::Value {
        let start = Instant::now();
        loop {
            let job = self.job(id);
            match job["status"].as_str().unwrap() {
                "succeeded" => return job,
                "failed" | "cancelled" => panic!("job {id} ended as {job}"),
                _ => {}
            }
            assert!(start.elapsed() < timeout, "job {id} not done after {timeout:?}: {job}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn kill9(mut self) {
        let status = Command::new("kill").args(["-9", &self.child.id().to_string()]).status().expect("run kill");
        assert!(status.success());
        self.child.wait().expect("reap the killed server");
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The two jobs: a long calibration Monte-Carlo, and a synthesized session
/// (which creates a row outside the job) queued behind it.
fn jobs() -> [(&'static str, serde_json::Value); 2] {
    let models = serde_json::json!([
        {"builtin": "paper-table3"},
        {"inline": {"systematic": null, "random": {"kind": "normal",
            "covariance": [[0.000576, 0, 0], [0, 0.000529, 0], [0, 0, 0.006561]]}}, "label": "model 3"}
    ]);
    [
        (
            "simulate_calibration",
            serde_json::json!({"tool": "standard-pointer", "models": models, "n_poses": 100, "repeats": 40000, "seed": 7}),
        ),
        (
            "synthesize_session",
            serde_json::json!({"tracker": "crash-1", "tool": "composite", "truth": {"builtin": "paper-table3"},
                "motion": {"kind": "pivot", "frames": 2000}, "seed": 9}),
        ),
    ]
}

fn submit_all(server: &Server) -> Vec<i64> {
    let (status, _) = server.json("POST", "/api/v1/trackers", Some(&serde_json::json!({"name": "crash-1"})));
    assert_eq!(status, 201);
    jobs()
        .into_iter()
        .map(|(kind, params)| {
            let (status, job) =
                server.json("POST", "/api/v1/jobs", Some(&serde_json::json!({"kind": kind, "params": params})));
            assert_eq!(status, 202, "{job}");
            job["id"].as_i64().unwrap()
        })
        .collect()
}

fn result(server: &Server, id: i64) -> String {
    let (status, body) = server.request("GET", &format!("/api/v1/jobs/{id}/result"), None);
    assert_eq!(status, 200, "{body}");
    body
}

#[test]
fn kill_9_loses_no_job_and_the_rerun_gives_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let timeout = Duration::from_secs(600);

    // Uninterrupted reference run.
    let fresh = Server::start(&dir.path().join("fresh.db"), 1);
    let ids = submit_all(&fresh);
    let started = Instant::now();
    let expected: Vec<String> = ids
        .iter()
        .map(|&id| {
            fresh.wait_succeeded(id, timeout);
            result(&fresh, id)
        })
        .collect();
    let uninterrupted = started.elapsed();
    eprintln!("uninterrupted run of both jobs: {uninterrupted:?}");
    drop(fresh);

    // Interrupted run: kill -9 while the first job runs (the second is queued).
    let db = dir.path().join("crash.db");
    let server = Server::start(&db, 1);
    let crash_ids = submit_all(&server);
    assert_eq!(crash_ids, ids);
    let start = Instant::now();
    loop {
        let job = server.job(ids[0]);
        if job["status"] == "running" && job["progress"].as_f64().unwrap() > 0.1 {
            break;
        }
        let status = job["status"].as_str().unwrap();
        assert!(
            ["queued", "running"].contains(&status),
            "the job must still run when killed (uninterrupted: {uninterrupted:?}): {job}"
        );
        assert!(start.elapsed() < timeout, "{job}");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(server.job(ids[1])["status"], "queued");
    server.kill9();

    let restarted = Server::start(&db, 1);
    let before = Instant::now();
    let first = restarted.wait_succeeded(ids[0], timeout);
    eprintln!("interrupted job re-run and finished {:?} after the restart", before.elapsed());
    restarted.wait_succeeded(ids[1], timeout);
    let got: Vec<String> = ids.iter().map(|&id| result(&restarted, id)).collect();
    assert_eq!(got[0], expected[0], "the re-run calibration gives the same bytes");
    assert_eq!(got[1], expected[1], "the queued synthesis gives the same bytes");
    let (_, session) = restarted.json("GET", "/api/v1/sessions/1", None);
    assert_eq!(session["frames"], 2000);
    let (_, sessions) = restarted.json("GET", "/api/v1/trackers/crash-1/sessions", None);
    assert_eq!(sessions.as_array().map(Vec::len), Some(1), "one session: {sessions}");
    assert!(first["progress"] == 1.0);
    let (status, metrics) = restarted.request("GET", "/metrics", None);
    assert_eq!(status, 200);
    assert!(metrics.contains("trackerr_jobs{kind=\"simulate_calibration\",status=\"succeeded\"} 1"), "{metrics}");
}

/// SIGTERM while a long job runs: the server stops promptly (exit 0) and the
/// job is back in the queue (not left running), so the next start runs it.
#[test]
fn sigterm_returns_the_running_job_to_the_queue() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("term.db");
    let mut server = Server::start(&db, 1);
    let ids = submit_all(&server);
    let start = Instant::now();
    while server.job(ids[0])["status"] != "running" {
        assert!(start.elapsed() < Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    let status = Command::new("kill").args(["-TERM", &server.child.id().to_string()]).status().unwrap();
    assert!(status.success());
    let asked = Instant::now();
    let exit = loop {
        if let Some(exit) = server.child.try_wait().unwrap() {
            break exit;
        }
        assert!(asked.elapsed() < Duration::from_secs(15), "no prompt exit after SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(exit.success(), "{exit:?}");
    eprintln!("exited {:?} after SIGTERM", asked.elapsed());

    let runtime = tokio::runtime::Runtime::new().unwrap();
    let (first, second) = runtime.block_on(async {
        let pool = trackerr_server::store::connect(&db).await.unwrap();
        let first = trackerr_server::store::jobs::get(&pool, ids[0]).await.unwrap().unwrap();
        let second = trackerr_server::store::jobs::get(&pool, ids[1]).await.unwrap().unwrap();
        pool.close().await;
        (first, second)
    });
    assert!(["queued", "succeeded"].contains(&first.status.as_str()), "{first:?}");
    assert!(first.lease_owner.is_none(), "{first:?}");
    assert_eq!(second.status, "queued");

    let restarted = Server::start(&db, 1);
    for id in ids {
        restarted.wait_succeeded(id, Duration::from_secs(600));
    }
}
