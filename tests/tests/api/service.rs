//! Health, problem+json for unknown routes, the OpenAPI document, Swagger UI,
//! the web client placeholder, stopping the server, and HTTPS behind a proxy.

use trackerr_tests::{expect_problem, spawn_app};

#[tokio::test]
async fn healthz_answers_ok() {
    let app = spawn_app().await;
    let response = app.get("/healthz").await;
    assert_eq!(response.status(), 200);
    let body: serde_json::Value = response.json().await.unwrap();
    assert_eq!(body["status"], "ok");
    assert_eq!(body["backend"], "sqlite");
    assert!(app.db_path().exists());
}

#[tokio::test]
async fn unknown_api_routes_are_problem_json() {
    let app = spawn_app().await;
    let problem = expect_problem(app.get("/api/v1/no-such-thing").await, 404).await;
    assert!(problem["detail"].as_str().unwrap().contains("/api/v1/no-such-thing"), "{problem}");
    expect_problem(app.get("/api/v2/trackers").await, 404).await;
    let response = app.client.delete(app.url("/api/v1/trackers")).send().await.unwrap();
    assert!(response.headers().contains_key("allow"));
    expect_problem(response, 405).await;
}

#[tokio::test]
async fn openapi_is_served_and_matches_the_generated_spec() {
    let app = spawn_app().await;
    let response = app.get("/api/v1/openapi.json").await;
    assert_eq!(response.status(), 200);
    let served: serde_json::Value = response.json().await.unwrap();
    assert_eq!(served["openapi"], "3.1.0");
    let generated = serde_json::to_value(trackerr_server::http::openapi()).unwrap();
    assert_eq!(served, generated);
    for path in ["/healthz", "/api/v1/trackers", "/api/v1/trackers/{name}", "/api/v1/tools", "/api/v1/tools/{name}"] {
        assert!(served["paths"].get(path).is_some(), "{path} missing from the spec");
    }
}

#[tokio::test]
async fn swagger_ui_answers_offline() {
    let app = spawn_app().await;
    let response = app.get("/docs").await; // redirects to /docs/
    assert_eq!(response.status(), 200);
    assert!(response.text().await.unwrap().contains("swagger-ui"));
    let config = app.get("/docs/swagger-initializer.js").await.text().await.unwrap();
    assert!(config.contains("/api/v1/openapi.json"));
    assert_eq!(app.get("/docs/swagger-ui-bundle.js").await.status(), 200);
}

#[tokio::test]
async fn placeholder_page_without_a_built_client() {
    let app = spawn_app().await;
    let response = app.get("/").await;
    assert_eq!(response.status(), 200);
    assert!(response.headers()["content-type"].to_str().unwrap().starts_with("text/html"));
    assert!(response.text().await.unwrap().contains("not built"));
    expect_problem(app.get("/no-such-page").await, 404).await;
}

#[tokio::test]
async fn built_client_is_served_with_index_fallback() {
    let web = tempfile::tempdir().unwrap();
    std::fs::write(web.path().join("index.html"), "<html>client</html>").unwrap();
    std::fs::write(web.path().join("app.js"), "console.log(1)").unwrap();
    let dir = web.path().to_path_buf();
    let app = trackerr_tests::spawn_app_with(|c| c.web_dir = dir).await;
    assert_eq!(app.get("/").await.text().await.unwrap(), "<html>client</html>");
    assert_eq!(app.get("/app.js").await.text().await.unwrap(), "console.log(1)");
    assert_eq!(app.get("/sessions/7").await.text().await.unwrap(), "<html>client</html>");
    // The API keeps its own 404s.
    expect_problem(app.get("/api/v1/nothing").await, 404).await;
}

/// The harness's shutdown handle stops the server as SIGTERM does: the
/// server task ends and the store it used is closed.
#[tokio::test]
async fn shutdown_stops_the_server_and_closes_its_store() {
    let app = spawn_app().await;
    assert_eq!(app.get("/healthz").await.status(), 200);
    let store = app.store.clone();
    store.ping().await.expect("the store answers while the server runs");
    app.shutdown().await;
    assert!(store.ping().await.is_err(), "the store is closed after shutdown");
}

/// Behind a TLS proxy (`--behind-proxy`, docs/reliability.md, "TLS"): the
/// proxy's requests are served only when they say they arrived over HTTPS.
#[tokio::test]
async fn behind_a_proxy_only_forwarded_https_is_served() {
    let app = trackerr_tests::spawn_app_with(|c| c.behind_proxy = vec!["127.0.0.1".parse().unwrap()]).await;
    let problem = expect_problem(app.get("/api/v1/trackers").await, 403).await;
    assert!(problem["detail"].as_str().unwrap().contains("X-Forwarded-Proto"), "{problem}");
    let plain = app.client.get(app.url("/api/v1/trackers")).header("x-forwarded-proto", "http").send().await.unwrap();
    expect_problem(plain, 403).await;
    let https = app.client.get(app.url("/api/v1/trackers")).header("x-forwarded-proto", "https").send().await.unwrap();
    assert_eq!(https.status(), 200);
    let forwarded =
        app.client.get(app.url("/healthz")).header("forwarded", "for=192.0.2.7;proto=https").send().await.unwrap();
    assert_eq!(forwarded.status(), 200);
}
