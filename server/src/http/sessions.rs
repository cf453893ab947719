//! Sessions (API.md, "Sessions"): upload in any import format, read the
//! metadata and statistics, download the frames as the `json` document,
//! list a tracker's sessions, delete.
//!
//! An upload is checked in this order: query (400), tracker and tool (404,
//! before the body is read), format (415), frame rate and n3d `columns`
//! (422), body size
//! (413, [`Config::upload_limit`](crate::config::Config::upload_limit) on
//! this route only), then parsed, hashed and summarised on a blocking thread
//! (400/422 naming the field) and stored in one transaction: a refused
//! upload leaves nothing behind.

use super::error::{ApiError, problem, problem_response};
use super::extract::{ApiPath, ApiQuery};
use super::{API_BASE, AppState};
use crate::import::{self, Format, ImportError, ParsedSession};
use crate::store::frame_blob::{self, BlobFrames};
use crate::store::sessions::{self, NewSession, SessionData, SessionRow};
use crate::store::{self as db_store, StoreError};
use axum::Json;
use axum::body::Body;
use axum::extract::{DefaultBodyLimit, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures::StreamExt;
use serde::ser::{SerializeMap, SerializeSeq};
use serde::{Deserialize, Serialize, Serializer};
use trackerr_api::problem::{FieldError, Problem};
use trackerr_api::session::{FramesDocument, Session};
use trackerr_core::frames::MarkerFrames;
use trackerr_core::tool::Tool;
use utoipa::IntoParams;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes of this module, relative to `/api/v1`. The upload route reads
/// its body itself against `Config::upload_limit`, so the default limit is
/// lifted there.
pub fn router() -> OpenApiRouter<AppState> {
    let upload = OpenApiRouter::new().routes(routes!(upload_session, list_sessions)).layer(DefaultBodyLimit::disable());
    OpenApiRouter::new().merge(upload).routes(routes!(get_session, delete_session)).routes(routes!(get_frames))
}

/// Query of `POST /trackers/{tracker}/sessions`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct UploadParams {
    /// Name of the tool that was tracked.
    #[param(required = true, pattern = "^[A-Za-z0-9._-]{1,64}$", example = "standard-pointer")]
    pub tool: Option<String>,
    /// `json`, `csv-long`, `csv-wide`, `csv-poses`, `c3d` or `n3d`; default from the Content-Type
    /// (`application/json` → `json`; `text/csv` and `application/octet-stream` need it).
    #[param(value_type = Option<UploadFormat>, inline)]
    pub format: Option<String>,
    /// Frame rate in Hz, overriding the one the file states.
    #[param(value_type = Option<f64>, exclusive_minimum = 0)]
    pub frame_rate_hz: Option<String>,
    /// `n3d` only (the format has no labels): the file's marker numbers (1-based, comma separated) of the
    /// tool's markers, in tool order, e.g. `1,2,3,4,5,6`; default: file marker k is tool marker k.
    #[param(pattern = "^[1-9][0-9]*(,[1-9][0-9]*)*$")]
    pub columns: Option<String>,
}

/// The formats of `format=`.
#[allow(dead_code)]
#[derive(utoipa::ToSchema)]
#[serde(rename_all = "kebab-case")]
enum UploadFormat {
    Json,
    CsvLong,
    CsvWide,
    CsvPoses,
    C3d,
    N3d,
}

/// The 0-based n3d columns of a `columns=` value: 400 unless it is marker
/// numbers (1, 2, ...) separated by commas; a number too large for any file
/// is kept (refused later as outside the file, 422).
fn parse_columns(text: &str) -> Result<Vec<usize>, UploadError> {
    text.split(',')
        .map(|c| {
            let digits = c.bytes().all(|b| b.is_ascii_digit());
            if !digits || c.is_empty() || c.starts_with('0') {
                return Err(UploadError::field(
                    StatusCode::BAD_REQUEST,
                    "columns",
                    format!("{c:?} is not a marker number (1, 2, ...); expected e.g. columns=1,2,3"),
                ));
            }
            Ok(c.parse::<usize>().map_or(usize::MAX, |k| k - 1))
        })
        .collect()
}

/// Why an upload was refused: an [`ApiError`], or a problem naming one field
/// with any status (the importers name fields for 400 and 415 too).
#[derive(Debug)]
pub enum UploadError {
    /// A plain API error.
    Api(ApiError),
    /// A problem with `errors: [{field, message}]`.
    Field {
        /// The status.
        status: StatusCode,
        /// The field named.
        field: String,
        /// Why.
        message: String,
    },
}

impl UploadError {
    fn field(status: StatusCode, field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Field { status, field: field.into(), message: message.into() }
    }
}

impl From<ApiError> for UploadError {
    fn from(e: ApiError) -> Self {
        Self::Api(e)
    }
}

impl From<StoreError> for UploadError {
    fn from(e: StoreError) -> Self {
        Self::Api(e.into())
    }
}

impl From<ImportError> for UploadError {
    fn from(e: ImportError) -> Self {
        let status = StatusCode::from_u16(e.status()).unwrap_or(StatusCode::BAD_REQUEST);
        Self::Field { status, field: e.field, message: e.message }
    }
}

impl IntoResponse for UploadError {
    fn into_response(self) -> Response {
        match self {
            Self::Api(e) => e.into_response(),
            Self::Field { status, field, message } => {
                let detail = format!("{field}: {message}");
                problem_response(&problem(status, detail, vec![FieldError::new(field, message)]))
            }
        }
    }
}

/// The upload format from `format=` or the Content-Type (415 otherwise).
fn resolve_format(format: Option<&str>, headers: &HeaderMap) -> Result<Format, UploadError> {
    let unsupported = |m: String| UploadError::field(StatusCode::UNSUPPORTED_MEDIA_TYPE, "format", m);
    if let Some(f) = format {
        return f.parse::<Format>().map_err(|e| unsupported(e.to_string()));
    }
    let content_type = headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("");
    if let Some(f) = Format::from_content_type(content_type) {
        return Ok(f);
    }
    let media = content_type.split(';').next().unwrap_or("").trim().to_ascii_lowercase();
    Err(unsupported(match media.as_str() {
        "text/csv" => "text/csv needs format=csv-long, csv-wide or csv-poses".to_string(),
        "application/octet-stream" => "application/octet-stream needs format=c3d or n3d".to_string(),
        "" => "no Content-Type: send application/json, or give format=".to_string(),
        other => format!("unsupported Content-Type {other:?}: send application/json, or give format="),
    }))
}

/// Reads the whole body, at most `limit` bytes (413 beyond).
async fn read_body(body: Body, headers: &HeaderMap, limit: usize) -> Result<Vec<u8>, UploadError> {
    let too_large = || UploadError::field(StatusCode::PAYLOAD_TOO_LARGE, "body", format!("larger than {limit} bytes"));
    let declared = headers.get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()).and_then(|v| v.parse().ok());
    if declared.is_some_and(|n: usize| n > limit) {
        return Err(too_large());
    }
    let mut buf = Vec::with_capacity(declared.unwrap_or(0));
    let mut stream = body.into_data_stream();
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(|e| UploadError::field(StatusCode::BAD_REQUEST, "body", e.to_string()))?;
        if buf.len() + chunk.len() > limit {
            return Err(too_large());
        }
        buf.extend_from_slice(&chunk);
    }
    Ok(buf)
}

/// Parses, hashes, summarises and encodes an upload (CPU work, for a blocking thread).
#[allow(clippy::too_many_arguments)]
fn prepare_upload(
    tracker: String,
    tool_name: String,
    format: Format,
    frame_rate_hz: Option<f64>,
    columns: Option<Vec<usize>>,
    bytes: Vec<u8>,
    tool: &Tool,
) -> Result<NewSession, UploadError> {
    let parsed = match &columns {
        Some(columns) => import::n3d::parse_columns(&bytes, tool, columns)?,
        None => import::parse(format, &bytes, Some(tool))?,
    };
    let sha256 = sessions::sha256_hex(&bytes);
    drop(bytes);
    let frame_rate_hz = frame_rate_hz.or(parsed.frame_rate_hz());
    let (data, ignored_labels, blob) = match parsed {
        ParsedSession::Markers { frames, marker_ids, ignored_labels, .. } => {
            let blob = frame_blob::encode_markers(&frames);
            (SessionData::Markers { marker_ids, frames }, ignored_labels, blob)
        }
        ParsedSession::Poses { frames, last_rows, .. } => {
            let matrices: Vec<[f64; 16]> = frames
                .poses
                .iter()
                .zip(&last_rows)
                .map(|(pose, last)| {
                    let mut m = frame_blob::matrix_of(pose);
                    m[12..].copy_from_slice(last);
                    m
                })
                .collect();
            let blob = frame_blob::encode_poses(&frames.times, &matrices);
            (SessionData::Poses(frames), Vec::new(), blob)
        }
    };
    let stats = sessions::compute_stats(tool, &data)
        .map_err(|e| UploadError::field(StatusCode::UNPROCESSABLE_ENTITY, "frames", e.to_string()))?;
    let (kind, frame_count) = (data.kind(), data.len());
    let (marker_count, seen_fraction, marker_ids) = match data {
        SessionData::Markers { marker_ids, frames } => (frames.n_markers, Some(frames.seen_fraction()), marker_ids),
        SessionData::Poses(_) => (0, None, Vec::new()),
    };
    Ok(NewSession {
        tracker,
        tool: tool_name,
        kind,
        format: format.as_str().to_string(),
        frame_count,
        marker_count,
        frame_rate_hz,
        seen_fraction,
        sha256,
        marker_ids,
        ignored_labels,
        stats,
        data: blob,
    })
}

/// Uploads a session of `tracker` recorded with `tool` (API.md, "Sessions").
/// The body is the file: `json` (`application/json`), `csv-long`, `csv-wide`,
/// `csv-poses` (`text/csv` with `format=`), `c3d` or `n3d`
/// (`application/octet-stream` with `format=`). Every number is stored exactly
/// as uploaded; the answer holds the frame count, seen fraction, SHA-256 of the
/// body, labels skipped (C3D) and the Table 1/2 statistics.
#[utoipa::path(
    post,
    path = "/trackers/{tracker}/sessions",
    tag = "sessions",
    operation_id = "upload_session",
    params(("tracker" = String, Path, description = "Tracker name", pattern = "^[A-Za-z0-9._-]{1,64}$", example = "certus-1"), UploadParams),
    request_body(content(
        (FramesDocument = "application/json", example = json!({
            "kind": "markers", "frame_rate_hz": 30.0, "markers": ["P1", "P2", "P3", "P4", "P5", "P6"],
            "frames": [
                {"t": 0.0, "positions": [[-265.0, -60.0, -2206.1], [-205.0, -60.0, -2206.1], [-255.0, -100.0, -2206.1],
                    [-215.0, -100.0, -2206.1], [-245.0, -140.0, -2206.1], [-225.0, -140.0, -2206.1]]},
                {"t": 0.033, "positions": [[-265.1, -60.0, -2206.0], null, [-255.1, -100.0, -2206.0],
                    [-215.1, -100.0, -2206.0], [-245.1, -140.0, -2206.0], [-225.1, -140.0, -2206.0]]}
            ]
        })),
        (String = "text/csv"),
        (Vec<u8> = "application/octet-stream"),
    ), description = "The session file"),
    responses(
        (status = 201, description = "Stored", body = Session,
            headers(("Location" = String, description = "URL of the new session"))),
        (status = 400, description = "The body or the query does not parse; `errors` names the field (e.g. `row 12, column x`)", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown tracker or tool", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body over the upload limit (512 MiB by default)", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Unknown format or unsupported Content-Type", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Unusable: NaN/inf, ragged rows, unknown marker ids, duplicate frames, non-rotations, no usable frame", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn upload_session(
    State(state): State<AppState>,
    ApiPath(tracker): ApiPath<String>,
    ApiQuery(params): ApiQuery<UploadParams>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, UploadError> {
    let Some(tool_name) = params.tool.clone() else {
        return Err(UploadError::field(StatusCode::BAD_REQUEST, "tool", "the query needs tool=NAME"));
    };
    if !db_store::trackers::exists(&state.db, &tracker).await? {
        return Err(ApiError::not_found("tracker", &tracker).into());
    }
    let spec = db_store::tools::get_spec(&state.db, &tool_name)
        .await?
        .ok_or_else(|| ApiError::not_found("tool", &tool_name))?;
    let tool = spec.to_core().map_err(|errors| {
        ApiError::internal(StoreError::Corrupt(format!("stored tool {tool_name:?} is invalid: {errors:?}")))
    })?;
    let format = resolve_format(params.format.as_deref(), &headers)?;
    let frame_rate_hz = match params.frame_rate_hz.as_deref() {
        None => None,
        Some(text) => {
            let r: f64 = text.trim().parse().map_err(|_| {
                UploadError::field(StatusCode::BAD_REQUEST, "frame_rate_hz", format!("{text:?} is not a number"))
            })?;
            if !(r.is_finite() && r > 0.0) {
                return Err(UploadError::field(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    "frame_rate_hz",
                    format!("frame rate {r} must be a positive number"),
                ));
            }
            Some(r)
        }
    };
    let columns = params.columns.as_deref().map(parse_columns).transpose()?;
    if columns.is_some() && format != Format::N3d {
        return Err(UploadError::field(StatusCode::UNPROCESSABLE_ENTITY, "columns", "columns= applies to n3d only"));
    }
    let bytes = read_body(body, &headers, state.config.upload_limit).await?;
    let new = tokio::task::spawn_blocking(move || {
        prepare_upload(tracker, tool_name, format, frame_rate_hz, columns, bytes, &tool)
    })
    .await
    .map_err(ApiError::internal)??;
    let id = sessions::insert(&state.db, new).await?;
    let row = sessions::get(&state.db, id).await?.ok_or_else(|| ApiError::not_found("session", &id.to_string()))?;
    let location = format!("{API_BASE}/sessions/{id}");
    Ok((StatusCode::CREATED, [(header::LOCATION, location)], Json(row.to_api())).into_response())
}

/// Lists the sessions of `tracker`, oldest first (metadata and statistics, no frames).
#[utoipa::path(
    get,
    path = "/trackers/{tracker}/sessions",
    tag = "sessions",
    operation_id = "list_sessions",
    params(("tracker" = String, Path, description = "Tracker name", pattern = "^[A-Za-z0-9._-]{1,64}$")),
    responses(
        (status = 200, description = "The tracker's sessions", body = Vec<Session>),
        (status = 404, description = "Unknown tracker", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn list_sessions(
    State(state): State<AppState>,
    ApiPath(tracker): ApiPath<String>,
) -> Result<Json<Vec<Session>>, ApiError> {
    if !db_store::trackers::exists(&state.db, &tracker).await? {
        return Err(ApiError::not_found("tracker", &tracker));
    }
    let rows = sessions::list_for_tracker(&state.db, &tracker).await?;
    Ok(Json(rows.iter().map(SessionRow::to_api).collect()))
}

/// Reads one session: metadata and Table 1/2 statistics.
#[utoipa::path(
    get,
    path = "/sessions/{id}",
    tag = "sessions",
    operation_id = "get_session",
    params(("id" = i64, Path, description = "Session id", minimum = 1, maximum = 9_223_372_036_854_775_807_i64)),
    responses(
        (status = 200, description = "The session", body = Session),
        (status = 404, description = "Unknown session", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn get_session(State(state): State<AppState>, ApiPath(id): ApiPath<i64>) -> Result<Json<Session>, ApiError> {
    let row = sessions::get(&state.db, id).await?.ok_or_else(|| ApiError::not_found("session", &id.to_string()))?;
    Ok(Json(row.to_api()))
}

/// Deletes a session (jobs only refer to sessions by id in their params).
#[utoipa::path(
    delete,
    path = "/sessions/{id}",
    tag = "sessions",
    operation_id = "delete_session",
    params(("id" = i64, Path, description = "Session id", minimum = 1, maximum = 9_223_372_036_854_775_807_i64)),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "Unknown session", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn delete_session(State(state): State<AppState>, ApiPath(id): ApiPath<i64>) -> Result<StatusCode, ApiError> {
    if sessions::delete(&state.db, id).await? {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::not_found("session", &id.to_string()))
    }
}

/// The frames of a session as the `json` upload document, every number
/// exactly as stored (markers not seen are `null`; poses are the 4×4 matrices
/// as uploaded).
#[utoipa::path(
    get,
    path = "/sessions/{id}/frames",
    tag = "sessions",
    operation_id = "get_session_frames",
    params(("id" = i64, Path, description = "Session id", minimum = 1, maximum = 9_223_372_036_854_775_807_i64)),
    responses(
        (status = 200, description = "The session in the `json` format", body = FramesDocument),
        (status = 404, description = "Unknown session", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn get_frames(State(state): State<AppState>, ApiPath(id): ApiPath<i64>) -> Result<Response, ApiError> {
    let (row, blob) =
        sessions::get_with_blob(&state.db, id).await?.ok_or_else(|| ApiError::not_found("session", &id.to_string()))?;
    let body = tokio::task::spawn_blocking(move || -> Result<Vec<u8>, ApiError> {
        let frames = frame_blob::decode(&blob)?;
        drop(blob);
        let doc = FramesOut { row: &row, frames: &frames };
        serde_json::to_vec(&doc).map_err(ApiError::internal)
    })
    .await
    .map_err(ApiError::internal)??;
    let mut response = body.into_response();
    response.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    Ok(response)
}

/// The `json` document of stored frames, serialised without building it.
struct FramesOut<'a> {
    row: &'a SessionRow,
    frames: &'a BlobFrames,
}

impl Serialize for FramesOut<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(None)?;
        match self.frames {
            BlobFrames::Markers(frames) => {
                map.serialize_entry("kind", "markers")?;
                if let Some(r) = self.row.frame_rate_hz {
                    map.serialize_entry("frame_rate_hz", &r)?;
                }
                map.serialize_entry("markers", &self.row.marker_ids)?;
                map.serialize_entry("frames", &MarkerFramesOut(frames))?;
            }
            BlobFrames::Poses { times, matrices } => {
                map.serialize_entry("kind", "poses")?;
                if let Some(r) = self.row.frame_rate_hz {
                    map.serialize_entry("frame_rate_hz", &r)?;
                }
                map.serialize_entry("frames", &PoseFramesOut { times, matrices })?;
            }
        }
        map.end()
    }
}

struct MarkerFramesOut<'a>(&'a MarkerFrames);

impl Serialize for MarkerFramesOut<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let frames = self.0;
        let mut seq = s.serialize_seq(Some(frames.len()))?;
        for j in 0..frames.len() {
            let (positions, seen) = frames.frame(j);
            let positions: Vec<Option<[f64; 3]>> =
                positions.iter().zip(seen).map(|(p, s)| s.then_some([p.x, p.y, p.z])).collect();
            seq.serialize_element(&Frame { t: frames.times[j], positions })?;
        }
        seq.end()
    }
}

#[derive(Serialize)]
struct Frame {
    t: f64,
    positions: Vec<Option<[f64; 3]>>,
}

struct PoseFramesOut<'a> {
    times: &'a [f64],
    matrices: &'a [[f64; 16]],
}

#[derive(Serialize)]
struct Pose<'a> {
    t: f64,
    matrix: [&'a [f64]; 4],
}

impl Serialize for PoseFramesOut<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut seq = s.serialize_seq(Some(self.times.len()))?;
        for (t, m) in self.times.iter().zip(self.matrices) {
            seq.serialize_element(&Pose { t: *t, matrix: [&m[0..4], &m[4..8], &m[8..12], &m[12..16]] })?;
        }
        seq.end()
    }
}
