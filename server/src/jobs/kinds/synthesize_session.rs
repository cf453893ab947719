//! `synthesize_session` (docs/method.md §5): params `tracker`, `tool`, `truth`
//! (model reference), `motion` {`kind`: `pivot` | `laparoscope` | `static`,
//! `frames` (default 5838, or 5530 for `composite`; at most 10,000,000),
//! `frame_rate_hz` (30), `divot` (pivot only, default (−235, −140, −2206)),
//! `pose` (static only, `{"rotation", "translation"}`, default identity at the
//! divot)}, `visibility_cone_deg` (70; `null`: every marker seen), `seed` (0).
//! A tool with normals and a `max_marker_angle_deg` (an NDI `.rom` tool's)
//! also hides every marker seen beyond that angle: the cone applied is the
//! smaller of the two, and the result says which it was. Stores a marker
//! session (format `synthetic`) of the tracker; result
//! [`SynthesizeSessionResult`].

use super::common::{self, MAX_FRAMES};
use crate::jobs::budget::{self, Estimate};
use crate::jobs::registry::JobKind;
use crate::jobs::{Failure, JobContext};
use crate::services::Error;
use crate::store::Db;
use crate::store::sessions::{self, SessionData};
use async_trait::async_trait;
use serde::{Deserialize, Serialize};
use trackerr_api::job::{SynthesizeSessionResult, check_point_mm};
use trackerr_api::model::{ModelRef, Pose};
use trackerr_api::tool::ToolSpec;
use trackerr_core::geometry::{Rigid, Vec3, is_rotation};
use trackerr_core::synth::{
    COMPOSITE_SWEEP_FRAMES, DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, DEFAULT_VISIBILITY_CONE_DEG, POINTER_SWEEP_FRAMES,
    at_frame_rate, laparoscope_poses, pivot_sweep, static_poses, synthesize_markers,
};
use trackerr_core::tool::Tool;

/// Most (frame, marker) samples one synthesized session may hold (memory:
/// about 25 bytes each while it is built).
pub const MAX_MARKER_SAMPLES: u64 = 40_000_000;

/// Params of `synthesize_session`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = SynthesizeSessionParams)]
pub struct Params {
    /// Tracker that gets the session.
    pub tracker: String,
    /// Tool (stored).
    pub tool: String,
    /// The error model the markers are perturbed with.
    pub truth: ModelRef,
    /// The motion.
    pub motion: Motion,
    /// Visibility cone half-angle, degrees (default 70); `null` for none.
    #[serde(default = "default_cone")]
    #[schema(exclusive_minimum = 0, maximum = 180)]
    pub visibility_cone_deg: Option<f64>,
    /// Seed of motion and noise (default 0).
    #[serde(default)]
    #[schema(format = "uint64", maximum = 18_446_744_073_709_551_615_u64)]
    pub seed: u64,
}

/// Simulated motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Motion {
    /// `pivot`, `laparoscope` or `static`.
    pub kind: MotionKind,
    /// Number of frames (default 5838, 5530 for `composite`); frames × markers at most 40,000,000.
    #[serde(default)]
    #[schema(minimum = 1, maximum = 10_000_000)]
    pub frames: Option<u64>,
    /// Frame rate, Hz (default 30).
    #[serde(default = "default_rate")]
    #[schema(exclusive_minimum = 0, maximum = 1_000_000)]
    pub frame_rate_hz: f64,
    /// Divot of the pivot sweep, tracker coordinates, mm (pivot only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<trackerr_api::doc::Point3>)]
    pub divot: Option<[f64; 3]>,
    /// The pose of a static session (static only; default identity at the divot).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<Pose>,
}

/// Kinds of simulated motion (docs/method.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum MotionKind {
    /// The pivot sweep.
    Pivot,
    /// Random laparoscope poses about the trocar.
    Laparoscope,
    /// One fixed pose.
    Static,
}

fn default_cone() -> Option<f64> {
    Some(DEFAULT_VISIBILITY_CONE_DEG)
}

fn default_rate() -> f64 {
    DEFAULT_FRAME_RATE_HZ
}

/// Checks the params and fills in the defaults.
async fn validate(mut p: Params, db: &Db) -> Result<Params, Error> {
    common::require_tracker(db, &p.tracker).await?;
    let (_, tool) = common::tool(db, &p.tool).await?;
    let (_, truth) = common::resolve_model(db, Some(&p.tracker), &p.truth, 0, "truth").await?;
    let m = &mut p.motion;
    let frames = m.frames.unwrap_or(if p.tool == "composite" {
        COMPOSITE_SWEEP_FRAMES as u64
    } else {
        POINTER_SWEEP_FRAMES as u64
    });
    common::bound("motion.frames", frames, 1, MAX_FRAMES)?;
    let samples = frames.saturating_mul(tool.markers.len() as u64);
    if samples > MAX_MARKER_SAMPLES {
        return Err(Error::field(
            "motion.frames",
            format!(
                "{frames} frames of {} markers are {samples} marker samples; at most {MAX_MARKER_SAMPLES} per session",
                tool.markers.len()
            ),
        ));
    }
    m.frames = Some(frames);
    common::positive_finite("motion.frame_rate_hz", m.frame_rate_hz, 1e6)?;
    match m.kind {
        MotionKind::Pivot => {
            if tool.tip.is_none() {
                return Err(Error::field("tool", format!("tool {:?} has no tip to pivot about", p.tool)));
            }
            let divot = m.divot.get_or_insert(DEFAULT_DIVOT);
            if let Some(e) = check_point_mm("motion.divot", divot) {
                return Err(Error::Validation(vec![e]));
            }
        }
        MotionKind::Laparoscope | MotionKind::Static if m.divot.is_some() => {
            return Err(Error::field("motion.divot", "only a pivot motion has a divot"));
        }
        MotionKind::Laparoscope | MotionKind::Static => {}
    }
    match (m.kind, &m.pose) {
        (MotionKind::Static, Some(pose)) => {
            let rigid = pose.to_core();
            let finite = rigid.rotation.iter().chain(rigid.translation.iter()).all(|v| v.is_finite());
            if !finite || !is_rotation(&rigid.rotation, crate::import::csv_poses::ROTATION_TOLERANCE) {
                return Err(Error::field("motion.pose", "rotation must be a proper rotation, all numbers finite"));
            }
            if let Some(e) = check_point_mm("motion.pose.translation", &pose.translation) {
                return Err(Error::Validation(vec![e]));
            }
        }
        (MotionKind::Static, None) => {
            m.pose = Some(Pose::from_core(&Rigid {
                rotation: Rigid::identity().rotation,
                translation: DEFAULT_DIVOT.into(),
            }))
        }
        (_, Some(_)) => return Err(Error::field("motion.pose", "only a static motion has a pose")),
        (_, None) => {}
    }
    if let Some(cone) = p.visibility_cone_deg {
        common::positive_finite("visibility_cone_deg", cone, 180.0)?;
    }
    if (truth.systematic.is_some() || p.visibility_cone_deg.is_some()) && !tool.has_normals() {
        return Err(Error::field(
            "tool",
            format!("tool {:?} has markers without normals, needed for θ, φ and visibility", p.tool),
        ));
    }
    Ok(p)
}

/// The visibility cone applied: the smaller of the requested one and the
/// tool's maximum marker angle (an NDI `.rom` tool's), which needs normals to
/// apply (a tool without them has every marker seen unless a cone was
/// requested, which validation refuses).
fn effective_cone(requested: Option<f64>, spec: &ToolSpec, tool: &Tool) -> Option<f64> {
    let tool_limit = spec.max_marker_angle_deg.filter(|_| tool.has_normals());
    match (requested, tool_limit) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// Synthesizes and stores the session.
async fn run(ctx: &JobContext, p: Params) -> Result<SynthesizeSessionResult, Failure> {
    // A re-run after a crash finds the session its first run stored.
    if let Some(row) = reuse(ctx).await? {
        let (spec, tool) = common::tool(&ctx.db, &p.tool).await?;
        let result = SynthesizeSessionResult {
            session: row.id,
            frames: row.frame_count,
            seen_fraction: row.seen_fraction.unwrap_or(1.0),
            visibility_cone_deg: effective_cone(p.visibility_cone_deg, &spec, &tool),
        };
        return Ok(result);
    }
    ctx.progress.stage("loading", 0.0);
    let (spec, tool) = common::tool(&ctx.db, &p.tool).await?;
    let (_, truth) = common::resolve_model(&ctx.db, Some(&p.tracker), &p.truth, 0, "").await?;
    let motion = p.motion.clone();
    let (cone, seed) = (effective_cone(p.visibility_cone_deg, &spec, &tool), p.seed);
    let (tracker, tool_name) = (p.tracker.clone(), p.tool.clone());
    let prepared = ctx
        .compute(move |progress| {
            progress.stage("motion", 0.05);
            let frames = motion.frames.unwrap_or(POINTER_SWEEP_FRAMES as u64) as usize;
            let rate = motion.frame_rate_hz;
            let failed = |e: trackerr_core::synth::SynthError| Failure::failed("cannot synthesize", e.to_string());
            let poses = match motion.kind {
                MotionKind::Pivot => {
                    let tip = tool.tip.ok_or_else(|| Failure::failed("cannot synthesize", "the tool has no tip"))?;
                    let divot = Vec3::from(motion.divot.unwrap_or(DEFAULT_DIVOT));
                    pivot_sweep(&tip, &divot, frames, rate, seed).map_err(failed)?
                }
                MotionKind::Laparoscope => at_frame_rate(laparoscope_poses(frames, seed), rate),
                MotionKind::Static => {
                    let pose = motion.pose.map_or_else(Rigid::identity, |p| p.to_core());
                    static_poses(&pose, frames, rate).map_err(failed)?
                }
            };
            progress.check()?;
            progress.stage("markers", 0.2);
            let markers = synthesize_markers(&tool, &poses, &truth, cone, seed).map_err(failed)?;
            drop(poses);
            progress.check()?;
            progress.stage("statistics", 0.6);
            let marker_ids = tool.markers.iter().map(|m| m.id.clone()).collect();
            let data = SessionData::Markers { marker_ids, frames: markers };
            let new =
                crate::services::sessions::prepare_frames(&tracker, &tool_name, "synthetic", Some(rate), &data, &tool)?;
            Ok(new)
        })
        .await?;
    ctx.progress.stage("storing", 0.9);
    let frames = prepared.frame_count;
    let seen_fraction = prepared.seen_fraction.unwrap_or(1.0);
    let session = ctx.db.insert_session(prepared).await?;
    ctx.db.record_job_output(ctx.job_id, "session", &session.to_string()).await?;
    Ok(SynthesizeSessionResult { session, frames, seen_fraction, visibility_cone_deg: cone })
}

/// The session an interrupted run of this job stored, if it still exists.
async fn reuse(ctx: &JobContext) -> Result<Option<sessions::SessionRow>, Failure> {
    let Some(id) = ctx.db.job_output(ctx.job_id, "session").await?.and_then(|s| s.parse::<i64>().ok()) else {
        return Ok(None);
    };
    Ok(ctx.db.session(id).await?)
}

/// The kind `synthesize_session`.
pub struct SynthesizeSession;

#[async_trait]
impl JobKind for SynthesizeSession {
    const NAME: &'static str = "synthesize_session";
    type Params = Params;
    type Output = SynthesizeSessionResult;

    async fn validate(p: Params, db: &Db) -> Result<Params, Error> {
        validate(p, db).await
    }

    fn seed(p: &Params) -> Option<u64> {
        Some(p.seed)
    }

    async fn estimate(p: &Params, db: &Db) -> Result<Option<Estimate>, Error> {
        let (_, tool) = common::tool(db, &p.tool).await?;
        Ok(Some(budget::synthesis(p.motion.frames.unwrap_or(0), tool.markers.len() as u64)))
    }

    async fn run(ctx: &JobContext, p: Params) -> Result<SynthesizeSessionResult, Failure> {
        run(ctx, p).await
    }
}
