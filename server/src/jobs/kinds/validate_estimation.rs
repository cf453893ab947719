//! `validate_estimation` (docs/method.md §5): params `truth`,
//! `random_tool`, `systematic_tool`, `method`? (`paper`, default, or
//! `joint`), `seed` (0) → `trackerr_core::sim::validation`.

use super::common::{self};
use super::simulation::*;
use crate::jobs::budget::{self, Estimate};
use crate::jobs::registry::JobKind;
use crate::jobs::{Failure, JobContext};
use crate::services::Error;
use crate::store::Db;
use async_trait::async_trait;
use serde::{Deserialize, Serialize};

use trackerr_api::job::EstimationMethod;
use trackerr_api::model::ModelRef;
use trackerr_core::sim::validation;

core_result!(ValidateEstimationResult, validation::EstimationValidation, "validate_estimation");

/// Params of `validate_estimation`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = ValidateEstimationParams)]
pub struct EstimationParams {
    /// The true model, with a systematic and a random part.
    pub truth: ModelRef,
    /// Body with one shared normal (random part), with a tip and normals.
    pub random_tool: String,
    /// Body with varied normals (systematic part), with a tip and normals.
    pub systematic_tool: String,
    /// `paper` (the default) or `joint`.
    #[serde(default)]
    pub method: EstimationMethod,
    /// Seed (default 0).
    #[serde(default = "default_seed")]
    #[schema(format = "uint64", maximum = 18_446_744_073_709_551_615_u64)]
    pub seed: u64,
}

/// The kind `validate_estimation`.
pub struct ValidateEstimation;

#[async_trait]
impl JobKind for ValidateEstimation {
    const NAME: &'static str = "validate_estimation";
    type Params = EstimationParams;
    type Output = Output;

    fn seed(p: &EstimationParams) -> Option<u64> {
        Some(p.seed)
    }

    async fn estimate(p: &EstimationParams, _db: &Db) -> Result<Option<Estimate>, Error> {
        Ok(Some(budget::estimation(p.method)))
    }

    /// Checks `validate_estimation` params.
    async fn validate(p: EstimationParams, db: &Db) -> Result<EstimationParams, Error> {
        let (_, truth) = common::resolve_model(db, None, &p.truth, 0, "truth").await?;
        if truth.systematic.is_none() || truth.random.is_none() {
            return Err(Error::field("truth", "the true model needs a systematic and a random part"));
        }
        for (field, name) in [("random_tool", &p.random_tool), ("systematic_tool", &p.systematic_tool)] {
            let (_, tool) = common::tool(db, name).await?;
            if tool.tip.is_none() || !tool.has_normals() {
                return Err(Error::field(field, format!("tool {name:?} needs a tip and a normal on every marker")));
            }
        }
        Ok(p)
    }

    async fn run(ctx: &JobContext, p: EstimationParams) -> Result<Output, Failure> {
        ctx.progress.stage("loading", 0.0);
        let (_, truth) = common::resolve_model(&ctx.db, None, &p.truth, 0, "").await?;
        let (_, random_tool) = common::tool(&ctx.db, &p.random_tool).await?;
        let (_, systematic_tool) = common::tool(&ctx.db, &p.systematic_tool).await?;
        let result = ctx
            .compute(move |progress| {
                progress.stage("estimation", 0.02);
                let method = match p.method {
                    EstimationMethod::Paper => validation::Method::Paper,
                    EstimationMethod::Joint => validation::Method::Joint,
                };
                let options = validation::ValidationOptions { method, ..Default::default() };
                let hook = progress.hook(0.02);
                validation::validate_estimation(&truth, &random_tool, &systematic_tool, &options, p.seed, Some(&hook))
                    .map_err(|e| sim_failure(e, progress))
            })
            .await?;
        Ok(Output(result))
    }
}
