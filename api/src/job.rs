//! Jobs on the wire (docs/api.md, "Jobs"): the submission, the job document, its
//! status, and the result shapes of the kinds that the server computes
//! itself (`fit_error_model`, `synthesize_session`).

use crate::problem::FieldError;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::fmt;
use std::str::FromStr;
use utoipa::ToSchema;

/// How a systematic part is estimated (docs/method.md §3.5–§3.6).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum EstimationMethod {
    /// Leave-one-out and linear least squares on the ten terms (the paper's method).
    #[default]
    Paper,
    /// Body, poses and function estimated together.
    Joint,
}

impl EstimationMethod {
    /// The wire name: `paper` or `joint`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Joint => "joint",
        }
    }
}

impl fmt::Display for EstimationMethod {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The reference geometry of a fit: the tool as stored, or refined from the
/// session first (docs/method.md §3.2).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum ReferenceGeometry {
    /// The session tool's geometry as stored.
    #[default]
    Stored,
    /// Refined from the systematic session first.
    Refined,
}

impl ReferenceGeometry {
    /// The wire name: `stored` or `refined`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Stored => "stored",
            Self::Refined => "refined",
        }
    }
}

impl fmt::Display for ReferenceGeometry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Largest magnitude of a coordinate in job params (a divot, a pose
/// translation), mm. Optical trackers measure within a few metres of the
/// camera; ±1e6 mm (1 km) accepts any real set-up while keeping squares and
/// sums of squares (≈1e12 mm²) far from overflow and positions resolved to
/// better than 1e-9 mm.
pub const MAX_COORDINATE_MM: f64 = 1e6;
/// Largest magnitude of a target distance along a tool (the laparoscope
/// `distances_mm`), mm: a laparoscope is about 0.3–0.5 m long; 10 m accepts
/// any instrument with margin.
pub const MAX_DISTANCE_MM: f64 = 1e4;

/// The refusal of a point whose coordinates are not finite or beyond
/// ±[`MAX_COORDINATE_MM`]; `field` names it, e.g. `poses.synthetic.divot`.
pub fn check_point_mm(field: &str, point: &[f64; 3]) -> Option<FieldError> {
    if point.iter().all(|v| v.is_finite() && v.abs() <= MAX_COORDINATE_MM) {
        return None;
    }
    Some(FieldError::new(field, format!("coordinates must be finite and within ±{MAX_COORDINATE_MM:e} mm")))
}

/// The refusal of distances that are not finite or beyond
/// ±[`MAX_DISTANCE_MM`], naming the first (`field[i]`).
pub fn check_distances_mm(field: &str, distances: &[f64]) -> Option<FieldError> {
    let i = distances.iter().position(|v| !(v.is_finite() && v.abs() <= MAX_DISTANCE_MM))?;
    Some(FieldError::new(
        format!("{field}[{i}]"),
        format!("must be a finite distance within ±{MAX_DISTANCE_MM:e} mm, got {}", distances[i]),
    ))
}

/// Body of `POST /api/v1/jobs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewJob {
    /// One of the kinds of docs/api.md, e.g. `pivot_calibration`.
    #[schema(example = "pivot_calibration")]
    pub kind: String,
    /// The kind's parameters (docs/api.md, "Jobs"); checked before the job is queued.
    #[serde(default = "empty_object")]
    #[schema(value_type = Object)]
    pub params: Value,
}

fn empty_object() -> Value {
    Value::Object(serde_json::Map::new())
}

/// Where a job is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobStatus {
    /// Waiting for a worker (also after an interrupted run).
    Queued,
    /// Claimed by a worker, which holds its lease.
    Running,
    /// Finished; `GET /jobs/{id}/result` answers.
    Succeeded,
    /// Finished with an error (`error`).
    Failed,
    /// Cancelled before or while running.
    Cancelled,
}

impl JobStatus {
    /// Every status.
    pub const ALL: [JobStatus; 5] =
        [JobStatus::Queued, JobStatus::Running, JobStatus::Succeeded, JobStatus::Failed, JobStatus::Cancelled];

    /// The lowercase name used on the wire and in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    /// Whether the job will not change any more.
    pub fn is_final(self) -> bool {
        matches!(self, JobStatus::Succeeded | JobStatus::Failed | JobStatus::Cancelled)
    }
}

impl fmt::Display for JobStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// An unknown status name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown job status {0:?}: expected one of queued, running, succeeded, failed, cancelled")]
pub struct UnknownStatus(pub String);

impl FromStr for JobStatus {
    type Err = UnknownStatus;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        JobStatus::ALL.into_iter().find(|k| k.as_str() == s).ok_or_else(|| UnknownStatus(s.to_string()))
    }
}

/// Why a job failed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct JobError {
    /// Short summary, e.g. `cannot calibrate`.
    pub title: String,
    /// What went wrong, for a person.
    pub detail: String,
}

/// A job, as `GET /api/v1/jobs/{id}` answers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Job {
    /// Identifier.
    pub id: i64,
    /// Kind, e.g. `pivot_calibration`.
    pub kind: String,
    /// Where the job is.
    pub status: JobStatus,
    /// Fraction done, 0 to 1 (back to 0 when an interrupted run is re-queued).
    pub progress: f64,
    /// What the job is doing now, e.g. `leave-one-out`; `null` before it starts.
    pub stage: Option<String>,
    /// The parameters as they run: the submitted ones with defaults filled in
    /// (e.g. `seed`), so that the job can be re-run identically.
    #[schema(value_type = Object)]
    pub params: Value,
    /// When it was submitted, RFC 3339 UTC.
    pub created_at: String,
    /// When its last run started.
    pub started_at: Option<String>,
    /// When it finished.
    pub finished_at: Option<String>,
    /// Why it failed; `null` unless `status` is `failed`.
    pub error: Option<JobError>,
}

/// `GET /api/v1/jobs` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobList {
    /// Matching jobs, newest first.
    pub jobs: Vec<Job>,
}

/// The data of a `progress` server-sent event of `GET /api/v1/jobs/{id}/events`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobProgress {
    /// Fraction done, 0 to 1.
    pub progress: f64,
    /// Current stage.
    pub stage: Option<String>,
}

/// Result of `synthesize_session`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SynthesizeSessionResult {
    /// Id of the stored session (`GET /api/v1/sessions/{id}`).
    pub session: i64,
    /// Frames stored.
    pub frames: usize,
    /// Fraction of (frame, marker) pairs seen (1 for a pose session).
    pub seen_fraction: f64,
    /// The visibility cone half-angle applied, degrees: the smaller of the
    /// requested `visibility_cone_deg` and the tool's `max_marker_angle_deg`;
    /// `null` when every marker was seen.
    pub visibility_cone_deg: Option<f64>,
}

/// Per-axis values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Xyz {
    /// Tracker X.
    pub x: f64,
    /// Tracker Y.
    pub y: f64,
    /// Tracker Z.
    pub z: f64,
}

/// Pearson coefficients of the error along X, Y, Z against one variable
/// (`null` where undefined, e.g. a constant variable).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct AxisCorrelation {
    /// corr(e_x, variable).
    pub x: Option<f64>,
    /// corr(e_y, variable).
    pub y: Option<f64>,
    /// corr(e_z, variable).
    pub z: Option<f64>,
}

/// Correlations of the leave-one-out error with the marker state (paper §6.1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Correlations {
    /// Against θ.
    pub theta: AxisCorrelation,
    /// Against φ.
    pub phi: AxisCorrelation,
    /// Against the marker's tracker x.
    pub x: AxisCorrelation,
    /// Against the marker's tracker y.
    pub y: AxisCorrelation,
    /// Against the marker's tracker z.
    pub z: AxisCorrelation,
    /// Against its speed.
    pub speed: AxisCorrelation,
}

/// One leave-one-out FLE sample, for plotting (paper Fig. 7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LooPoint {
    /// θ, degrees.
    pub theta: f64,
    /// φ, degrees.
    pub phi: f64,
    /// `x_m − x_rb,loo`, tracker axes, mm.
    pub error: [f64; 3],
}

/// The random-part estimate of a `fit_error_model` run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RandomDiagnostics {
    /// Frames of the random session with every marker seen that took part.
    pub frames_used: usize,
    /// Per-axis σ of the estimated covariance, mm.
    pub sigma_mm: Xyz,
    /// Largest condition number of the per-marker FRE → FLE systems.
    pub worst_condition: f64,
}

/// Diagnostics of a `fit_error_model` run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FitDiagnostics {
    /// Method used.
    pub method: EstimationMethod,
    /// Reference geometry used.
    pub reference: ReferenceGeometry,
    /// Marker samples the systematic function was fitted to.
    pub samples: usize,
    /// Frames of the systematic session that took part.
    pub frames_used: usize,
    /// RMS of the fit residuals per axis, mm.
    pub residual_rms_mm: Xyz,
    /// Correlations of the leave-one-out error with θ, φ, x, y, z and speed.
    pub correlations: Correlations,
    /// The random part's estimate.
    pub random: RandomDiagnostics,
    /// At most 2000 leave-one-out samples, every k-th in (frame, marker)
    /// order, for the Fig. 7 plot.
    pub loo_samples: Vec<LooPoint>,
    /// Remarks for the user (e.g. on the unobservable constant term).
    pub notes: Vec<String>,
}

/// Result of `fit_error_model`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FitErrorModelResult {
    /// Id of the stored model (`GET /api/v1/models/{id}`).
    pub model_id: i64,
    /// Its version for the tracker (1, 2, …).
    pub version: i64,
    /// Whether it was made the tracker's active model.
    pub activated: bool,
    /// The model JSON (format of `reference/table3-model.json`).
    #[schema(value_type = Object)]
    pub model: Value,
    /// How well it fits.
    pub diagnostics: FitDiagnostics,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuses_round_trip() {
        for s in JobStatus::ALL {
            assert_eq!(s.as_str().parse::<JobStatus>().unwrap(), s);
            assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
        }
        assert!("done".parse::<JobStatus>().is_err());
    }

    #[test]
    fn physical_bounds_of_points_and_distances() {
        assert_eq!(check_point_mm("divot", &[-235.0, -140.0, -2206.0]), None);
        assert_eq!(check_point_mm("divot", &[1e308, 0.0, 0.0]).unwrap().field, "divot");
        assert!(check_point_mm("divot", &[0.0, f64::NAN, 0.0]).is_some());
        assert_eq!(check_distances_mm("d", &[0.0, 30.0, -300.0]), None);
        assert_eq!(check_distances_mm("d", &[0.0, -1e308]).unwrap().field, "d[1]");
    }

    #[test]
    fn params_default_to_an_object() {
        let job: NewJob = serde_json::from_str(r#"{"kind": "reproduce_paper"}"#).unwrap();
        assert!(job.params.is_object());
        assert!(serde_json::from_str::<NewJob>(r#"{"kind": "x", "parms": {}}"#).is_err());
    }
}
