//! A `kill -9` of the real server loses nothing it acknowledged. During jobs:
//! a restarted server on the same database re-runs the interrupted job and the
//! queued one, and their results are byte for byte those of an uninterrupted
//! run on a fresh database. During uploads: every session answered 201 is
//! there after the restart with exactly the frames sent, no session is partial,
//! and the database passes `PRAGMA integrity_check`.

use sha2::Digest;
use std::collections::{HashMap, HashSet};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use trackerr_api::session::FramesDocument;

/// A running `trackerr serve`.
struct Server {
    child: Child,
    addr: String,
}

impl Server {
    fn start(db: &Path, workers: u32) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_trackerr"))
            .args(["serve", "--create", "--bind", "127.0.0.1:0", "--workers", &workers.to_string(), "--db"])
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
        let addr = line.trim().strip_prefix("listening on http://").unwrap_or_else(|| {
            panic!("trackerr serve did not start (its error, e.g. a failed integrity check, is on stderr): {line:?}")
        });
        let addr = addr.to_string();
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
        // Streamed answers (the frames of a session) come chunked.
        let chunked = head.to_ascii_lowercase().contains("transfer-encoding: chunked");
        (status, if chunked { dechunk(body) } else { body.to_string() })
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
        self.child.kill().expect("SIGKILL the server"); // Child::kill is SIGKILL on Unix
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
        let first = pool.job(ids[0]).await.unwrap().unwrap();
        let second = pool.job(ids[1]).await.unwrap().unwrap();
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

/// The tracker the upload test stores its sessions under.
const UPLOAD_TRACKER: &str = "crash-uploads";
/// The marker positions of the canonical `standard-pointer` (reference/bodies/), mm.
const POINTER: [[f64; 3]; 6] = [
    [-30.0, 40.0, 0.0],
    [30.0, 40.0, 0.0],
    [-20.0, 0.0, 0.0],
    [20.0, 0.0, 0.0],
    [-10.0, -40.0, 0.0],
    [10.0, -40.0, 0.0],
];
/// Uploaders looping until the kill, besides the one held mid-body.
const UPLOADERS: u64 = 4;
/// Acknowledged uploads to wait for before the kill.
const MIN_ACKNOWLEDGED: usize = 12;
/// Each body is written in this many pieces, with [`PAUSE`] between them, so
/// that the kill finds uploads mid-body.
const PIECES: usize = 8;
/// The pause between two pieces of a body.
const PAUSE: Duration = Duration::from_millis(8);

/// The marker positions of one frame, `None` for a marker not seen.
type FramePositions = [Option<[f64; 3]>; 6];

/// One csv-wide upload of a `standard-pointer` session, deterministic in its
/// seed (which also sets its frame count and frame rate; seeds here are 0..1000).
struct Upload {
    seed: u64,
    frame_rate_hz: f64,
    /// Time and marker positions of each frame, as the body's text parses.
    frames: Vec<(f64, FramePositions)>,
    body: Vec<u8>,
    sha256: String,
}

/// SplitMix64: a tiny deterministic generator.
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in [0, 1).
fn unit(state: &mut u64) -> f64 {
    (splitmix(state) >> 11) as f64 / (1u64 << 53) as f64
}

impl Upload {
    /// A pointer tilting about its x axis while it drifts, 0.05 mm of noise,
    /// one marker in twenty frames not seen; 2000 to 3499 frames (0.4 to 0.7 MB).
    fn new(seed: u64) -> Self {
        use std::fmt::Write as _;
        let mut rng = seed;
        let n_frames = 2000 + (seed * 397 % 1500) as usize;
        let frame_rate_hz = 60.0 + seed as f64 / 4.0;
        let centre = [-235.0 + 50.0 * unit(&mut rng), -100.0 + 50.0 * unit(&mut rng), -2206.0 + 100.0 * unit(&mut rng)];
        let mut body = String::with_capacity(n_frames * 200);
        body.push_str("frame,time");
        for k in 1..=POINTER.len() {
            write!(body, ",P{k}_x,P{k}_y,P{k}_z").unwrap();
        }
        let mut frames = Vec::with_capacity(n_frames);
        let mut cell = String::new();
        for j in 0..n_frames {
            let s = j as f64 / frame_rate_hz;
            cell.clear();
            write!(cell, "{s:.6}").unwrap();
            let t: f64 = cell.parse().unwrap();
            write!(body, "\n{j},{cell}").unwrap();
            let (sin, cos) = (0.5 * (0.7 * s + seed as f64).sin()).sin_cos();
            let drift = [30.0 * (0.3 * s).sin(), 20.0 * (0.2 * s).cos(), 10.0 * (0.1 * s).sin()];
            let hidden = (unit(&mut rng) < 0.05).then(|| (splitmix(&mut rng) % 6) as usize);
            let mut positions = [None; 6];
            for (k, local) in POINTER.iter().enumerate() {
                if hidden == Some(k) {
                    body.push_str(",,,");
                    continue;
                }
                let ideal = [local[0], local[1] * cos - local[2] * sin, local[1] * sin + local[2] * cos];
                let mut p = [0.0; 3];
                for c in 0..3 {
                    let v = centre[c] + drift[c] + ideal[c] + 0.05 * (unit(&mut rng) - 0.5);
                    cell.clear();
                    write!(cell, "{v:.4}").unwrap();
                    p[c] = cell.parse().unwrap();
                    body.push(',');
                    body.push_str(&cell);
                }
                positions[k] = Some(p);
            }
            frames.push((t, positions));
        }
        body.push('\n');
        let body = body.into_bytes();
        let sha256 = hex::encode(sha2::Sha256::digest(&body));
        Self { seed, frame_rate_hz, frames, body, sha256 }
    }

    fn head(&self, addr: &str) -> String {
        format!(
            "POST /api/v1/trackers/{UPLOAD_TRACKER}/sessions?tool=standard-pointer&format=csv-wide&frame_rate_hz={} \
             HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: text/csv\r\nContent-Length: {}\r\n\r\n",
            self.frame_rate_hz,
            self.body.len()
        )
    }

    fn seen_fraction(&self) -> f64 {
        let seen: usize = self.frames.iter().map(|(_, p)| p.iter().filter(|p| p.is_some()).count()).sum();
        seen as f64 / (self.frames.len() * POINTER.len()) as f64
    }

    /// Asserts that `session` (`GET /sessions/{id}`) describes this upload.
    fn check_metadata(&self, session: &serde_json::Value) {
        let seed = self.seed;
        assert_eq!(session["sha256"], self.sha256, "upload {seed}: {session}");
        assert_eq!(session["tracker"], UPLOAD_TRACKER, "upload {seed}: {session}");
        assert_eq!(session["tool"], "standard-pointer", "upload {seed}: {session}");
        assert_eq!(session["kind"], "markers", "upload {seed}: {session}");
        assert_eq!(session["format"], "csv-wide", "upload {seed}: {session}");
        assert_eq!(session["frames"], self.frames.len(), "upload {seed}: {session}");
        assert_eq!(session["markers"], POINTER.len(), "upload {seed}: {session}");
        assert_eq!(session["frame_rate_hz"], self.frame_rate_hz, "upload {seed}: {session}");
        let seen = session["seen_fraction"].as_f64().unwrap();
        assert!((seen - self.seen_fraction()).abs() < 1e-12, "upload {seed}: {session}");
    }

    /// Asserts that `GET /sessions/{id}/frames` gives back every frame sent,
    /// every number exactly as the body's text.
    fn check_frames(&self, server: &Server, id: i64) {
        let seed = self.seed;
        let (status, text) = server.request("GET", &format!("/api/v1/sessions/{id}/frames"), None);
        assert_eq!(status, 200, "{text}");
        let Ok(FramesDocument::Markers(doc)) = serde_json::from_str(&text) else {
            panic!("session {id} (upload {seed}): not a marker document")
        };
        assert_eq!(doc.frame_rate_hz, Some(self.frame_rate_hz), "session {id} (upload {seed})");
        assert_eq!(doc.markers, ["P1", "P2", "P3", "P4", "P5", "P6"], "session {id} (upload {seed})");
        assert_eq!(doc.frames.len(), self.frames.len(), "session {id} (upload {seed}): frame count");
        for (j, (got, (t, positions))) in doc.frames.iter().zip(&self.frames).enumerate() {
            let same = got.t.to_bits() == t.to_bits()
                && got.positions.len() == positions.len()
                && got.positions.iter().zip(positions).all(|(g, p)| match (g, p) {
                    (Some(g), Some(p)) => g.iter().zip(p).all(|(a, b)| a.to_bits() == b.to_bits()),
                    (None, None) => true,
                    _ => false,
                });
            assert!(same, "session {id} (upload {seed}), frame {j}: stored {got:?}, sent t {t} {positions:?}");
        }
    }
}

/// What became of one upload.
#[derive(Debug)]
enum Outcome {
    /// 201: the session as the server stored it.
    Acknowledged(serde_json::Value),
    /// The kill came before the whole body was written: it cannot be stored.
    CutOffMidBody,
    /// The whole body was written, but no complete answer came back: it may
    /// or may not be stored.
    Unanswered,
    /// No connection: the server was gone already.
    NotSent,
    /// A complete answer other than 201 (a bug: the server was up).
    Refused(String),
}

/// The status and body of a complete HTTP response, `None` when it is cut.
fn parse_response(bytes: &[u8]) -> Option<(u16, String)> {
    let text = std::str::from_utf8(bytes).ok()?;
    let (head, body) = text.split_once("\r\n\r\n")?;
    let status = head.split(' ').nth(1)?.parse().ok()?;
    let length: usize = head.lines().find_map(|line| {
        let (name, value) = line.split_once(':')?;
        if name.eq_ignore_ascii_case("content-length") { value.trim().parse().ok() } else { None }
    })?;
    (body.len() == length).then(|| (status, body.to_string()))
}

/// The outcome of an upload whose answer (or what came of it) is `response`.
fn outcome(response: &[u8], body_written: bool) -> Outcome {
    match parse_response(response) {
        Some((201, body)) => Outcome::Acknowledged(serde_json::from_str(&body).expect("201 body")),
        Some((status, body)) => Outcome::Refused(format!("{status}: {body}")),
        None if body_written => Outcome::Unanswered,
        None => Outcome::CutOffMidBody,
    }
}

/// Uploads `upload`, its body in [`PIECES`] pieces with [`PAUSE`] between them.
fn send(addr: &str, upload: &Upload) -> Outcome {
    let Ok(mut stream) = TcpStream::connect(addr) else { return Outcome::NotSent };
    stream.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let piece = upload.body.len().div_ceil(PIECES);
    let written = stream.write_all(upload.head(addr).as_bytes()).is_ok()
        && upload.body.chunks(piece).enumerate().all(|(i, chunk)| {
            if i > 0 {
                std::thread::sleep(PAUSE);
            }
            stream.write_all(chunk).is_ok()
        });
    let mut response = Vec::new();
    let _ = stream.read_to_end(&mut response);
    outcome(&response, written)
}

/// `PRAGMA integrity_check` and `PRAGMA foreign_key_check` of the database
/// file at `path`, opened as it is (no migration): (integrity rows, foreign
/// key violations, sessions).
fn check_database(path: &Path) -> (Vec<String>, usize, i64) {
    use sqlx::{ConnectOptions, Connection};
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    runtime.block_on(async {
        let mut conn = sqlx::sqlite::SqliteConnectOptions::new().filename(path).connect().await.expect("open the db");
        let integrity: Vec<(String,)> =
            sqlx::query_as("PRAGMA integrity_check").fetch_all(&mut conn).await.expect("integrity_check");
        let foreign = sqlx::query("PRAGMA foreign_key_check").fetch_all(&mut conn).await.expect("foreign_key_check");
        let (sessions,): (i64,) =
            sqlx::query_as("SELECT COUNT(*) FROM sessions").fetch_one(&mut conn).await.expect("count sessions");
        conn.close().await.unwrap();
        (integrity.into_iter().map(|(r,)| r).collect(), foreign.len(), sessions)
    })
}

/// Sets the flag when dropped, so that the uploaders stop even when the test panics.
struct SetOnDrop<'a>(&'a AtomicBool);

impl Drop for SetOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::SeqCst);
    }
}

/// `kill -9` while uploaders stream csv-wide sessions (one held mid-body on
/// purpose, the others mostly mid-body too): after the restart, and on a copy
/// of the files as the kill left them, the database passes the integrity
/// check; every session answered 201 is there, exactly as sent; every stored
/// session is one whole body that was sent; none whose body was cut is stored.
#[test]
fn kill_9_during_uploads_loses_no_acknowledged_session() {
    let started = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("uploads.db");
    let server = Server::start(&db, 1);
    let (status, tool) = server.json("GET", "/api/v1/tools/standard-pointer", None);
    assert_eq!(status, 200, "the canonical tool is seeded: {tool}");
    let (status, tracker) = server.json("POST", "/api/v1/trackers", Some(&serde_json::json!({"name": UPLOAD_TRACKER})));
    assert_eq!(status, 201, "{tracker}");

    let addr = server.addr.clone();
    let killed = AtomicBool::new(false);
    let acknowledged = AtomicUsize::new(0);
    let outcomes: Vec<(Upload, Outcome)> = std::thread::scope(|scope| {
        let _stop = SetOnDrop(&killed);
        let (addr, killed, acknowledged) = (addr.as_str(), &killed, &acknowledged);
        let (mid_body_tx, mid_body_rx) = mpsc::channel();
        let (release_tx, release_rx) = mpsc::channel::<()>();
        // Held mid-body until after the kill.
        let held = scope.spawn(move || {
            let upload = Upload::new(0);
            let mut stream = TcpStream::connect(addr).unwrap();
            stream.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
            stream.write_all(upload.head(addr).as_bytes()).unwrap();
            stream.write_all(&upload.body[..upload.body.len() / 2]).unwrap();
            mid_body_tx.send(()).unwrap();
            let _ = release_rx.recv();
            let mut response = Vec::new();
            let _ = stream.read_to_end(&mut response);
            let outcome = outcome(&response, false);
            (upload, outcome)
        });
        let uploaders: Vec<_> = (0..UPLOADERS)
            .map(|worker| {
                scope.spawn(move || {
                    let mut outcomes = Vec::new();
                    for round in 0..200 {
                        if killed.load(Ordering::SeqCst) {
                            break;
                        }
                        let upload = Upload::new(1 + worker + UPLOADERS * round);
                        let outcome = send(addr, &upload);
                        let go_on = matches!(outcome, Outcome::Acknowledged(_));
                        if go_on {
                            acknowledged.fetch_add(1, Ordering::SeqCst);
                        }
                        outcomes.push((upload, outcome));
                        if !go_on {
                            break;
                        }
                    }
                    outcomes
                })
            })
            .collect();
        mid_body_rx.recv_timeout(Duration::from_secs(60)).expect("the held upload is mid-body");
        let deadline = Instant::now() + Duration::from_secs(60);
        while acknowledged.load(Ordering::SeqCst) < MIN_ACKNOWLEDGED {
            assert!(
                Instant::now() < deadline && !uploaders.iter().all(|u| u.is_finished()),
                "only {} uploads acknowledged",
                acknowledged.load(Ordering::SeqCst)
            );
            std::thread::sleep(Duration::from_millis(2));
        }
        server.kill9();
        killed.store(true, Ordering::SeqCst);
        drop(release_tx);
        let mut all = vec![held.join().unwrap()];
        for uploader in uploaders {
            all.extend(uploader.join().unwrap());
        }
        all
    });
    let killed_after = started.elapsed();

    let count = |f: fn(&Outcome) -> bool| outcomes.iter().filter(|(_, o)| f(o)).count();
    let acked = count(|o| matches!(o, Outcome::Acknowledged(_)));
    let cut_off = count(|o| matches!(o, Outcome::CutOffMidBody));
    let unanswered = count(|o| matches!(o, Outcome::Unanswered));
    let refused: Vec<String> = outcomes
        .iter()
        .filter_map(|(u, o)| match o {
            Outcome::Refused(answer) => Some(format!("upload {}: {answer}", u.seed)),
            _ => None,
        })
        .collect();
    assert!(refused.is_empty(), "uploads refused while the server was up: {refused:#?}");
    eprintln!(
        "killed after {killed_after:?}: {acked} uploads acknowledged, {cut_off} cut off mid-body, {unanswered} sent \
         whole but unanswered, {} not sent",
        count(|o| matches!(o, Outcome::NotSent))
    );
    assert!(acked >= MIN_ACKNOWLEDGED, "{acked} acknowledged");
    assert!(cut_off >= 1, "no upload was cut off mid-body");
    for (upload, outcome) in &outcomes {
        if let Outcome::Acknowledged(session) = outcome {
            upload.check_metadata(session);
        }
    }

    // The files as the kill left them (the WAL not yet checkpointed), copied
    // before anything opens them.
    let snapshot = dir.path().join("snapshot");
    std::fs::create_dir(&snapshot).unwrap();
    for suffix in ["", "-wal"] {
        let from = PathBuf::from(format!("{}{suffix}", db.display()));
        if from.exists() {
            std::fs::copy(&from, snapshot.join(format!("uploads.db{suffix}"))).unwrap();
        }
    }
    let (integrity, foreign, stored) = check_database(&snapshot.join("uploads.db"));
    assert_eq!(integrity, ["ok"], "integrity_check of the database as the kill left it");
    assert_eq!(foreign, 0, "foreign_key_check of the database as the kill left it");

    // Start-up runs PRAGMA integrity_check and refuses to start (no "listening
    // on" line) on a failure.
    let restarted = Server::start(&db, 1);
    assert_eq!(restarted.request("GET", "/healthz", None).0, 200);
    let (status, listed) = restarted.json("GET", &format!("/api/v1/trackers/{UPLOAD_TRACKER}/sessions"), None);
    assert_eq!(status, 200, "{listed}");
    let listed = listed.as_array().expect("a list of sessions");
    assert_eq!(listed.len() as i64, stored, "sessions listed and rows in the killed database");

    let sent: HashMap<&str, &(Upload, Outcome)> = outcomes.iter().map(|uo| (uo.0.sha256.as_str(), uo)).collect();
    assert_eq!(sent.len(), outcomes.len(), "every body sent is distinct");
    let mut stored_ids = HashSet::new();
    let mut stored_unacknowledged = 0;
    for session in listed {
        let id = session["id"].as_i64().unwrap();
        let sha = session["sha256"].as_str().unwrap();
        let Some((upload, outcome)) = sent.get(sha) else {
            panic!("session {id} is no body that was sent (a partial upload?): {session}")
        };
        upload.check_metadata(session);
        match outcome {
            Outcome::Acknowledged(ack) => assert_eq!(session, ack, "session {id} as acknowledged"),
            Outcome::Unanswered => stored_unacknowledged += 1,
            other => panic!("session {id} is stored, but its upload was {other:?}: {session}"),
        }
        upload.check_frames(&restarted, id);
        assert!(stored_ids.insert(id), "session {id} listed twice");
    }
    for (upload, outcome) in &outcomes {
        if let Outcome::Acknowledged(ack) = outcome {
            let id = ack["id"].as_i64().unwrap();
            assert!(stored_ids.contains(&id), "acknowledged session {id} (upload {}) is lost", upload.seed);
            let (status, session) = restarted.json("GET", &format!("/api/v1/sessions/{id}"), None);
            assert_eq!((status, &session), (200, ack), "session {id}");
        }
    }

    // The restarted server stores uploads again.
    let after = Upload::new(999);
    let Outcome::Acknowledged(session) = send(&restarted.addr, &after) else { panic!("upload after the restart") };
    after.check_metadata(&session);
    let id = session["id"].as_i64().unwrap();
    assert!(stored_ids.iter().all(|&s| s < id), "new id {id} after {stored_ids:?}");
    after.check_frames(&restarted, id);
    let (integrity, foreign, _) = check_database(&db);
    assert_eq!((integrity, foreign), (vec!["ok".to_string()], 0), "integrity_check after the restart");
    eprintln!(
        "{} sessions stored ({stored_unacknowledged} of them unacknowledged), checked in {:?} in all",
        listed.len(),
        started.elapsed()
    );
}

/// The body of a chunked transfer encoding (sizes in hex, each chunk then CRLF).
fn dechunk(mut raw: &str) -> String {
    let mut out = String::new();
    while let Some((size, rest)) = raw.split_once("\r\n") {
        let size = usize::from_str_radix(size.trim(), 16).expect("chunk size");
        if size == 0 {
            break;
        }
        out.push_str(&rest[..size]);
        raw = &rest[size + 2..];
    }
    out
}
