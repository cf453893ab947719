//! Estimation of the random FLE component from the FRE of a body whose
//! markers share one normal (docs/method.md §3.7, paper §5.5 and eq. 4):
//! every marker then has the same systematic error, which registration
//! removes, so the FRE sees only the random part. Per marker, the FRE
//! covariance across frames equals the frame-averaged first-order map
//! (`vec Σ_FRE_k = (mean_j Σ_i B_ki ⊗ B_ki) vec Σ`, docs/method.md §6)
//! applied to the FLE covariance, which is solved for by least squares.

use crate::first_order::{FirstOrder, FirstOrderError, Mat9, Vec9, symmetrise, vec3x3};
use crate::frames::MarkerFrames;
use crate::geometry::{Mat3, Vec3};
use crate::registration::{fre, register};
use nalgebra::{SMatrix, SVector};

/// Fewest usable frames (every marker seen, registration possible) for the
/// FRE covariance of docs/method.md §3.7.
pub const MIN_FRAMES: usize = 10;

/// Largest condition number of the solved system that is still accepted.
const MAX_CONDITION: f64 = 1e12;

/// The result of [`estimate_random_fle`] (docs/method.md §3.7).
#[derive(Debug, Clone, PartialEq)]
pub struct RandomFleEstimate {
    /// `Σ_FLE` per marker (mm², tracker coordinates), symmetric.
    pub per_marker: Vec<Mat3>,
    /// The average of `per_marker`: the random part the paper uses (§5.5).
    pub covariance: Mat3,
    /// Per-axis standard deviation `sqrt(diag covariance)` (mm); a negative
    /// variance estimate (possible with few frames) is reported as 0.
    pub sigma: Vec3,
    /// The measured FRE covariance of each marker across the frames used (mm²).
    pub fre_covariance: Vec<Mat3>,
    /// Condition number of the solved system of each marker: the frame-averaged
    /// 9×9 map restricted to symmetric matrices (9×6, `vec Σ = D vech Σ`).
    pub condition: Vec<f64>,
    /// Condition number of each marker's full frame-averaged 9×9 map (for
    /// information: it may be singular on antisymmetric matrices, which is
    /// why the symmetric form is solved).
    pub full_map_condition: Vec<f64>,
    /// Frames with every marker seen that took part.
    pub frames_used: usize,
    /// Frames left out: a marker not seen, or the frame could not be registered.
    pub frames_skipped: usize,
}

impl RandomFleEstimate {
    /// The largest of the per-marker condition numbers.
    pub fn worst_condition(&self) -> f64 {
        self.condition.iter().copied().fold(0.0, f64::max)
    }
}

/// Why the random FLE cannot be estimated (docs/method.md §3.7).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RandomFleError {
    /// The session and the reference body disagree on the marker count.
    #[error("the session has {frames} marker columns but the reference body has {reference} markers")]
    MarkerCount {
        /// Markers of the reference body.
        reference: usize,
        /// Marker columns of the session.
        frames: usize,
    },
    /// Too few frames with every marker seen.
    #[error("{used} usable frames with every marker seen, at least {required} needed")]
    TooFewFrames {
        /// Frames that could be used.
        used: usize,
        /// [`MIN_FRAMES`].
        required: usize,
    },
    /// The reference geometry cannot be registered (too few, collinear, non-finite).
    #[error("reference geometry: {0}")]
    Geometry(#[from] FirstOrderError),
    /// The least-squares system of a marker is singular or ill-conditioned.
    #[error("marker {marker}: the FRE → FLE system is ill-conditioned (condition {condition:.3e})")]
    IllConditioned {
        /// Marker index.
        marker: usize,
        /// Condition number (∞ when singular).
        condition: f64,
    },
}

/// Running sums per marker over the frames used.
struct Sums {
    n: usize,
    fre: Vec<Vec3>,
    fre2: Vec<Mat3>,
    map: Vec<Mat9>,
}

impl Sums {
    fn new(m: usize) -> Self {
        Self { n: 0, fre: vec![Vec3::zeros(); m], fre2: vec![Mat3::zeros(); m], map: vec![Mat9::zeros(); m] }
    }

    fn add(&mut self, fre: &[Vec3], fo: &FirstOrder) {
        self.n += 1;
        for (k, e) in fre.iter().enumerate() {
            self.fre[k] += e;
            self.fre2[k] += e * e.transpose();
            self.map[k] += fo.fre_covariance_map(k);
        }
    }

    /// Sample covariance (n − 1) of marker k's FRE.
    fn covariance(&self, k: usize) -> Mat3 {
        let n = self.n as f64;
        let mean = self.fre[k] / n;
        symmetrise(&((self.fre2[k] - mean * mean.transpose() * n) / (n - 1.0)))
    }
}

/// Estimates the random FLE covariance from a session of a body whose
/// markers share one normal (the standard pointer), docs/method.md §3.7 and
/// §6. `reference` is the body's geometry in the tool frame, in the
/// session's marker order. Only frames with every marker seen are used; each
/// is registered to `reference`, its FRE recorded per marker and its
/// first-order map `Σ_i B_ki ⊗ B_ki` (rotation of that registration) added to
/// the average. `Σ_FRE_k` is the sample covariance (about the mean, n − 1)
/// of marker k's FRE; `Σ_FLE_k` solves `mean map_k · vec Σ = vec Σ_FRE_k`
/// over symmetric Σ by least squares.
pub fn estimate_random_fle(reference: &[Vec3], frames: &MarkerFrames) -> Result<RandomFleEstimate, RandomFleError> {
    let m = reference.len();
    if frames.n_markers != m {
        return Err(RandomFleError::MarkerCount { reference: m, frames: frames.n_markers });
    }
    FirstOrder::new(reference, &Mat3::identity())?;
    let mut sums = Sums::new(m);
    let mut skipped = 0;
    for j in 0..frames.len() {
        let (x, seen) = frames.frame(j);
        if !seen.iter().all(|s| *s) {
            skipped += 1;
            continue;
        }
        let Ok(pose) = register(reference, x) else {
            skipped += 1;
            continue;
        };
        let fo = FirstOrder::new(reference, &pose.rotation)?;
        sums.add(&fre(reference, x, &pose), &fo);
    }
    if sums.n < MIN_FRAMES {
        return Err(RandomFleError::TooFewFrames { used: sums.n, required: MIN_FRAMES });
    }
    solve_all(&sums, skipped)
}

fn solve_all(sums: &Sums, skipped: usize) -> Result<RandomFleEstimate, RandomFleError> {
    let m = sums.fre.len();
    let (mut per_marker, mut fre_covariance) = (Vec::with_capacity(m), Vec::with_capacity(m));
    let (mut condition, mut full_map_condition) = (Vec::with_capacity(m), Vec::with_capacity(m));
    for k in 0..m {
        let map = sums.map[k] / sums.n as f64;
        let cov = sums.covariance(k);
        let (fle, cond) = solve_symmetric(&map, &cov)
            .ok_or(RandomFleError::IllConditioned { marker: k, condition: f64::INFINITY })?;
        if cond > MAX_CONDITION {
            return Err(RandomFleError::IllConditioned { marker: k, condition: cond });
        }
        per_marker.push(fle);
        fre_covariance.push(cov);
        condition.push(cond);
        full_map_condition.push(condition_number(&map.svd(false, false).singular_values));
    }
    let covariance = symmetrise(&(per_marker.iter().sum::<Mat3>() / m as f64));
    let sigma = covariance.diagonal().map(|v| v.max(0.0).sqrt());
    Ok(RandomFleEstimate {
        per_marker,
        covariance,
        sigma,
        fre_covariance,
        condition,
        full_map_condition,
        frames_used: sums.n,
        frames_skipped: skipped,
    })
}

/// The duplication matrix `D` with `vec Σ = D vech Σ` for symmetric Σ,
/// vech order (00, 10, 20, 11, 21, 22): the symmetric form of the 9×9 map of
/// docs/method.md §6 that [`solve_symmetric`] inverts.
pub fn duplication() -> SMatrix<f64, 9, 6> {
    let mut d = SMatrix::<f64, 9, 6>::zeros();
    let mut col = 0;
    for c in 0..3 {
        for r in c..3 {
            d[(c * 3 + r, col)] = 1.0;
            d[(r * 3 + c, col)] = 1.0;
            col += 1;
        }
    }
    d
}

/// Solves `map · vec Σ = vec target` over symmetric Σ by least squares (SVD
/// of the 9×6 system `map · D`); returns Σ and the system's condition number,
/// or `None` when it is singular or not finite.
pub fn solve_symmetric(map: &Mat9, target: &Mat3) -> Option<(Mat3, f64)> {
    let a = map * duplication();
    let svd = a.svd(true, true);
    let cond = condition_number(&svd.singular_values);
    if !cond.is_finite() {
        return None;
    }
    let b: Vec9 = vec3x3(target);
    let x: SVector<f64, 6> = svd.solve(&b, 0.0).ok()?;
    let s = Mat3::new(x[0], x[1], x[2], x[1], x[3], x[4], x[2], x[4], x[5]);
    s.iter().all(|v| v.is_finite()).then_some((s, cond))
}

fn condition_number<const N: usize>(s: &SVector<f64, N>) -> f64 {
    let (hi, lo) = (s.max(), s.min());
    if hi.is_finite() && lo > 0.0 { hi / lo } else { f64::INFINITY }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::first_order::FleCovariance;
    use crate::geometry::{Rigid, rot_x, rot_y};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    fn pointer() -> Vec<Vec3> {
        [(-30.0, 40.0), (30.0, 40.0), (-20.0, 0.0), (20.0, 0.0), (-10.0, -40.0), (10.0, -40.0)]
            .iter()
            .map(|&(x, y)| Vec3::new(x, y, 0.0))
            .collect()
    }

    #[test]
    fn duplication_maps_vech_to_vec() {
        let s = Mat3::new(1.0, 2.0, 3.0, 2.0, 4.0, 5.0, 3.0, 5.0, 6.0);
        let vech = SVector::<f64, 6>::from_column_slice(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(duplication() * vech, vec3x3(&s));
    }

    #[test]
    fn exact_map_is_inverted() {
        // Feed the exact first-order FRE covariance: the solve returns Σ.
        let pts = pointer();
        let sigma = Mat3::new(0.0005, 0.0001, 0.0, 0.0001, 0.0007, -0.0002, 0.0, -0.0002, 0.012);
        let fo = FirstOrder::new(&pts, &(rot_x(-20.0) * rot_y(15.0))).unwrap();
        for k in 0..pts.len() {
            let fre = fo.fre_covariance(k, FleCovariance::Homogeneous(sigma)).unwrap();
            let (est, cond) = solve_symmetric(&fo.fre_covariance_map(k), &fre).unwrap();
            assert!((est - sigma).abs().max() < 1e-12, "{est}");
            assert!(cond.is_finite() && cond < 1e3, "{cond}");
        }
    }

    #[test]
    fn recovers_sigma_from_simulated_frames() {
        let pts = pointer();
        let sigma = Vec3::new(0.023, 0.026, 0.110);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut frames = MarkerFrames::new(pts.len());
        for j in 0..2000 {
            let pose = Rigid {
                rotation: rot_x(rng.random_range(-40.0..40.0)) * rot_y(rng.random_range(-40.0..40.0)),
                translation: Vec3::new(-235.0, -140.0, -2200.0),
            };
            let shared = Vec3::new(0.01, -0.02, 0.1); // one systematic error for all markers
            frames.push(
                j as f64 / 30.0,
                pts.iter().map(|p| {
                    let e = Vec3::from_fn(|a, _| sigma[a] * rng.sample::<f64, _>(StandardNormal));
                    Some(pose.apply(p) + shared + e)
                }),
            );
        }
        let est = estimate_random_fle(&pts, &frames).unwrap();
        assert_eq!(est.frames_used, 2000);
        for a in 0..3 {
            assert!((est.sigma[a] / sigma[a] - 1.0).abs() < 0.1, "{}", est.sigma);
        }
    }

    #[test]
    fn errors_are_typed() {
        let pts = pointer();
        let mut frames = MarkerFrames::new(6);
        for j in 0..9 {
            frames.push(j as f64, pts.iter().map(|p| Some(*p)));
        }
        frames.push(9.0, pts.iter().enumerate().map(|(i, p)| (i > 0).then_some(*p)));
        assert_eq!(estimate_random_fle(&pts, &frames), Err(RandomFleError::TooFewFrames { used: 9, required: 10 }));
        assert!(matches!(estimate_random_fle(&pts[..5], &frames), Err(RandomFleError::MarkerCount { .. })));
        let line: Vec<Vec3> = (0..6).map(|i| Vec3::new(i as f64, 0.0, 0.0)).collect();
        assert!(matches!(
            estimate_random_fle(&line, &frames),
            Err(RandomFleError::Geometry(FirstOrderError::Degenerate))
        ));
    }
}
