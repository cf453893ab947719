//! Shared by the fuzz targets: the tools the marker formats are parsed with.

use std::collections::BTreeMap;
use std::sync::LazyLock;
use trackerr_core::Vec3;
use trackerr_core::tool::{Marker, Tool};
use trackerr_server::import::{Format, parse};

/// A tool with `ids` on a non-collinear layout.
fn tool_of(ids: &[&str]) -> Tool {
    let markers = ids
        .iter()
        .enumerate()
        .map(|(k, id)| Marker { id: (*id).into(), position: Vec3::new(k as f64, (k * k) as f64, 0.5), normal: None })
        .collect();
    Tool::new("fuzz", markers, None, BTreeMap::new()).expect("valid fuzz tool")
}

/// A 3-marker tool (ids A, B, C; also the marker count of small N3D inputs).
pub static SMALL: LazyLock<Tool> = LazyLock::new(|| tool_of(&["A", "B", "C"]));

/// The 6-marker Optotrak probe ids (matching the testdata C3D labels).
pub static PROBE: LazyLock<Tool> =
    LazyLock::new(|| tool_of(&["Probe1", "Probe2", "Probe3", "Probe4", "Probe5", "Probe6"]));

/// Parses `data` as `format` with every tool and without one; a panic is the
/// only failure.
pub fn run(format: Format, data: &[u8]) {
    for tool in [Some(&*SMALL), Some(&*PROBE), None] {
        let _ = parse(format, data, tool);
    }
}
