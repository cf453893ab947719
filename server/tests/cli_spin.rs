//! `trackerr spin` (docs/api.md, "Command line"; docs/method.md §3.3.3)
//! through the real binary and through `cli::spin::run` in-process: a
//! synthetic spin of the standard pointer gives back its known axis and the
//! calibrated tool; scikit-surgery's pivot recording
//! (`testdata/pivot-sksurgery`) and a probe held still
//! (`testdata/optotrak-probe`) are refused with their figures.

use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::Command;
use trackerr_api::tool::ToolSpec;
use trackerr_core::geometry::{Mat3, rot_x, rot_z};
use trackerr_core::{Rigid, Vec3};
use trackerr_server::cli::spin::SpinInput;

/// The standard pointer's tip (reference/bodies/standard-pointer.json), mm.
const TIP: [f64; 3] = [0.0, -130.0, 0.0];

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn pointer() -> PathBuf {
    repo().join("reference/bodies/standard-pointer.json")
}

/// The known shaft axis (tool frame), from the tip towards the origin.
fn axis() -> Vec3 {
    Vec3::new(0.1, 1.0, 0.05).normalize()
}

/// 36 noise-free poses of the pointer spun through 175° about `axis()`
/// with its tip in a divot.
fn spin_poses() -> Vec<Rigid> {
    let base: Mat3 = rot_x(150.0) * rot_z(20.0);
    let d = base * axis();
    let tip = Vec3::from(TIP);
    (0..36)
        .map(|j| {
            let spin =
                nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(d), (5.0 * j as f64).to_radians());
            let rotation = spin.into_inner() * base;
            Rigid { rotation, translation: Vec3::new(-200.0, 40.0, -1900.0) - rotation * tip }
        })
        .collect()
}

fn rows(p: &Rigid) -> Value {
    let r = &p.rotation;
    let t = &p.translation;
    json!([
        [r[(0, 0)], r[(0, 1)], r[(0, 2)], t.x],
        [r[(1, 0)], r[(1, 1)], r[(1, 2)], t.y],
        [r[(2, 0)], r[(2, 1)], r[(2, 2)], t.z],
        [0.0, 0.0, 0.0, 1.0]
    ])
}

/// A `json` pose session of `poses`.
fn write_poses(dir: &Path, poses: &[Rigid]) -> PathBuf {
    let frames: Vec<Value> =
        poses.iter().enumerate().map(|(j, p)| json!({"t": j as f64 / 30.0, "matrix": rows(p)})).collect();
    let path = dir.join("spin.json");
    std::fs::write(&path, serde_json::to_vec(&json!({"kind": "poses", "frames": frames})).unwrap()).unwrap();
    path
}

/// scikit-surgery's pivot recording (the 57-pose subset) as a `csv-poses` file.
fn write_sksurgery_pivot(dir: &Path) -> PathBuf {
    let data = repo().join("testdata/pivot-sksurgery");
    let list = std::fs::read_to_string(data.join("subset-57.txt")).unwrap();
    let mut text = String::from("frame,time");
    for r in 0..4 {
        for c in 0..4 {
            text.push_str(&format!(",m{r}{c}"));
        }
    }
    text.push('\n');
    for (j, name) in list.lines().map(str::trim).filter(|l| !l.is_empty()).enumerate() {
        let m = std::fs::read_to_string(data.join("poses").join(name)).unwrap();
        let cells: Vec<&str> = m.split_whitespace().collect();
        assert_eq!(cells.len(), 16);
        text.push_str(&format!("{j},{},{}\n", j as f64 / 30.0, cells.join(",")));
    }
    let path = dir.join("pivot.csv");
    std::fs::write(&path, text).unwrap();
    path
}

fn trackerr(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_trackerr")).args(args).output().expect("run trackerr")
}

fn vec_of(v: &Value) -> Vec3 {
    let a: Vec<f64> = v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect();
    Vec3::new(a[0], a[1], a[2])
}

#[test]
fn binary_recovers_the_axis_and_writes_the_tool() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_poses(dir.path(), &spin_poses());
    let out_tool = dir.path().join("pointer-spun.json");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let out = trackerr(&[
        "spin",
        &s(&file),
        "--tool",
        &s(&pointer()),
        "--tip",
        "0,-130,0",
        "--json",
        "--tool-out",
        &s(&out_tool),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert!((vec_of(&json["axis"]) - axis()).norm() < 1e-9, "{}", json["axis"]);
    assert_eq!(json["frames_used"], 36);
    assert!((json["spin_range_deg"].as_f64().unwrap() - 175.0).abs() < 1e-6, "{json}");
    assert!(json["wobble_deg"].as_f64().unwrap() < 1e-6);
    assert_eq!(json["tip"], json!(TIP));
    let frame = json["tip_frame"].as_array().unwrap();
    assert_eq!(frame[3], json!([0.0, 0.0, 0.0, 1.0]));
    let z = Vec3::new(frame[0][2].as_f64().unwrap(), frame[1][2].as_f64().unwrap(), frame[2][2].as_f64().unwrap());
    assert!((z - axis()).norm() < 1e-9, "the tip frame's z is the axis");
    // The tool file: the standard pointer with the tip and the shaft axis, valid.
    let tool: ToolSpec = serde_json::from_slice(&std::fs::read(&out_tool).unwrap()).unwrap();
    assert_eq!(tool.name, "standard-pointer");
    assert_eq!(tool.tip, Some(TIP));
    assert!((Vec3::from(tool.shaft_axis.unwrap()) - axis()).norm() < 1e-9);
    assert!(tool.validate().is_empty(), "{:?}", tool.validate());
    assert_eq!(serde_json::to_value(&tool).unwrap(), json["tool"]);
}

#[test]
fn binary_takes_the_tip_of_a_pivot_result_and_checks_its_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_poses(dir.path(), &spin_poses());
    let pivot = dir.path().join("pivot.json");
    std::fs::write(&pivot, json!({"tip": TIP, "divot": [0, 0, 0], "frames_used": 40}).to_string()).unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let out = trackerr(&["spin", &s(&file), "--pivot-json", &s(&pivot)]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        stdout.contains("axis (tool)") && stdout.contains("tip frame") && stdout.contains("(0.000, -130.000, 0.000)")
    );
    // Both tips: refused by the argument parser.
    let out = trackerr(&["spin", &s(&file), "--pivot-json", &s(&pivot), "--tip", "0,-130,0"]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("cannot be used with"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A tool file needs the tool and the tip.
    let out = trackerr(&["spin", &s(&file), "--tip", "0,-130,0", "--tool-out", &s(&dir.path().join("x.json"))]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--tool-out needs"));
    let out = trackerr(&["spin", &s(&file), "--tip", "0,-130"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("3 numbers"));
    let out = trackerr(&["spin", &s(&file), "--pivot-json", &s(&file)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no \"tip\""));
}

#[test]
fn binary_refuses_a_pivot_recording() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_sksurgery_pivot(dir.path());
    let out = trackerr(&["spin", file.to_str().unwrap(), "--format", "csv-poses"]);
    assert!(!out.status.success(), "a pivot recording is not a spin");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("looks like a pivot recording") && stderr.contains("wobbled by"), "{stderr}");
    // Without --format the CSV layout is guessed from its header, as for `pivot`.
    let out = trackerr(&["spin", file.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("looks like a pivot recording"));
}

/// The pointer's markers moved by the spin poses (csv-long), one marker
/// hidden per frame in turn: registration recovers the poses, so the axis.
#[test]
fn run_in_process_on_a_marker_session() {
    let dir = tempfile::tempdir().unwrap();
    let tool: ToolSpec = serde_json::from_slice(&std::fs::read(pointer()).unwrap()).unwrap();
    let mut text = String::from("frame,time,marker,x,y,z\n");
    for (j, pose) in spin_poses().iter().enumerate() {
        for (k, m) in tool.markers.iter().enumerate() {
            if (j + k) % tool.markers.len() == 0 {
                continue;
            }
            let x = pose.apply(&Vec3::from(m.position));
            text.push_str(&format!("{j},{},{},{},{},{}\n", j as f64 / 30.0, m.id, x.x, x.y, x.z));
        }
    }
    let file = dir.path().join("markers.csv");
    std::fs::write(&file, text).unwrap();
    let pointer = pointer();
    let input = SpinInput {
        format: Some("csv-long"),
        tool: Some(&pointer),
        tip: Some(TIP),
        json: true,
        ..SpinInput::new(&file)
    };
    let json: Value = serde_json::from_str(&trackerr_server::cli::spin::run(&input).expect("calibrates")).unwrap();
    assert!((vec_of(&json["axis"]) - axis()).norm() < 1e-9, "{}", json["axis"]);
    let human = trackerr_server::cli::spin::run(&SpinInput { json: false, ..input.clone() }).unwrap();
    assert!(human.contains("36 of 36 frames"), "{human}");
    let err = trackerr_server::cli::spin::run(&SpinInput { tool: None, ..input }).unwrap_err();
    assert!(err.contains("tool"), "{err}");
}

/// A real Optotrak recording (C3D) of a probe held still on a landmark: too
/// little spin, with the range it had.
#[test]
fn run_in_process_refuses_a_probe_held_still() {
    let dir = repo().join("testdata/optotrak-probe");
    let (file, tool) = (dir.join("probing_olecrane.c3d"), dir.join("probe-tool.json"));
    let err = trackerr_server::cli::spin::run(&SpinInput { tool: Some(&tool), ..SpinInput::new(&file) }).unwrap_err();
    assert!(err.contains("too little spin") && err.contains("turned through"), "{err}");
}
