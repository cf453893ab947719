//! The joint estimation problem (`joint` module docs, "Model";
//! docs/joint-estimation.md, "Formulation"): the options and inputs checked,
//! the frames and markers that take part, the layout of the unknowns
//! `b = (p of estimated markers, c_x, c_y, c_z)` (the coefficients of paper
//! eq. 17, docs/method.md §4, in scaled angles), the current estimate, the
//! starting poses (each frame registered onto the nominal, docs/method.md
//! §3.1) and the public [`JointFit`] assembled at the end.

use super::gauge::step_basis;
use super::linearise::{angle_domain, residual_stats};
use super::{Gauge, Information, JointError, JointFit, JointOptions};
use crate::frames::MarkerFrames;
use crate::geometry::{Mat3, Rigid, Vec3, centroid};
use crate::model::{AxisCoefficients, Domain, Systematic, Term};
use crate::registration::register_pairs;
use nalgebra::DMatrix;

pub(super) fn validate_options(o: &JointOptions) -> Result<(), JointError> {
    let bad = |name, reason: &str| Err(JointError::InvalidOption { name, reason: reason.into() });
    if o.min_markers < 3 {
        return bad("min_markers", "at least 3 markers are needed to register a frame");
    }
    if !(o.tolerance.is_finite() && o.tolerance > 0.0) {
        return bad("tolerance", "must be finite and positive");
    }
    if !(o.angle_scale_deg.is_finite() && o.angle_scale_deg > 0.0) {
        return bad("angle_scale_deg", "must be finite and positive");
    }
    let non_negative = |v: f64| v.is_finite() && v >= 0.0;
    if !non_negative(o.initial_damping) || !non_negative(o.rcond) {
        return bad("initial_damping/rcond", "must be finite and non-negative");
    }
    let mut seen = std::collections::HashSet::new();
    if o.terms.iter().any(|t| !seen.insert(*t)) {
        return bad("terms", "a term appears twice");
    }
    if o.terms.iter().any(|t| t.theta > 6 || t.phi > 6) {
        return bad("terms", "exponents above 6 are not supported");
    }
    if o.terms.iter().all(Term::is_constant) {
        return bad("terms", "no term other than the constant: nothing to estimate");
    }
    Ok(())
}

/// Fixed data of one fit: geometry, normals, which frames and markers take
/// part, and the parameter layout `b = (p of estimated markers, c_x, c_y, c_z)`.
pub(super) struct Problem {
    nominal: Vec<Vec3>,
    pub(super) normals: Vec<Vec3>,
    /// Centroid of the nominal geometry (rotation centre of the poses).
    pub(super) center: Vec3,
    pub(super) frames_used: Vec<usize>,
    /// Parameter slot of each marker's position, `None` when not estimated.
    pub(super) slot: Vec<Option<usize>>,
    pub(super) n_body: usize,
    /// Exponents of the estimated (non-constant) terms.
    pub(super) free: Vec<Term>,
    /// Index in `free` of each option term (`None` for the constant).
    free_index: Vec<Option<usize>>,
    terms: Vec<Term>,
    pub(super) scale: f64,
    /// Basis (columns) of the gauge-free step subspace of `b`.
    pub(super) basis: DMatrix<f64>,
    fix_body: bool,
    pub(super) gauge: Gauge,
    pub(super) rcond: f64,
    pub(super) initial_damping: f64,
}

impl Problem {
    pub(super) fn new(
        nominal: &[Vec3],
        normals: &[Vec3],
        frames: &MarkerFrames,
        o: &JointOptions,
    ) -> Result<Self, JointError> {
        let m = nominal.len();
        if normals.len() != m || frames.n_markers != m {
            return Err(JointError::LengthMismatch { nominal: m, normals: normals.len(), frames: frames.n_markers });
        }
        let normals = unit_normals(normals)?;
        if nominal.iter().any(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(JointError::NonFinite("nominal geometry".into()));
        }
        let frames_used = usable_frames(nominal, frames, o.min_markers)?;
        let slot = marker_slots(frames, &frames_used, o.fix_body);
        let n_body = 3 * slot.iter().flatten().count();
        let free: Vec<Term> = o.terms.iter().copied().filter(|t| !t.is_constant()).collect();
        let free_index = o.terms.iter().map(|t| free.iter().position(|f| f == t)).collect();
        let basis = step_basis(nominal, &slot, n_body, 3 * free.len(), o.gauge)?;
        Ok(Self {
            nominal: nominal.to_vec(),
            normals,
            center: centroid(nominal),
            frames_used,
            slot,
            n_body,
            free,
            free_index,
            terms: o.terms.clone(),
            scale: o.angle_scale_deg,
            basis,
            fix_body: o.fix_body,
            gauge: o.gauge,
            rcond: o.rcond,
            initial_damping: o.initial_damping,
        })
    }

    /// Number of parameters in `b`.
    pub(super) fn n_params(&self) -> usize {
        self.n_body + 3 * self.free.len()
    }

    /// Offset of axis `k`'s coefficients in `b`.
    pub(super) fn coef_offset(&self, k: usize) -> usize {
        self.n_body + k * self.free.len()
    }

    /// Poses by registering each used frame onto the nominal; `f = 0`.
    pub(super) fn initial_state(&self, frames: &MarkerFrames) -> Result<State, JointError> {
        let mut rot = Vec::with_capacity(self.frames_used.len());
        let mut origin = Vec::with_capacity(self.frames_used.len());
        for &j in &self.frames_used {
            let t = register_frame(&self.nominal, frames, j)
                .ok_or_else(|| JointError::Singular(format!("frame {j} does not register")))?;
            rot.push(t.rotation);
            origin.push(t.apply(&self.center));
        }
        Ok(State { body: self.nominal.clone(), rot, origin, coef: vec![0.0; 3 * self.free.len()] })
    }

    /// Assembles the public result.
    pub(super) fn result(
        &self,
        frames: &MarkerFrames,
        state: State,
        converged: bool,
        iterations: usize,
        dropped: usize,
        information: Information,
    ) -> JointFit {
        let (rms, cov, samples) = residual_stats(self, frames, &state);
        let poses = state
            .rot
            .iter()
            .zip(&state.origin)
            .map(|(r, o)| Rigid { rotation: *r, translation: o - r * self.center })
            .collect();
        let fixed_markers = (0..self.nominal.len()).filter(|&i| self.slot[i].is_none()).collect();
        let systematic = self.systematic(&state.coef, angle_domain(self, frames, &state));
        let unobservable_terms = self.terms.iter().copied().filter(Term::is_constant).collect();
        let nominal_to_body = self.nominal_to_body(&state.body);
        JointFit {
            frame_rotation_deg: rotation_angle_deg(&nominal_to_body.rotation),
            nominal_to_body,
            body: state.body,
            poses,
            frames_used: self.frames_used.clone(),
            fixed_markers: if self.fix_body { Vec::new() } else { fixed_markers },
            systematic,
            unobservable_terms,
            iterations,
            converged,
            residual_rms: rms,
            residual_covariance: cov,
            samples,
            dropped_directions: dropped,
            information,
        }
    }

    /// Registration of the estimated markers' nominal positions onto the fit.
    fn nominal_to_body(&self, body: &[Vec3]) -> Rigid {
        let pairs: Vec<(Vec3, Vec3)> =
            (0..body.len()).filter(|&i| self.slot[i].is_some()).map(|i| (self.nominal[i], body[i])).collect();
        register_pairs(pairs.iter().map(|(a, b)| (a, b))).unwrap_or_else(|_| Rigid::identity())
    }

    /// Per-degree coefficients in the option's term order (constant = 0) from
    /// scaled coefficients in `b` layout.
    pub(super) fn axis_coefficients(&self, coef: &[f64], per_degree: bool) -> AxisCoefficients {
        let nf = self.free.len();
        let axis = |k: usize| -> Vec<f64> {
            self.free_index
                .iter()
                .zip(&self.terms)
                .map(|(fi, t)| match fi {
                    Some(f) if per_degree => coef[k * nf + f] / self.scale.powi((t.theta + t.phi) as i32),
                    Some(f) => coef[k * nf + f],
                    None => 0.0,
                })
                .collect()
        };
        AxisCoefficients { x: axis(0), y: axis(1), z: axis(2) }
    }

    fn systematic(&self, coef: &[f64], domain: Domain) -> Systematic {
        Systematic::new(self.terms.clone(), self.axis_coefficients(coef, true), domain)
    }
}

/// Current estimate: body, per-used-frame rotation and centroid image, and
/// scaled coefficients (`b` layout: axis-major over the free terms).
#[derive(Debug, Clone)]
pub(super) struct State {
    pub(super) body: Vec<Vec3>,
    pub(super) rot: Vec<Mat3>,
    pub(super) origin: Vec<Vec3>,
    pub(super) coef: Vec<f64>,
}

fn rotation_angle_deg(r: &Mat3) -> f64 {
    ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

fn unit_normals(normals: &[Vec3]) -> Result<Vec<Vec3>, JointError> {
    normals
        .iter()
        .enumerate()
        .map(|(i, n)| {
            let len = n.norm();
            if len.is_finite() && len > 0.0 {
                Ok(n / len)
            } else {
                Err(JointError::NonFinite(format!("normal of marker {i}")))
            }
        })
        .collect()
}

fn register_frame(body: &[Vec3], frames: &MarkerFrames, j: usize) -> Option<Rigid> {
    let (x, seen) = frames.frame(j);
    let pairs = body.iter().zip(x).zip(seen).filter(|(_, s)| **s).map(|(pair, _)| pair);
    register_pairs(pairs).ok()
}

/// Frames with at least `min_markers` seen markers that register onto the
/// nominal; a non-finite seen coordinate is an error.
fn usable_frames(nominal: &[Vec3], frames: &MarkerFrames, min_markers: usize) -> Result<Vec<usize>, JointError> {
    if frames.positions.len() != frames.len() * frames.n_markers || frames.seen.len() != frames.positions.len() {
        return Err(JointError::MalformedFrames);
    }
    let mut used = Vec::new();
    for j in 0..frames.len() {
        let (x, seen) = frames.frame(j);
        let finite = x.iter().zip(seen).all(|(p, s)| !s || p.iter().all(|v| v.is_finite()));
        if !finite {
            return Err(JointError::NonFinite(format!("seen marker position in frame {j}")));
        }
        if frames.seen_count(j) >= min_markers && register_frame(nominal, frames, j).is_some() {
            used.push(j);
        }
    }
    // Enough frames for the coefficients to be determined at all.
    if used.len() < 10 {
        return Err(JointError::TooFewFrames { used: used.len(), min_markers });
    }
    Ok(used)
}

/// Parameter slot per marker: estimated markers are those seen in a used frame.
fn marker_slots(frames: &MarkerFrames, used: &[usize], fix_body: bool) -> Vec<Option<usize>> {
    let m = frames.n_markers;
    let mut seen_any = vec![false; m];
    for &j in used {
        for (i, s) in frames.frame(j).1.iter().enumerate() {
            seen_any[i] |= *s;
        }
    }
    let mut next = 0;
    seen_any
        .into_iter()
        .map(|s| {
            (s && !fix_body).then(|| {
                next += 3;
                next - 3
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::joint::fixtures::*;
    use crate::joint::*;

    #[test]
    fn fixed_body_estimates_function_only() {
        let (body, normals) = small_body();
        let truth = truth_systematic();
        let fr = frames(&body, &normals, &truth, Vec3::zeros(), 400, 3);
        let opts = JointOptions { fix_body: true, weighting: Weighting::Unweighted, ..Default::default() };
        let fit = fit_joint(&body, &normals, &fr, &opts).unwrap();
        assert_eq!(fit.body, body);
        let pct = shape_error_percent(&fit.systematic, &truth);
        assert!(pct.max() < 1.0, "{pct:?}");
        assert!(fit.information.retained.is_empty());
    }

    #[test]
    fn errors_are_typed() {
        let (body, normals) = small_body();
        let fr = frames(&body, &normals, &truth_systematic(), Vec3::zeros(), 50, 4);
        let o = JointOptions::default();
        assert!(matches!(fit_joint(&body[..9], &normals, &fr, &o), Err(JointError::LengthMismatch { .. })));
        let mut bad = normals.clone();
        bad[0] = Vec3::zeros();
        assert!(matches!(fit_joint(&body, &bad, &fr, &o), Err(JointError::NonFinite(_))));
        let only_constant = JointOptions { terms: vec![Term { theta: 0, phi: 0 }], ..Default::default() };
        assert!(matches!(fit_joint(&body, &normals, &fr, &only_constant), Err(JointError::InvalidOption { .. })));
        let mut few = MarkerFrames::new(body.len());
        few.push(0.0, body.iter().map(|p| Some(*p)).collect::<Vec<_>>());
        assert!(matches!(fit_joint(&body, &normals, &few, &o), Err(JointError::TooFewFrames { .. })));
        let mut nan = fr.clone();
        nan.positions[3].x = f64::NAN;
        assert!(matches!(fit_joint(&body, &normals, &nan, &o), Err(JointError::NonFinite(_))));
    }
}
