//! `fit_error_model` (paper §5.3–§5.5, docs/method.md §3.5–§3.7): params
//! `tracker`, `random_session` (markers of a body whose markers share one
//! normal, e.g. the standard pointer), `systematic_session` (markers of a body
//! with varied normals, e.g. the composite), `reference`? (`stored`, the
//! default: the session tool's stored geometry; `refined`: refined from the
//! systematic session first, as the paper did), `method`? (`paper`, the
//! default: leave-one-out over frames with every marker seen + linear least
//! squares on the ten terms; `joint`: body, poses and function estimated
//! together, `trackerr_core::joint`), `activate`? (default false).
//!
//! The model (random part from the random session, systematic part from the
//! systematic session) is stored as the tracker's next version, its `source`
//! naming this job; a re-run of the job after an interruption finds that
//! version instead of adding another. Result: [`FitErrorModelResult`].

use super::common;
use crate::jobs::registry::JobKind;
use crate::jobs::{Failure, JobContext};
use crate::services::Error;
use crate::store::Db;
use async_trait::async_trait;
use serde::{Deserialize, Serialize};
use serde_json::json;
use trackerr_api::job::{
    AxisCorrelation, Correlations, EstimationMethod, FitDiagnostics, FitErrorModelResult, LooPoint, RandomDiagnostics,
    ReferenceGeometry, Xyz,
};
use trackerr_api::model::ModelRecord;
use trackerr_core::Vec3;
use trackerr_core::correlation::{self, correlations};
use trackerr_core::joint::{JointOptions, fit_joint};
use trackerr_core::loo::{self, leave_one_out};
use trackerr_core::model::{ErrorModel, RandomPart, Units};
use trackerr_core::random_fle::estimate_random_fle;
use trackerr_core::reference_body::{ReferenceBodyOptions, refine_reference_body};
use trackerr_core::systematic_fit::fit_paper;
use trackerr_core::tool::Tool;

/// Most leave-one-out samples returned for plotting.
pub const MAX_PLOT_SAMPLES: usize = 2000;

/// How close two unit normals must be to count as "shared" (random session).
const SAME_NORMAL: f64 = 1e-6;

/// Params of `fit_error_model`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = FitErrorModelParams)]
pub struct Params {
    /// The tracker that gets the model.
    pub tracker: String,
    /// Marker session of this tracker, of a body whose markers share one normal.
    #[schema(minimum = 1)]
    pub random_session: i64,
    /// Marker session of this tracker, of a body with varied normals.
    #[schema(minimum = 1)]
    pub systematic_session: i64,
    /// `stored` (the default) or `refined`.
    #[serde(default)]
    pub reference: ReferenceGeometry,
    /// `paper` (the default) or `joint`.
    #[serde(default)]
    pub method: EstimationMethod,
    /// Make the new model the tracker's active one.
    #[serde(default)]
    pub activate: bool,
}

/// Checks the params.
async fn validate(p: Params, db: &Db) -> Result<Params, Error> {
    common::require_tracker(db, &p.tracker).await?;
    for (field, id) in [("random_session", p.random_session), ("systematic_session", p.systematic_session)] {
        let session = common::session(db, id).await?;
        common::require_markers(field, &session)?;
        if session.tracker != p.tracker {
            return Err(Error::field(
                field,
                format!("session {id} was recorded on tracker {:?}, not {:?}", session.tracker, p.tracker),
            ));
        }
        let (_, tool) = common::tool(db, &session.tool).await?;
        if !tool.has_normals() {
            return Err(Error::field(field, format!("tool {:?} has markers without normals", tool.name)));
        }
        if field == "random_session" && !shares_one_normal(&tool) {
            return Err(Error::field(
                field,
                format!(
                    "tool {:?}: the random part is estimated on a body whose markers share one normal \
                     (docs/method.md §3.7), e.g. standard-pointer",
                    tool.name
                ),
            ));
        }
    }
    Ok(p)
}

fn shares_one_normal(tool: &Tool) -> bool {
    let first = tool.markers.first().and_then(|m| m.normal);
    tool.markers.iter().all(|m| match (m.normal, first) {
        (Some(n), Some(f)) => (n - f).norm() < SAME_NORMAL,
        _ => false,
    })
}

/// What the computation hands back.
struct Fitted {
    model: ErrorModel,
    diagnostics: FitDiagnostics,
}

/// Fits and stores the model.
async fn run(ctx: &JobContext, p: Params) -> Result<FitErrorModelResult, Failure> {
    ctx.progress.stage("loading", 0.0);
    let random = common::load_session(&ctx.db, p.random_session).await?;
    let systematic = common::load_session(&ctx.db, p.systematic_session).await?;
    let (_, random_tool) = common::tool(&ctx.db, &random.meta.tool).await?;
    let (_, systematic_tool) = common::tool(&ctx.db, &systematic.meta.tool).await?;
    let (method, reference) = (p.method, p.reference);
    let (random_id, systematic_id) = (p.random_session, p.systematic_session);
    let fitted = ctx
        .compute(move |progress| {
            progress.stage("random FLE", 0.05);
            let random_frames = common::frames_for_tool(random.data, &random_tool)?;
            let estimate = estimate_random_fle(&random_tool.positions(), &random_frames)
                .map_err(|e| Failure::failed("cannot estimate the random part", e.to_string()))?;
            progress.check()?;

            let frames = common::frames_for_tool(systematic.data, &systematic_tool)?;
            let normals: Vec<Vec3> = systematic_tool.markers.iter().map(|m| m.normal.unwrap_or_default()).collect();
            let mut body = systematic_tool.positions();
            if reference == ReferenceGeometry::Refined {
                progress.stage("reference body", 0.15);
                body = refine_reference_body(&body, &frames, ReferenceBodyOptions::default())
                    .map_err(|e| Failure::failed("cannot refine the reference body", e.to_string()))?
                    .positions;
                progress.check()?;
            }

            progress.stage("leave-one-out", 0.3);
            let samples = leave_one_out(&body, &normals, &frames, true)
                .map_err(|e| Failure::failed("cannot sample the FLE", e.to_string()))?;
            progress.check()?;

            let mut notes = Vec::new();
            let (systematic_part, residual, n_samples, frames_used) = if method == EstimationMethod::Joint {
                progress.stage("joint fit", 0.45);
                let jf = fit_joint(&body, &normals, &frames, &JointOptions::default())
                    .map_err(|e| Failure::failed("cannot fit the systematic part", e.to_string()))?;
                if !jf.converged {
                    notes.push(format!("the joint fit did not converge in {} iterations", jf.iterations));
                }
                if !jf.unobservable_terms.is_empty() {
                    notes.push(trackerr_core::systematic_fit::CONSTANT_TERM_NOTE.to_string());
                }
                (jf.systematic, jf.residual_rms, jf.samples, jf.frames_used.len())
            } else {
                progress.stage("least squares", 0.7);
                let fit = fit_paper(&samples)
                    .map_err(|e| Failure::failed("cannot fit the systematic part", e.to_string()))?;
                if let Some(note) = fit.constant_note() {
                    notes.push(note.to_string());
                }
                (fit.systematic, fit.residual_rms, fit.samples, loo::frames_used(&samples))
            };
            progress.check()?;

            progress.stage("correlations", 0.85);
            let c = correlations(&samples);
            let model = ErrorModel {
                name: None,
                description: Some(format!(
                    "fitted from sessions {random_id} (random part) and {systematic_id} (systematic part), \
                     method {method}, reference {reference}"
                )),
                units: Units::paper(),
                systematic: Some(systematic_part),
                random: Some(RandomPart::normal(estimate.covariance)),
            };
            model.validate().map_err(|e| Failure::failed("the fitted model is not usable", e.to_string()))?;
            let diagnostics = FitDiagnostics {
                method,
                reference,
                samples: n_samples,
                frames_used,
                residual_rms_mm: xyz(&residual),
                correlations: Correlations {
                    theta: axis(c.theta),
                    phi: axis(c.phi),
                    x: axis(c.x),
                    y: axis(c.y),
                    z: axis(c.z),
                    speed: axis(c.speed),
                },
                random: RandomDiagnostics {
                    frames_used: estimate.frames_used,
                    sigma_mm: xyz(&estimate.sigma),
                    worst_condition: estimate.worst_condition(),
                },
                loo_samples: plot_samples(&samples),
                notes,
            };
            Ok(Fitted { model, diagnostics })
        })
        .await?;

    ctx.progress.stage("storing", 0.95);
    let record = store_model(ctx, &p, &fitted.model).await?;
    let result = FitErrorModelResult {
        model_id: record.id,
        version: record.version,
        activated: p.activate,
        model: serde_json::to_value(&fitted.model).map_err(|e| Failure::failed("internal error", e.to_string()))?,
        diagnostics: fitted.diagnostics,
    };
    Ok(result)
}

/// Stores the model once per job: the version an interrupted run of this job
/// stored (its `source.job_id`) is reused.
async fn store_model(ctx: &JobContext, p: &Params, model: &ErrorModel) -> Result<ModelRecord, Failure> {
    let existing = ctx.db.models_of(&p.tracker).await?;
    if let Some(record) = existing.into_iter().find(|r| r.source.get("job_id") == Some(&json!(ctx.job_id))) {
        return Ok(record);
    }
    let source = json!({
        "kind": "job",
        "job_id": ctx.job_id,
        "job_kind": "fit_error_model",
        "random_session": p.random_session,
        "systematic_session": p.systematic_session,
        "method": p.method,
        "reference": p.reference,
    });
    Ok(ctx.db.insert_model(&p.tracker, source, model, p.activate).await?)
}

fn xyz(v: &Vec3) -> Xyz {
    Xyz { x: v.x, y: v.y, z: v.z }
}

fn axis(c: correlation::AxisCorrelation) -> AxisCorrelation {
    AxisCorrelation { x: c.x, y: c.y, z: c.z }
}

/// Every k-th sample, k = ⌈n / [`MAX_PLOT_SAMPLES`]⌉ (deterministic).
fn plot_samples(samples: &[loo::LooSample]) -> Vec<LooPoint> {
    let stride = samples.len().div_ceil(MAX_PLOT_SAMPLES).max(1);
    samples
        .iter()
        .step_by(stride)
        .map(|s| LooPoint { theta: s.theta, phi: s.phi, error: [s.error.x, s.error.y, s.error.z] })
        .collect()
}

/// The kind `fit_error_model`.
pub struct FitErrorModel;

#[async_trait]
impl JobKind for FitErrorModel {
    const NAME: &'static str = "fit_error_model";
    type Params = Params;
    type Output = FitErrorModelResult;

    async fn validate(p: Params, db: &Db) -> Result<Params, Error> {
        validate(p, db).await
    }

    async fn run(ctx: &JobContext, p: Params) -> Result<FitErrorModelResult, Failure> {
        run(ctx, p).await
    }
}
