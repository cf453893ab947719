//! `/api/v1/trackers`: create, list and read trackers (docs/api.md, "Trackers").

use super::error::ApiError;
use super::extract::{ApiJson, ApiPath};
use super::{API_BASE, AppState};
use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use trackerr_api::problem::Problem;
use trackerr_api::tracker::{NewTracker, Tracker};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes of this module, relative to `/api/v1`.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(create_tracker, list_trackers)).routes(routes!(get_tracker))
}

/// Registers a tracker.
#[utoipa::path(
    post,
    path = "/trackers",
    tag = "trackers",
    operation_id = "create_tracker",
    request_body = NewTracker,
    responses(
        (status = 201, description = "Created", body = Tracker,
            headers(("Location" = String, description = "URL of the new tracker"))),
        (status = 400, description = "The body does not parse", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The name is taken", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid name or field", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn create_tracker(
    State(state): State<AppState>,
    ApiJson(new): ApiJson<NewTracker>,
) -> Result<impl IntoResponse, ApiError> {
    let errors = new.validate();
    if !errors.is_empty() {
        return Err(ApiError::Validation(errors));
    }
    let tracker = state.db.create_tracker(&new).await?;
    let location = format!("{API_BASE}/trackers/{}", tracker.name);
    Ok((StatusCode::CREATED, [(header::LOCATION, location)], Json(tracker)))
}

/// Lists every tracker, by name.
#[utoipa::path(
    get,
    path = "/trackers",
    tag = "trackers",
    operation_id = "list_trackers",
    responses((status = 200, description = "Every tracker", body = Vec<Tracker>))
)]
async fn list_trackers(State(state): State<AppState>) -> Result<Json<Vec<Tracker>>, ApiError> {
    Ok(Json(state.db.trackers().await?))
}

/// Reads one tracker.
#[utoipa::path(
    get,
    path = "/trackers/{name}",
    tag = "trackers",
    operation_id = "get_tracker",
    params(("name" = String, Path, description = "Tracker name", pattern = "^[A-Za-z0-9._-]{1,64}$")),
    responses(
        (status = 200, description = "The tracker", body = Tracker),
        (status = 404, description = "Unknown tracker", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn get_tracker(State(state): State<AppState>, ApiPath(name): ApiPath<String>) -> Result<Json<Tracker>, ApiError> {
    let tracker = state.db.tracker(&name).await?.ok_or_else(|| ApiError::not_found("tracker", &name))?;
    Ok(Json(tracker))
}
