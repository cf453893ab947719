//! Whole messages: decoding from the front of a byte stream, and encoding.

use super::body::Content;
use super::error::IgtlError;
use super::header::{HEADER_SIZE, Header, Timestamp, check_version, crc64};
use super::metadata::{MetadataEntry, split_body, write_body};

/// What the decoder accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecoderConfig {
    /// The largest body accepted, in bytes; a header announcing more is
    /// refused before the body is read or any buffer is allocated for it.
    pub max_body: u64,
}

impl Default for DecoderConfig {
    /// 1 MiB: a TRANSFORM body is 48 bytes and a POINT element 136, so a
    /// tracker's messages are far below it; images would need more.
    fn default() -> Self {
        DecoderConfig { max_body: 1 << 20 }
    }
}

/// A message of a known type.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    /// Header version: 1, or 2 and 3 with message id and metadata.
    pub version: u16,
    /// Device (tool) name, at most 20 bytes.
    pub device_name: String,
    /// Time stamp.
    pub timestamp: Timestamp,
    /// Message id (0, and not sent, in version 1).
    pub message_id: u32,
    /// Metadata, in order (must be empty in version 1).
    pub metadata: Vec<MetadataEntry>,
    /// The content.
    pub content: Content,
}

/// The outcome of [`decode`] when the front of the buffer is well framed.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    /// The buffer holds no complete message yet: at least this many more
    /// bytes are needed.
    NeedMore(usize),
    /// A complete message, taking the first `consumed` bytes of the buffer.
    Message {
        /// The message.
        message: Message,
        /// Its length on the wire (header and body).
        consumed: usize,
    },
    /// A complete, CRC-checked message of a type this codec does not know:
    /// skip `consumed` bytes and, if wanted, answer with a STATUS.
    Unknown {
        /// Its header.
        header: Header,
        /// Its length on the wire.
        consumed: usize,
    },
}

/// Why [`decode`] failed, and whether the stream can go on.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{error}")]
pub struct DecodeError {
    /// What was wrong.
    pub error: IgtlError,
    /// The header, when it could be read (boxed, to keep the error small).
    pub header: Option<Box<Header>>,
    /// Bytes to drop to reach the next message, when the framing can still
    /// be trusted (a bad CRC or body, an unknown version); `None` for a body
    /// over the bound, which is refused before it is read. It can exceed the
    /// buffer (an unknown version is refused from its header): the rest is
    /// dropped as it arrives.
    pub skip: Option<usize>,
}

/// Decodes the message at the front of `buf`. Never panics; reads nothing
/// beyond the message; allocates no more than the body's bounded size.
pub fn decode(buf: &[u8], config: &DecoderConfig) -> Result<Decoded, DecodeError> {
    let fatal =
        |error, header: Option<&Header>| DecodeError { error, header: header.cloned().map(Box::new), skip: None };
    if buf.len() < HEADER_SIZE {
        return Ok(Decoded::NeedMore(HEADER_SIZE - buf.len()));
    }
    let header = Header::parse(&buf[..HEADER_SIZE]).map_err(|e| fatal(e, None))?;
    if header.body_size > config.max_body {
        let error = IgtlError::BodyTooLarge { size: header.body_size, limit: config.max_body };
        return Err(fatal(error, Some(&header)));
    }
    // The bound fits in memory only if it fits in a usize; 2^64 - 1 does not
    // on any target, hence the checked conversion and addition.
    let total = usize::try_from(header.body_size).ok().and_then(|b| b.checked_add(HEADER_SIZE)).ok_or_else(|| {
        fatal(IgtlError::BodyTooLarge { size: header.body_size, limit: usize::MAX as u64 }, Some(&header))
    })?;
    let skippable =
        |error, header: &Header| DecodeError { error, header: Some(Box::new(header.clone())), skip: Some(total) };
    // The header's layout is the same in every version, so a message of an
    // unknown version is framed like any other and can be skipped.
    check_version(header.version).map_err(|e| skippable(e, &header))?;
    if buf.len() < total {
        return Ok(Decoded::NeedMore(total - buf.len()));
    }
    let body = &buf[HEADER_SIZE..total];
    let actual = crc64(body);
    if actual != header.crc {
        return Err(skippable(IgtlError::BadCrc { expected: header.crc, actual }, &header));
    }
    let (message_id, content, metadata) = if header.has_extended_header() {
        let split = split_body(body).map_err(|e| skippable(e, &header))?;
        (split.message_id, split.content, split.metadata)
    } else {
        (0, body, Vec::new())
    };
    match Content::parse(&header.type_name, content).map_err(|e| skippable(e, &header))? {
        None => Ok(Decoded::Unknown { header, consumed: total }),
        Some(content) => Ok(Decoded::Message {
            message: Message {
                version: header.version,
                device_name: header.device_name,
                timestamp: header.timestamp,
                message_id,
                metadata,
                content,
            },
            consumed: total,
        }),
    }
}

/// Encodes a message, header and body. Fails on a version other than 1–3,
/// on metadata or a message id in version 1, and on a field too long for
/// its place.
pub fn encode(message: &Message) -> Result<Vec<u8>, IgtlError> {
    check_version(message.version)?;
    let mut content = Vec::new();
    message.content.write(&mut content)?;
    let body = if message.version >= 2 {
        let mut body = Vec::new();
        write_body(&mut body, message.message_id, &content, &message.metadata)?;
        body
    } else {
        if !message.metadata.is_empty() {
            return Err(IgtlError::Inconsistent {
                what: "version 1 message",
                detail: format!("{} metadata entries, which version 1 cannot carry", message.metadata.len()),
            });
        }
        if message.message_id != 0 {
            return Err(IgtlError::Inconsistent {
                what: "version 1 message",
                detail: format!("message id {}, which version 1 cannot carry", message.message_id),
            });
        }
        content
    };
    let header = Header {
        version: message.version,
        type_name: message.content.type_name().to_owned(),
        device_name: message.device_name.clone(),
        timestamp: message.timestamp,
        body_size: body.len() as u64,
        crc: crc64(&body),
    };
    let mut out = Vec::with_capacity(HEADER_SIZE + body.len());
    header.write(&mut out)?;
    out.extend_from_slice(&body);
    Ok(out)
}
