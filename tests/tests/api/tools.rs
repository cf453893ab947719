//! `/api/v1/tools`: the canonical bodies, user tools and their validation.

use serde_json::{Value, json};
use trackerr_tests::{error_fields, expect_problem, read_json, spawn_app};

/// A change to a valid tool body.
type Mutation = Box<dyn Fn(&mut Value)>;

const CANONICAL: [&str; 4] = ["collar-bumpy", "collar-flat", "composite", "standard-pointer"];

fn triangle(name: &str) -> Value {
    json!({
        "name": name,
        "units": "mm",
        "markers": [
            {"id": "A", "position": [0, 0, 0], "normal": [0, 0, 1]},
            {"id": "B", "position": [50, 0, 0], "normal": [0, 0, 1]},
            {"id": "C", "position": [0, 50, 0]}
        ],
        "tip": [0, -100, 0],
        "targets": {"lens": [0, 0, 180]}
    })
}

#[tokio::test]
async fn canonical_bodies_are_present_and_identical_to_the_files() {
    let app = spawn_app().await;
    for name in CANONICAL {
        let response = app.get(&format!("/api/v1/tools/{name}")).await;
        assert_eq!(response.status(), 200, "{name}");
        assert!(response.headers()["content-type"].to_str().unwrap().starts_with("application/json"));
        let served: Value = response.json().await.unwrap();
        assert_eq!(served, read_json(&format!("reference/bodies/{name}.json")), "{name}");
    }
    let list: Value = app.get("/api/v1/tools").await.json().await.unwrap();
    let names: Vec<&str> = list.as_array().unwrap().iter().map(|t| t["name"].as_str().unwrap()).collect();
    assert_eq!(names, CANONICAL);
    assert_eq!(list[2], read_json("reference/bodies/composite.json"));
}

#[tokio::test]
async fn canonical_bodies_are_read_only() {
    let app = spawn_app().await;
    for name in CANONICAL {
        let mut body = read_json(&format!("reference/bodies/{name}.json"));
        body["description"] = json!("replaced");
        let problem = expect_problem(app.post_json("/api/v1/tools", &body).await, 409).await;
        assert!(problem["detail"].as_str().unwrap().contains("read-only"), "{problem}");
        let served: Value = app.get(&format!("/api/v1/tools/{name}")).await.json().await.unwrap();
        assert_ne!(served["description"], "replaced");
    }
}

#[tokio::test]
async fn builtins_survive_a_restart_without_duplicates() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("shared.db");
    for _ in 0..2 {
        let db = db.clone();
        let app = trackerr_tests::spawn_app_with(|c| c.db_path = db).await;
        let list: Value = app.get("/api/v1/tools").await.json().await.unwrap();
        assert_eq!(list.as_array().unwrap().len(), 4);
        // Stopped (its database closed) before the next one opens the file.
        app.shutdown().await;
    }
}

#[tokio::test]
async fn create_list_get_user_tool() {
    let app = spawn_app().await;
    let body = triangle("my-tool");
    let response = app.post_json("/api/v1/tools", &body).await;
    assert_eq!(response.status(), 201);
    assert_eq!(response.headers()["location"], "/api/v1/tools/my-tool");
    assert_eq!(response.json::<Value>().await.unwrap(), body);
    // Stored exactly as given: integers stay integers.
    let served: Value = app.get("/api/v1/tools/my-tool").await.json().await.unwrap();
    assert_eq!(served, body);
    let list: Value = app.get("/api/v1/tools").await.json().await.unwrap();
    assert_eq!(list.as_array().unwrap().len(), 5);
    assert!(list.as_array().unwrap().contains(&body));
    expect_problem(app.post_json("/api/v1/tools", &body).await, 409).await;
    expect_problem(app.get("/api/v1/tools/unknown").await, 404).await;
}

#[tokio::test]
async fn the_probe_tool_of_testdata_is_accepted() {
    let app = spawn_app().await;
    let body = read_json("testdata/optotrak-probe/probe-tool.json");
    assert_eq!(app.post_json("/api/v1/tools", &body).await.status(), 201);
}

#[tokio::test]
async fn near_unit_normals_are_accepted_and_worse_refused() {
    let app = spawn_app().await;
    let mut body = triangle("near");
    body["markers"][1]["normal"] = json!([0, 0, 1.0009]);
    assert_eq!(app.post_json("/api/v1/tools", &body).await.status(), 201);
    let mut body = triangle("far");
    body["markers"][1]["normal"] = json!([0, 0, 1.002]);
    let problem = expect_problem(app.post_json("/api/v1/tools", &body).await, 422).await;
    assert_eq!(error_fields(&problem), ["markers[1].normal"]);
}

#[tokio::test]
async fn invalid_tools_are_422_naming_the_field() {
    let app = spawn_app().await;
    let cases: Vec<(&str, Mutation, &str)> = vec![
        ("name", Box::new(|b| b["name"] = json!("no spaces")), "name"),
        ("units", Box::new(|b| b["units"] = json!("m")), "units"),
        ("two markers", Box::new(|b| drop(b["markers"].as_array_mut().unwrap().pop())), "markers"),
        ("collinear", Box::new(|b| b["markers"][2]["position"] = json!([100, 0, 0])), "markers"),
        ("duplicate id", Box::new(|b| b["markers"][2]["id"] = json!("A")), "markers[2].id"),
        (
            "duplicate faulty id",
            Box::new(|b| b["faulty_markers"] = json!([{"id": "B", "position": [9, 9, 9]}])),
            "faulty_markers[0].id",
        ),
        ("zero normal", Box::new(|b| b["markers"][0]["normal"] = json!([0, 0, 0])), "markers[0].normal"),
        ("empty id", Box::new(|b| b["markers"][1]["id"] = json!("")), "markers[1].id"),
    ];
    for (what, mutate, field) in cases {
        let mut body = triangle("bad");
        mutate(&mut body);
        let problem = expect_problem(app.post_json("/api/v1/tools", &body).await, 422).await;
        assert_eq!(error_fields(&problem), [field], "{what}: {problem}");
    }
    // Wrong types and unparsable numbers are 400.
    let mut body = triangle("bad");
    body["markers"][0]["position"] = json!([0, 0]);
    expect_problem(app.post_json("/api/v1/tools", &body).await, 400).await;
    let response = app
        .client
        .post(app.url("/api/v1/tools"))
        .header("content-type", "application/json")
        .body(r#"{"name": "x", "markers": [{"id": "A", "position": [1e999, 0, 0]}]}"#)
        .send()
        .await
        .unwrap();
    expect_problem(response, 400).await;
    let response = app.client.post(app.url("/api/v1/tools")).body(triangle("x").to_string()).send().await.unwrap();
    expect_problem(response, 415).await;
    let list: Value = app.get("/api/v1/tools").await.json().await.unwrap();
    assert_eq!(list.as_array().unwrap().len(), 4, "nothing half-written");
}
