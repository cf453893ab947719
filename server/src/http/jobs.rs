//! `/api/v1/jobs` (docs/api.md, "Jobs"): submit (params checked before queuing),
//! read, list, follow (server-sent events), cancel, and fetch the result.

use super::auth::Caller;
use super::error::{ApiError, problem, problem_response};
use super::extract::{ApiJson, ApiPath, ApiQuery};
use super::tools::JsonText;
use super::{API_BASE, AppState};
use crate::jobs::{budget, registry};
use crate::store::{jobs::CancelOutcome, jobs::Caps, jobs::Inserted};
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::Deserialize;
use std::borrow::Cow;
use std::convert::Infallible;
use std::time::Duration;
use tokio_stream::wrappers::ReceiverStream;
use trackerr_api::job::{Job, JobList, JobProgress, JobStatus, NewJob};
use trackerr_api::problem::Problem;
use utoipa::openapi::schema::{AnyOfBuilder, ObjectBuilder, OneOfBuilder, Type};
use utoipa::openapi::{Ref, RefOr, Schema};
use utoipa::{IntoParams, PartialSchema, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// How often an event stream reads its job when nothing woke it: changes
/// made in this process wake it at once ([`crate::store::JobQueue::changes`]),
/// those of other instances (PostgreSQL) are seen by this poll.
const EVENT_POLL: Duration = Duration::from_millis(200);
/// Default and largest page of `GET /jobs`.
const LIST_DEFAULT: i64 = 100;
const LIST_MAX: i64 = 1000;
/// The `Retry-After` of a 429 for a full queue, seconds: about the time a
/// small job takes, after which a slot may be free.
pub const QUEUE_FULL_RETRY_AFTER_SECS: u64 = 30;

/// The routes of this module, relative to `/api/v1`.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_job, list_jobs))
        .routes(routes!(get_job))
        .routes(routes!(job_events))
        .routes(routes!(cancel_job))
        .routes(routes!(job_result))
}

async fn load(state: &AppState, id: i64) -> Result<Job, ApiError> {
    let row = state.db.job(id).await?.ok_or_else(|| ApiError::not_found("job", &id.to_string()))?;
    Ok(row.to_api()?)
}

/// Submits a job. The params are checked first (400 wrong types or unknown
/// fields, 404 unknown session/tool/tracker/model, 422 unusable, beyond the
/// bounds, or estimated above the compute budget, naming the params that
/// drive the cost); the stored params have every default filled in (e.g.
/// `seed`: 0). 429 with `Retry-After` when the caller (its token; all
/// anonymous callers of an open server together) or the server already has
/// as many queued and running jobs as allowed (docs/reliability.md, "Job queue bounds").
#[utoipa::path(
    post,
    path = "/jobs",
    tag = "jobs",
    operation_id = "create_job",
    request_body = NewJobDoc,
    responses(
        (status = 202, description = "Queued; the body is the job", body = Job,
            headers(("Location" = String, description = "URL of the job"))),
        (status = 400, description = "The body or the params do not parse", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "A named session, tool, tracker or model does not exist", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "A name to create is taken (`save_as`)", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Unknown kind, params that cannot run, or a job estimated above the compute budget", body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "Too many queued and running jobs (of this caller or of the server)", body = Problem, content_type = "application/problem+json",
            headers(("Retry-After" = u64, description = "Seconds after which to try again"))),
    )
)]
async fn create_job(
    State(state): State<AppState>,
    caller: Option<Extension<Caller>>,
    ApiJson(body): ApiJson<NewJob>,
) -> Result<Response, ApiError> {
    let checked = registry::validate(&body.kind, body.params, &state.db).await?;
    let kind = registry::kind(&body.kind).ok_or_else(|| ApiError::internal("a validated kind is registered"))?;
    if let Some(estimate) = kind.estimate(&checked.params, &state.db).await? {
        budget::check(&estimate, state.config.max_job_seconds)?;
    }
    let seed = checked.seed.map(|s| s as i64);
    let key = caller.map_or_else(|| super::auth::ANONYMOUS.to_string(), |Extension(c)| c.key());
    let caps = Caps { per_caller: cap(state.config.max_jobs_per_caller), total: cap(state.config.max_jobs) };
    let row = match state.db.submit(&body.kind, &checked.params, seed, &key, caps).await? {
        Inserted::Queued(row) => row,
        Inserted::CallerFull { active } => {
            return Ok(queue_full(format!(
                "you already have {active} queued or running jobs, the most this server allows per caller \
                 (--max-jobs-per-caller {}); wait for one to finish or cancel one",
                state.config.max_jobs_per_caller
            )));
        }
        Inserted::ServerFull { active } => {
            return Ok(queue_full(format!(
                "the server already has {active} queued or running jobs, the most it allows (--max-jobs {}); \
                 try again later",
                state.config.max_jobs
            )));
        }
    };
    let job = row.to_api()?;
    let location = format!("{API_BASE}/jobs/{}", job.id);
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, location)], Json(job)).into_response())
}

fn cap(limit: usize) -> i64 {
    i64::try_from(limit).unwrap_or(i64::MAX)
}

/// 429 problem+json with `Retry-After`.
fn queue_full(detail: String) -> Response {
    let response = problem_response(&problem(StatusCode::TOO_MANY_REQUESTS, detail, vec![]));
    super::error::with_retry_after(response, QUEUE_FULL_RETRY_AFTER_SECS)
}

/// Filters of `GET /jobs`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
struct ListQuery {
    /// Only jobs with this status (`queued`, `running`, `succeeded`, `failed`, `cancelled`; empty: any).
    #[param(schema_with = status_filter)]
    status: Option<String>,
    /// Only jobs of this kind (empty: any).
    #[param(schema_with = kind_filter)]
    kind: Option<String>,
    /// At most this many (default 100, at most 1000), newest first.
    #[param(minimum = 1, maximum = 1000)]
    limit: Option<i64>,
}

/// A string schema of `values` or the empty string.
fn enum_or_empty<'a>(values: impl IntoIterator<Item = &'a str>) -> ObjectBuilder {
    let values: Vec<&str> = values.into_iter().chain([""]).collect();
    ObjectBuilder::new().schema_type(Type::String).enum_values(Some(values))
}

fn status_filter() -> ObjectBuilder {
    enum_or_empty(JobStatus::ALL.map(JobStatus::as_str))
}

fn kind_filter() -> ObjectBuilder {
    enum_or_empty(registry::names())
}

/// Lists jobs, newest first.
#[utoipa::path(
    get,
    path = "/jobs",
    tag = "jobs",
    operation_id = "list_jobs",
    params(ListQuery),
    responses(
        (status = 200, description = "Matching jobs", body = JobList),
        (status = 400, description = "Unknown status or kind, or a bad limit", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn list_jobs(State(state): State<AppState>, ApiQuery(q): ApiQuery<ListQuery>) -> Result<Json<JobList>, ApiError> {
    let status = q
        .status
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<JobStatus>())
        .transpose()
        .map_err(|e| ApiError::malformed("status", e.to_string()))?;
    let kind = q.kind.filter(|k| !k.is_empty());
    if let Some(k) = &kind
        && registry::kind(k).is_none()
    {
        let known = registry::names().join(", ");
        return Err(ApiError::malformed("kind", format!("unknown job kind {k:?}; known: {known}")));
    }
    let limit = q.limit.unwrap_or(LIST_DEFAULT);
    if !(1..=LIST_MAX).contains(&limit) {
        return Err(ApiError::malformed("limit", format!("must be between 1 and {LIST_MAX}, got {limit}")));
    }
    let rows = state.db.jobs(status, kind.as_deref(), limit).await?;
    let jobs = rows.iter().map(|r| r.to_api()).collect::<Result<Vec<_>, _>>()?;
    Ok(Json(JobList { jobs }))
}

/// Reads one job.
#[utoipa::path(
    get,
    path = "/jobs/{id}",
    tag = "jobs",
    operation_id = "get_job",
    params(("id" = i64, Path, description = "Job id", minimum = 1, maximum = 9_223_372_036_854_775_807_i64)),
    responses(
        (status = 200, description = "The job", body = Job),
        (status = 404, description = "Unknown job", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn get_job(State(state): State<AppState>, ApiPath(id): ApiPath<i64>) -> Result<Json<Job>, ApiError> {
    Ok(Json(load(&state, id).await?))
}

/// Follows a job as server-sent events: `progress` events
/// (`{"progress", "stage"}`) whenever either changes, then one `status` event
/// whose data is the whole job in its final state, then the stream closes.
/// For a finished job: one `progress` and the `status` event at once.
/// The stream ends early, without a `status` event, once the token that
/// opened it is revoked (within `auth::CACHE_TTL` plus one poll) or, on an
/// open server, once a first token exists.
#[utoipa::path(
    get,
    path = "/jobs/{id}/events",
    tag = "jobs",
    operation_id = "job_events",
    params(("id" = i64, Path, description = "Job id", minimum = 1, maximum = 9_223_372_036_854_775_807_i64)),
    responses(
        (status = 200, description = "`text/event-stream`: `progress` events, then a final `status` event", content_type = "text/event-stream", body = JobEventDoc),
        (status = 404, description = "Unknown job", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn job_events(
    State(state): State<AppState>,
    caller: Option<Extension<Caller>>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Response, ApiError> {
    // Subscribed before the first read, so that no change after it is missed.
    let mut changes = state.db.changes();
    let first = load(&state, id).await?;
    let caller = caller.map(|Extension(c)| c);
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Event, Infallible>>(16);
    let db = state.db.clone();
    let mut shutdown = state.shutdown.clone();
    tokio::spawn(async move {
        let mut job = first;
        let mut last: Option<(f64, Option<String>)> = None;
        loop {
            let now = (job.progress, job.stage.clone());
            if last.as_ref() != Some(&now) {
                let data = JobProgress { progress: job.progress, stage: job.stage.clone() };
                let event = Event::default().event("progress").json_data(&data).unwrap_or_default();
                if tx.send(Ok(event)).await.is_err() {
                    return;
                }
                last = Some(now);
            }
            if job.status.is_final() {
                let event = Event::default().event("status").json_data(&job).unwrap_or_default();
                let _ = tx.send(Ok(event)).await;
                return;
            }
            tokio::select! {
                () = tokio::time::sleep(EVENT_POLL) => {}
                () = changed(&mut changes, id) => {}
                () = tx.closed() => return,
                _ = shutdown.wait_for(|s| *s) => return,
            }
            if let Some(caller) = &caller
                && !caller.still_allowed().await
            {
                tracing::info!(job = id, "event stream ended: its token is no longer valid");
                return;
            }
            match db.job(id).await.map(|r| r.map(|r| r.to_api())) {
                Ok(Some(Ok(next))) => job = next,
                Ok(_) => return,
                Err(e) => {
                    tracing::warn!(job = id, error = %e, "event stream cannot read the job");
                    return;
                }
            }
        }
    });
    Ok(Sse::new(ReceiverStream::new(rx)).keep_alive(KeepAlive::default()).into_response())
}

/// Cancels a job: a queued job is cancelled at once; a running one is asked
/// to stop (it becomes `cancelled` within about a second); a finished job is
/// left as it is. Answers the job as it is now.
#[utoipa::path(
    post,
    path = "/jobs/{id}/cancel",
    tag = "jobs",
    operation_id = "cancel_job",
    params(("id" = i64, Path, description = "Job id", minimum = 1, maximum = 9_223_372_036_854_775_807_i64)),
    responses(
        (status = 200, description = "The job after the request", body = Job),
        (status = 404, description = "Unknown job", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn cancel_job(State(state): State<AppState>, ApiPath(id): ApiPath<i64>) -> Result<Json<Job>, ApiError> {
    match state.db.cancel(id).await? {
        CancelOutcome::NotFound => Err(ApiError::not_found("job", &id.to_string())),
        CancelOutcome::Job(row) => {
            state.db.notify_changed(id);
            Ok(Json(row.to_api()?))
        }
    }
}

/// Returns once this process changed job `id` (or lagged behind the
/// changes, which may include it); never when no change can come any more,
/// so that the stream's poll takes over.
async fn changed(changes: &mut tokio::sync::broadcast::Receiver<i64>, id: i64) {
    use tokio::sync::broadcast::error::RecvError;
    loop {
        match changes.recv().await {
            Ok(changed) if changed == id => return,
            Ok(_) => {}
            Err(RecvError::Lagged(_)) => return,
            Err(RecvError::Closed) => std::future::pending().await,
        }
    }
}

/// The result of a succeeded job (its JSON exactly as stored); 409 for a job
/// that has not succeeded.
#[utoipa::path(
    get,
    path = "/jobs/{id}/result",
    tag = "jobs",
    operation_id = "job_result",
    params(("id" = i64, Path, description = "Job id", minimum = 1, maximum = 9_223_372_036_854_775_807_i64)),
    responses(
        (status = 200, description = "The result; its shape depends on the kind (docs/api.md, \"Jobs\")", body = JobResultDoc),
        (status = 404, description = "Unknown job", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The job has not succeeded", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn job_result(State(state): State<AppState>, ApiPath(id): ApiPath<i64>) -> Result<JsonText, ApiError> {
    let row = state.db.job(id).await?.ok_or_else(|| ApiError::not_found("job", &id.to_string()))?;
    let status = row.status()?;
    match (status, row.result) {
        (JobStatus::Succeeded, Some(result)) => Ok(JsonText(result)),
        (JobStatus::Failed, _) => Err(ApiError::Conflict(format!("job {id} failed; it has no result"))),
        (status, _) => Err(ApiError::Conflict(format!("job {id} is {status}; its result is not available"))),
    }
}

/// The schema of a `POST /jobs` body ([`NewJob`]): one alternative per
/// registered kind, each with the schema of its `params`.
struct NewJobDoc;

impl PartialSchema for NewJobDoc {
    fn schema() -> RefOr<Schema> {
        let mut one_of = OneOfBuilder::new().description(Some(
            "Body of `POST /api/v1/jobs`: `kind` and its `params` (docs/api.md, \"Jobs\"); `params` defaults to `{}`.",
        ));
        for kind in registry::REGISTRY {
            let mut branch = ObjectBuilder::new()
                .title(Some(kind.name()))
                .property("kind", ObjectBuilder::new().schema_type(Type::String).enum_values(Some([kind.name()])))
                .required("kind")
                .property("params", Ref::from_schema_name(kind.params_schema().0))
                .additional_properties(Some(utoipa::openapi::schema::AdditionalProperties::<Schema>::FreeForm(false)));
            if !kind.params_optional() {
                branch = branch.required("params");
            }
            one_of = one_of.item(branch);
        }
        one_of.into()
    }
}

impl ToSchema for NewJobDoc {
    fn name() -> Cow<'static, str> {
        Cow::Borrowed("NewJob")
    }

    fn schemas(schemas: &mut Vec<(String, RefOr<Schema>)>) {
        for kind in registry::REGISTRY {
            kind.schemas(schemas);
        }
        schemas.push((JobProgress::name().into_owned(), JobProgress::schema()));
        schemas.push((Job::name().into_owned(), Job::schema()));
    }
}

/// The schema of `GET /jobs/{id}/result`: the result of one of the
/// registered kinds (the job's `kind` says which).
struct JobResultDoc;

impl PartialSchema for JobResultDoc {
    fn schema() -> RefOr<Schema> {
        let mut any_of = AnyOfBuilder::new()
            .description(Some("The result of a succeeded job; the job's `kind` says which alternative it is."));
        for kind in registry::REGISTRY {
            any_of = any_of.item(Ref::from_schema_name(kind.output_schema().0));
        }
        any_of.into()
    }
}

impl ToSchema for JobResultDoc {
    fn name() -> Cow<'static, str> {
        Cow::Borrowed("JobResult")
    }

    fn schemas(schemas: &mut Vec<(String, RefOr<Schema>)>) {
        for kind in registry::REGISTRY {
            kind.schemas(schemas);
        }
    }
}

/// One server-sent event of `GET /jobs/{id}/events`: `progress` with a
/// [`JobProgress`], or the final `status` with the whole [`Job`], each as JSON
/// in `data`.
struct JobEventDoc;

impl PartialSchema for JobEventDoc {
    fn schema() -> RefOr<Schema> {
        let event = |name: &str, data: &str, description: &str| {
            ObjectBuilder::new()
                .description(Some(description))
                .property("event", ObjectBuilder::new().schema_type(Type::String).enum_values(Some([name])))
                .required("event")
                .property(
                    "data",
                    ObjectBuilder::new()
                        .schema_type(Type::String)
                        .content_media_type("application/json")
                        .content_schema(Some(Ref::from_schema_name(data))),
                )
                .required("data")
        };
        OneOfBuilder::new()
            .description(Some("A server-sent event: `event` and its JSON `data`."))
            .item(event("progress", "JobProgress", "Progress changed: `{\"progress\", \"stage\"}`."))
            .item(event("status", "Job", "The job in its final state; the stream ends after it."))
            .into()
    }
}

impl ToSchema for JobEventDoc {
    fn name() -> Cow<'static, str> {
        Cow::Borrowed("JobEvent")
    }

    fn schemas(schemas: &mut Vec<(String, RefOr<Schema>)>) {
        schemas.push((JobProgress::name().into_owned(), JobProgress::schema()));
    }
}

#[cfg(test)]
mod tests {
    use super::changed;
    use futures::FutureExt;

    /// An event stream wakes for a change of its own job or after lagging,
    /// not for another job's, and waits for its poll once no change can come.
    #[tokio::test]
    async fn a_stream_wakes_for_its_own_job_only() {
        let (tx, mut rx) = tokio::sync::broadcast::channel(2);
        tx.send(8).unwrap();
        assert!(changed(&mut rx, 7).now_or_never().is_none(), "another job's change");
        tx.send(8).unwrap();
        tx.send(7).unwrap();
        assert!(changed(&mut rx, 7).now_or_never().is_some(), "its own change, after another's");
        for _ in 0..3 {
            tx.send(9).unwrap();
        }
        assert!(changed(&mut rx, 7).now_or_never().is_some(), "lagged: may have missed its own");
        drop(tx);
        assert!(changed(&mut rx, 7).now_or_never().is_none(), "closed: the poll takes over");
    }
}
