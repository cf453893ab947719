//! The backend conformance suite: every [`Store`](super::Store) and
//! [`JobQueue`](super::JobQueue) method, the lease and reaper rules, and
//! concurrent claims, written once against a [`Db`] and run for every
//! backend by [`suite!`]. A backend adds one `suite!` line with a function
//! that opens a fresh, empty database and one that expires a job's lease.

use super::jobs::{Beat, CancelOutcome, Caps, Inserted};
use super::postgres::testing::TestDb;
use super::sessions::{NewSession, SessionData};
use super::tokens::Scope;
use super::{Db, StoreError};
use crate::services::sessions::{encode, prepare_frames, sha256_hex};
use serde_json::json;
use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;
use tempfile::TempDir;
use trackerr_api::job::{JobError, JobStatus};
use trackerr_api::session::SessionKind;
use trackerr_api::tracker::NewTracker;
use trackerr_core::Vec3;
use trackerr_core::frames::{MarkerFrames, PoseFrames};
use trackerr_core::geometry::{Rigid, rot_y};
use trackerr_core::model::ErrorModel;
use trackerr_core::tool::{Marker, Tool};

/// A fresh SQLite database in a temporary directory (`t.db`).
pub async fn open_sqlite() -> (TempDir, Db) {
    let dir = tempfile::tempdir().unwrap();
    let db = super::open(&dir.path().join("t.db"), true).await.unwrap();
    with_fixtures(&db).await;
    (dir, db)
}

/// [`open_sqlite`] for [`suite!`] (a SQLite database is always available).
async fn some_sqlite() -> Option<(TempDir, Db)> {
    Some(open_sqlite().await)
}

/// A fresh PostgreSQL database of the test cluster
/// ([`postgres::testing`](super::postgres::testing)), opened through
/// [`super::open`] with its URL; `None` (skipped) without a cluster.
pub async fn open_postgres() -> Option<(TestDb, Db)> {
    let t = super::postgres::testing::fresh().await?;
    let db = super::open(std::path::Path::new(&t.url), false).await.unwrap();
    with_fixtures(&db).await;
    Some((t, db))
}

/// Expires the lease of job `id` in the PostgreSQL database of `t`.
async fn expire_postgres(t: &TestDb, id: i64) {
    super::postgres::testing::expire_lease(&t.url, id).await;
}

/// Expires the lease of job `id` in the SQLite database of `dir`.
async fn expire_sqlite(dir: &TempDir, id: i64) {
    let store = super::sqlite::SqliteStore::open(&dir.path().join("t.db"), false).await.unwrap();
    store.expire_lease_for_tests(id).await;
}

/// Tracker `trk` and the three-marker tool `tri`.
async fn with_fixtures(db: &Db) {
    db.create_tracker(&NewTracker { name: "trk".into(), ..NewTracker::default() }).await.unwrap();
    let json = r#"{"name":"tri","markers":[{"id":"A","position":[0,0,0]},{"id":"B","position":[50,0,0]},{"id":"C","position":[0,50,0]}]}"#;
    db.create_tool("tri", json).await.unwrap();
}

fn tool() -> Tool {
    let markers = [(0.0, 0.0), (50.0, 0.0), (0.0, 50.0)]
        .iter()
        .zip(["A", "B", "C"])
        .map(|((x, y), id)| Marker { id: id.into(), position: Vec3::new(*x, *y, 0.0), normal: Some(Vec3::z()) })
        .collect();
    Tool::new("tri", markers, None, BTreeMap::new()).unwrap()
}

/// A one-frame marker session of tracker `trk`, tool `tri`.
pub fn fixture_session() -> NewSession {
    let t = tool();
    let mut frames = MarkerFrames::new(3);
    frames.push(0.0, t.markers.iter().map(|m| Some(m.position)));
    let data = SessionData::Markers { marker_ids: vec!["A".into(), "B".into(), "C".into()], frames };
    prepare_frames("trk", "tri", "synthetic", None, &data, &t).unwrap()
}

const CAPS: Caps = Caps { per_caller: 100, total: 100 };

async fn submit(db: &Db, kind: &str) -> i64 {
    match db.submit(kind, &json!({"n": 1}), Some(7), "tester", CAPS).await.unwrap() {
        Inserted::Queued(row) => row.id,
        other => panic!("not queued: {other:?}"),
    }
}

pub async fn trackers(db: &Db) {
    let t = db.tracker("trk").await.unwrap().expect("the fixture tracker");
    assert_eq!((t.name.as_str(), t.active_model_id), ("trk", None));
    let new = NewTracker { name: "a-first".into(), vendor: Some("NDI".into()), ..NewTracker::default() };
    let created = db.create_tracker(&new).await.unwrap();
    assert_eq!(created.vendor.as_deref(), Some("NDI"));
    let again = db.create_tracker(&new).await.unwrap_err();
    assert!(matches!(again, StoreError::Conflict { what: "tracker", .. }), "{again}");
    let names: Vec<String> = db.trackers().await.unwrap().into_iter().map(|t| t.name).collect();
    assert_eq!(names, ["a-first", "trk"]);
    assert!(db.tracker_exists("trk").await.unwrap());
    assert!(!db.tracker_exists("nope").await.unwrap());
    assert!(db.tracker("nope").await.unwrap().is_none());
}

pub async fn tools(db: &Db) {
    let all = db.tools().await.unwrap();
    let builtins: Vec<&str> = all.iter().filter(|t| t.builtin).map(|t| t.name.as_str()).collect();
    assert_eq!(builtins, super::tools::BUILTINS.map(|(n, _)| n));
    db.insert_builtin_tools().await.unwrap();
    assert_eq!(db.tools().await.unwrap(), all, "inserting the builtins again changes nothing");
    let e = db.create_tool("composite", "{}").await.unwrap_err();
    assert!(matches!(e, StoreError::ReadOnly { what: "tool", .. }), "{e}");
    let e = db.create_tool("tri", "{}").await.unwrap_err();
    assert!(matches!(e, StoreError::Conflict { what: "tool", .. }), "{e}");
    let tri = db.tool("tri").await.unwrap().unwrap();
    assert!(!tri.builtin);
    assert_eq!(db.tool_spec("tri").await.unwrap().unwrap().markers.len(), 3);
    assert!(db.tool("nope").await.unwrap().is_none() && db.tool_spec("nope").await.unwrap().is_none());
}

pub async fn marker_sessions(db: &Db) {
    let t = tool();
    let mut frames = MarkerFrames::new(3);
    for j in 0..4 {
        let pose = Rigid { rotation: rot_y(10.0 * j as f64), translation: Vec3::new(0.1 * j as f64, 1e-300, -2200.0) };
        let seen = [true, j != 2, true];
        frames.push(j as f64 / 30.0, t.markers.iter().zip(seen).map(|(m, s)| s.then(|| pose.apply(&m.position))));
    }
    let data = SessionData::Markers { marker_ids: vec!["A".into(), "B".into(), "C".into()], frames };
    let id =
        db.insert_session(prepare_frames("trk", "tri", "synthetic", Some(30.0), &data, &t).unwrap()).await.unwrap();
    let loaded = db.load_session(id).await.unwrap();
    assert_eq!(loaded.data, data);
    let meta = &loaded.meta;
    assert_eq!((meta.kind, meta.frame_count, meta.marker_count), (SessionKind::Markers, 4, 3));
    assert_eq!(meta.seen_fraction, Some(11.0 / 12.0));
    assert_eq!(meta.sha256, sha256_hex(&encode(&data)));
    assert_eq!(meta.stats.x.unwrap().count, 11);
    assert!(meta.stats.theta.is_some() && meta.stats.speed.is_some());
    assert_eq!(db.session(id).await.unwrap().as_ref(), Some(meta));
    let (row, blob) = db.session_with_blob(id).await.unwrap().unwrap();
    assert_eq!((&row, blob), (meta, encode(&data)));
    assert_eq!(db.sessions_of("trk").await.unwrap(), vec![meta.clone()]);
    assert!(db.sessions_of("other").await.unwrap().is_empty());
    assert!(db.delete_session(id).await.unwrap());
    assert!(!db.delete_session(id).await.unwrap());
    assert!(matches!(db.load_session(id).await, Err(StoreError::NotFound { .. })));
    assert_eq!(db.session(id).await.unwrap(), None);
}

#[allow(clippy::excessive_precision)] // a decimal that does not round-trip short, on purpose
pub async fn pose_sessions(db: &Db) {
    let t = tool();
    let poses = PoseFrames {
        times: vec![0.0, 0.5],
        poses: vec![
            Rigid { rotation: rot_y(20.0), translation: Vec3::new(0.1, 2.0, 123456.789012345678) },
            Rigid::identity(),
        ],
    };
    let data = SessionData::Poses(poses);
    let id = db.insert_session(prepare_frames("trk", "tri", "synthetic", None, &data, &t).unwrap()).await.unwrap();
    let loaded = db.load_session(id).await.unwrap();
    assert_eq!(loaded.data, data);
    assert_eq!((loaded.meta.marker_count, loaded.meta.seen_fraction), (0, None));
    assert_eq!(loaded.meta.stats.x.unwrap().count, 6);
    for (tracker, tool_name, what) in [("nope", "tri", "tracker"), ("trk", "nope", "tool")] {
        let new = prepare_frames(tracker, tool_name, "synthetic", None, &data, &t).unwrap();
        let e = db.insert_session(new).await.unwrap_err();
        assert!(matches!(e, StoreError::NotFound { what: w, .. } if w == what), "{e}");
    }
    assert_eq!(db.sessions_of("trk").await.unwrap().len(), 1);
}

pub async fn models(db: &Db) {
    let model = ErrorModel::paper_table3();
    db.create_tracker(&NewTracker { name: "other".into(), ..NewTracker::default() }).await.unwrap();
    let generation = db.activation_generation();
    let first = db.insert_model("trk", json!({"import": "a"}), &model, false).await.unwrap();
    assert_eq!((first.version, first.tracker.as_str()), (1, "trk"));
    assert_eq!(db.activation_generation(), generation, "an inactive insert activates nothing");
    let second = db.insert_model("trk", json!({"import": "b"}), &model, true).await.unwrap();
    assert_eq!(second.version, 2);
    assert_ne!(db.activation_generation(), generation);
    assert_eq!(db.active_model_id("trk").await.unwrap(), Some(second.id));
    let g = db.activation_generation();
    assert_eq!(db.activate_model("trk", first.id).await.unwrap().id, first.id);
    assert_ne!(db.activation_generation(), g);
    assert_eq!(db.active_model_id("trk").await.unwrap(), Some(first.id));
    let foreign = db.insert_model("other", json!({}), &model, false).await.unwrap();
    assert_eq!(foreign.version, 1, "versions count per tracker");
    let e = db.activate_model("trk", foreign.id).await.unwrap_err();
    assert!(matches!(e, StoreError::Invalid { field: "model_id", .. }), "{e}");
    let e = db.activate_model("trk", 999_999).await.unwrap_err();
    assert!(matches!(e, StoreError::NotFound { what: "model", .. }), "{e}");
    let e = db.activate_model("nope", first.id).await.unwrap_err();
    assert!(matches!(e, StoreError::NotFound { what: "tracker", .. }), "{e}");
    let e = db.insert_model("nope", json!({}), &model, false).await.unwrap_err();
    assert!(matches!(e, StoreError::NotFound { what: "tracker", .. }), "{e}");
    let stored = db.model(second.id).await.unwrap().unwrap();
    assert_eq!((stored.source, stored.model), (json!({"import": "b"}), model));
    let versions: Vec<i64> = db.models_of("trk").await.unwrap().iter().map(|m| m.version).collect();
    assert_eq!(versions, [1, 2]);
    assert!(matches!(db.models_of("nope").await, Err(StoreError::NotFound { .. })));
    assert_eq!(db.active_model_id("other").await.unwrap(), None);
    assert!(matches!(db.active_model_id("nope").await, Err(StoreError::NotFound { .. })));
    assert!(db.model(999_999).await.unwrap().is_none());
}

pub async fn tokens(db: &Db) {
    assert!(!db.any_active_token().await.unwrap());
    db.insert_token("ci", Scope::Lab, &[1; 32]).await.unwrap();
    let e = db.insert_token("ci", Scope::Admin, &[2; 32]).await.unwrap_err();
    assert!(matches!(e, StoreError::Conflict { what: "token", .. }), "{e}");
    db.insert_token("ops", Scope::Admin, &[3; 32]).await.unwrap();
    assert!(db.any_active_token().await.unwrap());
    let active = db.active_tokens().await.unwrap();
    assert_eq!(active.iter().map(|t| (t.digest[0], t.scope)).collect::<Vec<_>>(), [(1, Scope::Lab), (3, Scope::Admin)]);
    db.touch_token(&[1; 32]).await.unwrap();
    db.revoke_token("ci").await.unwrap();
    assert!(matches!(db.revoke_token("ci").await, Err(StoreError::NotFound { .. })));
    let listed = db.tokens().await.unwrap();
    assert_eq!(listed.iter().map(|t| t.name.as_str()).collect::<Vec<_>>(), ["ci", "ops"]);
    assert!(listed[0].last_used_at.is_some() && listed[0].revoked_at.is_some());
    assert!(listed[1].last_used_at.is_none() && listed[1].revoked_at.is_none());
    assert_eq!(db.active_tokens().await.unwrap().len(), 1);
    db.insert_token("ci", Scope::Reader, &[4; 32]).await.unwrap();
}

pub async fn job_submission_and_caps(db: &Db) {
    let caps = Caps { per_caller: 2, total: 3 };
    for caller in ["a", "a"] {
        assert!(matches!(db.submit("k", &json!({}), None, caller, caps).await.unwrap(), Inserted::Queued(_)));
    }
    assert_eq!(db.submit("k", &json!({}), None, "a", caps).await.unwrap(), Inserted::CallerFull { active: 2 });
    assert!(matches!(db.submit("k", &json!({}), None, "b", caps).await.unwrap(), Inserted::Queued(_)));
    assert_eq!(db.submit("k", &json!({}), None, "c", caps).await.unwrap(), Inserted::ServerFull { active: 3 });
    let id = submit(db, "other").await;
    let row = db.job(id).await.unwrap().unwrap();
    assert_eq!(
        (row.status.as_str(), row.seed, row.attempts, row.params.as_str()),
        ("queued", Some(7), 0, r#"{"n":1}"#)
    );
    assert_eq!(row.to_api().unwrap().params, json!({"n": 1}));
    let newest: Vec<i64> = db.jobs(None, None, 2).await.unwrap().iter().map(|j| j.id).collect();
    assert_eq!(newest, [id, id - 1]);
    assert_eq!(db.jobs(None, Some("other"), 10).await.unwrap().len(), 1);
    assert_eq!(db.jobs(Some(JobStatus::Queued), Some("k"), 10).await.unwrap().len(), 3);
    assert!(db.jobs(Some(JobStatus::Running), None, 10).await.unwrap().is_empty());
    let counts = db.job_counts().await.unwrap();
    assert_eq!(counts, [("k".to_string(), "queued".to_string(), 3), ("other".into(), "queued".into(), 1)]);
    assert!(db.job(999_999).await.unwrap().is_none());
}

pub async fn job_lease_rules(db: &Db) {
    let (a, b) = (submit(db, "k").await, submit(db, "k").await);
    let claimed = db.claim("w1").await.unwrap().unwrap();
    assert_eq!((claimed.id, claimed.attempts), (a, 1), "the oldest first");
    let row = db.job(a).await.unwrap().unwrap();
    assert_eq!((row.status.as_str(), row.lease_owner.as_deref()), ("running", Some("w1")));
    assert!(row.lease_expires_at.is_some() && row.started_at.is_some());
    assert_eq!(db.heartbeat(a, "w1", 0.5, Some("half")).await.unwrap(), Beat::Held { cancel_requested: false });
    assert_eq!(db.heartbeat(a, "w2", 0.6, None).await.unwrap(), Beat::Lost, "only the owner extends the lease");
    let row = db.job(a).await.unwrap().unwrap();
    assert_eq!((row.progress, row.stage.as_deref()), (0.5, Some("half")));
    assert!(!db.succeed(a, "w2", "{}").await.unwrap(), "another worker cannot finish it");
    assert!(db.succeed(a, "w1", r#"{"x":1}"#).await.unwrap());
    let row = db.job(a).await.unwrap().unwrap();
    assert_eq!((row.status.as_str(), row.result.as_deref(), row.progress), ("succeeded", Some(r#"{"x":1}"#), 1.0));
    assert!(row.lease_owner.is_none() && row.finished_at.is_some());
    assert!(!db.fail(a, "w1", &JobError { title: "t".into(), detail: "d".into() }).await.unwrap(), "final is final");

    assert_eq!(db.claim("w1").await.unwrap().unwrap().id, b);
    let error = JobError { title: "cannot".into(), detail: "because".into() };
    assert!(db.fail(b, "w1", &error).await.unwrap());
    assert_eq!(db.job(b).await.unwrap().unwrap().to_api().unwrap().error, Some(error));
    assert!(db.claim("w1").await.unwrap().is_none(), "the queue is empty");

    let c = submit(db, "k").await;
    db.claim("w1").await.unwrap().unwrap();
    assert!(!db.release(c, "w2").await.unwrap());
    assert!(db.release(c, "w1").await.unwrap());
    let row = db.job(c).await.unwrap().unwrap();
    assert_eq!((row.status.as_str(), row.progress, row.attempts), ("queued", 0.0, 1), "the attempt still counts");
    assert_eq!(db.claim("w3").await.unwrap().unwrap().attempts, 2);
    assert_eq!(db.lease_owners().await.unwrap(), ["w3"]);
    assert!(db.mark_cancelled(c, "w3").await.unwrap());
    assert!(db.lease_owners().await.unwrap().is_empty());
}

pub async fn job_cancel(db: &Db) {
    let queued = submit(db, "k").await;
    let CancelOutcome::Job(row) = db.cancel(queued).await.unwrap() else { panic!("the job exists") };
    assert_eq!(row.status, "cancelled", "a queued job is cancelled at once");
    let running = submit(db, "k").await;
    db.claim("w").await.unwrap().unwrap();
    let CancelOutcome::Job(row) = db.cancel(running).await.unwrap() else { panic!("the job exists") };
    assert_eq!((row.status.as_str(), row.cancel_requested), ("running", true));
    assert_eq!(db.heartbeat(running, "w", 0.1, None).await.unwrap(), Beat::Held { cancel_requested: true });
    assert!(db.mark_cancelled(running, "w").await.unwrap());
    let CancelOutcome::Job(row) = db.cancel(running).await.unwrap() else { panic!("the job exists") };
    assert_eq!(row.status, "cancelled", "a final job stays as it is");
    assert_eq!(db.cancel(999_999).await.unwrap(), CancelOutcome::NotFound);
}

/// The reaper: dead owners and expired leases are re-queued, a requested
/// cancel is honoured, and the last attempt fails. `expire` ends a job's lease.
pub async fn job_reaper<F, Fut>(db: &Db, expire: F)
where
    F: Fn(i64) -> Fut,
    Fut: Future<Output = ()>,
{
    let a = submit(db, "k").await;
    db.claim("alive").await.unwrap().unwrap();
    assert!(db.reap(&[]).await.unwrap().is_empty(), "a live lease is kept");
    assert_eq!(db.reap(&["alive".to_string()]).await.unwrap(), [a], "a dead owner's job is re-queued");
    let row = db.job(a).await.unwrap().unwrap();
    assert_eq!((row.status.as_str(), row.lease_owner.as_deref(), row.progress), ("queued", None, 0.0));

    db.claim("w").await.unwrap().unwrap();
    expire(a).await;
    assert_eq!(db.reap(&[]).await.unwrap(), [a], "an expired lease is re-queued");
    assert_eq!(db.heartbeat(a, "w", 0.2, None).await.unwrap(), Beat::Lost, "the reaped worker lost it");

    db.claim("w").await.unwrap().unwrap();
    db.cancel(a).await.unwrap();
    expire(a).await;
    assert!(db.reap(&[]).await.unwrap().is_empty());
    assert_eq!(db.job(a).await.unwrap().unwrap().status, "cancelled", "a requested cancel is honoured");

    let b = submit(db, "k").await;
    for attempt in 1..=super::jobs::MAX_ATTEMPTS {
        assert_eq!(db.claim("w").await.unwrap().unwrap().attempts, attempt);
        expire(b).await;
        let requeued = db.reap(&[]).await.unwrap();
        assert_eq!(requeued.is_empty(), attempt == super::jobs::MAX_ATTEMPTS);
    }
    let row = db.job(b).await.unwrap().unwrap();
    assert_eq!(row.status, "failed");
    assert_eq!(row.to_api().unwrap().error.unwrap().title, "interrupted too often");
}

pub async fn concurrent_claims(db: &Db) {
    let ids: BTreeSet<i64> = futures::future::join_all((0..24).map(|_| submit(db, "k"))).await.into_iter().collect();
    let claimers = (0..6).map(|w| {
        let db = db.clone();
        tokio::spawn(async move {
            let mut mine = Vec::new();
            while let Some(job) = db.claim(&format!("w{w}")).await.unwrap() {
                mine.push(job.id);
            }
            mine
        })
    });
    let mut all = Vec::new();
    for handle in claimers {
        all.extend(handle.await.unwrap());
    }
    let unique: BTreeSet<i64> = all.iter().copied().collect();
    assert_eq!(all.len(), unique.len(), "no job was claimed twice");
    assert_eq!(unique, ids, "every job was claimed");
}

/// Concurrent model inserts and activations of one tracker: every insert
/// gets its own version, 1..=n, none fails.
pub async fn concurrent_model_versions(db: &Db) {
    let model = ErrorModel::paper_table3();
    let inserts = (0..12).map(|i| {
        let (db, model) = (db.clone(), model.clone());
        tokio::spawn(async move { db.insert_model("trk", json!({"i": i}), &model, i % 2 == 0).await.unwrap() })
    });
    let mut versions = Vec::new();
    for handle in inserts {
        versions.push(handle.await.unwrap().version);
    }
    versions.sort_unstable();
    assert_eq!(versions, (1..=12).collect::<Vec<i64>>());
    let active = db.active_model_id("trk").await.unwrap().expect("an activated model");
    assert_eq!(db.model(active).await.unwrap().unwrap().tracker, "trk");
}

pub async fn job_outputs_and_wake_up(db: &Db) {
    let id = submit(db, "k").await;
    assert_eq!(db.job_output(id, "session").await.unwrap(), None);
    db.record_job_output(id, "session", "12").await.unwrap();
    db.record_job_output(id, "session", "13").await.unwrap();
    db.record_job_output(id, "model", "4").await.unwrap();
    assert_eq!(db.job_output(id, "session").await.unwrap().as_deref(), Some("13"));
    assert_eq!(db.job_output(id, "model").await.unwrap().as_deref(), Some("4"));
    let waiter = {
        let db = db.clone();
        tokio::spawn(async move {
            let t = std::time::Instant::now();
            db.wait_queued(Duration::from_secs(30)).await;
            t.elapsed()
        })
    };
    tokio::time::sleep(Duration::from_millis(50)).await;
    submit(db, "k").await;
    let waited = tokio::time::timeout(Duration::from_secs(10), waiter).await.expect("woken").unwrap();
    assert!(waited < Duration::from_secs(30), "woken by the submission, not the timeout");

    // Job changes reach every follower subscribed before them, in order.
    db.notify_changed(id);
    let (mut a, mut b) = (db.changes(), db.changes());
    db.notify_changed(id);
    db.notify_changed(id + 1);
    for rx in [&mut a, &mut b] {
        assert_eq!(rx.try_recv().ok(), Some(id));
        assert_eq!(rx.try_recv().ok(), Some(id + 1));
        assert!(rx.try_recv().is_err(), "only the changes after subscribing");
    }
}

pub async fn health(db: &Db) {
    db.ping().await.unwrap();
    db.check_identity().unwrap();
    if let Some(free) = db.free_bytes() {
        assert!(free.unwrap() > 0);
    }
}

/// One test per suite function for a backend: `open` makes a fresh database
/// (with the fixtures) and returns `Some((guard, Db))`, or `None` when the
/// backend is not available here (the test then passes, having printed why);
/// `expire(&guard, id)` ends the lease of job `id`.
macro_rules! suite {
    ($backend:ident, $open:path, $expire:path) => {
        mod $backend {
            use super::*;

            macro_rules! case {
                ($name:ident) => {
                    #[tokio::test]
                    async fn $name() {
                        let Some((_guard, db)) = $open().await else { return };
                        super::$name(&db).await;
                        db.close().await;
                    }
                };
            }
            case!(trackers);
            case!(tools);
            case!(marker_sessions);
            case!(pose_sessions);
            case!(models);
            case!(tokens);
            case!(job_submission_and_caps);
            case!(job_lease_rules);
            case!(job_cancel);
            case!(concurrent_claims);
            case!(concurrent_model_versions);
            case!(job_outputs_and_wake_up);
            case!(health);

            #[tokio::test]
            async fn job_reaper() {
                let Some((guard, db)) = $open().await else { return };
                super::job_reaper(&db, |id| $expire(&guard, id)).await;
                db.close().await;
            }
        }
    };
}

suite!(sqlite, some_sqlite, expire_sqlite);
suite!(postgres, open_postgres, expire_postgres);
