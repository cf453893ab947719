//! The simulation kinds (docs/api.md, "Jobs"; docs/method.md §5, §7):
//!
//! * `simulate_calibration`: `tool`, `models` [refs], `poses`
//!   (`{"session": id}` or `{"synthetic": {"kind": "pivot", "frames"?, "frame_rate_hz"?, "divot"?}}`,
//!   default the 5838-frame pivot sweep), `n_poses` (100), `repeats` (1000), `seed` (0)
//!   → `trackerr_core::sim::calibration`; result `{"models": [...]}`.
//! * `simulate_laparoscope`: `collars` [tool names], `models` [refs], `poses`
//!   (6000), `obscured` (default 0..6), `distances_mm`?, `seed` (0)
//!   → `trackerr_core::sim::laparoscope`; result `{"rows", "distance_sweep"?}`.
//! * `simulate_visibility`: `session` (markers), `tool`? (default the
//!   session's), `models` [refs], `correction_model`?, `repeats` (1, at most
//!   1000), `seed` (0) → `trackerr_core::sim::visibility`.
//! * `validate_estimation`: `truth`, `random_tool`, `systematic_tool`,
//!   `method`? (`paper`, default, or `joint`), `seed` (0) →
//!   `trackerr_core::sim::validation`.
//! * `reproduce_paper`: `quick`? (false), `seed`? (0) → `trackerr_core::sim::reproduce`;
//!   result `{"quick", "seed", "sizes", "claims": [{"id", "claim", "paper", "measured", "holds"}]}`.

use super::Validated;
use super::common::{self, MAX_N_POSES, MAX_POSES, MAX_REPEATS, parse, parse_stored, validated};
use crate::jobs::{Failure, JobContext, Progress};
use crate::services::Error;
use crate::store::Db;
use crate::store::sessions::SessionData;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::collections::HashSet;
use trackerr_api::job::{check_distances_mm, check_point_mm};
use trackerr_api::model::ModelRef;
use trackerr_api::session::SessionKind;
use trackerr_core::geometry::{Rigid, Vec3};
use trackerr_core::model::ErrorModel;
use trackerr_core::pivot::register_frames;
use trackerr_core::sim::{SimError, calibration, laparoscope, reproduce, validation, visibility};
use trackerr_core::synth::{
    DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, LAPAROSCOPE_POSES, POINTER_SWEEP_FRAMES, laparoscope_poses, pivot_sweep,
};

/// Most models one simulation compares.
pub const MAX_MODELS: usize = 32;
/// Most collars one laparoscope simulation compares.
pub const MAX_COLLARS: usize = 16;
/// Most distances of a laparoscope distance sweep.
pub const MAX_DISTANCES: usize = 1000;
/// Most (repeat × model) calibrations of one job.
pub const MAX_CALIBRATIONS: u64 = 4_000_000;

fn default_seed() -> u64 {
    0
}

/// Resolves and checks a list of model references: 1 to [`MAX_MODELS`],
/// distinct labels. Returns the labels.
async fn check_models(db: &Db, models: &[ModelRef], field: &str) -> Result<Vec<String>, Error> {
    if models.is_empty() || models.len() > MAX_MODELS {
        return Err(Error::field(field, format!("must list 1 to {MAX_MODELS} models")));
    }
    let mut labels = Vec::new();
    let mut seen = HashSet::new();
    for (i, r) in models.iter().enumerate() {
        let (label, _) = common::resolve_model(db, None, r, i, &format!("{field}[{i}]")).await?;
        if !seen.insert(label.clone()) {
            return Err(Error::field(format!("{field}[{i}].label"), format!("label {label:?} is used twice")));
        }
        labels.push(label);
    }
    Ok(labels)
}

async fn load_models(db: &Db, models: &[ModelRef]) -> Result<Vec<(String, ErrorModel)>, Failure> {
    let mut out = Vec::with_capacity(models.len());
    for (i, r) in models.iter().enumerate() {
        out.push(common::resolve_model(db, None, r, i, "").await?);
    }
    Ok(out)
}

/// Maps a core simulation error: a cancel seen through the progress hook
/// becomes the checkpoint stop, anything else a failed job.
fn sim_failure(e: SimError, progress: &Progress) -> Failure {
    match e {
        SimError::Cancelled(_) => match progress.check() {
            Err(stop) => Failure::Stopped(stop),
            Ok(()) => Failure::failed("simulation stopped", "the simulation was stopped"),
        },
        other => Failure::failed("simulation failed", other.to_string()),
    }
}

// ---------------------------------------------------------------------------
// simulate_calibration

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
    #[serde(default = "default_pivot")]
    #[schema(value_type = SyntheticKind)]
    pub kind: String,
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
#[allow(dead_code)]
#[derive(utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SyntheticKind {
    /// A pivot sweep.
    Pivot,
}

fn default_pose_source() -> PoseSource {
    PoseSource::Synthetic(SyntheticPoses {
        kind: default_pivot(),
        frames: default_sweep_frames(),
        frame_rate_hz: default_rate(),
        divot: default_divot(),
    })
}

fn default_pivot() -> String {
    "pivot".into()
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

/// Checks `simulate_calibration` params.
pub async fn validate_calibration(params: Value, db: &Db) -> Result<Validated, Error> {
    let p: CalibrationParams = parse(params)?;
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
            format!("repeats × models must be at most {MAX_CALIBRATIONS}, got {}", p.repeats * p.models.len() as u64),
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
            if s.kind != "pivot" {
                return Err(Error::field("poses.synthetic.kind", "only \"pivot\" is supported"));
            }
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
    validated(&p, Some(p.seed))
}

pub(super) async fn run_calibration(ctx: &JobContext, params: Value) -> Result<Value, Failure> {
    let p: CalibrationParams = parse_stored(params)?;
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
                    SessionData::Poses(frames) => frames.poses,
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
    Ok(json!({ "models": stats }))
}

// ---------------------------------------------------------------------------
// simulate_laparoscope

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

/// Checks `simulate_laparoscope` params.
pub async fn validate_laparoscope(params: Value, db: &Db) -> Result<Validated, Error> {
    let p: LaparoscopeParams = parse(params)?;
    if p.collars.is_empty() || p.collars.len() > MAX_COLLARS {
        return Err(Error::field("collars", format!("must list 1 to {MAX_COLLARS} tools")));
    }
    let mut fewest = usize::MAX;
    for (i, name) in p.collars.iter().enumerate() {
        let (_, tool) = common::tool(db, name).await?;
        if !tool.has_normals() {
            return Err(Error::field(format!("collars[{i}]"), format!("tool {name:?} has markers without normals")));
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
    validated(&p, Some(p.seed))
}

pub(super) async fn run_laparoscope(ctx: &JobContext, params: Value) -> Result<Value, Failure> {
    let p: LaparoscopeParams = parse_stored(params)?;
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
    serde_json::to_value(result).map_err(|e| Failure::failed("internal error", e.to_string()))
}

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

/// Checks `simulate_visibility` params.
pub async fn validate_visibility(params: Value, db: &Db) -> Result<Validated, Error> {
    let mut p: VisibilityParams = parse(params)?;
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
    validated(&p, Some(p.seed))
}

pub(super) async fn run_visibility(ctx: &JobContext, params: Value) -> Result<Value, Failure> {
    let p: VisibilityParams = parse_stored(params)?;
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
    serde_json::to_value(result).map_err(|e| Failure::failed("internal error", e.to_string()))
}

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
    #[serde(default = "default_method")]
    #[schema(value_type = super::fit_error_model::EstimationMethod)]
    pub method: String,
    /// Seed (default 0).
    #[serde(default = "default_seed")]
    #[schema(format = "uint64", maximum = 18_446_744_073_709_551_615_u64)]
    pub seed: u64,
}

fn default_method() -> String {
    "paper".into()
}

/// Checks `validate_estimation` params.
pub async fn validate_estimation(params: Value, db: &Db) -> Result<Validated, Error> {
    let p: EstimationParams = parse(params)?;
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
    if !matches!(p.method.as_str(), "paper" | "joint") {
        return Err(Error::field("method", "must be \"paper\" or \"joint\""));
    }
    validated(&p, Some(p.seed))
}

pub(super) async fn run_estimation(ctx: &JobContext, params: Value) -> Result<Value, Failure> {
    let p: EstimationParams = parse_stored(params)?;
    ctx.progress.stage("loading", 0.0);
    let (_, truth) = common::resolve_model(&ctx.db, None, &p.truth, 0, "").await?;
    let (_, random_tool) = common::tool(&ctx.db, &p.random_tool).await?;
    let (_, systematic_tool) = common::tool(&ctx.db, &p.systematic_tool).await?;
    let result = ctx
        .compute(move |progress| {
            progress.stage("estimation", 0.02);
            let method = if p.method == "joint" { validation::Method::Joint } else { validation::Method::Paper };
            let options = validation::ValidationOptions { method, ..Default::default() };
            let hook = progress.hook(0.02);
            validation::validate_estimation(&truth, &random_tool, &systematic_tool, &options, p.seed, Some(&hook))
                .map_err(|e| sim_failure(e, progress))
        })
        .await?;
    serde_json::to_value(result).map_err(|e| Failure::failed("internal error", e.to_string()))
}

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

/// Checks `reproduce_paper` params.
pub async fn validate_reproduce(params: Value, _db: &Db) -> Result<Validated, Error> {
    let p: ReproduceParams = parse(params)?;
    validated(&p, Some(p.seed))
}

pub(super) async fn run_reproduce(ctx: &JobContext, params: Value) -> Result<Value, Failure> {
    let p: ReproduceParams = parse_stored(params)?;
    let result = ctx
        .compute(move |progress| {
            progress.stage("experiments", 0.0);
            let hook = progress.hook(0.0);
            reproduce::reproduce(p.quick, p.seed, Some(&hook)).map_err(|e| sim_failure(e, progress))
        })
        .await?;
    serde_json::to_value(result).map_err(|e| Failure::failed("internal error", e.to_string()))
}
