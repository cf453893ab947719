//! Error models of a tracker (docs/api.md, "Error models"): import, list, read,
//! activate, the polled active model with ETag / 304, and every refusal.

use serde_json::{Value, json};
use trackerr_tests::{TestApp, error_fields, expect_problem, read_json, spawn_app};

/// A change to a valid model body.
type Mutation = Box<dyn Fn(&mut Value)>;

async fn tracker(app: &TestApp, name: &str) {
    let r = app.post_json("/api/v1/trackers", &json!({"name": name})).await;
    assert_eq!(r.status(), 201);
}

fn table3() -> Value {
    read_json("reference/table3-model.json")
}

/// `model` with its numbers as floats, as the server serialises them.
fn normalised(model: &Value) -> Value {
    let m: trackerr_core::model::ErrorModel = serde_json::from_value(model.clone()).unwrap();
    serde_json::to_value(m).unwrap()
}

async fn import(app: &TestApp, tracker: &str, model: &Value) -> Value {
    let r = app.post_json(&format!("/api/v1/trackers/{tracker}/models"), model).await;
    assert_eq!(r.status(), 201);
    let location = r.headers()["location"].to_str().unwrap().to_string();
    let body: Value = r.json().await.unwrap();
    assert_eq!(location, format!("/api/v1/models/{}", body["id"]));
    body
}

async fn put_active(app: &TestApp, tracker: &str, body: &Value) -> reqwest::Response {
    app.client.put(app.url(&format!("/api/v1/trackers/{tracker}/active-model"))).json(body).send().await.unwrap()
}

async fn get_with_etag(app: &TestApp, path: &str, etag: Option<&str>) -> reqwest::Response {
    let mut req = app.client.get(app.url(path));
    if let Some(tag) = etag {
        req = req.header("if-none-match", tag);
    }
    req.send().await.unwrap()
}

trackerr_tests::on_each_backend!(import_list_get_activate_and_poll_with_etag => import_list_get_activate_and_poll_with_etag_on);

async fn import_list_get_activate_and_poll_with_etag_on(app: TestApp) {
    tracker(&app, "certus-1").await;

    // Nothing active yet.
    expect_problem(app.get("/api/v1/trackers/certus-1/model").await, 404).await;
    assert_eq!(app.get("/api/v1/trackers/certus-1/models").await.json::<Value>().await.unwrap(), json!([]));

    let v1 = import(&app, "certus-1", &table3()).await;
    assert_eq!(v1["version"], 1);
    assert_eq!(v1["tracker"], "certus-1");
    assert_eq!(v1["source"], json!({"kind": "import"}));
    assert!(v1["created_at"].as_str().unwrap().ends_with('Z'));
    assert_eq!(v1["model"], normalised(&table3()));
    // Importing does not activate.
    let t: Value = app.get("/api/v1/trackers/certus-1").await.json().await.unwrap();
    assert_eq!(t["active_model_id"], Value::Null);

    let list: Value = app.get("/api/v1/trackers/certus-1/models").await.json().await.unwrap();
    assert_eq!(list, json!([v1.clone()]));
    let id = v1["id"].as_i64().unwrap();
    let got = app.get(&format!("/api/v1/models/{id}")).await;
    assert_eq!(got.status(), 200);
    assert!(got.headers().contains_key("etag"));
    assert_eq!(got.json::<Value>().await.unwrap(), v1);

    // Activate v1.
    let r = put_active(&app, "certus-1", &json!({"model_id": id})).await;
    assert_eq!(r.status(), 200);
    let changed: Value = r.json().await.unwrap();
    assert_eq!(changed["name"], "certus-1");
    assert_eq!(changed["active_model_id"], id);
    assert_eq!(changed["active_model"], v1);
    let t: Value = app.get("/api/v1/trackers/certus-1").await.json().await.unwrap();
    assert_eq!(t["active_model_id"], id);

    // The polled model: same shape as GET /models/{id}, strong ETag, no-cache.
    let r = app.get("/api/v1/trackers/certus-1/model").await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["cache-control"], "no-cache");
    let etag1 = r.headers()["etag"].to_str().unwrap().to_string();
    assert!(etag1.starts_with('"') && etag1.ends_with('"') && !etag1.starts_with("W/"), "{etag1}");
    assert_eq!(r.json::<Value>().await.unwrap(), v1);

    // Revalidation: 304 without a body, the same ETag; a weak or listed tag matches too.
    for tag in [etag1.clone(), format!("W/{etag1}"), format!("\"other\", {etag1}"), "*".to_string()] {
        let r = get_with_etag(&app, "/api/v1/trackers/certus-1/model", Some(&tag)).await;
        assert_eq!(r.status(), 304, "{tag}");
        assert_eq!(r.headers()["etag"].to_str().unwrap(), etag1);
        assert!(r.bytes().await.unwrap().is_empty());
    }
    let r = get_with_etag(&app, "/api/v1/trackers/certus-1/model", Some("\"stale\"")).await;
    assert_eq!(r.status(), 200);

    // Version 2 (a different model), activated: the ETag changes.
    let mut m2 = table3();
    m2["name"] = json!("refit");
    m2["random"]["covariance"][2][2] = json!(0.02);
    let v2 = import(&app, "certus-1", &m2).await;
    assert_eq!(v2["version"], 2);
    assert_ne!(v2["id"], v1["id"]);
    // Still v1 until activated.
    let r = get_with_etag(&app, "/api/v1/trackers/certus-1/model", Some(&etag1)).await;
    assert_eq!(r.status(), 304);
    let r = put_active(&app, "certus-1", &json!({"model_id": v2["id"]})).await;
    assert_eq!(r.status(), 200);
    let r = get_with_etag(&app, "/api/v1/trackers/certus-1/model", Some(&etag1)).await;
    assert_eq!(r.status(), 200);
    let etag2 = r.headers()["etag"].to_str().unwrap().to_string();
    assert_ne!(etag1, etag2);
    assert_eq!(r.json::<Value>().await.unwrap(), v2);
    let r = get_with_etag(&app, "/api/v1/trackers/certus-1/model", Some(&etag2)).await;
    assert_eq!(r.status(), 304);

    // Back to v1: its ETag again.
    put_active(&app, "certus-1", &json!({"model_id": id})).await;
    let r = get_with_etag(&app, "/api/v1/trackers/certus-1/model", Some(&etag1)).await;
    assert_eq!(r.status(), 304);

    let list: Value = app.get("/api/v1/trackers/certus-1/models").await.json().await.unwrap();
    let versions: Vec<i64> = list.as_array().unwrap().iter().map(|m| m["version"].as_i64().unwrap()).collect();
    assert_eq!(versions, [1, 2]);
}

#[tokio::test]
async fn versions_are_per_tracker_and_models_without_parts_are_accepted() {
    let app = spawn_app().await;
    tracker(&app, "a").await;
    tracker(&app, "b").await;
    let a1 = import(&app, "a", &table3()).await;
    let b1 = import(&app, "b", &json!({"systematic": null, "random": {"kind": "normal", "covariance": [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.04]]}})).await;
    let a2 = import(&app, "a", &json!({"systematic": table3()["systematic"], "random": null})).await;
    assert_eq!((a1["version"].as_i64(), b1["version"].as_i64(), a2["version"].as_i64()), (Some(1), Some(1), Some(2)));
    assert_eq!(b1["model"]["systematic"], Value::Null);
    assert_eq!(b1["model"]["units"], json!({"length": "mm", "angle": "deg"}));
    assert_eq!(a2["model"]["random"], Value::Null);

    // A model belongs to its tracker.
    let p = expect_problem(put_active(&app, "b", &json!({"model_id": a1["id"]})).await, 422).await;
    assert_eq!(error_fields(&p), ["model_id"]);
    let t: Value = app.get("/api/v1/trackers/b").await.json().await.unwrap();
    assert_eq!(t["active_model_id"], Value::Null);
}

#[tokio::test]
async fn builtin_model_is_served() {
    let app = spawn_app().await;
    let r = app.get("/api/v1/models/builtin/paper-table3").await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.json::<Value>().await.unwrap(), normalised(&table3()));
    expect_problem(app.get("/api/v1/models/builtin/nope").await, 404).await;
}

#[tokio::test]
async fn refusals_name_status_and_field() {
    let app = spawn_app().await;
    tracker(&app, "t1").await;

    // Unknown tracker: 404 everywhere.
    expect_problem(app.post_json("/api/v1/trackers/nope/models", &table3()).await, 404).await;
    expect_problem(app.get("/api/v1/trackers/nope/models").await, 404).await;
    expect_problem(app.get("/api/v1/trackers/nope/model").await, 404).await;
    expect_problem(put_active(&app, "nope", &json!({"model_id": 1})).await, 404).await;
    // Unknown model.
    expect_problem(app.get("/api/v1/models/999").await, 404).await;
    expect_problem(put_active(&app, "t1", &json!({"model_id": 999})).await, 404).await;
    expect_problem(app.get("/api/v1/models/abc").await, 400).await;

    // Bodies that do not parse, or wrong types: 400. Not JSON: 415.
    let r = app
        .client
        .post(app.url("/api/v1/trackers/t1/models"))
        .header("content-type", "application/json")
        .body("{\"systematic\": ")
        .send()
        .await
        .unwrap();
    expect_problem(r, 400).await;
    let mut wrong_type = table3();
    wrong_type["systematic"]["coefficients"]["x"] = json!("many");
    expect_problem(app.post_json("/api/v1/trackers/t1/models", &wrong_type).await, 400).await;
    let r = app.client.post(app.url("/api/v1/trackers/t1/models")).body("x").send().await.unwrap();
    expect_problem(r, 415).await;
    expect_problem(put_active(&app, "t1", &json!({"model_id": "one"})).await, 400).await;
    expect_problem(put_active(&app, "t1", &json!({})).await, 400).await;

    // Well-formed but unusable: 422 naming the field.
    let cases: Vec<(&str, Mutation)> = vec![
        ("systematic.coefficients.y", Box::new(|m| m["systematic"]["coefficients"]["y"] = json!([1.0, 2.0]))),
        ("systematic.kind", Box::new(|m| m["systematic"]["kind"] = json!("spline"))),
        ("systematic.terms[1]", Box::new(|m| m["systematic"]["terms"][1] = json!({"theta": 0, "phi": 3}))),
        ("systematic.terms[0]", Box::new(|m| m["systematic"]["terms"][0] = json!({"theta": 7, "phi": 0}))),
        ("systematic.domain", Box::new(|m| m["systematic"]["domain"]["theta"] = json!([60, -60]))),
        ("random.covariance", Box::new(|m| m["random"]["covariance"][0][1] = json!(0.5))),
        ("random.covariance", Box::new(|m| m["random"]["covariance"][0][0] = json!(-1.0))),
        ("random.kind", Box::new(|m| m["random"]["kind"] = json!("laplace"))),
        ("units", Box::new(|m| m["units"] = json!({"length": "m", "angle": "deg"}))),
    ];
    for (field, mutate) in cases {
        let mut m = table3();
        mutate(&mut m);
        let p = expect_problem(app.post_json("/api/v1/trackers/t1/models", &m).await, 422).await;
        assert_eq!(p["type"], "urn:trackerr:problem:validation");
        assert_eq!(error_fields(&p), [field], "{p}");
    }
    // Nothing half-written survived.
    assert_eq!(app.get("/api/v1/trackers/t1/models").await.json::<Value>().await.unwrap(), json!([]));
}
