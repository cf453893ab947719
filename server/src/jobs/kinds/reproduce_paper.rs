//! `reproduce_paper` (docs/method.md §7, docs/reproduction.md): params
//! `quick`? (false), `seed`? (0) → `trackerr_core::sim::reproduce`; result
//! `{"quick", "seed", "sizes", "claims": [{"id", "claim", "paper", "measured", "holds"}]}`.

use super::simulation::*;
use crate::jobs::budget::{self, Estimate};
use crate::jobs::registry::JobKind;
use crate::jobs::{Failure, JobContext};
use crate::services::Error;
use crate::store::Db;
use async_trait::async_trait;
use serde::{Deserialize, Serialize};

use trackerr_core::sim::reproduce;

core_result!(ReproducePaperResult, reproduce::Reproduction, "reproduce_paper");

/// Params of `reproduce_paper`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = ReproducePaperParams)]
pub struct ReproduceParams {
    /// Smaller sizes, for a quick check (default false).
    #[serde(default)]
    pub quick: bool,
    /// Seed (default 0).
    #[serde(default = "default_seed")]
    #[schema(format = "uint64", maximum = 18_446_744_073_709_551_615_u64)]
    pub seed: u64,
}

/// The kind `reproduce_paper`.
pub struct ReproducePaper;

#[async_trait]
impl JobKind for ReproducePaper {
    const NAME: &'static str = "reproduce_paper";
    const PARAMS_OPTIONAL: bool = true;
    type Params = ReproduceParams;
    type Output = Output;

    fn seed(p: &ReproduceParams) -> Option<u64> {
        Some(p.seed)
    }

    async fn estimate(p: &ReproduceParams, _db: &Db) -> Result<Option<Estimate>, Error> {
        Ok(Some(budget::reproduce(p.quick)))
    }

    /// Checks `reproduce_paper` params.
    async fn validate(p: ReproduceParams, _db: &Db) -> Result<ReproduceParams, Error> {
        Ok(p)
    }

    async fn run(ctx: &JobContext, p: ReproduceParams) -> Result<Output, Failure> {
        let result = ctx
            .compute(move |progress| {
                progress.stage("experiments", 0.0);
                let hook = progress.hook(0.0);
                reproduce::reproduce(p.quick, p.seed, Some(&hook)).map_err(|e| sim_failure(e, progress))
            })
            .await?;
        Ok(Output(result))
    }
}
