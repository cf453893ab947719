//! The shared PLUS recordings (`testdata/plus-sequences/`, SOURCE.md) through
//! the `plus` importer: per file and transform the frames that survive their
//! status, the first and last time stamps, the first matrix as recorded, and
//! the orthonormality SOURCE.md gives; one relative pose of
//! EightLandmarkPoints checked against an exact hand computation.
//!
//! The expected numbers were read from the files with an independent script
//! (Python, text splitting and `float`), not with the importer.

use std::path::PathBuf;
use trackerr_core::frames::PoseFrames;
use trackerr_core::geometry::{Mat3, Rigid, Vec3, is_rotation};
use trackerr_server::import::{ImportError, ImportErrorKind, Limits, Options, ParsedSession, plus};

const EIGHT: &str = "EightLandmarkPointsTrackedForPhantomRegistration.igs.mha";
const SYNTHETIC: &str = "SyntheticTrackerBuffer20.igs.mha";
const WATER: &str = "WaterTankBottomTranslationTrackerBuffer-trimmed.igs.mha";
const NWIRE: &str = "NwirePhantomFreehand.igs.nrrd";

fn data(name: &str) -> Vec<u8> {
    std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../testdata/plus-sequences").join(name)).unwrap()
}

fn parse(file: &str, transform: &str, relative_to: Option<&str>) -> Result<ParsedSession, ImportError> {
    let options =
        Options { transform: Some(transform.into()), relative_to: relative_to.map(Into::into), ..Options::default() };
    plus::parse_with(&data(file), &options, &Limits::default())
}

fn poses(s: ParsedSession) -> (PoseFrames, Vec<[f64; 4]>) {
    match s {
        ParsedSession::Poses { frame_rate_hz, frames, last_rows, tracker_rms_mm } => {
            assert_eq!(frame_rate_hz, None, "the format states no frame rate");
            assert!(tracker_rms_mm.is_empty());
            assert_eq!(frames.times.len(), frames.poses.len());
            assert_eq!(last_rows.len(), frames.poses.len());
            (frames, last_rows)
        }
        other => panic!("not poses: {other:?}"),
    }
}

/// Max entry of |RᵀR − I|.
fn orthonormality(r: &Mat3) -> f64 {
    (r.transpose() * r - Mat3::identity()).abs().max()
}

/// The row-major 4×4 of a pose and its last row.
#[rustfmt::skip]
fn matrix(pose: &Rigid, last: &[f64; 4]) -> [f64; 16] {
    let (r, t) = (pose.rotation, pose.translation);
    [
        r[(0, 0)], r[(0, 1)], r[(0, 2)], t.x,
        r[(1, 0)], r[(1, 1)], r[(1, 2)], t.y,
        r[(2, 0)], r[(2, 1)], r[(2, 2)], t.z,
        last[0], last[1], last[2], last[3],
    ]
}

/// What one transform of one file holds.
struct Expected {
    file: &'static str,
    transform: &'static str,
    /// Frames whose status is OK.
    frames: usize,
    first_t: f64,
    last_t: f64,
    /// The first frame's matrix as recorded.
    first: [f64; 16],
    /// Max |RᵀR − I| over the frames, at most (SOURCE.md's figure per file).
    orthonormality: f64,
}

#[rustfmt::skip]
const EXPECTED: [Expected; 8] = [
    Expected {
        file: SYNTHETIC, transform: "ToolToTracker", frames: 20, first_t: 1.0, last_t: 10.5,
        first: [1.0, 0.0, 0.0, 10.0, 0.0, 1.0, 0.0, 20.0, 0.0, 0.0, 1.0, 30.0, 0.0, 0.0, 0.0, 1.0],
        orthonormality: 1e-15,
    },
    Expected {
        file: EIGHT, transform: "ReferenceToTracker", frames: 1000,
        first_t: 280.4611428572264, last_t: 347.0668714287492,
        first: [
            0.6278287152239833, 0.7486140494416478, 0.2135030864657288, 359.30830078125,
            -0.2364147071611762, -0.07788199968763754, 0.9686595230591314, -154.7068359375,
            0.7416904458513711, -0.6584742182096965, 0.1281416667586436, 9.48779296875,
            -0.0, 0.0, -0.0, 1.0,
        ],
        orthonormality: 5.12e-4,
    },
    Expected {
        file: EIGHT, transform: "StylusToTracker", frames: 1000,
        first_t: 280.4611428572264, last_t: 347.0668714287492,
        first: [
            0.6839311099507384, 0.3606821426434717, -0.6342950669272663, 315.55283203125,
            0.5270621377504353, 0.3570516157330754, 0.7713825925993154, 9.82265625,
            0.5046740226288615, -0.8617411412031651, 0.0542060719254538, -36.05361328125,
            -0.0, 0.0, -0.0, 1.0,
        ],
        orthonormality: 4.76e-4,
    },
    Expected {
        file: WATER, transform: "ProbeToTracker", frames: 801, first_t: 7415.679586, last_t: 7436.385229,
        first: [
            0.0087153, -0.161504, 0.986973, 194.556, 0.127109, 0.979214, 0.159142, -32.4817,
            -0.991883, 0.124029, 0.0291359, 5.69268, -0.0, 0.0, -0.0, 1.0,
        ],
        orthonormality: 4.32e-4,
    },
    Expected {
        file: WATER, transform: "ReferenceToTracker", frames: 801, first_t: 7415.679586, last_t: 7436.385229,
        first: [
            0.0637234, 0.990355, 0.124049, 101.129, 0.998014, -0.0633744, -0.00584221, -22.9939,
            0.00207164, 0.124169, -0.992333, 88.1807, -0.0, 0.0, -0.0, 1.0,
        ],
        orthonormality: 3.42e-4,
    },
    Expected {
        file: WATER, transform: "StylusToTracker", frames: 801, first_t: 7415.679586, last_t: 7436.385229,
        first: [
            -0.0644998, -0.560623, -0.825585, 505.42, -0.997898, 0.0363462, 0.0535242, -128.476,
            2.84176e-005, 0.827331, -0.561751, 77.9115, 0.0, 0.0, 0.0, 1.0,
        ],
        orthonormality: 3.23e-4,
    },
    Expected {
        file: NWIRE, transform: "ProbeToTracker", frames: 97, first_t: 345.627957, last_t: 355.783014,
        first: [
            0.956683, -0.263308, 0.124204, -190.886, 0.269031, 0.962616, -0.0315089, -98.0911,
            -0.111264, 0.0635588, 0.991756, -1949.07, 0.0, 0.0, 0.0, 1.0,
        ],
        orthonormality: 2.52e-6,
    },
    Expected {
        file: NWIRE, transform: "ReferenceToTracker", frames: 97, first_t: 345.627957, last_t: 355.783014,
        first: [
            0.260287, 0.964665, 0.0408926, -208.632, -0.96117, 0.262899, -0.0838866, -115.511,
            -0.0916731, -0.0174702, 0.995636, -1992.7, 0.0, 0.0, 0.0, 1.0,
        ],
        orthonormality: 1.27e-6,
    },
];

#[test]
fn every_shared_transform_reads_as_recorded() {
    for e in &EXPECTED {
        let what = format!("{} {}", e.file, e.transform);
        let (frames, last_rows) = poses(parse(e.file, e.transform, None).unwrap_or_else(|err| panic!("{what}: {err}")));
        assert_eq!(frames.poses.len(), e.frames, "{what}");
        assert_eq!(frames.times.first(), Some(&e.first_t), "{what}");
        assert_eq!(frames.times.last(), Some(&e.last_t), "{what}");
        assert!(frames.times.windows(2).all(|w| w[0] < w[1]), "{what}");
        // Exactly the recorded numbers: nothing orthonormalised.
        assert_eq!(matrix(&frames.poses[0], &last_rows[0]), e.first, "{what}");
        let worst = frames.poses.iter().map(|p| orthonormality(&p.rotation)).fold(0.0, f64::max);
        assert!(worst <= e.orthonormality, "{what}: max |RᵀR − I| {worst:e}");
        assert!(frames.poses.iter().all(|p| is_rotation(&p.rotation, plus::ROTATION_TOLERANCE)), "{what}");
        assert!(last_rows.iter().all(|l| l == &[0.0, 0.0, 0.0, 1.0]), "{what}");
    }
}

/// SOURCE.md's orthonormality per file (max over its transforms): 5.1e-4,
/// 4.3e-4, 2.5e-6; exact in the synthetic file. The 1e-6 of csv-poses would
/// refuse the two real mha files.
#[test]
fn real_rotations_are_orthonormal_only_approximately() {
    for (file, figure) in [(EIGHT, 5.1e-4), (WATER, 4.3e-4), (NWIRE, 2.5e-6)] {
        let worst = EXPECTED
            .iter()
            .filter(|e| e.file == file)
            .flat_map(|e| poses(parse(file, e.transform, None).unwrap()).0.poses)
            .map(|p| orthonormality(&p.rotation))
            .fold(0.0, f64::max);
        assert!((worst - figure).abs() < 0.05 * figure, "{file}: {worst:e} vs {figure:e}");
    }
}

#[test]
fn the_source_md_first_stylus_matrix() {
    let (frames, _) = poses(parse(EIGHT, "StylusToTrackerTransform", None).unwrap());
    let p = &frames.poses[0];
    assert_eq!(
        [p.rotation[(0, 0)], p.rotation[(0, 1)], p.rotation[(0, 2)], p.translation.x],
        [0.6839311099507384, 0.3606821426434717, -0.6342950669272663, 315.55283203125]
    );
}

/// NwirePhantom's StylusToTracker is INVALID in all 97 frames: no pose left,
/// alone or relative to the reference.
#[test]
fn an_all_invalid_transform_has_no_usable_frame() {
    for relative_to in [None, Some("Reference")] {
        let e = parse(NWIRE, "StylusToTracker", relative_to).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "frames"), "{e}");
        assert!(e.message.contains("no usable frame") && e.message.contains("of 97 frames"), "{}", e.message);
    }
}

#[test]
fn unknown_transforms_list_the_files_names() {
    let e = parse(WATER, "NeedleToTracker", None).unwrap_err();
    assert_eq!((e.status(), e.field.as_str()), (422, "transform"));
    assert!(e.message.contains(r#""ProbeToTracker", "ReferenceToTracker", "StylusToTracker""#), "{}", e.message);
    let e = parse(WATER, "StylusToTracker", Some("Phantom")).unwrap_err();
    assert_eq!((e.status(), e.field.as_str()), (422, "relative_to"));
    assert!(e.message.contains(r#""ProbeToTracker""#), "{}", e.message);
}

/// Frame 0 of EightLandmarkPoints relative to its reference,
/// `inv(ReferenceToTracker) · StylusToTracker`, against the exact product:
/// computed in rational arithmetic (Python `fractions`, Gauss–Jordan on the
/// recorded f64 values) and rounded once. The importer's f64 inverse and
/// product differ from it by rounding only: the 4×4 has a near-orthonormal
/// block and a 390 mm translation, so the errors stay near `u · 390 mm ≈
/// 1e-13` mm; 1e-9 (mm, and dimensionless for the block) leaves room for any
/// ordering of the sums while lying 10⁷ below the 0.036 mm by which the
/// transpose of the rotation block (`Rigid::inverse`) misses this frame.
#[test]
fn eight_landmark_stylus_relative_to_reference_by_hand() {
    #[rustfmt::skip]
    let exact = [
        0.6789244499529342, -0.49707749450823535, -0.5403334263986506, -100.1401720762253,
        0.1385971977872401, 0.8095868754274829, -0.5705599360891428, -15.579590463638317,
        0.720959297937716, 0.3123774897252387, 0.6185903930116343, 144.1595418691635,
        0.0, 0.0, 0.0, 1.0,
    ];
    for relative_to in ["Reference", "ReferenceToTracker", "ReferenceToTrackerTransform"] {
        let (frames, last_rows) = poses(parse(EIGHT, "StylusToTracker", Some(relative_to)).unwrap());
        assert_eq!(frames.poses.len(), 1000, "{relative_to}");
        assert_eq!(frames.times[0], 280.4611428572264);
        let got = matrix(&frames.poses[0], &last_rows[0]);
        for (k, (g, x)) in got.iter().zip(&exact).enumerate() {
            assert!((g - x).abs() < 1e-9, "{relative_to}: entry {k}: {g} vs {x}");
        }
        // The relative blocks stay within the tolerance (6.9e-4 at worst).
        let worst = frames.poses.iter().map(|p| orthonormality(&p.rotation)).fold(0.0, f64::max);
        assert!(worst < 6.9e-4 && worst > 6.8e-4, "{worst:e}");
    }
    // The test tells the exact inverse from the transpose.
    let (stylus, _) = poses(parse(EIGHT, "StylusToTracker", None).unwrap());
    let (reference, _) = poses(parse(EIGHT, "ReferenceToTracker", None).unwrap());
    let by_transpose = reference.poses[0].inverse().compose(&stylus.poses[0]);
    let miss = (by_transpose.translation - Vec3::new(exact[3], exact[7], exact[11])).abs().max();
    assert!((miss - 0.0358).abs() < 1e-3, "{miss}");
}

/// Other relative pairs of the shared files: every frame survives.
#[test]
fn other_relative_pairs() {
    for (file, transform, frames) in
        [(WATER, "StylusToTracker", 801), (WATER, "ProbeToTracker", 801), (NWIRE, "ProbeToTracker", 97)]
    {
        let (poses, _) = poses(parse(file, transform, Some("Reference")).unwrap());
        assert_eq!(poses.poses.len(), frames, "{file} {transform}");
    }
}
