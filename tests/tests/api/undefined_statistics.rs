//! Undefined statistics are `null` with a reason, never a made-up number, and
//! absurd but finite job params are refused at submission naming the field
//! (docs/reliability.md, "Job queue bounds"), over real HTTP.

use serde_json::{Value, json};
use trackerr_tests::{TestApp, error_fields, expect_problem, spawn_app};

const TRACKER: &str = "certus-1";

/// `POST /jobs`, expecting 422; the fields named.
async fn refused_fields(app: &TestApp, kind: &str, params: Value) -> Vec<String> {
    let r = app.post_json("/api/v1/jobs", &json!({"kind": kind, "params": params})).await;
    let problem = expect_problem(r, 422).await;
    let fields = error_fields(&problem);
    assert!(!fields.is_empty(), "{problem}");
    fields
}

fn calibration(repeats: u64, models: Value) -> Value {
    json!({"tool": "standard-pointer", "models": models, "n_poses": 20, "repeats": repeats, "seed": 1})
}

#[tokio::test]
async fn an_undefined_correlation_is_null_with_its_reason() {
    let app = spawn_app().await;
    let noisy = json!([{"builtin": "paper-table3"}]);
    // One repeat: no correlation over repeats exists (was reported as 0.0).
    let r = app.run_job("simulate_calibration", calibration(1, noisy.clone())).await.1;
    let m = &r["models"][0];
    assert!(m["corr_pts_ecal"].is_null(), "{m}");
    assert!(m["corr_pts_ecal_undefined"].as_str().unwrap_or_default().contains("fewer than two"), "{m}");
    // A noise-free model: PTS and E_cal are the same in every repeat.
    let exact = json!([{"inline": {"systematic": null, "random": null}, "label": "exact"}]);
    let r = app.run_job("simulate_calibration", calibration(4, exact)).await.1;
    let m = &r["models"][0];
    assert!(m["corr_pts_ecal"].is_null(), "{m}");
    assert!(m["corr_pts_ecal_undefined"].as_str().unwrap_or_default().contains("noise-free model"), "{m}");
    // Enough noisy repeats: a number, and no reason.
    let r = app.run_job("simulate_calibration", calibration(8, noisy)).await.1;
    let m = &r["models"][0];
    assert!(m["corr_pts_ecal"].as_f64().is_some_and(|c| (-1.0..=1.0).contains(&c)), "{m}");
    assert!(m["corr_pts_ecal_undefined"].is_null(), "{m}");
}

#[tokio::test]
async fn absurd_but_finite_params_are_refused_naming_the_field() {
    let app = spawn_app().await;
    let r = app.post_json("/api/v1/trackers", &json!({"name": TRACKER})).await;
    assert_eq!(r.status(), 201);

    let mut p = calibration(4, json!([{"builtin": "paper-table3"}]));
    p["poses"] = json!({"synthetic": {"kind": "pivot", "frames": 200, "divot": [1e308, 0, -2000]}});
    assert_eq!(refused_fields(&app, "simulate_calibration", p).await, ["poses.synthetic.divot"]);

    let synth = |motion: Value| json!({"tracker": TRACKER, "tool": "standard-pointer", "truth": {"builtin": "paper-table3"}, "motion": motion});
    let divot = synth(json!({"kind": "pivot", "frames": 10, "divot": [0, -1e300, 0]}));
    assert_eq!(refused_fields(&app, "synthesize_session", divot).await, ["motion.divot"]);
    let pose = json!({"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "translation": [0, 0, 1e200]});
    let fixed = synth(json!({"kind": "static", "frames": 10, "pose": pose}));
    assert_eq!(refused_fields(&app, "synthesize_session", fixed).await, ["motion.pose.translation"]);

    for d in [1e308, -1e308] {
        let lap = json!({"collars": ["collar-flat"], "models": [{"builtin": "paper-table3"}], "poses": 10,
                         "distances_mm": [0, 50, d]});
        assert_eq!(refused_fields(&app, "simulate_laparoscope", lap).await, ["distances_mm[2]"]);
    }

    // A 1e300 mm² covariance, inline in a job and imported as a model.
    let huge = json!({"systematic": null, "random": {"kind": "normal",
                      "covariance": [[1e300, 0, 0], [0, 0.01, 0], [0, 0, 0.01]]}});
    let fields = refused_fields(&app, "simulate_calibration", calibration(4, json!([{"inline": huge}]))).await;
    assert_eq!(fields.len(), 1);
    assert!(fields[0].contains("random.covariance[0][0]"), "{fields:?}");
    let r = app.post_json(&format!("/api/v1/trackers/{TRACKER}/models"), &huge).await;
    let problem = expect_problem(r, 422).await;
    assert_eq!(error_fields(&problem), ["random.covariance[0][0]"], "{problem}");
    let list: Value = app.get("/api/v1/jobs").await.json().await.unwrap();
    assert_eq!(list["jobs"].as_array().map(Vec::len), Some(0), "nothing was queued: {list}");
}
