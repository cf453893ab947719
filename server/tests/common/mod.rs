//! What the tests of the real binary share: the `trackerr` command with the
//! environment's `TRACKERR_*` settings removed, and a started `serve`.
// Each test binary includes this module and uses part of it.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

/// `trackerr`, unaffected by the caller's `TRACKERR_*` variables.
pub fn trackerr() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_trackerr"));
    for var in [
        "TRACKERR_DB",
        "TRACKERR_DATABASE_URL",
        "TRACKERR_BIND",
        "TRACKERR_WEB_DIR",
        "TRACKERR_ROLE",
        "TRACKERR_WORKERS",
    ] {
        command.env_remove(var);
    }
    command
}

/// Starts `trackerr serve ARGS` (log level `RUST_LOG=log`, standard error as given).
pub fn spawn_serve(args: &[&str], log: &str, stderr: Stdio) -> Child {
    trackerr()
        .arg("serve")
        .args(args)
        .env("RUST_LOG", log)
        .stdout(Stdio::piped())
        .stderr(stderr)
        .spawn()
        .expect("start trackerr")
}

/// The URL `serve` prints once it accepts connections (`http://ADDR` or `https://ADDR`).
pub fn listening(child: &mut Child) -> String {
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout piped")).read_line(&mut line).expect("read stdout");
    line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("serve did not start: {line:?}")).to_string()
}

/// A running `trackerr serve`, killed when dropped.
pub struct Server {
    /// The process.
    pub child: Child,
    /// Its URL, `http://127.0.0.1:PORT`.
    pub base: String,
}

impl Server {
    /// Starts `trackerr serve ARGS` (warnings only on standard error) and waits until it listens.
    pub fn start(args: &[&str]) -> Self {
        let mut child = spawn_serve(args, "warn", Stdio::inherit());
        let base = listening(&mut child);
        Self { child, base }
    }

    /// The URL of `path` on this server.
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
