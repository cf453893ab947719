//! What schema fuzzing (`scripts/schemathesis`, docs/reliability.md "Schema
//! fuzzing") found, kept as regression tests: bad path, query and body
//! values answered 400 naming the field; integral numbers such as `3.0`
//! accepted where the schema says `integer`; numbers that overflow the
//! statistics, a prediction or a correction answered 422 instead of being
//! stored or sent as `null`.

use serde_json::{Value, json};
use trackerr_tests::{TestApp, error_fields, expect_problem, read_json, spawn_app};

async fn setup() -> TestApp {
    let app = spawn_app().await;
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": "t1"})).await.status(), 201);
    let model = read_json("reference/table3-model.json");
    assert_eq!(app.post_json("/api/v1/trackers/t1/models", &model).await.status(), 201);
    app
}

async fn fields_of(response: reqwest::Response, status: u16) -> Vec<String> {
    error_fields(&expect_problem(response, status).await)
}

#[tokio::test]
async fn malformed_path_query_and_body_name_the_field() {
    let app = setup().await;
    for path in ["/api/v1/jobs/9223372036854775808", "/api/v1/sessions/abc", "/api/v1/models/1.5"] {
        assert_eq!(fields_of(app.get(path).await, 400).await, ["id"], "{path}");
    }
    assert_eq!(fields_of(app.get("/api/v1/jobs?limit=ten").await, 400).await, ["limit"]);
    assert_eq!(fields_of(app.get("/api/v1/jobs?limit=0").await, 400).await, ["limit"]);
    assert_eq!(fields_of(app.get("/api/v1/jobs?status=done").await, 400).await, ["status"]);
    assert_eq!(fields_of(app.get("/api/v1/jobs?limit=1&limit=2").await, 400).await, ["limit"]);
    let put = |body: Value| app.client.put(app.url("/api/v1/trackers/t1/active-model")).json(&body).send();
    assert_eq!(fields_of(put(json!({"model_id": "one"})).await.unwrap(), 400).await, ["model_id"]);
    assert_eq!(fields_of(put(json!({})).await.unwrap(), 400).await, ["model_id"]);
    assert_eq!(fields_of(put(json!({"model_id": 1, "extra": 1})).await.unwrap(), 400).await, ["extra"]);
    let r = app.client.post(app.url("/api/v1/trackers")).header("content-type", "application/json").body("{no").send();
    assert_eq!(fields_of(r.await.unwrap(), 400).await, ["body"]);
    let job = json!({"kind": "pivot_calibration", "params": {"session": 1, "tool": 7}});
    assert_eq!(fields_of(app.post_json("/api/v1/jobs", &job).await, 400).await, ["params.tool"]);
    let job = json!({"kind": "synthesize_session", "params": {"tracker": "t1", "tool": "standard-pointer",
        "truth": {"builtin": "paper-table3"}, "motion": {"kind": "pivot", "divot": [1, 2]}}});
    assert_eq!(fields_of(app.post_json("/api/v1/jobs", &job).await, 400).await, ["params.motion.divot"]);
}

#[tokio::test]
async fn integral_numbers_are_integers() {
    let app = setup().await;
    let r = app.client.put(app.url("/api/v1/trackers/t1/active-model")).json(&json!({"model_id": 1.0})).send();
    let changed: Value = r.await.unwrap().json().await.unwrap();
    assert_eq!(changed["active_model_id"], 1, "{changed}");
    // Seeds are unsigned 64-bit integers, all of them.
    let job = json!({"kind": "reproduce_paper", "params": {"quick": true, "seed": 18446744073709551615u64}});
    let r = app.post_json("/api/v1/jobs", &job).await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.unwrap();
    assert_eq!(job["params"]["seed"], 18446744073709551615u64);
    let cancelled = app.client.post(app.url(&format!("/api/v1/jobs/{}/cancel", job["id"]))).send();
    let cancelled = cancelled.await.unwrap();
    assert_eq!(cancelled.status(), 200);
    // No worker took it: cancelled at once, without running.
    let cancelled: Value = cancelled.json().await.unwrap();
    assert_eq!(cancelled["status"], "cancelled", "{cancelled}");
    assert_eq!(app.run_pending_jobs().await, 0);
}

#[tokio::test]
async fn overflowing_statistics_are_refused_and_not_stored() {
    let app = setup().await;
    let huge = json!({"kind": "markers", "markers": ["P1", "P2", "P3"], "frames": [
        {"t": 0.0, "positions": [[1e308, 0, 0], [0, 1e308, 0], [-1e308, 0, 0]]},
        {"t": 1.0, "positions": [[-1e308, 0, 0], [0, -1e308, 0], [1e308, 0, 0]]}]});
    let poses = json!({"kind": "poses", "frames": [
        {"t": 0.0, "matrix": [[1, 0, 0, 1e308], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
        {"t": 1.0, "matrix": [[1, 0, 0, -1e308], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}]});
    let fast = json!({"kind": "markers", "markers": ["P1"], "frames": [
        {"t": 0.0, "positions": [[0, 0, 0]]}, {"t": 1e-310, "positions": [[100, 0, 0]]}]});
    for body in [huge, poses, fast] {
        let r = app.post_json("/api/v1/trackers/t1/sessions?tool=standard-pointer", &body).await;
        assert_eq!(fields_of(r, 422).await, ["frames"]);
    }
    let sessions: Value = app.get("/api/v1/trackers/t1/sessions").await.json().await.unwrap();
    assert_eq!(sessions, json!([]));
}

/// Stores `model` for tracker `t1` through the server's store, past the
/// import's checks (a model stored by an earlier version); its record as JSON.
async fn store_unchecked(app: &TestApp, model: &Value) -> Value {
    let model: trackerr_core::model::ErrorModel = serde_json::from_value(model.clone()).unwrap();
    let record = app.store.insert_model("t1", json!({"kind": "import"}), &model, false).await.unwrap();
    serde_json::to_value(record).unwrap()
}

#[tokio::test]
async fn overflowing_predictions_and_corrections_are_refused() {
    let app = setup().await;
    let marker = |id: &str, p: [f64; 3]| json!({"id": id, "position": p, "normal": [0, 0, 1]});
    let huge_tool = json!({"name": "huge", "tip": [1e200, 1e200, 1e200], "markers": [
        marker("a", [1e200, 0.0, 0.0]), marker("b", [0.0, 1e200, 0.0]), marker("c", [-1e200, -1e200, 0.0])]});
    let identity = json!({"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "translation": [0, 0, -2000]});
    let predict = json!({"tool": huge_tool, "model": {"builtin": "paper-table3"}, "pose": identity});
    assert_eq!(fields_of(app.post_json("/api/v1/predict", &predict).await, 422).await, ["targets.tip"]);

    // A model whose systematic part overflows at any angle but 0.
    let model = json!({"systematic": {"kind": "polynomial", "terms": [{"theta": 1, "phi": 0}],
        "coefficients": {"x": [1e307], "y": [1e307], "z": [1e307]},
        "domain": {"theta": [-60, 60], "phi": [-60, 60]}}, "random": null});
    // Refused at import and inline (beyond `trackerr_api::model::MAX_SYSTEMATIC_MM`) ...
    let r = app.post_json("/api/v1/trackers/t1/models", &model).await;
    assert_eq!(fields_of(r, 422).await, ["systematic.coefficients"]);
    let inline = json!({"tool": "standard-pointer", "model": {"inline": model}, "pose": identity});
    assert_eq!(
        fields_of(app.post_json("/api/v1/predict", &inline).await, 422).await,
        ["model.inline.systematic.coefficients"]
    );
    // ... and where one was stored before that bound, the services still answer 422.
    let record = store_unchecked(&app, &model).await;
    let tilted = json!({"rotation": [[0.8, 0, 0.6], [0, 1, 0], [-0.6, 0, 0.8]], "translation": [0, 0, -2000]});
    let predict = json!({"tool": "standard-pointer", "model": {"model_id": record["id"]}, "pose": tilted});
    assert_eq!(fields_of(app.post_json("/api/v1/predict", &predict).await, 422).await.len(), 1);
    let mut frame = json!({"tool": "standard-pointer", "markers": {
        "P1": [-265.0, -60.0, -2206.0], "P2": [-205.0, -60.0, -2206.0], "P3": [-255.0, -100.0, -2206.0],
        "P4": [-215.0, -100.0, -2206.0], "P5": [-245.0, -140.0, -2206.0], "P6": [-225.0, -140.0, -2206.0]}});
    let constant = json!({"systematic": {"kind": "polynomial", "terms": [{"theta": 0, "phi": 0}],
        "coefficients": {"x": [1e308], "y": [-1e308], "z": [1e308]},
        "domain": {"theta": [-60, 60], "phi": [-60, 60]}}, "random": null});
    let record = store_unchecked(&app, &constant).await;
    frame["model_id"] = record["id"].clone();
    let r = app.post_json("/api/v1/trackers/t1/correct", &frame).await;
    assert_eq!(fields_of(r, 422).await, ["markers"]);
}
