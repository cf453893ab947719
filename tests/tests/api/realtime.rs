//! Real-time services (docs/api.md, "Real-time services"): `POST /predict` against
//! a direct first-order computation (docs/method.md §6), `POST
//! /trackers/{tracker}/correct` on noise-free frames (docs/method.md §3.8), and
//! every refusal.

use serde_json::{Value, json};
use std::collections::BTreeMap;
use trackerr_api::tool::ToolSpec;
use trackerr_core::angles::theta_phi_deg;
use trackerr_core::geometry::{Rigid, Vec3, rot_x, rot_y, rot_z};
use trackerr_core::model::ErrorModel;
use trackerr_core::prediction::predict_target;
use trackerr_core::tool::Tool;
use trackerr_tests::{TestApp, composite, error_fields, expect_problem, read_json, spawn_app};

/// A pose facing the camera: normals near +z, the body at about −2200 mm.
pub(crate) fn facing_pose() -> Rigid {
    Rigid { rotation: rot_x(-20.0) * rot_y(10.0) * rot_z(15.0), translation: Vec3::new(-235.0, -140.0, -2200.0) }
}

pub(crate) fn pose_json(p: &Rigid) -> Value {
    let r = p.rotation;
    json!({
        "rotation": (0..3).map(|i| (0..3).map(|j| r[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "translation": [p.translation.x, p.translation.y, p.translation.z],
    })
}

fn vec3(v: &Value) -> Vec3 {
    Vec3::new(v[0].as_f64().unwrap(), v[1].as_f64().unwrap(), v[2].as_f64().unwrap())
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

/// Asserts that a served prediction equals the direct core computation.
fn assert_prediction(served: &Value, tool: &Tool, pose: &Rigid, visible: &[bool], model: &ErrorModel, target: &Vec3) {
    let p = predict_target(tool, pose, visible, model, target).unwrap();
    let bias = vec3(&served["bias_mm"]);
    assert!((bias - p.bias).norm() <= 1e-12, "bias {bias} vs {}", p.bias);
    for i in 0..3 {
        for j in 0..3 {
            let c = served["covariance_mm2"][i][j].as_f64().unwrap();
            assert!(close(c, p.covariance[(i, j)], 1e-12), "cov[{i}][{j}] {c} vs {}", p.covariance[(i, j)]);
        }
    }
    assert!(close(served["rms_mm"].as_f64().unwrap(), p.rms, 1e-12));
}

#[tokio::test]
async fn predict_matches_the_first_order_computation() {
    let app = spawn_app().await;
    let tool = composite();
    let pose = facing_pose();
    let model = ErrorModel::paper_table3();
    // Facing the camera.
    for m in &tool.markers[..6] {
        assert!(pose.rotate(&m.normal.unwrap()).z > 0.8);
    }

    // Defaults: every active marker, the tool's tip as "tip".
    let body = json!({"tool": "composite", "model": {"builtin": "paper-table3"}, "pose": pose_json(&pose)});
    let r = app.post_json("/api/v1/predict", &body).await;
    assert_eq!(r.status(), 200);
    let out: Value = r.json().await.unwrap();
    assert_eq!(out["model"], "paper-table3");
    assert_eq!(out["visible"].as_array().unwrap().len(), 22);
    let targets = out["targets"].as_object().unwrap();
    assert_eq!(targets.keys().collect::<Vec<_>>(), ["tip"]);
    assert_prediction(&out["targets"]["tip"], &tool, &pose, &[true; 22], &model, &tool.tip.unwrap());
    assert!(vec3(&out["targets"]["tip"]["bias_mm"]).norm() > 1e-4, "the systematic part shows");

    // A subset of visible markers and explicit targets, with a label.
    let ids = ["P1", "P2", "P4", "P6", "C11", "C23"];
    let targets = json!({"lens": [0, 0, 180], "far": [10.5, -200, 30]});
    let body = json!({
        "tool": "composite", "model": {"builtin": "paper-table3", "label": "truth"}, "pose": pose_json(&pose),
        "visible": ids, "targets": targets,
    });
    let out: Value = app.post_json("/api/v1/predict", &body).await.json().await.unwrap();
    assert_eq!(out["model"], "truth");
    let mask: Vec<bool> = tool.markers.iter().map(|m| ids.contains(&m.id.as_str())).collect();
    assert_eq!(out["targets"].as_object().unwrap().len(), 2);
    assert_prediction(&out["targets"]["lens"], &tool, &pose, &mask, &model, &Vec3::new(0.0, 0.0, 180.0));
    assert_prediction(&out["targets"]["far"], &tool, &pose, &mask, &model, &Vec3::new(10.5, -200.0, 30.0));

    // An inline tool and an inline model; a random-only model needs no normals.
    let tri = json!({"name": "tri", "markers": [
        {"id": "A", "position": [0, 0, 0]}, {"id": "B", "position": [60, 0, 0]}, {"id": "C", "position": [0, 60, 0]},
        {"id": "D", "position": [50, 50, 10]}], "targets": {"t": [20, 20, 100]}});
    let random_only = ErrorModel::independent(Vec3::new(0.02, 0.03, 0.1));
    let body = json!({"tool": tri, "model": {"inline": random_only}, "pose": pose_json(&pose)});
    let r = app.post_json("/api/v1/predict", &body).await;
    assert_eq!(r.status(), 200);
    let out: Value = r.json().await.unwrap();
    assert_eq!(out["model"], "inline-0");
    let tri_tool: Tool = serde_json::from_value::<ToolSpec>(tri.clone()).unwrap().to_core().unwrap();
    assert_prediction(&out["targets"]["t"], &tri_tool, &pose, &[true; 4], &random_only, &Vec3::new(20.0, 20.0, 100.0));
    assert_eq!(vec3(&out["targets"]["t"]["bias_mm"]), Vec3::zeros());

    // A stored model by id.
    app.post_json("/api/v1/trackers", &json!({"name": "cam"})).await;
    let rec: Value = app
        .post_json("/api/v1/trackers/cam/models", &read_json("reference/table3-model.json"))
        .await
        .json()
        .await
        .unwrap();
    let body = json!({"tool": "composite", "model": {"model_id": rec["id"]}, "pose": pose_json(&pose)});
    let out: Value = app.post_json("/api/v1/predict", &body).await.json().await.unwrap();
    assert_eq!(out["model"], format!("model-{}", rec["id"]));
    assert_prediction(&out["targets"]["tip"], &tool, &pose, &[true; 22], &model, &tool.tip.unwrap());
}

#[tokio::test]
async fn predict_refusals() {
    let app = spawn_app().await;
    let pose = pose_json(&facing_pose());
    let ok = json!({"tool": "composite", "model": {"builtin": "paper-table3"}, "pose": pose});
    assert_eq!(app.post_json("/api/v1/predict", &ok).await.status(), 200);

    let with = |patch: Value| {
        let mut b = ok.clone();
        for (k, v) in patch.as_object().unwrap() {
            b[k] = v.clone();
        }
        b
    };
    let no_normals = json!({"name": "tri", "markers": [
        {"id": "A", "position": [0, 0, 0]}, {"id": "B", "position": [60, 0, 0]}, {"id": "C", "position": [0, 60, 0]}],
        "tip": [0, -100, 0]});
    let mut bad_model = read_json("reference/table3-model.json");
    bad_model["random"]["covariance"][1][0] = json!(1.0);
    let cases = [
        (
            json!({"pose": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1.01]], "translation": [0, 0, 0]}}),
            vec!["pose.rotation"],
        ),
        (
            json!({"pose": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, -1]], "translation": [0, 0, 0]}}),
            vec!["pose.rotation"],
        ),
        (json!({"visible": ["P1", "X9", "P3", "P4"]}), vec!["visible[1]"]),
        (json!({"visible": ["P1", "P2", "C15"]}), vec!["visible[2]"]),
        (json!({"visible": ["P1", "P2", "P1", "P4"]}), vec!["visible[2]"]),
        (json!({"visible": ["P1", "P2"]}), vec!["visible"]),
        (json!({"visible": ["P1", "P3", "P5"]}), vec!["visible"]),
        (json!({"tool": no_normals}), vec!["tool"]),
        (json!({"tool": {"name": "bad", "markers": [{"id": "A", "position": [0, 0, 0]}]}}), vec!["tool.markers"]),
        (json!({"model": {"inline": bad_model}}), vec!["model.inline.random.covariance"]),
        (json!({"model": {"builtin": "paper-table3", "label": ""}}), vec!["model.label"]),
        (json!({"targets": {}}), vec!["targets"]),
    ];
    for (patch, fields) in cases {
        let p = expect_problem(app.post_json("/api/v1/predict", &with(patch.clone())).await, 422).await;
        assert_eq!(error_fields(&p), fields, "{patch}: {p}");
    }
    // A tool without tip or targets needs `targets`.
    let bare = json!({"name": "bare", "markers": [
        {"id": "A", "position": [0, 0, 0], "normal": [0, 0, 1]}, {"id": "B", "position": [60, 0, 0], "normal": [0, 0, 1]},
        {"id": "C", "position": [0, 60, 0], "normal": [0, 0, 1]}]});
    let p = expect_problem(app.post_json("/api/v1/predict", &with(json!({"tool": bare}))).await, 422).await;
    assert_eq!(error_fields(&p), ["targets"]);

    for patch in [json!({"tool": "nope"}), json!({"model": {"builtin": "nope"}}), json!({"model": {"model_id": 99}})] {
        expect_problem(app.post_json("/api/v1/predict", &with(patch)).await, 404).await;
    }
    for patch in [
        json!({"model": {}}),
        json!({"model": {"builtin": "paper-table3", "model_id": 1}}),
        json!({"tool": 5}),
        json!({"pose": {"rotation": [1, 0, 0], "translation": [0, 0, 0]}}),
        json!({"visible": "P1"}),
    ] {
        expect_problem(app.post_json("/api/v1/predict", &with(patch)).await, 400).await;
    }
}

/// `x = R·p + T + f(θ, φ)` for each tool marker (noise free), θ, φ from `R·n`.
pub(crate) fn measured_frame(tool: &Tool, pose: &Rigid, model: &ErrorModel) -> Vec<Vec3> {
    tool.markers
        .iter()
        .map(|m| {
            let (theta, phi) = theta_phi_deg(&pose.rotate(&m.normal.unwrap()));
            pose.apply(&m.position) + model.systematic_at(theta, phi)
        })
        .collect()
}

pub(crate) fn markers_json(tool: &Tool, x: &[Vec3], keep: impl Fn(&str) -> bool) -> Value {
    let map: BTreeMap<String, [f64; 3]> =
        tool.markers.iter().zip(x).filter(|(m, _)| keep(&m.id)).map(|(m, x)| (m.id.clone(), [x.x, x.y, x.z])).collect();
    serde_json::to_value(map).unwrap()
}

pub(crate) async fn tracker_with_active(app: &TestApp, name: &str, model: &Value) -> i64 {
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": name})).await.status(), 201);
    let rec: Value = app.post_json(&format!("/api/v1/trackers/{name}/models"), model).await.json().await.unwrap();
    let id = rec["id"].as_i64().unwrap();
    let r = app
        .client
        .put(app.url(&format!("/api/v1/trackers/{name}/active-model")))
        .json(&json!({"model_id": id}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    id
}

#[tokio::test]
async fn correct_restores_a_noise_free_frame() {
    let app = spawn_app().await;
    let model_id = tracker_with_active(&app, "certus", &read_json("reference/table3-model.json")).await;
    let tool = composite();
    let model = ErrorModel::paper_table3();
    for (pose, keep) in [
        (facing_pose(), None),
        (
            Rigid {
                rotation: rot_x(-40.0) * rot_y(-25.0) * rot_z(100.0),
                translation: Vec3::new(100.0, 50.0, -2000.0),
            },
            Some(["P1", "P2", "P5", "C11", "C12", "C21", "C33", "C44"]),
        ),
    ] {
        let measured = measured_frame(&tool, &pose, &model);
        let markers = markers_json(&tool, &measured, |id| keep.is_none_or(|k| k.contains(&id)));
        let n = markers.as_object().unwrap().len();
        let r =
            app.post_json("/api/v1/trackers/certus/correct", &json!({"tool": "composite", "markers": markers})).await;
        assert_eq!(r.status(), 200);
        let out: Value = r.json().await.unwrap();
        assert_eq!(out["model_id"], model_id);
        assert!(out["iterations"].as_u64().unwrap() >= 1);
        assert_eq!(out["converged"], true);
        assert!(out["fre_mm"].as_f64().unwrap() < 1e-6, "{}", out["fre_mm"]);
        let corrected = out["corrected"].as_object().unwrap();
        assert_eq!(corrected.len(), n);
        let mut moved = 0.0f64;
        for (i, m) in tool.markers.iter().enumerate() {
            let Some(c) = corrected.get(&m.id) else { continue };
            let truth = pose.apply(&m.position);
            assert!((vec3(c) - truth).norm() < 1e-6, "{}: {} vs {truth}", m.id, vec3(c));
            moved = moved.max((measured[i] - truth).norm());
        }
        assert!(moved > 0.05, "the frame carried a systematic error");
        let rotation = &out["pose"]["rotation"];
        for i in 0..3 {
            for j in 0..3 {
                assert!((rotation[i][j].as_f64().unwrap() - pose.rotation[(i, j)]).abs() < 1e-8);
            }
        }
        assert!((vec3(&out["pose"]["translation"]) - pose.translation).norm() < 1e-6);
    }
}

#[tokio::test]
async fn correct_without_systematic_part_only_registers() {
    let app = spawn_app().await;
    let random_only = serde_json::to_value(ErrorModel::independent(Vec3::new(0.02, 0.03, 0.1))).unwrap();
    tracker_with_active(&app, "ndi", &random_only).await;
    let tool = composite();
    let pose = facing_pose();
    let measured = measured_frame(&tool, &pose, &ErrorModel::paper_table3());
    let markers = markers_json(&tool, &measured, |_| true);
    let out: Value = app
        .post_json("/api/v1/trackers/ndi/correct", &json!({"tool": "composite", "markers": markers}))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(out["corrected"], markers);
    assert_eq!(out["iterations"], 0);
    assert!(out["fre_mm"].as_f64().unwrap() > 1e-3, "the systematic error stays in the FRE");
}

trackerr_tests::on_each_backend!(correct_follows_activation_at_once => correct_follows_activation_at_once_on);

async fn correct_follows_activation_at_once_on(app: TestApp) {
    let random_only = serde_json::to_value(ErrorModel::independent(Vec3::new(0.02, 0.03, 0.1))).unwrap();
    let first = tracker_with_active(&app, "cam", &random_only).await;
    let tool = composite();
    let measured = measured_frame(&tool, &facing_pose(), &ErrorModel::paper_table3());
    let body = json!({"tool": "composite", "markers": markers_json(&tool, &measured, |_| true)});
    let url = "/api/v1/trackers/cam/correct";
    let out: Value = app.post_json(url, &body).await.json().await.unwrap();
    assert_eq!((out["model_id"].as_i64(), out["iterations"].as_u64()), (Some(first), Some(0)));

    let rec: Value = app
        .post_json("/api/v1/trackers/cam/models", &read_json("reference/table3-model.json"))
        .await
        .json()
        .await
        .unwrap();
    let second = rec["id"].as_i64().unwrap();
    // Imported but not active: still the first model.
    let out: Value = app.post_json(url, &body).await.json().await.unwrap();
    assert_eq!(out["model_id"], first);
    // Explicit model_id of this tracker.
    let out: Value = app
        .post_json(url, &json!({"tool": "composite", "markers": body["markers"], "model_id": second}))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(out["model_id"], second);
    assert!(out["fre_mm"].as_f64().unwrap() < 1e-6);
    // Activated: the next request uses it.
    let r = app
        .client
        .put(app.url("/api/v1/trackers/cam/active-model"))
        .json(&json!({"model_id": second}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let out: Value = app.post_json(url, &body).await.json().await.unwrap();
    assert_eq!(out["model_id"], second);
    assert!(out["iterations"].as_u64().unwrap() >= 1);
    assert!(out["fre_mm"].as_f64().unwrap() < 1e-6);
}

#[tokio::test]
async fn correct_refusals() {
    let app = spawn_app().await;
    let table3 = read_json("reference/table3-model.json");
    let tool = composite();
    let measured = measured_frame(&tool, &facing_pose(), &ErrorModel::paper_table3());
    let all = markers_json(&tool, &measured, |_| true);
    let body = json!({"tool": "composite", "markers": all});

    expect_problem(app.post_json("/api/v1/trackers/nope/correct", &body).await, 404).await;
    app.post_json("/api/v1/trackers", &json!({"name": "idle"})).await;
    let p = expect_problem(app.post_json("/api/v1/trackers/idle/correct", &body).await, 404).await;
    assert!(p["detail"].as_str().unwrap().contains("no active model"), "{p}");

    tracker_with_active(&app, "cam", &table3).await;
    let other = tracker_with_active(&app, "other", &table3).await;
    assert_eq!(app.post_json("/api/v1/trackers/cam/correct", &body).await.status(), 200);

    let url = "/api/v1/trackers/cam/correct";
    let with_markers = |m: Value| json!({"tool": "composite", "markers": m});
    let mut unknown = all.clone();
    unknown["X9"] = json!([0, 0, -2200]);
    let mut faulty = all.clone();
    faulty["C15"] = json!([0, 0, -2200]);
    let three_collinear = markers_json(&tool, &measured, |id| ["P1", "P3", "P5"].contains(&id));
    let two = markers_json(&tool, &measured, |id| ["P1", "P2"].contains(&id));
    let cases = [
        (with_markers(unknown), vec!["markers.X9"]),
        (with_markers(faulty), vec!["markers.C15"]),
        (with_markers(two), vec!["markers"]),
        (with_markers(json!({})), vec!["markers"]),
        (with_markers(three_collinear), vec!["markers"]),
        (json!({"tool": "composite", "markers": all, "model_id": other}), vec!["model_id"]),
    ];
    for (b, fields) in cases {
        let p = expect_problem(app.post_json(url, &b).await, 422).await;
        assert_eq!(error_fields(&p), fields, "{p}");
    }

    // A tool without normals cannot be corrected with a systematic part.
    let tri = json!({"name": "tri", "markers": [
        {"id": "A", "position": [0, 0, 0]}, {"id": "B", "position": [60, 0, 0]}, {"id": "C", "position": [0, 60, 0]}]});
    assert_eq!(app.post_json("/api/v1/tools", &tri).await.status(), 201);
    let tri_markers = json!({"A": [0, 0, -2200], "B": [60, 0, -2200], "C": [0, 60, -2200]});
    let p = expect_problem(app.post_json(url, &json!({"tool": "tri", "markers": tri_markers})).await, 422).await;
    assert_eq!(error_fields(&p), ["tool"]);

    expect_problem(app.post_json(url, &json!({"tool": "nope", "markers": all})).await, 404).await;
    expect_problem(app.post_json(url, &json!({"tool": "composite", "markers": all, "model_id": 999})).await, 404).await;
    for b in [
        json!({"tool": "composite", "markers": {"P1": [1, 2]}}),
        json!({"tool": "composite", "markers": [[1, 2, 3]]}),
        json!({"tool": "composite", "markers": all, "extra": 1}),
    ] {
        expect_problem(app.post_json(url, &b).await, 400).await;
    }
}

/// Ids of the markers whose θ, φ at `pose` lie outside the model's domain
/// (docs/method.md §4, "Domain"), from the core function.
fn clamped_ids(tool: &Tool, pose: &Rigid, model: &ErrorModel) -> Vec<String> {
    let s = model.systematic.as_ref().unwrap();
    let all = vec![true; tool.markers.len()];
    trackerr_core::prediction::clamped_markers(tool, pose, &all, s)
        .into_iter()
        .map(|(i, _)| tool.markers[i].id.clone())
        .collect()
}

#[tokio::test]
async fn predict_and_correct_name_the_markers_outside_the_domain() {
    let app = spawn_app().await;
    tracker_with_active(&app, "certus", &read_json("reference/table3-model.json")).await;
    let tool = composite();
    let model = ErrorModel::paper_table3();
    // Tilted 70° about X: the pointer's IREDs face φ ≈ 70°, beyond the ±60° domain.
    let tilted = Rigid { rotation: rot_x(-70.0) * rot_z(15.0), translation: Vec3::new(-235.0, -140.0, -2200.0) };
    let outside = clamped_ids(&tool, &tilted, &model);
    assert!(outside.len() >= 6 && outside.len() < 22, "{outside:?}");
    assert!(clamped_ids(&tool, &facing_pose(), &model).len() < outside.len());

    for pose in [facing_pose(), tilted] {
        let expect = clamped_ids(&tool, &pose, &model);
        let body = json!({"tool": "composite", "model": {"builtin": "paper-table3"}, "pose": pose_json(&pose)});
        let out: Value = app.post_json("/api/v1/predict", &body).await.json().await.unwrap();
        assert_eq!(out["clamped_markers"], json!(expect), "{out}");
        let warnings = out["warnings"].as_array().unwrap();
        assert_eq!(warnings.len(), usize::from(!expect.is_empty()), "{warnings:?}");
        if let Some(w) = warnings.first() {
            let w = w.as_str().unwrap();
            assert!(w.contains("outside the model's domain") && expect.iter().all(|id| w.contains(id.as_str())), "{w}");
        }
        assert_prediction(&out["targets"]["tip"], &tool, &pose, &[true; 22], &model, &tool.tip.unwrap());

        // The frame the clamped model synthesizes is restored exactly, and the same markers are named.
        let measured = measured_frame(&tool, &pose, &model);
        let body = json!({"tool": "composite", "markers": markers_json(&tool, &measured, |_| true)});
        let out: Value = app.post_json("/api/v1/trackers/certus/correct", &body).await.json().await.unwrap();
        assert_eq!(out["clamped_markers"], json!(expect), "{out}");
        assert!(out["fre_mm"].as_f64().unwrap() < 1e-6, "{out}");
        let clamp_warning = out["warnings"].as_array().unwrap().iter().any(|w| w.as_str().unwrap().contains("domain"));
        assert_eq!(clamp_warning, !expect.is_empty());
    }
}

#[tokio::test]
async fn a_reported_pose_is_corrected_as_its_markers_would_be() {
    // docs/method.md §3.8.1: the tracker reports the registration of markers
    // that carry f; correcting that pose gives the true pose, the same one
    // that correcting the markers gives (noise-free frame).
    let app = spawn_app().await;
    let model_id = tracker_with_active(&app, "certus", &read_json("reference/table3-model.json")).await;
    let tool = composite();
    let model = ErrorModel::paper_table3();
    let truth = facing_pose();
    let measured = measured_frame(&tool, &truth, &model);
    let reported = trackerr_core::registration::register(&tool.positions(), &measured).unwrap();
    assert!((reported.translation - truth.translation).norm() > 0.01, "the reported pose carries f");

    let url = "/api/v1/trackers/certus/correct";
    let by_pose: Value =
        app.post_json(url, &json!({"tool": "composite", "pose": pose_json(&reported)})).await.json().await.unwrap();
    let by_markers: Value = app
        .post_json(url, &json!({"tool": "composite", "markers": markers_json(&tool, &measured, |_| true)}))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(by_pose["model_id"], model_id);
    assert_eq!(by_pose["converged"], true, "{by_pose}");
    assert!(by_pose["pose_residual_mm"].as_f64().unwrap() < 1e-6, "{by_pose}");
    assert!(by_markers.get("pose_residual_mm").is_none());
    assert_eq!(by_pose["expected_fre_mm"], Value::Null);
    for (served, what) in [(&by_pose, "pose"), (&by_markers, "markers")] {
        assert!((vec3(&served["pose"]["translation"]) - truth.translation).norm() < 1e-6, "{what}: {served}");
        for i in 0..3 {
            for j in 0..3 {
                let r = served["pose"]["rotation"][i][j].as_f64().unwrap();
                assert!((r - truth.rotation[(i, j)]).abs() < 1e-8, "{what}");
            }
        }
    }
    // Every active marker, at the corrected pose.
    let corrected = by_pose["corrected"].as_object().unwrap();
    assert_eq!(corrected.len(), 22);
    for m in &tool.markers {
        assert!((vec3(&corrected[&m.id]) - truth.apply(&m.position)).norm() < 1e-6, "{}", m.id);
    }
    assert_eq!(by_pose["clamped_markers"], json!(clamped_ids(&tool, &truth, &model)));

    // Either markers or pose, and a proper pose.
    let both = json!({"tool": "composite", "pose": pose_json(&reported),
                      "markers": markers_json(&tool, &measured, |_| true)});
    assert_eq!(error_fields(&expect_problem(app.post_json(url, &both).await, 422).await), ["pose"]);
    let neither = json!({"tool": "composite"});
    assert_eq!(error_fields(&expect_problem(app.post_json(url, &neither).await, 422).await), ["markers"]);
    let mut bad = pose_json(&reported);
    bad["rotation"][0][0] = json!(2.0);
    bad["translation"][2] = json!(1e12);
    let p = expect_problem(app.post_json(url, &json!({"tool": "composite", "pose": bad})).await, 422).await;
    assert_eq!(error_fields(&p), ["pose.rotation", "pose.translation"]);
}
