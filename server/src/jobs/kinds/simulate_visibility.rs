//! `simulate_visibility` (docs/method.md §7, the paper's E_cal curves):
//! params `session` (markers), `tool`? (default the session's), `models`
//! [refs], `correction_model`?, `repeats` (1, at most 1000), `seed` (0) →
//! `trackerr_core::sim::visibility`.

use super::common::{self};
use super::simulation::*;
use crate::jobs::budget::{self, Estimate};
use crate::jobs::registry::JobKind;
use crate::jobs::{Failure, JobContext};
use crate::services::Error;
use crate::store::Db;
use async_trait::async_trait;
use serde::{Deserialize, Serialize};

use trackerr_api::model::ModelRef;
use trackerr_core::sim::visibility;

core_result!(SimulateVisibilityResult, visibility::VisibilityResult, "simulate_visibility");

/// Params of `simulate_visibility`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = SimulateVisibilityParams)]
pub struct VisibilityParams {
    /// A marker session (e.g. a synthesized composite session).
    #[schema(minimum = 1)]
    pub session: i64,
    /// Tool (default: the session's), with a tip and a normal on every marker.
    #[serde(default)]
    pub tool: Option<String>,
    /// Models whose simulated E_cal curves are compared, 1 to 32, labels distinct.
    #[schema(min_items = 1, max_items = 32)]
    pub models: Vec<ModelRef>,
    /// Model used to correct the measured markers (with a systematic part).
    #[serde(default)]
    pub correction_model: Option<ModelRef>,
    /// Simulated repeats averaged per curve (default 1).
    #[serde(default = "default_visibility_repeats")]
    #[schema(minimum = 1, maximum = 1000)]
    pub repeats: u64,
    /// Seed (default 0).
    #[serde(default = "default_seed")]
    #[schema(format = "uint64", maximum = 18_446_744_073_709_551_615_u64)]
    pub seed: u64,
}

fn default_visibility_repeats() -> u64 {
    1
}

/// Most repeats of a visibility simulation.
pub const MAX_VISIBILITY_REPEATS: u64 = 1000;

/// The kind `simulate_visibility`.
pub struct SimulateVisibility;

#[async_trait]
impl JobKind for SimulateVisibility {
    const NAME: &'static str = "simulate_visibility";
    type Params = VisibilityParams;
    type Output = Output;

    fn seed(p: &VisibilityParams) -> Option<u64> {
        Some(p.seed)
    }

    async fn estimate(p: &VisibilityParams, db: &Db) -> Result<Option<Estimate>, Error> {
        Ok(Some(budget::visibility(
            p.repeats,
            p.models.len() as u64,
            common::session(db, p.session).await?.frame_count as u64,
        )))
    }

    /// Checks `simulate_visibility` params.
    async fn validate(mut p: VisibilityParams, db: &Db) -> Result<VisibilityParams, Error> {
        let session = common::session(db, p.session).await?;
        common::require_markers("session", &session)?;
        let tool_name = p.tool.clone().unwrap_or_else(|| session.tool.clone());
        let (_, tool) = common::tool(db, &tool_name).await?;
        common::check_marker_ids("tool", &session, &tool)?;
        if tool.tip.is_none() || !tool.has_normals() {
            return Err(Error::field("tool", format!("tool {tool_name:?} needs a tip and a normal on every marker")));
        }
        check_models(db, &p.models, "models").await?;
        if let Some(r) = &p.correction_model {
            let (_, m) = common::resolve_model(db, Some(&session.tracker), r, 0, "correction_model").await?;
            if m.systematic.is_none() {
                return Err(Error::field("correction_model", "the model has no systematic part to correct with"));
            }
        }
        common::bound("repeats", p.repeats, 1, MAX_VISIBILITY_REPEATS)?;
        p.tool = Some(tool_name);
        Ok(p)
    }

    async fn run(ctx: &JobContext, p: VisibilityParams) -> Result<Output, Failure> {
        ctx.progress.stage("loading", 0.0);
        let session = common::load_session(&ctx.db, p.session).await?;
        let tool_name = p.tool.clone().unwrap_or_else(|| session.meta.tool.clone());
        let (_, tool) = common::tool(&ctx.db, &tool_name).await?;
        let models = load_models(&ctx.db, &p.models).await?;
        let correction = match &p.correction_model {
            Some(r) => Some(common::resolve_model(&ctx.db, Some(&session.meta.tracker), r, 0, "").await?.1),
            None => None,
        };
        let result = ctx
            .compute(move |progress| {
                progress.stage("simulation", 0.05);
                let frames = common::frames_for_tool(session.data, &tool)?;
                let curves: Vec<visibility::VisibilityModel> =
                    models.iter().map(|(label, m)| visibility::VisibilityModel::from_model(label.clone(), m)).collect();
                let options = visibility::VisibilityOptions { repeats: p.repeats as usize };
                let hook = progress.hook(0.05);
                let systematic = correction.as_ref().and_then(|m| m.systematic.as_ref());
                visibility::simulate_visibility(&tool, &frames, &curves, systematic, &options, p.seed, Some(&hook))
                    .map_err(|e| sim_failure(e, progress))
            })
            .await?;
        Ok(Output(result))
    }
}
