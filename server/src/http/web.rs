//! The web client: static files of `web-client/dist` (configurable) at `/`,
//! with `index.html` for unknown paths (client-side routing). Without a built
//! client, `/` answers a small page saying so. Paths under `/api/` never
//! reach here as files: they are problem+json 404s.

use super::AppState;
use super::error::ApiError;
use axum::extract::{Request, State};
use axum::http::Method;
use axum::response::{Html, IntoResponse, Response};
use tower::ServiceExt;
use tower_http::services::{ServeDir, ServeFile};

/// The page served at `/` when the web client is not built.
pub const NOT_BUILT_PAGE: &str = r#"<!doctype html>
<html lang="en">
<head><meta charset="utf-8"><title>trackerr</title></head>
<body>
<h1>trackerr</h1>
<p>The web client is not built. Build it with <code>npm ci &amp;&amp; npm run build</code> in
<code>web-client/</code>, or point <code>--web-dir</code> at a built copy.</p>
<p>The API is at <a href="/api/v1/openapi.json">/api/v1/openapi.json</a>; interactive documentation at
<a href="/docs/">/docs</a>.</p>
</body>
</html>
"#;

/// Fallback of the whole router: web client files, else the placeholder page, else a problem+json 404.
pub async fn fallback(State(state): State<AppState>, req: Request) -> Response {
    let path = req.uri().path().to_string();
    if path == "/api" || path.starts_with("/api/") {
        return ApiError::NotFound(format!("no route {path}")).into_response();
    }
    let dir = &state.config.web_dir;
    let index = dir.join("index.html");
    if index.is_file() {
        let files = ServeDir::new(dir).fallback(ServeFile::new(index));
        return match files.oneshot(req).await {
            Ok(response) => response.into_response(),
            Err(e) => ApiError::internal(e).into_response(),
        };
    }
    if matches!(*req.method(), Method::GET | Method::HEAD) && (path == "/" || path == "/index.html") {
        return Html(NOT_BUILT_PAGE).into_response();
    }
    ApiError::NotFound(format!("no route {path}")).into_response()
}
