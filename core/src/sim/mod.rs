//! Monte-Carlo simulations of the paper's §8 (docs/method.md §5 "Calibration
//! Monte-Carlo" and "Laparoscope", §7 claims R5–R7), on a deterministic
//! parallel driver ([`parallel`]): every result is bit-for-bit reproducible
//! from (parameters, seed) whatever the number of threads.

pub mod calibration;
pub mod laparoscope;
pub mod normal;
pub mod parallel;
pub mod reproduce;
pub mod validation;
pub mod visibility;

pub use parallel::{Cancelled, Progress};

use crate::model::ModelError;
use crate::pivot::PivotError;
use crate::registration::RegistrationError;

/// Why a simulation did not produce a result (never a NaN result).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The progress callback asked to stop ([`parallel`], for the job runner).
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
    /// A parameter is out of range or inconsistent.
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter {
        /// Parameter name as in docs/api.md.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// An error model cannot be used.
    #[error("model {label:?}: {source}")]
    Model {
        /// The model's label.
        label: String,
        /// The validation error.
        source: ModelError,
    },
    /// A tool lacks something the simulation needs (normals, a tip, a target).
    #[error("tool {tool:?}: {reason}")]
    Tool {
        /// Tool name.
        tool: String,
        /// What is missing.
        reason: String,
    },
    /// A simulated frame could not be registered (docs/method.md §3.1).
    #[error("registration of a simulated frame failed: {0}")]
    Registration(#[from] RegistrationError),
    /// A simulated calibration was refused (docs/method.md §3.3).
    #[error("simulated pivot calibration failed: {0}")]
    Pivot(#[from] PivotError),
    /// An estimation step (synthesis, random FLE, leave-one-out, fit,
    /// reference body, joint fit, correction) failed ([`validation`], docs/method.md §3).
    #[error(transparent)]
    Estimation(#[from] validation::EstimationError),
}

/// Validates every model of a simulation, naming the one at fault.
pub(crate) fn validate_models(models: &[(String, crate::model::ErrorModel)]) -> Result<(), SimError> {
    if models.is_empty() {
        return Err(SimError::InvalidParameter { name: "models", reason: "at least one model is needed".into() });
    }
    for (label, m) in models {
        m.validate().map_err(|source| SimError::Model { label: label.clone(), source })?;
    }
    Ok(())
}

/// Summary statistics of a sample (docs/api.md `{mean, median, sd}`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Arithmetic mean.
    pub mean: f64,
    /// Median (mean of the two middle values for an even count).
    pub median: f64,
    /// Sample standard deviation (divisor n − 1; 0 for a single value).
    pub sd: f64,
}

impl Summary {
    /// Statistics of a non-empty, finite sample (the caller guarantees both).
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        debug_assert!(n > 0);
        let mean = values.iter().sum::<f64>() / n as f64;
        let ss: f64 = values.iter().map(|v| (v - mean) * (v - mean)).sum();
        let sd = if n > 1 { (ss / (n - 1) as f64).sqrt() } else { 0.0 };
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let median = if n % 2 == 1 { sorted[n / 2] } else { 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]) };
        Self { mean, median, sd }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary() {
        let s = Summary::of(&[1.0, 4.0, 2.0, 3.0]);
        assert_eq!(s.mean, 2.5);
        assert_eq!(s.median, 2.5);
        assert!((s.sd - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert_eq!(Summary::of(&[7.0]).sd, 0.0);
    }
}
