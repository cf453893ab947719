//! The NDI `.rom` parser on the shared files of testdata/ndi-rom, against
//! what testdata/ndi-rom/SOURCE.md says each holds.
//!
//! SOURCE.md gives coordinates as short decimals (28.59, 7.42…); the files
//! store f32. The stored value is the f32 nearest the decimal, so it is within
//! half an f32 ulp of it: |stored − decimal| ≤ 2⁻²⁴·|decimal|, the tolerance
//! of [`close`] (≈ 1.7e-6 mm at 28.59, below any meaningful tool tolerance
//! and far below the 0.01 mm of the decimals). Values SOURCE.md does not give
//! (the maximum angle of 8700339, the HoloLens coordinates…) were read
//! independently with Python's `struct` on the same bytes and are exact.

use std::path::PathBuf;
use trackerr_core::Vec3;
use trackerr_server::import::ImportErrorKind;
use trackerr_server::import::rom::{MARKER_TYPE_PASSIVE_SPHERE, RomTool, parse};

fn data(name: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../testdata/ndi-rom").join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn rom(name: &str) -> RomTool {
    parse(&data(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Whether `got` is the f32 nearest `want` could be: within half an f32 ulp.
fn close(got: f64, want: f64) -> bool {
    (got - want).abs() <= want.abs() * f64::from(f32::EPSILON) / 2.0
}

fn assert_points(name: &str, what: &str, got: &[Vec3], want: &[[f64; 3]]) {
    assert_eq!(got.len(), want.len(), "{name} {what}: {got:?}");
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(g.iter().zip(w).all(|(g, w)| close(*g, *w)), "{name} {what}[{k}]: {g:?}, want {w:?}");
    }
}

/// What SOURCE.md (or, where it is silent, the Python check) gives of a file.
struct Expected {
    name: &'static str,
    positions: &'static [[f64; 3]],
    normals: Option<[f64; 3]>,
    max_angle_deg: f64,
    min_markers: u32,
    max_error_mm: f64,
    manufacturer: &'static str,
    part_number: &'static str,
    tool_type: u32,
}

const EXPECTED: [Expected; 4] = [
    Expected {
        name: "8700340.rom",
        positions: &[[0.0, 0.0, 0.0], [0.0, 0.0, 50.0], [0.0, 25.0, 100.0], [0.0, -25.0, 135.0]],
        normals: Some([1.0, 0.0, 0.0]),
        max_angle_deg: 90.0,
        min_markers: 4,
        max_error_mm: 0.75,
        manufacturer: "NDI",
        part_number: "8700340",
        tool_type: 2,
    },
    Expected {
        name: "8700339.rom",
        positions: &[[0.0, 0.0, 0.0], [0.0, 28.59, 41.02], [0.0, 0.0, 88.0], [0.0, -44.32, 40.45]],
        normals: Some([1.0, 0.0, 0.0]),
        max_angle_deg: 90.0,
        min_markers: 4,
        max_error_mm: 0.75,
        manufacturer: "NDI",
        part_number: "8700339",
        tool_type: 1,
    },
    Expected {
        name: "8700302.rom",
        positions: &[[-113.0, -65.0, 7.42], [-113.0, 43.0, 7.42], [-13.0, 65.0, 7.42], [0.0, -65.0, 7.42]],
        normals: Some([0.0, 0.0, 1.0]),
        max_angle_deg: 90.0,
        min_markers: 3,
        max_error_mm: 2.0,
        manufacturer: "NDI",
        part_number: "8700302",
        tool_type: 1,
    },
    Expected {
        name: "HoloLens.rom",
        positions: &[
            [-41.3489990234375, -0.56170654296875, -33.98370361328125],
            [-1.908538818359375, -29.379364013671875, 18.34088134765625],
            [7.5369873046875, 29.050811767578125, -13.44097900390625],
            [35.72052001953125, 0.890228271484375, 29.08380126953125],
        ],
        normals: None,
        max_angle_deg: 90.0,
        min_markers: 3,
        max_error_mm: 2.0,
        manufacturer: "Robarts",
        part_number: "HoloLens",
        tool_type: 1,
    },
];

#[test]
fn shared_files_parse_as_source_md_says() {
    for e in &EXPECTED {
        let t = rom(e.name);
        assert_points(e.name, "positions", &t.positions, e.positions);
        match (e.normals, &t.normals) {
            (None, None) => {}
            (Some(n), Some(got)) => assert_points(e.name, "normals", got, &vec![n; e.positions.len()]),
            (want, got) => panic!("{}: normals {got:?}, want {want:?} for each marker", e.name),
        }
        let m = &t.metadata;
        assert_eq!(m.max_marker_angle_deg, e.max_angle_deg, "{}", e.name);
        assert_eq!(m.ndi.min_markers, e.min_markers, "{}", e.name);
        // 0.75 and 2.0 are exact in f32.
        assert_eq!(m.ndi.max_error_mm, e.max_error_mm, "{}", e.name);
        assert_eq!(m.ndi.manufacturer, e.manufacturer, "{}", e.name);
        assert_eq!(m.ndi.part_number, e.part_number, "{}", e.name);
        assert_eq!(m.ndi.marker_type, MARKER_TYPE_PASSIVE_SPHERE, "{}", e.name);
        assert_eq!(m.ndi.tool_type, e.tool_type, "{}", e.name);
    }
}

/// SOURCE.md calls the four HoloLens markers non-coplanar; the file's
/// markers are in fact coplanar to within a micrometre (a flat marker plate):
/// the fourth is 0.00088 mm off the plane of the first three, whose triangle
/// is 1889 mm². Coplanar markers register fine (only collinear ones do not),
/// so the tool is accepted; this test pins what the file holds.
#[test]
fn hololens_markers_are_coplanar_but_spread() {
    let p = rom("HoloLens.rom").positions;
    let normal = (p[1] - p[0]).cross(&(p[2] - p[0]));
    let area = normal.norm() / 2.0;
    let off_plane = normal.normalize().dot(&(p[3] - p[0]));
    assert!((area - 1889.43).abs() < 0.01, "{area}");
    assert!(off_plane.abs() < 1e-3, "{off_plane}");
}

#[test]
fn the_collinear_probe_is_refused() {
    let e = parse(&data("8700248.rom")).unwrap_err();
    assert_eq!((e.kind, e.status(), e.field.as_str()), (ImportErrorKind::Unusable, 422, "markers"), "{e}");
    assert!(e.message.contains("collinear"), "{}", e.message);
    assert!(e.message.contains("no 6-DoF registration is possible"), "{}", e.message);
}
