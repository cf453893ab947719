//! `simulate_calibration` (docs/method.md §7, the paper's Table 4): the
//! pivot-calibration Monte-Carlo. Params `tool`, `models` [refs], `poses`
//! (`{"session": id}` or `{"synthetic": {"kind": "pivot", "frames"?, "frame_rate_hz"?, "divot"?}}`,
//! default the 5838-frame pivot sweep), `n_poses` (100), `repeats` (1000), `seed` (0)
//! → `trackerr_core::sim::calibration`; result `{"models": [...]}`.

use super::common::{self, MAX_N_POSES, MAX_POSES, MAX_REPEATS};
use super::simulation::*;
use crate::jobs::budget::{self, Estimate};
use crate::jobs::registry::JobKind;
use crate::jobs::{Failure, JobContext};
use crate::services::Error;
use crate::store::Db;
use crate::store::sessions::SessionData;
use async_trait::async_trait;
use serde::{Deserialize, Serialize};
use utoipa::openapi::{RefOr, Schema};
use utoipa::{PartialSchema, ToSchema};

use trackerr_api::job::check_point_mm;
use trackerr_api::model::ModelRef;
use trackerr_api::session::SessionKind;
use trackerr_core::geometry::{Rigid, Vec3};
use trackerr_core::pivot::register_frames;
use trackerr_core::registration::{RegistrationError, nearest_rotation};
use trackerr_core::sim::calibration;
use trackerr_core::synth::{DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, POINTER_SWEEP_FRAMES, pivot_sweep};

/// Result of `simulate_calibration`: the statistics of each model's calibrations.
#[derive(Debug, Serialize, utoipa::ToSchema)]
#[schema(as = SimulateCalibrationResult)]
pub struct Output {
    /// One entry per model, in the order of `models` (`trackerr_core::sim::calibration`).
    #[schema(value_type = Vec<Object>)]
    pub models: Vec<calibration::CalibrationStats>,
}

/// Params of `simulate_calibration`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = SimulateCalibrationParams)]
pub struct CalibrationParams {
    /// The pointer (stored tool with a tip).
    pub tool: String,
    /// Models compared, 1 to 32, labels distinct.
    #[schema(min_items = 1, max_items = 32)]
    pub models: Vec<ModelRef>,
    /// The pool of poses (default: the 5838-frame pivot sweep).
    #[serde(default = "default_pose_source")]
    #[schema(schema_with = pose_source_schema)]
    pub poses: PoseSource,
    /// Poses per calibration (default 100), at most the poses available.
    #[serde(default = "default_n_poses")]
    #[schema(minimum = 3, maximum = 100_000)]
    pub n_poses: u64,
    /// Calibrations per model (default 1000); repeats × models at most 4,000,000.
    #[serde(default = "default_repeats")]
    #[schema(minimum = 1, maximum = 1_000_000)]
    pub repeats: u64,
    /// Seed (default 0).
    #[serde(default = "default_seed")]
    #[schema(format = "uint64", maximum = 18_446_744_073_709_551_615_u64)]
    pub seed: u64,
}

/// The schema of [`PoseSource`]: exactly one of `{"session": id}` and
/// `{"synthetic": {...}}`, nothing else (it is an externally tagged enum).
fn pose_source_schema() -> utoipa::openapi::RefOr<utoipa::openapi::Schema> {
    use utoipa::openapi::schema::{AdditionalProperties, ObjectBuilder, OneOfBuilder, Type};
    use utoipa::openapi::{Ref, Schema};
    let closed = || Some(AdditionalProperties::<Schema>::FreeForm(false));
    OneOfBuilder::new()
        .description(Some("The pool of poses (default: the 5838-frame pivot sweep)."))
        .item(
            ObjectBuilder::new()
                .description(Some("A stored session (poses, or markers registered with the tool)."))
                .property(
                    "session",
                    ObjectBuilder::new()
                        .schema_type(Type::Integer)
                        .format(Some(utoipa::openapi::SchemaFormat::KnownFormat(utoipa::openapi::KnownFormat::Int64)))
                        .minimum(Some(1)),
                )
                .required("session")
                .additional_properties(closed()),
        )
        .item(
            ObjectBuilder::new()
                .description(Some("A synthetic pivot sweep."))
                .property("synthetic", Ref::from_schema_name("SyntheticPoses"))
                .required("synthetic")
                .additional_properties(closed()),
        )
        .into()
}

/// Where the poses of a calibration Monte-Carlo come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum PoseSource {
    /// A stored session (poses, or markers registered with the tool).
    Session(i64),
    /// A synthetic pivot sweep.
    Synthetic(SyntheticPoses),
}

/// A synthetic pose pool.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SyntheticPoses {
    /// Only `pivot` (the default).
    #[serde(default)]
    pub kind: SyntheticKind,
    /// Frames of the sweep (default 5838).
    #[serde(default = "default_sweep_frames")]
    #[schema(minimum = 3, maximum = 1_000_000)]
    pub frames: u64,
    /// Frame rate, Hz (default 30).
    #[serde(default = "default_rate")]
    #[schema(exclusive_minimum = 0, maximum = 1_000_000)]
    pub frame_rate_hz: f64,
    /// Divot, mm (default (−235, −140, −2206)), each coordinate within ±1e6 mm.
    #[serde(default = "default_divot")]
    #[schema(value_type = trackerr_api::doc::Point3)]
    pub divot: [f64; 3],
}

/// The kinds of synthetic pose pools: only `pivot`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SyntheticKind {
    /// A pivot sweep.
    #[default]
    Pivot,
}

fn default_pose_source() -> PoseSource {
    PoseSource::Synthetic(SyntheticPoses {
        kind: SyntheticKind::Pivot,
        frames: default_sweep_frames(),
        frame_rate_hz: default_rate(),
        divot: default_divot(),
    })
}

fn default_sweep_frames() -> u64 {
    POINTER_SWEEP_FRAMES as u64
}

fn default_rate() -> f64 {
    DEFAULT_FRAME_RATE_HZ
}

fn default_divot() -> [f64; 3] {
    DEFAULT_DIVOT
}

fn default_n_poses() -> u64 {
    100
}

fn default_repeats() -> u64 {
    1000
}

/// The kind `simulate_calibration`.
pub struct SimulateCalibration;

#[async_trait]
impl JobKind for SimulateCalibration {
    const NAME: &'static str = "simulate_calibration";
    type Params = CalibrationParams;
    type Output = Output;

    fn referenced_schemas(out: &mut Vec<(String, RefOr<Schema>)>) {
        out.push((SyntheticPoses::name().into_owned(), SyntheticPoses::schema()));
        <SyntheticPoses as ToSchema>::schemas(out);
    }

    fn seed(p: &CalibrationParams) -> Option<u64> {
        Some(p.seed)
    }

    async fn estimate(p: &CalibrationParams, _db: &Db) -> Result<Option<Estimate>, Error> {
        Ok(Some(budget::calibration(p.repeats, p.models.len() as u64, p.n_poses, &p.poses)))
    }

    /// Checks `simulate_calibration` params.
    async fn validate(p: CalibrationParams, db: &Db) -> Result<CalibrationParams, Error> {
        let (_, tool) = common::tool(db, &p.tool).await?;
        if tool.tip.is_none() {
            return Err(Error::field("tool", format!("tool {:?} has no tip", p.tool)));
        }
        check_models(db, &p.models, "models").await?;
        common::bound("n_poses", p.n_poses, 3, MAX_N_POSES)?;
        common::bound("repeats", p.repeats, 1, MAX_REPEATS)?;
        if p.repeats.saturating_mul(p.models.len() as u64) > MAX_CALIBRATIONS {
            return Err(Error::field(
                "repeats",
                format!(
                    "repeats × models must be at most {MAX_CALIBRATIONS}, got {}",
                    p.repeats * p.models.len() as u64
                ),
            ));
        }
        let available = match &p.poses {
            PoseSource::Session(id) => {
                let session = common::session(db, *id).await?;
                if session.kind == SessionKind::Markers {
                    common::check_marker_ids("poses.session", &session, &tool)?;
                }
                session.frame_count as u64
            }
            PoseSource::Synthetic(s) => {
                common::bound("poses.synthetic.frames", s.frames, 3, MAX_POSES)?;
                common::positive_finite("poses.synthetic.frame_rate_hz", s.frame_rate_hz, 1e6)?;
                if let Some(e) = check_point_mm("poses.synthetic.divot", &s.divot) {
                    return Err(Error::Validation(vec![e]));
                }
                s.frames
            }
        };
        if p.n_poses > available {
            return Err(Error::field("n_poses", format!("must be at most the {available} poses available")));
        }
        Ok(p)
    }

    async fn run(ctx: &JobContext, p: CalibrationParams) -> Result<Output, Failure> {
        ctx.progress.stage("loading", 0.0);
        let (_, tool) = common::tool(&ctx.db, &p.tool).await?;
        let models = load_models(&ctx.db, &p.models).await?;
        let session = match &p.poses {
            PoseSource::Session(id) => Some(common::load_session(&ctx.db, *id).await?),
            PoseSource::Synthetic(_) => None,
        };
        let stats = ctx
            .compute(move |progress| {
                progress.stage("poses", 0.02);
                let poses: Vec<Rigid> = match (&p.poses, session) {
                    (PoseSource::Synthetic(s), _) => {
                        let tip = tool.tip.unwrap_or_default();
                        pivot_sweep(&tip, &Vec3::from(s.divot), s.frames as usize, s.frame_rate_hz, p.seed)
                            .map_err(|e| Failure::failed("cannot make the poses", e.to_string()))?
                            .poses
                    }
                    (PoseSource::Session(_), Some(session)) => match session.data {
                        // The poses are the simulation's ground truth: exact
                        // rotations (recorded blocks may be orthonormal only
                        // within the importers' tolerance, docs/api.md "Sessions").
                        SessionData::Poses(frames) => frames
                            .poses
                            .into_iter()
                            .map(|p| Ok(Rigid { rotation: nearest_rotation(&p.rotation)?, ..p }))
                            .collect::<Result<_, RegistrationError>>()
                            .map_err(|e| Failure::failed("cannot use the poses", e.to_string()))?,
                        data => register_frames(&tool.positions(), &common::frames_for_tool(data, &tool)?).0,
                    },
                    (PoseSource::Session(id), None) => {
                        return Err(Failure::failed("internal error", format!("session {id} not loaded")));
                    }
                };
                progress.check()?;
                progress.stage("calibrations", 0.05);
                let hook = progress.hook(0.05);
                calibration::simulate_calibration(
                    &tool,
                    &poses,
                    &models,
                    p.n_poses as usize,
                    p.repeats as usize,
                    p.seed,
                    Some(&hook),
                )
                .map_err(|e| sim_failure(e, progress))
            })
            .await?;
        Ok(Output { models: stats })
    }
}
