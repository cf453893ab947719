//! Load client of the real-time services (docs/performance.md, "Real-time
//! services"). Starts the release server on `127.0.0.1:0` with a fresh
//! database, creates a tracker, imports and activates `paper-table3`, then
//! sends N sequential requests over one keep-alive connection for each of
//! `POST /trackers/{t}/correct` (a 22-marker composite frame), `POST /predict`
//! (composite tip, builtin model) and `GET /trackers/{t}/model` revalidated
//! with `If-None-Match` (304), and reports p50/p90/p99/p99.9/max latency and
//! throughput. Loopback only, bounded.
//!
//! ```text
//! cargo build --release -p trackerr-server
//! cargo run --release -p trackerr-tests --example realtime_bench -- [--requests N] [--server PATH | --in-process] [--db URL]
//! ```
//!
//! `--server` defaults to `target/release/trackerr`; without that binary (or
//! with `--in-process`) the server runs in this process on its own runtime.
//! `--db` runs it on that (empty) database, e.g. a `postgres://` URL, instead
//! of a fresh SQLite file.

use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use trackerr_api::tool::ToolSpec;
use trackerr_core::angles::theta_phi_deg;
use trackerr_core::geometry::{Rigid, Vec3, rot_x, rot_y, rot_z};
use trackerr_core::model::ErrorModel;

const WARMUP: usize = 500;
const MAX_REQUESTS: usize = 1_000_000;

struct Args {
    requests: usize,
    server: Option<PathBuf>,
    db: Option<String>,
}

fn parse_args() -> Args {
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let mut args = Args { requests: 20_000, server: Some(root.join("target/release/trackerr")), db: None };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--requests" => {
                let n: usize = it.next().and_then(|v| v.parse().ok()).expect("--requests N");
                args.requests = n.clamp(1, MAX_REQUESTS);
            }
            "--server" => args.server = Some(PathBuf::from(it.next().expect("--server PATH"))),
            "--in-process" => args.server = None,
            "--db" => args.db = Some(it.next().expect("--db URL")),
            other => panic!("unknown argument {other:?}"),
        }
    }
    if args.server.as_ref().is_some_and(|p| !p.exists()) {
        eprintln!("{} not found; running the server in-process", args.server.as_ref().unwrap().display());
        args.server = None;
    }
    args
}

/// The server under test; killed on drop when it is a child process.
enum Server {
    Child(Child),
    InProcess(#[allow(dead_code)] std::thread::JoinHandle<()>),
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Server::Child(child) = self {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn start_server(args: &Args, dir: &std::path::Path) -> (Server, String) {
    let db = args.db.as_ref().map_or_else(|| dir.join("bench.db"), PathBuf::from);
    match &args.server {
        Some(bin) => {
            let mut child = Command::new(bin)
                .args(["serve", "--create", "--bind", "127.0.0.1:0", "--workers", "1", "--db"])
                .arg(&db)
                .arg("--web-dir")
                .arg(dir.join("no-web"))
                .stdout(Stdio::piped())
                .stderr(Stdio::null())
                .spawn()
                .expect("starting the server");
            let mut line = String::new();
            BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).expect("server output");
            let address = line.trim().strip_prefix("listening on ").expect("`listening on ADDR`").to_string();
            (Server::Child(child), address)
        }
        None => {
            let (tx, rx) = std::sync::mpsc::channel();
            let handle = std::thread::spawn(move || {
                let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
                rt.block_on(async move {
                    let mut config = trackerr_server::config::Config::for_tests(db);
                    config.workers = 1;
                    let app = trackerr_server::app::Application::build(config).await.expect("server builds");
                    tx.send(format!("http://{}", app.local_addr())).unwrap();
                    let _ = app.run_until_stopped(std::future::pending()).await;
                });
            });
            (Server::InProcess(handle), rx.recv().unwrap())
        }
    }
}

fn pose() -> Rigid {
    Rigid { rotation: rot_x(-20.0) * rot_y(10.0) * rot_z(15.0), translation: Vec3::new(-235.0, -140.0, -2200.0) }
}

fn pose_json(p: &Rigid) -> Value {
    let r = p.rotation;
    json!({
        "rotation": (0..3).map(|i| (0..3).map(|j| r[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "translation": [p.translation.x, p.translation.y, p.translation.z],
    })
}

/// The 22 active composite markers at `pose()`, with the systematic error
/// and a small deterministic perturbation (a realistic, non-exact frame).
fn composite_frame() -> Value {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../reference/bodies/composite.json"))
        .expect("composite.json");
    let tool = serde_json::from_str::<ToolSpec>(&text).unwrap().to_core().unwrap();
    let model = ErrorModel::paper_table3();
    let p = pose();
    let markers: BTreeMap<String, [f64; 3]> = tool
        .markers
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let (theta, phi) = theta_phi_deg(&p.rotate(&m.normal.unwrap()));
            let wiggle = 0.01 * ((i as f64) * 1.7).sin();
            let x = p.apply(&m.position) + model.systematic_at(theta, phi) + Vec3::repeat(wiggle);
            (m.id.clone(), [x.x, x.y, x.z])
        })
        .collect();
    json!({"tool": "composite", "markers": markers})
}

struct Stats {
    name: &'static str,
    n: usize,
    elapsed: Duration,
    sorted: Vec<Duration>,
}

impl Stats {
    fn pct(&self, q: f64) -> Duration {
        let i = ((self.sorted.len() as f64 * q).ceil() as usize).clamp(1, self.sorted.len()) - 1;
        self.sorted[i]
    }
}

fn us(d: Duration) -> String {
    format!("{:.0}", d.as_secs_f64() * 1e6)
}

/// Sends `n` (+ warm-up) sequential requests built by `make` and times each,
/// including reading the whole body; every answer must have `status`.
async fn run(name: &'static str, n: usize, status: u16, make: impl Fn() -> reqwest::RequestBuilder) -> Stats {
    for _ in 0..WARMUP {
        let r = make().send().await.expect("request");
        assert_eq!(r.status().as_u16(), status, "{name}");
        r.bytes().await.unwrap();
    }
    let mut times = Vec::with_capacity(n);
    let start = Instant::now();
    for _ in 0..n {
        let t = Instant::now();
        let r = make().send().await.expect("request");
        let code = r.status().as_u16();
        let body = r.bytes().await.unwrap();
        times.push(t.elapsed());
        assert_eq!(code, status, "{name}: {}", String::from_utf8_lossy(&body));
    }
    let elapsed = start.elapsed();
    times.sort();
    Stats { name, n, elapsed, sorted: times }
}

/// Mean time of `f` over `n` calls, in process (no HTTP, no JSON).
fn time_core(n: usize, mut f: impl FnMut()) -> Duration {
    for _ in 0..n.min(WARMUP) {
        f();
    }
    let start = Instant::now();
    for _ in 0..n {
        f();
    }
    start.elapsed() / n as u32
}

/// The core computations behind the two services, timed without the server.
fn core_timings(n: usize) -> (Duration, Duration) {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../reference/bodies/composite.json"))
        .expect("composite.json");
    let tool = serde_json::from_str::<ToolSpec>(&text).unwrap().to_core().unwrap();
    let model = ErrorModel::paper_table3();
    let frame = composite_frame();
    let measured: Vec<Vec3> = tool
        .markers
        .iter()
        .map(|m| {
            let v = &frame["markers"][&m.id];
            Vec3::new(v[0].as_f64().unwrap(), v[1].as_f64().unwrap(), v[2].as_f64().unwrap())
        })
        .collect();
    let seen = vec![true; tool.markers.len()];
    let f = model.systematic.as_ref().unwrap();
    let options = trackerr_core::correction::CorrectionOptions::default();
    let correct = time_core(n, || {
        std::hint::black_box(trackerr_core::correction::correct(&tool, &measured, &seen, f, &options).unwrap());
    });
    let tip = tool.tip.unwrap();
    let predict = time_core(n, || {
        std::hint::black_box(trackerr_core::prediction::predict_target(&tool, &pose(), &seen, &model, &tip).unwrap());
    });
    (correct, predict)
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    format!("{cpu}, {cores} cores available, Linux {}", kernel.trim())
}

fn main() {
    let args = parse_args();
    let dir = tempfile::tempdir().expect("temporary directory");
    let (server, address) = start_server(&args, dir.path());
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let client = reqwest::Client::builder().pool_max_idle_per_host(1).build().unwrap();
        let url = |p: &str| format!("{address}/api/v1{p}");
        let r = client.post(url("/trackers")).json(&json!({"name": "bench"})).send().await.unwrap();
        assert_eq!(r.status(), 201);
        let r = client.post(url("/trackers/bench/models")).json(&ErrorModel::paper_table3()).send().await.unwrap();
        assert_eq!(r.status(), 201);
        let id = r.json::<Value>().await.unwrap()["id"].clone();
        let r = client.put(url("/trackers/bench/active-model")).json(&json!({"model_id": id})).send().await.unwrap();
        assert_eq!(r.status(), 200);

        let correct_body = serde_json::to_vec(&composite_frame()).unwrap();
        let predict_body = serde_json::to_vec(
            &json!({"tool": "composite", "model": {"builtin": "paper-table3"}, "pose": pose_json(&pose())}),
        )
        .unwrap();
        // Sanity: one answer of each.
        let out: Value = client
            .post(url("/trackers/bench/correct"))
            .header("content-type", "application/json")
            .body(correct_body.clone())
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(out["corrected"].as_object().map(|m| m.len()), Some(22), "{out}");
        let etag = client.get(url("/trackers/bench/model")).send().await.unwrap().headers()["etag"].clone();

        let post = |path: &str, body: &Vec<u8>| {
            let (u, b, c) = (url(path), body.clone(), client.clone());
            move || c.post(&u).header("content-type", "application/json").body(b.clone())
        };
        let n = args.requests;
        let all = [
            run("POST /trackers/{t}/correct (22 markers)", n, 200, post("/trackers/bench/correct", &correct_body))
                .await,
            run("POST /predict (composite tip)", n, 200, post("/predict", &predict_body)).await,
            run("GET /trackers/{t}/model, If-None-Match (304)", n, 304, || {
                client.get(url("/trackers/bench/model")).header("if-none-match", etag.clone())
            })
            .await,
            run("GET /trackers/{t} (baseline: one small query)", n, 200, || client.get(url("/trackers/bench"))).await,
        ];
        println!("machine: {}", machine());
        println!(
            "server: {}",
            match &server {
                Server::Child(_) => format!("release binary {}", args.server.as_ref().unwrap().display()),
                Server::InProcess(_) => "in-process (same binary as the client)".into(),
            }
        );
        println!(
            "database: {}",
            args.db.as_deref().map_or("a fresh SQLite file", |u| u.split('?').next().unwrap_or(u))
        );
        println!("requests per endpoint: {n} sequential, one keep-alive connection, after {WARMUP} warm-up requests");
        println!();
        println!("| endpoint | p50 µs | p90 µs | p99 µs | p99.9 µs | max µs | req/s |");
        println!("|---|---:|---:|---:|---:|---:|---:|");
        for s in &all {
            println!(
                "| {} | {} | {} | {} | {} | {} | {:.0} |",
                s.name,
                us(s.pct(0.5)),
                us(s.pct(0.9)),
                us(s.pct(0.99)),
                us(s.pct(0.999)),
                us(*s.sorted.last().unwrap()),
                s.n as f64 / s.elapsed.as_secs_f64()
            );
        }
        let (correct, predict) = core_timings(n.min(20_000));
        println!();
        println!(
            "core only (in process, no HTTP/JSON/DB): correct() {:.1} µs, predict_target() {:.1} µs per call",
            correct.as_secs_f64() * 1e6,
            predict.as_secs_f64() * 1e6
        );
    });
    drop(server);
}
