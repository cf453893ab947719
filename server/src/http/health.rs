//! `GET /healthz`: 200 once the database is open and migrated.

use super::AppState;
use super::error::ApiError;
use crate::store;
use axum::Json;
use axum::extract::State;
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
}

/// The routes of this module.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(healthz))
}

/// Liveness and readiness: answers 200 once the database is open and migrated.
#[utoipa::path(
    get,
    path = "/healthz",
    tag = "service",
    operation_id = "healthz",
    responses(
        (status = 200, description = "The server is up and its database answers", body = Health),
        (status = 503, description = "The database does not answer", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn healthz(State(state): State<AppState>) -> Result<Json<Health>, ApiError> {
    store::ping(&state.db).await.map_err(|e| ApiError::Unavailable(format!("database: {e}")))?;
    Ok(Json(Health { status: "ok".into() }))
}
