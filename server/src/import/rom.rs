//! NDI `.rom` tool definition files (to be written).

use super::ImportError;
use trackerr_core::Vec3;

/// What an NDI `.rom` file says of its tool besides the geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct RomMetadata {
    /// Largest angle, degrees, between a marker's normal and the line of
    /// sight at which the marker is still seen (byte 24).
    pub max_marker_angle_deg: f64,
    /// Fewest markers the tracker needs to report the tool (byte 32).
    pub min_markers: u32,
    /// Largest 3-D error the tracker accepts for the tool, mm (byte 36).
    pub max_error_mm: f64,
    /// Manufacturer, NUL padding removed (bytes 580–591).
    pub manufacturer: String,
    /// Part number, NUL padding removed (bytes 592–611).
    pub part_number: String,
    /// Marker type code (byte 655; 41 is a passive sphere).
    pub marker_type: u32,
}

/// A parsed, validated `.rom` file.
#[derive(Debug, Clone, PartialEq)]
pub struct RomTool {
    /// Marker positions in the tool frame, mm, in file order.
    pub positions: Vec<Vec3>,
    /// Unit marker normals, in file order; `None` when the file gives none
    /// (all zero).
    pub normals: Option<Vec<Vec3>>,
    /// The rest of what the file states.
    pub metadata: RomMetadata,
}

/// Parses and validates a `.rom` file.
pub fn parse(bytes: &[u8]) -> Result<RomTool, ImportError> {
    let _ = bytes;
    Err(ImportError::malformed("body", "rom is not written yet"))
}
