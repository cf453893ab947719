//! `GET /healthz`: 200 while the database answers, its file is still the one
//! opened, and its file system has room; 503 problem+json naming the cause
//! otherwise (docs/reliability.md, "Database identity" and "Disk full").
//!
//! Also [`guard_writes`], the middleware that refuses every state-changing
//! request with 503 once the database file is gone or replaced, so that
//! nothing is acknowledged that would not be stored.

use super::AppState;
use super::error::ApiError;
use crate::store::Db;
use axum::Json;
use axum::extract::{Request, State};
use axum::http::Method;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use trackerr_api::problem::Problem;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Body of a healthy answer.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Health {
    /// Always `"ok"`.
    pub status: String,
    /// The storage backend: `sqlite` or `postgres` (docs/design.md, "Storage").
    #[schema(example = "sqlite")]
    pub backend: String,
    /// What this instance does: `all` (API and workers), `api` or `worker`
    /// (README, "Scale out").
    pub role: crate::config::Role,
}

/// The routes of this module.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(healthz))
}

/// Liveness and readiness: 200 while the database answers, is still the file
/// at its path and has at least `--min-free-disk` bytes free.
#[utoipa::path(
    get,
    path = "/healthz",
    tag = "service",
    operation_id = "healthz",
    responses(
        (status = 200, description = "The server is up and its database answers", body = Health),
        (status = 503, description = "The database does not answer, its file was deleted or replaced, or its file \
            system is (nearly) full; `detail` names the cause", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn healthz(State(state): State<AppState>) -> Result<Json<Health>, ApiError> {
    state.db.ping().await.map_err(|e| ApiError::Unavailable(format!("database: {e}")))?;
    match state.db.free_bytes().unwrap_or(Ok(u64::MAX)) {
        Ok(free) if free < state.config.min_free_disk => {
            return Err(ApiError::Unavailable(format!(
                "degraded: storage (nearly) full: {free} bytes free on the file system of {}, \
                 below --min-free-disk {}; writes may fail with 507 until space is freed (reads and \
                 the real-time routes still answer)",
                state.db.location().display(),
                state.config.min_free_disk
            )));
        }
        Ok(_) => {}
        Err(e) => tracing::warn!(error = %e, "cannot read the free space of the database's file system"),
    }
    Ok(Json(Health { status: "ok".into(), backend: state.db.name().into(), role: state.config.role }))
}

/// Whether `method` on `path` may write to the database: an `/api/v1` route
/// that needs more than the `reader` scope (so not `POST /predict` nor
/// `POST /trackers/{tracker}/correct`, which only compute).
pub fn writes(method: &Method, path: &str) -> bool {
    path.strip_prefix(super::API_BASE)
        .is_some_and(|p| super::auth::required_scope(method, p) != crate::store::tokens::Scope::Reader)
}

/// Middleware: a request that [`writes`] is 503 problem+json, before its
/// handler runs, when the database file is no longer the one the server
/// opened ([`Backend::check_identity`](crate::store::Backend::check_identity)); and a success of one is turned into that
/// 503 when the file went away while it ran, so that no write is
/// acknowledged that only reached a deleted file.
pub async fn guard_writes(State(db): State<Db>, request: Request, next: Next) -> Response {
    if !writes(request.method(), request.uri().path()) {
        return next.run(request).await;
    }
    if let Err(e) = db.check_identity() {
        return ApiError::from(e).into_response();
    }
    let response = next.run(request).await;
    if response.status().is_success()
        && let Err(e) = db.check_identity()
    {
        return ApiError::from(e).into_response();
    }
    response
}
