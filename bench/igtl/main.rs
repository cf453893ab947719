//! Load client of the OpenIGTLink service (docs/performance.md,
//! "OpenIGTLink"). Starts the release server with `--igtl` on fresh ports
//! and database, creates tracker `bench` with `paper-table3` active, and
//! measures:
//!
//! 1. frames per second on one connection, pipelined (up to 64 frames in
//!    flight), for a 22-marker composite POINT frame and for a TRANSFORM
//!    frame, each answered with `<device>Corr` and `<device>Err`;
//! 2. round-trip latency (frame sent → its `Err` read) of 8 connections each
//!    sending a TRANSFORM (then a POINT) at 100 Hz, their phases spread over
//!    the 10 ms period, p50/p99/max;
//! 3. the proxy (`--igtl-upstream`): an upstream server in this process
//!    streams a TRANSFORM at 100 Hz to a second trackerr; a client of that
//!    trackerr times the upstream frame and its `Err` from the moment the
//!    upstream wrote the frame.
//!
//! ```text
//! cargo build --release -p trackerr-server
//! cargo run --release -p trackerr-tests --example igtl_bench -- [--frames N] [--seconds S] [--server PATH]
//! ```

use serde_json::json;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use trackerr_core::angles::theta_phi_deg;
use trackerr_core::geometry::{Rigid, Vec3, rot_x, rot_y, rot_z};
use trackerr_core::model::ErrorModel;
use trackerr_server::igtl::{Content, Message, PointElement, Timestamp, Transform, encode};
use trackerr_server::igtl_service::framer::{Event, Framer};

/// Frames in flight on the throughput connection.
const WINDOW: usize = 64;

struct Args {
    frames: usize,
    seconds: u64,
    server: PathBuf,
}

fn parse_args() -> Args {
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let mut args = Args { frames: 50_000, seconds: 10, server: root.join("target/release/trackerr") };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--frames" => {
                args.frames = it.next().and_then(|v| v.parse::<usize>().ok()).expect("--frames N").clamp(1, 10_000_000)
            }
            "--seconds" => {
                args.seconds = it.next().and_then(|v| v.parse::<u64>().ok()).expect("--seconds S").clamp(1, 600)
            }
            "--server" => args.server = PathBuf::from(it.next().expect("--server PATH")),
            other => panic!("unknown argument {other:?}"),
        }
    }
    assert!(args.server.exists(), "{} not found: cargo build --release -p trackerr-server", args.server.display());
    args
}

/// A `trackerr serve --igtl` child process, killed on drop.
struct Server {
    child: Child,
    http: String,
    igtl: String,
}

impl Server {
    fn start(bin: &PathBuf, dir: &std::path::Path, name: &str, extra: &[&str]) -> Self {
        let mut child = Command::new(bin)
            .args(["serve", "--create", "--bind", "127.0.0.1:0", "--workers", "1", "--igtl", "127.0.0.1:0"])
            .args(["--igtl-tracker", "bench", "--db"])
            .arg(dir.join(format!("{name}.db")))
            .arg("--web-dir")
            .arg(dir.join("no-web"))
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("starting the server");
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        out.read_line(&mut line).unwrap();
        let http = line.trim().strip_prefix("listening on ").expect("`listening on ADDR`").to_string();
        line.clear();
        out.read_line(&mut line).unwrap();
        let igtl =
            line.split(" on ").nth(1).and_then(|s| s.split_whitespace().next()).expect("igtl address").to_string();
        Server { child, http, igtl }
    }

    /// CPU time (user + system) the server has used, from `/proc/PID/stat` (clock ticks of 1/100 s).
    fn cpu_seconds(&self) -> f64 {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).unwrap_or_default();
        let after_name = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
        // utime and stime are fields 14 and 15 of the line: 11 and 12 after the name (from 0, the state).
        let fields: Vec<&str> = after_name.split_whitespace().collect();
        let tick = |i: usize| fields.get(i).and_then(|f| f.parse::<f64>().ok()).unwrap_or(0.0);
        (tick(11) + tick(12)) / 100.0
    }

    async fn activate_paper_model(&self) {
        let client = reqwest::Client::new();
        let api = format!("{}/api/v1", self.http);
        let ok = |r: reqwest::Response| assert!(r.status().is_success(), "{}", r.status());
        ok(client.post(format!("{api}/trackers")).json(&json!({"name": "bench"})).send().await.unwrap());
        let model = serde_json::to_value(ErrorModel::paper_table3()).unwrap();
        let r = client.post(format!("{api}/trackers/bench/models")).json(&model).send().await.unwrap();
        let id = r.json::<serde_json::Value>().await.unwrap()["id"].clone();
        let r = client.put(format!("{api}/trackers/bench/active-model")).json(&json!({"model_id": id})).send();
        ok(r.await.unwrap());
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn pose() -> Rigid {
    Rigid { rotation: rot_x(-20.0) * rot_y(10.0) * rot_z(15.0), translation: Vec3::new(-235.0, -140.0, -2200.0) }
}

fn message(content: Content) -> Vec<u8> {
    encode(&Message {
        version: 1,
        device_name: "composite".into(),
        timestamp: Timestamp { seconds: 0, fraction: 0 },
        message_id: 0,
        metadata: vec![],
        content,
    })
    .unwrap()
}

fn transform_frame() -> Vec<u8> {
    let p = pose();
    let mut matrix = [0f32; 12];
    for c in 0..4 {
        for r in 0..3 {
            matrix[c * 3 + r] = if c < 3 { p.rotation[(r, c)] } else { p.translation[r] } as f32;
        }
    }
    message(Content::Transform(Transform { matrix }))
}

/// The 22 composite markers at `pose()` with the systematic error and a small perturbation.
fn point_frame() -> Vec<u8> {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../reference/bodies/composite.json"))
        .expect("composite.json");
    let tool = serde_json::from_str::<trackerr_api::tool::ToolSpec>(&text).unwrap().to_core().unwrap();
    let (model, p) = (ErrorModel::paper_table3(), pose());
    let points = tool
        .markers
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let (theta, phi) = theta_phi_deg(&p.rotate(&m.normal.unwrap()));
            let x =
                p.apply(&m.position) + model.systematic_at(theta, phi) + Vec3::repeat(0.01 * (i as f64 * 1.7).sin());
            PointElement {
                name: m.id.clone(),
                group: String::new(),
                rgba: [0; 4],
                position: [x.x as f32, x.y as f32, x.z as f32],
                diameter: 0.0,
                owner: String::new(),
            }
        })
        .collect();
    message(Content::Point(points))
}

/// Reads messages from `stream` until `pred` has held `n` times.
async fn read_until(stream: &mut TcpStream, framer: &mut Framer, n: usize, pred: impl Fn(&Message) -> bool) {
    let mut seen = 0;
    while seen < n {
        while seen < n
            && let Some(event) = framer.next_event()
        {
            match event {
                Event::Message { message, .. } => {
                    if let Content::Status(s) = &message.content {
                        panic!("refused: {}", s.message);
                    }
                    seen += usize::from(pred(&message));
                }
                other => panic!("{other:?}"),
            }
        }
        if seen >= n {
            break;
        }
        assert!(framer.fill(stream).await.unwrap(), "the server closed the connection");
    }
}

fn is_err(m: &Message) -> bool {
    m.device_name.ends_with("Err")
}

/// Frames per second on one connection with `WINDOW` frames in flight.
async fn throughput(addr: &str, frame: &[u8], frames: usize) -> f64 {
    let stream = TcpStream::connect(addr).await.unwrap();
    stream.set_nodelay(true).unwrap();
    let (mut reader, mut writer) = stream.into_split();
    let frame = frame.to_vec();
    let window = std::sync::Arc::new(tokio::sync::Semaphore::new(WINDOW));
    let w = window.clone();
    let start = Instant::now();
    let sender = tokio::spawn(async move {
        for _ in 0..frames {
            w.acquire().await.unwrap().forget();
            writer.write_all(&frame).await.unwrap();
        }
        writer
    });
    let mut framer = Framer::new(Default::default());
    let mut answered = 0;
    while answered < frames {
        while let Some(event) = framer.next_event() {
            if let Event::Message { message, .. } = event {
                if is_err(&message) {
                    answered += 1;
                    window.add_permits(1);
                } else if let Content::Status(s) = &message.content {
                    panic!("refused: {}", s.message);
                }
            }
        }
        if answered < frames {
            assert!(framer.fill(&mut reader).await.unwrap(), "closed");
        }
    }
    let elapsed = start.elapsed();
    drop(sender.await.unwrap());
    frames as f64 / elapsed.as_secs_f64()
}

/// Round trips of `connections` clients each sending a frame at `hz` for `seconds`.
async fn paced(addr: &str, frame: &[u8], connections: usize, hz: u64, seconds: u64) -> Vec<Duration> {
    let mut tasks = Vec::new();
    let period = Duration::from_micros(1_000_000 / hz);
    for c in 0..connections {
        let (addr, frame) = (addr.to_string(), frame.to_vec());
        tasks.push(tokio::spawn(async move {
            let mut stream = TcpStream::connect(addr).await.unwrap();
            stream.set_nodelay(true).unwrap();
            let mut framer = Framer::new(Default::default());
            // Independent trackers are not in step: the connections' phases are spread over the period.
            tokio::time::sleep(period * c as u32 / connections as u32).await;
            let mut tick = tokio::time::interval(period);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            let mut times = Vec::new();
            let end = Instant::now() + Duration::from_secs(seconds);
            while Instant::now() < end {
                tick.tick().await;
                let t = Instant::now();
                stream.write_all(&frame).await.unwrap();
                read_until(&mut stream, &mut framer, 1, is_err).await;
                times.push(t.elapsed());
            }
            times
        }));
    }
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.unwrap());
    }
    all.sort();
    all
}

/// The proxy: the upstream frame and its Err at a client, timed from the upstream's write.
async fn proxy(
    bin: &PathBuf,
    dir: &std::path::Path,
    frame: &[u8],
    hz: u64,
    seconds: u64,
) -> (Vec<Duration>, Vec<Duration>) {
    let upstream = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let up = upstream.local_addr().unwrap().to_string();
    let server = Server::start(bin, dir, "proxy", &["--igtl-upstream", &up]);
    server.activate_paper_model().await;
    let (mut plus, _) = upstream.accept().await.unwrap();
    plus.set_nodelay(true).unwrap();
    let mut client = TcpStream::connect(&server.igtl).await.unwrap();
    client.set_nodelay(true).unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let mut framer = Framer::new(Default::default());
    let (mut relayed, mut answered) = (Vec::new(), Vec::new());
    let mut tick = tokio::time::interval(Duration::from_micros(1_000_000 / hz));
    let end = Instant::now() + Duration::from_secs(seconds);
    while Instant::now() < end {
        tick.tick().await;
        let t = Instant::now();
        plus.write_all(frame).await.unwrap();
        read_until(&mut client, &mut framer, 1, |m| m.device_name == "composite").await;
        relayed.push(t.elapsed());
        read_until(&mut client, &mut framer, 1, is_err).await;
        answered.push(t.elapsed());
    }
    relayed.sort();
    answered.sort();
    (relayed, answered)
}

fn pct(sorted: &[Duration], q: f64) -> f64 {
    let i = ((sorted.len() as f64 * q).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i].as_secs_f64() * 1e6
}

fn line(name: &str, t: &[Duration]) {
    println!(
        "{name:<44} n {:>6}  p50 {:>6.0} µs  p99 {:>6.0} µs  max {:>6.0} µs",
        t.len(),
        pct(t, 0.5),
        pct(t, 0.99),
        t.last().unwrap().as_secs_f64() * 1e6
    );
}

#[tokio::main(flavor = "current_thread")]
async fn main() {
    let args = parse_args();
    let dir = tempfile::tempdir().unwrap();
    println!(
        "machine: {} CPUs, load {}",
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    let server = Server::start(&args.server, dir.path(), "server", &[]);
    server.activate_paper_model().await;
    let (point, transform) = (point_frame(), transform_frame());
    // Warm the caches (tool, model, active id).
    throughput(&server.igtl, &transform, 2000).await;
    throughput(&server.igtl, &point, 2000).await;
    for (name, frame) in [("POINT, 22 markers", &point), ("TRANSFORM", &transform)] {
        let cpu = server.cpu_seconds();
        let rate = throughput(&server.igtl, frame, args.frames).await;
        let per_frame = (server.cpu_seconds() - cpu) / args.frames as f64;
        println!(
            "{name:<44} {:>8.0} frames/s on one connection ({} frames, {WINDOW} in flight); server CPU {:.1} µs/frame = {:.0} frames/s per core",
            rate,
            args.frames,
            per_frame * 1e6,
            1.0 / per_frame
        );
    }
    let times = paced(&server.igtl, &transform, 8, 100, args.seconds).await;
    line("8 connections × 100 Hz TRANSFORM, round trip", &times);
    let times = paced(&server.igtl, &point, 8, 100, args.seconds).await;
    line("8 connections × 100 Hz POINT 22, round trip", &times);
    let (relayed, answered) = proxy(&args.server, dir.path(), &transform, 100, args.seconds).await;
    line("proxy 100 Hz: upstream frame at the client", &relayed);
    line("proxy 100 Hz: its Err at the client", &answered);
}
