//! Marker angles θ, φ and speed (docs/method.md §2).

use crate::geometry::Vec3;

/// θ = atan2(n_x, n_z) in degrees: the marker normal `n` (tracker coordinates)
/// projected on the XZ plane (docs/method.md §2).
#[inline]
pub fn theta_deg(n: &Vec3) -> f64 {
    n.x.atan2(n.z).to_degrees()
}

/// φ = atan2(n_y, n_z) in degrees: the normal projected on the YZ plane
/// (docs/method.md §2).
#[inline]
pub fn phi_deg(n: &Vec3) -> f64 {
    n.y.atan2(n.z).to_degrees()
}

/// (θ, φ) of a normal in tracker coordinates, degrees (docs/method.md §2).
#[inline]
pub fn theta_phi_deg(n: &Vec3) -> (f64, f64) {
    (theta_deg(n), phi_deg(n))
}

/// Speed `|x_j − x_(j−1)| / Δt` in mm/s (docs/method.md §2); `None` when Δt is
/// not positive and finite.
#[inline]
pub fn speed(previous: &Vec3, current: &Vec3, dt: f64) -> Option<f64> {
    (dt.is_finite() && dt > 0.0).then(|| (current - previous).norm() / dt)
}

/// Angle in degrees between a marker normal `n` (tracker coordinates) and the
/// direction from the marker at `x` to the camera origin (docs/method.md §5,
/// visibility cone).
#[inline]
pub fn angle_to_camera_deg(x: &Vec3, n: &Vec3) -> f64 {
    let to_cam = -x;
    let c = n.dot(&to_cam) / (n.norm() * to_cam.norm());
    c.clamp(-1.0, 1.0).acos().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn facing_camera_is_zero() {
        assert_eq!(theta_phi_deg(&Vec3::z()), (0.0, 0.0));
        let n = crate::geometry::rot_x(-30.0) * Vec3::z();
        // Rx(α) rotates +z towards −y, so φ = −α (docs/method.md §5).
        assert!((phi_deg(&n) - 30.0).abs() < 1e-12);
        assert!(theta_deg(&n).abs() < 1e-12);
        assert!(angle_to_camera_deg(&Vec3::new(0.0, 0.0, -2200.0), &Vec3::z()) < 1e-9);
        assert_eq!(speed(&Vec3::zeros(), &Vec3::x(), 0.0), None);
        assert_eq!(speed(&Vec3::zeros(), &Vec3::x(), 0.5), Some(2.0));
    }
}
