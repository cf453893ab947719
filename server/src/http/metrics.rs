//! `GET /metrics`: Prometheus text exposition (format 0.0.4).
//!
//! * `trackerr_jobs{kind,status}`: gauge, jobs in the database per kind and status;
//! * `trackerr_job_duration_seconds{kind}`: histogram of finished runs
//!   (succeeded or failed) of this process;
//! * `trackerr_http_requests_total{method,route,status}`: counter;
//! * `trackerr_http_request_duration_seconds{method,route}`: histogram (time
//!   to the response head), `route` being the matched route template
//!   (`/api/v1/jobs/{id}`), `other` for unmatched paths (web client, 404s);
//! * `trackerr_connections_open`: gauge, open client connections;
//! * `trackerr_connections_refused_total{reason="per_address_limit"}`:
//!   counter, connections refused (503, closed) beyond the per-address cap;
//! * `trackerr_header_timeouts_total`: counter, connections closed because no
//!   complete request head arrived within the header-read timeout;
//! * `trackerr_slow_bodies_total{reason}`: counter, requests answered 408
//!   because their body stalled (`idle`) or was too slow (`too_slow`).
//!
//! The counters live in this process (they start at zero when it starts).

use super::AppState;
use super::error::ApiError;
use crate::metrics::Histogram;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderValue, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::{LazyLock, Mutex};
use std::time::Instant;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Upper bounds of the HTTP duration buckets, seconds.
const HTTP_BUCKETS: [f64; 10] = [0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0, 5.0];

#[derive(Default)]
struct Registry {
    requests: BTreeMap<(String, String, u16), u64>,
    request_seconds: BTreeMap<(String, String), Histogram>,
}

static REGISTRY: LazyLock<Mutex<Registry>> = LazyLock::new(|| Mutex::new(Registry::default()));

fn registry() -> std::sync::MutexGuard<'static, Registry> {
    REGISTRY.lock().unwrap_or_else(|e| e.into_inner())
}

static CONNECTIONS_OPEN: AtomicI64 = AtomicI64::new(0);
static CONNECTIONS_REFUSED: AtomicU64 = AtomicU64::new(0);
static HEADER_TIMEOUTS: AtomicU64 = AtomicU64::new(0);
static SLOW_BODIES_IDLE: AtomicU64 = AtomicU64::new(0);
static SLOW_BODIES_TOO_SLOW: AtomicU64 = AtomicU64::new(0);

/// Counts one open connection in `trackerr_connections_open` until dropped.
pub struct OpenConnection(());

impl Drop for OpenConnection {
    fn drop(&mut self) {
        CONNECTIONS_OPEN.fetch_sub(1, Ordering::Relaxed);
    }
}

/// Records an accepted connection; keep the guard while it is open.
pub fn connection_opened() -> OpenConnection {
    CONNECTIONS_OPEN.fetch_add(1, Ordering::Relaxed);
    OpenConnection(())
}

/// Records a connection refused beyond the per-address cap.
pub fn connection_refused() {
    CONNECTIONS_REFUSED.fetch_add(1, Ordering::Relaxed);
}

/// Records a connection closed by the header-read timeout.
pub fn header_timeout() {
    HEADER_TIMEOUTS.fetch_add(1, Ordering::Relaxed);
}

/// Records a request answered 408 for its body: `idle` when no byte came for
/// the idle limit, else too slow on average.
pub fn slow_body(idle: bool) {
    let counter = if idle { &SLOW_BODIES_IDLE } else { &SLOW_BODIES_TOO_SLOW };
    counter.fetch_add(1, Ordering::Relaxed);
}

fn render_connections(out: &mut String) {
    let _ = write!(
        out,
        "# HELP trackerr_connections_open Open client connections.\n\
         # TYPE trackerr_connections_open gauge\n\
         trackerr_connections_open {}\n\
         # HELP trackerr_connections_refused_total Connections refused beyond the per-address limit.\n\
         # TYPE trackerr_connections_refused_total counter\n\
         trackerr_connections_refused_total{{reason=\"per_address_limit\"}} {}\n\
         # HELP trackerr_header_timeouts_total Connections closed for a request head not read in time.\n\
         # TYPE trackerr_header_timeouts_total counter\n\
         trackerr_header_timeouts_total {}\n\
         # HELP trackerr_slow_bodies_total Requests answered 408 for a stalled or too slow body.\n\
         # TYPE trackerr_slow_bodies_total counter\n\
         trackerr_slow_bodies_total{{reason=\"idle\"}} {}\n\
         trackerr_slow_bodies_total{{reason=\"too_slow\"}} {}\n",
        CONNECTIONS_OPEN.load(Ordering::Relaxed),
        CONNECTIONS_REFUSED.load(Ordering::Relaxed),
        HEADER_TIMEOUTS.load(Ordering::Relaxed),
        SLOW_BODIES_IDLE.load(Ordering::Relaxed),
        SLOW_BODIES_TOO_SLOW.load(Ordering::Relaxed),
    );
}

/// Middleware counting every request by method, matched route and status.
pub async fn track(request: Request, next: Next) -> Response {
    let method = request.method().as_str().to_string();
    let route =
        request.extensions().get::<MatchedPath>().map_or_else(|| "other".to_string(), |m| m.as_str().to_string());
    let start = Instant::now();
    let response = next.run(request).await;
    let seconds = start.elapsed().as_secs_f64();
    let status = response.status().as_u16();
    let mut r = registry();
    *r.requests.entry((method.clone(), route.clone(), status)).or_default() += 1;
    r.request_seconds.entry((method, route)).or_default().observe(&HTTP_BUCKETS, seconds);
    response
}

/// The routes of this module (outside `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(metrics))
}

use crate::metrics::escape;

/// Prometheus metrics of jobs and HTTP requests.
#[utoipa::path(
    get,
    path = "/metrics",
    tag = "service",
    operation_id = "metrics",
    responses((status = 200, description = "Prometheus text format 0.0.4", content_type = "text/plain", body = String))
)]
async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let counts = state.db.job_counts().await?;
    let mut out = String::new();
    out.push_str("# HELP trackerr_jobs Jobs in the database by kind and status.\n# TYPE trackerr_jobs gauge\n");
    for (kind, status, n) in &counts {
        let _ = writeln!(out, "trackerr_jobs{{kind=\"{}\",status=\"{}\"}} {n}", escape(kind), escape(status));
    }
    crate::jobs::metrics::render(&mut out);
    let r = registry();
    out.push_str(
        "# HELP trackerr_http_requests_total HTTP requests by method, route and status.\n\
         # TYPE trackerr_http_requests_total counter\n",
    );
    for ((method, route, status), n) in &r.requests {
        let _ = writeln!(
            out,
            "trackerr_http_requests_total{{method=\"{}\",route=\"{}\",status=\"{status}\"}} {n}",
            escape(method),
            escape(route)
        );
    }
    out.push_str(
        "# HELP trackerr_http_request_duration_seconds Time to the response head.\n\
         # TYPE trackerr_http_request_duration_seconds histogram\n",
    );
    for ((method, route), h) in &r.request_seconds {
        let labels = format!("method=\"{}\",route=\"{}\"", escape(method), escape(route));
        h.render(&mut out, "trackerr_http_request_duration_seconds", &labels, &HTTP_BUCKETS);
    }
    drop(r);
    render_connections(&mut out);
    let mut response = out.into_response();
    response
        .headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"));
    Ok(response)
}
