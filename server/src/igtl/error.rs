//! What can go wrong decoding or encoding an OpenIGTLink message.

/// Why a message could not be decoded or encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IgtlError {
    /// The header announces a body larger than the configured bound; raised
    /// from the header alone, before anything is allocated.
    #[error("body of {size} bytes exceeds the limit of {limit}")]
    BodyTooLarge {
        /// The body size the header announced.
        size: u64,
        /// The configured bound ([`DecoderConfig::max_body`](super::DecoderConfig::max_body)).
        limit: u64,
    },
    /// A header version other than 1, 2 or 3.
    #[error("unsupported header version {0}")]
    UnsupportedVersion(u16),
    /// The CRC-64 of the body differs from the one in the header.
    #[error("CRC mismatch: header says {expected:#018x}, body gives {actual:#018x}")]
    BadCrc {
        /// The CRC written in the header.
        expected: u64,
        /// The CRC computed over the body received.
        actual: u64,
    },
    /// A part of the body is shorter than its layout needs.
    #[error("{what}: needs {needed} bytes, has {available}")]
    Truncated {
        /// Which part was short.
        what: &'static str,
        /// Bytes the part needs.
        needed: usize,
        /// Bytes there were.
        available: usize,
    },
    /// Sizes or counts in the body disagree with each other or with the
    /// body's length, or a field holds a value its type cannot have.
    #[error("inconsistent {what}: {detail}")]
    Inconsistent {
        /// Which part was inconsistent.
        what: &'static str,
        /// What disagreed, with the numbers.
        detail: String,
    },
    /// A text field that must be UTF-8 (names, keys) is not.
    #[error("{0} is not valid UTF-8")]
    BadText(&'static str),
    /// Encoding only: a value does not fit its field.
    #[error("{what} does not fit: {len} bytes, at most {max}")]
    TooLong {
        /// Which field.
        what: &'static str,
        /// Its length in bytes.
        len: usize,
        /// The most the field holds.
        max: usize,
    },
}
