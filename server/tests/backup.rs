//! `trackerr backup` and `trackerr restore` with the real binary
//! (docs/deploy.md, "Backups"): a backup taken while sessions are uploaded
//! and jobs run restores every session acknowledged before it began, byte
//! for byte, and no half-written one; a restore refuses a database that a
//! running server holds, an existing one without `--replace`, a damaged
//! backup, and a database newer than the binary (which no command opens).

use serde_json::{Value, json};
use std::path::Path;
use std::process::Output;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

mod common;

use common::Server;

fn trackerr(args: &[&str]) -> Output {
    common::trackerr().args(args).output().expect("run trackerr")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `trackerr serve` on the SQLite file `db` (created), one worker.
fn serve(db: &Path) -> Server {
    Server::start(&["--create", "--bind", "127.0.0.1:0", "--workers", "1", "--db", path(db)])
}

/// A pose session of `frames` frames, distinct for each `k`: rotations about two axes, csv-poses.
fn poses(k: u64, frames: usize) -> String {
    let mut csv = String::from("frame,time,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n");
    for j in 0..frames {
        let (a, b) = ((j as f64 * 0.7).sin() * 0.5, (j as f64 * 0.3).cos() * 0.5);
        let (ca, sa, cb, sb) = (a.cos(), a.sin(), b.cos(), b.sin());
        // R = Rx(a) Ry(b)
        let r = [[cb, 0.0, sb], [sa * sb, ca, -sa * cb], [-ca * sb, sa, ca * cb]];
        let t = [k as f64, 10.0 + j as f64 * 0.01, -2000.0];
        csv.push_str(&format!("{j},{}", j as f64 / 30.0));
        for (row, ti) in r.iter().zip(t) {
            csv.push_str(&format!(",{},{},{},{ti}", row[0], row[1], row[2]));
        }
        csv.push_str(",0,0,0,1\n");
    }
    csv
}

async fn frames(client: &reqwest::Client, base: &str, id: i64) -> Vec<u8> {
    let r = client.get(format!("{base}/api/v1/sessions/{id}/frames")).send().await.unwrap();
    assert_eq!(r.status(), 200, "session {id} at {base}");
    r.bytes().await.unwrap().to_vec()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_backup_taken_during_uploads_and_jobs_restores_every_acknowledged_session() {
    let dir = tempfile::tempdir().unwrap();
    let (live, backup, restored) = (dir.path().join("live.db"), dir.path().join("b.db"), dir.path().join("r.db"));
    let server = serve(&live);
    let client = reqwest::Client::new();
    let base = server.base.clone();
    let r = client.post(format!("{base}/api/v1/trackers")).json(&json!({"name": "t"})).send().await.unwrap();
    assert_eq!(r.status(), 201);

    // Uploads (and jobs that store sessions) go on until told to stop; each
    // acknowledged session is recorded.
    let stop = Arc::new(AtomicBool::new(false));
    let acked = Arc::new(std::sync::Mutex::new(Vec::<i64>::new()));
    let uploader = {
        let (client, base, stop, acked) = (client.clone(), base.clone(), stop.clone(), acked.clone());
        tokio::spawn(async move {
            let mut k = 0;
            while !stop.load(Ordering::Relaxed) {
                let url = format!("{base}/api/v1/trackers/t/sessions?tool=standard-pointer&format=csv-poses");
                let r = client.post(url).header("content-type", "text/csv").body(poses(k, 2000)).send().await.unwrap();
                assert_eq!(r.status(), 201);
                let id = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
                acked.lock().unwrap().push(id);
                if k % 5 == 0 {
                    let job = json!({"kind": "synthesize_session", "params": {"tracker": "t", "tool": "composite",
                        "truth": {"builtin": "paper-table3"}, "motion": {"kind": "pivot", "frames": 500, "frame_rate_hz": 30},
                        "seed": k}});
                    let r = client.post(format!("{base}/api/v1/jobs")).json(&job).send().await.unwrap();
                    assert_eq!(r.status(), 202);
                }
                k += 1;
            }
        })
    };
    while acked.lock().unwrap().len() < 10 {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let before: Vec<i64> = acked.lock().unwrap().clone();
    let (l, b) = (live.clone(), backup.clone());
    let out =
        tokio::task::spawn_blocking(move || trackerr(&["backup", "--db", path(&l), "--to", path(&b)])).await.unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("schema version"), "{}", text(&out.stdout));
    tokio::time::sleep(Duration::from_millis(300)).await;
    stop.store(true, Ordering::Relaxed);
    uploader.await.unwrap();
    let after = acked.lock().unwrap().len();
    assert!(after > before.len(), "uploads went on during the backup");

    // Refusals: the live database is held; an existing one needs --replace; a damaged backup.
    let out = trackerr(&["restore", "--from", path(&backup), "--db", path(&live), "--replace"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("running trackerr server holds it"), "{}", text(&out.stderr));
    let out = trackerr(&["restore", "--from", path(&backup), "--db", path(&restored)]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let out = trackerr(&["restore", "--from", path(&backup), "--db", path(&restored)]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("--replace"), "{}", text(&out.stderr));
    let damaged = dir.path().join("damaged.db");
    let mut bytes = std::fs::read(&backup).unwrap();
    let half = bytes.len() / 2;
    bytes.truncate(half);
    std::fs::write(&damaged, &bytes).unwrap();
    let out = trackerr(&["restore", "--from", path(&damaged), "--db", path(&dir.path().join("x.db"))]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stdout));
    assert!(!dir.path().join("x.db").exists(), "nothing written from a damaged backup");

    // The restored database: every session acknowledged before the backup,
    // byte for byte; every session in it, whole.
    let copy = serve(&restored);
    for id in &before {
        assert_eq!(frames(&client, &copy.base, *id).await, frames(&client, &base, *id).await, "session {id}");
    }
    let listed: Value =
        client.get(format!("{}/api/v1/trackers/t/sessions", copy.base)).send().await.unwrap().json().await.unwrap();
    let ids: Vec<i64> = listed.as_array().unwrap().iter().map(|s| s["id"].as_i64().unwrap()).collect();
    eprintln!("{} sessions acknowledged before the backup, {} in it, {after} at the end", before.len(), ids.len());
    assert!(ids.len() >= before.len() && ids.len() < after + 100, "{} sessions restored", ids.len());
    for id in ids {
        assert_eq!(frames(&client, &copy.base, id).await, frames(&client, &base, id).await, "session {id} whole");
    }
    drop(copy);

    // --replace over a stopped server's database keeps the replaced one.
    drop(server);
    let out = trackerr(&["restore", "--from", path(&backup), "--db", path(&live), "--replace"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("kept as"), "{}", text(&out.stdout));
    let kept = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .any(|e| e.file_name().to_string_lossy().starts_with("live.db.before-restore-"));
    assert!(kept);
}

#[test]
fn a_database_newer_than_the_binary_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.db");
    assert!(trackerr(&["token", "list", "--create", "--db", path(&db)]).status.success());
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    runtime.block_on(async {
        use sqlx::Connection;
        let mut conn = sqlx::SqliteConnection::connect(&format!("sqlite://{}", path(&db))).await.unwrap();
        sqlx::query(
            "INSERT INTO _sqlx_migrations (version, description, success, checksum, execution_time) \
             VALUES (9999, 'from the future', TRUE, x'00', 0)",
        )
        .execute(&mut conn)
        .await
        .unwrap();
        conn.close().await.unwrap();
    });
    let out = trackerr(&["token", "list", "--db", path(&db)]);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(err.contains("version 9999") && err.contains("downgrade is refused"), "{err}");
    // Its backup is taken (the data is sound) but not restored by this binary.
    let backup = dir.path().join("b.db");
    let out = trackerr(&["backup", "--db", path(&db), "--to", path(&backup)]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("schema version 9999"), "{}", text(&out.stdout));
    let out = trackerr(&["restore", "--from", path(&backup), "--db", path(&dir.path().join("r.db"))]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("version 9999"), "{}", text(&out.stderr));
}
