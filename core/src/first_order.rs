//! First-order maps from fiducial localisation error (FLE) to fiducial and
//! target registration error (FRE, TRE), docs/method.md §6.
//!
//! The registered points are centred in tracker coordinates,
//! `r_i = R(p_i − p̄)`, with `M = Σ_i (|r_i|² I − r_i r_iᵀ)`. For small FLE
//! `ε_i` the registration moves by `t = mean(ε)` and rotates by
//! `ω = M⁻¹ Σ_i [r_i]× ε_i`, so that
//!
//! * `FRE_k = Σ_i B_ki ε_i`, `B_ki = I/N − [r_k]× M⁻¹ [r_i]× − δ_ki I`,
//! * `TRE(r_t) = Σ_i C_i ε_i`, `C_i = I/N − [r_t]× M⁻¹ [r_i]×`, `r_t = R(target − p̄)`.
//!
//! Vectorisation is column-major (`vec` stacks the columns), for which
//! `vec(B Σ Bᵀ) = (B ⊗ B) vec Σ`.

use crate::geometry::{Mat3, Vec3, centroid, skew};
use nalgebra::{SMatrix, SVector};

/// A 9×9 matrix acting on column-major `vec` of 3×3 matrices (docs/method.md §6).
pub type Mat9 = SMatrix<f64, 9, 9>;
/// The column-major `vec` of a 3×3 matrix (docs/method.md §6).
pub type Vec9 = SVector<f64, 9>;

/// Relative size of the smallest eigenvalue of `M` below which the marker set
/// is taken as collinear (rotation about the line not determined).
const DEGENERACY_RATIO: f64 = 1e-10;

/// Why first-order maps cannot be built or applied (docs/method.md §6).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FirstOrderError {
    /// Fewer than three registered markers.
    #[error("first-order maps need at least 3 markers, got {0}")]
    TooFewMarkers(usize),
    /// A list does not have one entry per marker.
    #[error("{what}: expected {expected} entries, got {got}")]
    LengthMismatch {
        /// Which input is at fault.
        what: &'static str,
        /// Entries expected.
        expected: usize,
        /// Entries given.
        got: usize,
    },
    /// A coordinate or matrix entry is NaN or infinite.
    #[error("first-order input contains a non-finite value")]
    NonFinite,
    /// The markers are coincident or collinear, so `M` is singular.
    #[error("markers are coincident or collinear: M is singular")]
    Degenerate,
}

/// FLE covariances of the registered markers (docs/method.md §6): one matrix
/// for all (homogeneous) or one per registered marker (heterogeneous).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FleCovariance<'a> {
    /// The same `Σ` at every marker.
    Homogeneous(Mat3),
    /// `Σ_i` per registered marker, in the order of [`FirstOrder::indices`].
    Heterogeneous(&'a [Mat3]),
}

impl FleCovariance<'_> {
    /// `Σ_i` of registered marker `i`.
    fn at(&self, i: usize) -> &Mat3 {
        match self {
            Self::Homogeneous(s) => s,
            Self::Heterogeneous(s) => &s[i],
        }
    }

    /// Checks the length (heterogeneous) and finiteness.
    fn check(&self, n: usize) -> Result<(), FirstOrderError> {
        let all: &[Mat3] = match self {
            Self::Homogeneous(s) => std::slice::from_ref(s),
            Self::Heterogeneous(s) => {
                if s.len() != n {
                    return Err(FirstOrderError::LengthMismatch { what: "FLE covariances", expected: n, got: s.len() });
                }
                s
            }
        };
        if all.iter().all(|m| m.iter().all(|v| v.is_finite())) { Ok(()) } else { Err(FirstOrderError::NonFinite) }
    }
}

/// The first-order FLE → FRE/TRE maps of one registration (docs/method.md §6):
/// the registered markers' tool positions and the registration's rotation.
#[derive(Debug, Clone, PartialEq)]
pub struct FirstOrder {
    indices: Vec<usize>,
    centroid_tool: Vec3,
    rotation: Mat3,
    r: Vec<Vec3>,
    moment: Mat3,
    /// `M⁻¹ [r_i]×` per registered marker.
    k: Vec<Mat3>,
}

impl FirstOrder {
    /// Maps for the registration of all `points_tool` (tool frame) with
    /// rotation `R` (docs/method.md §6).
    pub fn new(points_tool: &[Vec3], rotation: &Mat3) -> Result<Self, FirstOrderError> {
        Self::build((0..points_tool.len()).collect(), points_tool, rotation)
    }

    /// Maps for the registration of the visible markers only: `p̄` and `M`
    /// over the markers with `visible[i]` (docs/method.md §6). Registered
    /// markers are then numbered in tool order, see [`Self::indices`].
    pub fn with_visible(points_tool: &[Vec3], visible: &[bool], rotation: &Mat3) -> Result<Self, FirstOrderError> {
        if visible.len() != points_tool.len() {
            return Err(FirstOrderError::LengthMismatch {
                what: "visibility mask",
                expected: points_tool.len(),
                got: visible.len(),
            });
        }
        Self::build((0..points_tool.len()).filter(|&i| visible[i]).collect(), points_tool, rotation)
    }

    fn build(indices: Vec<usize>, points_tool: &[Vec3], rotation: &Mat3) -> Result<Self, FirstOrderError> {
        if indices.len() < 3 {
            return Err(FirstOrderError::TooFewMarkers(indices.len()));
        }
        let pts: Vec<Vec3> = indices.iter().map(|&i| points_tool[i]).collect();
        if !pts.iter().flat_map(|p| p.iter()).chain(rotation.iter()).all(|v| v.is_finite()) {
            return Err(FirstOrderError::NonFinite);
        }
        let centroid_tool = centroid(&pts);
        let r: Vec<Vec3> = pts.iter().map(|p| rotation * (p - centroid_tool)).collect();
        let moment = moment_matrix(&r);
        let m_inv = invert_moment(&moment)?;
        let k = r.iter().map(|ri| m_inv * skew(ri)).collect();
        Ok(Self { indices, centroid_tool, rotation: *rotation, r, moment, k })
    }

    /// Number `N` of registered markers.
    pub fn n(&self) -> usize {
        self.r.len()
    }

    /// Tool marker index of each registered marker (all markers for [`Self::new`]).
    pub fn indices(&self) -> &[usize] {
        &self.indices
    }

    /// `p̄`, the centroid of the registered markers in the tool frame.
    pub fn centroid_tool(&self) -> Vec3 {
        self.centroid_tool
    }

    /// The centred points `r_i = R(p_i − p̄)` in tracker coordinates.
    pub fn centred(&self) -> &[Vec3] {
        &self.r
    }

    /// `M = Σ_i (|r_i|² I − r_i r_iᵀ)` (docs/method.md §6).
    pub fn moment(&self) -> Mat3 {
        self.moment
    }

    /// `r_t = R(target − p̄)` for a target in the tool frame.
    pub fn centred_target(&self, target_tool: &Vec3) -> Vec3 {
        self.rotation * (target_tool - self.centroid_tool)
    }

    /// `C_i = I/N − [r_t]× M⁻¹ [r_i]×`, the TRE map of registered marker `i`
    /// (docs/method.md §6). Panics if `i ≥ N`.
    pub fn tre_map(&self, target_tool: &Vec3, i: usize) -> Mat3 {
        let rt = skew(&self.centred_target(target_tool));
        self.c_from_skew(&rt, i)
    }

    /// All `C_i` for one target, in registered order (docs/method.md §6).
    pub fn tre_maps(&self, target_tool: &Vec3) -> Vec<Mat3> {
        let rt = skew(&self.centred_target(target_tool));
        (0..self.n()).map(|i| self.c_from_skew(&rt, i)).collect()
    }

    /// `B_ki = I/N − [r_k]× M⁻¹ [r_i]× − δ_ki I`, the FRE map from the FLE of
    /// registered marker `i` to the FRE of registered marker `k`
    /// (docs/method.md §6). Panics if `k` or `i ≥ N`.
    pub fn fre_map(&self, k: usize, i: usize) -> Mat3 {
        let mut b = self.c_from_skew(&skew(&self.r[k]), i);
        if k == i {
            b -= Mat3::identity();
        }
        b
    }

    /// All `B_ki` for FRE marker `k`, in registered order (docs/method.md §6).
    pub fn fre_maps(&self, k: usize) -> Vec<Mat3> {
        (0..self.n()).map(|i| self.fre_map(k, i)).collect()
    }

    /// `Σ_k tr Σ_FRE_k` for FLE of covariance `sigma` at every registered
    /// marker (docs/method.md §6), in O(N) instead of the O(N²) of summing
    /// [`FirstOrder::fre_covariance`]: the maps `H_ki = B_ki + δ_ki I` form the
    /// orthogonal projection onto the rigid motions (symmetric, idempotent),
    /// so `Σ_k B_kiᵀ B_ki = (I − H)_ii = I − H_ii` and the sum is
    /// `Σ_i tr(Σ (I − H_ii))`.
    pub fn fre_trace_sum(&self, sigma: &Mat3) -> f64 {
        (0..self.n()).map(|i| (sigma * (Mat3::identity() - self.c_from_skew(&skew(&self.r[i]), i))).trace()).sum()
    }

    fn c_from_skew(&self, rt: &Mat3, i: usize) -> Mat3 {
        Mat3::identity() / self.n() as f64 - rt * self.k[i]
    }

    /// `Σ_TRE = Σ_i C_i Σ_i C_iᵀ` (docs/method.md §6), symmetric.
    pub fn tre_covariance(&self, target_tool: &Vec3, fle: FleCovariance<'_>) -> Result<Mat3, FirstOrderError> {
        fle.check(self.n())?;
        Ok(sandwich_sum(&self.tre_maps(target_tool), &fle))
    }

    /// `Σ_FRE_k = Σ_i B_ki Σ_i B_kiᵀ` (docs/method.md §6), symmetric. Panics if `k ≥ N`.
    pub fn fre_covariance(&self, k: usize, fle: FleCovariance<'_>) -> Result<Mat3, FirstOrderError> {
        fle.check(self.n())?;
        Ok(sandwich_sum(&self.fre_maps(k), &fle))
    }

    /// The 9×9 map `Σ_i B_ki ⊗ B_ki` with `vec Σ_FRE_k = map · vec Σ` for a
    /// homogeneous FLE covariance Σ (docs/method.md §6, §3.7). Panics if `k ≥ N`.
    pub fn fre_covariance_map(&self, k: usize) -> Mat9 {
        self.fre_maps(k).iter().map(|b| kron3(b, b)).sum()
    }

    /// The 9×9 map `Σ_i C_i ⊗ C_i` with `vec Σ_TRE = map · vec Σ` for a
    /// homogeneous FLE covariance (docs/method.md §6).
    pub fn tre_covariance_map(&self, target_tool: &Vec3) -> Mat9 {
        self.tre_maps(target_tool).iter().map(|c| kron3(c, c)).sum()
    }

    /// The TRE bias of a systematic FLE, `TRE_sys = Σ_i C_i f_i` with `f_i`
    /// the systematic error of registered marker `i` (docs/method.md §6).
    pub fn tre_bias(&self, target_tool: &Vec3, fle_systematic: &[Vec3]) -> Result<Vec3, FirstOrderError> {
        self.check_vectors(fle_systematic)?;
        Ok(self.tre_maps(target_tool).iter().zip(fle_systematic).map(|(c, f)| c * f).sum())
    }

    /// The FRE of registered marker `k` for given FLE vectors, `Σ_i B_ki ε_i`
    /// (docs/method.md §6). Panics if `k ≥ N`.
    pub fn fre_of(&self, k: usize, fle: &[Vec3]) -> Result<Vec3, FirstOrderError> {
        self.check_vectors(fle)?;
        Ok(self.fre_maps(k).iter().zip(fle).map(|(b, e)| b * e).sum())
    }

    fn check_vectors(&self, v: &[Vec3]) -> Result<(), FirstOrderError> {
        if v.len() != self.n() {
            return Err(FirstOrderError::LengthMismatch { what: "FLE vectors", expected: self.n(), got: v.len() });
        }
        if v.iter().all(|e| e.iter().all(|x| x.is_finite())) { Ok(()) } else { Err(FirstOrderError::NonFinite) }
    }
}

/// `M = Σ_i (|r_i|² I − r_i r_iᵀ)` of centred points (docs/method.md §6).
pub fn moment_matrix(centred: &[Vec3]) -> Mat3 {
    centred.iter().map(|r| Mat3::identity() * r.norm_squared() - r * r.transpose()).sum()
}

/// `M⁻¹`, refusing a (numerically) singular `M` of a collinear set.
fn invert_moment(m: &Mat3) -> Result<Mat3, FirstOrderError> {
    let e = m.symmetric_eigenvalues();
    let (lo, hi) = (e.min(), e.max());
    if hi <= 0.0 || lo <= DEGENERACY_RATIO * hi {
        return Err(FirstOrderError::Degenerate);
    }
    m.try_inverse().ok_or(FirstOrderError::Degenerate)
}

/// `Σ_i A_i Σ_i A_iᵀ`, symmetrised.
fn sandwich_sum(maps: &[Mat3], fle: &FleCovariance<'_>) -> Mat3 {
    let s: Mat3 = maps.iter().enumerate().map(|(i, a)| a * fle.at(i) * a.transpose()).sum();
    symmetrise(&s)
}

/// `(S + Sᵀ) / 2`: covariances are reported exactly symmetric (docs/method.md §6).
pub fn symmetrise(s: &Mat3) -> Mat3 {
    (s + s.transpose()) * 0.5
}

/// The Kronecker product `A ⊗ B` of two 3×3 matrices:
/// `(A ⊗ B)[3i + k, 3j + l] = A[i, j] B[k, l]`, so that
/// `vec(B X Aᵀ) = (A ⊗ B) vec X` with column-major `vec` (docs/method.md §6).
pub fn kron3(a: &Mat3, b: &Mat3) -> Mat9 {
    Mat9::from_fn(|r, c| a[(r / 3, c / 3)] * b[(r % 3, c % 3)])
}

/// Column-major `vec` of a 3×3 matrix (docs/method.md §6).
pub fn vec3x3(m: &Mat3) -> Vec9 {
    Vec9::from_column_slice(m.as_slice())
}

/// Inverse of [`vec3x3`] (docs/method.md §6).
pub fn unvec3x3(v: &Vec9) -> Mat3 {
    Mat3::from_column_slice(v.as_slice())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{rot_x, rot_y, rot_z};
    use proptest::prelude::*;

    fn arb_rotation() -> impl Strategy<Value = Mat3> {
        (-180.0..180.0f64, -90.0..90.0f64, -180.0..180.0f64).prop_map(|(a, b, c)| rot_z(a) * rot_y(b) * rot_x(c))
    }

    fn arb_vec(s: f64) -> impl Strategy<Value = Vec3> {
        (-s..s, -s..s, -s..s).prop_map(|(x, y, z)| Vec3::new(x, y, z))
    }

    fn arb_points() -> impl Strategy<Value = Vec<Vec3>> {
        prop::collection::vec(arb_vec(60.0), 3..=12).prop_filter("well spread", |pts| {
            let c = centroid(pts);
            let m = moment_matrix(&pts.iter().map(|p| p - c).collect::<Vec<_>>());
            m.symmetric_eigenvalues().min() > 10.0
        })
    }

    fn arb_spd() -> impl Strategy<Value = Mat3> {
        (arb_rotation(), arb_vec(1.0))
            .prop_map(|(q, d)| q * Mat3::from_diagonal(&(d.component_mul(&d) + Vec3::repeat(0.01))) * q.transpose())
    }

    fn close(a: &Mat3, b: &Mat3, tol: f64) -> bool {
        (a - b).abs().max() <= tol * (1.0 + a.abs().max().max(b.abs().max()))
    }

    proptest! {
        #[test]
        fn the_fre_trace_sum_is_the_sum_of_the_fre_covariance_traces(
            pts in arb_points(), r in arb_rotation(), sigma in arb_spd(),
        ) {
            let fo = FirstOrder::new(&pts, &r).unwrap();
            let direct: f64 = (0..fo.n())
                .map(|k| fo.fre_covariance(k, FleCovariance::Homogeneous(sigma)).unwrap().trace())
                .sum();
            let fast = fo.fre_trace_sum(&sigma);
            prop_assert!((fast - direct).abs() <= 1e-10 * direct.abs().max(sigma.trace()), "{fast} vs {direct}");
            // Isotropic FLE: the projection has rank 6 (Fitzpatrick's N <FRE²> = (N − 2) <FLE²>).
            let iso = fo.fre_trace_sum(&Mat3::identity());
            prop_assert!((iso - (3 * fo.n() - 6) as f64).abs() < 1e-9, "{iso}");
        }

        #[test]
        fn translation_and_rotation_invariants(pts in arb_points(), r in arb_rotation(), t in arb_vec(200.0)) {
            let fo = FirstOrder::new(&pts, &r).unwrap();
            let n = fo.n();
            // A shared FLE is a translation: the TRE follows it exactly, the FRE is zero.
            let sum_c: Mat3 = fo.tre_maps(&t).iter().sum();
            prop_assert!(close(&sum_c, &Mat3::identity(), 1e-12));
            // A rigid rotation of the FLE, ε_i = ω × r_i, gives TRE = ω × r_t and no FRE.
            let sum_cr: Mat3 = fo.tre_maps(&t).iter().zip(fo.centred()).map(|(c, ri)| c * skew(ri)).sum();
            prop_assert!(close(&sum_cr, &skew(&fo.centred_target(&t)), 1e-10));
            for k in 0..n {
                let b = fo.fre_maps(k);
                let sum_b: Mat3 = b.iter().sum();
                prop_assert!(sum_b.abs().max() < 1e-12);
                let sum_br: Mat3 = b.iter().zip(fo.centred()).map(|(b, ri)| b * skew(ri)).sum();
                prop_assert!(sum_br.abs().max() < 1e-10);
            }
            // The FREs sum to zero and carry no net moment, for any FLE.
            for i in 0..n {
                let col_sum: Mat3 = (0..n).map(|k| fo.fre_map(k, i)).sum();
                prop_assert!(col_sum.abs().max() < 1e-12);
                let moment: Mat3 = (0..n).map(|k| skew(&fo.centred()[k]) * fo.fre_map(k, i)).sum();
                prop_assert!(moment.abs().max() < 1e-9);
            }
        }

        #[test]
        fn moment_is_symmetric_positive_definite(pts in arb_points(), r in arb_rotation()) {
            let fo = FirstOrder::new(&pts, &r).unwrap();
            let m = fo.moment();
            prop_assert!((m - m.transpose()).abs().max() < 1e-9);
            prop_assert!(m.symmetric_eigenvalues().min() > 0.0);
        }

        #[test]
        fn covariances_are_symmetric_psd(pts in arb_points(), r in arb_rotation(), t in arb_vec(200.0), s in arb_spd()) {
            let fo = FirstOrder::new(&pts, &r).unwrap();
            let hetero: Vec<Mat3> = (0..fo.n()).map(|i| s * (1.0 + i as f64)).collect();
            for fle in [FleCovariance::Homogeneous(s), FleCovariance::Heterogeneous(&hetero)] {
                let c = fo.tre_covariance(&t, fle).unwrap();
                prop_assert_eq!(c, c.transpose());
                prop_assert!(c.symmetric_eigenvalues().min() >= -1e-12 * c.abs().max());
                let f = fo.fre_covariance(0, fle).unwrap();
                prop_assert_eq!(f, f.transpose());
                prop_assert!(f.symmetric_eigenvalues().min() >= -1e-12 * f.abs().max());
            }
        }

        #[test]
        fn kronecker_map_matches_sandwich(pts in arb_points(), r in arb_rotation(), s in arb_spd(), t in arb_vec(200.0)) {
            let fo = FirstOrder::new(&pts, &r).unwrap();
            for k in 0..fo.n() {
                let direct = fo.fre_covariance(k, FleCovariance::Homogeneous(s)).unwrap();
                let via_map = unvec3x3(&(fo.fre_covariance_map(k) * vec3x3(&s)));
                prop_assert!(close(&direct, &via_map, 1e-12));
            }
            let direct = fo.tre_covariance(&t, FleCovariance::Homogeneous(s)).unwrap();
            let via_map = unvec3x3(&(fo.tre_covariance_map(&t) * vec3x3(&s)));
            prop_assert!(close(&direct, &via_map, 1e-12));
        }

        #[test]
        fn isotropic_fre_matches_fitzpatrick_eq3(pts in arb_points(), r in arb_rotation(), sigma in 0.01..1.0f64) {
            // Paper eq. 3: <FRE²> = (1 − 2/N) <FLE²>, the mean over markers.
            let fo = FirstOrder::new(&pts, &r).unwrap();
            let n = fo.n() as f64;
            let s = Mat3::identity() * sigma * sigma;
            let mean_fre2 = (0..fo.n()).map(|k| fo.fre_covariance(k, FleCovariance::Homogeneous(s)).unwrap().trace()).sum::<f64>() / n;
            let fle2 = 3.0 * sigma * sigma;
            prop_assert!((mean_fre2 - (1.0 - 2.0 / n) * fle2).abs() <= 1e-10 * fle2);
        }
    }

    #[test]
    fn vec_and_kronecker_convention() {
        let a = Mat3::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0);
        let b = Mat3::new(0.5, -1.0, 2.0, 0.0, 3.0, 1.0, -2.0, 1.5, 0.25);
        let x = Mat3::new(1.0, 0.0, 2.0, -1.0, 3.0, 0.5, 4.0, 2.0, -3.0);
        // Column-major: vec stacks columns.
        let v = vec3x3(&x);
        assert_eq!((v[1], v[3]), (x[(1, 0)], x[(0, 1)]));
        assert_eq!(unvec3x3(&v), x);
        // vec(B X Aᵀ) = (A ⊗ B) vec X, and kron3 agrees with nalgebra's kronecker.
        let lhs = vec3x3(&(b * x * a.transpose()));
        let rhs = kron3(&a, &b) * v;
        assert!((lhs - rhs).abs().max() < 1e-12);
        let nk = a.kronecker(&b);
        assert!((Mat9::from_fn(|r, c| nk[(r, c)]) - kron3(&a, &b)).abs().max() == 0.0);
    }

    #[test]
    fn first_order_matches_small_perturbation() {
        use crate::geometry::Rigid;
        use crate::registration::register;
        let pts = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(50.0, 10.0, 3.0),
            Vec3::new(-20.0, 40.0, -5.0),
            Vec3::new(10.0, -30.0, 8.0),
        ];
        let truth = Rigid { rotation: rot_x(20.0) * rot_y(-15.0), translation: Vec3::new(-200.0, 100.0, -2200.0) };
        let eps = [
            Vec3::new(1e-4, -2e-4, 3e-4),
            Vec3::new(-3e-4, 1e-4, 0.0),
            Vec3::new(2e-4, 2e-4, -1e-4),
            Vec3::new(0.0, -1e-4, 2e-4),
        ];
        let measured: Vec<Vec3> = pts.iter().zip(&eps).map(|(p, e)| truth.apply(p) + e).collect();
        let est = register(&pts, &measured).unwrap();
        let fo = FirstOrder::new(&pts, &truth.rotation).unwrap();
        let target = Vec3::new(0.0, 0.0, 150.0);
        let tre = est.apply(&target) - truth.apply(&target);
        let predicted: Vec3 = fo.tre_maps(&target).iter().zip(&eps).map(|(c, e)| c * e).sum();
        assert!((tre - predicted).norm() < 1e-8, "{tre} vs {predicted}");
        for k in 0..4 {
            let fre = est.apply(&pts[k]) - measured[k];
            assert!((fre - fo.fre_of(k, &eps).unwrap()).norm() < 1e-8);
        }
    }

    #[test]
    fn visible_subsets_and_errors() {
        let pts = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(5.0, 5.0, 5.0),
        ];
        let fo = FirstOrder::with_visible(&pts, &[true, true, true, false], &Mat3::identity()).unwrap();
        assert_eq!(fo.indices(), &[0, 1, 2]);
        assert!((fo.centroid_tool() - Vec3::new(1.0 / 3.0, 1.0 / 3.0, 0.0)).norm() < 1e-15);
        assert_eq!(
            FirstOrder::with_visible(&pts, &[true, false, true, false], &Mat3::identity()),
            Err(FirstOrderError::TooFewMarkers(2))
        );
        assert!(matches!(
            FirstOrder::with_visible(&pts, &[true], &Mat3::identity()),
            Err(FirstOrderError::LengthMismatch { .. })
        ));
        let line: Vec<Vec3> = (0..4).map(|i| Vec3::new(i as f64, 2.0 * i as f64, 0.0)).collect();
        assert_eq!(FirstOrder::new(&line, &Mat3::identity()), Err(FirstOrderError::Degenerate));
        let mut bad = pts.clone();
        bad[0].x = f64::NAN;
        assert_eq!(FirstOrder::new(&bad, &Mat3::identity()), Err(FirstOrderError::NonFinite));
        let fo = FirstOrder::new(&pts, &Mat3::identity()).unwrap();
        let short = [Mat3::identity(); 2];
        assert!(matches!(
            fo.tre_covariance(&Vec3::zeros(), FleCovariance::Heterogeneous(&short)),
            Err(FirstOrderError::LengthMismatch { .. })
        ));
        assert!(matches!(fo.tre_bias(&Vec3::zeros(), &[Vec3::zeros()]), Err(FirstOrderError::LengthMismatch { .. })));
    }
}
