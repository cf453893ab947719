//! `optitrack` CSV exports (to be written).

use super::{ImportError, ImportErrorKind, Limits, ParsedSession};
use trackerr_core::tool::Tool;

/// Parses a optitrack CSV export against `tool`.
pub fn parse_with(bytes: &[u8], tool: &Tool, limits: &Limits) -> Result<ParsedSession, ImportError> {
    let _ = (bytes, tool, limits);
    Err(ImportError::new(ImportErrorKind::UnsupportedFormat, "format", "optitrack is not written yet"))
}
