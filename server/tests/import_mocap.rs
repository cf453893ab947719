//! The motion-capture importers against the reference layout: one
//! synthesized pivot recording (a 4-marker pointer swept about a fixed tip,
//! `trackerr_core::synth::pivot_sweep`, with occlusions) written as an
//! OptiTrack Motive CSV (metres, rigid-body columns, an unlabelled marker),
//! as a Vicon Nexus CSV (a Devices section first, CRLF, an unlabelled
//! trajectory) and as `csv-wide` must import to the same markers, times
//! within printing precision, the same seen masks, and the files' rates.

use std::collections::BTreeMap;
use trackerr_core::Vec3;
use trackerr_core::synth::pivot_sweep;
use trackerr_core::tool::{Marker, Tool};
use trackerr_server::import::{Format, ParsedSession, parse};

const RATE_HZ: f64 = 60.0;
const FRAMES: usize = 240;
/// The first frame number of the OptiTrack and Vicon files.
const FIRST: usize = 100;

fn pointer() -> Tool {
    let m = |id: &str, x: f64, y: f64, z: f64| Marker { id: id.into(), position: Vec3::new(x, y, z), normal: None };
    let markers =
        vec![m("M1", 0.0, 0.0, 0.0), m("M2", 50.0, 0.0, 0.0), m("M3", 0.0, 80.0, 0.0), m("M4", 35.0, 35.0, 20.0)];
    Tool::new("pointer", markers, Some(Vec3::new(10.0, -150.0, -5.0)), BTreeMap::new()).unwrap()
}

/// Per frame, per tool marker, the position in mm or `None` when occluded.
fn recording(tool: &Tool) -> Vec<Vec<Option<Vec3>>> {
    let tip = tool.tip.unwrap();
    let sweep = pivot_sweep(&tip, &Vec3::new(-235.0, -140.0, -2206.0), FRAMES, RATE_HZ, 7).unwrap();
    sweep
        .poses
        .iter()
        .enumerate()
        .map(|(j, pose)| {
            tool.markers
                .iter()
                .enumerate()
                .map(|(k, m)| if (j + 3 * k) % 17 == 0 { None } else { Some(pose.apply(&m.position)) })
                .collect()
        })
        .collect()
}

fn csv_wide(tool: &Tool, rec: &[Vec<Option<Vec3>>]) -> String {
    let mut out = String::from("frame,time");
    for m in &tool.markers {
        out += &format!(",{0}_x,{0}_y,{0}_z", m.id);
    }
    out += "\n";
    for (j, f) in rec.iter().enumerate() {
        out += &format!("{j},{}", j as f64 / RATE_HZ);
        for p in f {
            match p {
                Some(p) => out += &format!(",{:.6},{:.6},{:.6}", p.x, p.y, p.z),
                None => out += ",,,",
            }
        }
        out += "\n";
    }
    out
}

/// Motive 1.23 layout, metres: a rigid body, then per marker its constraint
/// (`Rigid Body Marker`) and its measured `Marker` columns, then an
/// unlabelled marker.
fn optitrack(tool: &Tool, rec: &[Vec<Option<Vec3>>]) -> String {
    let mut types = vec!["Rigid Body"; 8];
    let mut names = vec!["Pointer".to_string(); 8];
    let mut quantities =
        vec!["Rotation", "Rotation", "Rotation", "Rotation", "Position", "Position", "Position", "Mean Marker Error"];
    let mut axes = vec!["X", "Y", "Z", "W", "X", "Y", "Z", ""];
    for m in &tool.markers {
        for ty in ["Rigid Body Marker", "Marker"] {
            types.extend([ty; 3]);
            names.extend(vec![format!("Pointer:{}", m.id); 3]);
            quantities.extend(["Position"; 3]);
            axes.extend(["X", "Y", "Z"]);
        }
    }
    types.extend(["Marker"; 3]);
    names.extend(vec!["Unlabeled 1001".to_string(); 3]);
    quantities.extend(["Position"; 3]);
    axes.extend(["X", "Y", "Z"]);
    let mut out = format!(
        "Format Version,1.23,Take Name,pivot,Take Notes,,Capture Frame Rate,{RATE_HZ:.6},Export Frame Rate,{RATE_HZ:.6},\
         Capture Start Time,2024-05-06 01.02.03.456 PM,Total Frames in Take,{FRAMES},Total Exported Frames,{FRAMES},\
         Rotation Type,Quaternion,Length Units,Meters,Coordinate Space,Global\n\n"
    );
    out += &format!(",Type,{}\n", types.join(","));
    out += &format!(",Name,{}\n", names.join(","));
    out += &format!(",ID,{}\n", (0..types.len()).map(|k| format!("\"{}\"", k / 3)).collect::<Vec<_>>().join(","));
    out += &format!(",,{}\n", quantities.join(","));
    out += &format!("Frame,Time (Seconds),{}\n", axes.join(","));
    let m = |v: f64| format!("{:.9}", v / 1000.0);
    for (j, f) in rec.iter().enumerate() {
        out += &format!("{},{:.6},0,0,0,1,0.1,0.2,0.3,0.0001", FIRST + j, j as f64 / RATE_HZ);
        for p in f {
            // The constraint is where the solver expects the marker: never what is read.
            out += ",9,9,9";
            match p {
                Some(p) => out += &format!(",{},{},{}", m(p.x), m(p.y), m(p.z)),
                None => out += ",,,",
            }
        }
        out += ",0.5,0.5,0.5\n";
    }
    out
}

/// Nexus layout, CRLF: a Devices section, then Trajectories with an
/// unlabelled trajectory, then a Model Outputs section.
fn vicon(tool: &Tool, rec: &[Vec<Option<Vec3>>]) -> String {
    let mut out = String::from("Devices\r\n1200\r\n,,Force Plate - Force,,\r\nFrame,Sub Frame,Fx,Fy,Fz\r\n,,N,N,N\r\n");
    for j in 0..3 {
        for s in 0..20 {
            out += &format!("{},{s},0,0,1\r\n", FIRST + j);
        }
    }
    out += &format!("\r\nTrajectories\r\n{RATE_HZ}\r\n,,");
    let mut names: Vec<String> = tool.markers.iter().map(|m| format!("Pointer:{},,", m.id)).collect();
    names.push("*12,,".into());
    out += &names.join(",");
    out += &format!("\r\nFrame,Sub Frame{}\r\n", ",X,Y,Z".repeat(names.len()));
    out += &format!(",{}\r\n", ",mm,mm,mm".repeat(names.len()));
    for (j, f) in rec.iter().enumerate() {
        out += &format!("{},0", FIRST + j);
        for p in f {
            match p {
                Some(p) => out += &format!(",{:.6},{:.6},{:.6}", p.x, p.y, p.z),
                None => out += ",,,",
            }
        }
        out += ",1,2,3\r\n";
    }
    out += "\r\nModel Outputs\r\n60\r\n";
    out
}

fn markers(s: &ParsedSession) -> (trackerr_core::frames::MarkerFrames, Option<f64>, &[String]) {
    match s {
        ParsedSession::Markers { frames, frame_rate_hz, ignored_labels, .. } => {
            (frames.to_frames(), *frame_rate_hz, ignored_labels)
        }
        ParsedSession::Poses { .. } => panic!("not markers"),
    }
}

#[test]
fn optitrack_and_vicon_import_to_the_csv_wide_markers() {
    let tool = pointer();
    let rec = recording(&tool);
    let wide = parse(Format::CsvWide, csv_wide(&tool, &rec).as_bytes(), Some(&tool)).unwrap();
    let (want, rate, _) = markers(&wide);
    assert_eq!(rate, None);
    assert_eq!(want.len(), FRAMES);
    assert!(want.seen.iter().any(|s| !*s), "the recording has occlusions");
    for (format, body, ignored) in
        [(Format::Optitrack, optitrack(&tool, &rec), "Unlabeled 1001"), (Format::Vicon, vicon(&tool, &rec), "*12")]
    {
        let s = parse(format, body.as_bytes(), Some(&tool)).unwrap_or_else(|e| panic!("{format}: {e}"));
        let (got, rate, ignored_labels) = markers(&s);
        assert_eq!(rate, Some(RATE_HZ), "{format}");
        assert_eq!(ignored_labels, [ignored], "{format}");
        assert_eq!(got.n_markers, want.n_markers);
        assert_eq!(got.len(), want.len(), "{format}");
        assert_eq!(got.seen, want.seen, "{format}");
        for j in 0..want.len() {
            // Times: printed to the microsecond (OptiTrack), or (frame − first) / rate (Vicon).
            assert!(
                (got.times[j] - want.times[j]).abs() <= 1e-6,
                "{format} frame {j}: {} vs {}",
                got.times[j],
                want.times[j]
            );
        }
        for (k, (a, b)) in got.positions.iter().zip(&want.positions).enumerate() {
            // Both printed to 1e-6 mm (OptiTrack as 1e-9 m): within two half-units of the last digit.
            assert!((a - b).amax() <= 1.01e-6, "{format} sample {k}: {a:?} vs {b:?}");
        }
    }
}
