//! Sessions (docs/api.md, "Sessions"): upload in any import format, read the
//! metadata and statistics, download the frames as the `json` document,
//! list a tracker's sessions, delete.
//!
//! An upload is checked in this order: query (400), tracker and tool (404,
//! before the body is read), format and its Content-Type (415), frame rate
//! and n3d `columns` (422), body size
//! (413, [`Config::upload_limit`](crate::config::Config::upload_limit) on
//! this route only), then hashed as it arrives (SHA-256, on the receiving
//! task), parsed and summarised on a blocking thread (400/422 naming the
//! field; 413 naming `frames` beyond
//! [`Config::max_upload_samples`](crate::config::Config::max_upload_samples))
//! and stored in one transaction: a refused upload leaves nothing behind.
//!
//! Memory (docs/reliability.md, "Memory"): the body is never held whole; it
//! is handed to the parser chunk by chunk as it arrives, at most
//! [`CHUNKS_AHEAD`](crate::import::stream::CHUNKS_AHEAD) chunks ahead (a
//! declared `Content-Length` is never trusted for sizing), and the frames of
//! `GET /sessions/{id}/frames` are streamed in chunks of about
//! [`FRAMES_CHUNK_BYTES`] encoded straight from the stored blob, so neither
//! grows with a client's claims or the JSON size.

use super::error::{ApiError, problem, problem_response};
use super::extract::{ApiPath, ApiQuery};
use super::{API_BASE, AppState};
use crate::import::stream::{BodySender, ChunkReader};
use crate::import::{self, Format, ImportError, ParsedSession};
use crate::store::StoreError;
use crate::store::frame_blob;
use crate::store::sessions::{NewSession, SessionRow};
use axum::Json;
use axum::body::Body;
use axum::extract::{DefaultBodyLimit, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures::StreamExt;
use serde::{Deserialize, Serialize};
use trackerr_api::problem::{FieldError, Problem};
use trackerr_api::session::SessionKind;
use trackerr_api::session::{FramesDocument, Session};
use trackerr_core::tool::Tool;
use utoipa::IntoParams;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// About how many bytes of JSON one chunk of a streamed frames answer holds.
pub const FRAMES_CHUNK_BYTES: usize = 64 << 10;
/// Chunks of a frames answer encoded ahead of the client.
const FRAMES_CHUNKS_AHEAD: usize = 4;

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
    /// `json`, `csv-long`, `csv-wide`, `csv-poses`, `c3d`, `n3d`, `ndi-csv`, `plus`, `optitrack` or
    /// `vicon`; default from the Content-Type (`application/json` → `json`; `text/csv` and
    /// `application/octet-stream` need it). The Content-Type must be the format's: `application/json`,
    /// `text/csv` (csv-*, ndi-csv, optitrack, vicon) or `application/octet-stream` (c3d, n3d, plus).
    #[param(value_type = Option<crate::import::Format>, inline)]
    pub format: Option<String>,
    /// Frame rate in Hz, overriding the one the file states (for `ndi-csv`, also the rate of its frame
    /// counter, which gives the times; 60 Hz by default).
    #[param(value_type = Option<f64>, exclusive_minimum = 0)]
    pub frame_rate_hz: Option<String>,
    /// `n3d` and `ndi-csv` only (their markers have no labels): the file's marker numbers (1-based,
    /// comma separated) of the tool's markers, in tool order, e.g. `1,2,3,4,5,6`; default: file marker
    /// k is tool marker k.
    #[param(pattern = "^[1-9][0-9]*(,[1-9][0-9]*)*$")]
    pub columns: Option<String>,
    /// `ndi-csv` only: which tool of a multi-tool file (the 422 lists the tools found).
    #[param(min_length = 1, max_length = 256)]
    pub ndi_tool: Option<String>,
    /// `plus` only: the transform to import, e.g. `StylusToTracker` (the 422 lists the names found).
    #[param(min_length = 1, max_length = 256, example = "StylusToTracker")]
    pub transform: Option<String>,
    /// `plus` only: take the transform relative to this one's tool, e.g. `Reference` gives
    /// `inv(ReferenceToTracker) · StylusToTracker` per frame.
    #[param(min_length = 1, max_length = 256, example = "Reference")]
    pub relative_to: Option<String>,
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

/// The Content-Type a body of `format` must be sent with (the request body
/// types of the OpenAPI document).
pub fn content_type_of(format: Format) -> &'static str {
    match format {
        Format::Json => "application/json",
        Format::CsvLong | Format::CsvWide | Format::CsvPoses | Format::NdiCsv | Format::Optitrack | Format::Vicon => {
            "text/csv"
        }
        // A PLUS sequence file is a text header followed by binary image data.
        Format::C3d | Format::N3d | Format::Plus => "application/octet-stream",
    }
}

/// The upload format from `format=` or the Content-Type (415 otherwise).
/// The Content-Type must be the one of the format ([`content_type_of`];
/// for `json` also `application/*+json`; parameters such as `charset` are
/// ignored): a `text/plain` or form body is refused with 415 naming
/// `Content-Type` whatever `format=` says, so that no cross-site "simple
/// request" can store a session.
fn resolve_format(format: Option<&str>, headers: &HeaderMap) -> Result<Format, UploadError> {
    let unsupported = |m: String| UploadError::field(StatusCode::UNSUPPORTED_MEDIA_TYPE, "format", m);
    let content_type = headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("");
    let media = super::extract::media_type(headers);
    if let Some(f) = format {
        let format = f.parse::<Format>().map_err(|e| unsupported(e.to_string()))?;
        let wanted = content_type_of(format);
        let ok = media == wanted || (format == Format::Json && super::extract::is_json_content_type(headers));
        if !ok {
            let got = if media.is_empty() { "no Content-Type".to_string() } else { format!("Content-Type {media:?}") };
            return Err(UploadError::field(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "Content-Type",
                format!("format={format} must be sent as Content-Type: {wanted}, got {got}"),
            ));
        }
        return Ok(format);
    }
    if let Some(f) = Format::from_content_type(content_type) {
        return Ok(f);
    }
    let needs = |media: &str| {
        let names: Vec<&str> =
            Format::ALL.into_iter().filter(|f| content_type_of(*f) == media).map(Format::as_str).collect();
        format!("{media} needs format= one of {}", names.join(", "))
    };
    Err(unsupported(match media.as_str() {
        "text/csv" | "application/octet-stream" => needs(&media),
        "" => "no Content-Type: send application/json, or give format=".to_string(),
        other => format!("unsupported Content-Type {other:?}: send application/json, or give format="),
    }))
}

/// Forwards the body to the parser chunk by chunk as it arrives (the sender
/// hashes each chunk on the way), at most
/// `limit` bytes (413 beyond, and the parser sees a body cut off). When the
/// parser has stopped early (its error is the answer), the rest is read and
/// dropped, so that the client receives the answer after sending.
async fn forward_body(body: Body, headers: &HeaderMap, limit: usize, mut tx: BodySender) -> Result<(), UploadError> {
    let too_large = || UploadError::field(StatusCode::PAYLOAD_TOO_LARGE, "body", format!("larger than {limit} bytes"));
    let declared = headers.get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()).and_then(|v| v.parse().ok());
    if declared.is_some_and(|n: usize| n > limit) {
        return Err(too_large());
    }
    let mut stream = body.into_data_stream();
    let (mut received, mut parsing) = (0usize, true);
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(|e| UploadError::field(StatusCode::BAD_REQUEST, "body", e.to_string()))?;
        received += chunk.len();
        if received > limit {
            return Err(too_large());
        }
        parsing = parsing && tx.send(chunk).await;
    }
    tx.end().await;
    Ok(())
}

/// Parses, summarises and encodes an upload as its body arrives (CPU
/// work, for a blocking thread). Memory: the parsed samples once (the marker
/// grid becomes the blob in place), never the body beside them for the CSV
/// layouts (docs/performance.md, "Session upload").
#[allow(clippy::too_many_arguments)]
fn prepare_upload(
    tracker: String,
    tool_name: String,
    format: Format,
    options: &import::Options,
    mut body: ChunkReader,
    tool: &Tool,
    limits: &import::Limits,
) -> Result<NewSession, UploadError> {
    let parsed = import::parse_reader(format, &mut body, Some(tool), options, limits)?;
    let sha256 = body.finish().map_err(|e| UploadError::field(StatusCode::BAD_REQUEST, "body", e.to_string()))?;
    let frame_rate_hz = options.frame_rate_hz.or(parsed.frame_rate_hz());
    // Frames without a pose report no error (NaN): the statistic is over those that do.
    let tracker_rms =
        trackerr_core::session_stats::stat(parsed.tracker_rms_mm().iter().copied().filter(|v| v.is_finite()));
    let unusable = |e: crate::services::sessions::StatsError| {
        UploadError::field(StatusCode::UNPROCESSABLE_ENTITY, "frames", e.to_string())
    };
    let new = |kind, frame_count, marker_count, seen_fraction, marker_ids, ignored_labels, stats, data| NewSession {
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
        data,
    };
    Ok(match parsed {
        ParsedSession::Markers { frames, marker_ids, ignored_labels, .. } => {
            let mut stats = crate::services::sessions::grid_stats(tool, &frames).map_err(unusable)?;
            stats.tracker_rms = tracker_rms.map(Into::into);
            let (frame_count, marker_count, seen) = (frames.len(), frames.n_markers(), frames.seen_fraction());
            let blob = frame_blob::encode_grid(frames);
            new(SessionKind::Markers, frame_count, marker_count, Some(seen), marker_ids, ignored_labels, stats, blob)
        }
        ParsedSession::Poses { frames, last_rows, .. } => {
            let mut stats =
                crate::services::sessions::pose_stats(tool, &frames.times, &frames.poses).map_err(unusable)?;
            stats.tracker_rms = tracker_rms.map(Into::into);
            let matrices = frames.poses.iter().zip(&last_rows).map(|(pose, last)| {
                let mut m = frame_blob::matrix_of(pose);
                m[12..].copy_from_slice(last);
                m
            });
            let blob = frame_blob::encode_poses(&frames.times, matrices);
            new(SessionKind::Poses, frames.times.len(), 0, None, Vec::new(), Vec::new(), stats, blob)
        }
    })
}

/// Uploads a session of `tracker` recorded with `tool` (docs/api.md, "Sessions").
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
        (status = 413, description = "Body over the upload limit (512 MiB by default; `body`), or more `frames × tool markers` samples than `--max-upload-samples` (16 million by default; `frames`)", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Unknown format (`format`), or a Content-Type that is not the format's (`Content-Type`: `application/json` for json, `text/csv` for the CSV layouts, `application/octet-stream` for c3d and n3d)", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Unusable: NaN/inf, ragged rows, unknown marker ids, frames whose numbers or times do not strictly increase, non-rotations, no usable frame, repeated n3d `columns`", body = Problem, content_type = "application/problem+json"),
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
    if !state.db.tracker_exists(&tracker).await? {
        return Err(ApiError::not_found("tracker", &tracker).into());
    }
    let (_, tool) = crate::services::tools::load(&state.db, &tool_name).await?;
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
    let only = |field: &str, given: bool, formats: &[Format]| {
        if given && !formats.contains(&format) {
            let names: Vec<&str> = formats.iter().map(|f| f.as_str()).collect();
            return Err(UploadError::field(
                StatusCode::UNPROCESSABLE_ENTITY,
                field,
                format!("{field}= applies to {} only", names.join(" and ")),
            ));
        }
        Ok(())
    };
    only("columns", columns.is_some(), &[Format::N3d, Format::NdiCsv])?;
    only("ndi_tool", params.ndi_tool.is_some(), &[Format::NdiCsv])?;
    only("transform", params.transform.is_some(), &[Format::Plus])?;
    only("relative_to", params.relative_to.is_some(), &[Format::Plus])?;
    let options = import::Options {
        columns,
        ndi_tool: params.ndi_tool.clone(),
        transform: params.transform.clone(),
        relative_to: params.relative_to.clone(),
        frame_rate_hz,
    };
    let limits = state.config.import_limits();
    let (tx, reader) = import::stream::channel();
    let parse = tokio::task::spawn_blocking(move || {
        prepare_upload(tracker, tool_name, format, &options, reader, &tool, &limits)
    });
    // On a refused body the parser sees the body cut off and ends; its result is not needed.
    forward_body(body, &headers, state.config.upload_limit, tx).await?;
    let new = parse.await.map_err(ApiError::internal)??;
    let id = state.db.insert_session(new).await?;
    let row = state.db.session(id).await?.ok_or_else(|| ApiError::not_found("session", &id.to_string()))?;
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
    if !state.db.tracker_exists(&tracker).await? {
        return Err(ApiError::not_found("tracker", &tracker));
    }
    let rows = state.db.sessions_of(&tracker).await?;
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
    let row = state.db.session(id).await?.ok_or_else(|| ApiError::not_found("session", &id.to_string()))?;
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
    if state.db.delete_session(id).await? {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::not_found("session", &id.to_string()))
    }
}

/// The frames of a session as the `json` upload document, every number
/// exactly as stored (markers not seen are `null`; poses are the 4×4 matrices
/// as uploaded). The document is streamed in chunks encoded from the stored
/// frames as the client reads, so memory does not grow with its size.
#[utoipa::path(
    get,
    path = "/sessions/{id}/frames",
    tag = "sessions",
    operation_id = "get_session_frames",
    params(("id" = i64, Path, description = "Session id", minimum = 1, maximum = 9_223_372_036_854_775_807_i64)),
    responses(
        (status = 200, description = "The session in the `json` format (streamed)", body = FramesDocument),
        (status = 404, description = "Unknown session", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn get_frames(State(state): State<AppState>, ApiPath(id): ApiPath<i64>) -> Result<Response, ApiError> {
    let (row, blob) =
        state.db.session_with_blob(id).await?.ok_or_else(|| ApiError::not_found("session", &id.to_string()))?;
    // Checked before the answer starts, so that a damaged blob is a 500 problem, not a cut stream.
    frame_blob::check(&blob)?;
    let (tx, rx) = tokio::sync::mpsc::channel::<Vec<u8>>(FRAMES_CHUNKS_AHEAD);
    tokio::task::spawn_blocking(move || {
        let Ok(frames) = frame_blob::check(&blob) else { return };
        let mut encoder = FramesJson::new(&row, frames);
        while let Some(chunk) = encoder.next_chunk() {
            // The client went away: stop encoding.
            if tx.blocking_send(chunk).is_err() {
                return;
            }
        }
    });
    let stream = tokio_stream::wrappers::ReceiverStream::new(rx).map(Ok::<_, std::convert::Infallible>);
    let mut response = Body::from_stream(stream).into_response();
    response.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    Ok(response)
}

/// Encodes the `json` document of stored frames chunk by chunk, byte for
/// byte what serialising the whole document with serde_json gives.
struct FramesJson<'a> {
    row: &'a SessionRow,
    frames: frame_blob::Checked<'a>,
    /// The next frame to encode; `None` before the head is written.
    next: Option<usize>,
    /// Seen positions consumed so far (marker frames).
    seen_so_far: usize,
    positions: Vec<Option<[f64; 3]>>,
    done: bool,
}

impl<'a> FramesJson<'a> {
    fn new(row: &'a SessionRow, frames: frame_blob::Checked<'a>) -> Self {
        Self { row, frames, next: None, seen_so_far: 0, positions: Vec::new(), done: false }
    }

    /// The document head up to the opening `[` of `frames`.
    fn head(&self, out: &mut Vec<u8>) -> serde_json::Result<()> {
        out.extend_from_slice(if self.frames.poses { br#"{"kind":"poses""# } else { br#"{"kind":"markers""# });
        if let Some(r) = self.row.frame_rate_hz {
            out.extend_from_slice(br#","frame_rate_hz":"#);
            serde_json::to_writer(&mut *out, &r)?;
        }
        if !self.frames.poses {
            out.extend_from_slice(br#","markers":"#);
            serde_json::to_writer(&mut *out, &self.row.marker_ids)?;
        }
        out.extend_from_slice(br#","frames":["#);
        Ok(())
    }

    /// Frame `j`, preceded by a comma unless it is the first.
    fn frame(&mut self, j: usize, out: &mut Vec<u8>) -> serde_json::Result<()> {
        if j > 0 {
            out.push(b',');
        }
        let f = &self.frames;
        let t = f.time(j);
        if f.poses {
            let m = f.matrix(j);
            return serde_json::to_writer(&mut *out, &Pose { t, matrix: [&m[0..4], &m[4..8], &m[8..12], &m[12..16]] });
        }
        self.positions.clear();
        for i in 0..f.markers {
            let p = f.seen(j * f.markers + i).then(|| {
                self.seen_so_far += 1;
                f.position(self.seen_so_far - 1)
            });
            self.positions.push(p);
        }
        serde_json::to_writer(&mut *out, &Frame { t, positions: &self.positions })
    }

    /// The next chunk of about [`FRAMES_CHUNK_BYTES`], `None` after the last.
    fn next_chunk(&mut self) -> Option<Vec<u8>> {
        if self.done {
            return None;
        }
        let mut out = Vec::with_capacity(FRAMES_CHUNK_BYTES + 4096);
        let mut j = match self.next {
            Some(j) => j,
            None => {
                // Writing to a Vec fails only on a non-finite number, which no stored frame holds.
                self.head(&mut out).ok()?;
                0
            }
        };
        while j < self.frames.frames && out.len() < FRAMES_CHUNK_BYTES {
            if let Err(e) = self.frame(j, &mut out) {
                tracing::error!("session frames: cannot encode frame {j}: {e}");
                self.done = true;
                return None;
            }
            j += 1;
        }
        self.next = Some(j);
        if j == self.frames.frames {
            out.extend_from_slice(b"]}");
            self.done = true;
        }
        Some(out)
    }
}

#[derive(Serialize)]
struct Frame<'a> {
    t: f64,
    positions: &'a [Option<[f64; 3]>],
}

#[derive(Serialize)]
struct Pose<'a> {
    t: f64,
    matrix: [&'a [f64]; 4],
}
