//! `/api/v1/tools`: create, list and read tools (docs/api.md, "Tools"). A tool's
//! JSON is stored and served exactly as given; the builtin canonical bodies
//! are read-only.

use super::error::ApiError;
use super::extract::{ApiPath, ApiQuery, from_json_text, is_json_content_type, media_type};
use super::{API_BASE, AppState};
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use trackerr_api::problem::{FieldError, Problem};
use trackerr_api::tool::ToolSpec;
use utoipa::IntoParams;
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

/// Query of `POST /tools`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct CreateToolParams {
    /// `json` (the default: the body is the tool JSON) or `rom` (the body is an NDI `.rom` tool
    /// definition, sent as `application/octet-stream`, and `name=` names the tool).
    #[param(pattern = "^(json|rom)$")]
    pub format: Option<String>,
    /// `format=rom` only: the name of the new tool.
    #[param(pattern = "^[A-Za-z0-9._-]{1,64}$", example = "ndi-8700340")]
    pub name: Option<String>,
}

/// The tool format of `POST /tools`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ToolFormat {
    Json,
    Rom,
}

/// The format of `format=`, and the Content-Type it needs (415 otherwise).
fn tool_format(params: &CreateToolParams, headers: &HeaderMap) -> Result<ToolFormat, ApiError> {
    let format = match params.format.as_deref().map(str::trim) {
        None => ToolFormat::Json,
        Some(f) if f.eq_ignore_ascii_case("json") => ToolFormat::Json,
        Some(f) if f.eq_ignore_ascii_case("rom") => ToolFormat::Rom,
        Some(other) => {
            return Err(ApiError::UnsupportedMediaType(format!("unknown tool format {other:?}: expected json or rom")));
        }
    };
    let media = media_type(headers);
    match format {
        ToolFormat::Json if !is_json_content_type(headers) => Err(ApiError::UnsupportedMediaType(
            "expected a request with `Content-Type: application/json` (or format=rom with application/octet-stream)"
                .into(),
        )),
        ToolFormat::Rom if media != "application/octet-stream" => Err(ApiError::UnsupportedMediaType(format!(
            "format=rom must be sent as Content-Type: application/octet-stream, got {media:?}"
        ))),
        ToolFormat::Json if params.name.is_some() => Err(ApiError::Validation(vec![FieldError::new(
            "name",
            "name= applies to format=rom; JSON tools carry their name",
        )])),
        f => Ok(f),
    }
}

/// The tool JSON of the body: as given for `json`, or built from the `.rom`
/// file (services/tools.rs, [`crate::services::tools::spec_from_rom`]).
fn tool_body(format: ToolFormat, params: &CreateToolParams, body: &[u8]) -> Result<(ToolSpec, String), ApiError> {
    match format {
        ToolFormat::Json => {
            let text = std::str::from_utf8(body).map_err(|e| ApiError::malformed("body", format!("not UTF-8: {e}")))?;
            Ok((from_json_text(text)?, text.trim().to_string()))
        }
        ToolFormat::Rom => {
            let Some(name) = params.name.as_deref() else {
                return Err(ApiError::malformed("name", "format=rom needs name=NAME for the new tool"));
            };
            let rom = crate::import::rom::parse(body).map_err(ApiError::from)?;
            let spec = crate::services::tools::spec_from_rom(name, &rom);
            let text = serde_json::to_string(&spec).map_err(ApiError::internal)?;
            Ok((spec, text))
        }
    }
}

/// Registers a tool, from its JSON or from an NDI `.rom` file (`format=rom`,
/// docs/api.md "Tools"). Validation: name, units (`mm`), at least 3 non-collinear
/// markers and at most `--max-tool-markers` (256 by default, `markers` and
/// `faulty_markers` together), unique ids across both, finite numbers, unit
/// normals (within 1e-3), a maximum marker angle in (0, 180]; each failure
/// names its field, e.g. `markers[2].normal`, or for a `.rom` file the byte
/// offset, e.g. `byte 4`.
#[utoipa::path(
    post,
    path = "/tools",
    tag = "tools",
    operation_id = "create_tool",
    params(CreateToolParams),
    request_body(content(
        (ToolSpec = "application/json", example = json!({
            "name": "example-probe", "units": "mm", "tip": [0.0, -100.0, 0.0],
            "markers": [
                {"id": "A", "position": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]},
                {"id": "B", "position": [50.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]},
                {"id": "C", "position": [0.0, 40.0, 0.0], "normal": [0.0, 0.0, 1.0]}
            ]
        })),
        (Vec<u8> = "application/octet-stream"),
    ), description = "The tool JSON, or an NDI `.rom` tool definition (with `format=rom&name=NAME`)"),
    responses(
        (status = 201, description = "Created; the body is the tool JSON as stored", body = ToolSpec,
            headers(("Location" = String, description = "URL of the new tool"))),
        (status = 400, description = "The body does not parse, or format=rom without name=", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The name is taken or belongs to a builtin body", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON (or, with format=rom, not application/octet-stream), or an unknown format", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid tool or `.rom` file (bad magic, size or checksum, 3 to 20 markers, unit normals, collinear markers), or more markers than `--max-tool-markers` (256 by default); `errors` names the field or byte offset", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn create_tool(
    State(state): State<AppState>,
    ApiQuery(params): ApiQuery<CreateToolParams>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<impl IntoResponse, ApiError> {
    let format = tool_format(&params, &headers)?;
    let (spec, text) = tool_body(format, &params, &body)?;
    check_marker_count(&spec, state.config.max_tool_markers)?;
    let errors = spec.validate();
    if !errors.is_empty() {
        return Err(ApiError::Validation(errors));
    }
    let tool = state.db.create_tool(&spec.name, &text).await?;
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
