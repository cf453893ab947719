//! The extended header and the metadata of header versions 2 and 3.
//!
//! A version 2/3 body is: the extended header, the content, the metadata.
//! The extended header (pyigtl's `struct.Struct('> H H I I')`) is u16 its own
//! size (pyigtl writes 12 and, reading, starts the content at whatever size
//! is given), u16 metadata-header size, u32 metadata size, u32 message id.
//! The metadata is the last `metadata-header size + metadata size` bytes of
//! the body (pyigtl reads `body[-metadata_size:]`): a metadata header, u16
//! entry count then per entry u16 key size, u16 value encoding (an IANA
//! MIBenum; pyigtl writes 3, US-ASCII, or 106, UTF-8) and u32 value size,
//! followed by every key and its value in turn. The metadata-header size
//! counts the u16 count (pyigtl: `len(binary_metadata_header)`, 2 bytes when
//! there are no entries); the metadata size counts the keys and values only.

use super::error::IgtlError;
use super::wire::Reader;

/// Size of the extended header that this encoder writes.
pub const EXTENDED_HEADER_SIZE: u16 = 12;
/// MIBenum of US-ASCII.
pub const ENCODING_US_ASCII: u16 = 3;
/// MIBenum of UTF-8.
pub const ENCODING_UTF8: u16 = 106;

/// One metadata entry: a UTF-8 key and a value in the encoding it names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetadataEntry {
    /// The key.
    pub key: String,
    /// IANA MIBenum of the value's encoding ([`ENCODING_US_ASCII`],
    /// [`ENCODING_UTF8`], or another that is passed through as is).
    pub encoding: u16,
    /// The value's bytes.
    pub value: Vec<u8>,
}

impl MetadataEntry {
    /// A text entry, tagged US-ASCII when the value is ASCII and UTF-8
    /// otherwise (the choice pyigtl's `encode_text` intends).
    pub fn text(key: &str, value: &str) -> Self {
        let encoding = if value.is_ascii() { ENCODING_US_ASCII } else { ENCODING_UTF8 };
        MetadataEntry { key: key.to_owned(), encoding, value: value.as_bytes().to_vec() }
    }

    /// The value as text, if it is tagged US-ASCII or UTF-8 and is valid so.
    pub fn value_str(&self) -> Option<&str> {
        match self.encoding {
            ENCODING_US_ASCII if self.value.is_ascii() => std::str::from_utf8(&self.value).ok(),
            ENCODING_UTF8 => std::str::from_utf8(&self.value).ok(),
            _ => None,
        }
    }
}

/// The parts of a version 2/3 body.
pub(crate) struct Split<'a> {
    pub(crate) message_id: u32,
    pub(crate) content: &'a [u8],
    pub(crate) metadata: Vec<MetadataEntry>,
}

/// Splits a version 2/3 body into its message id, content and metadata.
pub(crate) fn split_body(body: &[u8]) -> Result<Split<'_>, IgtlError> {
    let mut r = Reader::new(body, "extended header");
    let ext_size = r.u16()?;
    let meta_header_size = r.u16()?;
    let meta_size = r.u32()?;
    let message_id = r.u32()?;
    if ext_size < EXTENDED_HEADER_SIZE {
        return Err(IgtlError::Inconsistent {
            what: "extended header",
            detail: format!("size field {ext_size} is below {EXTENDED_HEADER_SIZE}"),
        });
    }
    let tail = u64::from(meta_header_size) + u64::from(meta_size);
    let needed = u64::from(ext_size) + tail;
    if needed > body.len() as u64 {
        return Err(IgtlError::Inconsistent {
            what: "extended header",
            detail: format!(
                "extended header {ext_size} + metadata {meta_header_size} + {meta_size} bytes exceed the body's {}",
                body.len()
            ),
        });
    }
    // Both fit in the body's length, a usize, now.
    let meta_start = body.len() - tail as usize;
    let content = &body[usize::from(ext_size)..meta_start];
    let metadata = parse_metadata(&body[meta_start..], meta_header_size, meta_size)?;
    Ok(Split { message_id, content, metadata })
}

fn parse_metadata(bytes: &[u8], header_size: u16, size: u32) -> Result<Vec<MetadataEntry>, IgtlError> {
    if header_size == 0 {
        if size != 0 {
            return Err(IgtlError::Inconsistent {
                what: "metadata",
                detail: format!("{size} bytes of metadata without a metadata header"),
            });
        }
        return Ok(Vec::new());
    }
    let mut r = Reader::new(bytes, "metadata header");
    let count = r.u16()?;
    let expected = 2 + 8 * u64::from(count);
    if u64::from(header_size) != expected {
        return Err(IgtlError::Inconsistent {
            what: "metadata header",
            detail: format!("size {header_size} for {count} entries, which take {expected}"),
        });
    }
    let mut sizes = Vec::with_capacity(usize::from(count));
    let mut total = 0u64;
    for _ in 0..count {
        let key_size = r.u16()?;
        let encoding = r.u16()?;
        let value_size = r.u32()?;
        total += u64::from(key_size) + u64::from(value_size);
        sizes.push((key_size, encoding, value_size));
    }
    if total != u64::from(size) {
        return Err(IgtlError::Inconsistent {
            what: "metadata",
            detail: format!("entries take {total} bytes, the extended header says {size}"),
        });
    }
    let mut r = Reader::new(r.take(r.remaining())?, "metadata");
    let mut entries = Vec::with_capacity(usize::from(count));
    for (key_size, encoding, value_size) in sizes {
        let key = String::from_utf8(r.take(usize::from(key_size))?.to_vec())
            .map_err(|_| IgtlError::BadText("metadata key"))?;
        let value = r.take(value_size as usize)?.to_vec();
        entries.push(MetadataEntry { key, encoding, value });
    }
    Ok(entries)
}

/// Appends the extended header, `content` and the metadata: a whole version
/// 2/3 body.
pub(crate) fn write_body(
    out: &mut Vec<u8>,
    message_id: u32,
    content: &[u8],
    metadata: &[MetadataEntry],
) -> Result<(), IgtlError> {
    let count = u16::try_from(metadata.len()).map_err(|_| IgtlError::TooLong {
        what: "metadata entry count",
        len: metadata.len(),
        max: usize::from(u16::MAX),
    })?;
    let header_size = 2 + 8 * usize::from(count);
    let header_size = u16::try_from(header_size).map_err(|_| IgtlError::TooLong {
        what: "metadata header",
        len: header_size,
        max: usize::from(u16::MAX),
    })?;
    let mut meta_header = Vec::with_capacity(usize::from(header_size));
    let mut meta_body = Vec::new();
    meta_header.extend_from_slice(&count.to_be_bytes());
    for e in metadata {
        let key_size = u16::try_from(e.key.len()).map_err(|_| IgtlError::TooLong {
            what: "metadata key",
            len: e.key.len(),
            max: usize::from(u16::MAX),
        })?;
        let value_size = u32::try_from(e.value.len()).map_err(|_| IgtlError::TooLong {
            what: "metadata value",
            len: e.value.len(),
            max: u32::MAX as usize,
        })?;
        meta_header.extend_from_slice(&key_size.to_be_bytes());
        meta_header.extend_from_slice(&e.encoding.to_be_bytes());
        meta_header.extend_from_slice(&value_size.to_be_bytes());
        meta_body.extend_from_slice(e.key.as_bytes());
        meta_body.extend_from_slice(&e.value);
    }
    let meta_size = u32::try_from(meta_body.len()).map_err(|_| IgtlError::TooLong {
        what: "metadata",
        len: meta_body.len(),
        max: u32::MAX as usize,
    })?;
    out.extend_from_slice(&EXTENDED_HEADER_SIZE.to_be_bytes());
    out.extend_from_slice(&header_size.to_be_bytes());
    out.extend_from_slice(&meta_size.to_be_bytes());
    out.extend_from_slice(&message_id.to_be_bytes());
    out.extend_from_slice(content);
    out.extend_from_slice(&meta_header);
    out.extend_from_slice(&meta_body);
    Ok(())
}
