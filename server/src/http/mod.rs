//! The HTTP layer: one router module per resource, each exposing
//! `router() -> OpenApiRouter<AppState>` with utoipa-annotated handlers.
//! Handlers stay thin: extract → store → JSON.
//!
//! To add a route: write the handler with `#[utoipa::path(...)]` (path
//! relative to `/api/v1`, a `tag`, every response including problem ones),
//! register it in the module's `router()` with `.routes(routes!(handler))`
//! (handlers sharing a path go in one `routes!`), merge the module's router in
//! [`api_routes`], then regenerate `docs/openapi.json` with
//! `UPDATE_OPENAPI=1 cargo test -p trackerr-server --test openapi`.

pub mod auth;
pub mod body_rate;
pub mod cache;
pub mod conn;
pub mod docs;
pub mod error;
pub mod extract;
pub mod head_limits;
pub mod health;
pub mod jobs;
pub mod limits;
pub mod metrics;
pub mod models;
pub mod options;
pub mod origin;
pub mod proxy;
pub mod realtime;
pub mod sessions;
pub mod tls;
pub mod tools;
pub mod trackers;
pub mod web;

use crate::config::Config;
use crate::store::Db;
use axum::Router;
use axum::body::to_bytes;
use axum::extract::{DefaultBodyLimit, OriginalUri};
use axum::http::header;
use axum::middleware;
use axum::response::{IntoResponse, Response};
use error::{ApiError, problem, problem_response};
use std::sync::Arc;
use tokio::sync::watch;
use tower_http::trace::TraceLayer;
use trackerr_api::problem::PROBLEM_JSON;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;

/// Base path of the API.
pub const API_BASE: &str = "/api/v1";

/// What every handler can reach.
#[derive(Clone)]
pub struct AppState {
    /// The database.
    pub db: Db,
    /// The configuration the server started with.
    pub config: Arc<Config>,
    /// Tools, models and active model ids for the real-time routes and the model poll.
    pub cache: Arc<cache::Cache>,
    /// Becomes `true` when the server starts shutting down (for long-lived
    /// responses such as event streams, and for job workers).
    pub shutdown: watch::Receiver<bool>,
}

/// Every documented route: `/healthz` and the `/api/v1` resources (with a
/// problem+json 404 for unknown `/api/v1` paths), plus the document-level spec.
pub fn api_routes() -> OpenApiRouter<AppState> {
    let v1 = OpenApiRouter::new()
        .merge(trackers::router())
        .merge(tools::router())
        .merge(sessions::router())
        .merge(models::router())
        .merge(realtime::router())
        .merge(jobs::router())
        .merge(docs::router())
        .fallback(api_not_found);
    OpenApiRouter::with_openapi(docs::ApiDoc::openapi())
        .merge(health::router())
        .merge(metrics::router())
        .nest(API_BASE, v1)
}

/// The routes of a `--role worker` instance: `/healthz` and `/metrics`.
fn worker_routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().merge(health::router()).merge(metrics::router())
}

/// Every other path of a `--role worker` instance: 404 problem+json saying why.
async fn not_served_by_worker(OriginalUri(uri): OriginalUri) -> ApiError {
    ApiError::NotFound(format!(
        "no route {}: this instance runs with --role worker and serves only /healthz and /metrics; \
         send API requests to an instance with --role all or api",
        uri.path()
    ))
}

/// The OpenAPI 3.1 document of every route (what `/api/v1/openapi.json` serves).
pub fn openapi() -> utoipa::openapi::OpenApi {
    let mut openapi = api_routes().into_openapi();
    docs::complete(&mut openapi);
    openapi
}

/// The complete application router: API, Swagger UI, web client, body
/// limit, bearer-token auth, Host and Origin checks, HTTPS behind a proxy, request timeout, slow-body limits, load
/// shedding, head-size limits, `OPTIONS` answers, problem+json for every
/// error answer, request tracing. A `--role worker` instance has only
/// `/healthz` and `/metrics` behind the same layers.
///
/// Layers run from the last added (outermost) to the first; add a new one
/// at the place in the list where it should see requests.
pub fn router(state: AppState) -> Router {
    let config = &state.config;
    let api = if config.role.serves_api() {
        api_routes().split_for_parts().0.merge(docs::swagger_ui()).fallback(web::fallback)
    } else {
        worker_routes().split_for_parts().0.fallback(not_served_by_worker)
    };
    let auth = auth::Auth::new(state.db.clone(), config.require_token);
    let permits = limits::Permits::new(config.max_in_flight, config.max_in_flight_realtime);
    let body_rate = body_rate::BodyRate {
        idle_timeout: config.body_idle_timeout,
        min_rate: config.body_min_rate,
        grace: config.body_rate_grace,
    };
    let head_limits =
        head_limits::HeadLimits { max_uri_bytes: config.max_uri_bytes, max_header_bytes: config.max_header_bytes };
    let app = api
        .layer(middleware::from_fn_with_state(state.db.clone(), health::guard_writes))
        .layer(middleware::from_fn_with_state(auth, auth::require))
        .layer(middleware::from_fn_with_state(Arc::new(origin::Policy::from_config(config)), origin::check))
        .layer(middleware::from_fn_with_state(proxy::Proxies(config.behind_proxy.clone().into()), proxy::require_https))
        .layer(DefaultBodyLimit::max(config.body_limit))
        .layer(middleware::from_fn_with_state(config.request_timeout, limits::timeout))
        .layer(middleware::from_fn_with_state(body_rate, body_rate::enforce))
        .layer(middleware::from_fn_with_state(permits, limits::shed_load))
        .layer(middleware::from_fn_with_state(head_limits, head_limits::check))
        // Outside the limits, so that shed (503), timed-out, 408, 414 and 431 answers are counted too.
        .layer(middleware::from_fn(metrics::track))
        .layer(middleware::map_response(problem_for_bare_errors))
        .layer(TraceLayer::new_for_http())
        .with_state(state);
    // Outside every layer above: the method router adds `Allow` to its 405 after them.
    Router::new().fallback_service(app).layer(middleware::from_fn(options::answer))
}

async fn api_not_found(OriginalUri(uri): OriginalUri) -> ApiError {
    ApiError::NotFound(format!("no route {}", uri.path()))
}

/// Turns error answers that are not problem+json yet (axum's 405, path
/// rejections, …) into problem+json, keeping a short plain-text reason as
/// `detail` and the `Allow`, `Retry-After` and `WWW-Authenticate` headers.
async fn problem_for_bare_errors(response: Response) -> Response {
    let status = response.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    let content_type =
        response.headers().get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("").to_ascii_lowercase();
    if content_type.starts_with(PROBLEM_JSON) {
        return response;
    }
    let (parts, body) = response.into_parts();
    let text = if content_type.starts_with("text/plain") {
        to_bytes(body, 16 * 1024).await.ok().and_then(|b| String::from_utf8(b.to_vec()).ok())
    } else {
        None
    };
    let detail = text
        .map(|t| t.trim().to_string())
        .filter(|t| !t.is_empty())
        .unwrap_or_else(|| status.canonical_reason().unwrap_or("error").to_ascii_lowercase());
    let mut out = problem_response(&problem(status, detail, vec![]));
    for name in [header::ALLOW, header::RETRY_AFTER, header::WWW_AUTHENTICATE] {
        if let Some(v) = parts.headers.get(&name) {
            out.headers_mut().insert(name, v.clone());
        }
    }
    out.into_response()
}
