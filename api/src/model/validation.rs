//! Validation of the models and labels the API accepts (docs/api.md, "Error
//! models"): the checks of [`ErrorModel::validate`], then the physical bounds
//! of a model's numbers and the length limits of its texts and of a model
//! reference's label. Every refusal is a [`FieldError`] naming the field as in
//! the model JSON.

use super::wire::ModelRef;
use crate::problem::FieldError;
use trackerr_core::model::ErrorModel;

/// Longest accepted model label, in bytes.
pub const MAX_LABEL_LEN: usize = 128;
/// Longest accepted model `name`, in bytes.
pub const MAX_MODEL_NAME_LEN: usize = 128;
/// Longest accepted model `description`, in bytes.
pub const MAX_MODEL_DESCRIPTION_LEN: usize = 10_000;

/// Largest magnitude of a random-part covariance entry, mm². The FLE of an
/// optical tracker is about 0.1–0.3 mm RMS (σ² ≈ 0.01–0.1 mm²); 100 mm²
/// (σ = 10 mm) is far beyond any working tracker, and bounding the entries
/// keeps every simulated position and sum of squares finite (a 1e300 mm²
/// covariance makes the simulations produce only `null`s).
pub const MAX_COVARIANCE_MM2: f64 = 100.0;
/// Largest magnitude of the systematic error `f(θ, φ)` anywhere on the
/// model's domain, mm: the paper's systematic errors are below 1 mm, and
/// 100 mm is more than the size of a marker body, so a larger value is a
/// mistake (e.g. coefficients in the wrong unit), not a tracker.
pub const MAX_SYSTEMATIC_MM: f64 = 100.0;
/// Largest magnitude of a domain bound, degrees: θ and φ are angles of the
/// marker normal to the camera, within ±180°.
pub const MAX_DOMAIN_DEG: f64 = 180.0;

/// Points of each axis of the grid on which [`physical_bounds`] evaluates
/// the systematic function.
const SYSTEMATIC_GRID: usize = 13;

/// The refusals of a model that [`ErrorModel::validate`] accepts but whose
/// numbers are beyond the physical bounds above ([`MAX_COVARIANCE_MM2`],
/// [`MAX_SYSTEMATIC_MM`] on a grid of the domain, [`MAX_DOMAIN_DEG`]).
pub fn physical_bounds(model: &ErrorModel) -> Vec<FieldError> {
    let mut errors = Vec::new();
    if let Some(r) = &model.random {
        for (i, row) in r.covariance.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                if v.abs() > MAX_COVARIANCE_MM2 {
                    errors.push(FieldError::new(
                        format!("random.covariance[{i}][{j}]"),
                        format!("must be at most {MAX_COVARIANCE_MM2} mm² in magnitude (σ ≤ 10 mm), got {v:e}"),
                    ));
                }
            }
        }
    }
    if let Some(s) = &model.systematic {
        let d = &s.domain;
        if d.theta.iter().chain(&d.phi).any(|v| v.abs() > MAX_DOMAIN_DEG) {
            errors.push(FieldError::new("systematic.domain", format!("angles must be within ±{MAX_DOMAIN_DEG}°")));
            return errors;
        }
        let at = |r: &[f64; 2], k: usize| r[0] + (r[1] - r[0]) * k as f64 / (SYSTEMATIC_GRID - 1) as f64;
        let largest = (0..SYSTEMATIC_GRID)
            .flat_map(|a| (0..SYSTEMATIC_GRID).map(move |b| (a, b)))
            .map(|(a, b)| s.eval(at(&d.theta, a), at(&d.phi, b)).amax())
            .fold(0.0, |m: f64, v| if v.is_nan() { f64::INFINITY } else { m.max(v) });
        if largest > MAX_SYSTEMATIC_MM {
            errors.push(FieldError::new(
                "systematic.coefficients",
                format!("f(θ, φ) reaches {largest:e} mm on the domain; at most {MAX_SYSTEMATIC_MM} mm is accepted"),
            ));
        }
    }
    errors
}

/// Every reason to refuse a model for import or use (empty when acceptable):
/// [`ErrorModel::validate`], the [`physical_bounds`], and length limits of
/// `name` and `description`.
/// Fields are named as in the model JSON, e.g. `systematic.coefficients.x[3]`.
pub fn validate_model(model: &ErrorModel) -> Vec<FieldError> {
    let mut errors = Vec::new();
    if model.name.as_ref().is_some_and(|n| n.len() > MAX_MODEL_NAME_LEN) {
        errors.push(FieldError::new("name", format!("must be at most {MAX_MODEL_NAME_LEN} bytes")));
    }
    if model.description.as_ref().is_some_and(|d| d.len() > MAX_MODEL_DESCRIPTION_LEN) {
        errors.push(FieldError::new("description", format!("must be at most {MAX_MODEL_DESCRIPTION_LEN} bytes")));
    }
    match model.validate() {
        Err(e) => errors.push(FieldError::new(e.field, e.message)),
        Ok(()) => errors.extend(physical_bounds(model)),
    }
    errors
}

impl ModelRef {
    /// The refusal of a given label that is empty or longer than [`MAX_LABEL_LEN`].
    pub fn check_label(&self) -> Option<FieldError> {
        let label = self.label.as_ref()?;
        (label.trim().is_empty() || label.len() > MAX_LABEL_LEN)
            .then(|| FieldError::new("label", format!("must be 1 to {MAX_LABEL_LEN} bytes, not blank")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fields(errors: &[FieldError]) -> Vec<&str> {
        errors.iter().map(|e| e.field.as_str()).collect()
    }

    #[test]
    fn the_reference_model_is_within_every_bound() {
        assert!(validate_model(&ErrorModel::paper_table3()).is_empty());
    }

    #[test]
    fn each_bound_names_its_field() {
        let mut m = ErrorModel::paper_table3();
        m.random.as_mut().unwrap().covariance[2][2] = 2.0 * MAX_COVARIANCE_MM2;
        assert_eq!(fields(&validate_model(&m)), ["random.covariance[2][2]"]);

        let mut m = ErrorModel::paper_table3();
        for c in &mut m.systematic.as_mut().unwrap().coefficients.z {
            *c *= 1e6;
        }
        assert_eq!(fields(&validate_model(&m)), ["systematic.coefficients"]);

        let mut m = ErrorModel::paper_table3();
        m.systematic.as_mut().unwrap().domain.theta = [-MAX_DOMAIN_DEG - 10.0, 10.0];
        assert_eq!(fields(&validate_model(&m)), ["systematic.domain"]);

        let mut m = ErrorModel::paper_table3();
        m.name = Some("x".repeat(MAX_MODEL_NAME_LEN + 1));
        m.description = Some("y".repeat(MAX_MODEL_DESCRIPTION_LEN + 1));
        assert_eq!(fields(&validate_model(&m)), ["name", "description"]);
    }

    #[test]
    fn labels_are_1_to_128_bytes_and_not_blank() {
        let with = |label: String| ModelRef::model_id(1).with_label(label).check_label();
        assert!(ModelRef::model_id(1).check_label().is_none());
        assert!(with("a".repeat(MAX_LABEL_LEN)).is_none());
        assert_eq!(with("a".repeat(MAX_LABEL_LEN + 1)).map(|e| e.field), Some("label".into()));
        assert!(with(String::new()).is_some());
        assert!(with(" \t".into()).is_some());
    }
}
