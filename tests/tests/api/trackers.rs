//! `/api/v1/trackers`.

use serde_json::{Value, json};
use trackerr_tests::{error_fields, expect_problem, spawn_app};

#[tokio::test]
async fn create_list_get() {
    let app = spawn_app().await;
    let body =
        json!({"name": "certus-1", "vendor": "NDI", "model": "Optotrak Certus", "serial": "C-123", "notes": "lab 2"});
    let response = app.post_json("/api/v1/trackers", &body).await;
    assert_eq!(response.status(), 201);
    assert_eq!(response.headers()["location"], "/api/v1/trackers/certus-1");
    let created: Value = response.json().await.unwrap();
    for key in ["name", "vendor", "model", "serial", "notes"] {
        assert_eq!(created[key], body[key], "{key}");
    }
    assert_eq!(created["active_model_id"], Value::Null);
    let created_at = created["created_at"].as_str().unwrap();
    assert!(created_at.len() == 24 && created_at.ends_with('Z') && created_at.as_bytes()[10] == b'T', "{created_at}");

    let minimal = app.post_json("/api/v1/trackers", &json!({"name": "a.b_c-9"})).await;
    assert_eq!(minimal.status(), 201);
    let minimal: Value = minimal.json().await.unwrap();
    assert_eq!(minimal["vendor"], Value::Null);

    let list: Value = app.get("/api/v1/trackers").await.json().await.unwrap();
    let names: Vec<&str> = list.as_array().unwrap().iter().map(|t| t["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["a.b_c-9", "certus-1"]);

    let response = app.get("/api/v1/trackers/certus-1").await;
    assert_eq!(response.status(), 200);
    assert_eq!(response.json::<Value>().await.unwrap(), created);
}

#[tokio::test]
async fn duplicate_is_409() {
    let app = spawn_app().await;
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": "t1"})).await.status(), 201);
    let problem = expect_problem(app.post_json("/api/v1/trackers", &json!({"name": "t1"})).await, 409).await;
    assert!(problem["detail"].as_str().unwrap().contains("t1"));
}

#[tokio::test]
async fn unknown_is_404() {
    let app = spawn_app().await;
    expect_problem(app.get("/api/v1/trackers/nope").await, 404).await;
}

#[tokio::test]
async fn bad_names_are_422_naming_the_field() {
    let app = spawn_app().await;
    let long = "x".repeat(65);
    for name in ["", "has space", "slash/no", "ümlaut", long.as_str()] {
        let problem = expect_problem(app.post_json("/api/v1/trackers", &json!({"name": name})).await, 422).await;
        assert_eq!(error_fields(&problem), ["name"], "{name:?}: {problem}");
    }
    let ok = "y".repeat(64);
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": ok})).await.status(), 201);
}

#[tokio::test]
async fn unparsable_bodies_are_400_and_wrong_media_type_415() {
    let app = spawn_app().await;
    let url = app.url("/api/v1/trackers");
    let send = |body: &'static str, content_type: Option<&'static str>| {
        let mut request = app.client.post(&url).body(body);
        if let Some(ct) = content_type {
            request = request.header("content-type", ct);
        }
        request.send()
    };
    expect_problem(send("{not json", Some("application/json")).await.unwrap(), 400).await;
    expect_problem(send(r#"{"name": 5}"#, Some("application/json")).await.unwrap(), 400).await;
    expect_problem(send(r#"{"vendor": "NDI"}"#, Some("application/json")).await.unwrap(), 400).await;
    expect_problem(send(r#"{"name": "a", "notes": []}"#, Some("application/json")).await.unwrap(), 400).await;
    expect_problem(send(r#"{"name": "a"}"#, Some("text/plain")).await.unwrap(), 415).await;
    expect_problem(send(r#"{"name": "a"}"#, None).await.unwrap(), 415).await;
    // Nothing was stored.
    let list: Value = app.get("/api/v1/trackers").await.json().await.unwrap();
    assert_eq!(list, json!([]));
}

#[tokio::test]
async fn bodies_over_the_limit_are_413() {
    let app = spawn_app().await;
    let notes = "n".repeat(2 << 20);
    let response = app.post_json("/api/v1/trackers", &json!({"name": "big", "notes": notes})).await;
    expect_problem(response, 413).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_creates_of_one_name_store_exactly_one() {
    let app = spawn_app().await;
    let tasks: Vec<_> = (0..16)
        .map(|i| {
            let (client, url) = (app.client.clone(), app.url("/api/v1/trackers"));
            // Half the requests race for one name, half create distinct ones.
            let name = if i % 2 == 0 { "racy".to_string() } else { format!("t{i}") };
            tokio::spawn(async move { client.post(url).json(&json!({"name": name})).send().await.unwrap().status() })
        })
        .collect();
    let mut statuses = Vec::new();
    for task in tasks {
        statuses.push(task.await.unwrap().as_u16());
    }
    assert_eq!(statuses.iter().filter(|&&s| s == 201).count(), 9, "{statuses:?}");
    assert_eq!(statuses.iter().filter(|&&s| s == 409).count(), 7, "{statuses:?}");
    let list: Value = app.get("/api/v1/trackers").await.json().await.unwrap();
    assert_eq!(list.as_array().unwrap().len(), 9);
}
