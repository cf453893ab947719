//! `simulate_laparoscope` (docs/method.md §7, the paper's laparoscope
//! collars): params `collars` [tool names], `models` [refs], `poses` (6000),
//! `obscured` (default 0..6), `distances_mm`?, `seed` (0) →
//! `trackerr_core::sim::laparoscope`; result `{"rows", "distance_sweep"?}`.

use super::common::{self, MAX_POSES};
use super::simulation::*;
use crate::jobs::budget::{self, Estimate};
use crate::jobs::registry::JobKind;
use crate::jobs::{Failure, JobContext};
use crate::services::Error;
use crate::store::Db;
use async_trait::async_trait;
use serde::{Deserialize, Serialize};

use trackerr_api::job::check_distances_mm;
use trackerr_api::model::ModelRef;
use trackerr_core::sim::laparoscope;
use trackerr_core::synth::{LAPAROSCOPE_POSES, laparoscope_poses};

core_result!(SimulateLaparoscopeResult, laparoscope::LaparoscopeResult, "simulate_laparoscope");

/// Params of `simulate_laparoscope`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = SimulateLaparoscopeParams)]
pub struct LaparoscopeParams {
    /// Collar tools (1 to 16), every marker with a normal.
    #[schema(min_items = 1, max_items = 16)]
    pub collars: Vec<String>,
    /// Models compared, 1 to 32, labels distinct.
    #[schema(min_items = 1, max_items = 32)]
    pub models: Vec<ModelRef>,
    /// Number of random poses (default 6000).
    #[serde(default = "default_lap_poses")]
    #[schema(minimum = 1, maximum = 1_000_000)]
    pub poses: u64,
    /// Numbers of IREDs obscured (default 0 to 6), each leaving at least 3 of every collar.
    #[serde(default = "default_obscured")]
    pub obscured: Vec<usize>,
    /// Target distances along the scope for the distance sweep, mm: 1 to 1000 numbers, each within ±1e4 mm.
    #[serde(default)]
    #[schema(min_items = 1, max_items = 1000)]
    pub distances_mm: Option<Vec<f64>>,
    /// Seed (default 0).
    #[serde(default = "default_seed")]
    #[schema(format = "uint64", maximum = 18_446_744_073_709_551_615_u64)]
    pub seed: u64,
}

fn default_lap_poses() -> u64 {
    LAPAROSCOPE_POSES as u64
}

fn default_obscured() -> Vec<usize> {
    (0..=6).collect()
}

/// The kind `simulate_laparoscope`.
pub struct SimulateLaparoscope;

#[async_trait]
impl JobKind for SimulateLaparoscope {
    const NAME: &'static str = "simulate_laparoscope";
    type Params = LaparoscopeParams;
    type Output = Output;

    fn seed(p: &LaparoscopeParams) -> Option<u64> {
        Some(p.seed)
    }

    async fn estimate(p: &LaparoscopeParams, _db: &Db) -> Result<Option<Estimate>, Error> {
        Ok(Some(budget::laparoscope(
            p.poses,
            p.collars.len() as u64,
            p.models.len() as u64,
            p.obscured.len() as u64,
            p.distances_mm.as_ref().map_or(0, Vec::len) as u64,
        )))
    }

    /// Checks `simulate_laparoscope` params.
    async fn validate(p: LaparoscopeParams, db: &Db) -> Result<LaparoscopeParams, Error> {
        if p.collars.is_empty() || p.collars.len() > MAX_COLLARS {
            return Err(Error::field("collars", format!("must list 1 to {MAX_COLLARS} tools")));
        }
        let mut fewest = usize::MAX;
        for (i, name) in p.collars.iter().enumerate() {
            let (_, tool) = common::tool(db, name).await?;
            if !tool.has_normals() {
                return Err(Error::field(
                    format!("collars[{i}]"),
                    format!("tool {name:?} has markers without normals"),
                ));
            }
            fewest = fewest.min(tool.markers.len());
        }
        check_models(db, &p.models, "models").await?;
        common::bound("poses", p.poses, 1, MAX_POSES)?;
        if p.obscured.is_empty() && p.distances_mm.is_none() {
            return Err(Error::field("obscured", "give at least one obscuration level or distances_mm"));
        }
        if let Some((i, k)) = p.obscured.iter().enumerate().find(|(_, k)| **k + 3 > fewest) {
            return Err(Error::field(
                format!("obscured[{i}]"),
                format!("{k} obscured IREDs leave fewer than 3 of a {fewest}-IRED collar"),
            ));
        }
        if let Some(d) = &p.distances_mm {
            if d.is_empty() || d.len() > MAX_DISTANCES {
                return Err(Error::field("distances_mm", format!("must be 1 to {MAX_DISTANCES} finite numbers")));
            }
            if let Some(e) = check_distances_mm("distances_mm", d) {
                return Err(Error::Validation(vec![e]));
            }
        }
        Ok(p)
    }

    async fn run(ctx: &JobContext, p: LaparoscopeParams) -> Result<Output, Failure> {
        ctx.progress.stage("loading", 0.0);
        let mut collars = Vec::with_capacity(p.collars.len());
        for name in &p.collars {
            collars.push(common::tool(&ctx.db, name).await?.1);
        }
        let models = load_models(&ctx.db, &p.models).await?;
        let result = ctx
            .compute(move |progress| {
                progress.stage("poses", 0.02);
                let poses = laparoscope_poses(p.poses as usize, p.seed);
                progress.check()?;
                progress.stage("simulation", 0.05);
                let hook = progress.hook(0.05);
                laparoscope::simulate_laparoscope(
                    &collars,
                    &models,
                    &poses,
                    &p.obscured,
                    p.distances_mm.as_deref(),
                    p.seed,
                    Some(&hook),
                )
                .map_err(|e| sim_failure(e, progress))
            })
            .await?;
        Ok(Output(result))
    }
}
