//! Conformance of the binary importers on the real recordings of testdata/.
//!
//! * Optotrak probe (testdata/optotrak-probe): each probing recording exists
//!   as C3D (metres) and N3D (millimetres). The C3D labels are, in point
//!   order, `Probe1`..`Probe6` (points 1–6, the probe of probe-tool.json)
//!   then 35 body markers (`WheelchairRearR` … `GloveR3`); N3D marker k is
//!   C3D point k. With an ad-hoc tool of all 41 labels both files must give
//!   the same seen masks and positions within 1e-3 mm.
//! * Sample02: one recording stored as DEC, Intel and SGI/MIPS, each as
//!   integer and float. Float storages agree exactly; integer vs float
//!   within one quantisation step |POINT:SCALE| (see `same_points`: the
//!   pc/sgi integer writer truncated rather than rounded, 59 of 8928 samples
//!   are a whole step off; dec_int is within f32 rounding).
//! * Sample01: Eb015 as Intel/DEC × integer/float, likewise.
//! * Every point of every file equals what the `c3dio` crate reads.

use std::collections::BTreeMap;
use std::path::PathBuf;
use trackerr_core::Vec3;
use trackerr_core::frames::MarkerFrames;
use trackerr_core::tool::{Marker, Tool};
use trackerr_server::import::c3d::C3dPoints;
use trackerr_server::import::{Format, ImportErrorKind, ParsedSession, n3d, parse};

const PROBINGS: [&str; 5] = ["acromion", "medial_epicondyle", "olecrane", "radial_styloid", "ulnar_styloid"];

fn data(rel: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../testdata").join(rel);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// A tool whose marker ids are `ids` (positions are irrelevant here).
fn tool_of(ids: &[String]) -> Tool {
    let markers = ids
        .iter()
        .enumerate()
        .map(|(k, id)| Marker { id: id.clone(), position: Vec3::new(k as f64, (k * k) as f64, 1.0), normal: None })
        .collect();
    Tool::new("ad-hoc", markers, None, BTreeMap::new()).unwrap()
}

/// The probe of probe-tool.json.
fn probe_tool() -> Tool {
    let v: serde_json::Value = serde_json::from_slice(&data("optotrak-probe/probe-tool.json")).unwrap();
    let markers = v["markers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            let p: Vec<f64> = m["position"].as_array().unwrap().iter().map(|c| c.as_f64().unwrap()).collect();
            Marker { id: m["id"].as_str().unwrap().into(), position: Vec3::new(p[0], p[1], p[2]), normal: None }
        })
        .collect();
    Tool::new(v["name"].as_str().unwrap(), markers, Some(Vec3::zeros()), BTreeMap::new()).unwrap()
}

fn labels(rel: &str) -> Vec<String> {
    C3dPoints::new(&data(rel)).unwrap().labels
}

fn markers(s: ParsedSession) -> (MarkerFrames, Option<f64>, Vec<String>) {
    match s {
        ParsedSession::Markers { frames, frame_rate_hz, ignored_labels, .. } => {
            (frames.to_frames(), frame_rate_hz, ignored_labels)
        }
        ParsedSession::Poses { .. } => panic!("expected markers"),
    }
}

/// Max |a − b| over samples seen in both; the seen masks must agree.
fn max_diff(a: &MarkerFrames, b: &MarkerFrames) -> f64 {
    assert_eq!((a.len(), a.n_markers), (b.len(), b.n_markers));
    assert_eq!(a.seen, b.seen, "seen masks differ");
    let mut d = 0.0f64;
    for (k, (p, q)) in a.positions.iter().zip(&b.positions).enumerate() {
        if a.seen[k] {
            d = d.max((p - q).abs().max());
        }
    }
    d
}

#[test]
fn optotrak_c3d_and_n3d_agree_on_all_41_markers() {
    let ids = labels("optotrak-probe/probing_acromion.c3d");
    assert_eq!(ids.len(), 41);
    assert_eq!(&ids[..6], ["Probe1", "Probe2", "Probe3", "Probe4", "Probe5", "Probe6"]);
    let tool = tool_of(&ids);
    let mut worst = 0.0f64;
    for name in PROBINGS {
        let c3d_bytes = data(&format!("optotrak-probe/probing_{name}.c3d"));
        assert_eq!(C3dPoints::new(&c3d_bytes).unwrap().labels, ids, "{name}: same labels in every file");
        let (c, c_rate, c_ignored) = markers(parse(Format::C3d, &c3d_bytes, Some(&tool)).unwrap());
        let n3d_bytes = data(&format!("optotrak-probe/probing_{name}.n3d"));
        let (n, n_rate, _) = markers(parse(Format::N3d, &n3d_bytes, Some(&tool)).unwrap());
        assert!(c_ignored.is_empty());
        assert_eq!(c.len(), 140, "{name}");
        // The two headers disagree on the rate (C3D 69.5–69.9 Hz, N3D 70 Hz),
        // so only the positions are compared, not the time stamps.
        for r in [c_rate.unwrap(), n_rate.unwrap()] {
            assert!((69.0..=71.0).contains(&r), "{name}: rate {r}");
        }
        assert!(c.seen_fraction() > 0.5, "{name}: seen {}", c.seen_fraction());
        let d = max_diff(&c, &n);
        assert!(d <= 1e-3, "{name}: c3d and n3d differ by {d} mm");
        worst = worst.max(d);
    }
    eprintln!("optotrak c3d (m) vs n3d (mm), 41 markers × 140 frames × 5 files: max |Δ| = {worst:e} mm");
}

#[test]
fn optotrak_probe_tool_picks_points_1_to_6() {
    let probe = probe_tool();
    for name in PROBINGS {
        let (c, rate, ignored) =
            markers(parse(Format::C3d, &data(&format!("optotrak-probe/probing_{name}.c3d")), Some(&probe)).unwrap());
        assert_eq!(ignored.len(), 35);
        assert!(rate.unwrap() > 60.0 && rate.unwrap() < 80.0);
        let n3d_bytes = data(&format!("optotrak-probe/probing_{name}.n3d"));
        // The probe has 6 markers, the file 41: positional mapping refuses…
        let e = parse(Format::N3d, &n3d_bytes, Some(&probe)).unwrap_err();
        assert_eq!(e.kind, ImportErrorKind::Unusable);
        // …and the caller selects n3d markers 1–6.
        let (n, _, n_ignored) = markers(n3d::parse_columns(&n3d_bytes, &probe, &[0, 1, 2, 3, 4, 5]).unwrap());
        assert_eq!(n_ignored.len(), 35);
        assert!(max_diff(&c, &n) <= 1e-3);
        // The probe is rigid: marker distances match the tool within a few mm.
        let (p, s) = c.frame(0);
        assert!(s.iter().all(|s| *s), "{name}: probe fully seen in frame 0");
        let d01 = (p[0] - p[1]).norm();
        let t01 = (probe.markers[0].position - probe.markers[1].position).norm();
        assert!((d01 - t01).abs() < 2.0, "{name}: {d01} vs {t01}");
    }
}

#[test]
fn static_recording_never_sees_the_probe() {
    let bytes = data("optotrak-probe/static.c3d");
    let e = parse(Format::C3d, &bytes, Some(&probe_tool())).unwrap_err();
    assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "frames"), "{e}");
    let ids = labels("optotrak-probe/static.c3d");
    match parse(Format::C3d, &bytes, Some(&tool_of(&ids))) {
        Ok(s) => {
            let (f, _, _) = markers(s);
            assert_eq!(f.len(), 700);
            for j in 0..f.len() {
                assert!(f.frame(j).1[..6].iter().all(|s| !s), "probe seen in frame {j}");
            }
            eprintln!("static.c3d, all 41 markers: seen fraction {}", f.seen_fraction());
        }
        Err(e) => {
            assert_eq!(e.field, "frames", "{e}");
            eprintln!("static.c3d, all 41 markers: nothing seen");
        }
    }
}

/// How an integer-storage file compares with the float reference.
#[derive(Debug, Default)]
struct Quantisation {
    /// Max |Δ| in mm.
    max_diff_mm: f64,
    /// Samples whose integer differs from the reference by one step.
    one_step: usize,
    /// Samples compared.
    samples: usize,
}

/// Parses `floats` then `ints` with a tool of the reference's labels. Float
/// files must equal the float reference (`floats[0]`) exactly; integer files
/// the reference within one quantisation step |POINT:SCALE| (they are not
/// even identical to each other: Sample02's dec_int differs from pc_int by
/// one step in places):
/// (int − real)/scale is an integer in {−1, 0, 1} within 1e-3, and a whole
/// step only where real/scale lies within 1e-3 of an integer (the writer
/// truncated k − 1e-7 to k − 1 instead of rounding; rounding alone would stay
/// within |scale|/2 + f32 epsilon).
fn same_points(floats: &[&str], ints: &[&str]) -> Vec<(String, Quantisation)> {
    let reference = floats[0];
    let ids: Vec<String> = labels(reference);
    let tool = tool_of(&ids);
    let (r, r_rate, _) = markers(parse(Format::C3d, &data(reference), Some(&tool)).unwrap());
    let mut out = Vec::new();
    for f in floats.iter().chain(ints) {
        let bytes = data(f);
        let points = C3dPoints::new(&bytes).unwrap();
        assert_eq!(points.labels, ids, "{f}");
        let (s, rate, _) = markers(parse(Format::C3d, &bytes, Some(&tool)).unwrap());
        assert_eq!(rate, r_rate);
        let d = max_diff(&r, &s);
        let mut q = Quantisation { max_diff_mm: d, ..Default::default() };
        if floats.contains(f) {
            assert_eq!(d, 0.0, "{f}: float storages must agree exactly");
        } else {
            let scale = scale_of(&bytes).abs() * points.mm_per_unit;
            for (k, (a, b)) in r.positions.iter().zip(&s.positions).enumerate() {
                if !r.seen[k] {
                    continue;
                }
                for c in 0..3 {
                    q.samples += 1;
                    // b is i16 × scale exactly; a is an f32, good to 2⁻²⁴ relative.
                    let (int, real) = (b[c] / scale, a[c] / scale);
                    let tol = 2.5e-7 * a[c].abs() / scale + 1e-9;
                    assert!(
                        (int - int.round()).abs() < 1e-9 && (int - real).abs() <= 1.0 + tol,
                        "{f}: {} vs {}",
                        b[c],
                        a[c]
                    );
                    if (int - real).abs() > 0.5 + tol {
                        assert!((real - real.round()).abs() <= tol, "{f}: a whole step off at {real} steps");
                        q.one_step += 1;
                    }
                }
            }
            assert!(d <= scale + 1e-3, "{f}: max |Δ| {d} mm > one step {scale}");
        }
        out.push((f.to_string(), q));
    }
    out
}

/// The header scale, decoded in the file's processor format.
fn scale_of(bytes: &[u8]) -> f64 {
    let p = C3dPoints::new(bytes).unwrap().processor;
    p.f32([bytes[12], bytes[13], bytes[14], bytes[15]]) as f64
}

#[test]
fn sample02_all_six_storages_agree() {
    let floats =
        ["c3d-samples/Sample02/pc_real.c3d", "c3d-samples/Sample02/dec_real.c3d", "c3d-samples/Sample02/sgi_real.c3d"];
    let ints =
        ["c3d-samples/Sample02/pc_int.c3d", "c3d-samples/Sample02/dec_int.c3d", "c3d-samples/Sample02/sgi_int.c3d"];
    for (f, q) in same_points(&floats, &ints) {
        eprintln!("{f}: vs pc_real max |Δ| {:e} mm, {q:?}", q.max_diff_mm);
    }
}

#[test]
fn sample01_all_four_storages_agree() {
    let floats = ["c3d-samples/Sample01/Eb015pr.c3d", "c3d-samples/Sample01/Eb015vr.c3d"];
    let ints = ["c3d-samples/Sample01/Eb015pi.c3d", "c3d-samples/Sample01/Eb015vi.c3d"];
    for (f, q) in same_points(&floats, &ints) {
        eprintln!("{f}: vs Eb015pr max |Δ| {:e} mm, {q:?}", q.max_diff_mm);
    }
}

#[test]
fn every_point_matches_c3dio() {
    let mut files: Vec<String> = PROBINGS.iter().map(|n| format!("optotrak-probe/probing_{n}.c3d")).collect();
    files.push("optotrak-probe/static.c3d".into());
    for d in ["c3d-samples/Sample01", "c3d-samples/Sample02"] {
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../testdata").join(d);
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .filter(|n| n.ends_with(".c3d"))
            .collect();
        names.sort();
        files.extend(names.into_iter().map(|n| format!("{d}/{n}")));
    }
    for f in &files {
        let bytes = data(f);
        let ours = C3dPoints::new(&bytes).unwrap();
        let theirs = c3dio::C3d::from_bytes(&bytes).unwrap_or_else(|e| panic!("{f}: c3dio: {e}"));
        let pts = &theirs.points;
        assert_eq!((ours.frames, ours.points), (pts.rows(), pts.cols()), "{f}");
        assert_eq!(ours.labels, pts.labels[..ours.points].iter().map(|l| l.trim().to_string()).collect::<Vec<_>>());
        let mut worst = 0.0f64;
        for j in 0..ours.frames {
            for i in 0..ours.points {
                let m = pts[(j, i)];
                let missing = m.residual < 0.0 || m.point.iter().any(|v| !v.is_finite());
                match ours.point(j, i) {
                    (_, false) => assert!(missing, "{f}: frame {j} point {i}: c3dio sees {m:?}"),
                    (p, true) => {
                        assert!(!missing, "{f}: frame {j} point {i}: c3dio says missing");
                        for (ours_k, theirs_k) in p.iter().zip(m.point) {
                            let c = theirs_k as f64 * ours.mm_per_unit;
                            // c3dio scales integers in f32: allow its rounding.
                            let d = (ours_k - c).abs();
                            assert!(d <= 1e-6 * c.abs().max(1.0), "{f}: frame {j} point {i}: {ours_k} vs {c}");
                            worst = worst.max(d);
                        }
                    }
                }
            }
        }
        eprintln!("{f}: {:?} {}×{} vs c3dio: max |Δ| = {worst:e} mm", ours.processor, ours.frames, ours.points);
    }
}
