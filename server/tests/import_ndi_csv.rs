//! `ndi-csv` against `csv-poses` on a real pivot recording.
//!
//! No public NDI CSV recording exists, so this test writes one: the 1151
//! tool-to-tracker poses of scikit-surgery's pivot calibration
//! (`testdata/pivot-sksurgery/SOURCE.md`) become the quaternions and
//! translations of a stylus in an NDI CSV export as NDI's CAPI sample writes
//! it (module docs of `trackerr_server::import::ndi_csv`), with a reference
//! tool of its own frame counter that is plugged in mid-file and absent from
//! some rows, and with `Missing` and `PartiallyOutOfVolume` stylus rows
//! between the poses. The same recording written as `csv-poses` (the matrix
//! of each quaternion, the times from the frame numbers) must import to the
//! same poses: equal times, translations and RMS values, rotations within
//! f64 rounding. The imported poses then reproduce scikit-surgery's pivot
//! calibration at its printed precision.

use std::path::{Path, PathBuf};
use trackerr_core::geometry::{Mat3, is_rotation, quaternion_of, rotation_of_unit_quaternion};
use trackerr_core::pivot::pivot_calibration;
use trackerr_server::import::{Format, Limits, Options, ParsedSession, ndi_csv, parse, parse_with};

/// scikit-surgery's results on all 1151 poses (SOURCE.md), printed with
/// three decimals: rounding (5e-4) plus 1e-3 of numerical disagreement, as
/// in core/tests/pivot_sksurgery.rs.
const TOLERANCE: f64 = 1e-3 + 5e-4;
const ALL_RESIDUAL: f64 = 1.838;
const ALL_TIP: [f64; 3] = [-14.476, 395.143, -7.558];
const ALL_DIVOT: [f64; 3] = [-805.285, -85.448, -2112.066];

/// The first stylus frame number, the frames between poses, the rate.
const FIRST_FRAME: i64 = 100_000;
const STEP: i64 = 3;
const RATE_HZ: f64 = 60.0;

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../testdata/pivot-sksurgery")
}

/// Every pose file's 16 numbers, sorted by name (the time stamp).
fn matrices() -> Vec<[f64; 16]> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(data_dir().join("poses"))
        .expect("poses dir")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "txt"))
        .collect();
    files.sort();
    files
        .iter()
        .map(|f| {
            let text = std::fs::read_to_string(f).expect("pose file");
            let v: Vec<f64> = text.split_whitespace().map(|t| t.parse().expect("number")).collect();
            v.try_into().expect("16 numbers")
        })
        .collect()
}

/// The unit quaternion (scalar first) of a row-major pose's rotation block.
fn quaternion(m: &[f64; 16]) -> [f64; 4] {
    quaternion_of(&Mat3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]))
}

/// One synthesized stylus pose: frame number, quaternion, translation, RMS.
struct Pose {
    frame: i64,
    q: [f64; 4],
    t: [f64; 3],
    rms: f64,
}

fn recording() -> Vec<Pose> {
    matrices()
        .iter()
        .enumerate()
        .map(|(j, m)| Pose {
            frame: FIRST_FRAME + STEP * j as i64,
            q: quaternion(m),
            t: [m[3], m[7], m[11]],
            rms: 0.08 + 0.001 * (j % 37) as f64,
        })
        .collect()
}

/// A stylus block (`Port:1`, no marker groups).
fn stylus(frame: i64, status: &str, pose: Option<&Pose>) -> String {
    let cells = match pose {
        Some(p) => {
            let v: Vec<String> = p.q.iter().chain(&p.t).chain([&p.rms]).map(|v| v.to_string()).collect();
            v.join(",")
        }
        None => ",,,,,,,".to_string(),
    };
    format!("\"8700340 s/n:34801403\",{frame},Port:1,0,{status},{cells},0")
}

/// A reference block (`Port:2`, active-wireless frame counter, 4 markers).
fn reference(j: usize) -> String {
    let mut s = format!("8700449 s/n:34802217,{},Port:2,0,Enabled,1,0,0,0,10,20,-1800,0.12,4", 7 + j);
    for k in 0..4 {
        s.push_str(&format!(",OK,{},{},-1800", 10 + 25 * k, 20 - 5 * k));
    }
    s
}

/// The recording as an NDI CSV export (CRLF, as written on Windows).
fn ndi_csv(poses: &[Pose]) -> Vec<u8> {
    let mut s = String::from(
        "#Tools,ToolInfo,Frame#,PortHandle,Face#,TransformStatus,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error,Markers,State,Tx,Ty,Tz\r\n",
    );
    let row = |s: &mut String, j: usize, block: String| {
        let with_reference = j >= 10 && !j.is_multiple_of(13);
        if with_reference {
            s.push_str(&format!("2,{},{block}\r\n", reference(j)));
        } else {
            s.push_str(&format!("1,{block}\r\n"));
        }
    };
    for (j, p) in poses.iter().enumerate() {
        row(&mut s, j, stylus(p.frame, "Enabled", Some(p)));
        if j % 40 == 7 {
            row(&mut s, j, stylus(p.frame + 1, "Missing", None));
        }
        if j % 97 == 11 {
            // Not valid, though the tracker wrote numbers.
            let off = Pose { frame: p.frame + 2, q: p.q, t: [p.t[0] + 50.0, p.t[1], p.t[2]], rms: 3.5 };
            row(&mut s, j, stylus(off.frame, "PartiallyOutOfVolume", Some(&off)));
        }
    }
    s.into_bytes()
}

/// The same recording as `csv-poses`.
fn csv_poses(poses: &[Pose]) -> Vec<u8> {
    let mut s = String::from("frame,time,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n");
    for p in poses {
        let r = rotation_of_unit_quaternion(p.q);
        let time = (p.frame - FIRST_FRAME) as f64 / RATE_HZ;
        s.push_str(&format!("{},{time}", p.frame));
        for i in 0..3 {
            s.push_str(&format!(",{},{},{},{}", r[(i, 0)], r[(i, 1)], r[(i, 2)], p.t[i]));
        }
        s.push_str(",0,0,0,1\n");
    }
    s.into_bytes()
}

#[test]
fn ndi_csv_poses_equal_csv_poses_of_the_same_recording() {
    let poses = recording();
    assert_eq!(poses.len(), 1151);
    let options = Options { ndi_tool: Some("Port:1".into()), ..Options::default() };
    let ndi = parse_with(Format::NdiCsv, &ndi_csv(&poses), None, &options, &Limits::default()).expect("ndi-csv");
    let ParsedSession::Poses { frame_rate_hz, frames, last_rows, tracker_rms_mm } = ndi else { panic!("poses") };
    let Ok(ParsedSession::Poses { frames: want, last_rows: want_last, .. }) =
        parse(Format::CsvPoses, &csv_poses(&poses), None)
    else {
        panic!("csv-poses")
    };
    assert_eq!(frame_rate_hz, Some(ndi_csv::DEFAULT_FRAME_RATE_HZ));
    assert_eq!(frames.times, want.times);
    assert_eq!(last_rows, want_last);
    assert_eq!(tracker_rms_mm, poses.iter().map(|p| p.rms).collect::<Vec<_>>());
    let mut worst = 0.0f64;
    for (got, want) in frames.poses.iter().zip(&want.poses) {
        assert_eq!(got.translation, want.translation);
        worst = worst.max((got.rotation - want.rotation).abs().max());
        assert!(is_rotation(&got.rotation, 1e-12));
    }
    // Both sides compute R(q) from the same printed quaternion, but the
    // importer divides it by its norm (1 within a few ε) first: each entry,
    // two or three rounded products of components ≤ 1 times 2, moves by a
    // few ε. 16 ε bounds that (6 ε observed); any real disagreement would be
    // orders of magnitude larger.
    assert!(worst <= 16.0 * f64::EPSILON, "rotations differ by {worst:e}");
    assert_eq!(frames.poses.len(), want.poses.len());

    // The reference tool (Port:2) has marker columns: a marker session
    // against a tool, so without one it is refused.
    let o = Options { ndi_tool: Some("8700449 S/N:34802217".into()), ..Options::default() };
    let e = parse_with(Format::NdiCsv, &ndi_csv(&poses), None, &o, &Limits::default()).unwrap_err();
    assert_eq!((e.status(), e.field.as_str()), (422, "tool"));
    // Two tools: ndi_tool is needed.
    let e = parse(Format::NdiCsv, &ndi_csv(&poses), None).unwrap_err();
    assert_eq!((e.status(), e.field.as_str()), (422, "ndi_tool"));
}

#[test]
fn ndi_csv_poses_reproduce_sksurgery_pivot_calibration() {
    let poses = recording();
    let options = Options { ndi_tool: Some("1".into()), frame_rate_hz: Some(20.0), ..Options::default() };
    let ParsedSession::Poses { frames, frame_rate_hz, .. } =
        parse_with(Format::NdiCsv, &ndi_csv(&poses), None, &options, &Limits::default()).expect("ndi-csv")
    else {
        panic!("poses")
    };
    assert_eq!(frame_rate_hz, Some(20.0));
    assert_eq!(frames.times[1], STEP as f64 / 20.0);
    let cal = pivot_calibration(&frames.poses).expect("calibrates");
    let close = |what: &str, got: &[f64], want: &[f64]| {
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() <= TOLERANCE, "{what}: got {got:?}, scikit-surgery {want:?}");
        }
    };
    assert_eq!(cal.frames_used, 1151);
    close("residual", &[cal.component_rms_mm], &[ALL_RESIDUAL]);
    close("tip", cal.tip.as_slice(), &ALL_TIP);
    close("divot", cal.divot.as_slice(), &ALL_DIVOT);
}
