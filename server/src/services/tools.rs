//! Stored tools as geometry (docs/api.md, "Tools"; docs/method.md §2).

use super::Error;
use crate::import::rom::RomTool;
use crate::store::Db;
use trackerr_api::tool::{MarkerSpec, ToolSpec};
use trackerr_core::tool::Tool;

/// The stored tool `name`, parsed and converted to the core's [`Tool`]:
/// [`Error::NotFound`] when unknown, [`Error::Unprocessable`] when its stored
/// JSON no longer converts (stored before a bound it breaks). Every caller —
/// an upload, a real-time request, a job's validation and its run — gets
/// this same answer.
pub async fn load(db: &Db, name: &str) -> Result<(ToolSpec, Tool), Error> {
    let spec = db.tool_spec(name).await?.ok_or_else(|| Error::not_found("tool", name))?;
    let tool = spec.to_core().map_err(|errors| {
        Error::Unprocessable(format!(
            "stored tool {name:?} is unusable: {}",
            errors.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")
        ))
    })?;
    Ok((spec, tool))
}

/// The tool JSON of an NDI `.rom` file (docs/api.md, "Tools"): markers `M1`,
/// `M2`, … in file order with the file's positions and normals (none when the
/// file gives none), its maximum marker angle, and the rest of its metadata
/// under `ndi`.
pub fn spec_from_rom(name: &str, rom: &RomTool) -> ToolSpec {
    let markers = rom
        .positions
        .iter()
        .enumerate()
        .map(|(k, p)| MarkerSpec {
            id: format!("M{}", k + 1),
            position: [p.x, p.y, p.z],
            normal: rom.normals.as_ref().map(|n| [n[k].x, n[k].y, n[k].z]),
        })
        .collect();
    let m = &rom.metadata;
    ToolSpec {
        name: name.to_string(),
        description: Some(format!("imported from an NDI .rom file ({} {})", m.ndi.manufacturer, m.ndi.part_number)),
        units: Some("mm".into()),
        markers,
        faulty_markers: Vec::new(),
        tip: None,
        shaft_axis: None,
        targets: Default::default(),
        max_marker_angle_deg: Some(m.max_marker_angle_deg),
        ndi: Some(m.ndi.clone()),
    }
}
