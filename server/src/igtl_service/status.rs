//! STATUS answers: the OpenIGTLink status codes trackerr sends, and the
//! STATUS message for a refused message or frame.

use crate::igtl::{Content, IgtlError, Message, Status, Timestamp};
use crate::services::Error;

/// OpenIGTLink status codes (the protocol's STATUS table) that trackerr sends.
pub mod code {
    /// The message could not be read (truncated, inconsistent), or its
    /// values cannot be used (not a rotation, unknown markers).
    pub const INVALID: u16 = 0;
    /// A failure on trackerr's side.
    pub const UNKNOWN_ERROR: u16 = 2;
    /// No such tool, tracker or model.
    pub const NOT_FOUND: u16 = 4;
    /// A body over the bound.
    pub const OVERFLOW: u16 = 8;
    /// The body's CRC-64 is wrong.
    pub const CHECKSUM_ERROR: u16 = 9;
    /// trackerr is not set up for the frame (no tracker, an over-long unmapped device).
    pub const CONFIGURATION_ERROR: u16 = 10;
    /// A message type trackerr does not answer.
    pub const UNKNOWN_INSTRUCTION: u16 = 12;
    /// The frame is not a measurement (its transform status is not OK), or the database is busy.
    pub const NOT_READY: u16 = 13;
    /// A header version other than 1, 2 and 3.
    pub const UNKNOWN_VERSION: u16 = 17;
}

/// A STATUS refusal: code, error name (at most 20 bytes) and message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal {
    /// The status code ([`code`]).
    pub code: u16,
    /// A short name of the failure.
    pub name: &'static str,
    /// What was wrong, for the user.
    pub message: String,
}

impl Refusal {
    /// A refusal.
    pub fn new(code: u16, name: &'static str, message: impl Into<String>) -> Self {
        Refusal { code, name, message: message.into() }
    }

    /// The refusal of a message the codec could not take.
    pub fn protocol(error: &IgtlError) -> Self {
        let (code, name) = match error {
            IgtlError::BadCrc { .. } => (code::CHECKSUM_ERROR, "bad CRC"),
            IgtlError::BodyTooLarge { .. } => (code::OVERFLOW, "body too large"),
            IgtlError::UnsupportedVersion(_) => (code::UNKNOWN_VERSION, "unknown version"),
            IgtlError::Truncated { .. } | IgtlError::Inconsistent { .. } | IgtlError::BadText(_) => {
                (code::INVALID, "invalid message")
            }
            IgtlError::TooLong { .. } => (code::UNKNOWN_ERROR, "reply too long"),
        };
        Refusal::new(code, name, error.to_string())
    }

    /// The refusal of a frame the real-time services refused, with their message.
    pub fn service(error: &Error) -> Self {
        let code = match error {
            Error::NotFound(_) => code::NOT_FOUND,
            Error::BadRequest(_) | Error::Malformed(_) | Error::Validation(_) | Error::Unprocessable(_) => {
                code::INVALID
            }
            Error::Unavailable(_) => code::NOT_READY,
            _ => code::UNKNOWN_ERROR,
        };
        if let Error::Internal(e) = error {
            tracing::error!(error = %e, "OpenIGTLink frame failed");
        }
        let name = match code {
            code::NOT_FOUND => "not found",
            code::INVALID => "not usable",
            code::NOT_READY => "unavailable",
            _ => "internal error",
        };
        Refusal::new(code, name, error.message())
    }

    /// The STATUS message of this refusal, to the sender of a message of
    /// `device` with `version`, `timestamp` and `message_id`.
    pub fn to_message(&self, version: u16, device: &str, timestamp: Timestamp, message_id: u32) -> Message {
        let version = version.clamp(1, 3);
        Message {
            version,
            device_name: device.to_string(),
            timestamp,
            message_id: if version >= 2 { message_id } else { 0 },
            metadata: Vec::new(),
            content: Content::Status(Status {
                code: self.code,
                subcode: 0,
                error_name: self.name.to_string(),
                message: self.message.replace('\0', " "),
            }),
        }
    }
}
