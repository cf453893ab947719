//! OpenIGTLink: a codec for the messages an optical tracker exchanges with
//! navigation software (header versions 1, 2 and 3).
//!
//! A message is a 58-byte big-endian [`Header`] and a body whose CRC-64
//! (ECMA-182, [`crc64`]) the header carries. In header version 1 the body is
//! the content; in versions 2 and 3 it is an extended header (with a message
//! id), the content and the [metadata](MetadataEntry). The contents known
//! here are TRANSFORM, POSITION, POINT, TDATA, STATUS and STRING
//! ([`Content`]); others decode as [`Decoded::Unknown`], so that a server can
//! answer them with a STATUS and go on.
//!
//! [`decode`] works on the front of a byte stream: it says how many more
//! bytes it needs, or returns a message and how many bytes it took, or a
//! [`DecodeError`] that says whether the stream can be resynchronised. It
//! refuses a body larger than [`DecoderConfig::max_body`] from the header
//! alone, and never panics, whatever the input (a property test feeds it random bytes and
//! mutated messages). [`encode`] writes every content type, with metadata in
//! versions 2 and 3.
//!
//! The layout follows pyigtl 0.3.4 (MIT), the Python peer the tests check
//! against: each module says which of its details come from pyigtl's
//! `messages.py`, and `testdata/igtl/` holds messages pyigtl packed.

mod body;
mod codec;
mod error;
mod header;
mod metadata;
mod wire;

#[cfg(test)]
mod tests;

pub use body::{
    Content, Orientation, POINT_ELEMENT_SIZE, PointElement, Position, STATUS_FIXED_SIZE, Status, StringContent,
    TDATA_ELEMENT_SIZE, TDataElement, Transform,
};
pub use codec::{DecodeError, Decoded, DecoderConfig, Message, decode, encode};
pub use error::IgtlError;
pub use header::{DEVICE_NAME_SIZE, HEADER_SIZE, Header, TYPE_NAME_SIZE, Timestamp, check_version, crc64};
pub use metadata::{ENCODING_US_ASCII, ENCODING_UTF8, EXTENDED_HEADER_SIZE, MetadataEntry};
