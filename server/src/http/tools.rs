//! `/api/v1/tools`: create, list and read tools (docs/api.md, "Tools"). A tool's
//! JSON is stored and served exactly as given; the builtin canonical bodies
//! are read-only.

use super::error::ApiError;
use super::extract::{ApiPath, RawJson};
use super::{API_BASE, AppState};
use axum::extract::State;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use trackerr_api::problem::Problem;
use trackerr_api::tool::ToolSpec;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes of this module, relative to `/api/v1`.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(create_tool, list_tools)).routes(routes!(get_tool))
}

/// A JSON response whose body is already serialised text.
#[derive(Debug, Clone)]
pub struct JsonText(pub String);

impl IntoResponse for JsonText {
    fn into_response(self) -> Response {
        let mut response = self.0.into_response();
        response.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
        response
    }
}

/// Registers a tool. Validation: name, units (`mm`), at least 3 non-collinear
/// markers and at most `--max-tool-markers` (256 by default, `markers` and
/// `faulty_markers` together), unique ids across both, finite numbers, unit
/// normals (within 1e-3); each failure names its field, e.g. `markers[2].normal`.
#[utoipa::path(
    post,
    path = "/tools",
    tag = "tools",
    operation_id = "create_tool",
    request_body(content = ToolSpec, example = json!({
        "name": "example-probe", "units": "mm", "tip": [0.0, -100.0, 0.0],
        "markers": [
            {"id": "A", "position": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]},
            {"id": "B", "position": [50.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]},
            {"id": "C", "position": [0.0, 40.0, 0.0], "normal": [0.0, 0.0, 1.0]}
        ]
    })),
    responses(
        (status = 201, description = "Created; the body is the tool JSON as stored", body = ToolSpec,
            headers(("Location" = String, description = "URL of the new tool"))),
        (status = 400, description = "The body does not parse", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The name is taken or belongs to a builtin body", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid tool, or more markers than `--max-tool-markers` (256 by default); `errors` names the field", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn create_tool(State(state): State<AppState>, body: RawJson<ToolSpec>) -> Result<impl IntoResponse, ApiError> {
    check_marker_count(&body.value, state.config.max_tool_markers)?;
    let errors = body.value.validate();
    if !errors.is_empty() {
        return Err(ApiError::Validation(errors));
    }
    let tool = state.db.create_tool(&body.value.name, &body.text).await?;
    let location = format!("{API_BASE}/tools/{}", tool.name);
    Ok((StatusCode::CREATED, [(header::LOCATION, location)], JsonText(tool.json)))
}

/// The 422 naming `markers` of a tool with more than `max` markers (active
/// and faulty together), checked before anything else looks at them.
pub fn check_marker_count(spec: &ToolSpec, max: usize) -> Result<(), ApiError> {
    let count = spec.markers.len() + spec.faulty_markers.len();
    if count <= max {
        return Ok(());
    }
    Err(ApiError::Validation(vec![trackerr_api::problem::FieldError::new(
        "markers",
        format!(
            "{count} markers ({} active, {} faulty): a tool may have at most {max} (--max-tool-markers)",
            spec.markers.len(),
            spec.faulty_markers.len()
        ),
    )]))
}

/// Lists every tool (builtin and user), by name, each as stored.
#[utoipa::path(
    get,
    path = "/tools",
    tag = "tools",
    operation_id = "list_tools",
    responses((status = 200, description = "Every tool", body = Vec<ToolSpec>))
)]
async fn list_tools(State(state): State<AppState>) -> Result<JsonText, ApiError> {
    let tools = state.db.tools().await?;
    let mut body = String::from("[");
    for (i, tool) in tools.iter().enumerate() {
        if i > 0 {
            body.push(',');
        }
        body.push_str(&tool.json);
    }
    body.push(']');
    Ok(JsonText(body))
}

/// Reads one tool, exactly as stored.
#[utoipa::path(
    get,
    path = "/tools/{name}",
    tag = "tools",
    operation_id = "get_tool",
    params(("name" = String, Path, description = "Tool name", pattern = "^[A-Za-z0-9._-]{1,64}$")),
    responses(
        (status = 200, description = "The tool JSON", body = ToolSpec),
        (status = 404, description = "Unknown tool", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn get_tool(State(state): State<AppState>, ApiPath(name): ApiPath<String>) -> Result<JsonText, ApiError> {
    let tool = state.db.tool(&name).await?.ok_or_else(|| ApiError::not_found("tool", &name))?;
    Ok(JsonText(tool.json))
}
