//! CSV scanning shared by the CSV importers: lines and comma-separated cells
//! straight from the byte slice, exact float parsing.
//!
//! Cells follow RFC 4180 quoting within a line: `"P,1"` is one cell `P,1`,
//! `""` inside quotes is one `"`. A quoted cell may not span lines (400
//! naming the row). Cells, quoted or not, are trimmed of ASCII white space.
//! A leading UTF-8 byte-order mark is skipped.

use super::{ImportError, Limits};
use std::borrow::Cow;
use trackerr_core::frames::MarkerFrames;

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

/// An empty grid of `n` markers with room reserved for the frames a body of
/// rows at least `width` cells wide can hold (a row has a comma per cell),
/// never beyond what `limits` allow.
pub(crate) fn marker_grid(bytes: &[u8], width: usize, n: usize, limits: &Limits) -> MarkerFrames {
    let capacity = limits.reserve_frames(bytes.len() / width.max(1) + 1, n).min(line_estimate(bytes));
    let mut frames = MarkerFrames::new(n);
    frames.times.reserve(capacity);
    frames.positions.reserve(capacity * n);
    frames.seen.reserve(capacity * n);
    frames
}

/// An upper bound of the number of lines, for reserving capacity.
pub(crate) fn line_estimate(bytes: &[u8]) -> usize {
    bytes.iter().filter(|b| **b == b'\n').count() + 1
}

/// `b` without leading and trailing ASCII white space.
pub(crate) fn trim(b: &[u8]) -> &[u8] {
    b.trim_ascii()
}

/// Splits `line` (row `row`) into its cells, trimmed, quotes removed, into
/// `out` (cleared first; reused across rows so that scanning allocates only
/// for cells holding `""`). A quote left open or text after a closing quote
/// → 400 naming the row.
pub(crate) fn split<'a>(line: &'a [u8], row: usize, out: &mut Vec<Cow<'a, [u8]>>) -> Result<(), ImportError> {
    out.clear();
    let mut rest = line;
    loop {
        let start = rest.iter().position(|b| !b.is_ascii_whitespace()).unwrap_or(rest.len());
        if rest.get(start) == Some(&b'"') {
            let (cell, after) = quoted(&rest[start + 1..], row)?;
            out.push(cell);
            match trim(after).split_first() {
                None => return Ok(()),
                Some((b',', tail)) => rest = tail,
                Some(_) => {
                    return Err(ImportError::malformed(
                        format!("row {row}"),
                        "text after a closing quote: a quoted cell ends at its closing quote (RFC 4180)",
                    ));
                }
            }
        } else {
            match rest.iter().position(|b| *b == b',') {
                Some(k) => {
                    out.push(Cow::Borrowed(trim(&rest[..k])));
                    rest = &rest[k + 1..];
                }
                None => {
                    out.push(Cow::Borrowed(trim(rest)));
                    return Ok(());
                }
            }
        }
    }
}

/// The content of a quoted cell whose opening quote precedes `s`, and what
/// follows its closing quote.
fn quoted(s: &[u8], row: usize) -> Result<(Cow<'_, [u8]>, &[u8]), ImportError> {
    let unterminated =
        || ImportError::malformed(format!("row {row}"), "unterminated quoted cell (a quoted cell may not span lines)");
    let mut owned: Option<Vec<u8>> = None;
    let (mut from, mut k) = (0, 0);
    loop {
        let q = s[k..].iter().position(|b| *b == b'"').map(|q| k + q).ok_or_else(unterminated)?;
        if s.get(q + 1) == Some(&b'"') {
            owned.get_or_insert_with(Vec::new).extend_from_slice(&s[from..=q]);
            from = q + 2;
            k = q + 2;
            continue;
        }
        let cell = match owned {
            None => Cow::Borrowed(trim(&s[..q])),
            Some(mut v) => {
                v.extend_from_slice(&s[from..q]);
                Cow::Owned(trim(&v).to_vec())
            }
        };
        return Ok((cell, &s[q + 1..]));
    }
}

/// Reads the header: the first non-blank line, as trimmed names (surrounding
/// double quotes removed). Empty body → 400.
pub(crate) fn header<'a>(bytes: &'a [u8]) -> Result<(Lines<'a>, Vec<String>), ImportError> {
    let mut lines = Lines::new(bytes);
    let (row, line) =
        lines.next().ok_or_else(|| ImportError::malformed("body", "empty body: expected a CSV header"))?;
    let mut cells = Vec::new();
    split(line, row, &mut cells)?;
    let names = cells.iter().map(|c| String::from_utf8_lossy(c).into_owned()).collect();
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
        let mut cells = Vec::new();
        split(line, row, &mut cells).unwrap();
        assert_eq!(cells, [&b"1"[..], b"2", b"3"]);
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
    fn rfc_4180_quoting() {
        let mut cells = Vec::new();
        split(br#"1, "P,1" ,"say ""hi""",,"",x"#, 2, &mut cells).unwrap();
        assert_eq!(cells, [&b"1"[..], b"P,1", br#"say "hi""#, b"", b"", b"x"]);
        assert!(matches!(cells[1], Cow::Borrowed(_)));
        split(b"\"a\"\r", 2, &mut cells).unwrap();
        assert_eq!(cells, [&b"a"[..]]);
        for bad in [&br#"1,"P,1"#[..], br#""a"b,1"#] {
            let e = split(bad, 7, &mut cells).unwrap_err();
            assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Malformed, "row 7"));
        }
    }
}
