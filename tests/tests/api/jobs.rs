//! `/api/v1/jobs`: validation before queuing, the pivot job against
//! `trackerr pivot`, server-sent events, cancellation, list filters, the lab
//! flow of synthesize → fit_error_model (model versions 1 then 2) → a navigation
//! client polling the model (304), correcting a frame and predicting the tip
//! error, and `/metrics`. Jobs run to their end through
//! `TestApp::run_pending_jobs`; the test of progress events and cancelling a
//! running job has a worker.

use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use trackerr_server::cli::pivot::PivotInput;
use trackerr_tests::{TestApp, error_fields, expect_problem, long_job, repo_root, spawn_app};

const TRACKER: &str = "certus-1";

async fn with_tracker(app: TestApp) -> TestApp {
    let r = app.post_json("/api/v1/trackers", &json!({"name": TRACKER})).await;
    assert_eq!(r.status(), 201);
    app
}

/// `POST /jobs` expecting a problem with `status`.
async fn refused(app: &TestApp, kind: &str, params: Value, status: u16) -> Value {
    let r = app.post_json("/api/v1/jobs", &json!({"kind": kind, "params": params})).await;
    expect_problem(r, status).await
}

/// Server-sent events of a job until the stream closes: (event, data) pairs.
async fn events(app: &TestApp, id: i64) -> Vec<(String, Value)> {
    let mut r = app.get(&format!("/api/v1/jobs/{id}/events")).await;
    assert_eq!(r.status(), 200);
    let ct = r.headers()["content-type"].to_str().unwrap().to_string();
    assert!(ct.starts_with("text/event-stream"), "{ct}");
    let mut text = String::new();
    let deadline = Instant::now() + Duration::from_secs(300);
    while let Some(chunk) = tokio::time::timeout_at(deadline.into(), r.chunk()).await.expect("stream closes").unwrap() {
        text.push_str(std::str::from_utf8(&chunk).unwrap());
    }
    let mut out = Vec::new();
    for block in text.split("\n\n") {
        let (mut event, mut data) = (String::new(), String::new());
        for line in block.lines() {
            if let Some(v) = line.strip_prefix("event:") {
                event = v.trim().to_string();
            } else if let Some(v) = line.strip_prefix("data:") {
                data.push_str(v.trim());
            }
        }
        if !event.is_empty() {
            out.push((event, serde_json::from_str(&data).unwrap()));
        }
    }
    out
}

fn pose_files() -> Vec<PathBuf> {
    let dir = repo_root().join("testdata/pivot-sksurgery/poses");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.retain(|p| p.extension().is_some_and(|e| e == "txt"));
    files.sort();
    files
}

/// scikit-surgery's pivot recording as a `csv-poses` file.
fn csv_poses() -> String {
    let mut text = String::from("frame,time");
    for r in 0..4 {
        for c in 0..4 {
            text.push_str(&format!(",m{r}{c}"));
        }
    }
    text.push('\n');
    for (j, file) in pose_files().iter().enumerate() {
        let m: Vec<String> = std::fs::read_to_string(file).unwrap().split_whitespace().map(String::from).collect();
        assert_eq!(m.len(), 16);
        text.push_str(&format!("{j},{}", j as f64 / 30.0));
        for v in m {
            text.push(',');
            text.push_str(&v);
        }
        text.push('\n');
    }
    text
}

async fn upload_poses(app: &TestApp, csv: &str) -> i64 {
    let r = app
        .client
        .post(app.url(&format!("/api/v1/trackers/{TRACKER}/sessions?tool=standard-pointer&format=csv-poses")))
        .header("content-type", "text/csv")
        .body(csv.to_string())
        .send()
        .await
        .unwrap();
    let status = r.status();
    let body: Value = r.json().await.unwrap();
    assert_eq!(status, 201, "{body}");
    body["id"].as_i64().unwrap()
}

fn synth_params(tool: &str, frames: u64, seed: u64) -> Value {
    json!({
        "tracker": TRACKER, "tool": tool, "truth": {"builtin": "paper-table3"},
        "motion": {"kind": "pivot", "frames": frames, "frame_rate_hz": 30}, "seed": seed
    })
}

#[tokio::test]
async fn params_are_checked_before_queuing() {
    let app = with_tracker(spawn_app().await).await;
    let session = upload_poses(&app, &csv_poses()).await;

    // Body and params that do not parse: 400; not JSON: 415.
    let r = app.client.post(app.url("/api/v1/jobs")).header("content-type", "text/plain").body("{}").send().await;
    expect_problem(r.unwrap(), 415).await;
    let r = app.client.post(app.url("/api/v1/jobs")).header("content-type", "application/json").body("{").send();
    expect_problem(r.await.unwrap(), 400).await;
    refused(&app, "pivot_calibration", json!({"session": "one"}), 400).await;
    refused(&app, "pivot_calibration", json!({}), 400).await;
    refused(&app, "pivot_calibration", json!({"session": session, "sesion": 1}), 400).await;
    let p = app.post_json("/api/v1/jobs", &json!({"kind": "pivot_calibration", "params": [1]})).await;
    expect_problem(p, 400).await;
    let p = refused(&app, "no_such_kind", json!({}), 422).await;
    assert_eq!(error_fields(&p), ["kind"]);

    // Unknown references: 404.
    refused(&app, "pivot_calibration", json!({"session": 999}), 404).await;
    refused(&app, "pivot_calibration", json!({"session": session, "tool": "nope"}), 404).await;
    let fit = json!({"tracker": "nope", "random_session": session, "systematic_session": session});
    refused(&app, "fit_error_model", fit, 404).await;
    let mut synth = synth_params("standard-pointer", 10, 0);
    synth["truth"] = json!({"model_id": 999});
    refused(&app, "synthesize_session", synth, 404).await;
    refused(&app, "synthesize_session", synth_params("no-tool", 10, 0), 404).await;

    // Unusable: 422, with the field named.
    let p = refused(&app, "reference_body", json!({"session": session}), 422).await;
    assert_eq!(error_fields(&p), ["session"], "a pose session has no markers to average");
    let fit = json!({"tracker": TRACKER, "random_session": session, "systematic_session": session});
    let p = refused(&app, "fit_error_model", fit.clone(), 422).await;
    assert_eq!(error_fields(&p), ["random_session"]);
    // An enumerated param is an enum: a value outside it does not parse (400), naming the field.
    let mut bad = fit.clone();
    bad["method"] = json!("magic");
    assert_eq!(error_fields(&refused(&app, "fit_error_model", bad, 400).await), ["params.method"]);
    let p = refused(&app, "synthesize_session", synth_params("standard-pointer", 10_000_001, 0), 422).await;
    assert_eq!(error_fields(&p), ["motion.frames"]);
    let mut inline = synth_params("standard-pointer", 10, 0);
    inline["truth"] = json!({"inline": {"systematic": null, "random": {"kind": "normal", "covariance": [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]}}});
    refused(&app, "synthesize_session", inline, 422).await;
    let cal = |n_poses: u64, repeats: u64| json!({"tool": "standard-pointer", "models": [{"builtin": "paper-table3"}], "n_poses": n_poses, "repeats": repeats});
    assert_eq!(error_fields(&refused(&app, "simulate_calibration", cal(100, 1_000_001), 422).await), ["repeats"]);
    assert_eq!(error_fields(&refused(&app, "simulate_calibration", cal(100_001, 10), 422).await), ["n_poses"]);
    let lap = json!({"collars": ["collar-flat"], "models": [{"builtin": "paper-table3"}], "poses": 1_000_001});
    assert_eq!(error_fields(&refused(&app, "simulate_laparoscope", lap, 422).await), ["poses"]);
    refused(&app, "reproduce_paper", json!({"quick": "yes"}), 400).await;
    refused(&app, "reproduce_paper", json!({"seed": -1}), 400).await;

    // Nothing was queued by any refusal.
    let list: Value = app.get("/api/v1/jobs").await.json().await.unwrap();
    assert_eq!(list["jobs"].as_array().unwrap().len(), 0, "{list}");

    // Reading: unknown jobs and bad filters.
    expect_problem(app.get("/api/v1/jobs/999").await, 404).await;
    expect_problem(app.get("/api/v1/jobs/999/result").await, 404).await;
    expect_problem(app.get("/api/v1/jobs/999/events").await, 404).await;
    expect_problem(app.client.post(app.url("/api/v1/jobs/999/cancel")).send().await.unwrap(), 404).await;
    expect_problem(app.get("/api/v1/jobs?status=done").await, 400).await;
    expect_problem(app.get("/api/v1/jobs?kind=nope").await, 400).await;
    expect_problem(app.get("/api/v1/jobs/abc").await, 400).await;
}

// The same numbers as `trackerr pivot --json` on the same file.
trackerr_tests::on_each_backend!(pivot_job_matches_the_command_line => pivot_job_matches_the_command_line_on);

async fn pivot_job_matches_the_command_line_on(app: TestApp) {
    let app = with_tracker(app).await;
    let csv = csv_poses();
    let session = upload_poses(&app, &csv).await;
    let (job, result) = app.run_job("pivot_calibration", json!({"session": session})).await;
    assert_eq!(
        job["params"],
        json!({"session": session, "tool": "standard-pointer", "method": "algebraic"}),
        "defaults are filled in"
    );

    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("poses.csv");
    std::fs::write(&file, &csv).unwrap();
    let cli = trackerr_server::cli::pivot::run(&PivotInput {
        format: Some("csv-poses"),
        json: true,
        ..PivotInput::new(&file)
    })
    .unwrap();
    let cli: Value = serde_json::from_str(&cli).unwrap();
    // The job also says why it predicts no calibration error (no active model).
    let mut result = result;
    let reason = result.as_object_mut().unwrap().remove("predicted_error_unavailable").unwrap();
    assert!(reason.as_str().unwrap().contains("no active model"), "{reason}");
    assert_eq!(result, cli);
    assert_eq!(result["frames_used"], pose_files().len());
    let tip = result["tip"].as_array().unwrap();
    for (got, want) in tip.iter().zip([-14.476, 395.143, -7.558]) {
        assert!((got.as_f64().unwrap() - want).abs() < 2e-3, "tip {tip:?}");
    }

    // Finished job: its event stream gives progress, then the final status.
    let id = job["id"].as_i64().unwrap();
    let ev = events(&app, id).await;
    assert_eq!(ev.len(), 2, "{ev:?}");
    assert_eq!(ev[0].0, "progress");
    assert_eq!(ev[0].1["progress"], 1.0);
    assert_eq!(ev[1].0, "status");
    assert_eq!(ev[1].1["status"], "succeeded");
    assert_eq!(ev[1].1["id"], id);

    // Filters.
    let ids =
        |v: Value| -> Vec<i64> { v["jobs"].as_array().unwrap().iter().map(|j| j["id"].as_i64().unwrap()).collect() };
    let all: Value = app.get("/api/v1/jobs?status=succeeded&kind=pivot_calibration").await.json().await.unwrap();
    assert_eq!(ids(all), [id]);
    let none: Value = app.get("/api/v1/jobs?status=queued").await.json().await.unwrap();
    assert!(ids(none).is_empty());
    let none: Value = app.get("/api/v1/jobs?kind=fit_error_model").await.json().await.unwrap();
    assert!(ids(none).is_empty());

    // Metrics: jobs from the database, HTTP requests by route.
    let r = app.get("/metrics").await;
    assert_eq!(r.status(), 200);
    let text = r.text().await.unwrap();
    assert!(text.contains("trackerr_jobs{kind=\"pivot_calibration\",status=\"succeeded\"} 1"), "{text}");
    assert!(text.contains("trackerr_job_duration_seconds_count{kind=\"pivot_calibration\"}"), "{text}");
    assert!(text.contains("trackerr_http_requests_total{method=\"POST\",route=\"/api/v1/jobs\",status=\"202\"}"));
    assert!(text.contains("trackerr_http_request_duration_seconds_bucket{method=\"GET\",route=\"/api/v1/jobs/{id}\""));
}

#[tokio::test]
async fn failed_jobs_explain_and_have_no_result() {
    let app = with_tracker(spawn_app().await).await;
    // Three poses about one axis: degenerate, refused by the motion check
    // before a job exists (docs/method.md §3.3).
    let mut csv = String::from("frame,time,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n");
    for j in 0..3 {
        let a = (j as f64 * 10.0).to_radians();
        let (c, s) = (a.cos(), a.sin());
        csv.push_str(&format!("{j},{j},{c},{},0,10,{s},{c},0,20,0,0,1,30,0,0,0,1\n", -s));
    }
    let session = upload_poses(&app, &csv).await;
    let p = refused(&app, "pivot_calibration", json!({"session": session}), 422).await;
    assert!(p["detail"].as_str().unwrap().contains("rank 5 of 6"), "{p}");
    // scikit-surgery's noisy recording asked for a RANSAC consensus of 99 %:
    // the data can only tell at run time, so the job fails and says why.
    let session = upload_poses(&app, &csv_poses()).await;
    let params = json!({"session": session, "method": "ransac", "ransac": {"consensus": 0.99}});
    let job = app.submit_job("pivot_calibration", params).await;
    let id = job["id"].as_i64().unwrap();
    assert_eq!(app.run_pending_jobs().await, 1);
    let done = app.job(id).await;
    assert_eq!(done["status"], "failed", "{done}");
    assert_eq!(done["error"]["title"], "cannot calibrate");
    assert!(done["error"]["detail"].as_str().unwrap().contains("no consensus"), "{done}");
    let p = expect_problem(app.get(&format!("/api/v1/jobs/{id}/result")).await, 409).await;
    assert!(p["detail"].as_str().unwrap().contains("failed"));
}

trackerr_tests::on_each_backend!(events_cancel_and_queue_order => events_cancel_and_queue_order_on, |c| c.workers = 1);

async fn events_cancel_and_queue_order_on(app: TestApp) {
    let app = with_tracker(app).await;
    let long = app.submit_job("simulate_calibration", long_job()["params"].clone()).await;
    let long_id = long["id"].as_i64().unwrap();
    assert_eq!(long["params"]["seed"], 3);
    assert_eq!(long["params"]["poses"]["synthetic"]["frames"], 5838, "defaults are filled in");
    // One worker: the second job waits in the queue and is cancelled at once.
    let queued = app.submit_job("simulate_calibration", long_job()["params"].clone()).await;
    let queued_id = queued["id"].as_i64().unwrap();
    let r = app.client.post(app.url(&format!("/api/v1/jobs/{queued_id}/cancel"))).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let cancelled: Value = r.json().await.unwrap();
    assert_eq!(cancelled["status"], "cancelled", "{cancelled}");
    expect_problem(app.get(&format!("/api/v1/jobs/{queued_id}/result")).await, 409).await;

    // Follow the long job while it runs; cancel it once it has made progress.
    let start = Instant::now();
    loop {
        let job: Value = app.get(&format!("/api/v1/jobs/{long_id}")).await.json().await.unwrap();
        if job["status"] == "running" && job["progress"].as_f64().unwrap() > 0.01 {
            assert_eq!(job["stage"], "calibrations");
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "no progress: {job}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    expect_problem(app.get(&format!("/api/v1/jobs/{long_id}/result")).await, 409).await;
    let app2 = app.client.clone();
    let cancel_url = app.url(&format!("/api/v1/jobs/{long_id}/cancel"));
    let canceller = tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(1500)).await;
        app2.post(cancel_url).send().await.unwrap().json::<Value>().await.unwrap()
    });
    let ev = events(&app, long_id).await;
    let asked = canceller.await.unwrap();
    assert!(["running", "cancelled"].contains(&asked["status"].as_str().unwrap()), "{asked}");
    let (last, rest) = ev.split_last().unwrap();
    assert_eq!(last.0, "status");
    assert_eq!(last.1["status"], "cancelled", "{ev:?}");
    assert!(rest.len() >= 2, "several progress events while it ran: {ev:?}");
    let fractions: Vec<f64> = rest
        .iter()
        .map(|(e, d)| {
            assert_eq!(e, "progress");
            d["progress"].as_f64().unwrap()
        })
        .collect();
    assert!(fractions.windows(2).all(|w| w[0] <= w[1]), "{fractions:?}");
    let job: Value = app.get(&format!("/api/v1/jobs/{long_id}")).await.json().await.unwrap();
    assert_eq!(job["status"], "cancelled");
    assert!(job["finished_at"].is_string());

    // The worker is free again: a small job runs.
    let small = json!({"tool": "standard-pointer", "models": [{"builtin": "paper-table3", "label": "truth"}],
                       "n_poses": 20, "repeats": 16, "seed": 1});
    let small = app.submit_job("simulate_calibration", small).await;
    let small_id = small["id"].as_i64().unwrap();
    let done = app.wait_final(None, small_id, Duration::from_secs(300)).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["progress"], 1.0);
    let r = app.get(&format!("/api/v1/jobs/{small_id}/result")).await;
    assert_eq!(r.status(), 200);
    let result: Value = r.json().await.unwrap();
    assert_eq!(result["models"][0]["label"], "truth");
    let list: Value = app.get("/api/v1/jobs?status=cancelled").await.json().await.unwrap();
    assert_eq!(list["jobs"].as_array().unwrap().len(), 2);
}

// The lab flow: synthesize a pointer and a composite session with the
// reference model, fit the tracker's model twice (versions 1 and 2).
trackerr_tests::on_each_backend!(lab_flow_fits_and_stores_model_versions => lab_flow_fits_and_stores_model_versions_on);

async fn lab_flow_fits_and_stores_model_versions_on(app: TestApp) {
    let app = with_tracker(app).await;
    let (_, pointer) = app.run_job("synthesize_session", synth_params("standard-pointer", 5838, 11)).await;
    let (job, composite) = app.run_job("synthesize_session", synth_params("composite", 5530, 12)).await;
    assert_eq!(job["params"]["visibility_cone_deg"], 70.0);
    let (pointer, composite) = (pointer["session"].as_i64().unwrap(), composite["session"].as_i64().unwrap());
    let s: Value = app.get(&format!("/api/v1/sessions/{composite}")).await.json().await.unwrap();
    assert_eq!(s["frames"], 5530);
    assert_eq!(s["markers"], 22);
    assert_eq!(s["format"], "synthetic");
    assert_eq!(s["tracker"], TRACKER);

    // Reference body: a taken `save_as` is refused (409); a new one is stored.
    let p = refused(&app, "reference_body", json!({"session": composite, "save_as": "composite"}), 409).await;
    assert!(p["detail"].as_str().unwrap().contains("composite"));
    let (_, body) = app.run_job("reference_body", json!({"session": composite, "save_as": "composite-refined"})).await;
    assert_eq!(body["tool"]["name"], "composite-refined");
    assert!(body["fre_rms_mm"].as_f64().unwrap() < body["nominal_fre_rms_mm"].as_f64().unwrap() + 1e-9);
    let saved: Value = app.get("/api/v1/tools/composite-refined").await.json().await.unwrap();
    assert_eq!(saved, body["tool"]);

    let fit = json!({"tracker": TRACKER, "random_session": pointer, "systematic_session": composite});
    let (job, first) = app.run_job("fit_error_model", fit.clone()).await;
    assert_eq!(job["params"]["reference"], "stored");
    assert_eq!(job["params"]["method"], "paper");
    assert_eq!(first["version"], 1);
    let d = &first["diagnostics"];
    assert!(d["samples"].as_u64().unwrap() > 1000, "{d}");
    assert!(d["frames_used"].as_u64().unwrap() > 10);
    let loo = d["loo_samples"].as_array().unwrap();
    assert!(!loo.is_empty() && loo.len() <= 2000);
    assert_eq!(loo[0]["error"].as_array().unwrap().len(), 3);
    for v in ["theta", "phi", "x", "y", "z", "speed"] {
        assert!(d["correlations"][v]["x"].is_number(), "{v}: {d}");
    }
    eprintln!(
        "fit (paper, stored): samples {}, frames {}, residual {}, sigma {}, corr(e_x, theta) {}",
        d["samples"], d["frames_used"], d["residual_rms_mm"], d["random"]["sigma_mm"], d["correlations"]["theta"]["x"]
    );
    // The random part recovers the truth (docs/method.md §7, R1).
    let sigma = &d["random"]["sigma_mm"];
    for (axis, truth) in [("x", 0.023), ("y", 0.026), ("z", 0.110)] {
        let got = sigma[axis].as_f64().unwrap();
        assert!((got - truth).abs() < 0.25 * truth, "σ_{axis} = {got}, truth {truth}");
    }
    let id = first["model_id"].as_i64().unwrap();
    let stored: Value = app.get(&format!("/api/v1/models/{id}")).await.json().await.unwrap();
    assert_eq!(stored["version"], 1);
    assert_eq!(stored["model"], first["model"]);
    assert_eq!(stored["source"]["job_id"], job["id"]);
    let tracker: Value = app.get(&format!("/api/v1/trackers/{TRACKER}")).await.json().await.unwrap();
    assert_eq!(tracker["active_model_id"], Value::Null, "not activated by default");

    let mut refined = fit;
    refined["reference"] = json!("refined");
    refined["activate"] = json!(true);
    let (_, second) = app.run_job("fit_error_model", refined).await;
    assert_eq!(second["version"], 2);
    assert_eq!(second["activated"], true);
    let tracker: Value = app.get(&format!("/api/v1/trackers/{TRACKER}")).await.json().await.unwrap();
    assert_eq!(tracker["active_model_id"], second["model_id"]);
    let active: Value = app.get(&format!("/api/v1/trackers/{TRACKER}/model")).await.json().await.unwrap();
    assert_eq!(active["version"], 2);

    // A navigation system polls the active model: 304 while it is unchanged ...
    let r = app.get(&format!("/api/v1/trackers/{TRACKER}/model")).await;
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    let r = app.client.get(app.url(&format!("/api/v1/trackers/{TRACKER}/model"))).header("if-none-match", &etag);
    assert_eq!(r.send().await.unwrap().status(), 304);
    // ... corrects a measured frame of the composite session with it ...
    let frames: Value = app.get(&format!("/api/v1/sessions/{composite}/frames")).await.json().await.unwrap();
    let ids = frames["markers"].as_array().unwrap();
    let frame = frames["frames"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["positions"].as_array().unwrap().iter().all(|p| !p.is_null()))
        .unwrap();
    let markers: serde_json::Map<String, Value> = ids
        .iter()
        .zip(frame["positions"].as_array().unwrap())
        .map(|(id, p)| (id.as_str().unwrap().to_string(), p.clone()))
        .collect();
    let r = app
        .post_json(&format!("/api/v1/trackers/{TRACKER}/correct"), &json!({"tool": "composite", "markers": markers}))
        .await;
    assert_eq!(r.status(), 200);
    let corrected: Value = r.json().await.unwrap();
    assert_eq!(corrected["model_id"], second["model_id"]);
    assert_eq!(corrected["corrected"].as_object().unwrap().len(), 22);
    let moved =
        (0..3).map(|k| corrected["corrected"]["C11"][k].as_f64().unwrap() - markers["C11"][k].as_f64().unwrap());
    let moved = moved.map(|d| d * d).sum::<f64>().sqrt();
    assert!(moved > 1e-4 && moved < 1.0, "the correction moves a marker by f(θ, φ): {moved} mm");
    assert!(corrected["fre_mm"].as_f64().unwrap() < 0.5, "{corrected}");
    // ... and asks for the predicted error at the tip in that pose.
    let predict = json!({"tool": "composite", "model": {"model_id": second["model_id"]}, "pose": corrected["pose"]});
    let r = app.post_json("/api/v1/predict", &predict).await;
    assert_eq!(r.status(), 200);
    let tip: Value = r.json().await.unwrap();
    let rms = tip["targets"]["tip"]["rms_mm"].as_f64().unwrap();
    assert!(rms > 0.01 && rms < 2.0, "predicted tip error {rms} mm");
}

/// Same params and seed → the same result bytes; another seed → another session.
#[tokio::test]
async fn synthesis_is_reproducible() {
    let a = with_tracker(spawn_app().await).await;
    let b = with_tracker(spawn_app().await).await;
    let p = synth_params("standard-pointer", 500, 5);
    let (_, ra) = a.run_job("synthesize_session", p.clone()).await;
    let (_, rb) = b.run_job("synthesize_session", p).await;
    assert_eq!(ra, rb);
    let frames = |app: &TestApp, id: i64| {
        let url = app.url(&format!("/api/v1/sessions/{id}/frames"));
        let client = app.client.clone();
        async move { client.get(url).send().await.unwrap().text().await.unwrap() }
    };
    let id = ra["session"].as_i64().unwrap();
    assert_eq!(frames(&a, id).await, frames(&b, id).await);
    let (_, rc) = a.run_job("synthesize_session", synth_params("standard-pointer", 500, 6)).await;
    assert_ne!(frames(&a, rc["session"].as_i64().unwrap()).await, frames(&a, id).await);
}

// The simulation kinds that core provides run through the queue; the joint
// fit is wired too.
trackerr_tests::on_each_backend!(simulations_and_the_joint_fit_run => simulations_and_the_joint_fit_run_on);

async fn simulations_and_the_joint_fit_run_on(app: TestApp) {
    let app = with_tracker(app).await;
    let models = json!([{"builtin": "paper-table3"}, {"inline": {"systematic": null,
        "random": {"kind": "normal", "covariance": [[0.000576, 0, 0], [0, 0.000529, 0], [0, 0, 0.006561]]}}}]);
    let t = Instant::now();
    let lap = json!({"collars": ["collar-flat", "collar-bumpy"], "models": models, "poses": 300,
                     "obscured": [0, 3, 6], "distances_mm": [0, 50], "seed": 2});
    let (job, r) = app.run_job("simulate_laparoscope", lap).await;
    assert_eq!(r["rows"].as_array().unwrap().len(), 2 * 2 * 3, "{r}");
    assert_eq!(r["rows"][3]["model"], "inline-1", "default labels by position");
    assert!(r["distance_sweep"].is_array());
    assert_eq!(job["params"]["seed"], 2);
    eprintln!("simulate_laparoscope: {:?}", t.elapsed());

    let (_, composite) = app.run_job("synthesize_session", synth_params("composite", 1500, 4)).await;
    let composite = composite["session"].as_i64().unwrap();
    let t = Instant::now();
    let vis =
        json!({"session": composite, "models": models, "correction_model": {"builtin": "paper-table3"}, "seed": 1});
    let (_, r) = app.run_job("simulate_visibility", vis).await;
    let counts = r["visible_counts"].as_array().unwrap();
    assert_eq!(r["measured_e_cal_mm"].as_array().unwrap().len(), counts.len());
    assert_eq!(r["corrected_e_cal_mm"].as_array().unwrap().len(), counts.len());
    assert_eq!(r["models"].as_array().unwrap().len(), 2);
    eprintln!("simulate_visibility: {:?}", t.elapsed());

    let t = Instant::now();
    let est = json!({"truth": {"builtin": "paper-table3"}, "random_tool": "standard-pointer",
                     "systematic_tool": "composite", "seed": 1});
    let (_, r) = app.run_job("validate_estimation", est).await;
    for axis in ["x", "y", "z"] {
        assert!(r["random"]["sigma_estimated"][axis].is_number(), "{r}");
        assert!(r["systematic"]["mean_abs_estimated"][axis].is_number(), "{r}");
    }
    eprintln!("validate_estimation: {:?}", t.elapsed());

    let (_, pointer) = app.run_job("synthesize_session", synth_params("standard-pointer", 2000, 3)).await;
    let t = Instant::now();
    let fit = json!({"tracker": TRACKER, "random_session": pointer["session"], "systematic_session": composite,
                     "method": "joint"});
    let (_, r) = app.run_job("fit_error_model", fit).await;
    assert_eq!(r["diagnostics"]["method"], "joint");
    assert_eq!(r["version"], 1);
    assert!(r["model"]["systematic"]["terms"].as_array().unwrap().len() == 10);
    eprintln!("fit_error_model joint: {:?}", t.elapsed());
}

// `reproduce_paper --quick` through the queue: the claim table of R1–R7.
trackerr_tests::on_each_backend!(reproduce_paper_quick => reproduce_paper_quick_on);

async fn reproduce_paper_quick_on(app: TestApp) {
    let t = Instant::now();
    let (job, r) = app.run_job("reproduce_paper", json!({"quick": true, "seed": 1})).await;
    eprintln!("reproduce_paper quick: {:?}", t.elapsed());
    assert_eq!(job["params"], json!({"quick": true, "seed": 1}));
    let ids: Vec<&str> = r["claims"].as_array().unwrap().iter().map(|c| c["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["R1", "R2", "R3", "R4", "R5", "R6", "R7"], "{r}");
    for c in r["claims"].as_array().unwrap() {
        assert!(c["holds"].is_boolean(), "{c}");
    }
}
