//! `reference_body` (docs/method.md §3.2): params `session` (markers), `tool`?
//! (nominal geometry, default the session's tool), `tolerance_mm`? (default
//! 1e-4), `max_iterations`? (default 20, at most 1000), `save_as`? (a new
//! tool name: the refined tool is stored under it). Result: the
//! `ReferenceBodyResult` (refined tool JSON, named `save_as` when given).

use super::common::{self};
use crate::jobs::registry::JobKind;
use crate::jobs::{Failure, JobContext};
use crate::services::Error;
use crate::store::{Db, StoreError};
use async_trait::async_trait;
use serde::{Deserialize, Serialize};
use trackerr_api::pivot::ReferenceBodyResult;
use trackerr_api::tracker::check_name;
use trackerr_core::reference_body::{
    DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE_MM, ReferenceBodyOptions, refine_reference_body,
};

/// Most averaging passes a job may ask for.
pub const MAX_ITERATIONS: usize = 1000;

/// Params of `reference_body`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = ReferenceBodyParams)]
pub struct Params {
    /// Marker session id.
    #[schema(minimum = 1)]
    pub session: i64,
    /// Nominal tool (default: the session's).
    #[serde(default)]
    pub tool: Option<String>,
    /// Stop when the largest per-marker change is below this, mm (default 1e-4).
    #[serde(default = "default_tolerance")]
    #[schema(exclusive_minimum = 0, maximum = 1000)]
    pub tolerance_mm: f64,
    /// Stop after this many passes (default 20).
    #[serde(default = "default_iterations")]
    #[schema(minimum = 1, maximum = 1000)]
    pub max_iterations: usize,
    /// Store the refined tool under this new name (409 when it is taken).
    #[serde(default)]
    #[schema(pattern = "^[A-Za-z0-9._-]{1,64}$")]
    pub save_as: Option<String>,
}

fn default_tolerance() -> f64 {
    DEFAULT_TOLERANCE_MM
}

fn default_iterations() -> usize {
    DEFAULT_MAX_ITERATIONS
}

/// Checks the params; 409 when `save_as` is taken.
async fn validate(mut p: Params, db: &Db) -> Result<Params, Error> {
    let session = common::session(db, p.session).await?;
    common::require_markers("session", &session)?;
    let tool_name = p.tool.clone().unwrap_or_else(|| session.tool.clone());
    let (_, tool) = common::tool(db, &tool_name).await?;
    common::check_marker_ids("tool", &session, &tool)?;
    common::positive_finite("tolerance_mm", p.tolerance_mm, 1000.0)?;
    common::bound("max_iterations", p.max_iterations as u64, 1, MAX_ITERATIONS as u64)?;
    if let Some(name) = &p.save_as {
        if let Some(e) = check_name("save_as", name) {
            return Err(Error::Validation(vec![e]));
        }
        if db.tool(name).await?.is_some() {
            return Err(Error::Conflict(format!("tool {name:?} already exists (save_as)")));
        }
    }
    p.tool = Some(tool_name);
    Ok(p)
}

/// Refines the body and stores it when asked.
async fn run(ctx: &JobContext, p: Params) -> Result<ReferenceBodyResult, Failure> {
    ctx.progress.stage("loading", 0.0);
    let session = common::load_session(&ctx.db, p.session).await?;
    let tool_name = p.tool.clone().unwrap_or_else(|| session.meta.tool.clone());
    let (spec, tool) = common::tool(&ctx.db, &tool_name).await?;
    let options = ReferenceBodyOptions { tolerance_mm: p.tolerance_mm, max_iterations: p.max_iterations };
    let mut result = ctx
        .compute(move |progress| {
            progress.check()?;
            progress.stage("averaging", 0.1);
            let frames = common::frames_for_tool(session.data, &tool)?;
            let body = refine_reference_body(&tool.positions(), &frames, options)
                .map_err(|e| Failure::failed("cannot refine the reference body", e.to_string()))?;
            Ok(ReferenceBodyResult::with_spec(&spec, &body))
        })
        .await?;
    if let Some(name) = &p.save_as {
        ctx.progress.stage("saving", 0.95);
        result.tool.name = name.clone();
        save(ctx, name, &result).await?;
    }
    Ok(result)
}

/// Stores the refined tool under `name`, once: a re-run of this job after an
/// interruption finds the tool it already stored.
async fn save(ctx: &JobContext, name: &str, result: &ReferenceBodyResult) -> Result<(), Failure> {
    if ctx.db.job_output(ctx.job_id, "tool").await?.as_deref() == Some(name) {
        return Ok(());
    }
    let json = serde_json::to_string(&result.tool).map_err(|e| Failure::failed("internal error", e.to_string()))?;
    match ctx.db.create_tool(name, &json).await {
        Ok(_) => {}
        // Stored by an interrupted run of this job just before it could record it.
        Err(StoreError::Conflict { .. }) if ctx.db.tool(name).await?.is_some_and(|t| t.json == json) => {}
        Err(StoreError::Conflict { .. } | StoreError::ReadOnly { .. }) => {
            return Err(Failure::failed("cannot save the tool", format!("tool {name:?} already exists")));
        }
        Err(e) => return Err(e.into()),
    }
    ctx.db.record_job_output(ctx.job_id, "tool", name).await?;
    Ok(())
}

/// The kind `reference_body`.
pub struct ReferenceBody;

#[async_trait]
impl JobKind for ReferenceBody {
    const NAME: &'static str = "reference_body";
    type Params = Params;
    type Output = ReferenceBodyResult;

    async fn validate(p: Params, db: &Db) -> Result<Params, Error> {
        validate(p, db).await
    }

    async fn run(ctx: &JobContext, p: Params) -> Result<ReferenceBodyResult, Failure> {
        run(ctx, p).await
    }
}
