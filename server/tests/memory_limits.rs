//! The real binary under an address-space limit (`prlimit --as`): uploads
//! whose memory would follow `frames × tool markers` or a declared
//! `Content-Length`, and frame downloads whose JSON would be large, are
//! answered (4xx, or streamed) and the server keeps answering `/healthz`
//! (docs/reliability.md, "Memory").
//!
//! Each server runs with `MALLOC_ARENA_MAX=2` so that its address space at
//! rest is small and steady; the limit is that plus a margin per test.
//! Skipped, with a printed reason, where `prlimit` is missing.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const TRACKER: &str = "mem";
const MIB: u64 = 1 << 20;

/// A running `trackerr serve` in `dir` (the default database path there).
struct Server {
    child: Child,
    addr: String,
}

impl Server {
    /// Starts the server in `dir`, under an address-space limit of
    /// `limit_bytes` when given.
    fn start(dir: &Path, limit_bytes: Option<u64>, extra: &[&str]) -> Self {
        // TRACKERR_TEST_BIN runs these tests against another build (e.g. an older one, to see them fail).
        let exe = std::env::var("TRACKERR_TEST_BIN").unwrap_or_else(|_| env!("CARGO_BIN_EXE_trackerr").to_string());
        let mut command = match limit_bytes {
            Some(limit) => {
                let mut c = Command::new("prlimit");
                c.arg(format!("--as={limit}")).arg("--").arg(&exe);
                c
            }
            None => Command::new(&exe),
        };
        let mut child = command
            .args(["serve", "--bind", "127.0.0.1:0", "--workers", "1"])
            .args(extra)
            .current_dir(dir)
            .env_remove("TRACKERR_DB")
            .env_remove("TRACKERR_BIND")
            .env_remove("TRACKERR_WORKERS")
            .env_remove("TRACKERR_MAX_UPLOAD_SAMPLES")
            .env_remove("TRACKERR_MAX_TOOL_MARKERS")
            .env("MALLOC_ARENA_MAX", "2")
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start trackerr");
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        stdout.read_line(&mut line).expect("read stdout");
        let addr = line.trim().strip_prefix("listening on http://").unwrap_or_else(|| panic!("not started: {line:?}"));
        Self { addr: addr.to_string(), child }
    }

    /// The server's address space now (`VmSize`), bytes.
    fn vm_size(&self) -> u64 {
        self.vm("VmSize:")
    }

    /// A `/proc/<pid>/status` figure, bytes (0 when unreadable).
    fn vm(&self, key: &str) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).unwrap_or_default();
        let kb = status
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok());
        kb.unwrap_or(0) * 1024
    }

    /// One HTTP/1.1 request; (status, body with any chunked framing removed).
    fn request(&self, method: &str, path: &str, content_type: &str, body: &[u8]) -> (u16, Vec<u8>) {
        let mut stream = TcpStream::connect(&self.addr).expect("connect");
        stream.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
        write!(
            stream,
            "{method} {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\nContent-Type: {content_type}\r\n\
             Content-Length: {}\r\n\r\n",
            self.addr,
            body.len()
        )
        .unwrap();
        // A refused upload may be answered before the body is read; a broken pipe then is fine.
        let _ = stream.write_all(body);
        let mut response = Vec::new();
        let _ = stream.read_to_end(&mut response);
        let split = response.windows(4).position(|w| w == b"\r\n\r\n").unwrap_or_else(|| {
            panic!("no answer to {method} {path} (did the server die? alive: {})", self.alive_note())
        });
        let head = String::from_utf8_lossy(&response[..split]).to_string();
        let status = head.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("status code");
        let raw = &response[split + 4..];
        let body =
            if head.to_ascii_lowercase().contains("transfer-encoding: chunked") { dechunk(raw) } else { raw.to_vec() };
        (status, body)
    }

    fn alive_note(&self) -> String {
        Command::new("kill")
            .args(["-0", &self.child.id().to_string()])
            .status()
            .map_or("?".into(), |s| s.success().to_string())
    }

    /// Asserts that the server process runs and `/healthz` answers 200.
    fn assert_healthy(&mut self, after: &str) {
        assert!(self.child.try_wait().unwrap().is_none(), "the server died after {after}");
        let (status, body) = self.request("GET", "/healthz", "application/json", b"");
        assert_eq!(status, 200, "/healthz after {after}: {}", String::from_utf8_lossy(&body));
    }

    fn post_json(&self, path: &str, body: &serde_json::Value) -> (u16, String) {
        let (status, body) = self.request("POST", path, "application/json", body.to_string().as_bytes());
        (status, short(&body))
    }
}

/// The start of a body, for assertion messages.
fn short(body: &[u8]) -> String {
    String::from_utf8_lossy(&body[..body.len().min(600)]).into_owned()
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The body of a chunked transfer encoding.
fn dechunk(mut raw: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let Some(eol) = raw.windows(2).position(|w| w == b"\r\n") else { return out };
        let size = usize::from_str_radix(String::from_utf8_lossy(&raw[..eol]).trim(), 16).unwrap_or(0);
        if size == 0 {
            return out;
        }
        let start = eol + 2;
        out.extend_from_slice(&raw[start..(start + size).min(raw.len())]);
        raw = raw.get(start + size + 2..).unwrap_or(&[]);
    }
}

/// Whether `prlimit` can run here; prints why not.
fn have_prlimit() -> bool {
    let ok = Command::new("prlimit").arg("--version").stdout(Stdio::null()).status().is_ok_and(|s| s.success());
    if !ok {
        eprintln!("skipped: prlimit (util-linux) is not available");
    }
    ok
}

/// The address space of an idle server, measured once without a limit.
fn idle_vm_size(dir: &Path) -> u64 {
    let server = Server::start(dir, None, &[]);
    std::thread::sleep(Duration::from_millis(300));
    let vm = server.vm_size();
    assert!(vm > 0, "VmSize of the server");
    vm
}

/// A server in a new directory under an address-space limit of its idle
/// size + `margin_mib`, with the tracker [`TRACKER`]; `None` (skipped, with
/// the reason printed) without `prlimit`. Returns the idle size too.
fn limited_server_with_tracker(margin_mib: u64) -> Option<(tempfile::TempDir, Server, u64)> {
    if !have_prlimit() {
        return None;
    }
    let dir = tempfile::tempdir().unwrap();
    let idle = idle_vm_size(dir.path());
    let server = Server::start(dir.path(), Some(idle + margin_mib * MIB), &[]);
    let (status, body) = server.post_json("/api/v1/trackers", &serde_json::json!({"name": TRACKER}));
    assert_eq!(status, 201, "{body}");
    Some((dir, server, idle))
}

/// A C3D file (Intel, integer storage, scale 0.1, 100 Hz) of `labels` and
/// `frames` frames; point `i` of frame `j` is `point(j, i)` (in file units),
/// `None` for a missing sample. The frame count is in `POINT:LONG_FRAMES`.
fn c3d(labels: &[&str], frames: usize, point: impl Fn(usize, usize) -> Option<[i16; 3]>) -> Vec<u8> {
    let n = labels.len();
    let mut b = vec![0u8; 512];
    b[0] = 2;
    b[1] = 0x50;
    let word = |b: &mut Vec<u8>, k: usize, v: u16| b[2 * k..2 * k + 2].copy_from_slice(&v.to_le_bytes());
    word(&mut b, 1, n as u16);
    word(&mut b, 3, 1);
    word(&mut b, 4, frames.min(u16::MAX as usize) as u16);
    b[12..16].copy_from_slice(&0.1f32.to_le_bytes());
    b[20..24].copy_from_slice(&100.0f32.to_le_bytes());
    assert!(n <= 255, "one LABELS parameter");
    let mut p = vec![1u8, 80, 0, 0x54];
    let record = |p: &mut Vec<u8>, id: i8, name: &str, body: &[u8]| {
        p.push(name.len() as u8);
        p.push(id as u8);
        p.extend_from_slice(name.as_bytes());
        p.extend_from_slice(&((body.len() + 2) as i16).to_le_bytes());
        p.extend_from_slice(body);
    };
    record(&mut p, -1, "POINT", &[0]);
    record(&mut p, 1, "UNITS", &[0xFF, 1, 2, b'm', b'm', 0]);
    let mut l = vec![0xFFu8, 2, 8, n as u8];
    for label in labels {
        l.extend_from_slice(format!("{label:<8}").as_bytes());
    }
    l.push(0);
    record(&mut p, 1, "LABELS", &l);
    let mut f = vec![4u8, 0];
    f.extend_from_slice(&(frames as f32).to_le_bytes());
    f.push(0);
    record(&mut p, 1, "LONG_FRAMES", &f);
    let blocks = (p.len() + 1).div_ceil(512);
    p[2] = blocks as u8;
    p.resize(blocks * 512, 0);
    b.extend_from_slice(&p);
    word(&mut b, 8, 2 + blocks as u16);
    b.reserve(frames * n * 8);
    for j in 0..frames {
        for i in 0..n {
            let (xyz, residual) = point(j, i).map_or(([0; 3], -1i16), |xyz| (xyz, 0));
            for v in [xyz[0], xyz[1], xyz[2], residual] {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    b
}

/// A tool of `n` markers `M0`, `M1`, … on a non-collinear layout.
fn tool(name: &str, n: usize) -> serde_json::Value {
    let markers: Vec<serde_json::Value> = (0..n)
        .map(
            |k| serde_json::json!({"id": format!("M{k}"), "position": [k as f64, (k * k % 97) as f64, (k % 7) as f64]}),
        )
        .collect();
    serde_json::json!({"name": name, "units": "mm", "markers": markers})
}

fn upload_path(tool: &str, format: &str) -> String {
    format!("/api/v1/trackers/{TRACKER}/sessions?tool={tool}&format={format}")
}

/// A many-marker tool is refused (422 naming `markers`), a C3D whose
/// `frames × markers` grid is over the cap is refused (413 naming `frames`)
/// before anything is reserved, and the server survives both under a limit
/// far below what the grids would need.
#[test]
fn many_marker_tools_and_huge_grids_are_refused_within_an_address_space_limit() {
    let Some((_dir, mut server, _)) = limited_server_with_tracker(1024) else { return };

    // The issue's reproduction: a 20,000-marker tool (under the 1 MiB body
    // limit), then a small integer C3D with one matching point.
    let big_tool = tool("huge", 20_000);
    let (status, body) = server.post_json("/api/v1/tools", &big_tool);
    assert_eq!(status, 422, "{body}");
    assert!(body.contains(r#""field":"markers""#), "{body}");
    let small = c3d(&["M7"], 10_000, |j, _| Some([j as i16, 1, 2]));
    assert!(small.len() < 100_000);
    let (status, body) = server.request("POST", &upload_path("huge", "c3d"), "application/octet-stream", &small);
    assert_eq!(status, 404, "the tool was not stored: {}", short(&body));
    server.assert_healthy("a 20,000-marker tool and a small C3D");

    // A tool at the cap is accepted and the small C3D against it is stored
    // (10,000 × 256 samples, within the cap).
    let (status, body) = server.post_json("/api/v1/tools", &tool("wide", 256));
    assert_eq!(status, 201, "{body}");
    let (status, body) = server.request("POST", &upload_path("wide", "c3d"), "application/octet-stream", &small);
    assert_eq!(status, 201, "{}", short(&body));
    server.assert_healthy("a C3D against a 256-marker tool");

    // A 64 MB C3D against the built-in 22-marker composite: 8 million frames
    // × 22 markers would be 4.2 GB of frames.
    let composite: serde_json::Value =
        serde_json::from_str(include_str!("../../reference/bodies/composite.json")).unwrap();
    let label = composite["markers"][0]["id"].as_str().unwrap().to_string();
    let big = c3d(&[&label], 8_000_000, |j, _| (j % 2 == 0).then_some([1, 2, 3]));
    assert!(big.len() > 60_000_000);
    let (status, body) = server.request("POST", &upload_path("composite", "c3d"), "application/octet-stream", &big);
    let body = short(&body);
    assert_eq!(status, 413, "{body}");
    assert!(body.contains(r#""field":"frames""#) && body.contains("--max-upload-samples"), "{body}");
    server.assert_healthy("a 64 MB C3D against the composite");
    let (status, list) =
        server.request("GET", &format!("/api/v1/trackers/{TRACKER}/sessions"), "application/json", b"");
    assert_eq!(status, 200);
    let list: serde_json::Value = serde_json::from_slice(&list).unwrap();
    assert_eq!(list.as_array().unwrap().len(), 1, "only the accepted session is stored");
}

/// Eight connections declaring 512 MiB bodies (the upload limit) and sending
/// a few bytes each: the server reserves nothing from the declared length,
/// so under a limit far below 8 × 512 MiB it keeps answering.
#[test]
fn declared_content_lengths_reserve_nothing_within_an_address_space_limit() {
    let Some((_dir, mut server, _)) = limited_server_with_tracker(1024) else { return };
    let mut idle = Vec::new();
    for _ in 0..8 {
        let mut stream = TcpStream::connect(&server.addr).unwrap();
        write!(
            stream,
            "POST {} HTTP/1.1\r\nHost: {}\r\nContent-Type: text/csv\r\nContent-Length: {}\r\n\r\nframe,time",
            upload_path("standard-pointer", "csv-wide"),
            server.addr,
            512u64 * MIB
        )
        .unwrap();
        stream.flush().unwrap();
        idle.push(stream);
    }
    // Give the server time to reach the body of every connection.
    let deadline = Instant::now() + Duration::from_millis(1500);
    while Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
        assert!(server.child.try_wait().unwrap().is_none(), "the server died with idle uploads");
    }
    server.assert_healthy("eight connections declaring 512 MiB");
    let (status, _) = server.request("GET", "/api/v1/tools/composite", "application/json", b"");
    assert_eq!(status, 200);
    drop(idle);
    server.assert_healthy("the idle uploads closed");
}

/// The frames of a session of 8 million samples (40,000 frames of a
/// 200-marker tool, 3 markers seen a frame, stored compactly) are streamed
/// from the stored frames: a server restarted under a limit that holds them
/// but not the decoded grid (25 bytes a sample) answers the whole document
/// and keeps answering.
#[test]
fn large_frame_downloads_stream_within_an_address_space_limit() {
    if !have_prlimit() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let idle = idle_vm_size(dir.path());
    let (markers, frames) = (200usize, 40_000usize);
    let session = {
        let server = Server::start(dir.path(), None, &[]);
        let (status, body) = server.post_json("/api/v1/trackers", &serde_json::json!({"name": TRACKER}));
        assert_eq!(status, 201, "{body}");
        let (status, body) = server.post_json("/api/v1/tools", &tool("many", markers));
        assert_eq!(status, 201, "{body}");
        let mut csv = String::from("frame,time,marker,x,y,z\n");
        for j in 0..frames {
            for (k, p) in [(0usize, [0.0, 0.0, 0.0]), (1, [1.0, 1.0, 1.0]), (2, [2.0, 4.0, 2.0])] {
                let t = j as f64 / 100.0;
                csv.push_str(&format!("{j},{t},M{k},{},{},{}\n", p[0] - 805.25, p[1] + 0.5, p[2] - 2206.125));
            }
        }
        let (status, answer) = server.request("POST", &upload_path("many", "csv-long"), "text/csv", csv.as_bytes());
        assert_eq!(status, 201, "{}", short(&answer));
        let v: serde_json::Value = serde_json::from_slice(&answer).unwrap();
        v["id"].as_i64().unwrap()
    };
    let limit = std::env::var("TRACKERR_TEST_FRAMES_MIB").ok().and_then(|v| v.parse::<u64>().ok()).unwrap_or(128);
    let mut server = Server::start(dir.path(), (limit > 0).then_some(idle + limit * MIB), &[]);
    let (status, body) = server.request("GET", &format!("/api/v1/sessions/{session}/frames"), "application/json", b"");
    eprintln!("idle {} MiB, peak {} MiB", idle / MIB, server.vm("VmPeak:") / MIB);
    assert_eq!(status, 200, "{}", short(&body));
    assert!(body.starts_with(br#"{"kind":"markers","markers":["M0","M1","M2""#), "{}", short(&body));
    assert!(body.ends_with(b"null]}]}"), "the document is complete");
    let doc: serde_json::Value = serde_json::from_slice(&body).expect("the streamed document is JSON");
    drop(body);
    let got = doc["frames"].as_array().unwrap();
    assert_eq!(got.len(), frames);
    assert_eq!(got[frames - 1]["positions"][2], serde_json::json!([2.0 - 805.25, 4.5, 2.0 - 2206.125]));
    assert_eq!(got[7]["positions"].as_array().unwrap().len(), markers);
    drop(doc);
    server.assert_healthy("a streamed download of 8 million samples");
}

/// The soak version of the tests above, run by `bench/memory_soak.sh` (not in
/// CI: it runs for `TRACKERR_SOAK_SECONDS`, 120 by default). One server under
/// an address-space limit of idle + 1 GiB takes, round after round, a
/// 20,000-marker tool, a 64 MB C3D against the composite, eight connections
/// declaring 512 MiB, and a full download of a 3-million-sample session. It
/// must answer each as in the bounded tests, stay healthy, and not grow: its
/// resident memory after the last round is within 64 MiB of the first.
#[test]
#[ignore = "soak: minutes long; bench/memory_soak.sh runs it and docs/reliability.md has its figures"]
fn soak_hostile_uploads_within_an_address_space_limit() {
    let seconds = std::env::var("TRACKERR_SOAK_SECONDS").ok().and_then(|v| v.parse::<u64>().ok()).unwrap_or(120);
    let Some((_dir, mut server, idle)) = limited_server_with_tracker(1024) else { return };
    let (status, body) = server.post_json("/api/v1/tools", &tool("many", 200));
    assert_eq!(status, 201, "{body}");
    let mut csv = String::from("frame,time,marker,x,y,z\n");
    for j in 0..15_000 {
        csv.push_str(&format!("{j},{},M0,1,2,3\n", j as f64 / 100.0));
    }
    let (status, answer) = server.request("POST", &upload_path("many", "csv-long"), "text/csv", csv.as_bytes());
    assert_eq!(status, 201, "{}", short(&answer));
    let session = serde_json::from_slice::<serde_json::Value>(&answer).unwrap()["id"].as_i64().unwrap();

    let composite: serde_json::Value =
        serde_json::from_str(include_str!("../../reference/bodies/composite.json")).unwrap();
    let label = composite["markers"][0]["id"].as_str().unwrap().to_string();
    let big = c3d(&[&label], 8_000_000, |j, _| (j % 2 == 0).then_some([1, 2, 3]));
    let huge_tool = tool("huge", 20_000);
    let started = Instant::now();
    let (mut rounds, mut first_rss) = (0u64, 0u64);
    while rounds == 0 || started.elapsed() < Duration::from_secs(seconds) {
        let (status, body) = server.post_json("/api/v1/tools", &huge_tool);
        assert_eq!(status, 422, "{body}");
        let (status, body) = server.request("POST", &upload_path("composite", "c3d"), "application/octet-stream", &big);
        assert_eq!(status, 413, "{}", short(&body));
        let idle_uploads: Vec<TcpStream> = (0..8)
            .map(|_| {
                let mut stream = TcpStream::connect(&server.addr).unwrap();
                write!(
                    stream,
                    "POST {} HTTP/1.1\r\nHost: {}\r\nContent-Type: text/csv\r\nContent-Length: {}\r\n\r\nframe",
                    upload_path("standard-pointer", "csv-wide"),
                    server.addr,
                    512u64 * MIB
                )
                .unwrap();
                stream
            })
            .collect();
        let (status, body) =
            server.request("GET", &format!("/api/v1/sessions/{session}/frames"), "application/json", b"");
        assert_eq!(status, 200, "{}", short(&body));
        drop(idle_uploads);
        server.assert_healthy(&format!("round {rounds}"));
        rounds += 1;
        if rounds == 1 {
            first_rss = server.vm("VmRSS:");
        }
    }
    let (last_rss, peak_rss) = (server.vm("VmRSS:"), server.vm("VmHWM:"));
    eprintln!(
        "soak: {rounds} rounds in {:.0} s; idle address space {} MiB, limit idle + 1024 MiB; \
         resident after round 1 {} MiB, at the end {} MiB, peak {} MiB",
        started.elapsed().as_secs_f64(),
        idle / MIB,
        first_rss / MIB,
        last_rss / MIB,
        peak_rss / MIB
    );
    assert!(last_rss <= first_rss + 64 * MIB, "resident memory grew from {first_rss} to {last_rss} bytes");
}
