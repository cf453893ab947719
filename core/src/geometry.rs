//! Small geometric vocabulary shared by every module: vectors, rigid
//! transforms and the elementary rotations of docs/method.md §5.

use nalgebra::{Matrix3, Rotation3, Vector3};

/// A point or direction in millimetres.
pub type Vec3 = Vector3<f64>;
/// A 3×3 matrix (rotations, covariances in mm²).
pub type Mat3 = Matrix3<f64>;

/// A rigid transform `x = R·p + T` mapping tool coordinates to tracker
/// coordinates (docs/method.md §3.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// `R`, a proper rotation.
    pub rotation: Mat3,
    /// `T`, in millimetres.
    pub translation: Vec3,
}

impl Rigid {
    /// The identity transform.
    pub fn identity() -> Self {
        Self { rotation: Mat3::identity(), translation: Vec3::zeros() }
    }

    /// `R·p + T`.
    #[inline]
    pub fn apply(&self, p: &Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    /// `R·n`, for directions such as marker normals.
    #[inline]
    pub fn rotate(&self, n: &Vec3) -> Vec3 {
        self.rotation * n
    }

    /// The inverse transform, `p = Rᵀ(x − T)`.
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self { rotation: rt, translation: -(rt * self.translation) }
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Rigid) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }
}

/// Right-handed rotation by `deg` degrees about tracker X (docs/method.md §5, `Rx`).
pub fn rot_x(deg: f64) -> Mat3 {
    Rotation3::from_axis_angle(&Vector3::x_axis(), deg.to_radians()).into_inner()
}

/// Right-handed rotation by `deg` degrees about tracker Y (docs/method.md §5, `Ry`).
pub fn rot_y(deg: f64) -> Mat3 {
    Rotation3::from_axis_angle(&Vector3::y_axis(), deg.to_radians()).into_inner()
}

/// Right-handed rotation by `deg` degrees about tracker Z (docs/method.md §5, `Rz`).
pub fn rot_z(deg: f64) -> Mat3 {
    Rotation3::from_axis_angle(&Vector3::z_axis(), deg.to_radians()).into_inner()
}

/// The cross-product matrix `[v]×` of docs/method.md §6: `[v]× w = v × w`.
#[inline]
pub fn skew(v: &Vec3) -> Mat3 {
    Mat3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Whether `m` is a proper rotation: orthonormal within `tol` (max abs entry of
/// `MᵀM − I`) and determinant +1 within `tol`.
pub fn is_rotation(m: &Mat3, tol: f64) -> bool {
    let e = m.transpose() * m - Mat3::identity();
    e.iter().all(|v| v.abs() <= tol) && (m.determinant() - 1.0).abs() <= tol
}

/// The unit quaternion `(w, x, y, z)` of rotation `r` (Hamilton, scalar
/// first, as NDI trackers and OpenIGTLink report it), `w ≥ 0` when the trace
/// leads: Shepperd's method, from the largest of `1 + tr R` and
/// `1 + 2 R_kk − tr R` for numerical stability, then normalised.
pub fn quaternion_of(r: &Mat3) -> [f64; 4] {
    let trace = r.trace();
    let q = if trace > r[(0, 0)].max(r[(1, 1)]).max(r[(2, 2)]) {
        let s = 2.0 * (1.0 + trace).sqrt();
        [s / 4.0, (r[(2, 1)] - r[(1, 2)]) / s, (r[(0, 2)] - r[(2, 0)]) / s, (r[(1, 0)] - r[(0, 1)]) / s]
    } else if r[(0, 0)] >= r[(1, 1)] && r[(0, 0)] >= r[(2, 2)] {
        let s = 2.0 * (1.0 + r[(0, 0)] - r[(1, 1)] - r[(2, 2)]).sqrt();
        [(r[(2, 1)] - r[(1, 2)]) / s, s / 4.0, (r[(0, 1)] + r[(1, 0)]) / s, (r[(0, 2)] + r[(2, 0)]) / s]
    } else if r[(1, 1)] >= r[(2, 2)] {
        let s = 2.0 * (1.0 + r[(1, 1)] - r[(0, 0)] - r[(2, 2)]).sqrt();
        [(r[(0, 2)] - r[(2, 0)]) / s, (r[(0, 1)] + r[(1, 0)]) / s, s / 4.0, (r[(1, 2)] + r[(2, 1)]) / s]
    } else {
        let s = 2.0 * (1.0 + r[(2, 2)] - r[(0, 0)] - r[(1, 1)]).sqrt();
        [(r[(1, 0)] - r[(0, 1)]) / s, (r[(0, 2)] + r[(2, 0)]) / s, (r[(1, 2)] + r[(2, 1)]) / s, s / 4.0]
    };
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    q.map(|v| v / n)
}

/// The rotation of the unit quaternion `(w, x, y, z)` (Hamilton, scalar
/// first; the inverse of [`quaternion_of`]). `q` must already be unit length.
pub fn rotation_of_unit_quaternion([w, x, y, z]: [f64; 4]) -> Mat3 {
    Mat3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// The proper rotation nearest to `m` in the Frobenius norm: the orthogonal
/// polar factor `U·diag(1, 1, ±1)·Vᵀ` of `m = U Σ Vᵀ`, the sign making the
/// determinant +1 (docs/method.md §3.8.1: a pose sent as f32 is orthonormal
/// only to about 1e-7). `None` for non-finite entries.
pub fn nearest_rotation(m: &Mat3) -> Option<Mat3> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut d = Mat3::identity();
    if (u * v_t).determinant() < 0.0 {
        let smallest = svd.singular_values.imin();
        d[(smallest, smallest)] = -1.0;
    }
    Some(u * d * v_t).filter(|r| r.iter().all(|v| v.is_finite()))
}

/// Centroid of a non-empty set of points.
pub fn centroid(points: &[Vec3]) -> Vec3 {
    let mut c = Vec3::zeros();
    for p in points {
        c += p;
    }
    c / points.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nearest_rotation_of_an_f32_pose_is_a_rotation_next_to_it() {
        for (a, b, c) in [(10.0, 20.0, 30.0), (-170.0, 85.0, 3.0), (0.0, 0.0, 0.0), (179.9, -0.1, 90.0)] {
            let r = rot_x(a) * rot_y(b) * rot_z(c);
            // Exact rotations are kept (to rounding).
            assert!((nearest_rotation(&r).unwrap() - r).abs().max() < 1e-15);
            // f32 rounding (about 6e-8 per entry) is removed, moving no entry by more than it.
            let rounded = r.map(|v| f64::from(v as f32));
            let n = nearest_rotation(&rounded).unwrap();
            assert!(is_rotation(&n, 1e-15), "{a} {b} {c}");
            assert!((n - rounded).abs().max() < 2e-7, "{a} {b} {c}");
        }
        // A reflection is turned into the nearest proper rotation.
        let reflected = Mat3::from_diagonal(&Vec3::new(1.0, 1.0, -1.0));
        assert!(is_rotation(&nearest_rotation(&reflected).unwrap(), 1e-15));
        assert!(nearest_rotation(&Mat3::from_element(f64::NAN)).is_none());
    }

    #[test]
    fn elementary_rotations_are_right_handed() {
        let y = rot_x(90.0) * Vec3::y();
        assert!((y - Vec3::z()).norm() < 1e-12);
        let z = rot_y(90.0) * Vec3::z();
        assert!((z - Vec3::x()).norm() < 1e-12);
        let x = rot_z(90.0) * Vec3::x();
        assert!((x - Vec3::y()).norm() < 1e-12);
    }

    #[test]
    fn inverse_and_compose() {
        let t = Rigid { rotation: rot_x(20.0) * rot_z(-35.0), translation: Vec3::new(1.0, -2.0, 3.0) };
        let id = t.compose(&t.inverse());
        assert!((id.rotation - Mat3::identity()).norm() < 1e-12);
        assert!(id.translation.norm() < 1e-12);
        assert!(is_rotation(&t.rotation, 1e-12));
        let v = Vec3::new(0.3, 0.4, 0.5);
        assert!((skew(&v) * Vec3::x() - v.cross(&Vec3::x())).norm() < 1e-15);
    }

    #[test]
    fn quaternions_round_trip_on_every_branch() {
        // Rotations whose largest term is the trace, R_xx, R_yy and R_zz in turn.
        for r in [rot_x(20.0) * rot_z(-35.0), rot_x(170.0), rot_y(170.0), rot_z(170.0), rot_x(90.0) * rot_y(179.0)] {
            let q = quaternion_of(&r);
            assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-15);
            assert!((rotation_of_unit_quaternion(q) - r).abs().max() < 1e-15, "{r}");
        }
        // 90° about z: (cos 45°, 0, 0, sin 45°).
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((rotation_of_unit_quaternion([h, 0.0, 0.0, h]) - rot_z(90.0)).abs().max() < 1e-15);
    }
}
