//! The gauge (`joint` module docs, "Gauge and what cannot be observed";
//! docs/joint-estimation.md, "Gauge, and what the data cannot see"): the
//! orthonormal basis of the step subspace orthogonal to the gauge gradients
//! (`Σ_i p_i = Σ_i p_nom,i`, and with [`Gauge::Nominal`] also
//! `Σ_i p_i × (p_nom,i − c) = 0`, the linearised condition of docs/method.md
//! §3.2), and the body update that applies the step's rigid rotation exactly.

use super::problem::Problem;
use super::{Gauge, JointError};
use crate::geometry::{Mat3, Vec3, centroid, skew};
use nalgebra::{DMatrix, DVector, Rotation3, SymmetricEigen};

/// Orthonormal basis of the step subspace of `b`: the body part orthogonal
/// to the gauge gradients (the centroid's 3, and with [`Gauge::Nominal`] the
/// linearised rotation about the nominal's 3; this file's docs), the
/// coefficients free.
pub(super) fn step_basis(
    nominal: &[Vec3],
    slot: &[Option<usize>],
    n_body: usize,
    n_coef: usize,
    gauge: Gauge,
) -> Result<DMatrix<f64>, JointError> {
    let n_gauge = gauge_size(gauge);
    let n_free_body = if n_body == 0 { 0 } else { n_body - n_gauge };
    let mut basis = DMatrix::zeros(n_body + n_coef, n_free_body + n_coef);
    if n_body > 0 {
        let body = body_gauge_complement(nominal, slot, n_body, n_gauge)?;
        basis.view_mut((0, 0), (n_body, n_free_body)).copy_from(&body);
    }
    for k in 0..n_coef {
        basis[(n_body + k, n_free_body + k)] = 1.0;
    }
    Ok(basis)
}

fn gauge_size(gauge: Gauge) -> usize {
    match gauge {
        Gauge::Nominal => 6,
        Gauge::Centroid => 3,
    }
}

fn body_gauge_complement(
    nominal: &[Vec3],
    slot: &[Option<usize>],
    n_body: usize,
    n_gauge: usize,
) -> Result<DMatrix<f64>, JointError> {
    if n_body < 9 {
        return Err(JointError::Singular(format!("only {} markers are seen: the body is undetermined", n_body / 3)));
    }
    let est: Vec<(usize, usize)> = slot.iter().enumerate().filter_map(|(i, s)| s.map(|s| (i, s))).collect();
    let c = centroid(&est.iter().map(|&(i, _)| nominal[i]).collect::<Vec<_>>());
    // Gauge gradients G (n_body × 6): translation e_a; rotation rows of −[q_i]×ᵀ.
    let mut g = DMatrix::zeros(n_body, n_gauge);
    for &(i, s) in &est {
        let q = skew(&(nominal[i] - c));
        for a in 0..3 {
            g[(s + a, a)] = 1.0;
            for b in 3..n_gauge {
                g[(s + a, b)] = q[(b - 3, a)];
            }
        }
    }
    // Projector onto the complement; its unit eigenvectors span it.
    let gtg = (g.transpose() * &g)
        .try_inverse()
        .ok_or_else(|| JointError::Singular("nominal geometry is collinear: gauge undefined".into()))?;
    let proj = DMatrix::identity(n_body, n_body) - &g * gtg * g.transpose();
    let eig = SymmetricEigen::new(proj);
    let cols: Vec<usize> = (0..n_body).filter(|&k| eig.eigenvalues[k] > 0.5).collect();
    if cols.len() != n_body - n_gauge {
        return Err(JointError::Singular("gauge constraints are rank deficient".into()));
    }
    Ok(eig.eigenvectors.select_columns(&cols))
}

/// The body after step `δp`. With [`Gauge::Centroid`] the step's rigid
/// rotation about the centroid, `ω_b = M⁻¹ Σ q_i × δp_i` (`q_i = p_i − c`,
/// `M = Σ |q_i|² I − q_i q_iᵀ`, docs/method.md §6), is applied as an exact
/// rotation and only the rest additively: an additive rotation would stretch
/// the body by `O(|ω|²)`, which is the size of the cost differences along the
/// nearly flat rotation direction and made steps there fail.
pub(super) fn body_step(p: &Problem, body: &[Vec3], db: &DVector<f64>) -> Vec<Vec3> {
    let est: Vec<(usize, usize)> = p.slot.iter().enumerate().filter_map(|(i, s)| s.map(|o| (i, o))).collect();
    let delta = |o: usize| Vec3::new(db[o], db[o + 1], db[o + 2]);
    let mut next = body.to_vec();
    if est.is_empty() {
        return next;
    }
    let c = est.iter().map(|&(i, _)| body[i]).sum::<Vec3>() / est.len() as f64;
    let mut m = Mat3::zeros();
    let mut h = Vec3::zeros();
    for &(i, o) in &est {
        let q = body[i] - c;
        m += Mat3::identity() * q.norm_squared() - q * q.transpose();
        h += q.cross(&delta(o));
    }
    let omega = match (p.gauge, m.try_inverse()) {
        (Gauge::Centroid, Some(mi)) => mi * h,
        _ => Vec3::zeros(),
    };
    let rot = Rotation3::new(omega).into_inner();
    for &(i, o) in &est {
        let q = body[i] - c;
        next[i] = c + rot * q + (delta(o) - omega.cross(&q));
    }
    next
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::joint::fixtures::*;
    use crate::joint::*;

    #[test]
    fn noise_free_recovers_body_and_function() {
        let (body, normals) = small_body();
        let truth = truth_systematic();
        let fr = frames(&body, &normals, &truth, Vec3::zeros(), 1500, 1);
        let nominal = perturbed(&body, 2.0, 7);
        // Nominal gauge: centroid and orientation held to the nominal, whose
        // frame is slightly rotated from the one the normals are given in.
        let opts = JointOptions {
            weighting: Weighting::Unweighted,
            tolerance: 1e-10,
            gauge: Gauge::Nominal,
            ..Default::default()
        };
        let fit = fit_joint(&nominal, &normals, &fr, &opts).unwrap();
        assert!(fit.converged, "{} iterations", fit.iterations);
        assert!((centroid(&fit.body) - centroid(&nominal)).norm() < 1e-9);
        let c = centroid(&nominal);
        let rot: Vec3 = fit.body.iter().zip(&nominal).map(|(p, q)| p.cross(&(q - c))).sum();
        assert!(rot.norm() < 1e-6, "{rot:?}");
        // Up to the gauge, the body is the truth: register it onto the truth.
        let t = crate::registration::register(&fit.body, &body).unwrap();
        let worst = fit.body.iter().zip(&body).map(|(p, q)| (t.apply(p) - q).norm()).fold(0.0, f64::max);
        assert!(worst < 0.05, "body off by {worst} mm");
        let pct = shape_error_percent(&fit.systematic, &truth);
        eprintln!("noise-free, nominal gauge: shape error % {pct:?}, iterations {}", fit.iterations);
        // Centroid gauge: the orientation is estimated too, and everything is exact.
        let opts = JointOptions { gauge: Gauge::Centroid, ..opts };
        let fit = fit_joint(&nominal, &normals, &fr, &opts).unwrap();
        let pct = shape_error_percent(&fit.systematic, &truth);
        eprintln!("noise-free, centroid gauge: shape error % {pct:?}, rms {:?}", fit.residual_rms);
        assert!(fit.converged);
        assert!(fit.residual_rms.max() < 1e-8, "{:?}", fit.residual_rms);
        assert!(pct.max() < 0.01, "{pct:?}");
        assert!((centroid(&fit.body) - centroid(&nominal)).norm() < 1e-9);
        let t = crate::registration::register(&fit.body, &body).unwrap();
        let worst = fit.body.iter().zip(&body).map(|(p, q)| (t.apply(p) - q).norm()).fold(0.0, f64::max);
        assert!(worst < 1e-6, "body off by {worst} mm");
        assert_eq!(fit.unobservable_terms, vec![Term { theta: 0, phi: 0 }]);
        assert!(fit.systematic.coefficients.x[3] == 0.0);
    }
}
