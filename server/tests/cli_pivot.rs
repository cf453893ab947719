//! `trackerr pivot` (docs/api.md, "Command line") against scikit-surgery's pivot
//! recording (`testdata/pivot-sksurgery/SOURCE.md`), through the real binary
//! and through `cli::pivot::run` in-process.

use std::path::{Path, PathBuf};
use std::process::Command;
use trackerr_server::cli::pivot::PivotInput;

/// The peers print three decimals: rounding (5e-4) plus 1e-3 of numerical
/// disagreement between implementations (see core/tests/pivot_sksurgery.rs).
const TOLERANCE: f64 = 1e-3 + 5e-4;

const ALL_RESIDUAL: f64 = 1.838;
const ALL_TIP: [f64; 3] = [-14.476, 395.143, -7.558];
const ALL_DIVOT: [f64; 3] = [-805.285, -85.448, -2112.066];
const SUBSET_RESIDUAL: f64 = 1.761;
const SUBSET_TIP: [f64; 3] = [-14.473, 394.634, -7.407];
const SUBSET_DIVOT: [f64; 3] = [-804.742, -85.474, -2112.131];

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../testdata/pivot-sksurgery")
}

/// (file name, 16 matrix entries row major) of every pose, sorted by name.
fn read_poses(names: &[String]) -> Vec<(String, Vec<f64>)> {
    names
        .iter()
        .map(|name| {
            let text = std::fs::read_to_string(data_dir().join("poses").join(name)).expect("pose file");
            let m: Vec<f64> = text.split_whitespace().map(|t| t.parse().expect("number")).collect();
            assert_eq!(m.len(), 16, "{name}");
            (name.clone(), m)
        })
        .collect()
}

fn all_names() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(data_dir().join("poses"))
        .expect("poses dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".txt"))
        .collect();
    names.sort();
    names
}

fn subset_names() -> Vec<String> {
    let list = std::fs::read_to_string(data_dir().join("subset-57.txt")).expect("subset list");
    list.lines().map(str::trim).filter(|l| !l.is_empty()).map(String::from).collect()
}

/// Seconds since the first pose, from the nanosecond file names.
fn times(poses: &[(String, Vec<f64>)]) -> Vec<f64> {
    let ns = |n: &str| n.trim_end_matches(".txt").parse::<u64>().expect("ns time stamp");
    let t0 = ns(&poses[0].0);
    poses.iter().map(|(n, _)| (ns(n) - t0) as f64 / 1e9).collect()
}

/// A `csv-poses` file: `frame,time,m00,…,m33`, row major.
fn write_csv_poses(dir: &Path, name: &str, poses: &[(String, Vec<f64>)]) -> PathBuf {
    let mut text = String::from("frame,time");
    for r in 0..4 {
        for c in 0..4 {
            text.push_str(&format!(",m{r}{c}"));
        }
    }
    text.push('\n');
    for (j, ((_, m), t)) in poses.iter().zip(times(poses)).enumerate() {
        let cells: Vec<String> = m.iter().map(|v| v.to_string()).collect();
        text.push_str(&format!("{j},{t},{}\n", cells.join(",")));
    }
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write csv");
    path
}

fn trackerr(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_trackerr")).args(args).output().expect("run trackerr")
}

fn assert_close(what: &str, got: &[f64], want: &[f64]) {
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() <= TOLERANCE, "{what}: got {got:?}, scikit-surgery {want:?}");
    }
}

fn array(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

fn check_result(json: &serde_json::Value, n: usize, residual: f64, tip: [f64; 3], divot: [f64; 3]) {
    assert_eq!(json["frames_used"].as_u64(), Some(n as u64));
    assert_close("component_rms_mm", &[json["component_rms_mm"].as_f64().expect("residual")], &[residual]);
    assert_close("tip", &array(&json["tip"]), &tip);
    assert_close("divot", &array(&json["divot"]), &divot);
    assert!(json["condition_number"].as_f64().expect("cond") > 1.0);
    assert_eq!(json["tip_covariance_mm2"].as_array().expect("cov").len(), 3);
    assert!(json["warnings"].is_array());
}

fn check_binary(path: &Path, n: usize, residual: f64, tip: [f64; 3], divot: [f64; 3]) {
    let out = trackerr(&["pivot", path.to_str().expect("utf-8 path"), "--format", "csv-poses", "--json"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "trackerr pivot failed: {stderr}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    check_result(&json, n, residual, tip, divot);
}

#[test]
fn binary_calibrates_all_1151_poses() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = write_csv_poses(dir.path(), "all.csv", &read_poses(&all_names()));
    check_binary(&path, 1151, ALL_RESIDUAL, ALL_TIP, ALL_DIVOT);
}

#[test]
fn binary_calibrates_the_57_pose_subset() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = write_csv_poses(dir.path(), "subset.csv", &read_poses(&subset_names()));
    check_binary(&path, 57, SUBSET_RESIDUAL, SUBSET_TIP, SUBSET_DIVOT);
}

#[test]
fn binary_refuses_a_single_pose() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = write_csv_poses(dir.path(), "one.csv", &read_poses(&subset_names()[..1]));
    let out = trackerr(&["pivot", path.to_str().expect("utf-8 path"), "--format", "csv-poses", "--json"]);
    assert!(!out.status.success(), "a single pose must be refused");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("at least 3 poses"), "unclear message: {stderr}");
}

#[test]
fn run_in_process_and_human_summary() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = write_csv_poses(dir.path(), "subset.csv", &read_poses(&subset_names()));
    // Format guessed from the extension (.csv without a tool: csv-poses).
    let text =
        trackerr_server::cli::pivot::run(&PivotInput { json: true, ..PivotInput::new(&path) }).expect("calibrates");
    let json: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    check_result(&json, 57, SUBSET_RESIDUAL, SUBSET_TIP, SUBSET_DIVOT);
    let human = trackerr_server::cli::pivot::run(&PivotInput::new(&path)).expect("calibrates");
    assert!(human.contains("394.634") && human.contains("residual") && human.contains("1.761"), "{human}");
    let one = write_csv_poses(dir.path(), "one.csv", &read_poses(&subset_names()[..1]));
    let err = trackerr_server::cli::pivot::run(&PivotInput::new(&one)).unwrap_err();
    assert!(err.contains("at least 3 poses"), "{err}");
    let err =
        trackerr_server::cli::pivot::run(&PivotInput { format: Some("xml"), ..PivotInput::new(&path) }).unwrap_err();
    assert!(err.contains("unknown format"), "{err}");
}

/// A `csv-long` marker session of `markers` (id, tool-frame position) moved
/// by the subset's recorded poses, one marker hidden per frame in turn.
fn marker_session(dir: &Path, markers: &[(String, [f64; 3])]) -> PathBuf {
    let poses = read_poses(&subset_names());
    let mut text = String::from("frame,time,marker,x,y,z\n");
    for (j, ((_, m), t)) in poses.iter().zip(times(&poses)).enumerate() {
        for (k, (id, p)) in markers.iter().enumerate() {
            if (j + k) % markers.len() == 0 {
                continue; // one marker hidden per frame, in turn
            }
            let x: Vec<f64> =
                (0..3).map(|r| m[4 * r] * p[0] + m[4 * r + 1] * p[1] + m[4 * r + 2] * p[2] + m[4 * r + 3]).collect();
            text.push_str(&format!("{j},{t},{id},{},{},{}\n", x[0], x[1], x[2]));
        }
    }
    let path = dir.join("markers.csv");
    std::fs::write(&path, text).expect("write");
    path
}

/// A marker session (csv-long) of the standard pointer moved by the recorded
/// poses: registering the pointer's geometry recovers the poses, so the tip
/// and divot are scikit-surgery's.
#[test]
fn run_in_process_on_a_marker_session() {
    let dir = tempfile::tempdir().expect("tempdir");
    let tool_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../reference/bodies/standard-pointer.json");
    let tool: serde_json::Value = serde_json::from_slice(&std::fs::read(&tool_path).expect("tool")).expect("json");
    let markers: Vec<(String, [f64; 3])> = tool["markers"]
        .as_array()
        .expect("markers")
        .iter()
        .map(|m| {
            let p = array(&m["position"]);
            (m["id"].as_str().expect("id").to_string(), [p[0], p[1], p[2]])
        })
        .collect();
    let path = marker_session(dir.path(), &markers);
    let out =
        trackerr_server::cli::pivot::run(&PivotInput { tool: Some(&tool_path), json: true, ..PivotInput::new(&path) })
            .expect("calibrates");
    let json: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    check_result(&json, 57, SUBSET_RESIDUAL, SUBSET_TIP, SUBSET_DIVOT);
    let err = trackerr_server::cli::pivot::run(&PivotInput { format: Some("csv-long"), ..PivotInput::new(&path) })
        .unwrap_err();
    assert!(err.contains("tool"), "{err}");
}

/// The same with the tool given as an NDI `.rom` file (the passive stylus
/// 8700340, markers `M1`–`M4`), through the real binary.
#[test]
fn a_rom_tool_reads_a_marker_session() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rom = Path::new(env!("CARGO_MANIFEST_DIR")).join("../testdata/ndi-rom/8700340.rom");
    let parsed = trackerr_server::import::rom::parse(&std::fs::read(&rom).expect("rom")).expect("valid rom");
    let markers: Vec<(String, [f64; 3])> =
        parsed.positions.iter().enumerate().map(|(k, p)| (format!("M{}", k + 1), [p.x, p.y, p.z])).collect();
    let path = marker_session(dir.path(), &markers);
    let out = trackerr(&["pivot", path.to_str().expect("utf-8"), "--tool", rom.to_str().expect("utf-8"), "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    check_result(&json, 57, SUBSET_RESIDUAL, SUBSET_TIP, SUBSET_DIVOT);
    // A damaged .rom file is refused with its reason.
    let mut bytes = std::fs::read(&rom).expect("rom");
    bytes[0] = b'X';
    let bad = dir.path().join("bad.rom");
    std::fs::write(&bad, bytes).expect("write");
    let out = trackerr(&["pivot", path.to_str().expect("utf-8"), "--tool", bad.to_str().expect("utf-8")]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("bad.rom") && stderr.contains("byte 0"), "{stderr}");
}

/// A real Optotrak recording (C3D, metres) of a probe held still on a
/// landmark: the motion check refuses it (docs/method.md §3.3.2)
/// with the figures and what to do, and returns no tip.
#[test]
fn run_in_process_refuses_a_probe_held_still() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../testdata/optotrak-probe");
    let (file, tool) = (dir.join("probing_olecrane.c3d"), dir.join("probe-tool.json"));
    let err = trackerr_server::cli::pivot::run(&PivotInput { tool: Some(&tool), json: true, ..PivotInput::new(&file) })
        .expect_err("refused");
    assert!(err.contains("turned too little") && err.contains("rank") && err.contains("Record again"), "{err}");
}

/// The methods through the real binary: `--method ransac` flags outliers of
/// the noisy recording (its inliers and outliers cover every pose), the
/// summary says how many were left out, and settings of another method,
/// `--model` without `--tool` and `--predict-samples` without `--model` are
/// refused with what to do.
#[test]
fn binary_methods_and_their_refusals() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = write_csv_poses(dir.path(), "all.csv", &read_poses(&all_names()));
    let file = path.to_str().expect("utf-8");
    let out = trackerr(&["pivot", file, "--method", "ransac", "--seed", "2", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let (inliers, outliers) = (json["inliers"].as_array().unwrap().len(), json["outliers"].as_array().unwrap().len());
    assert_eq!((inliers + outliers, json["method"].as_str()), (1151, Some("ransac")));
    assert!(outliers > 0 && json["ransac"]["seed"] == 2, "{json}");
    let out = trackerr(&["pivot", file, "--method", "iterative"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && text.contains("method iterative") && text.contains("left out"), "{text}");
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../reference/table3-model.json");
    let model = model.to_str().expect("utf-8");
    for (args, says) in [
        (vec!["--method", "sphere", "--seed", "1"], "--method ransac"),
        (vec!["--k-sigma", "2"], "--method iterative"),
        (vec!["--model", model], "--model needs --tool"),
        (vec!["--predict-samples", "100"], "need --model"),
    ] {
        let out = trackerr(&[&["pivot", file][..], &args].concat());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && stderr.contains(says), "{args:?}: {stderr}");
    }
}
