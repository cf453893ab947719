//! Allocation-free CSV scanning shared by the CSV importers: lines and
//! comma-separated cells straight from the byte slice, exact float parsing.
//! Quoting is not supported (no field of these formats needs it); cells are
//! trimmed of ASCII white space.

use super::ImportError;
use std::collections::HashMap;

/// Non-blank lines of a body with their 1-based line numbers; `\r\n` and `\n`
/// endings, a leading UTF-8 byte-order mark is skipped.
#[derive(Debug)]
pub(crate) struct Lines<'a> {
    rest: &'a [u8],
    line_no: usize,
}

impl<'a> Lines<'a> {
    /// Lines of `bytes`.
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        let rest = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
        Self { rest, line_no: 0 }
    }
}

impl<'a> Iterator for Lines<'a> {
    type Item = (usize, &'a [u8]);

    fn next(&mut self) -> Option<Self::Item> {
        while !self.rest.is_empty() {
            let end = self.rest.iter().position(|b| *b == b'\n').unwrap_or(self.rest.len());
            let line = &self.rest[..end];
            self.rest = self.rest.get(end + 1..).unwrap_or(&[]);
            self.line_no += 1;
            if !trim(line).is_empty() {
                return Some((self.line_no, line));
            }
        }
        None
    }
}

/// An upper bound of the number of lines, for reserving capacity.
pub(crate) fn line_estimate(bytes: &[u8]) -> usize {
    bytes.iter().filter(|b| **b == b'\n').count() + 1
}

/// `b` without leading and trailing ASCII white space.
pub(crate) fn trim(b: &[u8]) -> &[u8] {
    b.trim_ascii()
}

/// The cells of a line, trimmed.
pub(crate) fn cells(line: &[u8]) -> impl Iterator<Item = &[u8]> {
    line.split(|b| *b == b',').map(trim)
}

/// Number of cells of a line.
pub(crate) fn cell_count(line: &[u8]) -> usize {
    line.iter().filter(|b| **b == b',').count() + 1
}

/// Reads the header: the first non-blank line, as trimmed names (surrounding
/// double quotes removed). Empty body → 400.
pub(crate) fn header<'a>(bytes: &'a [u8]) -> Result<(Lines<'a>, Vec<String>), ImportError> {
    let mut lines = Lines::new(bytes);
    let (_, line) = lines.next().ok_or_else(|| ImportError::malformed("body", "empty body: expected a CSV header"))?;
    let names = cells(line)
        .map(|c| {
            let c = c.strip_prefix(b"\"").and_then(|c| c.strip_suffix(b"\"")).unwrap_or(c);
            String::from_utf8_lossy(trim(c)).into_owned()
        })
        .collect();
    Ok((lines, names))
}

/// Checks that `names` start with exactly `expected` (case-insensitive);
/// otherwise a 400 naming the header.
pub(crate) fn expect_header(names: &[String], expected: &[&str], exact_len: bool) -> Result<(), ImportError> {
    let ok = names.len() >= expected.len()
        && (!exact_len || names.len() == expected.len())
        && names.iter().zip(expected).all(|(n, e)| n.eq_ignore_ascii_case(e));
    if ok {
        Ok(())
    } else {
        Err(ImportError::malformed(
            "row 1",
            format!("header missing or wrong: expected {}, got {}", expected.join(","), names.join(",")),
        ))
    }
}

/// The 422 of a row with the wrong number of cells.
pub(crate) fn ragged(row: usize, got: usize, expected: usize) -> ImportError {
    ImportError::unusable(format!("row {row}"), format!("ragged row: {got} cells, the header has {expected}"))
}

/// Parses a cell as a finite `f64`, exactly (correctly rounded). Text that is
/// not a number → 400; NaN or ±inf → 422. Both name `row R, column C`.
pub(crate) fn finite(cell: &[u8], row: usize, column: &str) -> Result<f64, ImportError> {
    let v = number(cell, row, column)?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(ImportError::unusable(format!("row {row}, column {column}"), format!("{v} is not a finite number")))
    }
}

/// Parses a cell as an `f64` (NaN and inf allowed); 400 when it is no number.
fn number(cell: &[u8], row: usize, column: &str) -> Result<f64, ImportError> {
    std::str::from_utf8(cell).ok().and_then(|s| s.parse::<f64>().ok()).ok_or_else(|| {
        ImportError::malformed(
            format!("row {row}, column {column}"),
            format!("{:?} is not a number", String::from_utf8_lossy(cell)),
        )
    })
}

/// Parses a frame-number cell as an integer; 400 when it is not one.
pub(crate) fn frame_number(cell: &[u8], row: usize) -> Result<i64, ImportError> {
    std::str::from_utf8(cell).ok().and_then(|s| s.parse::<i64>().ok()).ok_or_else(|| {
        ImportError::malformed(
            format!("row {row}, column frame"),
            format!("{:?} is not an integer frame number", String::from_utf8_lossy(cell)),
        )
    })
}

/// Detects duplicate frame numbers (in any order).
#[derive(Default)]
pub(crate) struct FrameNumbers {
    seen: HashMap<i64, usize>,
}

impl FrameNumbers {
    /// Records frame `frame` of row `row`; a frame number already used → 422.
    pub(crate) fn insert(&mut self, frame: i64, row: usize) -> Result<(), ImportError> {
        if let Some(first) = self.seen.insert(frame, row) {
            return Err(ImportError::unusable(
                format!("row {row}, column frame"),
                format!("duplicate frame number {frame} (first in row {first})"),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::ImportErrorKind;

    #[test]
    fn lines_and_cells() {
        let b = b"\xEF\xBB\xBFa, b ,c\r\n\n  \n1,2,3\n";
        let (mut lines, names) = header(b).unwrap();
        assert_eq!(names, ["a", "b", "c"]);
        let (row, line) = lines.next().unwrap();
        assert_eq!(row, 4);
        assert_eq!(cells(line).collect::<Vec<_>>(), [b"1", b"2", b"3"]);
        assert!(lines.next().is_none());
        assert_eq!(header(b"  \n").unwrap_err().kind, ImportErrorKind::Malformed);
    }

    #[test]
    fn numbers_are_exact_and_checked() {
        assert_eq!(finite(b"0.1", 2, "x").unwrap(), 0.1);
        assert_eq!(finite(b"-1.7976931348623157e308", 2, "x").unwrap(), f64::MIN);
        let e = finite(b"abc", 2, "x").unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Malformed, "row 2, column x"));
        assert_eq!(finite(b"NaN", 3, "y").unwrap_err().kind, ImportErrorKind::Unusable);
        assert_eq!(finite(b"inf", 3, "y").unwrap_err().kind, ImportErrorKind::Unusable);
        assert_eq!(finite(b"1e999", 3, "y").unwrap_err().kind, ImportErrorKind::Unusable);
    }

    #[test]
    fn duplicate_frames() {
        let mut f = FrameNumbers::default();
        f.insert(1, 2).unwrap();
        f.insert(3, 3).unwrap();
        f.insert(2, 4).unwrap();
        let e = f.insert(3, 5).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 5, column frame"));
    }
}
