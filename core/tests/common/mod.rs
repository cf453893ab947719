//! Test helper: the canonical bodies of docs/method.md §5, parsed from
//! `reference/bodies/*.json` (the tool JSON of docs/api.md) into `core::tool::Tool`.
//! Faulty markers are left out: they are never seen.

#![allow(dead_code)]

use std::collections::BTreeMap;
use trackerr_core::Vec3;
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
