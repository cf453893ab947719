//! First-order prediction of the error at a target of a tracked tool
//! (docs/method.md §6): the bias from the systematic part `f(θ, φ)` and the
//! covariance from the random part, and Fitzpatrick 1998 (paper eq. 1 and 3)
//! as the isotropic special case.

use crate::angles::theta_phi_deg;
use crate::first_order::{FirstOrder, FirstOrderError, FleCovariance};
use crate::geometry::{Mat3, Rigid, Vec3, centroid};
use crate::model::{ErrorModel, Systematic};
use crate::tool::Tool;

/// The predicted TRE at one target (docs/method.md §6), tracker coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetPrediction {
    /// `TRE_sys = Σ_i C_i f(θ_i, φ_i)`, mm: the systematic part, a bias.
    pub bias: Vec3,
    /// `Σ_TRE = Σ_i C_i Σ_i C_iᵀ`, mm²: the random part.
    pub covariance: Mat3,
    /// `sqrt(|bias|² + tr Σ_TRE)`, mm: the expected RMS TRE.
    pub rms: f64,
}

/// Why a prediction cannot be made (docs/method.md §6).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PredictionError {
    /// The first-order maps cannot be built (too few visible markers,
    /// collinear markers, wrong lengths, non-finite input).
    #[error(transparent)]
    Geometry(#[from] FirstOrderError),
    /// The model has a systematic part but a visible marker has no normal.
    #[error("marker {0:?} has no normal, needed for θ, φ of the systematic error")]
    MissingNormal(String),
    /// A per-marker list does not have one entry per tool marker.
    #[error("{what}: expected {expected} entries (one per tool marker), got {got}")]
    LengthMismatch {
        /// Which input is at fault.
        what: &'static str,
        /// Entries expected.
        expected: usize,
        /// Entries given.
        got: usize,
    },
    /// An FLE RMS or covariance is negative or not finite.
    #[error("invalid FLE: {0}")]
    InvalidFle(&'static str),
}

/// First-order TRE at `target_tool_frame` for a tool at `pose` with the
/// markers `visible` registered, under a two-component `model`
/// (docs/method.md §6): bias from the systematic part (θ, φ of each visible
/// marker from `R·n`), covariance from the homogeneous random part. A part
/// missing from the model contributes zero.
pub fn predict_target(
    tool: &Tool,
    pose: &Rigid,
    visible: &[bool],
    model: &ErrorModel,
    target_tool_frame: &Vec3,
) -> Result<TargetPrediction, PredictionError> {
    let sigma = model.random.as_ref().map_or_else(Mat3::zeros, |r| r.covariance());
    let fo = FirstOrder::with_visible(&tool.positions(), visible, &pose.rotation)?;
    predict(tool, pose, &fo, model.systematic.as_ref(), FleCovariance::Homogeneous(sigma), target_tool_frame)
}

/// As [`predict_target`] with heterogeneous random FLE: `covariances[i]` is
/// the FLE covariance of tool marker `i` (one per tool marker, visible or
/// not), docs/method.md §6.
pub fn predict_target_heterogeneous(
    tool: &Tool,
    pose: &Rigid,
    visible: &[bool],
    systematic: Option<&Systematic>,
    covariances: &[Mat3],
    target_tool_frame: &Vec3,
) -> Result<TargetPrediction, PredictionError> {
    if covariances.len() != tool.markers.len() {
        return Err(PredictionError::LengthMismatch {
            what: "FLE covariances",
            expected: tool.markers.len(),
            got: covariances.len(),
        });
    }
    let fo = FirstOrder::with_visible(&tool.positions(), visible, &pose.rotation)?;
    let selected: Vec<Mat3> = fo.indices().iter().map(|&i| covariances[i]).collect();
    predict(tool, pose, &fo, systematic, FleCovariance::Heterogeneous(&selected), target_tool_frame)
}

fn predict(
    tool: &Tool,
    pose: &Rigid,
    fo: &FirstOrder,
    systematic: Option<&Systematic>,
    fle: FleCovariance<'_>,
    target: &Vec3,
) -> Result<TargetPrediction, PredictionError> {
    let covariance = fo.tre_covariance(target, fle)?;
    let bias = match systematic {
        Some(s) => fo.tre_bias(target, &systematic_fle(tool, pose, fo.indices(), s)?)?,
        None => Vec3::zeros(),
    };
    let rms = (bias.norm_squared() + covariance.trace().max(0.0)).sqrt();
    Ok(TargetPrediction { bias, covariance, rms })
}

/// `f(θ_i, φ_i)` of each listed tool marker at `pose`, θ and φ from `R·n_i`
/// (docs/method.md §2, §6).
pub fn systematic_fle(
    tool: &Tool,
    pose: &Rigid,
    indices: &[usize],
    systematic: &Systematic,
) -> Result<Vec<Vec3>, PredictionError> {
    indices
        .iter()
        .map(|&i| {
            let m = &tool.markers[i];
            let n = m.normal.ok_or_else(|| PredictionError::MissingNormal(m.id.clone()))?;
            let (theta, phi) = theta_phi_deg(&pose.rotate(&n));
            Ok(systematic.eval(theta, phi))
        })
        .collect()
}

/// The `visible` tool markers whose θ, φ at `pose` (from `R·n`, docs/method.md
/// §2) lie outside the domain of `systematic`, so that f was evaluated at the
/// clamped angles (docs/method.md §4, "Domain"), with their angles in
/// degrees. Markers without a normal are skipped: they have no angles.
pub fn clamped_markers(
    tool: &Tool,
    pose: &Rigid,
    visible: &[bool],
    systematic: &Systematic,
) -> Vec<(usize, (f64, f64))> {
    tool.markers
        .iter()
        .zip(visible)
        .enumerate()
        .filter_map(|(i, (m, v))| {
            let angles = theta_phi_deg(&pose.rotate(&m.normal.filter(|_| *v)?));
            systematic.clamps(angles.0, angles.1).then_some((i, angles))
        })
        .collect()
}

/// Fitzpatrick, West & Maurer 1998, paper eq. 1: the RMS TRE at `target`
/// for independent, homogeneous, isotropic FLE of RMS magnitude `fle_rms`,
/// `TRE² ≈ FLE²/N · (1 + (1/3) Σ_k d_k²/f_k²)`, with `d_k` the target's and
/// `f_k` the markers' RMS distance from the k-th principal axis of the
/// markers (about their centroid). Positions and target in the tool frame.
pub fn fitzpatrick_tre_rms(positions_tool_frame: &[Vec3], target: &Vec3, fle_rms: f64) -> Result<f64, PredictionError> {
    check_fle_rms(fle_rms)?;
    // Validates count, finiteness and collinearity the same way as §6.
    FirstOrder::new(positions_tool_frame, &Mat3::identity())?;
    let c = centroid(positions_tool_frame);
    let centred: Vec<Vec3> = positions_tool_frame.iter().map(|p| p - c).collect();
    let scatter: Mat3 = centred.iter().map(|r| r * r.transpose()).sum();
    // Principal axes: the eigenvector COLUMNS of the scatter matrix.
    let axes = scatter.symmetric_eigen().eigenvectors;
    let n = centred.len() as f64;
    let rt = target - c;
    let dist2 = |r: &Vec3, u: &Vec3| r.norm_squared() - r.dot(u).powi(2);
    let mut ratio = 0.0;
    for k in 0..3 {
        let u: Vec3 = axes.column(k).into();
        let f2 = centred.iter().map(|r| dist2(r, &u)).sum::<f64>() / n;
        ratio += dist2(&rt, &u) / f2;
    }
    Ok(fle_rms * ((1.0 + ratio / 3.0) / n).sqrt())
}

/// Fitzpatrick, West & Maurer 1998, paper eq. 3: the RMS FRE of `n_markers`
/// markers with independent, homogeneous, isotropic FLE of RMS `fle_rms`,
/// `<FRE²> = (1 − 2/N) <FLE²>`.
pub fn fitzpatrick_fre_rms(n_markers: usize, fle_rms: f64) -> Result<f64, PredictionError> {
    check_fle_rms(fle_rms)?;
    if n_markers < 3 {
        return Err(FirstOrderError::TooFewMarkers(n_markers).into());
    }
    Ok(fle_rms * (1.0 - 2.0 / n_markers as f64).sqrt())
}

/// Inverse of [`fitzpatrick_fre_rms`] (paper eq. 3 "rearranged to estimate
/// FLE given the measurable FRE"): `FLE = FRE / sqrt(1 − 2/N)`.
pub fn fitzpatrick_fle_from_fre(n_markers: usize, fre_rms: f64) -> Result<f64, PredictionError> {
    check_fle_rms(fre_rms)?;
    if n_markers < 3 {
        return Err(FirstOrderError::TooFewMarkers(n_markers).into());
    }
    Ok(fre_rms / (1.0 - 2.0 / n_markers as f64).sqrt())
}

fn check_fle_rms(v: f64) -> Result<(), PredictionError> {
    if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(PredictionError::InvalidFle("RMS must be finite and ≥ 0")) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{rot_x, rot_y};
    use crate::tool::Marker;
    use std::collections::BTreeMap;

    fn tool(normals: bool) -> Tool {
        let pos = [(-30.0, 40.0, 0.0), (30.0, 40.0, 0.0), (-20.0, 0.0, 0.0), (20.0, 0.0, 0.0), (-10.0, -40.0, 0.0)];
        let markers = pos
            .iter()
            .enumerate()
            .map(|(i, &(x, y, z))| Marker {
                id: format!("m{i}"),
                position: Vec3::new(x, y, z),
                normal: normals.then(|| (rot_x(10.0 * i as f64) * Vec3::z()).normalize()),
            })
            .collect();
        Tool::new("t", markers, Some(Vec3::new(0.0, -130.0, 0.0)), BTreeMap::new()).unwrap()
    }

    fn pose() -> Rigid {
        Rigid { rotation: rot_x(-20.0) * rot_y(10.0), translation: Vec3::new(-235.0, -140.0, -2200.0) }
    }

    #[test]
    fn clamped_markers_are_the_visible_ones_outside_the_domain() {
        // Normals rot_x(10 i)·z at rot_x(−75°): φ = 75, 65, 55, 45, 35°; the domain is ±60°.
        let t = tool(true);
        let s = ErrorModel::paper_table3().systematic.unwrap();
        let p = Rigid { rotation: rot_x(-75.0), translation: Vec3::zeros() };
        let ids = |v: &[bool]| clamped_markers(&t, &p, v, &s).iter().map(|(i, _)| *i).collect::<Vec<_>>();
        assert_eq!(ids(&[true; 5]), [0, 1]);
        assert_eq!(ids(&[true, false, true, true, true]), [0]);
        let (_, (theta, phi)) = clamped_markers(&t, &p, &[true; 5], &s)[0];
        assert!(theta.abs() < 1e-9 && (phi - 75.0).abs() < 1e-9, "{theta} {phi}");
        assert!(clamped_markers(&t, &pose(), &[true; 5], &s).is_empty());
    }

    #[test]
    fn isotropic_matches_fitzpatrick_eq1() {
        let t = tool(false);
        let sigma = 0.1;
        let model = ErrorModel::independent(Vec3::repeat(sigma));
        let target = Vec3::new(5.0, -130.0, 20.0);
        let p = predict_target(&t, &pose(), &[true; 5], &model, &target).unwrap();
        let f = fitzpatrick_tre_rms(&t.positions(), &target, 3f64.sqrt() * sigma).unwrap();
        assert!((p.rms - f).abs() < 1e-12 * f, "{} vs {f}", p.rms);
        assert_eq!(p.bias, Vec3::zeros());
        assert!((fitzpatrick_fre_rms(6, 0.2).unwrap() - 0.2 * (2.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert!((fitzpatrick_fle_from_fre(6, fitzpatrick_fre_rms(6, 0.2).unwrap()).unwrap() - 0.2).abs() < 1e-15);
    }

    #[test]
    fn heterogeneous_equals_homogeneous_when_equal() {
        let t = tool(true);
        let model = ErrorModel::paper_table3();
        let s = model.random.as_ref().unwrap().covariance();
        let vis = [true, false, true, true, true];
        let target = Vec3::new(0.0, -130.0, 0.0);
        let a = predict_target(&t, &pose(), &vis, &model, &target).unwrap();
        let b = predict_target_heterogeneous(&t, &pose(), &vis, model.systematic.as_ref(), &[s; 5], &target).unwrap();
        assert!((a.covariance - b.covariance).abs().max() < 1e-15);
        assert_eq!(a.bias, b.bias);
        assert!(a.bias.norm() > 0.0);
        // A covariance for the hidden marker changes nothing.
        let mut c = [s; 5];
        c[1] *= 100.0;
        let d = predict_target_heterogeneous(&t, &pose(), &vis, None, &c, &target).unwrap();
        assert!((d.covariance - a.covariance).abs().max() < 1e-15);
    }

    #[test]
    fn errors_are_typed() {
        let model = ErrorModel::paper_table3();
        let target = Vec3::zeros();
        assert_eq!(
            predict_target(&tool(false), &pose(), &[true; 5], &model, &target),
            Err(PredictionError::MissingNormal("m0".into()))
        );
        assert!(matches!(
            predict_target(&tool(true), &pose(), &[true, true, false, false, false], &model, &target),
            Err(PredictionError::Geometry(FirstOrderError::TooFewMarkers(2)))
        ));
        assert!(matches!(
            predict_target_heterogeneous(&tool(true), &pose(), &[true; 5], None, &[Mat3::identity()], &target),
            Err(PredictionError::LengthMismatch { .. })
        ));
        assert!(fitzpatrick_tre_rms(&tool(false).positions(), &target, f64::NAN).is_err());
        assert!(fitzpatrick_fre_rms(2, 0.1).is_err());
    }
}
