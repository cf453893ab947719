//! Error models of a tracker (docs/api.md, "Error models"): import, list, read,
//! activate, and the active model that navigation systems poll (with a strong
//! `ETag` and `If-None-Match` → 304). Also the builtin models.

use super::cache::CachedModel;
use super::error::ApiError;
use super::extract::{ApiJson, ApiPath};
use super::{API_BASE, AppState};
use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use trackerr_api::model::{ActivateModel, ActiveModelChanged, ErrorModelDoc, ModelRecord, validate_model};
use trackerr_api::problem::Problem;
use trackerr_core::model::ErrorModel;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes of this module, relative to `/api/v1`.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(import_model, list_models))
        .routes(routes!(get_model))
        .routes(routes!(activate_model))
        .routes(routes!(get_active_model))
        .routes(routes!(get_builtin_model))
}

/// Imports a model (format of `reference/table3-model.json`) as the next
/// version of the tracker's models. It is not activated.
#[utoipa::path(
    post,
    path = "/trackers/{tracker}/models",
    tag = "models",
    operation_id = "import_model",
    params(("tracker" = String, Path, description = "Tracker name", pattern = "^[A-Za-z0-9._-]{1,64}$")),
    request_body = ErrorModelDoc,
    responses(
        (status = 201, description = "Stored; `source` is `{\"kind\": \"import\"}`", body = ModelRecord,
            headers(("Location" = String, description = "URL of the new model"))),
        (status = 400, description = "The body does not parse", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown tracker", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid model; `errors` names the field", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn import_model(
    State(state): State<AppState>,
    ApiPath(tracker): ApiPath<String>,
    ApiJson(model): ApiJson<ErrorModel>,
) -> Result<impl IntoResponse, ApiError> {
    if !state.db.tracker_exists(&tracker).await? {
        return Err(ApiError::not_found("tracker", &tracker));
    }
    let errors = validate_model(&model);
    if !errors.is_empty() {
        return Err(ApiError::Validation(errors));
    }
    let record = state.db.insert_model(&tracker, serde_json::json!({"kind": "import"}), &model, false).await?;
    let location = format!("{API_BASE}/models/{}", record.id);
    Ok((StatusCode::CREATED, [(header::LOCATION, location)], Json(record)))
}

/// Lists the tracker's models, by version.
#[utoipa::path(
    get,
    path = "/trackers/{tracker}/models",
    tag = "models",
    operation_id = "list_models",
    params(("tracker" = String, Path, description = "Tracker name", pattern = "^[A-Za-z0-9._-]{1,64}$")),
    responses(
        (status = 200, description = "Every model of the tracker", body = Vec<ModelRecord>),
        (status = 404, description = "Unknown tracker", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn list_models(
    State(state): State<AppState>,
    ApiPath(tracker): ApiPath<String>,
) -> Result<Json<Vec<ModelRecord>>, ApiError> {
    Ok(Json(state.db.models_of(&tracker).await?))
}

/// Reads one model. Models never change, so the `ETag` of an id is stable.
#[utoipa::path(
    get,
    path = "/models/{id}",
    tag = "models",
    operation_id = "get_model",
    params(
        ("id" = i64, Path, description = "Model id", minimum = 1, maximum = 9_223_372_036_854_775_807_i64),
        ("If-None-Match" = Option<String>, Header, description = "An ETag of an earlier answer"),
    ),
    responses(
        (status = 200, description = "The model", body = ModelRecord,
            headers(("ETag" = String, description = "Strong entity tag of the body"))),
        (status = 304, description = "Not modified (the `If-None-Match` ETag is current)"),
        (status = 404, description = "Unknown model", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn get_model(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let cached = state.cache.model(&state.db, id).await?;
    tagged_json(&cached, &headers, None)
}

/// Makes one of the tracker's models its active model (what
/// `GET /trackers/{tracker}/model` and `POST /trackers/{tracker}/correct` use).
#[utoipa::path(
    put,
    path = "/trackers/{tracker}/active-model",
    tag = "models",
    operation_id = "activate_model",
    params(("tracker" = String, Path, description = "Tracker name", pattern = "^[A-Za-z0-9._-]{1,64}$")),
    request_body = ActivateModel,
    responses(
        (status = 200, description = "The tracker with its new `active_model_id`, and the model", body = ActiveModelChanged),
        (status = 400, description = "The body does not parse", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown tracker or model", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "The model belongs to another tracker (field `model_id`)", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn activate_model(
    State(state): State<AppState>,
    ApiPath(tracker): ApiPath<String>,
    ApiJson(body): ApiJson<ActivateModel>,
) -> Result<Json<ActiveModelChanged>, ApiError> {
    let active_model = state.db.activate_model(&tracker, body.model_id).await?;
    let tracker = state.db.tracker(&tracker).await?.ok_or_else(|| ApiError::not_found("tracker", &tracker))?;
    Ok(Json(ActiveModelChanged { tracker, active_model }))
}

/// The tracker's active model, as `GET /models/{id}`: what navigation
/// systems poll. Strong `ETag` (changes whenever the active model does),
/// `If-None-Match` → 304, `Cache-Control: no-cache`.
#[utoipa::path(
    get,
    path = "/trackers/{tracker}/model",
    tag = "models",
    operation_id = "get_active_model",
    params(
        ("tracker" = String, Path, description = "Tracker name", pattern = "^[A-Za-z0-9._-]{1,64}$"),
        ("If-None-Match" = Option<String>, Header, description = "An ETag of an earlier answer"),
    ),
    responses(
        (status = 200, description = "The active model", body = ModelRecord,
            headers(
                ("ETag" = String, description = "Strong entity tag of the body"),
                ("Cache-Control" = String, description = "`no-cache`: revalidate with `If-None-Match`"),
            )),
        (status = 304, description = "Not modified (the `If-None-Match` ETag is current)"),
        (status = 404, description = "Unknown tracker, or no model is active", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn get_active_model(
    State(state): State<AppState>,
    ApiPath(tracker): ApiPath<String>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let id = state.cache.active_id(&state.db, &tracker).await?;
    let cached = state.cache.model(&state.db, id).await?;
    tagged_json(&cached, &headers, Some("no-cache"))
}

/// A model compiled into the server (e.g. `paper-table3`), usable in model
/// references as `{"builtin": NAME}`.
#[utoipa::path(
    get,
    path = "/models/builtin/{name}",
    tag = "models",
    operation_id = "get_builtin_model",
    params(("name" = String, Path, description = "Builtin model name, e.g. `paper-table3`")),
    responses(
        (status = 200, description = "The model JSON", body = ErrorModelDoc),
        (status = 404, description = "Unknown builtin model", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn get_builtin_model(ApiPath(name): ApiPath<String>) -> Result<Json<&'static ErrorModel>, ApiError> {
    crate::services::models::builtin(&name).map(Json).ok_or_else(|| ApiError::not_found("builtin model", &name))
}

/// Whether an `If-None-Match` header matches `tag` (weak comparison, RFC 9110 §13.1.2).
fn none_match(headers: &HeaderMap, tag: &str) -> bool {
    headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .any(|v| v.split(',').map(str::trim).any(|t| t == "*" || t.strip_prefix("W/").unwrap_or(t) == tag))
}

/// A model's JSON with its `ETag`, or 304 when `If-None-Match` names it.
fn tagged_json(
    model: &CachedModel,
    headers: &HeaderMap,
    cache_control: Option<&'static str>,
) -> Result<Response, ApiError> {
    let tag = &model.etag;
    let mut response = if none_match(headers, tag) {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        let mut r = model.body.clone().into_response();
        r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
        r
    };
    let h = response.headers_mut();
    h.insert(header::ETAG, HeaderValue::from_str(tag).map_err(ApiError::internal)?);
    if let Some(cc) = cache_control {
        h.insert(header::CACHE_CONTROL, HeaderValue::from_static(cc));
    }
    Ok(response)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn if_none_match_forms() {
        let tag = "\"m1-abc\"";
        let mut h = HeaderMap::new();
        assert!(!none_match(&h, tag));
        h.insert(header::IF_NONE_MATCH, HeaderValue::from_static("\"x\", W/\"m1-abc\""));
        assert!(none_match(&h, tag));
        h.insert(header::IF_NONE_MATCH, HeaderValue::from_static("*"));
        assert!(none_match(&h, tag));
        h.insert(header::IF_NONE_MATCH, HeaderValue::from_static("\"m1-abd\""));
        assert!(!none_match(&h, tag));
    }
}
