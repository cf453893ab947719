//! Bounds-checked big-endian reading and writing, and the NUL-padded
//! fixed-size text fields. Every read goes through [`Reader::take`], which
//! returns [`IgtlError::Truncated`] instead of indexing past the end: this is
//! what keeps the decoder free of panics on any input.

use super::error::IgtlError;

/// A cursor over a byte slice that never reads past its end.
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    what: &'static str,
}

impl<'a> Reader<'a> {
    /// A reader over `buf`; `what` names the part in truncation errors.
    pub(crate) fn new(buf: &'a [u8], what: &'static str) -> Self {
        Reader { buf, what }
    }

    /// Bytes not yet read.
    pub(crate) fn remaining(&self) -> usize {
        self.buf.len()
    }

    /// The next `n` bytes, or a truncation error.
    pub(crate) fn take(&mut self, n: usize) -> Result<&'a [u8], IgtlError> {
        if n > self.buf.len() {
            return Err(IgtlError::Truncated { what: self.what, needed: n, available: self.buf.len() });
        }
        let (head, tail) = self.buf.split_at(n);
        self.buf = tail;
        Ok(head)
    }

    /// The next `N` bytes as an array.
    pub(crate) fn array<const N: usize>(&mut self) -> Result<[u8; N], IgtlError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }

    pub(crate) fn u8(&mut self) -> Result<u8, IgtlError> {
        Ok(self.array::<1>()?[0])
    }

    pub(crate) fn u16(&mut self) -> Result<u16, IgtlError> {
        Ok(u16::from_be_bytes(self.array()?))
    }

    pub(crate) fn u32(&mut self) -> Result<u32, IgtlError> {
        Ok(u32::from_be_bytes(self.array()?))
    }

    pub(crate) fn u64(&mut self) -> Result<u64, IgtlError> {
        Ok(u64::from_be_bytes(self.array()?))
    }

    pub(crate) fn i64(&mut self) -> Result<i64, IgtlError> {
        Ok(i64::from_be_bytes(self.array()?))
    }

    pub(crate) fn f32(&mut self) -> Result<f32, IgtlError> {
        Ok(f32::from_be_bytes(self.array()?))
    }

    /// `N` big-endian `f32`s.
    pub(crate) fn f32s<const N: usize>(&mut self) -> Result<[f32; N], IgtlError> {
        let mut out = [0f32; N];
        for v in &mut out {
            *v = self.f32()?;
        }
        Ok(out)
    }

    /// A NUL-padded text field of `n` bytes: the bytes before the first NUL
    /// (all `n` if there is none), which must be UTF-8.
    pub(crate) fn fixed_str(&mut self, n: usize, field: &'static str) -> Result<String, IgtlError> {
        let raw = self.take(n)?;
        let end = raw.iter().position(|&b| b == 0).unwrap_or(raw.len());
        String::from_utf8(raw[..end].to_vec()).map_err(|_| IgtlError::BadText(field))
    }
}

/// Appends `s` NUL-padded to `n` bytes. A string of exactly `n` bytes is
/// written without a NUL, as the fixed fields allow; one with a NUL inside
/// would not read back, so it is refused like one that is too long.
pub(crate) fn put_fixed_str(out: &mut Vec<u8>, s: &str, n: usize, field: &'static str) -> Result<(), IgtlError> {
    if s.len() > n {
        return Err(IgtlError::TooLong { what: field, len: s.len(), max: n });
    }
    if s.as_bytes().contains(&0) {
        return Err(IgtlError::Inconsistent { what: field, detail: "contains a NUL byte".into() });
    }
    out.extend_from_slice(s.as_bytes());
    out.resize(out.len() + (n - s.len()), 0);
    Ok(())
}

/// Appends big-endian `f32`s.
pub(crate) fn put_f32s(out: &mut Vec<u8>, values: &[f32]) {
    for v in values {
        out.extend_from_slice(&v.to_be_bytes());
    }
}
