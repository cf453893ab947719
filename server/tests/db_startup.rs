//! The real binary at start-up (docs/reliability.md, "Database identity" and
//! "Disk full"): `serve` creates a database only at the default path or with
//! `--create`, and a database it cannot use (missing, a directory, on a
//! read-only file system) is refused with a message naming the path and the
//! cause, before anything listens.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn trackerr(args: &[&str], cwd: &Path) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_trackerr"));
    command
        .args(args)
        .current_dir(cwd)
        .env_remove("TRACKERR_DB")
        .env_remove("TRACKERR_BIND")
        .env_remove("TRACKERR_CREATE")
        .env_remove("TRACKERR_WEB_DIR");
    command
}

/// `serve` on `db`, expected to refuse to start (exit within 20 s): its output.
fn serve_refused(db: &Path, extra: &[&str]) -> Output {
    let mut child = trackerr(&["serve", "--bind", "127.0.0.1:0"], &std::env::temp_dir())
        .args(extra)
        .arg("--db")
        .arg(db)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run trackerr");
    let deadline = Instant::now() + Duration::from_secs(20);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            child.kill().unwrap();
            let out = child.wait_with_output().unwrap();
            panic!("serve started on {}: {}", db.display(), String::from_utf8_lossy(&out.stdout));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success(), "serve started on {}", db.display());
    assert!(out.stdout.is_empty(), "nothing listened: {}", String::from_utf8_lossy(&out.stdout));
    out
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_missing_database_is_refused_without_create() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("mistyped.db");
    let out = serve_refused(&db, &[]);
    let message = stderr(&out);
    assert!(message.contains(&db.display().to_string()) && message.contains("--create"), "{message}");
    assert!(!db.exists(), "no database was created");
    // The token commands follow the same rule.
    let out = trackerr(&["token", "list", "--db"], dir.path()).arg(&db).output().unwrap();
    assert!(!out.status.success() && stderr(&out).contains("--create"), "{}", stderr(&out));
    assert!(!db.exists(), "no database was created");
    // A missing directory (an unmounted volume) too.
    let db = dir.path().join("not-mounted/trackerr.db");
    let message = stderr(&serve_refused(&db, &[]));
    assert!(message.contains(&db.display().to_string()) && message.contains("--create"), "{message}");
    assert!(!db.parent().unwrap().exists(), "no directory was created");
}

/// Starts `serve` with `args` in `cwd`, waits for its address line, stops it.
fn serve_starts(cwd: &Path, args: &[&str]) {
    let mut child = trackerr(&["serve", "--bind", "127.0.0.1:0"], cwd)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start trackerr");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).expect("read stdout");
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(line.starts_with("listening on http://"), "serve did not start: {line:?}");
}

#[test]
fn the_default_path_and_create_make_a_new_database() {
    let cwd = tempfile::tempdir().unwrap();
    serve_starts(cwd.path(), &[]);
    assert!(cwd.path().join("data/trackerr.db").is_file(), "the default database was created");
    let db = cwd.path().join("new/lab.db");
    serve_starts(cwd.path(), &["--create", "--db", db.to_str().unwrap()]);
    assert!(db.is_file(), "--create made the database and its directory");
    // Once it exists, --create is not needed.
    serve_starts(cwd.path(), &["--db", db.to_str().unwrap()]);
}

#[test]
fn a_directory_is_not_a_database() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("a-directory");
    std::fs::create_dir(&db).unwrap();
    let message = stderr(&serve_refused(&db, &["--create"]));
    assert!(message.contains(&db.display().to_string()) && message.contains("is a directory"), "{message}");
}

/// A tmpfs mounted on a new directory, unmounted on drop; `None` (with the
/// reason printed) where mounting is not permitted.
struct Tmpfs(tempfile::TempDir);

impl Tmpfs {
    fn mount() -> Option<Self> {
        let dir = tempfile::tempdir().unwrap();
        let out = Command::new("mount").args(["-t", "tmpfs", "-o", "size=8m", "tmpfs"]).arg(dir.path()).output();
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

    fn remount(&self, mode: &str) {
        let out = Command::new("mount").args(["-o", &format!("remount,{mode}")]).arg(self.0.path()).output().unwrap();
        assert!(out.status.success(), "remount {mode}: {}", String::from_utf8_lossy(&out.stderr));
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(self.0.path()).status();
    }
}

#[test]
fn a_database_on_a_read_only_file_system_is_refused_naming_the_cause() {
    let Some(fs) = Tmpfs::mount() else { return };
    let db = fs.0.path().join("trackerr.db");
    let out = trackerr(&["token", "create", "--scope", "admin", "--name", "root", "--create", "--db"], fs.0.path())
        .arg(&db)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    fs.remount("ro");
    let message = stderr(&serve_refused(&db, &[]));
    assert!(
        message.contains(&db.display().to_string()) && message.contains("Read-only file system"),
        "the path and the cause: {message}"
    );
    fs.remount("rw");
}
