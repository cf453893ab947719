//! Request limits (docs/reliability.md): bounds on in-flight requests that
//! shed load with 503 instead of queueing, one pool for the real-time routes
//! and one for the rest (so that uploads cannot starve `/correct`), and a
//! per-request timeout (not for job event streams nor session uploads).

use super::API_BASE;
use super::error::ApiError;
use axum::extract::{MatchedPath, Request, State};
use axum::http::Method;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::Semaphore;

/// The two permit pools of [`shed_load`].
#[derive(Debug, Clone)]
pub struct Permits {
    /// Every route but the real-time ones.
    pub general: Arc<Semaphore>,
    /// The real-time routes ([`is_realtime`]).
    pub realtime: Arc<Semaphore>,
}

impl Permits {
    /// Pools of `general` and `realtime` permits (at least one each).
    pub fn new(general: usize, realtime: usize) -> Self {
        Self { general: Arc::new(Semaphore::new(general.max(1))), realtime: Arc::new(Semaphore::new(realtime.max(1))) }
    }
}

/// Whether the route (its matched template) is a real-time one: `POST
/// /api/v1/trackers/{tracker}/correct`, `POST /api/v1/predict`, `GET
/// /api/v1/trackers/{tracker}/model` (the model poll) and `GET /healthz`.
pub fn is_realtime(method: &Method, route: &str) -> bool {
    let read = matches!(*method, Method::GET | Method::HEAD);
    match route.strip_prefix(API_BASE) {
        Some("/trackers/{tracker}/correct" | "/predict") => *method == Method::POST,
        Some("/trackers/{tracker}/model") => read,
        Some(_) => false,
        None => read && route == "/healthz",
    }
}

/// Answers 503 (`Retry-After: 1`) when the request's pool (real-time or
/// general) has no permit left; the permit is held until the handler returns
/// its response head.
pub async fn shed_load(State(permits): State<Permits>, request: Request, next: Next) -> Response {
    let realtime = request.extensions().get::<MatchedPath>().is_some_and(|m| is_realtime(request.method(), m.as_str()));
    let pool = if realtime { &permits.realtime } else { &permits.general };
    let Ok(_permit) = pool.clone().try_acquire_owned() else {
        let refused = ApiError::Unavailable("the server is at its limit of concurrent requests; retry shortly".into());
        return super::error::with_retry_after(refused.into_response(), 1);
    };
    next.run(request).await
}

/// Whether `request` is exempt from the timeout: `GET /api/v1/jobs/{id}/events`
/// (a long-lived stream) and `POST /api/v1/trackers/{t}/sessions` (uploads of up to 512 MiB).
pub fn timeout_exempt(method: &Method, path: &str) -> bool {
    let Some(api) = path.strip_prefix(API_BASE) else { return false };
    let segments: Vec<&str> = api.trim_matches('/').split('/').collect();
    matches!(
        (method, segments.as_slice()),
        (&Method::GET, ["jobs", _, "events"]) | (&Method::POST, ["trackers", _, "sessions"])
    )
}

/// Answers 503 when the handler takes longer than the configured timeout.
pub async fn timeout(State(limit): State<Duration>, request: Request, next: Next) -> Response {
    if timeout_exempt(request.method(), request.uri().path()) {
        return next.run(request).await;
    }
    match tokio::time::timeout(limit, next.run(request)).await {
        Ok(response) => response,
        Err(_) => {
            ApiError::Unavailable(format!("the request took longer than {} s", limit.as_secs_f64())).into_response()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::Router;
    use axum::body::Body;
    use axum::http::header;
    use axum::middleware;
    use axum::routing::get;
    use tower::ServiceExt;

    async fn slow() -> &'static str {
        tokio::time::sleep(Duration::from_millis(200)).await;
        "done"
    }

    fn get_request(path: &str) -> Request {
        Request::builder().uri(path).body(Body::empty()).unwrap()
    }

    #[tokio::test]
    async fn sheds_load_when_no_permit_is_left() {
        let permits = Permits::new(1, 1);
        let app = Router::new()
            .route("/api/v1/x", get(|| async { "ok" }))
            .route("/healthz", get(|| async { "ok" }))
            .layer(middleware::from_fn_with_state(permits.clone(), shed_load));
        assert_eq!(app.clone().oneshot(get_request("/api/v1/x")).await.unwrap().status(), 200);
        let held = permits.general.clone().try_acquire_owned().unwrap();
        let refused = app.clone().oneshot(get_request("/api/v1/x")).await.unwrap();
        assert_eq!(refused.status(), 503);
        assert_eq!(refused.headers()[header::RETRY_AFTER], "1");
        assert!(refused.headers()[header::CONTENT_TYPE].to_str().unwrap().starts_with("application/problem+json"));
        // The real-time pool is apart: taken general permits do not refuse it, and the other way round.
        assert_eq!(app.clone().oneshot(get_request("/healthz")).await.unwrap().status(), 200);
        drop(held);
        let held = permits.realtime.clone().try_acquire_owned().unwrap();
        assert_eq!(app.clone().oneshot(get_request("/healthz")).await.unwrap().status(), 503);
        assert_eq!(app.clone().oneshot(get_request("/api/v1/x")).await.unwrap().status(), 200);
        drop(held);
        assert_eq!(app.oneshot(get_request("/healthz")).await.unwrap().status(), 200);
    }

    #[test]
    fn realtime_routes() {
        assert!(is_realtime(&Method::POST, "/api/v1/trackers/{tracker}/correct"));
        assert!(is_realtime(&Method::POST, "/api/v1/predict"));
        assert!(is_realtime(&Method::GET, "/api/v1/trackers/{tracker}/model"));
        assert!(is_realtime(&Method::GET, "/healthz"));
        assert!(!is_realtime(&Method::POST, "/api/v1/trackers/{tracker}/sessions"));
        assert!(!is_realtime(&Method::GET, "/api/v1/trackers/{tracker}/models"));
        assert!(!is_realtime(&Method::PUT, "/api/v1/trackers/{tracker}/model"));
        assert!(!is_realtime(&Method::GET, "/metrics"));
    }

    #[tokio::test]
    async fn times_out_slow_handlers_but_not_event_streams() {
        let app = Router::new()
            .route("/api/v1/slow", get(slow))
            .route("/api/v1/jobs/{id}/events", get(slow))
            .layer(middleware::from_fn_with_state(Duration::from_millis(20), timeout));
        let r = app.clone().oneshot(get_request("/api/v1/slow")).await.unwrap();
        assert_eq!(r.status(), 503);
        assert!(r.headers()[header::CONTENT_TYPE].to_str().unwrap().starts_with("application/problem+json"));
        assert_eq!(app.oneshot(get_request("/api/v1/jobs/1/events")).await.unwrap().status(), 200);
    }

    #[test]
    fn exemptions() {
        assert!(timeout_exempt(&Method::GET, "/api/v1/jobs/4/events"));
        assert!(timeout_exempt(&Method::POST, "/api/v1/trackers/t/sessions"));
        assert!(!timeout_exempt(&Method::GET, "/api/v1/trackers/t/sessions"));
        assert!(!timeout_exempt(&Method::POST, "/api/v1/predict"));
    }
}
