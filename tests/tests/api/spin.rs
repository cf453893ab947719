//! The `spin_calibration` job (docs/api.md, "Jobs"; docs/method.md §3.3.3)
//! over HTTP: a synthetic spin of the standard pointer gives back its known
//! axis and a tool ready to post to `/tools`; scikit-surgery's pivot
//! recording is refused at submission with its figures; `pivot_job` must
//! name a succeeded `pivot_calibration`, whose tip is then used.

use serde_json::{Value, json};
use trackerr_core::geometry::{Mat3, rot_x, rot_z, skew};
use trackerr_core::{Rigid, Vec3};
use trackerr_tests::{TestApp, error_fields, expect_problem, repo_root, spawn_app};

const TRACKER: &str = "spin-bench";

/// The known shaft axis of the synthetic spin (tool frame).
fn axis() -> Vec3 {
    Vec3::new(0.1, 1.0, 0.05).normalize()
}

/// A `json` pose session: the standard pointer (tip `(0, −130, 0)`) spun
/// through 175° about `axis()` with its tip in a divot.
fn spin_session() -> Value {
    let base: Mat3 = rot_x(150.0) * rot_z(20.0);
    let d = base * axis();
    // Rodrigues: the rotation by `deg` about the unit `d`.
    let about_d = |deg: f64| {
        let (s, c) = deg.to_radians().sin_cos();
        Mat3::identity() * c + skew(&d) * s + d * d.transpose() * (1.0 - c)
    };
    let tip = Vec3::new(0.0, -130.0, 0.0);
    let frames: Vec<Value> = (0..36)
        .map(|j| {
            let r = about_d(5.0 * j as f64) * base;
            let t = Vec3::new(-200.0, 40.0, -1900.0) - r * tip;
            let pose = Rigid { rotation: r, translation: t };
            let row = |i: usize| {
                json!([pose.rotation[(i, 0)], pose.rotation[(i, 1)], pose.rotation[(i, 2)], pose.translation[i]])
            };
            json!({"t": j as f64 / 30.0, "matrix": [row(0), row(1), row(2), [0.0, 0.0, 0.0, 1.0]]})
        })
        .collect();
    json!({"kind": "poses", "frames": frames})
}

/// scikit-surgery's pivot recording (all poses) as `csv-poses`.
fn sksurgery_csv() -> String {
    let dir = repo_root().join("testdata/pivot-sksurgery/poses");
    let mut files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.retain(|p| p.extension().is_some_and(|e| e == "txt"));
    files.sort();
    let mut text = String::from("frame,time");
    for r in 0..4 {
        for c in 0..4 {
            text.push_str(&format!(",m{r}{c}"));
        }
    }
    text.push('\n');
    for (j, file) in files.iter().enumerate() {
        let m: Vec<String> = std::fs::read_to_string(file).unwrap().split_whitespace().map(String::from).collect();
        text.push_str(&format!("{j},{},{}\n", j as f64 / 30.0, m.join(",")));
    }
    text
}

async fn upload(app: &TestApp, format: &str, content_type: &str, body: String) -> i64 {
    let path = format!("/api/v1/trackers/{TRACKER}/sessions?tool=standard-pointer&format={format}");
    let r = app.client.post(app.url(&path)).header("content-type", content_type).body(body).send().await.unwrap();
    let status = r.status();
    let body: Value = r.json().await.unwrap();
    assert_eq!(status, 201, "{body}");
    body["id"].as_i64().unwrap()
}

async fn refused(app: &TestApp, params: Value, status: u16) -> Value {
    let r = app.post_json("/api/v1/jobs", &json!({"kind": "spin_calibration", "params": params})).await;
    expect_problem(r, status).await
}

fn vec_of(v: &Value) -> Vec3 {
    let a: Vec<f64> = v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect();
    Vec3::new(a[0], a[1], a[2])
}

#[tokio::test]
async fn spin_job_recovers_the_axis_and_refuses_what_is_not_a_spin() {
    let app = spawn_app().await;
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": TRACKER})).await.status(), 201);
    let spin = upload(&app, "json", "application/json", spin_session().to_string()).await;
    let pivot = upload(&app, "csv-poses", "text/csv", sksurgery_csv()).await;

    // A spin with the pointer's tip: the known axis and the tool with tip and shaft axis.
    let (job, result) = app.run_job("spin_calibration", json!({"session": spin, "tip": [0.0, -130.0, 0.0]})).await;
    assert_eq!(job["params"], json!({"session": spin, "tool": "standard-pointer", "tip": [0.0, -130.0, 0.0]}));
    assert!((vec_of(&result["axis"]) - axis()).norm() < 1e-9, "{}", result["axis"]);
    assert_eq!(result["frames_used"], 36);
    assert!(result["wobble_deg"].as_f64().unwrap() < 1e-6, "{result}");
    assert!((result["spin_range_deg"].as_f64().unwrap() - 175.0).abs() < 1e-6, "{result}");
    assert_eq!(result["tip_frame"].as_array().unwrap().len(), 4);
    let mut tool = result["tool"].clone();
    assert_eq!(tool["tip"], json!([0.0, -130.0, 0.0]));
    assert_eq!(tool["shaft_axis"], result["axis"]);
    // … which /tools stores as it is, under a new name.
    tool["name"] = json!("pointer-spun");
    let r = app.post_json("/api/v1/tools", &tool).await;
    assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
    let stored: Value = app.get("/api/v1/tools/pointer-spun").await.json().await.unwrap();
    assert_eq!(stored["shaft_axis"], result["axis"], "{stored}");
    // A shaft axis that is not a unit vector is refused, naming the field.
    tool["name"] = json!("pointer-bad");
    tool["shaft_axis"] = json!([0.0, 2.0, 0.0]);
    let p = expect_problem(app.post_json("/api/v1/tools", &tool).await, 422).await;
    assert_eq!(error_fields(&p), ["shaft_axis"]);

    // Without a tip: the axis up to sign, and no tool.
    let (_, bare) = app.run_job("spin_calibration", json!({"session": spin})).await;
    assert!((vec_of(&bare["axis"]).dot(&axis()).abs() - 1.0).abs() < 1e-12);
    assert!(bare.get("tool").is_none() && bare.get("tip_frame").is_none(), "{bare}");

    // A pivot recording: 422 at submission, naming the figures.
    let p = refused(&app, json!({"session": pivot}), 422).await;
    assert_eq!(error_fields(&p), ["session"], "{p}");
    let message = p["errors"][0]["message"].as_str().unwrap();
    assert!(message.contains("looks like a pivot recording") && message.contains("wobbled by"), "{message}");

    // pivot_job: a succeeded pivot_calibration's tip is used …
    let (pivot_job, pivot_result) = app.run_job("pivot_calibration", json!({"session": pivot})).await;
    let pivot_id = pivot_job["id"].as_i64().unwrap();
    let (job, from_pivot) = app.run_job("spin_calibration", json!({"session": spin, "pivot_job": pivot_id})).await;
    assert_eq!(job["params"], json!({"session": spin, "tool": "standard-pointer", "pivot_job": pivot_id}));
    assert_eq!(from_pivot["tip"], pivot_result["tip"]);
    assert_eq!(from_pivot["tool"]["tip"], pivot_result["tip"]);
    // … but not a job of another kind, nor with a tip too, nor one that failed; an unknown job is 404.
    let spin_id = job["id"].as_i64().unwrap();
    let p = refused(&app, json!({"session": spin, "pivot_job": spin_id}), 422).await;
    assert_eq!(error_fields(&p), ["pivot_job"]);
    assert!(p["errors"][0]["message"].as_str().unwrap().contains("not a pivot_calibration job"), "{p}");
    let p = refused(&app, json!({"session": spin, "pivot_job": pivot_id, "tip": [0, 0, 1]}), 422).await;
    assert_eq!(error_fields(&p), ["pivot_job"]);
    // A spin is a degenerate pivot: refused at submission, so the failed
    // pivot job is RANSAC asked for a consensus the noisy recording cannot reach.
    let p = app.post_json("/api/v1/jobs", &json!({"kind": "pivot_calibration", "params": {"session": spin}})).await;
    expect_problem(p, 422).await;
    let params = json!({"session": pivot, "method": "ransac", "ransac": {"consensus": 0.99}});
    let failed = app.submit_job("pivot_calibration", params).await;
    assert_eq!(app.run_pending_jobs().await, 1);
    let failed_id = failed["id"].as_i64().unwrap();
    assert_eq!(app.job(failed_id).await["status"], "failed");
    let p = refused(&app, json!({"session": spin, "pivot_job": failed_id}), 422).await;
    assert_eq!(error_fields(&p), ["pivot_job"]);
    assert!(p["errors"][0]["message"].as_str().unwrap().contains("failed"), "{p}");
    refused(&app, json!({"session": spin, "pivot_job": 9999}), 404).await;
    refused(&app, json!({"session": spin, "tip": [0, 0]}), 400).await;
    refused(&app, json!({"session": spin, "spin": true}), 400).await;
}
