//! `plus`: PLUS toolkit sequence files (to be written).

use super::{ImportError, ImportErrorKind, Limits, Options, ParsedSession};

/// Parses a PLUS sequence file into a pose session of `options.transform`.
pub fn parse_with(bytes: &[u8], options: &Options, limits: &Limits) -> Result<ParsedSession, ImportError> {
    let _ = (bytes, options, limits);
    Err(ImportError::new(ImportErrorKind::UnsupportedFormat, "format", "plus is not written yet"))
}
