//! The 58-byte message header and the CRC-64 that guards the body.
//!
//! Layout (big-endian), as pyigtl's `MessageBase.pack` writes it
//! (`struct.pack("> H 12s 20s II Q Q")`): u16 version, char[12] type name,
//! char[20] device name (both NUL-padded), u32 seconds and u32 fraction of
//! 2⁻³² s of the time stamp, u64 body size, u64 CRC-64 of the body.

use super::error::IgtlError;
use super::wire::{Reader, put_fixed_str};

/// Size of the header in bytes.
pub const HEADER_SIZE: usize = 58;
/// Bytes of the type-name field.
pub const TYPE_NAME_SIZE: usize = 12;
/// Bytes of the device-name field.
pub const DEVICE_NAME_SIZE: usize = 20;

/// CRC-64/ECMA-182 (polynomial 0x42F0E1EBA9EA3693, initial value 0, not
/// reflected, no final xor), the checksum of the body. pyigtl builds the same
/// function with crcmod (`mkCrcFun(0x142F0E1EBA9EA3693, rev=False,
/// initCrc=0, xorOut=0)`, crcmod writing the polynomial with its x⁶⁴ term).
/// Sixteen tables (slice-by-16, 32 KiB): a 22-point POINT body is 3 KB,
/// which one table takes several microseconds over.
const CRC64: crc::Crc<u64, crc::Table<16>> = crc::Crc::<u64, crc::Table<16>>::new(&crc::CRC_64_ECMA_182);

/// The CRC-64/ECMA-182 of `bytes`.
pub fn crc64(bytes: &[u8]) -> u64 {
    CRC64.checksum(bytes)
}

/// A time stamp: whole seconds and a fraction in units of 2⁻³² s.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Timestamp {
    /// Whole seconds (pyigtl writes seconds since 1970).
    pub seconds: u32,
    /// Fraction of a second in units of 2⁻³² s.
    pub fraction: u32,
}

impl Timestamp {
    /// The time stamp in seconds.
    pub fn as_secs_f64(self) -> f64 {
        f64::from(self.seconds) + f64::from(self.fraction) / 4_294_967_296.0
    }
}

/// A decoded message header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    /// Header version: 1 has no extended header, 2 and 3 have one.
    pub version: u16,
    /// The message type, e.g. `TRANSFORM`.
    pub type_name: String,
    /// The device (tool) name.
    pub device_name: String,
    /// When the data was generated.
    pub timestamp: Timestamp,
    /// Size of the body that follows, in bytes.
    pub body_size: u64,
    /// CRC-64 of the body.
    pub crc: u64,
}

impl Header {
    /// Parses the first [`HEADER_SIZE`] bytes of `bytes`. The version is not
    /// checked here (see [`check_version`]).
    pub fn parse(bytes: &[u8]) -> Result<Header, IgtlError> {
        let mut r = Reader::new(bytes, "header");
        let version = r.u16()?;
        let type_name = r.fixed_str(TYPE_NAME_SIZE, "type name")?;
        let device_name = r.fixed_str(DEVICE_NAME_SIZE, "device name")?;
        let timestamp = Timestamp { seconds: r.u32()?, fraction: r.u32()? };
        let body_size = r.u64()?;
        let crc = r.u64()?;
        Ok(Header { version, type_name, device_name, timestamp, body_size, crc })
    }

    /// Appends the 58 header bytes.
    pub fn write(&self, out: &mut Vec<u8>) -> Result<(), IgtlError> {
        out.extend_from_slice(&self.version.to_be_bytes());
        put_fixed_str(out, &self.type_name, TYPE_NAME_SIZE, "type name")?;
        put_fixed_str(out, &self.device_name, DEVICE_NAME_SIZE, "device name")?;
        out.extend_from_slice(&self.timestamp.seconds.to_be_bytes());
        out.extend_from_slice(&self.timestamp.fraction.to_be_bytes());
        out.extend_from_slice(&self.body_size.to_be_bytes());
        out.extend_from_slice(&self.crc.to_be_bytes());
        Ok(())
    }

    /// Whether the body starts with an extended header: header versions 2
    /// and 3. pyigtl tests `header_version > 1`; its comments say protocols
    /// 1 and 2 use header version 1 and protocol 3 header version 2.
    pub fn has_extended_header(&self) -> bool {
        self.version >= 2
    }
}

/// Refuses header versions other than 1, 2 and 3.
pub fn check_version(version: u16) -> Result<(), IgtlError> {
    match version {
        1..=3 => Ok(()),
        v => Err(IgtlError::UnsupportedVersion(v)),
    }
}
