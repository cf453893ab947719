//! Real-time services (docs/api.md, "Real-time services"): first-order prediction
//! of the error at a tool's targets (docs/method.md §6) and correction of one
//! measured frame with a tracker's model (docs/method.md §3.8).
//!
//! Both answer synchronously and are on the hot path of navigation systems:
//! tools, models and each tracker's active model come from the
//! [`Cache`](super::cache::Cache) of the application state.

use super::AppState;
use super::cache::CachedTool;
use super::error::ApiError;
use super::extract::{ApiJson, ApiPath};
use crate::services::models::ResolveError;
use axum::Json;
use axum::extract::State;
use std::collections::BTreeMap;
use std::sync::Arc;
use trackerr_api::model::{
    CorrectRequest, CorrectResponse, Pose, PredictRequest, PredictResponse, TargetError, ToolRef,
};
use trackerr_api::problem::{FieldError, Problem};
use trackerr_core::correction::{CorrectionError, CorrectionOptions, correct, correct_pose, expected_fre_rms};
use trackerr_core::first_order::FirstOrderError;
use trackerr_core::geometry::{Vec3, is_rotation};
use trackerr_core::model::ErrorModel;
use trackerr_core::model::Systematic;
use trackerr_core::prediction::{PredictionError, clamped_markers, predict_target};
use trackerr_core::registration::{RegistrationError, fre_rms, register_pairs};
use trackerr_core::tool::Tool;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Tolerance of the `pose.rotation` check (orthonormality and determinant).
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// The warning of a correction that used up its passes (both `/correct` paths).
const NOT_SETTLED: &str = "the correction did not settle within its passes: the pose may be off";

/// The routes of this module, relative to `/api/v1`.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(predict)).routes(routes!(correct_frame))
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// First-order prediction of the error at the tool's targets for a pose
/// and a model (docs/method.md §6): bias from the systematic part (θ, φ of each
/// registered marker from `R·n`), covariance from the random part. Targets
/// default to the tool's tip (`tip`) and its named targets.
#[utoipa::path(
    post,
    path = "/predict",
    tag = "realtime",
    operation_id = "predict",
    request_body(content = PredictRequest, example = json!({
        "tool": "standard-pointer", "model": {"builtin": "paper-table3"},
        "pose": {"rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "translation": [-235.0, -100.0, -2206.0]}
    })),
    responses(
        (status = 200, description = "The prediction per target", body = PredictResponse),
        (status = 400, description = "The body does not parse", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown tool, model or builtin model", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Unusable input: not a rotation, unknown or too few visible markers, \
            a tool without normals for a model with a systematic part, an invalid inline tool or model", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn predict(
    State(state): State<AppState>,
    ApiJson(req): ApiJson<PredictRequest>,
) -> Result<Json<PredictResponse>, ApiError> {
    predict_response(&state, &req).await.map(Json)
}

/// What `POST /predict` answers to `req`, for every edge that predicts (the
/// HTTP route and the OpenIGTLink service, `crate::igtl_service`).
pub(crate) async fn predict_response(state: &AppState, req: &PredictRequest) -> Result<PredictResponse, ApiError> {
    let tool = match &req.tool {
        ToolRef::Name(name) => state.cache.tool(&state.db, name).await?,
        ToolRef::Spec(spec) => {
            let tool = spec.to_core().map_err(|errors| {
                ApiError::Validation(
                    errors.into_iter().map(|e| FieldError::new(format!("tool.{}", e.field), e.message)).collect(),
                )
            })?;
            Arc::new(CachedTool::new(tool, spec.faulty_markers.iter().map(|m| m.id.clone()).collect()))
        }
    };
    let (label, model) = state.cache.resolve(&state.db, &req.model).await?;

    let pose = req.pose.to_core();
    let mut errors = pose_errors("pose", &req.pose);
    let n = tool.tool.markers.len();
    let visible: Vec<bool> = match &req.visible {
        None => vec![true; n],
        Some(ids) => {
            let mut mask = vec![false; n];
            for (i, id) in ids.iter().enumerate() {
                match tool.index.get(id) {
                    None => errors.push(FieldError::new(format!("visible[{i}]"), tool.unknown(id))),
                    Some(&k) if mask[k] => {
                        errors.push(FieldError::new(format!("visible[{i}]"), format!("marker {id:?} is listed twice")))
                    }
                    Some(&k) => mask[k] = true,
                }
            }
            mask
        }
    };
    let seen = visible.iter().filter(|v| **v).count();
    if seen < 3 && errors.iter().all(|e| !e.field.starts_with("visible")) {
        errors.push(FieldError::new("visible", format!("at least 3 visible markers are needed, got {seen}")));
    }
    if model.systematic.is_some()
        && let Some(m) = tool.tool.markers.iter().zip(&visible).find(|(m, v)| **v && m.normal.is_none()).map(|(m, _)| m)
    {
        errors.push(FieldError::new(
            "tool",
            format!("marker {:?} has no normal: the model's systematic part needs θ, φ of every visible marker", m.id),
        ));
    }
    let targets: BTreeMap<String, Vec3> = match &req.targets {
        Some(t) => {
            for (name, v) in t {
                if name.is_empty() {
                    errors.push(FieldError::new("targets", "target names must not be empty"));
                }
                if !finite(v) {
                    errors.push(FieldError::new(format!("targets.{name}"), "must be finite numbers"));
                }
            }
            t.iter().map(|(k, v)| (k.clone(), Vec3::from(*v))).collect()
        }
        None => default_targets(&tool.tool),
    };
    if targets.is_empty() {
        let message = match &req.targets {
            Some(_) => "give at least one target",
            None => "the tool has no tip or targets: give `targets`",
        };
        errors.push(FieldError::new("targets", message));
    }
    if !errors.is_empty() {
        return Err(ApiError::Validation(errors));
    }

    let mut out = BTreeMap::new();
    for (name, target) in &targets {
        let p = predict_target(&tool.tool, &pose, &visible, &model, target).map_err(prediction_error)?;
        let error = TargetError::from(&p);
        let numbers = error.bias_mm.iter().chain(error.covariance_mm2.as_flattened()).chain([&error.rms_mm]);
        if !numbers.copied().all(f64::is_finite) {
            return Err(ApiError::field(
                format!("targets.{name}"),
                "the predicted error overflows (not a finite number): the tool, target, pose or model values are too large",
            ));
        }
        out.insert(name.clone(), error);
    }
    let visible_ids = tool.tool.markers.iter().zip(&visible).filter(|(_, v)| **v).map(|(m, _)| m.id.clone()).collect();
    let (clamped, warnings) = domain_clamp(&tool.tool, &pose, &visible, model.systematic.as_ref());
    Ok(PredictResponse { model: label, visible: visible_ids, targets: out, clamped_markers: clamped, warnings })
}

/// The targets `/predict` uses when the request names none: the tool's
/// named targets and its tip (as `tip`, unless a target has that name), in the tool frame.
pub(crate) fn default_targets(tool: &Tool) -> BTreeMap<String, Vec3> {
    let mut targets = tool.targets.clone();
    if let Some(tip) = tool.tip {
        targets.entry("tip".to_string()).or_insert(tip);
    }
    targets
}

/// The markers for which f needed the domain clamp (docs/method.md §4,
/// "Domain") and the warning naming them with their angles.
fn domain_clamp(
    tool: &Tool,
    pose: &trackerr_core::geometry::Rigid,
    visible: &[bool],
    systematic: Option<&Systematic>,
) -> (Vec<String>, Vec<String>) {
    let Some(s) = systematic else { return (Vec::new(), Vec::new()) };
    let clamped = clamped_markers(tool, pose, visible, s);
    if clamped.is_empty() {
        return (Vec::new(), Vec::new());
    }
    let ids = clamped.iter().map(|(i, _)| tool.markers[*i].id.clone()).collect();
    let listed: Vec<String> =
        clamped.iter().map(|(i, (t, p))| format!("{} (θ {t:.1}°, φ {p:.1}°)", tool.markers[*i].id)).collect();
    let d = &s.domain;
    let warning = format!(
        "outside the model's domain (θ {:.1} to {:.1}°, φ {:.1} to {:.1}°), so f was evaluated at the clamped angles: {}",
        d.theta[0],
        d.theta[1],
        d.phi[0],
        d.phi[1],
        listed.join(", ")
    );
    (ids, vec![warning])
}

fn prediction_error(e: PredictionError) -> ApiError {
    match e {
        PredictionError::MissingNormal(id) => {
            ApiError::field("tool", format!("marker {id:?} has no normal, needed for θ, φ of the systematic error"))
        }
        PredictionError::Geometry(FirstOrderError::Degenerate) => {
            ApiError::field("visible", "the visible markers are coincident or collinear")
        }
        PredictionError::Geometry(FirstOrderError::TooFewMarkers(n)) => {
            ApiError::field("visible", format!("at least 3 visible markers are needed, got {n}"))
        }
        PredictionError::Geometry(FirstOrderError::NonFinite) => ApiError::field(
            "pose",
            "the prediction is not finite: the pose, the tool's coordinates or the model's values are too large",
        ),
        other => ApiError::Unprocessable(other.to_string()),
    }
}

/// Corrects one measured frame for the systematic error of the tracker's
/// active model (or `model_id`, a model of this tracker), docs/method.md §3.8:
/// register, compute each marker's θ, φ from the registration, subtract
/// `f(θ, φ)`, register again until the pose settles. A model without a
/// systematic part only registers (`corrected` = measured).
#[utoipa::path(
    post,
    path = "/trackers/{tracker}/correct",
    tag = "realtime",
    operation_id = "correct_frame",
    params(("tracker" = String, Path, description = "Tracker name", pattern = "^[A-Za-z0-9._-]{1,64}$", example = "certus-1")),
    request_body(content = CorrectRequest, example = json!({
        "tool": "standard-pointer",
        "markers": {
            "P1": [-265.02, -60.01, -2206.09], "P2": [-205.01, -59.98, -2206.11], "P3": [-255.0, -100.02, -2206.1],
            "P4": [-215.03, -100.0, -2206.08], "P5": [-245.0, -140.01, -2206.1], "P6": [-225.02, -139.99, -2206.12]
        }
    })),
    responses(
        (status = 200, description = "The corrected markers and pose", body = CorrectResponse),
        (status = 400, description = "The body does not parse", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown tracker, tool or model, or no active model", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Unknown marker ids (`markers.<id>`), coordinates beyond the bound (`markers.<id>`), \
            fewer than 3 markers, collinear markers, an RMS FRE above the hard limit (`markers`), a model of another tracker (`model_id`), a tool without normals for a systematic model (`tool`)", body = Problem, content_type = "application/problem+json"),
    )
)]
async fn correct_frame(
    State(state): State<AppState>,
    ApiPath(tracker): ApiPath<String>,
    ApiJson(req): ApiJson<CorrectRequest>,
) -> Result<Json<CorrectResponse>, ApiError> {
    correct_response(&state, &tracker, &req).await.map(Json)
}

/// What `POST /trackers/{tracker}/correct` answers to `req`, for every edge
/// that corrects (the HTTP route and the OpenIGTLink service, `crate::igtl_service`).
pub(crate) async fn correct_response(
    state: &AppState,
    tracker: &str,
    req: &CorrectRequest,
) -> Result<CorrectResponse, ApiError> {
    let model_id = match req.model_id {
        Some(id) => id,
        None => state.cache.active_id(&state.db, tracker).await?,
    };
    let cached = state.cache.model(&state.db, model_id).await?;
    if cached.tracker != tracker {
        // A model of this tracker proves that it exists; otherwise tell 404 from 422.
        if !state.db.tracker_exists(tracker).await? {
            return Err(ApiError::not_found("tracker", tracker));
        }
        return Err(ResolveError::Invalid {
            field: "model_id".into(),
            message: format!("model {model_id} belongs to tracker {:?}, not {tracker:?}", cached.tracker),
        }
        .into());
    }
    let model = &cached.model;
    let tool = state.cache.tool(&state.db, &req.tool).await?;
    if model.systematic.is_some()
        && let Some(m) = tool.tool.markers.iter().find(|m| m.normal.is_none())
    {
        return Err(ApiError::field(
            "tool",
            format!("marker {:?} of tool {:?} has no normal: the correction needs θ, φ", m.id, tool.tool.name),
        ));
    }
    let response = match (&req.markers, &req.pose) {
        (Some(markers), None) => correct_markers(&state.config, &tool, (model_id, model), markers)?,
        (None, Some(pose)) => correct_reported_pose(&state.config, &tool.tool, (model_id, model), pose)?,
        (Some(_), Some(_)) => return Err(ApiError::field("pose", "give either `markers` or `pose`, not both")),
        (None, None) => {
            return Err(ApiError::field("markers", "give the measured `markers` or the tracker's reported `pose`"));
        }
    };
    Ok(response)
}

/// `/correct` with measured markers (docs/method.md §3.8) and the model of that id.
fn correct_markers(
    config: &crate::config::Config,
    tool: &CachedTool,
    (model_id, model): (i64, &ErrorModel),
    markers: &BTreeMap<String, [f64; 3]>,
) -> Result<CorrectResponse, ApiError> {
    let n = tool.tool.markers.len();
    let mut errors = Vec::new();
    let mut measured = vec![Vec3::zeros(); n];
    let mut seen = vec![false; n];
    let mut given = Vec::with_capacity(markers.len());
    for (id, x) in markers {
        match tool.index.get(id) {
            None => errors.push(FieldError::new(format!("markers.{id}"), tool.unknown(id))),
            Some(_) if !finite(x) => errors.push(FieldError::new(format!("markers.{id}"), "must be finite numbers")),
            Some(_) if x.iter().any(|v| v.abs() > config.max_coordinate_mm) => {
                errors.push(FieldError::new(format!("markers.{id}"), coordinate_bound(config)))
            }
            Some(&k) => {
                measured[k] = Vec3::from(*x);
                seen[k] = true;
                given.push((id, k));
            }
        }
    }
    if errors.is_empty() && given.len() < 3 {
        errors.push(FieldError::new("markers", format!("at least 3 markers are needed, got {}", given.len())));
    }
    if !errors.is_empty() {
        return Err(ApiError::Validation(errors));
    }

    let (corrected, pose, fre_mm, iterations, converged) = match &model.systematic {
        Some(f) => {
            let c =
                correct(&tool.tool, &measured, &seen, f, &CorrectionOptions::default()).map_err(correction_error)?;
            (c.corrected, c.pose, c.fre_rms, c.iterations, c.converged)
        }
        None => {
            let positions = tool.tool.positions();
            let pairs = || positions.iter().zip(&measured).zip(&seen).filter(|(_, s)| **s).map(|(pair, _)| pair);
            let pose = register_pairs(pairs()).map_err(registration_error)?;
            let (p, x): (Vec<Vec3>, Vec<Vec3>) = pairs().map(|(p, x)| (*p, *x)).unzip();
            let fre = fre_rms(&p, &x, &pose);
            (measured, pose, fre, 0, true)
        }
    };
    let finite = given.iter().all(|(_, k)| corrected[*k].iter().all(|v| v.is_finite()))
        && pose.rotation.iter().chain(pose.translation.iter()).chain([&fre_mm]).all(|v| v.is_finite());
    if !finite {
        return Err(ApiError::field(
            "markers",
            "the correction overflows (not a finite number): the marker positions or the model's values are too large",
        ));
    }
    let (expected_fre_mm, mut warnings) = plausibility(&tool.tool, &seen, &pose, model, (fre_mm, converged), config)?;
    let (clamped_markers, clamp_warnings) = domain_clamp(&tool.tool, &pose, &seen, model.systematic.as_ref());
    warnings.extend(clamp_warnings);
    let corrected =
        given.into_iter().map(|(id, k)| (id.clone(), [corrected[k].x, corrected[k].y, corrected[k].z])).collect();
    Ok(CorrectResponse {
        corrected,
        pose: Pose::from_core(&pose),
        fre_mm,
        model_id,
        pose_residual_mm: None,
        iterations,
        converged,
        expected_fre_mm,
        clamped_markers,
        warnings,
    })
}

/// `/correct` with the tracker's reported pose (docs/method.md §3.8.1):
/// every active marker of the tool counts as seen.
fn correct_reported_pose(
    config: &crate::config::Config,
    tool: &Tool,
    (model_id, model): (i64, &ErrorModel),
    reported: &Pose,
) -> Result<CorrectResponse, ApiError> {
    let mut errors = pose_errors("pose", reported);
    if reported.translation.iter().any(|v| v.abs() > config.max_coordinate_mm) {
        errors.push(FieldError::new("pose.translation", coordinate_bound(config)));
    }
    if !errors.is_empty() {
        return Err(ApiError::Validation(errors));
    }
    let reported = reported.to_core();
    let seen = vec![true; tool.markers.len()];
    let (pose, residual, iterations, converged) = match &model.systematic {
        Some(f) => {
            let c = correct_pose(tool, &reported, &seen, f, &CorrectionOptions::default()).map_err(correction_error)?;
            (c.pose, c.residual_mm, c.iterations, c.converged)
        }
        None => (reported, 0.0, 0, true),
    };
    // The markers are placed at the corrected pose: nothing measured is
    // registered, so there is no FRE to report but 0.
    let markers: Vec<Vec3> = tool.positions().iter().map(|p| pose.apply(p)).collect();
    let fre_mm = 0.0;
    let numbers = pose.rotation.iter().chain(pose.translation.iter()).chain([&residual]);
    if !numbers.copied().all(f64::is_finite) {
        return Err(ApiError::field(
            "pose",
            "the correction overflows (not a finite number): the pose or the model's values are too large",
        ));
    }
    let mut warnings = Vec::new();
    if !converged {
        warnings.push(NOT_SETTLED.to_string());
    }
    let (clamped_markers, clamp_warnings) = domain_clamp(tool, &pose, &seen, model.systematic.as_ref());
    warnings.extend(clamp_warnings);
    let corrected = tool.markers.iter().zip(&markers).map(|(m, x)| (m.id.clone(), [x.x, x.y, x.z])).collect();
    Ok(CorrectResponse {
        corrected,
        pose: Pose::from_core(&pose),
        fre_mm,
        model_id,
        pose_residual_mm: Some(residual),
        iterations,
        converged,
        expected_fre_mm: None,
        clamped_markers,
        warnings,
    })
}

/// The bound on coordinates (`--max-coordinate-mm`), in words.
fn coordinate_bound(config: &crate::config::Config) -> String {
    format!(
        "coordinates must lie within ±{} mm of the tracker's origin (--max-coordinate-mm)",
        config.max_coordinate_mm
    )
}

/// What is wrong with a pose: a rotation that is not proper, non-finite numbers.
fn pose_errors(field: &str, pose: &Pose) -> Vec<FieldError> {
    let mut errors = Vec::new();
    if !(finite(pose.rotation.as_flattened()) && is_rotation(&pose.to_core().rotation, ROTATION_TOLERANCE)) {
        errors.push(FieldError::new(
            format!("{field}.rotation"),
            format!("must be a proper rotation (orthonormal, determinant +1, within {ROTATION_TOLERANCE})"),
        ));
    }
    if !finite(&pose.translation) {
        errors.push(FieldError::new(format!("{field}.translation"), "must be finite numbers"));
    }
    errors
}

/// Plausibility of a corrected frame (docs/reliability.md, "/correct
/// plausibility"): the RMS FRE against the one the model's random part
/// predicts for this pose and these markers ([`expected_fre_rms`],
/// docs/method.md §6). Above `config.correct_warn_fre_ratio` × the expected
/// FRE the frame is warned about; above `config.correct_max_fre_mm` it is
/// refused (422 `markers`). For 6 markers with isotropic FLE, `N·FRE²/σ²` is
/// χ² with `3N − 6 = 12` degrees of freedom, and the default ratio of 3 has a
/// chance of about 1e-17 under the model (6e-6 for 3 markers).
fn plausibility(
    tool: &Tool,
    seen: &[bool],
    pose: &trackerr_core::geometry::Rigid,
    model: &ErrorModel,
    (fre_mm, converged): (f64, bool),
    config: &crate::config::Config,
) -> Result<(Option<f64>, Vec<String>), ApiError> {
    let expected = match &model.random {
        Some(r) => expected_fre_rms(tool, seen, &pose.rotation, &r.covariance()).ok().filter(|e| e.is_finite()),
        None => None,
    };
    let max_fre_mm = config.correct_max_fre_mm;
    if fre_mm > max_fre_mm {
        let predicted = expected.map_or_else(String::new, |e| format!("; the model predicts {e:.3} mm for this pose"));
        return Err(ApiError::field(
            "markers",
            format!(
                "RMS FRE {fre_mm:.3} mm is above the limit of {max_fre_mm} mm (--correct-max-fre-mm){predicted}: \
                 these markers cannot be tool {:?} (swapped or mislabelled markers, another tool, a scale error)",
                tool.name
            ),
        ));
    }
    let mut warnings = Vec::new();
    let ratio = config.correct_warn_fre_ratio;
    if let Some(e) = expected.filter(|e| *e > 0.0)
        && fre_mm > ratio * e
    {
        warnings.push(format!(
            "RMS FRE {fre_mm:.3} mm is {:.1} × the {e:.3} mm the model predicts for this pose (warned above \
             {ratio} ×, --correct-warn-fre-ratio): the frame is unlikely to be tool {:?} (swapped or mislabelled \
             markers, another tool, a scale error) or the model does not fit this tracker",
            fre_mm / e,
            tool.name
        ));
    }
    if !converged {
        warnings.push(NOT_SETTLED.to_string());
    }
    Ok((expected, warnings))
}

fn registration_error(e: RegistrationError) -> ApiError {
    match e {
        RegistrationError::TooFewMarkers(n) => {
            ApiError::field("markers", format!("at least 3 markers are needed, got {n}"))
        }
        RegistrationError::Degenerate => ApiError::field("markers", "the markers are coincident or collinear"),
        RegistrationError::NonFinite => ApiError::field(
            "markers",
            "the registration is not finite: the marker coordinates are too large (see --max-coordinate-mm)",
        ),
        other => ApiError::Unprocessable(other.to_string()),
    }
}

fn correction_error(e: CorrectionError) -> ApiError {
    match e {
        CorrectionError::Registration(r) => registration_error(r),
        CorrectionError::MissingNormal(id) => ApiError::field("tool", format!("marker {id:?} has no normal")),
        other => ApiError::Unprocessable(other.to_string()),
    }
}
