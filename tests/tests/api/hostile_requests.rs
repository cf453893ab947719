//! Hostile requests and a hostile environment (docs/reliability.md, "Host and
//! Origin", "Database identity", "Disk full", "/correct plausibility"): foreign `Host`
//! (DNS rebinding) and `Origin` (cross-site requests), with and without
//! tokens; a database file deleted or replaced under the running server; a
//! full file system (a real, small tmpfs); implausible `/correct` frames.

use reqwest::Method;
use serde_json::{Value, json};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;
use trackerr_api::tool::ToolSpec;
use trackerr_core::angles::theta_phi_deg;
use trackerr_core::geometry::{Rigid, Vec3, rot_x, rot_y, rot_z};
use trackerr_core::model::ErrorModel;
use trackerr_core::tool::Tool;
use trackerr_tests::{TestApp, composite, error_fields, expect_problem, read_json, spawn_app, spawn_app_with};

fn port(app: &TestApp) -> u16 {
    app.address.rsplit(':').next().unwrap().parse().unwrap()
}

async fn with_host(app: &TestApp, method: Method, path: &str, host: &str) -> reqwest::Response {
    app.client.request(method, app.url(path)).header("host", host).json(&json!({"name": "h1"})).send().await.unwrap()
}

#[tokio::test]
async fn a_foreign_host_is_misdirected() {
    let app = spawn_app().await;
    let p = port(&app);
    for host in ["attacker.example", &format!("attacker.example:{p}"), &format!("127.0.0.1:{}", p.wrapping_add(1))] {
        for path in ["/healthz", "/api/v1/trackers", "/"] {
            let body = expect_problem(with_host(&app, Method::GET, path, host).await, 421).await;
            assert!(body["detail"].as_str().unwrap().contains("does not answer for host"), "{body}");
        }
        expect_problem(with_host(&app, Method::POST, "/api/v1/trackers", host).await, 421).await;
    }
    // Nothing was created through a foreign Host.
    let list: Value = app.get("/api/v1/trackers").await.json().await.unwrap();
    assert_eq!(list.as_array().expect("a list").len(), 0, "{list}");
    for host in [format!("127.0.0.1:{p}"), format!("localhost:{p}"), format!("LocalHost:{p}")] {
        assert_eq!(with_host(&app, Method::GET, "/healthz", &host).await.status(), 200, "{host}");
    }
}

#[tokio::test]
async fn configured_public_names_are_answered() {
    let app = spawn_app_with(|c| c.public_names = vec!["trackerr.example.org".into(), "lab.example:9443".into()]).await;
    assert_eq!(with_host(&app, Method::GET, "/healthz", "trackerr.example.org").await.status(), 200);
    assert_eq!(with_host(&app, Method::GET, "/healthz", "trackerr.example.org:443").await.status(), 200);
    assert_eq!(with_host(&app, Method::GET, "/healthz", "lab.example:9443").await.status(), 200);
    expect_problem(with_host(&app, Method::GET, "/healthz", "lab.example:9444").await, 421).await;
    expect_problem(with_host(&app, Method::GET, "/healthz", "other.example.org").await, 421).await;
}

#[tokio::test]
async fn a_cross_site_write_is_forbidden() {
    let app = spawn_app().await;
    let p = port(&app);
    let post = |origin: String| {
        app.client.post(app.url("/api/v1/trackers")).header("origin", origin).json(&json!({"name": "x1"})).send()
    };
    for origin in ["http://evil.example", "https://evil.example", "null", &format!("http://evil.example:{p}")] {
        let body = expect_problem(post(origin.to_string()).await.unwrap(), 403).await;
        assert!(body["detail"].as_str().unwrap().contains("cross-origin"), "{body}");
    }
    let list: Value = app.get("/api/v1/trackers").await.json().await.unwrap();
    assert_eq!(list.as_array().expect("a list").len(), 0, "a refused write stored nothing: {list}");
    // Reads with a foreign Origin are answered (the browser keeps them from the page).
    let r = app.client.get(app.url("/api/v1/trackers")).header("origin", "http://evil.example").send().await.unwrap();
    assert_eq!(r.status(), 200);
    // The web client's own origin, and clients that send no Origin, may write.
    assert_eq!(post(format!("http://127.0.0.1:{p}")).await.unwrap().status(), 201);
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": "x2"})).await.status(), 201);
}

#[tokio::test]
async fn host_and_origin_are_checked_with_tokens_too() {
    let app = spawn_app().await;
    let token = app.create_token("admin", "root").await;
    tokio::time::sleep(trackerr_server::http::auth::CACHE_TTL + Duration::from_millis(300)).await;
    let p = port(&app);
    let r = app.authed(Method::GET, "/api/v1/trackers", &token).header("host", "attacker.example").send().await;
    expect_problem(r.unwrap(), 421).await;
    let r = app
        .authed(Method::POST, "/api/v1/trackers", &token)
        .header("origin", "http://evil.example")
        .json(&json!({"name": "t1"}))
        .send()
        .await;
    expect_problem(r.unwrap(), 403).await;
    let r = app
        .authed(Method::POST, "/api/v1/trackers", &token)
        .header("origin", format!("http://localhost:{p}"))
        .json(&json!({"name": "t1"}))
        .send()
        .await;
    assert_eq!(r.unwrap().status(), 201);
    // Without a token the answer is still 401, not a leak of the origin rules' order.
    expect_problem(app.post_json("/api/v1/trackers", &json!({"name": "t2"})).await, 401).await;
}

/// Removes the database file (and its WAL and shared-memory files).
fn remove_db(path: &Path) {
    for suffix in ["", "-wal", "-shm"] {
        let mut p = path.as_os_str().to_owned();
        p.push(suffix);
        let _ = std::fs::remove_file(PathBuf::from(p));
    }
}

#[tokio::test]
async fn a_deleted_database_fails_health_and_writes() {
    let app = spawn_app().await;
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": "before"})).await.status(), 201);
    remove_db(app.db_path());
    let body = expect_problem(app.get("/healthz").await, 503).await;
    let detail = body["detail"].as_str().unwrap();
    assert!(detail.contains("is gone") && detail.contains("trackerr.db"), "{body}");
    let body = expect_problem(app.post_json("/api/v1/trackers", &json!({"name": "after"})).await, 503).await;
    assert!(body["detail"].as_str().unwrap().contains("is gone"), "{body}");
    let r = app.post_json("/api/v1/jobs", &json!({"kind": "reproduce_paper", "params": {"quick": true}})).await;
    expect_problem(r, 503).await;
    assert!(!app.db_path().exists(), "no new database was created at the path");
}

#[tokio::test]
async fn a_replaced_database_fails_health_and_writes() {
    let app = spawn_app().await;
    let other = app.dir.path().join("other.db");
    trackerr_server::store::connect(&other).await.unwrap().close().await;
    remove_db(app.db_path());
    std::fs::rename(&other, app.db_path()).unwrap();
    let body = expect_problem(app.get("/healthz").await, 503).await;
    assert!(body["detail"].as_str().unwrap().contains("replaced"), "{body}");
    expect_problem(app.post_json("/api/v1/trackers", &json!({"name": "lost"})).await, 503).await;
    // Reads still work on the file the server holds open.
    assert_eq!(app.get("/api/v1/tools").await.status(), 200);
}

/// A tmpfs of `size` mounted on a new directory, unmounted on drop; `None`
/// (with the reason printed) where mounting is not permitted.
struct Tmpfs(tempfile::TempDir);

impl Tmpfs {
    fn mount(size: &str) -> Option<Self> {
        let dir = tempfile::tempdir().unwrap();
        let out = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir.path())
            .output();
        match out {
            Ok(o) if o.status.success() => Some(Self(dir)),
            Ok(o) => {
                eprintln!("SKIPPED: cannot mount a tmpfs here: {}", String::from_utf8_lossy(&o.stderr).trim());
                None
            }
            Err(e) => {
                eprintln!("SKIPPED: cannot run mount: {e}");
                None
            }
        }
    }

    fn path(&self) -> &Path {
        self.0.path()
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg("-l").arg(self.0.path()).status();
    }
}

/// Writes `path` until the file system is full, then gives back `margin`
/// bytes: room for small writes (a job row), not for a session.
fn fill(path: &Path, margin: u64) {
    let mut f = std::fs::File::create(path).unwrap();
    let chunk = vec![0xa5u8; 64 * 1024];
    loop {
        if let Err(e) = f.write_all(&chunk).and_then(|()| f.sync_all()) {
            assert_eq!(e.raw_os_error(), Some(28), "filling stops at ENOSPC: {e}");
            break;
        }
    }
    // Single bytes, to the last free byte.
    while f.write_all(&[0]).and_then(|()| f.sync_all()).is_ok() {}
    let len = f.metadata().unwrap().len();
    f.set_len(len.saturating_sub(margin)).unwrap();
    f.sync_all().unwrap();
}

/// A JSON marker session of `frames` frames of `standard-pointer`, about 150 B per frame.
fn pointer_session(frames: usize) -> Value {
    let spec: ToolSpec = serde_json::from_value(read_json("reference/bodies/standard-pointer.json")).unwrap();
    let tool = spec.to_core().unwrap();
    let ids: Vec<&str> = tool.markers.iter().map(|m| m.id.as_str()).collect();
    let frames: Vec<Value> = (0..frames)
        .map(|k| {
            let pose =
                Rigid { rotation: rot_z(k as f64 * 0.01), translation: Vec3::new(0.0, 0.0, -2000.0 - k as f64 * 1e-3) };
            let positions: Vec<[f64; 3]> =
                tool.markers.iter().map(|m| pose.apply(&m.position)).map(|x| [x.x, x.y, x.z]).collect();
            json!({"t": k as f64 / 30.0, "positions": positions})
        })
        .collect();
    json!({"kind": "markers", "frame_rate_hz": 30.0, "markers": ids, "frames": frames})
}

async fn upload(app: &TestApp, session: &Value) -> reqwest::Response {
    app.client
        .post(app.url("/api/v1/trackers/disk-1/sessions?tool=standard-pointer&format=json"))
        .json(session)
        .send()
        .await
        .unwrap()
}

async fn synthesize(app: &TestApp, frames: u64) -> i64 {
    let params = json!({"tracker": "disk-1", "tool": "standard-pointer", "truth": {"builtin": "paper-table3"},
        "motion": {"kind": "pivot", "frames": frames}, "seed": 1});
    let r = app.post_json("/api/v1/jobs", &json!({"kind": "synthesize_session", "params": params})).await;
    assert_eq!(r.status(), 202, "the job is accepted");
    r.json::<Value>().await.unwrap()["id"].as_i64().unwrap()
}

#[tokio::test]
async fn a_full_file_system_is_507_degraded_health_and_recovers() {
    let Some(fs) = Tmpfs::mount("24m") else { return };
    let dir = fs.path().to_path_buf();
    let app = spawn_app_with(|c| {
        c.db_path = dir.join("trackerr.db");
        c.min_free_disk = 1 << 20;
    })
    .await;
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": "disk-1"})).await.status(), 201);
    assert_eq!(app.get("/healthz").await.status(), 200);
    let session = pointer_session(30_000); // ~4.3 MB stored: more than any slack of the WAL
    let filler = dir.join("filler");
    fill(&filler, 256 << 10);

    let body = expect_problem(app.get("/healthz").await, 503).await;
    let detail = body["detail"].as_str().unwrap();
    assert!(detail.contains("degraded") && detail.contains("storage (nearly) full"), "{body}");
    let body = expect_problem(upload(&app, &session).await, 507).await;
    assert!(body["detail"].as_str().unwrap().contains("SQLITE_FULL"), "{body}");
    assert_eq!(body["type"], "urn:trackerr:problem:insufficient-storage", "{body}");
    // Reads still answer.
    assert_eq!(app.get("/api/v1/trackers/disk-1").await.status(), 200);

    // A job is still accepted (its row is small), but the session it makes
    // does not fit: it fails with the cause.
    let id = synthesize(&app, 60_000).await;
    assert_eq!(app.run_pending_jobs().await, 1);
    let job = app.job(id).await;
    assert_eq!(job["status"], "failed", "{job}");
    assert_eq!(job["error"]["title"], "insufficient storage", "{job}");
    assert!(job["error"]["detail"].as_str().unwrap().contains("full"), "{job}");
    // The refused upload stored nothing.
    let sessions: Value = app.get("/api/v1/trackers/disk-1/sessions").await.json().await.unwrap();
    assert_eq!(sessions.as_array().map(Vec::len), Some(0), "{sessions}");

    // Space is back: no restart needed.
    std::fs::remove_file(&filler).unwrap();
    assert_eq!(app.get("/healthz").await.status(), 200);
    assert_eq!(upload(&app, &session).await.status(), 201);
    let id = synthesize(&app, 60_000).await;
    assert_eq!(app.run_pending_jobs().await, 1);
    let job = app.job(id).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    // The server closes its database before the file system goes.
    app.shutdown().await;
}

// --- /correct plausibility.

/// `R·p + T + f(θ, φ)` per marker of `tool`, plus `noise[i]`.
fn frame(tool: &Tool, model: &ErrorModel, noise: impl Fn(usize) -> Vec3) -> serde_json::Map<String, Value> {
    let pose =
        Rigid { rotation: rot_x(-20.0) * rot_y(10.0) * rot_z(15.0), translation: Vec3::new(-235.0, -140.0, -2200.0) };
    tool.markers
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let (theta, phi) = theta_phi_deg(&pose.rotate(&m.normal.unwrap()));
            let x = pose.apply(&m.position) + model.systematic_at(theta, phi) + noise(i);
            (m.id.clone(), json!([x.x, x.y, x.z]))
        })
        .collect()
}

async fn correct_app() -> TestApp {
    let app = spawn_app().await;
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": "cam"})).await.status(), 201);
    let rec: Value = app
        .post_json("/api/v1/trackers/cam/models", &read_json("reference/table3-model.json"))
        .await
        .json()
        .await
        .unwrap();
    let r = app
        .client
        .put(app.url("/api/v1/trackers/cam/active-model"))
        .json(&json!({"model_id": rec["id"]}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    app
}

async fn correct(app: &TestApp, markers: serde_json::Map<String, Value>) -> reqwest::Response {
    app.post_json("/api/v1/trackers/cam/correct", &json!({"tool": "composite", "markers": markers})).await
}

/// The warnings of a `/correct` answer other than the domain clamp's.
fn fre_warnings(out: &Value) -> Vec<String> {
    let all = out["warnings"].as_array().unwrap().iter().map(|w| w.as_str().unwrap().to_string());
    all.filter(|w| !w.starts_with("outside the model's domain")).collect()
}

#[tokio::test]
async fn correct_warns_about_an_fre_far_above_the_model() {
    let app = correct_app().await;
    let (tool, model) = (composite(), ErrorModel::paper_table3());
    let plausible: Value = correct(&app, frame(&tool, &model, |_| Vec3::zeros())).await.json().await.unwrap();
    // This pose tilts C34 to φ 62.9°: the only warning is the domain clamp's.
    assert_eq!(plausible["clamped_markers"], json!(["C34"]), "{plausible}");
    assert_eq!(fre_warnings(&plausible), Vec::<String>::new(), "{plausible}");
    let expected = plausible["expected_fre_mm"].as_f64().unwrap();
    assert!(expected > 0.05 && expected < 0.2, "the table 3 random part predicts about 0.1 mm: {plausible}");
    // 1 mm offsets, ten times the model's FLE: answered, but warned about.
    let noisy = frame(&tool, &model, |i| Vec3::new(1.0, -1.0, 1.0) * if i % 2 == 0 { 1.0 } else { -1.0 });
    let r = correct(&app, noisy).await;
    assert_eq!(r.status(), 200);
    let out: Value = r.json().await.unwrap();
    let warnings = fre_warnings(&out);
    assert_eq!(warnings.len(), 1, "{out}");
    let w = &warnings[0];
    assert!(w.contains("the model predicts") && w.contains(&format!("{expected:.3} mm")), "{w}");
    assert!(out["fre_mm"].as_f64().unwrap() > 3.0 * expected, "{out}");
}

#[tokio::test]
async fn correct_refuses_scaled_and_swapped_frames() {
    let app = correct_app().await;
    let (tool, model) = (composite(), ErrorModel::paper_table3());
    let exact = frame(&tool, &model, |_| Vec3::zeros());
    let centroid = exact
        .values()
        .map(|v| Vec3::new(v[0].as_f64().unwrap(), v[1].as_f64().unwrap(), v[2].as_f64().unwrap()))
        .sum::<Vec3>()
        / exact.len() as f64;
    let scaled = exact
        .iter()
        .map(|(id, v)| {
            let x = Vec3::new(v[0].as_f64().unwrap(), v[1].as_f64().unwrap(), v[2].as_f64().unwrap());
            let s = centroid + (x - centroid) * 3.0;
            (id.clone(), json!([s.x, s.y, s.z]))
        })
        .collect();
    let mut swapped = exact.clone();
    let (p1, p2) = (exact["P1"].clone(), exact["P2"].clone());
    swapped.insert("P1".into(), p2);
    swapped.insert("P2".into(), p1);
    for markers in [scaled, swapped] {
        let p = expect_problem(correct(&app, markers).await, 422).await;
        assert_eq!(error_fields(&p), ["markers"], "{p}");
        let message = p["errors"][0]["message"].as_str().unwrap();
        assert!(message.contains("above the limit of 10 mm") && message.contains("the model predicts"), "{message}");
    }
}

#[tokio::test]
async fn correct_names_a_huge_coordinate() {
    let app = correct_app().await;
    let mut markers = frame(&composite(), &ErrorModel::paper_table3(), |_| Vec3::zeros());
    markers.insert("P3".into(), json!([1e200, 0.0, -2200.0]));
    let p = expect_problem(correct(&app, markers).await, 422).await;
    assert_eq!(error_fields(&p), ["markers.P3"], "{p}");
    assert!(p["errors"][0]["message"].as_str().unwrap().contains("100000 mm"), "{p}");
}
