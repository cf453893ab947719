//! Conformance of the pivot calibration (docs/method.md §3.3) with
//! scikit-surgery's algebraic least squares on its own recording
//! (`testdata/pivot-sksurgery/SOURCE.md`): 1151 tool-to-tracker poses, and the
//! 57-pose subset that scikit-surgerycalibration's tests use.

use std::path::{Path, PathBuf};
use trackerr_core::geometry::{Mat3, Rigid, Vec3};
use trackerr_core::pivot::{PivotError, pivot_calibration, pivot_tip};

/// The peers print three decimals, so a printed value `v` stands for the
/// interval `v ± 5e-4` (rounding). We allow that rounding plus 1e-3 of
/// genuine numerical disagreement (different QR/SVD implementations, and the
/// text files' 10 significant digits): an agreement at the peers' printed
/// precision, no tighter claim.
const TOLERANCE: f64 = 1e-3 + 5e-4;

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../testdata/pivot-sksurgery")
}

/// One 4×4 homogeneous tool-to-tracker matrix, whitespace separated.
fn read_pose(path: &Path) -> Rigid {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let v: Vec<f64> = text.split_whitespace().map(|t| t.parse().expect("number")).collect();
    assert_eq!(v.len(), 16, "{}: expected 16 numbers", path.display());
    assert_eq!(&v[12..], &[0.0, 0.0, 0.0, 1.0], "{}: last row", path.display());
    Rigid { rotation: Mat3::from_fn(|r, c| v[4 * r + c]), translation: Vec3::new(v[3], v[7], v[11]) }
}

/// All poses, sorted by file name (the nanosecond time stamp).
fn all_poses() -> Vec<Rigid> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(data_dir().join("poses"))
        .expect("poses dir")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "txt"))
        .collect();
    files.sort();
    files.iter().map(|f| read_pose(f)).collect()
}

/// The poses listed in `subset-57.txt`.
fn subset_poses() -> Vec<Rigid> {
    let list = std::fs::read_to_string(data_dir().join("subset-57.txt")).expect("subset list");
    list.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(|f| read_pose(&data_dir().join("poses").join(f)))
        .collect()
}

fn assert_close(what: &str, got: &[f64], want: &[f64]) {
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() <= TOLERANCE, "{what}: got {got:?}, scikit-surgery {want:?}");
    }
}

fn check(poses: &[Rigid], residual: f64, tip: [f64; 3], divot: [f64; 3]) {
    let cal = pivot_calibration(poses).expect("calibrates");
    eprintln!(
        "N={} residual {:.6} tip {:.6?} divot {:.6?} pts_rms {:.6} cond {:.4} tip sd {:.4?}",
        cal.frames_used,
        cal.component_rms_mm,
        cal.tip.as_slice(),
        cal.divot.as_slice(),
        cal.pts_rms_mm,
        cal.condition_number,
        cal.tip_covariance_mm2.diagonal().map(f64::sqrt).as_slice()
    );
    assert_eq!(cal.frames_used, poses.len());
    assert_close("residual", &[cal.component_rms_mm], &[residual]);
    assert_close("tip", cal.tip.as_slice(), &tip);
    assert_close("divot", cal.divot.as_slice(), &divot);
    assert!(cal.warnings.is_empty(), "{:?}", cal.warnings);
    // The fast path reaches the same optimum.
    let fast = pivot_tip(poses).expect("fast path calibrates");
    assert!((fast.tip - cal.tip).abs().max() < 1e-8);
    assert!((fast.divot - cal.divot).abs().max() < 1e-8);
    assert!((fast.pts_rms_mm - cal.pts_rms_mm).abs() < 1e-9);
}

#[test]
fn all_1151_poses() {
    let poses = all_poses();
    assert_eq!(poses.len(), 1151);
    check(&poses, 1.838, [-14.476, 395.143, -7.558], [-805.285, -85.448, -2112.066]);
}

#[test]
fn subset_of_57_poses() {
    let poses = subset_poses();
    assert_eq!(poses.len(), 57);
    check(&poses, 1.761, [-14.473, 394.634, -7.407], [-804.742, -85.474, -2112.131]);
}

#[test]
fn one_pose_is_refused() {
    let poses = subset_poses();
    let err = pivot_calibration(&poses[..1]).unwrap_err();
    assert_eq!(err, PivotError::TooFewPoses(1));
    assert!(err.to_string().contains("rank deficient"), "{err}");
    assert_eq!(pivot_tip(&poses[..1]).unwrap_err(), PivotError::TooFewPoses(1));
}
