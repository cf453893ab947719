//! NDI `.rom` tool definition files (testdata/ndi-rom/SOURCE.md).
//!
//! A `.rom` file is NDI's binary description of a passive or active tool for
//! its Polaris and Vega trackers: the marker geometry the tracker matches
//! and the limits within which it reports the tool. The layout is fixed,
//! [`LEN`] = 752 bytes, little endian. NDI does not publish it; the offsets
//! below are those of public parsers (e.g. the `ndi_tool.py` of
//! jhu-lcsr/optical-tracker-utilities) and were checked byte by byte on every
//! file of testdata/ndi-rom (NDI tools and a HoloLens tool from
//! PlusToolkit/PlusLibData, BSD 3-Clause):
//!
//! | bytes   | field                                                         |
//! |---------|---------------------------------------------------------------|
//! | 0–2     | magic `NDI`                                                   |
//! | 4–5     | u16 checksum: the sum of bytes 6–751, modulo 2¹⁶              |
//! | 15      | u8 tool type (1 reference, 2 pointer…; see [`RomMetadata`])   |
//! | 24      | u8 maximum marker angle, degrees                              |
//! | 28      | u8 marker count, at most [`MAX_MARKERS`]                      |
//! | 32      | u8 fewest markers the tracker needs to report the tool        |
//! | 36–39   | f32 maximum 3-D error, mm                                     |
//! | 72–311  | 20 × (x, y, z) f32 marker positions, mm                       |
//! | 312–551 | 20 × (x, y, z) f32 marker normals, all zero when none given   |
//! | 580–591 | manufacturer, NUL padded                                      |
//! | 592–611 | part number, NUL padded                                       |
//! | 655     | u8 marker type (41: passive sphere)                           |
//!
//! The other bytes (date, firing order, LEDs, faces…) are not read.
//!
//! # What [`parse`] accepts
//!
//! Every refusal is a 422 ([`ImportError::unusable`]) whose `field` names the
//! byte (`"byte 0"`, `"byte 4"`, `"byte 28"`…), the marker
//! (`"markers[2].position"`, `"markers[2].normal"`), `"markers"` (the
//! geometry as a whole) or `"body"` (the size). In order of checking:
//!
//! * the magic `NDI` (`byte 0`), then the size, exactly [`LEN`] (`body`),
//!   then the checksum (`byte 4`, stating the stored and the computed sum);
//! * the marker count, 3 to [`MAX_MARKERS`] (`byte 28`); the maximum marker
//!   angle, at most 180° (`byte 24`); the minimum marker count, from 3 to the
//!   marker count (`byte 32`, fewer than 3 markers give no pose, more than
//!   the tool has would never be met); the maximum 3-D error, finite and not
//!   negative (`byte 36`);
//! * for the first `count` markers only (the unused slots of the fixed
//!   20-marker tables are ignored, whatever they hold): finite positions;
//!   normals finite and either exactly zero or of unit length within
//!   [`NORMAL_TOLERANCE`] (the tolerance `Tool::new` renormalises within; the
//!   f32 values are kept as stored, not renormalised, so that a parse is
//!   exact and a tool built from it renormalises them as any other); and
//!   all normals zero (the file gives none: `normals: None`) or none zero.
//!   A file mixing them is refused naming the first zero normal: a zero
//!   normal cannot be a marker's orientation, and the error model needs
//!   either every normal or none;
//! * no two markers within [`COINCIDENT_MM`] of each other (the later one's
//!   `position` named), and the markers not collinear (`markers`, by
//!   [`is_collinear`]): the rotation about their common line would be
//!   undetermined, so no 6-DoF registration is possible (NDI's 3-marker
//!   `8700248.rom` is such a tool).
//!
//! # Strings
//!
//! The manufacturer and part number are the bytes of their field up to the
//! first NUL (the rest of the field is ignored), decoded as UTF-8 with
//! invalid sequences replaced by U+FFFD, ASCII control characters also
//! replaced by U+FFFD, then trimmed of surrounding white space. They are
//! descriptive only, so an odd byte in them never refuses a geometry that is
//! otherwise usable; NDI writes plain ASCII, which decodes unchanged.

use super::ImportError;
use trackerr_api::tool::NdiToolInfo;
use trackerr_core::Vec3;
pub use trackerr_core::tool::NORMAL_TOLERANCE;
use trackerr_core::tool::is_collinear;

/// Size of every `.rom` file, bytes.
pub const LEN: usize = 752;
/// Most markers a `.rom` file can hold (its tables have 20 slots).
pub const MAX_MARKERS: usize = 20;
/// Fewest markers of a tool: fewer give no 6-DoF pose.
pub const MIN_MARKERS: usize = 3;
/// Two markers closer than this, mm, are taken as one: far above f32
/// rounding of tool coordinates (≈ 6e-5 mm at 1 m) and far below any real
/// marker spacing (markers are millimetres across).
pub const COINCIDENT_MM: f64 = 1e-3;
/// The marker type code of a passive sphere (byte 655).
pub const MARKER_TYPE_PASSIVE_SPHERE: u32 = 41;

const MAGIC: &[u8; 3] = b"NDI";
const CHECKSUM: usize = 4;
const TOOL_TYPE: usize = 15;
const MAX_ANGLE: usize = 24;
const COUNT: usize = 28;
const MIN_COUNT: usize = 32;
const MAX_ERROR: usize = 36;
const POSITIONS: usize = 72;
const NORMALS: usize = 312;
const MANUFACTURER: (usize, usize) = (580, 12);
const PART_NUMBER: (usize, usize) = (592, 20);
const MARKER_TYPE: usize = 655;

/// What an NDI `.rom` file says of its tool besides the geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct RomMetadata {
    /// Largest angle, degrees, between a marker's normal and the line of
    /// sight at which the marker is still seen (byte 24; at most 180).
    pub max_marker_angle_deg: f64,
    /// The rest, as kept with the tool: minimum markers (byte 32; from 3 to
    /// the marker count), maximum 3-D error (byte 36; finite, not negative),
    /// manufacturer and part number (bytes 580–611, NUL padding removed; see
    /// the module doc, "Strings"), marker type (byte 655;
    /// [`MARKER_TYPE_PASSIVE_SPHERE`] is a passive sphere; public parsers
    /// also list 49 passive disc, 57 Radix lens) and tool type (byte 15: 0
    /// unknown, 1 reference, 2 pointer, 3 button box, 4 user defined, 5
    /// microscope…, as public parsers name it; the shared files agree, and it
    /// is kept as a hint, not checked).
    pub ndi: NdiToolInfo,
}

/// A parsed, validated `.rom` file.
#[derive(Debug, Clone, PartialEq)]
pub struct RomTool {
    /// Marker positions in the tool frame, mm, in file order: 3 to
    /// [`MAX_MARKERS`], finite, no two within [`COINCIDENT_MM`], not
    /// collinear. The f32 values of the file, exactly.
    pub positions: Vec<Vec3>,
    /// Marker normals, in file order, one per position, each of unit length
    /// within [`NORMAL_TOLERANCE`] (the f32 values of the file, exactly, not
    /// renormalised); `None` when the file gives none (all zero).
    pub normals: Option<Vec<Vec3>>,
    /// The rest of what the file states.
    pub metadata: RomMetadata,
}

/// Parses and validates a `.rom` file: any refusal is a 422 naming the byte
/// or marker (see the module doc for the checks); never panics.
pub fn parse(bytes: &[u8]) -> Result<RomTool, ImportError> {
    if bytes.get(..MAGIC.len()) != Some(&MAGIC[..]) {
        let start = &bytes[..bytes.len().min(MAGIC.len())];
        return Err(ImportError::unusable(
            "byte 0",
            format!("not an NDI .rom file: it starts with {:?}, a .rom file starts with \"NDI\"", ascii(start)),
        ));
    }
    let b: &[u8; LEN] = bytes.try_into().map_err(|_| {
        ImportError::unusable(
            "body",
            format!(
                "a .rom file is {LEN} bytes, this one is {}{}",
                bytes.len(),
                if bytes.len() < LEN { " (truncated)" } else { "" }
            ),
        )
    })?;
    let stored = u16::from_le_bytes([b[CHECKSUM], b[CHECKSUM + 1]]);
    let computed = checksum(b);
    if stored != computed {
        return Err(ImportError::unusable(
            "byte 4",
            format!(
                "checksum mismatch: the file states {stored} (bytes 4–5) but bytes 6–751 sum to {computed} \
                 (modulo 65536): the file is damaged or was edited"
            ),
        ));
    }
    let count = b[COUNT] as usize;
    if !(MIN_MARKERS..=MAX_MARKERS).contains(&count) {
        return Err(ImportError::unusable(
            "byte 28",
            format!("marker count {count}: a tool needs {MIN_MARKERS} to {MAX_MARKERS} markers"),
        ));
    }
    let angle = b[MAX_ANGLE];
    if angle > 180 {
        return Err(ImportError::unusable(
            "byte 24",
            format!("maximum marker angle {angle}°: an angle to a marker's normal is at most 180°"),
        ));
    }
    let min = b[MIN_COUNT] as usize;
    if !(MIN_MARKERS..=count).contains(&min) {
        return Err(ImportError::unusable(
            "byte 32",
            format!(
                "minimum marker count {min}: it must be from {MIN_MARKERS} (fewer give no pose) to the tool's \
                 {count} markers"
            ),
        ));
    }
    let max_error = f32_at(b, MAX_ERROR);
    if !(max_error.is_finite() && max_error >= 0.0) {
        return Err(ImportError::unusable(
            "byte 36",
            format!("maximum 3-D error {max_error} mm: it must be a finite number, not negative"),
        ));
    }

    let mut positions = Vec::with_capacity(count);
    for k in 0..count {
        let p = vec3_at(b, POSITIONS + 12 * k);
        if !p.iter().all(|v| v.is_finite()) {
            return Err(ImportError::unusable(
                format!("markers[{k}].position"),
                format!("position ({}, {}, {}) at bytes {} is not finite", p.x, p.y, p.z, span(POSITIONS + 12 * k)),
            ));
        }
        positions.push(p);
    }
    let normals = normals(b, count)?;
    for (j, p) in positions.iter().enumerate() {
        if let Some(i) = positions[..j].iter().position(|q| (p - q).norm() < COINCIDENT_MM) {
            return Err(ImportError::unusable(
                format!("markers[{j}].position"),
                format!(
                    "markers[{j}] at ({}, {}, {}) coincides with markers[{i}] (closer than {COINCIDENT_MM} mm): \
                     the tracker cannot tell them apart",
                    p.x, p.y, p.z
                ),
            ));
        }
    }
    if is_collinear(&positions) {
        return Err(ImportError::unusable(
            "markers",
            format!(
                "the {count} marker positions are collinear: no 6-DoF registration is possible (a rotation about \
                 their common line moves no marker), so the tool's pose is undetermined"
            ),
        ));
    }

    Ok(RomTool {
        positions,
        normals,
        metadata: RomMetadata {
            max_marker_angle_deg: f64::from(angle),
            ndi: NdiToolInfo {
                min_markers: min as u32,
                max_error_mm: max_error,
                manufacturer: text(b, MANUFACTURER),
                part_number: text(b, PART_NUMBER),
                marker_type: u32::from(b[MARKER_TYPE]),
                tool_type: u32::from(b[TOOL_TYPE]),
            },
        },
    })
}

/// The normals of the first `count` markers: `None` when all are zero.
fn normals(b: &[u8; LEN], count: usize) -> Result<Option<Vec<Vec3>>, ImportError> {
    let mut normals = Vec::with_capacity(count);
    let mut first_given: Option<usize> = None;
    let mut first_zero: Option<usize> = None;
    for k in 0..count {
        let offset = NORMALS + 12 * k;
        let n = vec3_at(b, offset);
        let field = || format!("markers[{k}].normal");
        if !n.iter().all(|v| v.is_finite()) {
            return Err(ImportError::unusable(
                field(),
                format!("normal ({}, {}, {}) at bytes {} is not finite", n.x, n.y, n.z, span(offset)),
            ));
        }
        if n.iter().all(|v| *v == 0.0) {
            first_zero.get_or_insert(k);
        } else {
            let length = n.norm();
            if (length - 1.0).abs() > NORMAL_TOLERANCE {
                return Err(ImportError::unusable(
                    field(),
                    format!(
                        "normal ({}, {}, {}) at bytes {} has length {length}: a normal is of unit length within \
                         {NORMAL_TOLERANCE}, or all zero when the file gives none",
                        n.x,
                        n.y,
                        n.z,
                        span(offset)
                    ),
                ));
            }
            first_given.get_or_insert(k);
        }
        normals.push(n);
    }
    match (first_given, first_zero) {
        (None, _) => Ok(None),
        (Some(_), None) => Ok(Some(normals)),
        (Some(given), Some(zero)) => Err(ImportError::unusable(
            format!("markers[{zero}].normal"),
            format!(
                "markers[{zero}] has no normal (all zero) but markers[{given}] has one: a .rom file gives a normal \
                 for every marker or for none"
            ),
        )),
    }
}

/// The sum of bytes 6–751 modulo 2¹⁶, as the checksum at bytes 4–5 states it.
fn checksum(b: &[u8; LEN]) -> u16 {
    b[CHECKSUM + 2..].iter().fold(0u16, |s, &x| s.wrapping_add(u16::from(x)))
}

/// The little-endian f32 at `offset`, widened exactly.
fn f32_at(b: &[u8; LEN], offset: usize) -> f64 {
    let mut w = [0u8; 4];
    if let Some(s) = b.get(offset..offset + 4) {
        w.copy_from_slice(s);
    }
    f64::from(f32::from_le_bytes(w))
}

/// The three little-endian f32 at `offset`.
fn vec3_at(b: &[u8; LEN], offset: usize) -> Vec3 {
    Vec3::new(f32_at(b, offset), f32_at(b, offset + 4), f32_at(b, offset + 8))
}

/// `"a–b"`: the 12 bytes of a vector at `offset`.
fn span(offset: usize) -> String {
    format!("{offset}–{}", offset + 11)
}

/// A NUL-padded text field (see the module doc, "Strings").
fn text(b: &[u8; LEN], (offset, len): (usize, usize)) -> String {
    let field = b.get(offset..offset + len).unwrap_or(&[]);
    let end = field.iter().position(|&c| c == 0).unwrap_or(field.len());
    let s: String = String::from_utf8_lossy(&field[..end])
        .chars()
        .map(|c| if c.is_ascii_control() { '\u{FFFD}' } else { c })
        .collect();
    s.trim().to_string()
}

/// Bytes shown as text for an error message (non-ASCII escaped).
fn ascii(bytes: &[u8]) -> String {
    bytes.escape_ascii().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::ImportErrorKind;
    use proptest::prelude::*;
    use std::path::PathBuf;

    /// The shared files that parse (8700248.rom is collinear).
    const GOOD: [&str; 4] = ["8700340.rom", "8700339.rom", "8700302.rom", "HoloLens.rom"];

    fn file(name: &str) -> Vec<u8> {
        let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../testdata/ndi-rom").join(name);
        std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
    }

    /// Rewrites the checksum of `b` so that it matches its bytes 6–751.
    fn seal(b: &mut [u8]) {
        let sum = b[6..].iter().fold(0u16, |s, &x| s.wrapping_add(u16::from(x)));
        b[4..6].copy_from_slice(&sum.to_le_bytes());
    }

    fn put_f32(b: &mut [u8], offset: usize, v: f64) {
        b[offset..offset + 4].copy_from_slice(&(v as f32).to_le_bytes());
    }

    fn put_vec3(b: &mut [u8], offset: usize, v: &Vec3) {
        for (i, c) in v.iter().enumerate() {
            put_f32(b, offset + 4 * i, *c);
        }
    }

    /// A `.rom` file of `t` (every other byte zero), with its checksum.
    fn write(t: &RomTool) -> Vec<u8> {
        let m = &t.metadata;
        let mut b = vec![0u8; LEN];
        b[..3].copy_from_slice(MAGIC);
        b[TOOL_TYPE] = m.ndi.tool_type as u8;
        b[MAX_ANGLE] = m.max_marker_angle_deg as u8;
        b[COUNT] = t.positions.len() as u8;
        b[MIN_COUNT] = m.ndi.min_markers as u8;
        put_f32(&mut b, MAX_ERROR, m.ndi.max_error_mm);
        for (k, p) in t.positions.iter().enumerate() {
            put_vec3(&mut b, POSITIONS + 12 * k, p);
        }
        for (k, n) in t.normals.iter().flatten().enumerate() {
            put_vec3(&mut b, NORMALS + 12 * k, n);
        }
        for ((offset, len), s) in [(MANUFACTURER, &m.ndi.manufacturer), (PART_NUMBER, &m.ndi.part_number)] {
            let s = s.as_bytes();
            assert!(s.len() <= len, "{s:?} does not fit in {len} bytes");
            b[offset..offset + s.len()].copy_from_slice(s);
        }
        b[MARKER_TYPE] = m.ndi.marker_type as u8;
        seal(&mut b);
        b
    }

    /// A valid 4-marker tool with normals.
    fn sample() -> RomTool {
        RomTool {
            positions: vec![
                Vec3::new(0.0, 0.0, 0.0),
                Vec3::new(0.0, 0.0, 50.0),
                Vec3::new(0.0, 25.0, 100.0),
                Vec3::new(0.0, -25.0, 135.0),
            ],
            normals: Some(vec![Vec3::new(1.0, 0.0, 0.0); 4]),
            metadata: RomMetadata {
                max_marker_angle_deg: 90.0,
                ndi: NdiToolInfo {
                    min_markers: 3,
                    max_error_mm: 0.75,
                    manufacturer: "ACME".into(),
                    part_number: "X-1".into(),
                    marker_type: 41,
                    tool_type: 2,
                },
            },
        }
    }

    /// The 422 of `b`, asserting its kind and field.
    fn refused(b: &[u8], field: &str) -> ImportError {
        let e = parse(b).expect_err("must be refused");
        assert_eq!(e.status(), 422, "{e}");
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, field), "{e}");
        assert!(!e.message.is_empty());
        e
    }

    /// `sample()` written, changed by `f`, resealed.
    fn crafted(f: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
        let mut b = write(&sample());
        f(&mut b);
        seal(&mut b);
        b
    }

    #[test]
    fn round_trips() {
        let t = sample();
        assert_eq!(parse(&write(&t)).unwrap(), t);
        let bare = RomTool { normals: None, ..sample() };
        assert_eq!(parse(&write(&bare)).unwrap(), bare);
        for name in GOOD {
            let t = parse(&file(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(parse(&write(&t)).unwrap(), t, "{name}");
        }
    }

    #[test]
    fn reads_the_layout() {
        let t = parse(&file("8700340.rom")).unwrap();
        assert_eq!(t.positions[3], Vec3::new(0.0, -25.0, 135.0));
        assert_eq!(t.normals.as_deref(), Some(&[Vec3::new(1.0, 0.0, 0.0); 4][..]));
        let m = &t.metadata;
        assert_eq!((m.max_marker_angle_deg, m.ndi.min_markers, m.ndi.max_error_mm), (90.0, 4, 0.75));
        assert_eq!((m.ndi.manufacturer.as_str(), m.ndi.part_number.as_str()), ("NDI", "8700340"));
        assert_eq!((m.ndi.marker_type, m.ndi.tool_type), (MARKER_TYPE_PASSIVE_SPHERE, 2));
    }

    #[test]
    fn bad_magic_and_size() {
        refused(b"", "byte 0");
        refused(b"ND", "byte 0");
        let e = refused(&crafted(|b| b[0] = b'X'), "byte 0");
        assert!(e.message.contains("XDI"), "{}", e.message);
        let b = write(&sample());
        let e = refused(&b[..LEN - 1], "body");
        assert!(e.message.contains("752") && e.message.contains("751"), "{}", e.message);
        let mut long = b.clone();
        long.push(0);
        let e = refused(&long, "body");
        assert!(e.message.contains("752") && e.message.contains("753"), "{}", e.message);
    }

    #[test]
    fn checksum_mismatch() {
        let mut b = write(&sample());
        let stored = u16::from_le_bytes([b[4], b[5]]);
        b[700] ^= 0x10;
        let e = refused(&b, "byte 4");
        let computed = stored.wrapping_add(0x10);
        assert!(e.message.contains(&stored.to_string()), "{}", e.message);
        assert!(e.message.contains(&computed.to_string()), "{}", e.message);
        // Bytes 0–5 are outside the sum: the checksum does not cover itself.
        let mut b = write(&sample());
        b[3] = 7;
        assert!(parse(&b).is_ok());
    }

    #[test]
    fn header_numbers() {
        for count in [0, 2, 21, 255] {
            refused(&crafted(|b| b[COUNT] = count), "byte 28");
        }
        refused(&crafted(|b| b[MAX_ANGLE] = 181), "byte 24");
        assert_eq!(parse(&crafted(|b| b[MAX_ANGLE] = 180)).unwrap().metadata.max_marker_angle_deg, 180.0);
        for min in [0, 2, 5] {
            refused(&crafted(|b| b[MIN_COUNT] = min), "byte 32");
        }
        for e in [f64::NAN, f64::INFINITY, -1.0] {
            refused(&crafted(|b| put_f32(b, MAX_ERROR, e)), "byte 36");
        }
    }

    #[test]
    fn non_finite_markers() {
        let e = refused(&crafted(|b| put_f32(b, POSITIONS + 12 * 2 + 4, f64::NAN)), "markers[2].position");
        assert!(e.message.contains("96–107"), "{}", e.message);
        refused(&crafted(|b| put_f32(b, POSITIONS + 8, f64::NEG_INFINITY)), "markers[0].position");
        refused(&crafted(|b| put_f32(b, NORMALS + 12, f64::INFINITY)), "markers[1].normal");
        // The unused slots are not part of the tool.
        let b = crafted(|b| {
            put_f32(b, POSITIONS + 12 * 4, f64::NAN);
            put_f32(b, NORMALS + 12 * 19, 7.0);
        });
        assert_eq!(parse(&b).unwrap(), sample());
    }

    #[test]
    fn normal_checks() {
        let e = refused(&crafted(|b| put_vec3(b, NORMALS + 24, &Vec3::new(0.0, 0.0, 0.5))), "markers[2].normal");
        assert!(e.message.contains("length 0.5"), "{}", e.message);
        refused(&crafted(|b| put_vec3(b, NORMALS + 24, &Vec3::new(0.0, 1.0, 1.0))), "markers[2].normal");
        refused(&crafted(|b| put_vec3(b, NORMALS + 36, &Vec3::new(1e-9, 0.0, 0.0))), "markers[3].normal");
        // Within NORMAL_TOLERANCE: kept as stored.
        let near = Vec3::new(0.0, 0.0, 1.0 + NORMAL_TOLERANCE / 2.0);
        let t = parse(&crafted(|b| put_vec3(b, NORMALS + 24, &near))).unwrap();
        assert_eq!(t.normals.unwrap()[2], Vec3::new(0.0, 0.0, f64::from((1.0 + NORMAL_TOLERANCE / 2.0) as f32)));
        refused(
            &crafted(|b| put_vec3(b, NORMALS + 24, &Vec3::new(0.0, 0.0, 1.0 + 2.0 * NORMAL_TOLERANCE))),
            "markers[2].normal",
        );
        // Mixed: the first zero normal is named.
        let e = refused(&crafted(|b| put_vec3(b, NORMALS + 12, &Vec3::zeros())), "markers[1].normal");
        assert!(e.message.contains("every marker or for none"), "{}", e.message);
        let b = crafted(|b| {
            for k in 0..3 {
                put_vec3(b, NORMALS + 12 * k, &Vec3::zeros());
            }
        });
        refused(&b, "markers[0].normal");
        // −0.0 is zero.
        let b = crafted(|b| {
            for k in 0..4 {
                put_vec3(b, NORMALS + 12 * k, &Vec3::new(-0.0, 0.0, -0.0));
            }
        });
        assert_eq!(parse(&b).unwrap().normals, None);
    }

    #[test]
    fn degenerate_geometry() {
        let e =
            refused(&crafted(|b| put_vec3(b, POSITIONS + 36, &Vec3::new(0.0, 0.0, 50.0005))), "markers[3].position");
        assert!(e.message.contains("markers[1]"), "{}", e.message);
        let line = crafted(|b| {
            for k in 0..4 {
                put_vec3(b, POSITIONS + 12 * k, &Vec3::new(1.0, 2.0, 10.0 * k as f64));
            }
        });
        let e = refused(&line, "markers");
        assert!(e.message.contains("no 6-DoF registration is possible"), "{}", e.message);
        let e = refused(&file("8700248.rom"), "markers");
        assert!(e.message.contains("collinear") && e.message.contains("no 6-DoF registration is possible"));
    }

    #[test]
    fn strings() {
        let b = crafted(|b| {
            b[580..592].copy_from_slice(b" M\xc3\xbcller\0xyz");
            b[592..612].fill(0);
            b[592..598].copy_from_slice(b"\xff12\x0734");
        });
        let m = parse(&b).unwrap().metadata;
        assert_eq!(m.ndi.manufacturer, "Müller");
        assert_eq!(m.ndi.part_number, "\u{FFFD}12\u{FFFD}34");
        let full = crafted(|b| b[592..612].copy_from_slice(b"ABCDEFGHIJKLMNOPQRST"));
        assert_eq!(parse(&full).unwrap().metadata.ndi.part_number, "ABCDEFGHIJKLMNOPQRST");
        assert_eq!(parse(&crafted(|b| b[580..592].fill(0))).unwrap().metadata.ndi.manufacturer, "");
    }

    /// What every accepted file satisfies.
    fn consistent(t: &RomTool) -> Result<(), TestCaseError> {
        let n = t.positions.len();
        prop_assert!((MIN_MARKERS..=MAX_MARKERS).contains(&n));
        prop_assert!(t.positions.iter().all(|p| p.iter().all(|v| v.is_finite())));
        prop_assert!(!is_collinear(&t.positions));
        if let Some(normals) = &t.normals {
            prop_assert_eq!(normals.len(), n);
            prop_assert!(normals.iter().all(|v| (v.norm() - 1.0).abs() <= NORMAL_TOLERANCE));
        }
        let m = &t.metadata;
        prop_assert!(m.max_marker_angle_deg <= 180.0);
        prop_assert!((MIN_MARKERS as u32..=n as u32).contains(&m.ndi.min_markers));
        prop_assert!(m.ndi.max_error_mm.is_finite() && m.ndi.max_error_mm >= 0.0);
        prop_assert!(m.ndi.manufacturer.chars().count() <= 12 && m.ndi.part_number.chars().count() <= 20);
        Ok(())
    }

    /// One change to a file.
    #[derive(Debug, Clone)]
    enum Mutation {
        Flip(usize, u8),
        Set(usize, u8),
        Truncate(usize),
        Append(Vec<u8>),
    }

    fn mutation() -> impl Strategy<Value = Mutation> {
        prop_oneof![
            (0..LEN, 0..8u8).prop_map(|(i, bit)| Mutation::Flip(i, bit)),
            (0..LEN, any::<u8>()).prop_map(|(i, v)| Mutation::Set(i, v)),
            // The header and tables, where the checks are.
            (0..660usize, any::<u8>()).prop_map(|(i, v)| Mutation::Set(i, v)),
            (0..LEN).prop_map(Mutation::Truncate),
            proptest::collection::vec(any::<u8>(), 1..4).prop_map(Mutation::Append),
        ]
    }

    fn apply(b: &mut Vec<u8>, m: &Mutation) {
        match m {
            Mutation::Flip(i, bit) => {
                if let Some(x) = b.get_mut(*i) {
                    *x ^= 1 << bit;
                }
            }
            Mutation::Set(i, v) => {
                if let Some(x) = b.get_mut(*i) {
                    *x = *v;
                }
            }
            Mutation::Truncate(n) => b.truncate(*n),
            Mutation::Append(tail) => b.extend_from_slice(tail),
        }
    }

    /// A tool of 3–20 f32 markers, maybe with f32 unit normals.
    fn any_tool() -> impl Strategy<Value = RomTool> {
        let coordinate = || (-500.0f32..500.0).prop_map(f64::from);
        let point = move || (coordinate(), coordinate(), coordinate()).prop_map(|(x, y, z)| Vec3::new(x, y, z));
        let direction = (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0).prop_filter_map("zero", |(x, y, z)| {
            let v = Vec3::new(x, y, z);
            (v.norm() > 0.1).then(|| (v / v.norm()).map(|c| f64::from(c as f32)))
        });
        let word = |max: usize| {
            proptest::string::string_regex(&format!("[A-Za-z0-9._-]([A-Za-z0-9 ._-]{{0,{}}}[A-Za-z0-9._-])?", max - 2))
                .unwrap()
        };
        (3..=MAX_MARKERS)
            .prop_flat_map(move |n| {
                (
                    proptest::collection::vec(point(), n),
                    proptest::option::of(proptest::collection::vec(direction.clone(), n)),
                    (0..=180u8, 3..=n as u32, 0.0f32..10.0, word(12), word(20), any::<u8>(), any::<u8>()),
                )
            })
            .prop_map(|(positions, normals, (angle, min, error, manufacturer, part_number, marker, kind))| RomTool {
                positions,
                normals,
                metadata: RomMetadata {
                    max_marker_angle_deg: f64::from(angle),
                    ndi: NdiToolInfo {
                        min_markers: min,
                        max_error_mm: f64::from(error),
                        manufacturer,
                        part_number,
                        marker_type: u32::from(marker),
                        tool_type: u32::from(kind),
                    },
                },
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

        #[test]
        fn random_bytes_never_panic(mut bytes in proptest::collection::vec(any::<u8>(), 0..800), magic: bool, sized: bool) {
            if sized {
                bytes.resize(LEN, 0);
            }
            if magic && bytes.len() >= 3 {
                bytes[..3].copy_from_slice(MAGIC);
            }
            if bytes.len() == LEN {
                seal(&mut bytes);
            }
            if let Ok(t) = parse(&bytes) {
                consistent(&t)?;
            }
        }

        #[test]
        fn mutated_files_never_panic(
            which in 0..5usize,
            mutations in proptest::collection::vec(mutation(), 1..6),
            reseal: bool,
        ) {
            let names = ["8700340.rom", "8700339.rom", "8700302.rom", "8700248.rom", "HoloLens.rom"];
            let mut b = file(names[which]);
            for m in &mutations {
                apply(&mut b, m);
            }
            if reseal && b.len() == LEN {
                seal(&mut b);
            }
            if let Ok(t) = parse(&b) {
                consistent(&t)?;
                // Strings with replaced bytes may not fit their field again.
                if t.metadata.ndi.manufacturer.len() <= MANUFACTURER.1 && t.metadata.ndi.part_number.len() <= PART_NUMBER.1 {
                    prop_assert_eq!(parse(&write(&t)).unwrap(), t);
                }
            }
        }

        #[test]
        fn written_tools_round_trip(t in any_tool()) {
            let degenerate = is_collinear(&t.positions)
                || t.positions.iter().enumerate().any(|(j, p)| t.positions[..j].iter().any(|q| (p - q).norm() < COINCIDENT_MM));
            prop_assume!(!degenerate);
            let back = parse(&write(&t)).map_err(|e| TestCaseError::fail(e.to_string()))?;
            consistent(&back)?;
            prop_assert_eq!(back, t);
        }
    }
}
