//! The real binary: `trackerr token create|list|revoke`, and `serve` on a
//! non-loopback address refusing to start without a token.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn trackerr(args: &[&str], db: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trackerr"))
        .args(args)
        .arg("--db")
        .arg(db)
        .arg("--create")
        .env_remove("TRACKERR_DB")
        .env_remove("TRACKERR_DATABASE_URL")
        .env_remove("TRACKERR_BIND")
        .output()
        .expect("run trackerr")
}

/// `trackerr` with the database named by `TRACKERR_DATABASE_URL` only.
fn trackerr_by_url(args: &[&str], url: &str) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trackerr"))
        .args(args)
        .env_remove("TRACKERR_DB")
        .env("TRACKERR_DATABASE_URL", url)
        .env_remove("TRACKERR_BIND")
        .output()
        .expect("run trackerr")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn create_list_revoke() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.db");
    let token = create_list_revoke_with(|args| trackerr(args, &db));
    let raw = std::fs::read(&db).unwrap();
    assert!(!raw.windows(token.len()).any(|w| w == token.as_bytes()), "only the hash is stored");
}

/// The same commands on PostgreSQL, the database given by `TRACKERR_DATABASE_URL`
/// (skipped without a test cluster, see `store::postgres::testing`).
#[test]
fn create_list_revoke_on_postgres() {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let Some(db) = runtime.block_on(trackerr_server::store::postgres::testing::fresh()) else { return };
    let token = create_list_revoke_with(|args| trackerr_by_url(args, &db.url));
    let stored: Vec<String> = runtime.block_on(async {
        use sqlx::Connection;
        let mut conn = sqlx::PgConnection::connect(&db.url).await.unwrap();
        sqlx::query_scalar("SELECT hash FROM tokens").fetch_all(&mut conn).await.unwrap()
    });
    assert_eq!(stored.len(), 2);
    assert!(stored.iter().all(|h| !h.contains(&token[4..])), "only the hash is stored");

    // The two variables must agree.
    let out = Command::new(env!("CARGO_BIN_EXE_trackerr"))
        .args(["token", "list"])
        .env("TRACKERR_DB", "elsewhere.db")
        .env("TRACKERR_DATABASE_URL", &db.url)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("name different databases"), "{}", text(&out.stderr));
}

/// create, a refused duplicate and scope, list, revoke through `trackerr`; the lab token.
fn create_list_revoke_with(trackerr: impl Fn(&[&str]) -> Output) -> String {
    let out = trackerr(&["token", "create", "--scope", "lab", "--name", "lab-1"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let token = text(&out.stdout).trim().to_string();
    assert!(token.starts_with("trk_") && token.len() == 68, "{token:?}");

    let again = trackerr(&["token", "create", "--scope", "lab", "--name", "lab-1"]);
    assert!(!again.status.success());
    assert!(text(&again.stderr).contains("already exists"), "{}", text(&again.stderr));
    let bad = trackerr(&["token", "create", "--scope", "root", "--name", "x"]);
    assert!(!bad.status.success());
    assert!(text(&bad.stderr).contains("scope"), "{}", text(&bad.stderr));

    let out = trackerr(&["token", "create", "--scope", "reader", "--name", "nav"]);
    assert!(out.status.success());
    let listed = trackerr(&["token", "list"]);
    assert!(listed.status.success());
    let listing = text(&listed.stdout);
    assert!(listing.contains("lab-1") && listing.contains("nav") && listing.contains("reader"), "{listing}");
    assert!(!listing.contains(&token), "the token itself is never listed");

    let revoked = trackerr(&["token", "revoke", "lab-1"]);
    assert!(revoked.status.success(), "{}", text(&revoked.stderr));
    let listing = text(&trackerr(&["token", "list"]).stdout);
    let line = listing.lines().find(|l| l.starts_with("lab-1")).unwrap();
    assert!(!line.trim_end().ends_with('-'), "revocation time shown: {line}");
    assert!(!trackerr(&["token", "revoke", "lab-1"]).status.success());
    token
}

/// The status of a minimal HTTP/1.1 GET.
fn http_get(addr: &str, path: &str) -> u16 {
    let mut stream = TcpStream::connect(addr).expect("connect");
    stream.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(stream, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).expect("read response");
    response.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("status code")
}

fn serve_public(db: &Path) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_trackerr"))
        // Plain HTTP off loopback needs a TLS proxy in front (here a made-up one; loopback peers are local).
        .args(["serve", "--create", "--bind", "0.0.0.0:0", "--behind-proxy", "10.0.0.2", "--db"])
        .arg(db)
        .env_remove("TRACKERR_DB")
        .env_remove("TRACKERR_BIND")
        .env_remove("TRACKERR_WEB_DIR")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start trackerr")
}

fn wait(child: &mut std::process::Child) -> std::process::ExitStatus {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() > deadline {
            child.kill().ok();
            panic!("trackerr did not exit");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn serve_on_a_public_address_needs_a_token() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.db");
    let out = serve_public(&db).wait_with_output().unwrap();
    assert!(!out.status.success());
    let stderr = text(&out.stderr);
    assert!(stderr.contains("refusing to listen on 0.0.0.0:") && stderr.contains("trackerr token create"), "{stderr}");

    assert!(trackerr(&["token", "create", "--scope", "admin", "--name", "ops"], &db).status.success());
    let mut child = serve_public(&db);
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let port = line.trim().strip_prefix("listening on http://0.0.0.0:").unwrap_or_else(|| panic!("{line:?}"));
    let addr = format!("127.0.0.1:{port}");
    assert_eq!(http_get(&addr, "/healthz"), 200);
    assert_eq!(http_get(&addr, "/api/v1/trackers"), 401, "a token is required");
    // Revoking the last token does not open a public server.
    assert!(trackerr(&["token", "revoke", "ops"], &db).status.success());
    std::thread::sleep(trackerr_server::http::auth::CACHE_TTL + Duration::from_millis(300));
    assert_eq!(http_get(&addr, "/api/v1/trackers"), 401, "still closed");
    assert_eq!(http_get(&addr, "/healthz"), 200);
    let killed = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    assert!(killed.success());
    assert!(wait(&mut child).success());
}

#[test]
fn serve_refuses_a_corrupt_database() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.db");
    std::fs::write(&db, vec![0x5a; 8192]).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_trackerr"))
        .args(["serve", "--bind", "127.0.0.1:0", "--db"])
        .arg(&db)
        .env_remove("TRACKERR_DB")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("cannot open the database"), "{}", text(&out.stderr));
}
