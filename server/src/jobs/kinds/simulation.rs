//! What the simulation kinds share (docs/method.md §5, §7): the bounds on
//! the models they compare, model lists resolved once, and the mapping of a
//! core simulation error to a failed or stopped job.

use super::common;
use crate::jobs::{Failure, Progress};
use crate::services::Error;
use crate::store::Db;
use std::collections::HashSet;
use trackerr_api::model::ModelRef;
use trackerr_core::model::ErrorModel;
use trackerr_core::sim::SimError;

/// Most models one simulation compares.
pub const MAX_MODELS: usize = 32;
/// Most collars one laparoscope simulation compares.
pub const MAX_COLLARS: usize = 16;
/// Most distances of a laparoscope distance sweep.
pub const MAX_DISTANCES: usize = 1000;
/// Most (repeat × model) calibrations of one job.
pub const MAX_CALIBRATIONS: u64 = 4_000_000;

/// `Output`, the result of the kind `$kind`: the core simulation's `$inner`
/// as computed, serialised as it is (its fields are documented in
/// docs/api.md, "Jobs"); in the OpenAPI document an object named `$name`.
macro_rules! core_result {
    ($name:ident, $inner:ty, $kind:literal) => {
        #[doc = concat!("Result of `", $kind, "`: the core simulation's result as computed (docs/api.md, \"Jobs\").")]
        #[derive(Debug, serde::Serialize)]
        #[serde(transparent)]
        pub struct Output(pub $inner);

        impl utoipa::PartialSchema for Output {
            fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
                utoipa::openapi::schema::ObjectBuilder::new()
                    .schema_type(utoipa::openapi::schema::Type::Object)
                    .description(Some(concat!("Result of `", $kind, "` (docs/api.md, \"Jobs\").")))
                    .into()
            }
        }

        impl utoipa::ToSchema for Output {
            fn name() -> std::borrow::Cow<'static, str> {
                std::borrow::Cow::Borrowed(stringify!($name))
            }
        }
    };
}
pub(super) use core_result;

pub(super) fn default_seed() -> u64 {
    0
}

/// Resolves and checks a list of model references: 1 to [`MAX_MODELS`],
/// distinct labels. Returns the labels.
pub(super) async fn check_models(db: &Db, models: &[ModelRef], field: &str) -> Result<Vec<String>, Error> {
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

/// Resolves the model references of a stored job (run time).
pub(super) async fn load_models(db: &Db, models: &[ModelRef]) -> Result<Vec<(String, ErrorModel)>, Failure> {
    let mut out = Vec::with_capacity(models.len());
    for (i, r) in models.iter().enumerate() {
        out.push(common::resolve_model(db, None, r, i, "").await?);
    }
    Ok(out)
}

/// Maps a core simulation error: a cancel seen through the progress hook
/// becomes the checkpoint stop, anything else a failed job.
pub(super) fn sim_failure(e: SimError, progress: &Progress) -> Failure {
    match e {
        SimError::Cancelled(_) => match progress.check() {
            Err(stop) => Failure::Stopped(stop),
            Ok(()) => Failure::failed("simulation stopped", "the simulation was stopped"),
        },
        other => Failure::failed("simulation failed", other.to_string()),
    }
}
