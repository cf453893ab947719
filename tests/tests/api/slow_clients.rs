//! Connections and slow clients (docs/reliability.md, "Connections and slow
//! clients"): header-read timeout, slow request bodies, the per-address
//! connection cap, the real-time permit pool, problem+json 414/431 and
//! `OPTIONS`. Raw `TcpStream` clients on loopback, small limits, bounded
//! counts and generous time margins.

use serde_json::{Value, json};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use trackerr_core::geometry::Vec3;
use trackerr_core::model::ErrorModel;
use trackerr_tests::{TestApp, error_fields, expect_problem, read_json, spawn_app, spawn_app_with};

/// Extra time allowed over a limit on a loaded 2-core machine.
const MARGIN: Duration = Duration::from_secs(5);

async fn connect(app: &TestApp) -> TcpStream {
    TcpStream::connect(app.socket_addr()).await.expect("connect")
}

/// Reads until the server closes the connection (EOF or reset), at most until
/// `deadline`; `None` when it is still open then.
async fn read_until_closed(stream: &mut TcpStream, deadline: Instant) -> Option<String> {
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, stream.read(&mut buf)).await {
            Err(_) => return None,
            Ok(Ok(0) | Err(_)) => return Some(String::from_utf8_lossy(&out).into_owned()),
            Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
        }
    }
}

/// The status and JSON body of a raw HTTP/1.1 answer.
fn parse_answer(text: &str) -> (u16, String, Value) {
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or_else(|| panic!("no complete head in {text:?}"));
    let status = head.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("a status code");
    (status, head.to_ascii_lowercase(), serde_json::from_str(body).unwrap_or(Value::Null))
}

/// The value of an unlabelled or labelled sample in a Prometheus text.
fn metric(text: &str, sample: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(sample).and_then(|rest| rest.strip_prefix(' ')))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no sample {sample} in\n{text}"))
}

async fn create_tracker(app: &TestApp, name: &str) {
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": name})).await.status(), 201);
}

/// The head of a session upload of `len` bytes (the builtin composite tool).
fn upload_head(app: &TestApp, tracker: &str, len: usize) -> String {
    format!(
        "POST /api/v1/trackers/{tracker}/sessions?tool=composite HTTP/1.1\r\nHost: {}\r\n\
         Content-Type: application/json\r\nContent-Length: {len}\r\n\r\n",
        app.socket_addr()
    )
}

#[tokio::test]
async fn slow_header_lines_are_closed_within_the_header_timeout() {
    let timeout = Duration::from_secs(1);
    let app = spawn_app_with(|c| c.header_read_timeout = timeout).await;
    let host = app.socket_addr();
    let start = Instant::now();
    let clients: Vec<_> = (0..20)
        .map(|i| {
            let host = host.clone();
            tokio::spawn(async move {
                let mut stream = TcpStream::connect(&host).await.expect("connect");
                stream.write_all(format!("GET /healthz HTTP/1.1\r\nHost: {host}\r\n").as_bytes()).await.unwrap();
                // One header line every 200 ms, never the blank line; stop when the server closes.
                let deadline = Instant::now() + timeout + MARGIN;
                let mut buf = [0u8; 256];
                for line in 0.. {
                    if Instant::now() > deadline {
                        return None;
                    }
                    match tokio::time::timeout(Duration::from_millis(200), stream.read(&mut buf)).await {
                        Ok(Ok(0) | Err(_)) => return Some(Instant::now()),
                        Ok(Ok(n)) => panic!("client {i}: unexpected answer {:?}", String::from_utf8_lossy(&buf[..n])),
                        Err(_) => {}
                    }
                    if stream.write_all(format!("X-Slow-{line}: {i}\r\n").as_bytes()).await.is_err() {
                        return Some(Instant::now());
                    }
                }
                None
            })
        })
        .collect();
    // Meanwhile the server answers.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(app.get("/healthz").await.status(), 200);
    for client in clients {
        let closed = client.await.unwrap().expect("a slow head is closed by the server");
        let after = closed - start;
        assert!(after >= timeout - Duration::from_millis(100), "closed after {after:?}, before the timeout");
        assert!(after <= timeout + MARGIN, "closed after {after:?}");
    }
    assert_eq!(app.get("/healthz").await.status(), 200);
    let text = app.get("/metrics").await.text().await.unwrap();
    assert!(metric(&text, "trackerr_header_timeouts_total") >= 20.0, "{text}");
}

#[tokio::test]
async fn slow_bodies_are_answered_408_within_the_limits() {
    let (idle, grace, min_rate) = (Duration::from_secs(1), Duration::from_secs(1), 1000);
    let app = spawn_app_with(|c| {
        c.body_idle_timeout = idle;
        c.body_rate_grace = grace;
        c.body_min_rate = min_rate;
    })
    .await;
    create_tracker(&app, "t").await;

    // A stalled upload: part of the body, then nothing.
    let start = Instant::now();
    let mut stalled = connect(&app).await;
    stalled.write_all(upload_head(&app, "t", 1000).as_bytes()).await.unwrap();
    stalled.write_all(b"{\"frames\": [").await.unwrap();
    let answer = read_until_closed(&mut stalled, start + idle + MARGIN).await.expect("answered and closed in time");
    assert!(start.elapsed() >= idle - Duration::from_millis(100), "cut off before the idle limit");
    let (status, head, problem) = parse_answer(&answer);
    assert_eq!(status, 408, "{answer}");
    assert!(head.contains("content-type: application/problem+json"), "{head}");
    assert!(head.contains("connection: close"), "{head}");
    assert_eq!(error_fields(&problem), ["body"]);
    assert!(problem["detail"].as_str().unwrap().contains("no byte of the request body arrived for 1 s"), "{problem}");

    // A trickle: one byte every 100 ms (10 bytes/s), never idle for the limit.
    let start = Instant::now();
    let mut trickle = connect(&app).await;
    trickle.write_all(upload_head(&app, "t", 1000).as_bytes()).await.unwrap();
    let deadline = start + grace + MARGIN;
    let mut answer = None;
    while Instant::now() < deadline {
        if trickle.write_all(b" ").await.is_err() {
            break;
        }
        let mut buf = [0u8; 4096];
        if let Ok(Ok(n)) = tokio::time::timeout(Duration::from_millis(100), trickle.read(&mut buf)).await {
            let mut text = String::from_utf8_lossy(&buf[..n]).into_owned();
            text += &read_until_closed(&mut trickle, deadline).await.expect("closed after the answer");
            answer = Some(text);
            break;
        }
    }
    let answer = answer.expect("the trickle is answered in time");
    let (status, _, problem) = parse_answer(&answer);
    assert_eq!(status, 408, "{answer}");
    assert_eq!(problem["detail"], "request body slower than 1000 bytes/s", "{problem}");

    // Outside uploads too (a JSON body under the request timeout).
    let mut json_body = connect(&app).await;
    let head = format!(
        "POST /api/v1/trackers HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\nContent-Length: 50\r\n\r\n{{",
        app.socket_addr()
    );
    json_body.write_all(head.as_bytes()).await.unwrap();
    let answer = read_until_closed(&mut json_body, Instant::now() + idle + MARGIN).await.expect("answered in time");
    assert_eq!(parse_answer(&answer).0, 408, "{answer}");

    let text = app.get("/metrics").await.text().await.unwrap();
    assert!(metric(&text, "trackerr_slow_bodies_total{reason=\"idle\"}") >= 2.0, "{text}");
    assert!(metric(&text, "trackerr_slow_bodies_total{reason=\"too_slow\"}") >= 1.0, "{text}");
    // Nothing was stored.
    let sessions: Value = app.get("/api/v1/trackers/t/sessions").await.json().await.unwrap();
    assert_eq!(sessions.as_array().map(Vec::len), Some(0), "{sessions}");
}

#[tokio::test]
async fn connections_beyond_the_per_address_cap_are_refused() {
    let app = spawn_app_with(|c| c.max_connections_per_address = 5).await;
    // Raw connections only until the refusal (a client's idle keep-alive connection would take a slot).
    let mut open = Vec::new();
    for _ in 0..5 {
        let mut stream = connect(&app).await;
        // Each connection is in use: a request answered, the connection kept alive.
        stream
            .write_all(format!("GET /healthz HTTP/1.1\r\nHost: {}\r\n\r\n", app.socket_addr()).as_bytes())
            .await
            .unwrap();
        let mut buf = [0u8; 1024];
        let n = tokio::time::timeout(MARGIN, stream.read(&mut buf)).await.expect("answered").unwrap();
        assert!(String::from_utf8_lossy(&buf[..n]).starts_with("HTTP/1.1 200"), "a connection under the cap is served");
        open.push(stream);
    }
    let mut refused = connect(&app).await;
    let answer = read_until_closed(&mut refused, Instant::now() + MARGIN).await.expect("refused at once and closed");
    let (status, head, problem) = parse_answer(&answer);
    assert_eq!(status, 503, "{answer}");
    assert!(head.contains("content-type: application/problem+json") && head.contains("connection: close"), "{head}");
    assert!(problem["detail"].as_str().unwrap().contains("the limit is 5"), "{problem}");

    // Closing connections frees their slots.
    drop(open);
    let fresh = reqwest::Client::new();
    let deadline = Instant::now() + MARGIN;
    let metrics = loop {
        match fresh.get(app.url("/metrics")).send().await {
            Ok(r) if r.status() == 200 => break r.text().await.unwrap(),
            _ if Instant::now() < deadline => tokio::time::sleep(Duration::from_millis(50)).await,
            other => panic!("no slot freed: {other:?}"),
        }
    };
    // Only this test refuses connections in this process.
    let refused = metric(&metrics, "trackerr_connections_refused_total{reason=\"per_address_limit\"}");
    assert!(refused >= 1.0, "the refusal is counted: {refused}");
}

#[tokio::test]
async fn realtime_routes_answer_while_uploads_hold_every_general_permit() {
    let app = spawn_app_with(|c| {
        c.max_in_flight = 4;
        c.body_idle_timeout = Duration::from_secs(60);
        c.body_min_rate = 0;
    })
    .await;
    create_tracker(&app, "t").await;
    let model = serde_json::to_value(ErrorModel::independent(Vec3::new(0.02, 0.03, 0.1))).unwrap();
    let record: Value = app.post_json("/api/v1/trackers/t/models", &model).await.json().await.unwrap();
    let activate = app.client.put(app.url("/api/v1/trackers/t/active-model")).json(&json!({"model_id": record["id"]}));
    assert_eq!(activate.send().await.unwrap().status(), 200);

    // Four uploads that send their head and then hold on, each holding a general permit.
    let mut uploads = Vec::new();
    for _ in 0..4 {
        let mut stream = connect(&app).await;
        stream.write_all(upload_head(&app, "t", 1 << 20).as_bytes()).await.unwrap();
        stream.write_all(b"{").await.unwrap();
        uploads.push(stream);
    }
    // The general pool is exhausted (bounded wait until all four handlers run) ...
    let deadline = Instant::now() + MARGIN;
    loop {
        let status = app.get("/api/v1/tools").await.status();
        if status == 503 {
            break;
        }
        assert!(Instant::now() < deadline, "the uploads never held every general permit (last {status})");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // ... and the real-time routes are still served.
    assert_eq!(app.get("/healthz").await.status(), 200);
    assert_eq!(app.get("/api/v1/trackers/t/model").await.status(), 200);
    let tool = read_json("reference/bodies/composite.json");
    let markers: serde_json::Map<String, Value> = tool["markers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["id"].as_str().unwrap().to_string(), m["position"].clone()))
        .collect();
    let correct = app.post_json("/api/v1/trackers/t/correct", &json!({"tool": "composite", "markers": markers})).await;
    assert_eq!(correct.status(), 200, "{}", correct.text().await.unwrap());
    let pose = json!({"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "translation": [0, 0, -2000]});
    let predict = app
        .post_json("/api/v1/predict", &json!({"tool": "composite", "model": {"builtin": "paper-table3"}, "pose": pose}))
        .await;
    assert_eq!(predict.status(), 200, "{}", predict.text().await.unwrap());
    expect_problem(app.get("/api/v1/tools").await, 503).await;

    // Closing the uploads gives the permits back.
    drop(uploads);
    let deadline = Instant::now() + MARGIN;
    while app.get("/api/v1/tools").await.status() != 200 {
        assert!(Instant::now() < deadline, "the permits were not released");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test]
async fn oversized_heads_are_problem_json() {
    let app = spawn_app_with(|c| {
        c.max_uri_bytes = 1024;
        c.max_header_bytes = 2048;
    })
    .await;
    let long = format!("/api/v1/tools?pad={}", "a".repeat(1100));
    let problem = expect_problem(app.get(&long).await, 414).await;
    assert_eq!(error_fields(&problem), ["uri"]);
    assert!(problem["detail"].as_str().unwrap().contains("the limit is 1024"), "{problem}");
    let big = app.client.get(app.url("/api/v1/tools")).header("x-big", "b".repeat(2100)).send().await.unwrap();
    let problem = expect_problem(big, 431).await;
    assert_eq!(error_fields(&problem), ["headers"]);
    assert!(problem["detail"].as_str().unwrap().contains("x-big"), "{problem}");
    // Under the limits the same requests are served.
    assert_eq!(app.get(&format!("/api/v1/tools?pad={}", "a".repeat(900))).await.status(), 200);
    let ok = app.client.get(app.url("/api/v1/tools")).header("x-big", "b".repeat(1500)).send().await.unwrap();
    assert_eq!(ok.status(), 200);

    // Heads hyper refuses itself (more than 100 fields, a target over 65,534
    // bytes, a line that does not parse): its empty answers, rewritten.
    let host = app.socket_addr();
    let many: String = (0..120).map(|i| format!("x-f{i}: 1\r\n")).collect();
    for (head, status, field) in [
        (format!("GET /api/v1/tools HTTP/1.1\r\nHost: {host}\r\n{many}\r\n"), 431, "headers"),
        (format!("GET /{} HTTP/1.1\r\nHost: {host}\r\n\r\n", "a".repeat(70_000)), 414, "uri"),
        (format!("GET /api/v1/tools HTTP/1.1\r\nHost: {host}\r\nno colon here\r\n\r\n"), 400, "head"),
    ] {
        let mut stream = connect(&app).await;
        stream.write_all(head.as_bytes()).await.unwrap();
        let answer = read_until_closed(&mut stream, Instant::now() + MARGIN).await.expect("answered and closed");
        let (got, head, problem) = parse_answer(&answer);
        assert_eq!(got, status, "{answer}");
        assert!(head.contains("content-type: application/problem+json"), "{head}");
        assert_eq!(error_fields(&problem), [field], "{problem}");
        assert_eq!(problem["status"], status);
    }
}

#[tokio::test]
async fn options_answers_204_with_the_allowed_methods() {
    let app = spawn_app().await;
    for (path, methods) in [
        ("/api/v1/trackers", &["GET", "POST"][..]),
        ("/api/v1/trackers/t/correct", &["POST"][..]),
        ("/healthz", &["GET"][..]),
    ] {
        let r = app.client.request(reqwest::Method::OPTIONS, app.url(path)).send().await.unwrap();
        assert_eq!(r.status(), 204, "OPTIONS {path}");
        let allow: Vec<String> =
            r.headers()["allow"].to_str().unwrap().split(',').map(|m| m.trim().to_string()).collect();
        for m in methods.iter().chain(&["OPTIONS"]) {
            assert!(allow.iter().any(|a| a == m), "OPTIONS {path}: Allow {allow:?} lacks {m}");
        }
        assert!(!allow.iter().any(|a| a == "DELETE"), "OPTIONS {path}: Allow {allow:?}");
        assert!(
            r.headers().keys().all(|k| !k.as_str().starts_with("access-control-")),
            "no CORS headers: {:?}",
            r.headers()
        );
        assert!(r.bytes().await.unwrap().is_empty());
    }
    // Unknown paths keep their 404, other methods their 405.
    expect_problem(app.client.request(reqwest::Method::OPTIONS, app.url("/api/v1/nothing")).send().await.unwrap(), 404)
        .await;
    expect_problem(app.client.delete(app.url("/api/v1/trackers")).send().await.unwrap(), 405).await;
}
