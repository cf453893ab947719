//! `ndi-csv`: NDI Combined API / NDI Track CSV exports (to be written).

use super::{ImportError, ImportErrorKind, Limits, Options, ParsedSession};
use trackerr_core::tool::Tool;

/// Parses an NDI CSV export: a marker session against `tool` when the file
/// has marker columns, else a pose session.
pub fn parse_with(
    bytes: &[u8],
    tool: Option<&Tool>,
    options: &Options,
    limits: &Limits,
) -> Result<ParsedSession, ImportError> {
    let _ = (bytes, tool, options, limits);
    Err(ImportError::new(ImportErrorKind::UnsupportedFormat, "format", "ndi-csv is not written yet"))
}
