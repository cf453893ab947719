//! CSV scanning shared by the CSV importers: lines and comma-separated cells
//! straight from the byte slice, exact float parsing.
//!
//! Cells follow RFC 4180 quoting within a line: `"P,1"` is one cell `P,1`,
//! `""` inside quotes is one `"`. A quoted cell may not span lines (400
//! naming the row). Cells, quoted or not, are trimmed of ASCII white space.
//! A leading UTF-8 byte-order mark is skipped.

use super::ImportError;
use std::borrow::Cow;
use std::io::BufRead;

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
            let end = memchr::memchr(b'\n', self.rest).unwrap_or(self.rest.len());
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

/// [`Lines`] read from any [`BufRead`]: the same lines, numbers and
/// skipping, for a body that is never whole in memory (a streamed upload).
/// A line inside the reader's buffer is lent without copying; only a line
/// that straddles two buffers is assembled in a side buffer. A read error is
/// a 400 naming `body`.
#[derive(Debug)]
pub(crate) struct LineReader<R> {
    reader: R,
    line_no: usize,
    /// Bytes of the reader's buffer lent out by the last line, consumed on the next call.
    pending: usize,
    /// A line straddling buffers; cleared on the next call once lent out.
    joined: Vec<u8>,
    joined_lent: bool,
}

impl<R: BufRead> LineReader<R> {
    /// Lines of `reader`.
    pub(crate) fn new(reader: R) -> Self {
        Self { reader, line_no: 0, pending: 0, joined: Vec::new(), joined_lent: false }
    }

    /// The next non-blank line and its 1-based number, `None` at the end.
    pub(crate) fn next_line(&mut self) -> Result<Option<(usize, &[u8])>, ImportError> {
        let read_error = |e: std::io::Error| ImportError::malformed("body", format!("reading the body: {e}"));
        loop {
            self.reader.consume(std::mem::take(&mut self.pending));
            if std::mem::take(&mut self.joined_lent) {
                self.joined.clear();
            }
            let buf = self.reader.fill_buf().map_err(read_error)?;
            let len = buf.len();
            let newline = memchr::memchr(b'\n', buf);
            match newline {
                Some(i) if self.joined.is_empty() => {
                    self.line_no += 1;
                    self.pending = i + 1;
                    if trim(without_bom(self.line_no, &buf[..i])).is_empty() {
                        continue;
                    }
                    let line_no = self.line_no;
                    let buf = self.reader.fill_buf().map_err(read_error)?;
                    return Ok(Some((line_no, without_bom(line_no, &buf[..i]))));
                }
                None if len > 0 => {
                    self.joined.extend_from_slice(buf);
                    self.reader.consume(len);
                    continue;
                }
                None if self.joined.is_empty() => return Ok(None),
                Some(i) => {
                    self.joined.extend_from_slice(&buf[..i]);
                    self.reader.consume(i + 1);
                }
                None => {}
            }
            self.line_no += 1;
            self.joined_lent = true;
            if !trim(without_bom(self.line_no, &self.joined)).is_empty() {
                return Ok(Some((self.line_no, without_bom(self.line_no, &self.joined))));
            }
        }
    }

    /// Reads the header as [`header`] does.
    pub(crate) fn header(&mut self) -> Result<Vec<String>, ImportError> {
        let (row, line) =
            self.next_line()?.ok_or_else(|| ImportError::malformed("body", "empty body: expected a CSV header"))?;
        let mut cells = Vec::new();
        split(line, row, &mut cells)?;
        Ok(cells.iter().map(|c| String::from_utf8_lossy(c).into_owned()).collect())
    }
}

/// Line `line_no` without the UTF-8 byte-order mark that may open line 1.
fn without_bom(line_no: usize, line: &[u8]) -> &[u8] {
    if line_no == 1 { line.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(line) } else { line }
}

/// An upper bound of the number of lines, for reserving capacity.
pub(crate) fn line_estimate(bytes: &[u8]) -> usize {
    memchr::memchr_iter(b'\n', bytes).count() + 1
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
    if memchr::memchr(b'"', line).is_none() {
        // No quote: every comma ends a cell.
        let mut start = 0;
        for comma in memchr::memchr_iter(b',', line) {
            out.push(Cow::Borrowed(trim(&line[start..comma])));
            start = comma + 1;
        }
        out.push(Cow::Borrowed(trim(&line[start..])));
        return Ok(());
    }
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

/// [`split`], and in the same pass over the bytes each cell's
/// [`plain_decimal`] value when the cell is one as it stands (no white space
/// to trim): `plain[k]` is `Some` only with exactly `plain_decimal(&out[k])`,
/// so [`finite_plain`] can take it instead of parsing the cell again. A row
/// with a quote goes to [`split`] and has no plain values.
pub(crate) fn split_numbers<'a>(
    line: &'a [u8],
    row: usize,
    out: &mut Vec<Cow<'a, [u8]>>,
    plain: &mut Vec<Option<f64>>,
) -> Result<(), ImportError> {
    out.clear();
    plain.clear();
    let (mut start, mut scan) = (0, PlainScan::default());
    for (i, &b) in line.iter().enumerate() {
        match b {
            b',' => {
                out.push(Cow::Borrowed(trim(&line[start..i])));
                plain.push(scan.value());
                (start, scan) = (i + 1, PlainScan::default());
            }
            b'"' => {
                split(line, row, out)?;
                plain.clear();
                plain.resize(out.len(), None);
                return Ok(());
            }
            _ => scan.push(b),
        }
    }
    out.push(Cow::Borrowed(trim(&line[start..])));
    plain.push(scan.value());
    Ok(())
}

/// [`plain_decimal`] one byte at a time, so that [`split_numbers`] reads a
/// cell's value as it looks for the cell's end: one multiply-add per digit;
/// a sign anywhere but first, a second `.` or any other byte gives up.
#[derive(Default)]
struct PlainScan {
    mantissa: u64,
    digits: usize,
    decimals: usize,
    /// Bytes seen (a sign is plain only as the first).
    bytes: usize,
    dot: bool,
    negative: bool,
    /// A byte that `plain_decimal` refuses was seen.
    refused: bool,
}

impl PlainScan {
    #[inline(always)]
    fn push(&mut self, b: u8) {
        let d = b.wrapping_sub(b'0');
        if d <= 9 {
            self.mantissa = self.mantissa.wrapping_mul(10).wrapping_add(u64::from(d));
            self.digits += 1;
            self.decimals += usize::from(self.dot);
        } else if b == b'.' && !self.dot {
            self.dot = true;
        } else if (b == b'-' || b == b'+') && self.bytes == 0 {
            self.negative = b == b'-';
        } else {
            self.refused = true;
        }
        self.bytes += 1;
    }

    /// The value, as [`plain_decimal`] gives it for the bytes pushed.
    #[inline(always)]
    fn value(&self) -> Option<f64> {
        if self.refused || self.digits == 0 || self.digits > 15 {
            return None;
        }
        let value = self.mantissa as f64 / EXACT_POWERS_OF_TEN[self.decimals];
        Some(if self.negative { -value } else { value })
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

/// [`finite`] of `cell`, or `plain` when [`split_numbers`] found the cell
/// to be a plain decimal (the same value, without parsing it again).
#[inline]
pub(crate) fn finite_plain(plain: Option<f64>, cell: &[u8], row: usize, column: &str) -> Result<f64, ImportError> {
    match plain {
        Some(v) => Ok(v),
        None => finite(cell, row, column),
    }
}

/// Parses a cell as an `f64` (NaN and inf allowed); 400 when it is no number.
fn number(cell: &[u8], row: usize, column: &str) -> Result<f64, ImportError> {
    plain_decimal(cell).or_else(|| std::str::from_utf8(cell).ok().and_then(|s| s.parse::<f64>().ok())).ok_or_else(
        || {
            ImportError::malformed(
                format!("row {row}, column {column}"),
                format!("{:?} is not a number", String::from_utf8_lossy(cell)),
            )
        },
    )
}

/// The powers of ten that are exact in f64.
const EXACT_POWERS_OF_TEN: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20,
    1e21, 1e22,
];

/// The value of a plain decimal `[+-]ddd.ddd` of at most 15 digits, `None`
/// for anything else (exponents, more digits, `inf`, text), which
/// [`str::parse`] then reads. Exact like it: the digits form an integer
/// `m < 10¹⁵ < 2⁵³` and `10^k` (k ≤ 22 decimals) is exact in f64, so the
/// one division `m / 10^k` is the correctly rounded value (Clinger's fast
/// path, which `str::parse` also takes for such numbers).
pub(crate) fn plain_decimal(cell: &[u8]) -> Option<f64> {
    let mut scan = PlainScan::default();
    cell.iter().for_each(|&b| scan.push(b));
    scan.value()
}

/// Parses a frame-number cell as an integer; 400 when it is not one.
pub(crate) fn frame_number(cell: &[u8], row: usize) -> Result<i64, ImportError> {
    // An optional sign and at most 18 digits cannot overflow: read them here
    // (one multiply-add per digit), anything else as `str::parse` does.
    let (negative, digits) = match cell.first() {
        Some(b'-') => (true, &cell[1..]),
        Some(b'+') => (false, &cell[1..]),
        _ => (false, cell),
    };
    if (1..=18).contains(&digits.len()) && digits.iter().all(u8::is_ascii_digit) {
        let v = digits.iter().fold(0i64, |v, d| v * 10 + i64::from(d - b'0'));
        return Ok(if negative { -v } else { v });
    }
    std::str::from_utf8(cell).ok().and_then(|s| s.parse::<i64>().ok()).ok_or_else(|| {
        ImportError::malformed(
            format!("row {row}, column frame"),
            format!("{:?} is not an integer frame number", String::from_utf8_lossy(cell)),
        )
    })
}

/// An empty cell vector for the next row with the allocation of the last
/// one (`collect` of an emptied vector's iterator keeps its buffer), so that
/// a row's cells, which borrow its line, cost no allocation.
pub(crate) fn recycle<'b>(mut cells: Vec<Cow<'_, [u8]>>) -> Vec<Cow<'b, [u8]>> {
    cells.clear();
    cells.into_iter().map(|_| unreachable!("the vector was emptied")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::ImportErrorKind;

    proptest::proptest! {
        /// `frame_number` reads what `str::parse::<i64>` reads, and refuses what it refuses.
        #[test]
        fn frame_number_is_str_parse(cell in "[-+]?[0-9]{0,20}|[-+0-9 .ex]{0,6}", n in proptest::prelude::any::<i64>()) {
            for cell in [cell, n.to_string()] {
                let want = cell.parse::<i64>().ok();
                proptest::prop_assert_eq!(frame_number(cell.as_bytes(), 1).ok(), want, "{:?}", cell);
            }
        }
    }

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

    proptest::proptest! {
        /// The fast path reads exactly what `str::parse` reads, and declines
        /// only what it cannot read exactly.
        #[test]
        fn plain_decimals_parse_as_str_parse(text in "[-+]?[0-9]{0,17}(\\.[0-9]{0,24})?", x in proptest::num::f64::ANY, k in 0usize..20) {
            for s in [text, format!("{x:.k$}"), format!("{x}")] {
                let std = s.parse::<f64>().ok();
                match plain_decimal(s.as_bytes()) {
                    Some(v) => proptest::prop_assert_eq!(Some(v.to_bits()), std.map(f64::to_bits), "{}", s),
                    None => proptest::prop_assert!(s.trim_start_matches(['-', '+']).replace('.', "").len() > 15
                        || s.split('.').nth(1).is_some_and(|d| d.len() > 22) || std.is_none_or(|v| !v.is_finite()) || s.contains(['e', 'E', 'i', 'N']), "{}", s),
                }
            }
        }
    }

    proptest::proptest! {
        /// `split_numbers` splits as `split` does (errors included), and each
        /// plain value it gives is `plain_decimal` of the cell; a cell without
        /// white space that is a plain decimal always gets its value.
        #[test]
        fn split_numbers_is_split_and_plain_decimal(line in "([-+0-9.,\" \rxe]{0,6}(-?[0-9]{1,6}\\.[0-9]{0,9})?,?){0,8}") {
            let (mut cells, mut expected, mut plain) = (Vec::new(), Vec::new(), Vec::new());
            let got = split_numbers(line.as_bytes(), 3, &mut cells, &mut plain).map_err(|e| e.field);
            proptest::prop_assert_eq!(&got, &split(line.as_bytes(), 3, &mut expected).map_err(|e| e.field));
            if got.is_err() {
                return Ok(());
            }
            proptest::prop_assert_eq!(&cells, &expected);
            proptest::prop_assert_eq!(plain.len(), cells.len());
            let raw: Vec<&str> = line.split(',').collect();
            for (k, (cell, value)) in cells.iter().zip(&plain).enumerate() {
                let exact = plain_decimal(cell).map(f64::to_bits);
                match value {
                    Some(v) => proptest::prop_assert_eq!(Some(v.to_bits()), exact, "cell {}", k),
                    None => proptest::prop_assert!(exact.is_none() || line.contains('"') || raw[k].contains([' ', '\r']), "cell {} of {:?}", k, line),
                }
            }
        }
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
