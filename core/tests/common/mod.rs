//! Test helper: the canonical bodies of docs/method.md §5, parsed from
//! `reference/bodies/*.json` (the tool JSON of docs/api.md) into `core::tool::Tool`
//! (faulty markers are left out: they are never seen), and scikit-surgery's
//! pivot recording (`testdata/pivot-sksurgery`).

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use trackerr_core::Vec3;
use trackerr_core::geometry::{Mat3, Rigid};
use trackerr_core::model::ErrorModel;
use trackerr_core::synth::{LAPAROSCOPE_POSES, laparoscope_poses};
use trackerr_core::tool::{Marker, Tool};

fn vec3(v: &serde_json::Value) -> Vec3 {
    let a = v.as_array().expect("a 3-vector");
    Vec3::new(a[0].as_f64().unwrap(), a[1].as_f64().unwrap(), a[2].as_f64().unwrap())
}

/// Loads `reference/bodies/<name>.json` as a core `Tool` (active markers only).
pub fn body(name: &str) -> Tool {
    let path = format!("{}/../reference/bodies/{name}.json", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let json: serde_json::Value = serde_json::from_str(&text).expect("body JSON");
    let markers = json["markers"]
        .as_array()
        .expect("markers")
        .iter()
        .map(|m| Marker {
            id: m["id"].as_str().unwrap().to_string(),
            position: vec3(&m["position"]),
            normal: m.get("normal").filter(|n| !n.is_null()).map(vec3),
        })
        .collect();
    let tip = json.get("tip").filter(|t| !t.is_null()).map(vec3);
    let targets: BTreeMap<String, Vec3> = json
        .get("targets")
        .and_then(|t| t.as_object())
        .map(|o| o.iter().map(|(k, v)| (k.clone(), vec3(v))).collect())
        .unwrap_or_default();
    Tool::new(json["name"].as_str().unwrap(), markers, tip, targets).expect("canonical body is valid")
}

/// Marker normals of a tool (all canonical bodies have them).
pub fn normals(tool: &Tool) -> Vec<Vec3> {
    tool.markers.iter().map(|m| m.normal.expect("normal")).collect()
}

/// The directory of scikit-surgery's pivot recording.
pub fn sksurgery_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../testdata/pivot-sksurgery")
}

/// One 4×4 homogeneous tool-to-tracker matrix, whitespace separated.
pub fn read_pose(path: &Path) -> Rigid {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let v: Vec<f64> = text.split_whitespace().map(|t| t.parse().expect("number")).collect();
    assert_eq!(v.len(), 16, "{}: expected 16 numbers", path.display());
    assert_eq!(&v[12..], &[0.0, 0.0, 0.0, 1.0], "{}: last row", path.display());
    Rigid { rotation: Mat3::from_fn(|r, c| v[4 * r + c]), translation: Vec3::new(v[3], v[7], v[11]) }
}

/// All 1151 poses of the recording, sorted by file name (the nanosecond time stamp).
pub fn sksurgery_poses() -> Vec<Rigid> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(sksurgery_dir().join("poses"))
        .expect("poses dir")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "txt"))
        .collect();
    files.sort();
    files.iter().map(|f| read_pose(f)).collect()
}

/// Each marker moved by up to `max_mm` in a uniformly random direction: the
/// nominal geometry of the joint-estimation tests (docs/joint-estimation.md).
pub fn perturbed(body: &[Vec3], max_mm: f64, seed: u64) -> Vec<Vec3> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    body.iter()
        .map(|p| {
            let d = loop {
                let v =
                    Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
                if v.norm() <= 1.0 && v.norm() > 1e-3 {
                    break v.normalize();
                }
            };
            p + d * rng.random_range(0.0..=max_mm)
        })
        .collect()
}

/// Collars, poses, named models and obscuration levels of [`r6_workload`].
pub type R6Workload = ([Tool; 2], Vec<Rigid>, Vec<(String, ErrorModel)>, [usize; 7]);

/// The R6 workload timed by `benches/sim.rs` and `examples/mc_profile.rs`
/// (docs/performance.md, "Batched kernels"): both collars, the laparoscope
/// poses (seed 3), the two-component model and model 2, obscuration levels 0–6.
pub fn r6_workload() -> R6Workload {
    let collars = [body("collar-flat"), body("collar-bumpy")];
    let poses = laparoscope_poses(LAPAROSCOPE_POSES, 3);
    let models = vec![
        ("two-component".to_string(), ErrorModel::paper_table3()),
        ("model-2".to_string(), ErrorModel::independent(Vec3::new(0.029, 0.024, 0.172))),
    ];
    (collars, poses, models, [0, 1, 2, 3, 4, 5, 6])
}
