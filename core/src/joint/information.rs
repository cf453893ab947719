//! Observability diagnostics at the solution ([`Information`]; `joint` module
//! docs, "Gauge and what cannot be observed"; docs/joint-estimation.md, "Gauge,
//! and what the data cannot see"): the reduced information on the
//! coefficients with the body held versus freed, the retained fractions, the
//! weakest direction, and the coefficients' standard errors.

use super::Information;
use super::problem::Problem;
use super::schur::Linearisation;
use crate::model::AxisCoefficients;
use nalgebra::{DMatrix, SymmetricEigen};

/// [`Information`] from the last linearisation (its docs give the definitions).
pub(super) fn information(p: &Problem, lin: &Linearisation, weighted: bool) -> Information {
    let nc = 3 * p.free.len();
    let nb_free = p.basis.ncols() - nc;
    let z = &p.basis;
    let sz = z.transpose() * &lin.s * z;
    let scc = sz.view((nb_free, nb_free), (nc, nc)).into_owned();
    let marginal = if nb_free == 0 {
        Some(scc.clone())
    } else {
        let sbb = sz.view((0, 0), (nb_free, nb_free)).into_owned();
        let sbc = sz.view((0, nb_free), (nb_free, nc)).into_owned();
        sbb.cholesky().map(|ch| &scc - sbc.transpose() * ch.solve(&sbc))
    };
    let coefficient_std = weighted
        .then(|| marginal.as_ref().and_then(|m| m.clone().try_inverse()))
        .flatten()
        .filter(|cov| cov.diagonal().iter().all(|v| v.is_finite() && *v >= 0.0))
        .map(|cov| p.axis_coefficients(cov.diagonal().map(f64::sqrt).as_slice(), true));
    let (retained, weakest_direction) = match (&marginal, scc.clone().cholesky()) {
        (Some(m), Some(l)) if nb_free > 0 => retained_fractions(p, m, &l),
        _ => (Vec::new(), None),
    };
    Information { retained, weakest_direction, coefficient_std }
}

/// Eigenvalues of `L⁻¹ M L⁻ᵀ` (ascending) and the weakest direction `L⁻ᵀ v`.
fn retained_fractions(
    p: &Problem,
    m: &DMatrix<f64>,
    l: &nalgebra::Cholesky<f64, nalgebra::Dyn>,
) -> (Vec<f64>, Option<AxisCoefficients>) {
    let lm = l.l();
    let Some(linv) = lm.clone().try_inverse() else { return (Vec::new(), None) };
    let k = &linv * m * linv.transpose();
    let k = (&k + k.transpose()) * 0.5;
    let eig = SymmetricEigen::new(k);
    let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let retained = order.iter().map(|&i| eig.eigenvalues[i]).collect();
    let weakest = order.first().map(|&i| {
        let c = linv.transpose() * eig.eigenvectors.column(i);
        let max = c.iter().fold(0.0f64, |a, v| a.max(v.abs())).max(f64::MIN_POSITIVE);
        p.axis_coefficients((c / max).as_slice(), false)
    });
    (retained, weakest)
}
