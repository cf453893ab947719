//! The real binary: `trackerr serve` from an empty working directory prints
//! its address, serves a canonical tool, and exits 0 on SIGTERM.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A minimal HTTP/1.1 GET (the server answers with a content length).
fn http_get(addr: &str, path: &str) -> (u16, String) {
    let mut stream = TcpStream::connect(addr).expect("connect");
    stream.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(stream, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).expect("read response");
    let (head, body) = response.split_once("\r\n\r\n").expect("headers end");
    let status = head.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("status code");
    (status, body.to_string())
}

#[test]
fn serve_prints_address_answers_and_stops_on_sigterm() {
    let cwd = tempfile::tempdir().unwrap();
    let db = cwd.path().join("nested/dir/trackerr.db");
    let mut child = Command::new(env!("CARGO_BIN_EXE_trackerr"))
        .args(["serve", "--create", "--bind", "127.0.0.1:0", "--db"])
        .arg(&db)
        .current_dir(cwd.path())
        .env_remove("TRACKERR_DB")
        .env_remove("TRACKERR_BIND")
        .env_remove("TRACKERR_WEB_DIR")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start trackerr");
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).expect("read stdout");
    let addr = line.trim().strip_prefix("listening on http://").unwrap_or_else(|| panic!("unexpected line {line:?}"));
    assert!(!addr.ends_with(":0"), "the real port is printed: {addr}");
    assert!(db.exists(), "database created with its directory");

    let (status, body) = http_get(addr, "/api/v1/tools/composite");
    assert_eq!(status, 200, "{body}");
    let served: serde_json::Value = serde_json::from_str(&body).unwrap();
    let file: serde_json::Value = serde_json::from_str(include_str!("../../reference/bodies/composite.json")).unwrap();
    assert_eq!(served, file);

    let killed = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().expect("run kill");
    assert!(killed.success());
    let deadline = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            child.kill().ok();
            panic!("trackerr did not exit after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "exit status {status:?}");
    assert_eq!(std::fs::read_dir(cwd.path()).unwrap().count(), 1, "nothing written outside --db");
}
