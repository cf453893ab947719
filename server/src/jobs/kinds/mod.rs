//! One module per job kind (docs/api.md, "Jobs"). Each has
//!
//! * `validate(params, db)`, called by `POST /jobs` before queuing: parses the
//!   params (400 for wrong types, unknown or missing fields), checks that the
//!   sessions, tools, trackers and models they name exist (404) and that they
//!   can run (422, incl. the bounds of docs/api.md), and returns the params with
//!   every default filled in — what is stored and what `run` gets, so that a
//!   re-run after an interruption computes exactly the same thing;
//! * `run(ctx, params)`: loads what it needs, calls core on rayon
//!   ([`JobContext::compute`]), stores what it creates, and returns the
//!   result JSON. No mathematics here.
//!
//! Kinds with randomness take `seed` (an unsigned 64-bit integer), default 0.

pub mod common;
pub mod fit_error_model;
pub mod pivot_calibration;
pub mod reference_body;
pub mod simulations;
pub mod synthesize_session;

use super::{Failure, JobContext};
use crate::services::Error;
use crate::store::Db;
use serde_json::Value;
use trackerr_api::job::JOB_KINDS;

/// Params checked and normalised by a kind's `validate`.
#[derive(Debug, Clone, PartialEq)]
pub struct Validated {
    /// The params with defaults filled in (stored, and given to `run`).
    pub params: Value,
    /// The seed, for kinds with randomness.
    pub seed: Option<u64>,
}

/// Checks `params` of `kind` before the job is queued.
pub async fn validate(kind: &str, params: Value, db: &Db) -> Result<Validated, Error> {
    if !params.is_object() {
        return Err(Error::malformed("params", "must be a JSON object"));
    }
    match kind {
        "pivot_calibration" => pivot_calibration::validate(params, db).await,
        "reference_body" => reference_body::validate(params, db).await,
        "fit_error_model" => fit_error_model::validate(params, db).await,
        "synthesize_session" => synthesize_session::validate(params, db).await,
        "simulate_calibration" => simulations::validate_calibration(params, db).await,
        "simulate_visibility" => simulations::validate_visibility(params, db).await,
        "simulate_laparoscope" => simulations::validate_laparoscope(params, db).await,
        "validate_estimation" => simulations::validate_estimation(params, db).await,
        "reproduce_paper" => simulations::validate_reproduce(params, db).await,
        other => Err(Error::field("kind", format!("unknown job kind {other:?}; known: {}", JOB_KINDS.join(", ")))),
    }
}

/// Runs a claimed job of `kind` with its stored (normalised) params.
pub async fn run(kind: &str, ctx: &JobContext, params: Value) -> Result<Value, Failure> {
    match kind {
        "pivot_calibration" => pivot_calibration::run(ctx, params).await,
        "reference_body" => reference_body::run(ctx, params).await,
        "fit_error_model" => fit_error_model::run(ctx, params).await,
        "synthesize_session" => synthesize_session::run(ctx, params).await,
        "simulate_calibration" => simulations::run_calibration(ctx, params).await,
        "simulate_laparoscope" => simulations::run_laparoscope(ctx, params).await,
        "simulate_visibility" => simulations::run_visibility(ctx, params).await,
        "validate_estimation" => simulations::run_estimation(ctx, params).await,
        "reproduce_paper" => simulations::run_reproduce(ctx, params).await,
        other => Err(Failure::failed("unknown job kind", format!("this server does not run {other:?} jobs"))),
    }
}
