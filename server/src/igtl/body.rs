//! The message contents this codec knows: TRANSFORM, POSITION, POINT, TDATA,
//! STATUS and STRING, each parsed from and written to its content bytes (the
//! body without extended header and metadata).
//!
//! Where the details come from: TRANSFORM's order, POINT's element and
//! STRING's layout are checked against pyigtl's `messages.py` and its packed
//! messages (`testdata/igtl/`). pyigtl has no STATUS or TDATA, and its
//! POSITION is another layout (152 bytes per element), so those three follow
//! the OpenIGTLink specification as written here and are checked against no
//! peer yet.

use super::error::IgtlError;
use super::wire::{Reader, put_f32s, put_fixed_str};

/// Bytes of one POINT element: name 64, group 32, RGBA 4, position 12,
/// diameter 4, owner 20 (pyigtl's `item_length = 64+32+4+4*3+4+20`).
pub const POINT_ELEMENT_SIZE: usize = 136;
/// Bytes of one TDATA element: name 20, type 1, reserved 1, matrix 48.
pub const TDATA_ELEMENT_SIZE: usize = 70;
/// Bytes of a STATUS content before its message: code 2, subcode 8, name 20.
pub const STATUS_FIXED_SIZE: usize = 30;

/// A rigid transform: the 3×3 rotation by columns, then the translation
/// (pyigtl writes R11, R21, R31, R12, …, R33, TX, TY, TZ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// The twelve values in wire order.
    pub matrix: [f32; 12],
}

impl Transform {
    /// Row `row`, column `col` of the 3×4 matrix `[R | t]`, or `None` outside it.
    pub fn get(&self, row: usize, col: usize) -> Option<f32> {
        if row < 3 && col < 4 { self.matrix.get(col * 3 + row).copied() } else { None }
    }
}

/// The orientation part of a POSITION content, which has three sizes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Orientation {
    /// Position only (12-byte content).
    None,
    /// Quaternion x, y, z; w is implied (24-byte content).
    Xyz([f32; 3]),
    /// Quaternion x, y, z, w (28-byte content).
    Full([f32; 4]),
}

/// A POSITION content: a position and an optional quaternion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Position {
    /// x, y, z.
    pub position: [f32; 3],
    /// The quaternion, in whichever of the three forms was sent.
    pub orientation: Orientation,
}

/// One element of a POINT content.
#[derive(Debug, Clone, PartialEq)]
pub struct PointElement {
    /// Name (at most 64 bytes).
    pub name: String,
    /// Group (at most 32 bytes).
    pub group: String,
    /// Colour, red, green, blue, alpha.
    pub rgba: [u8; 4],
    /// x, y, z.
    pub position: [f32; 3],
    /// Diameter.
    pub diameter: f32,
    /// Owner image (at most 20 bytes).
    pub owner: String,
}

/// One element of a TDATA (tracking data) content.
#[derive(Debug, Clone, PartialEq)]
pub struct TDataElement {
    /// Tool name (at most 20 bytes).
    pub name: String,
    /// Instrument type code.
    pub kind: u8,
    /// The reserved byte, kept so that a message re-encodes to its bytes.
    pub reserved: u8,
    /// The transform, in TRANSFORM's order.
    pub matrix: [f32; 12],
}

/// A STATUS content.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Status {
    /// Status code (1 is OK).
    pub code: u16,
    /// Device-specific subcode.
    pub subcode: i64,
    /// Error name (at most 20 bytes).
    pub error_name: String,
    /// Message: the bytes before the first NUL (the encoder appends one).
    pub message: String,
}

/// A STRING content: an encoding (IANA MIBenum) and the bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StringContent {
    /// MIBenum of the encoding (3 US-ASCII, 106 UTF-8).
    pub encoding: u16,
    /// The string's bytes (at most 65535).
    pub bytes: Vec<u8>,
}

/// A message content of a known type.
#[derive(Debug, Clone, PartialEq)]
pub enum Content {
    /// `TRANSFORM`.
    Transform(Transform),
    /// `POSITION`.
    Position(Position),
    /// `POINT`.
    Point(Vec<PointElement>),
    /// `TDATA`.
    TData(Vec<TDataElement>),
    /// `STATUS`.
    Status(Status),
    /// `STRING`.
    String(StringContent),
}

impl Content {
    /// The type name sent in the header.
    pub fn type_name(&self) -> &'static str {
        match self {
            Content::Transform(_) => "TRANSFORM",
            Content::Position(_) => "POSITION",
            Content::Point(_) => "POINT",
            Content::TData(_) => "TDATA",
            Content::Status(_) => "STATUS",
            Content::String(_) => "STRING",
        }
    }

    /// Parses the content of a message of type `type_name`; `Ok(None)` for a
    /// type this codec does not know.
    pub fn parse(type_name: &str, bytes: &[u8]) -> Result<Option<Content>, IgtlError> {
        let content = match type_name {
            "TRANSFORM" => Content::Transform(parse_transform(bytes)?),
            "POSITION" => Content::Position(parse_position(bytes)?),
            "POINT" => Content::Point(parse_elements(bytes, POINT_ELEMENT_SIZE, "POINT", parse_point)?),
            "TDATA" => Content::TData(parse_elements(bytes, TDATA_ELEMENT_SIZE, "TDATA", parse_tdata)?),
            "STATUS" => Content::Status(parse_status(bytes)?),
            "STRING" => Content::String(parse_string(bytes)?),
            _ => return Ok(None),
        };
        Ok(Some(content))
    }

    /// Appends the content bytes.
    pub fn write(&self, out: &mut Vec<u8>) -> Result<(), IgtlError> {
        match self {
            Content::Transform(t) => put_f32s(out, &t.matrix),
            Content::Position(p) => {
                put_f32s(out, &p.position);
                match &p.orientation {
                    Orientation::None => {}
                    Orientation::Xyz(q) => put_f32s(out, q),
                    Orientation::Full(q) => put_f32s(out, q),
                }
            }
            Content::Point(points) => {
                for p in points {
                    put_fixed_str(out, &p.name, 64, "POINT name")?;
                    put_fixed_str(out, &p.group, 32, "POINT group")?;
                    out.extend_from_slice(&p.rgba);
                    put_f32s(out, &p.position);
                    put_f32s(out, &[p.diameter]);
                    put_fixed_str(out, &p.owner, 20, "POINT owner")?;
                }
            }
            Content::TData(elements) => {
                for e in elements {
                    put_fixed_str(out, &e.name, 20, "TDATA name")?;
                    out.push(e.kind);
                    out.push(e.reserved);
                    put_f32s(out, &e.matrix);
                }
            }
            Content::Status(s) => {
                if s.message.as_bytes().contains(&0) {
                    return Err(IgtlError::Inconsistent {
                        what: "STATUS message",
                        detail: "contains a NUL byte".into(),
                    });
                }
                out.extend_from_slice(&s.code.to_be_bytes());
                out.extend_from_slice(&s.subcode.to_be_bytes());
                put_fixed_str(out, &s.error_name, 20, "STATUS error name")?;
                out.extend_from_slice(s.message.as_bytes());
                out.push(0);
            }
            Content::String(s) => {
                let len = u16::try_from(s.bytes.len()).map_err(|_| IgtlError::TooLong {
                    what: "STRING",
                    len: s.bytes.len(),
                    max: usize::from(u16::MAX),
                })?;
                out.extend_from_slice(&s.encoding.to_be_bytes());
                out.extend_from_slice(&len.to_be_bytes());
                out.extend_from_slice(&s.bytes);
            }
        }
        Ok(())
    }
}

fn wrong_size(what: &'static str, len: usize, expected: &str) -> IgtlError {
    IgtlError::Inconsistent { what, detail: format!("content of {len} bytes, expected {expected}") }
}

fn parse_transform(bytes: &[u8]) -> Result<Transform, IgtlError> {
    if bytes.len() != 48 {
        return Err(wrong_size("TRANSFORM", bytes.len(), "48"));
    }
    Ok(Transform { matrix: Reader::new(bytes, "TRANSFORM").f32s()? })
}

fn parse_position(bytes: &[u8]) -> Result<Position, IgtlError> {
    let mut r = Reader::new(bytes, "POSITION");
    let orientation = match bytes.len() {
        12 => None,
        24 => Some(3),
        28 => Some(4),
        n => return Err(wrong_size("POSITION", n, "12, 24 or 28")),
    };
    let position = r.f32s()?;
    let orientation = match orientation {
        None => Orientation::None,
        Some(3) => Orientation::Xyz(r.f32s()?),
        Some(_) => Orientation::Full(r.f32s()?),
    };
    Ok(Position { position, orientation })
}

fn parse_elements<T>(
    bytes: &[u8],
    size: usize,
    what: &'static str,
    parse: fn(&mut Reader<'_>) -> Result<T, IgtlError>,
) -> Result<Vec<T>, IgtlError> {
    if !bytes.len().is_multiple_of(size) {
        return Err(wrong_size(what, bytes.len(), &format!("a multiple of {size}")));
    }
    let mut r = Reader::new(bytes, what);
    let mut out = Vec::with_capacity(bytes.len() / size);
    while r.remaining() > 0 {
        out.push(parse(&mut r)?);
    }
    Ok(out)
}

fn parse_point(r: &mut Reader<'_>) -> Result<PointElement, IgtlError> {
    Ok(PointElement {
        name: r.fixed_str(64, "POINT name")?,
        group: r.fixed_str(32, "POINT group")?,
        rgba: r.array()?,
        position: r.f32s()?,
        diameter: r.f32()?,
        owner: r.fixed_str(20, "POINT owner")?,
    })
}

fn parse_tdata(r: &mut Reader<'_>) -> Result<TDataElement, IgtlError> {
    Ok(TDataElement { name: r.fixed_str(20, "TDATA name")?, kind: r.u8()?, reserved: r.u8()?, matrix: r.f32s()? })
}

fn parse_status(bytes: &[u8]) -> Result<Status, IgtlError> {
    let mut r = Reader::new(bytes, "STATUS");
    let code = r.u16()?;
    let subcode = r.i64()?;
    let error_name = r.fixed_str(20, "STATUS error name")?;
    let rest = r.take(r.remaining())?;
    let end = rest.iter().position(|&b| b == 0).unwrap_or(rest.len());
    let message = String::from_utf8(rest[..end].to_vec()).map_err(|_| IgtlError::BadText("STATUS message"))?;
    Ok(Status { code, subcode, error_name, message })
}

fn parse_string(bytes: &[u8]) -> Result<StringContent, IgtlError> {
    let mut r = Reader::new(bytes, "STRING");
    let encoding = r.u16()?;
    let len = usize::from(r.u16()?);
    if r.remaining() != len {
        return Err(wrong_size("STRING", bytes.len(), &format!("4 + its length field {len}")));
    }
    Ok(StringContent { encoding, bytes: r.take(len)?.to_vec() })
}
