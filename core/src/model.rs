//! The two-component error model of the paper (§6): a systematic part
//! `f(θ, φ)`, a polynomial per tracker axis (eq. 17, docs/method.md §4), and a
//! random part, a zero-mean normal with a full 3×3 covariance (§6.1.1).
//!
//! The serde shape is the JSON of `reference/table3-model.json`: terms are
//! named by their exponents, never a bare coefficient array.

use crate::geometry::{Mat3, Vec3};
use serde::{Deserialize, Serialize};

/// One polynomial term `θ^theta · φ^phi` (angles in degrees).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Term {
    /// Exponent of θ.
    pub theta: u32,
    /// Exponent of φ.
    pub phi: u32,
}

impl Term {
    /// `θ^a φ^b` at the given angles (degrees).
    #[inline]
    pub fn eval(&self, theta: f64, phi: f64) -> f64 {
        power(theta, self.theta) * power(phi, self.phi)
    }

    /// Whether this is the constant term, which rigid-body data cannot observe
    /// (docs/method.md §4).
    pub fn is_constant(&self) -> bool {
        self.theta == 0 && self.phi == 0
    }
}

/// `x^n` by repeated multiplication: the degrees are small (≤ 3 in the
/// paper), where this is inlined and cheaper than `powi`'s library call.
#[inline]
fn power(x: f64, n: u32) -> f64 {
    (0..n).fold(1.0, |r, _| r * x)
}

/// The ten terms of eq. 17 in the row order of the paper's Table 3
/// (docs/method.md §4): φ³, φ², φ, 1, θ³, θ², θ, φ²θ, φθ, φθ².
pub fn paper_terms() -> Vec<Term> {
    [(0, 3), (0, 2), (0, 1), (0, 0), (3, 0), (2, 0), (1, 0), (1, 2), (1, 1), (2, 1)]
        .into_iter()
        .map(|(theta, phi)| Term { theta, phi })
        .collect()
}

/// Coefficients per tracker axis, one per term.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisCoefficients {
    /// X axis coefficients (mm per deg^(a+b)).
    pub x: Vec<f64>,
    /// Y axis coefficients.
    pub y: Vec<f64>,
    /// Z axis coefficients.
    pub z: Vec<f64>,
}

impl AxisCoefficients {
    /// The coefficient vector of axis `k` (0 = X, 1 = Y, 2 = Z).
    pub fn axis(&self, k: usize) -> &[f64] {
        match k {
            0 => &self.x,
            1 => &self.y,
            _ => &self.z,
        }
    }
}

/// Range of angles (degrees) over which a systematic function was fitted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Domain {
    /// `[min, max]` of θ.
    pub theta: [f64; 2],
    /// `[min, max]` of φ.
    pub phi: [f64; 2],
}

impl Domain {
    /// The ±60° square of the paper's Table 4.
    pub fn paper() -> Self {
        Self { theta: [-60.0, 60.0], phi: [-60.0, 60.0] }
    }

    /// Whether (θ, φ) lies inside.
    pub fn contains(&self, theta: f64, phi: f64) -> bool {
        (self.theta[0]..=self.theta[1]).contains(&theta) && (self.phi[0]..=self.phi[1]).contains(&phi)
    }

    /// (θ, φ) clamped into the domain, each angle to its own range
    /// (docs/method.md §4, "Domain"). A NaN angle stays NaN.
    pub fn clamp(&self, theta: f64, phi: f64) -> (f64, f64) {
        (theta.clamp(self.theta[0], self.theta[1]), phi.clamp(self.phi[0], self.phi[1]))
    }
}

/// The systematic function `f(θ, φ) = Σ_t c_{k,t} θ^a φ^b` per axis k
/// (paper eq. 17), known only on its `domain`: [`Systematic::eval`] clamps
/// θ and φ to it (docs/method.md §4, "Domain").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Systematic {
    /// Always `"polynomial"`.
    pub kind: String,
    /// The terms, in coefficient order.
    pub terms: Vec<Term>,
    /// One coefficient per term and axis.
    pub coefficients: AxisCoefficients,
    /// Where the function was fitted.
    pub domain: Domain,
}

impl Systematic {
    /// A polynomial from terms and per-axis coefficients.
    pub fn new(terms: Vec<Term>, coefficients: AxisCoefficients, domain: Domain) -> Self {
        Self { kind: "polynomial".into(), terms, coefficients, domain }
    }

    /// `f(θ, φ)` in mm, tracker axes (eq. 17), with θ and φ clamped to the
    /// domain first (docs/method.md §4, "Domain"): every simulation,
    /// correction and prediction evaluates f this way.
    pub fn eval(&self, theta: f64, phi: f64) -> Vec3 {
        let (theta, phi) = self.domain.clamp(theta, phi);
        self.eval_polynomial(theta, phi)
    }

    /// Whether evaluating f at (θ, φ) needs the clamp of [`Systematic::eval`].
    pub fn clamps(&self, theta: f64, phi: f64) -> bool {
        !self.domain.contains(theta, phi)
    }

    /// The polynomial of eq. 17 itself, extrapolated outside the domain. Only
    /// for comparing two functions over a fixed square, as Table 4 does
    /// (docs/method.md §7, R2); never for a marker's error.
    pub fn eval_polynomial(&self, theta: f64, phi: f64) -> Vec3 {
        let mut f = Vec3::zeros();
        for (t, term) in self.terms.iter().enumerate() {
            let v = term.eval(theta, phi);
            f.x += self.coefficients.x[t] * v;
            f.y += self.coefficients.y[t] * v;
            f.z += self.coefficients.z[t] * v;
        }
        f
    }

    /// The polynomial without its constant term: the part rigid-body data
    /// can see (docs/method.md §4). Like [`Systematic::eval_polynomial`], for
    /// comparing functions (Table 4), so not clamped.
    pub fn eval_shape(&self, theta: f64, phi: f64) -> Vec3 {
        let mut f = self.eval_polynomial(theta, phi);
        for (t, term) in self.terms.iter().enumerate() {
            if term.is_constant() {
                f -= Vec3::new(self.coefficients.x[t], self.coefficients.y[t], self.coefficients.z[t]);
            }
        }
        f
    }

    /// Checks that there is one finite coefficient per term on each axis and
    /// no repeated term.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.kind != "polynomial" {
            return Err(ModelError::new("systematic.kind", "only \"polynomial\" is supported"));
        }
        if self.terms.is_empty() {
            return Err(ModelError::new("systematic.terms", "at least one term is needed"));
        }
        let mut seen = std::collections::HashSet::new();
        for (i, t) in self.terms.iter().enumerate() {
            if t.theta > 6 || t.phi > 6 {
                return Err(ModelError::new(format!("systematic.terms[{i}]"), "exponents above 6 are not supported"));
            }
            if !seen.insert(*t) {
                return Err(ModelError::new(format!("systematic.terms[{i}]"), "term appears twice"));
            }
        }
        for (k, name) in ["x", "y", "z"].iter().enumerate() {
            let c = self.coefficients.axis(k);
            if c.len() != self.terms.len() {
                return Err(ModelError::new(
                    format!("systematic.coefficients.{name}"),
                    format!("{} coefficients for {} terms", c.len(), self.terms.len()),
                ));
            }
            if let Some(i) = c.iter().position(|v| !v.is_finite()) {
                return Err(ModelError::new(format!("systematic.coefficients.{name}[{i}]"), "not a finite number"));
            }
        }
        let d = &self.domain;
        let ok = |r: &[f64; 2]| r[0].is_finite() && r[1].is_finite() && r[0] < r[1];
        if !ok(&d.theta) || !ok(&d.phi) {
            return Err(ModelError::new("systematic.domain", "each range must be finite with min < max"));
        }
        Ok(())
    }
}

/// The random part: zero-mean normal FLE with a full covariance (mm²) in
/// tracker coordinates (paper §6.1.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RandomPart {
    /// Always `"normal"`.
    pub kind: String,
    /// 3×3 covariance, row major, mm².
    pub covariance: [[f64; 3]; 3],
}

impl RandomPart {
    /// A normal random part with the given covariance.
    pub fn normal(covariance: Mat3) -> Self {
        let mut c = [[0.0; 3]; 3];
        for (r, row) in c.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = covariance[(r, k)];
            }
        }
        Self { kind: "normal".into(), covariance: c }
    }

    /// Independent axes with standard deviations `sigma` (mm).
    pub fn diagonal(sigma: Vec3) -> Self {
        Self::normal(Mat3::from_diagonal(&sigma.component_mul(&sigma)))
    }

    /// The covariance as a matrix.
    pub fn covariance(&self) -> Mat3 {
        Mat3::from_fn(|r, k| self.covariance[r][k])
    }

    /// Per-axis standard deviations `sqrt(diag Σ)`.
    pub fn sigma(&self) -> Vec3 {
        let c = self.covariance();
        Vec3::new(c[(0, 0)].sqrt(), c[(1, 1)].sqrt(), c[(2, 2)].sqrt())
    }

    /// A factor `L` with `L Lᵀ = Σ`, for drawing `ε = L z`, `z ~ N(0, I)`.
    /// Uses the symmetric eigen-decomposition so that a semi-definite Σ
    /// (e.g. one axis without noise) works too.
    pub fn factor(&self) -> Mat3 {
        let e = self.covariance().symmetric_eigen();
        let d = Mat3::from_diagonal(&e.eigenvalues.map(|v| v.max(0.0).sqrt()));
        e.eigenvectors * d
    }

    /// Checks that Σ is finite, symmetric (1e-12 relative) and positive semi-definite.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.kind != "normal" {
            return Err(ModelError::new("random.kind", "only \"normal\" is supported"));
        }
        let c = self.covariance();
        if !c.iter().all(|v| v.is_finite()) {
            return Err(ModelError::new("random.covariance", "not finite"));
        }
        let scale = c.abs().max().max(f64::MIN_POSITIVE);
        if (c - c.transpose()).abs().max() > 1e-12 * scale {
            return Err(ModelError::new("random.covariance", "not symmetric"));
        }
        if c.symmetric_eigenvalues().min() < -1e-12 * scale {
            return Err(ModelError::new("random.covariance", "not positive semi-definite"));
        }
        Ok(())
    }
}

/// An error model of one tracker: either part may be absent (paper §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorModel {
    /// Optional name (e.g. `paper-table3`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Optional description.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// Units: always mm and degrees.
    #[serde(default = "Units::paper")]
    pub units: Units,
    /// The systematic part `f(θ, φ)`, or `null`.
    pub systematic: Option<Systematic>,
    /// The random part, or `null`.
    pub random: Option<RandomPart>,
}

/// Units of a model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Units {
    /// `"mm"`.
    pub length: String,
    /// `"deg"`.
    pub angle: String,
}

impl Units {
    /// Millimetres and degrees (docs/method.md, units).
    pub fn paper() -> Self {
        Self { length: "mm".into(), angle: "deg".into() }
    }
}

/// A model that cannot be used, with the field at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct ModelError {
    /// JSON path of the field at fault.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl ModelError {
    fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self { field: field.into(), message: message.into() }
    }
}

/// The reference model of docs/method.md §5 (`reference/table3-model.json`):
/// Table 3's systematic function and the random part of Fig. 6.
pub const PAPER_TABLE3_JSON: &str = include_str!("../../reference/table3-model.json");

impl ErrorModel {
    /// The built-in model `paper-table3` (docs/method.md §5).
    pub fn paper_table3() -> Self {
        serde_json::from_str(PAPER_TABLE3_JSON).expect("the shipped reference model parses")
    }

    /// A model with only an independent random part of per-axis σ (mm).
    pub fn independent(sigma: Vec3) -> Self {
        Self {
            name: None,
            description: None,
            units: Units::paper(),
            systematic: None,
            random: Some(RandomPart::diagonal(sigma)),
        }
    }

    /// Checks both parts and the units.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.units.length != "mm" || self.units.angle != "deg" {
            return Err(ModelError::new("units", "units must be {\"length\": \"mm\", \"angle\": \"deg\"}"));
        }
        if let Some(s) = &self.systematic {
            s.validate()?;
        }
        if let Some(r) = &self.random {
            r.validate()?;
        }
        Ok(())
    }

    /// The systematic error `f(θ, φ)` (zero without a systematic part).
    pub fn systematic_at(&self, theta: f64, phi: f64) -> Vec3 {
        self.systematic.as_ref().map_or_else(Vec3::zeros, |s| s.eval(theta, phi))
    }
}

/// Grid step (degrees) of the Table 4 statistics: θ, φ ∈ {−60, −59.5, …, 60}.
/// With this grid the reference model gives docs/method.md §4's figures
/// (0.0407, 0.0431, 0.1337 mm); the continuous mean is 0.0401, 0.0425, 0.1324.
pub const TABLE4_GRID_STEP_DEG: f64 = 0.5;

/// Mean of `|g(θ, φ)|` per axis over the square `θ, φ ∈ [−half_range, half_range]`
/// on the inclusive grid of step [`TABLE4_GRID_STEP_DEG`] — the statistic of the
/// paper's Table 4 (mean absolute systematic error, or mean absolute
/// difference between two functions).
pub fn table4_mean_abs(g: impl Fn(f64, f64) -> Vec3, half_range_deg: f64) -> Vec3 {
    let n = (2.0 * half_range_deg / TABLE4_GRID_STEP_DEG).round() as usize;
    let mut acc = Vec3::zeros();
    for i in 0..=n {
        let theta = -half_range_deg + i as f64 * TABLE4_GRID_STEP_DEG;
        for j in 0..=n {
            let phi = -half_range_deg + j as f64 * TABLE4_GRID_STEP_DEG;
            acc += g(theta, phi).abs();
        }
    }
    acc / ((n + 1) * (n + 1)) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_model_reproduces_table4_reading() {
        // docs/method.md §4: this reading of Table 3 gives 0.0407, 0.0431, 0.1337 mm.
        let m = ErrorModel::paper_table3();
        m.validate().unwrap();
        let s = m.systematic.as_ref().unwrap();
        assert_eq!(s.terms, paper_terms());
        let a = table4_mean_abs(|t, p| s.eval(t, p), 60.0);
        eprintln!("mean |f| over ±60°: {a}");
        assert!((a.x - 0.0407).abs() < 5e-4, "{a}");
        assert!((a.y - 0.0431).abs() < 5e-4, "{a}");
        assert!((a.z - 0.1337).abs() < 5e-4, "{a}");
        let sigma = m.random.as_ref().unwrap().sigma();
        assert!((sigma - Vec3::new(0.023, 0.026, 0.110)).norm() < 1e-12);
    }

    #[test]
    fn eval_clamps_to_the_domain_and_the_polynomial_does_not() {
        // docs/method.md §4 "Domain": outside ±60° f is f at the nearest edge.
        let s = ErrorModel::paper_table3().systematic.unwrap();
        assert_eq!(s.eval(107.0, -134.0), s.eval(60.0, -60.0));
        assert_eq!(s.eval(30.0, 90.0), s.eval(30.0, 60.0));
        assert_eq!(s.eval(20.0, -10.0), s.eval_polynomial(20.0, -10.0));
        assert!(s.clamps(60.5, 0.0) && s.clamps(0.0, -61.0) && !s.clamps(60.0, -60.0));
        // The runaway the clamp prevents (the old laparoscope poses' worst IRED).
        assert!(s.eval_polynomial(107.0, -134.0).norm() > 1.0);
        assert!(s.eval(107.0, -134.0).norm() < 0.5);
    }

    #[test]
    fn round_trips_the_json() {
        // Same numbers (integers in the file come back as floats).
        let m = ErrorModel::paper_table3();
        let again: ErrorModel = serde_json::from_value(serde_json::to_value(&m).unwrap()).unwrap();
        assert_eq!(again, m);
        let v: serde_json::Value = serde_json::from_str(PAPER_TABLE3_JSON).unwrap();
        assert_eq!(
            serde_json::to_string(&m).unwrap(),
            serde_json::to_string(&serde_json::from_value::<ErrorModel>(v).unwrap()).unwrap()
        );
    }

    #[test]
    fn factor_reproduces_covariance() {
        let r = RandomPart::normal(Mat3::new(4.0, 1.0, 0.0, 1.0, 3.0, 0.5, 0.0, 0.5, 2.0));
        let l = r.factor();
        assert!((l * l.transpose() - r.covariance()).abs().max() < 1e-12);
        assert!(RandomPart::normal(Mat3::new(1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0)).validate().is_err());
    }

    #[test]
    fn shape_drops_constant() {
        let s = ErrorModel::paper_table3().systematic.unwrap();
        assert!((s.eval_shape(0.0, 0.0)).norm() < 1e-15);
        assert!((s.eval(0.0, 0.0) - Vec3::new(-0.00046, -0.0029, -0.095)).norm() < 1e-15);
    }
}
