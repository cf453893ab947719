//! `OPTIONS` on every route (docs/reliability.md, "Connections and slow
//! clients"): 204 with an `Allow` header listing the route's methods. The
//! router answers `OPTIONS` with a 405 carrying `Allow` (added by axum's
//! method router outside the router's layers, so this middleware wraps the
//! whole router); it turns that answer into the 204. No CORS headers are
//! added, so cross-site callers stay refused.

use axum::extract::Request;
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

/// Middleware: an `OPTIONS` request the route does not handle itself gets
/// 204 with `Allow: <the route's methods>,OPTIONS`; unknown paths keep their 404.
pub async fn answer(request: Request, next: Next) -> Response {
    if request.method() != Method::OPTIONS {
        return next.run(request).await;
    }
    let response = next.run(request).await;
    if response.status() != StatusCode::METHOD_NOT_ALLOWED {
        return response;
    }
    let Some(allow) = response.headers().get(header::ALLOW).and_then(|v| v.to_str().ok()) else {
        return response;
    };
    let mut methods: Vec<&str> = allow.split(',').map(str::trim).filter(|m| !m.is_empty()).collect();
    if !methods.iter().any(|m| m.eq_ignore_ascii_case("OPTIONS")) {
        methods.push("OPTIONS");
    }
    let Ok(allow) = HeaderValue::from_str(&methods.join(",")) else { return response };
    (StatusCode::NO_CONTENT, [(header::ALLOW, allow)]).into_response()
}
