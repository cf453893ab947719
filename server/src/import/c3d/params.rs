//! The C3D parameter section: a chain of group and parameter records, each
//! `name length (i8, negative = locked), group id (i8, negative = group
//! record), name, offset to the next record (i16, 0 = last)`, parameters then
//! carrying `type (i8: −1 char, 1 byte, 2 int16, 4 float), dimension count,
//! dimensions, data`. Records are kept as slices of the upload; the walk
//! only moves forward and stays inside the section, so it always ends.

use super::processor::Processor;
use crate::import::ImportError;
use std::collections::HashMap;

/// One parameter record, borrowing its data.
#[derive(Debug, Clone)]
pub struct Param<'a> {
    /// Element type: −1 char, 1 byte, 2 int16, 4 float.
    pub kind: i8,
    /// Dimensions (empty for a scalar).
    pub dims: Vec<usize>,
    /// Raw data, `product(dims) × |kind|` bytes.
    pub data: &'a [u8],
}

/// The parameters by `GROUP:NAME` (upper case).
#[derive(Debug)]
pub struct Params<'a> {
    map: HashMap<String, Param<'a>>,
    processor: Processor,
}

impl<'a> Params<'a> {
    /// Walks the section `section` (starting with its 4-byte header).
    pub fn parse(section: &'a [u8], processor: Processor) -> Result<Self, ImportError> {
        Self::parse_at(section, processor, 0)
    }

    /// [`Params::parse`] of a section that starts at byte `base` of the
    /// file: damage (a record past the end, a name that is not printable
    /// ASCII, a bad parameter type or size, a parameter of an undeclared
    /// group) → 400 "parameter section damaged at byte N", N counted from
    /// the start of the file.
    pub fn parse_at(section: &'a [u8], processor: Processor, base: usize) -> Result<Self, ImportError> {
        let bad = |at: usize, what: &str| {
            ImportError::malformed("parameters", format!("parameter section damaged at byte {}: {what}", base + at))
        };
        let mut groups: HashMap<u8, String> = HashMap::new();
        let mut records: Vec<(usize, u8, String, Param<'a>)> = Vec::new();
        let mut pos = 4usize;
        while pos + 2 <= section.len() {
            let name_len = (section[pos] as i8).unsigned_abs() as usize;
            if name_len == 0 {
                break;
            }
            let id = section[pos + 1] as i8;
            let name_end = pos + 2 + name_len;
            let name = section.get(pos + 2..name_end).ok_or_else(|| bad(pos, "record name past the end"))?;
            if let Some(k) = name.iter().position(|b| !(b.is_ascii_graphic() || *b == b' ')) {
                return Err(bad(pos + 2 + k, &format!("byte {:#04x} in a record name", name[k])));
            }
            let name = String::from_utf8_lossy(name).trim().to_ascii_uppercase();
            let offset = processor.i16([
                *section.get(name_end).ok_or_else(|| bad(name_end, "record offset past the end"))?,
                *section.get(name_end + 1).ok_or_else(|| bad(name_end, "record offset past the end"))?,
            ]);
            let body = name_end + 2;
            if id < 0 {
                groups.insert(id.unsigned_abs(), name);
            } else if id > 0 {
                let param =
                    param(section, body).ok_or_else(|| bad(body, &format!("parameter {name}: bad type or size")))?;
                records.push((pos, id as u8, name, param));
            }
            if offset <= 0 {
                break;
            }
            pos = name_end + offset as usize;
        }
        let mut map = HashMap::with_capacity(records.len());
        for (at, id, name, p) in records {
            let group =
                groups.get(&id).ok_or_else(|| bad(at, &format!("parameter {name} of undeclared group {id}")))?;
            map.entry(format!("{group}:{name}")).or_insert(p);
        }
        Ok(Self { map, processor })
    }

    /// The parameter `GROUP:NAME`.
    pub fn get(&self, key: &str) -> Option<&Param<'a>> {
        self.map.get(key)
    }

    /// The first element of a numeric parameter as `f64` (int16 read as
    /// unsigned when `unsigned`), or `None` if absent, empty or not numeric.
    pub fn number(&self, key: &str, unsigned: bool) -> Option<f64> {
        let p = self.get(key)?;
        let pr = self.processor;
        match p.kind {
            2 => {
                let w = pr.u16_at(p.data, 0)?;
                Some(if unsigned { w as f64 } else { w as i16 as f64 })
            }
            4 => pr.f32_at(p.data, 0).map(f64::from),
            1 => p.data.first().map(|b| *b as f64),
            _ => None,
        }
    }

    /// A character parameter as strings: a 1-D one is one string, a 2-D
    /// `[len, count]` one is `count` strings; each trimmed of blanks and NULs.
    pub fn strings(&self, key: &str) -> Option<Vec<String>> {
        let p = self.get(key)?;
        if p.kind != -1 {
            return None;
        }
        let clean =
            |b: &[u8]| String::from_utf8_lossy(b).trim_matches(|c: char| c.is_whitespace() || c == '\0').to_string();
        match p.dims.as_slice() {
            [] | [_] => Some(vec![clean(p.data)]),
            [len, ..] if *len > 0 => Some(p.data.chunks(*len).map(clean).collect()),
            _ => Some(Vec::new()),
        }
    }
}

/// A parameter's type, dimensions and data starting at `at`.
fn param(section: &[u8], at: usize) -> Option<Param<'_>> {
    let kind = *section.get(at)? as i8;
    if ![-1, 1, 2, 4].contains(&kind) {
        return None;
    }
    // The C3D specification allows at most 7 dimensions.
    let ndims = *section.get(at + 1)? as usize;
    if ndims > 7 {
        return None;
    }
    let dims: Vec<usize> = section.get(at + 2..at + 2 + ndims)?.iter().map(|d| *d as usize).collect();
    let count = dims.iter().try_fold(1usize, |n, d| n.checked_mul(*d))?;
    let start = at + 2 + ndims;
    let len = count.checked_mul(kind.unsigned_abs() as usize)?;
    let data = section.get(start..start.checked_add(len)?)?;
    Some(Param { kind, dims, data })
}
