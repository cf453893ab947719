//! The pivot calibration methods and the motion check over HTTP
//! (docs/method.md §3.3.1 and §3.3.2): each method's job
//! result equals `trackerr pivot --method …` on the same file, RANSAC and the
//! iterative rejection flag injected outliers that the algebraic fit only
//! warns about, settings of another method and out-of-range settings are
//! refused with the field at fault, and a tool held still is refused at
//! submission with the figures, before any job exists.

use serde_json::{Value, json};
use trackerr_core::pivot::PivotMethod;
use trackerr_core::pivot::iterative::IterativeOptions;
use trackerr_core::pivot::ransac::RansacOptions;
use trackerr_server::cli::pivot::PivotInput;
use trackerr_tests::formats::PivotRecording;
use trackerr_tests::{TestApp, error_fields, expect_problem, read_json, spawn_app};

const TRACKER: &str = "lab-polaris";
const TOOL: &str = "pivot-tool";

/// ±0.05 mm of deterministic wobble on every translation, so that the
/// residuals have a spread.
fn wobble(rec: &mut PivotRecording) {
    for (j, pose) in rec.poses.iter_mut().enumerate() {
        let t = j as f64;
        pose[3] += 0.05 * (1.7 * t).sin();
        pose[7] += 0.05 * (2.3 * t).cos();
        pose[11] += 0.05 * (3.1 * t).sin();
    }
}

/// The wobble, and every 10th pose's translation shifted by 15–30 mm: the
/// injected outliers.
fn with_outliers(rec: &mut PivotRecording) -> Vec<usize> {
    wobble(rec);
    let mut injected = Vec::new();
    for (j, pose) in rec.poses.iter_mut().enumerate() {
        if j % 10 == 4 {
            pose[3] += 15.0 + (j % 16) as f64;
            pose[11] -= 10.0;
            injected.push(j);
        }
    }
    injected
}

async fn upload(app: &TestApp, body: &Value) -> i64 {
    upload_for(app, TOOL, body).await
}

async fn upload_for(app: &TestApp, tool: &str, body: &Value) -> i64 {
    let r = app
        .client
        .post(app.url(&format!("/api/v1/trackers/{TRACKER}/sessions?tool={tool}")))
        .header("content-type", "application/json")
        .body(body.to_string())
        .send()
        .await
        .expect("upload");
    let status = r.status();
    let session: Value = r.json().await.expect("json");
    assert_eq!(status, 201, "{session}");
    session["id"].as_i64().expect("id")
}

async fn setup(rec: &PivotRecording) -> TestApp {
    let app = spawn_app().await;
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": TRACKER})).await.status(), 201);
    assert_eq!(app.post_json("/api/v1/tools", &rec.tool_json(TOOL)).await.status(), 201);
    app
}

#[tokio::test]
async fn each_method_over_http_equals_the_command_line() {
    let mut rec = PivotRecording::synthesize(200);
    let injected = with_outliers(&mut rec);
    let app = setup(&rec).await;
    let session = upload(&app, &rec.json_poses()).await;
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("poses.json");
    std::fs::write(&file, rec.json_poses().to_string()).expect("write");
    let ransac = RansacOptions { seed: 7, ..RansacOptions::default() };
    let iterative = IterativeOptions { k_sigma: 3.0, max_iterations: 50 };
    for (params, method) in [
        (json!({"method": "algebraic"}), PivotMethod::Algebraic),
        (json!({"method": "sphere"}), PivotMethod::Sphere),
        (json!({"method": "ransac", "ransac": {"seed": 7}}), PivotMethod::Ransac(ransac)),
        (json!({"method": "iterative", "iterative": {"max_iterations": 50}}), PivotMethod::Iterative(iterative)),
    ] {
        let mut params = params;
        params["session"] = json!(session);
        let (_, mut result) = app.run_job("pivot_calibration", params.clone()).await;
        result.as_object_mut().unwrap().remove("predicted_error_unavailable").expect("no model: a reason");
        let cli = trackerr_server::cli::pivot::run(&PivotInput {
            method: method.clone(),
            json: true,
            ..PivotInput::new(&file)
        })
        .expect("cli");
        let cli: Value = serde_json::from_str(&cli).expect("json");
        assert_eq!(result, cli, "{params}: the job and the command line agree");
        let n = rec.len();
        assert_eq!(result["residuals_mm"].as_array().expect("residuals").len(), n, "{params}");
        let (inliers, outliers) = (result["inliers"].as_array().unwrap(), result["outliers"].as_array().unwrap());
        assert_eq!(inliers.len() + outliers.len(), n);
        assert_eq!(result["frames_used"], inliers.len());
        assert_eq!(result["motion"]["rank"], 6);
        assert!(result["motion"]["swing_deg"].as_f64().unwrap() > 2.0);
        let outliers: Vec<usize> = outliers.iter().map(|v| v.as_u64().unwrap() as usize).collect();
        let tip_error = (0..3).map(|k| (result["tip"][k].as_f64().unwrap() - rec.tip[k]).abs()).fold(0.0, f64::max);
        match method.name() {
            "ransac" | "iterative" => {
                assert!(injected.iter().all(|i| outliers.contains(i)), "{params}: {outliers:?}");
                assert!(tip_error < 0.1, "{params}: tip {}", result["tip"]);
                assert_eq!(result["method"], method.name());
            }
            "sphere" => assert!(outliers.is_empty()),
            _ => {
                assert!(outliers.is_empty());
                let warnings = result["warnings"].as_array().unwrap();
                assert!(
                    warnings.iter().any(|w| w.as_str().unwrap().contains("possible outliers")),
                    "{params}: {warnings:?}"
                );
            }
        }
    }
    assert_eq!(
        result_settings(&app, session).await,
        json!({"iterations": 10, "threshold_mm": 4.0, "consensus": 0.25, "seed": 0, "early_exit": false})
    );
}

/// The RANSAC settings a job echoes when none are given: the defaults.
async fn result_settings(app: &TestApp, session: i64) -> Value {
    let (_, result) = app.run_job("pivot_calibration", json!({"session": session, "method": "ransac"})).await;
    result["ransac"].clone()
}

#[tokio::test]
async fn settings_and_still_tools_are_refused_before_queuing() {
    let rec = PivotRecording::synthesize(60);
    let app = setup(&rec).await;
    let session = upload(&app, &rec.json_poses()).await;
    let refused = |params: Value, status: u16| {
        let app = &app;
        async move {
            let r = app.post_json("/api/v1/jobs", &json!({"kind": "pivot_calibration", "params": params})).await;
            expect_problem(r, status).await
        }
    };
    for (params, field) in [
        (json!({"session": session, "ransac": {"seed": 1}}), "ransac"),
        (json!({"session": session, "method": "sphere", "iterative": {}}), "iterative"),
        (json!({"session": session, "method": "ransac", "ransac": {"consensus": 1.5}}), "ransac.consensus"),
        (json!({"session": session, "method": "ransac", "ransac": {"threshold_mm": 0.0}}), "ransac.threshold_mm"),
        (json!({"session": session, "method": "ransac", "ransac": {"iterations": 0}}), "ransac.iterations"),
        (json!({"session": session, "method": "iterative", "iterative": {"k_sigma": -1.0}}), "iterative.k_sigma"),
    ] {
        let problem = refused(params.clone(), 422).await;
        assert_eq!(error_fields(&problem), [field], "{params}: {problem}");
    }
    refused(json!({"session": session, "method": "lsq"}), 400).await;
    refused(json!({"session": session, "method": "ransac", "ransac": {"seeds": 1}}), 400).await;

    // A tool held still: the same pose with ±0.3° of tremor. Refused with the
    // figures, and no job was queued.
    let mut still = PivotRecording::synthesize(60);
    let first = still.poses[0];
    for (j, pose) in still.poses.iter_mut().enumerate() {
        let a = (0.3f64 * (j as f64).sin()).to_radians();
        let (c, s) = (a.cos(), a.sin());
        // first pose's rotation times a tiny rotation about x, tip kept on the divot.
        let r: Vec<[f64; 3]> = (0..3)
            .map(|i| {
                [
                    first[4 * i],
                    first[4 * i + 1] * c + first[4 * i + 2] * s,
                    -first[4 * i + 1] * s + first[4 * i + 2] * c,
                ]
            })
            .collect();
        for i in 0..3 {
            pose[4 * i..4 * i + 3].copy_from_slice(&r[i]);
            pose[4 * i + 3] = still.divot[i] - (0..3).map(|k| r[i][k] * still.tip[k]).sum::<f64>();
        }
    }
    let held = upload(&app, &still.json_poses()).await;
    let problem = refused(json!({"session": held}), 422).await;
    assert_eq!(error_fields(&problem), ["session"], "{problem}");
    let text = problem.to_string();
    assert!(text.contains("turned too little") && text.contains("Record again"), "{problem}");
    let jobs: Value = app.get("/api/v1/jobs").await.json().await.expect("json");
    assert_eq!(jobs["jobs"].as_array().expect("jobs").len(), 0, "nothing was queued: {jobs}");
}

/// With the tracker's active model, the result carries the calibration error
/// the model predicts for the fit's poses (docs/method.md §3.9): first order
/// always, the seeded Monte-Carlo on request, reproducible from its seed, and
/// in agreement with the first order; the comparison with the residuals says
/// by how much they understate it. Without an active model, or for the sphere
/// fit, the result says why there is none.
#[tokio::test]
async fn the_active_model_predicts_the_calibration_error() {
    // The poses of the 4-marker recording, calibrated as the standard pointer
    // (docs/method.md §5): its 6 markers span 120 mm, so registration noise
    // stays small against the tip distance and the first order holds to a
    // few percent. (With the 4-marker tool's 60 mm span the Monte-Carlo bias
    // is a third below the first order's: the second-order term of §3.9.)
    let mut rec = PivotRecording::synthesize(60);
    wobble(&mut rec);
    let app = setup(&rec).await;
    let session = upload_for(&app, "standard-pointer", &rec.json_poses()).await;
    let (_, before) = app.run_job("pivot_calibration", json!({"session": session})).await;
    assert!(before["predicted_error"].is_null());
    assert!(before["predicted_error_unavailable"].as_str().unwrap().contains("no active model"), "{before}");

    let r =
        app.post_json(&format!("/api/v1/trackers/{TRACKER}/models"), &read_json("reference/table3-model.json")).await;
    assert_eq!(r.status(), 201);
    let model: Value = r.json().await.expect("json");
    let r = app
        .client
        .put(app.url(&format!("/api/v1/trackers/{TRACKER}/active-model")))
        .json(&json!({"model_id": model["id"]}))
        .send()
        .await
        .expect("activate");
    assert_eq!(r.status(), 200);

    let params = json!({"session": session, "predict_samples": 4000, "predict_seed": 3});
    let (_, result) = app.run_job("pivot_calibration", params.clone()).await;
    let predicted = &result["predicted_error"];
    assert_eq!(predicted["model_id"], model["id"], "{result}");
    assert_eq!(predicted["model"], format!("model {} of tracker \"{TRACKER}\"", model["id"]));
    assert_eq!(predicted["tracker"], TRACKER);
    let rms = predicted["rms_mm"].as_f64().unwrap();
    let mc = &predicted["monte_carlo"];
    assert_eq!((mc["samples"].as_u64(), mc["seed"].as_u64()), (Some(4000), Some(3)));
    let mc_rms = mc["rms_mm"].as_f64().unwrap();
    // The covariances agree within the Monte-Carlo's sampling error (the
    // relative standard error of a trace from 4000 samples is at most
    // sqrt(2/4000) ≈ 2.2 %; 5 % allows it), the RMS within 15 %: on this
    // narrow cone the first order misses a second-order bias of about a
    // quarter along the weak axes (docs/method.md §3.9, measured there).
    let trace = |c: &Value| (0..3).map(|k| c[k][k].as_f64().unwrap()).sum::<f64>();
    let (c1, c2) = (trace(&predicted["covariance_mm2"]), trace(&mc["covariance_mm2"]));
    assert!((c1 - c2).abs() < 0.05 * c1, "covariance traces {c1} vs {c2}: {predicted:#}");
    assert!((mc_rms - rms).abs() < 0.15 * rms, "first order {rms} vs Monte-Carlo {mc_rms}: {predicted:#}");
    assert!(predicted["summary"].as_str().unwrap().contains("Monte-Carlo"), "{predicted}");
    let residual = predicted["residual_rms_mm"].as_f64().unwrap();
    assert!(
        (residual - (0..3).map(|k| result["tip_covariance_mm2"][k][k].as_f64().unwrap()).sum::<f64>().sqrt()).abs()
            < 1e-12
    );
    assert!((predicted["understatement"].as_f64().unwrap() - rms / residual).abs() < 1e-9 * rms / residual);
    assert!(rms > residual, "a 0.05 mm wobble hides the model's error: {result}");
    assert!(predicted["summary"].as_str().unwrap().contains("understate"), "{predicted}");
    let (_, again) = app.run_job("pivot_calibration", params).await;
    assert_eq!(again["predicted_error"], result["predicted_error"], "same seed, same figures");

    // The command line with the same model file gives the same figures.
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("poses.json");
    std::fs::write(&file, rec.json_poses().to_string()).expect("write");
    let root = trackerr_tests::repo_root();
    let (tool, model) = (root.join("reference/bodies/standard-pointer.json"), root.join("reference/table3-model.json"));
    let input = PivotInput {
        tool: Some(&tool),
        model: Some(&model),
        predict: Some((4000, 3)),
        json: true,
        ..PivotInput::new(&file)
    };
    let cli: Value = serde_json::from_str(&trackerr_server::cli::pivot::run(&input).expect("cli")).expect("json");
    for key in ["bias_mm", "covariance_mm2", "rms_mm", "residual_rms_mm", "understatement", "monte_carlo"] {
        assert_eq!(cli["predicted_error"][key], predicted[key], "{key}");
    }
    assert!(cli["predicted_error"]["model"].as_str().unwrap().contains("table3-model.json"));
    assert!(cli["predicted_error"].get("tracker").is_none());

    let (_, sphere) = app.run_job("pivot_calibration", json!({"session": session, "method": "sphere"})).await;
    assert!(sphere["predicted_error_unavailable"].as_str().unwrap().contains("sphere"), "{sphere}");
    let r = app
        .post_json(
            "/api/v1/jobs",
            &json!({"kind": "pivot_calibration", "params": {"session": session, "predict_seed": 1}}),
        )
        .await;
    assert_eq!(error_fields(&expect_problem(r, 422).await), ["predict_seed"]);
}

/// RANSAC's iterations and the prediction's Monte-Carlo count against the
/// compute budget (`--max-job-seconds`): over it, 422 naming the parameter.
#[tokio::test]
async fn ransac_and_the_monte_carlo_count_against_the_budget() {
    let rec = PivotRecording::synthesize(300);
    let app = trackerr_tests::spawn_app_with(|c| c.max_job_seconds = 1).await;
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": TRACKER})).await.status(), 201);
    assert_eq!(app.post_json("/api/v1/tools", &rec.tool_json(TOOL)).await.status(), 201);
    let session = upload(&app, &rec.json_poses()).await;
    for (params, field) in [
        (json!({"session": session, "method": "ransac", "ransac": {"iterations": 100000}}), "ransac.iterations"),
        (json!({"session": session, "predict_samples": 1000000}), "predict_samples"),
    ] {
        let r = app.post_json("/api/v1/jobs", &json!({"kind": "pivot_calibration", "params": params})).await;
        let problem = expect_problem(r, 422).await;
        assert_eq!(error_fields(&problem), [field], "{problem}");
        assert!(problem.to_string().contains("--max-job-seconds"), "{problem}");
    }
    let r = app
        .post_json(
            "/api/v1/jobs",
            &json!({"kind": "pivot_calibration", "params": {"session": session, "method": "ransac"}}),
        )
        .await;
    assert_eq!(r.status(), 202, "ten iterations are within any budget");
}
