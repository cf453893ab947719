//! `csv-poses`: header `frame,time,m00,m01,m02,m03,m10,...,m33`, one row per
//! frame holding the tool-to-tracker 4×4 matrix in row-major order.
//!
//! Each matrix must be a proper rotation (max |RᵀR − I| ≤ 1e-6 and
//! det R = 1 within 1e-6) with last row `0 0 0 1` within 1e-9, else 422
//! naming the row. Frames follow the one frame-order rule of [`super`]
//! (frame numbers and times strictly increase).

use super::csv;
use super::order::{At, FrameOrder};
use super::{ImportError, Limits, POSE_SAMPLES, ParsedSession};
use std::io::BufRead;
use trackerr_core::frames::PoseFrames;
use trackerr_core::geometry::{Mat3, Rigid, Vec3, is_rotation};

/// Tolerance of the orthonormality and determinant checks.
pub const ROTATION_TOLERANCE: f64 = 1e-6;
/// Tolerance of the `0 0 0 1` last row.
pub const LAST_ROW_TOLERANCE: f64 = 1e-9;

/// The 18 header names.
const HEADER: [&str; 18] = [
    "frame", "time", "m00", "m01", "m02", "m03", "m10", "m11", "m12", "m13", "m20", "m21", "m22", "m23", "m30", "m31",
    "m32", "m33",
];

/// Parses a `csv-poses` body within the default [`Limits`].
pub fn parse(bytes: &[u8]) -> Result<ParsedSession, ImportError> {
    parse_with(bytes, &Limits::default())
}

/// [`parse`] within `limits` (a pose counts as [`POSE_SAMPLES`]).
pub fn parse_with(bytes: &[u8], limits: &Limits) -> Result<ParsedSession, ImportError> {
    parse_reader(bytes, limits)
}

/// [`parse_with`] reading the body from `reader`, line by line in one pass
/// (a streamed upload is never whole in memory).
pub fn parse_reader(reader: impl BufRead, limits: &Limits) -> Result<ParsedSession, ImportError> {
    let mut lines = csv::LineReader::new(reader);
    let names = lines.header()?;
    csv::expect_header(&names, &HEADER, true)?;
    let mut frames = PoseFrames::default();
    let mut last_rows = Vec::new();
    let mut order = FrameOrder::new();
    let (mut plain, mut spare) = (Vec::new(), Vec::with_capacity(HEADER.len()));
    while let Some((row, line)) = lines.next_line()? {
        let mut cells = csv::recycle(spare);
        csv::split_numbers(line, row, &mut cells, &mut plain)?;
        if cells.len() != HEADER.len() {
            return Err(csv::ragged(row, cells.len(), HEADER.len()));
        }
        let frame = csv::frame_number(&cells[0], row)?;
        let t = csv::finite_plain(plain[1], &cells[1], row, "time")?;
        let mut m = [0.0; 16];
        for (k, (v, cell)) in m.iter_mut().zip(&cells[2..]).enumerate() {
            *v = csv::finite_plain(plain[k + 2], cell, row, HEADER[k + 2])?;
        }
        let pose = pose_from_row_major(&m).map_err(|why| ImportError::unusable(format!("row {row}"), why))?;
        order.next(Some(frame), t, At::Row(row))?;
        limits.check_samples(frames.times.len() + 1, POSE_SAMPLES)?;
        frames.times.push(t);
        frames.poses.push(pose);
        last_rows.push([m[12], m[13], m[14], m[15]]);
        spare = csv::recycle(cells);
    }
    if frames.poses.is_empty() {
        return Err(ImportError::unusable("frames", "no usable frame: the file has no pose row"));
    }
    Ok(ParsedSession::Poses { frame_rate_hz: None, frames, last_rows, tracker_rms_mm: Vec::new() })
}

/// A rigid transform from a row-major homogeneous 4×4 matrix, checked: a
/// proper rotation within [`ROTATION_TOLERANCE`] and last row `0 0 0 1`
/// within [`LAST_ROW_TOLERANCE`]. The entries are kept as given.
pub fn pose_from_row_major(m: &[f64; 16]) -> Result<Rigid, String> {
    pose_from_row_major_within(m, ROTATION_TOLERANCE)
}

/// [`pose_from_row_major`] with the rotation block checked within
/// `tolerance` (PLUS recordings are orthonormal only to about 5e-4).
pub fn pose_from_row_major_within(m: &[f64; 16], tolerance: f64) -> Result<Rigid, String> {
    let last = [m[12], m[13], m[14], m[15] - 1.0];
    if last.iter().any(|v| v.abs() > LAST_ROW_TOLERANCE) {
        return Err(format!("last matrix row must be 0 0 0 1, got {} {} {} {}", m[12], m[13], m[14], m[15]));
    }
    let rotation = Mat3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    if !is_rotation(&rotation, tolerance) {
        return Err(format!("the 3×3 block is not a rotation (orthonormal with determinant +1 within {tolerance})"));
    }
    Ok(Rigid { rotation, translation: Vec3::new(m[3], m[7], m[11]) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::ImportErrorKind;

    const HEAD: &str = "frame,time,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n";

    fn body(rows: &[&str]) -> String {
        let mut s = HEAD.to_string();
        for r in rows {
            s.push_str(r);
            s.push('\n');
        }
        s
    }

    fn err(rows: &[&str]) -> ImportError {
        parse(body(rows).as_bytes()).unwrap_err()
    }

    #[test]
    fn happy_path_keeps_numbers() {
        let b = body(&[
            "0,0.0,1,0,0,0.1,0,0,-1,-805.285123456789,0,1,0,3,0,0,0,1",
            "1,0.033,1,0,0,1,0,1,0,2,0,0,1,3,0,0,0,1",
        ]);
        let ParsedSession::Poses { frame_rate_hz, frames, .. } = parse(b.as_bytes()).unwrap() else { panic!() };
        assert_eq!(frame_rate_hz, None);
        assert_eq!(frames.times, [0.0, 0.033]);
        assert_eq!(frames.poses[0].translation, Vec3::new(0.1, -805.285123456789, 3.0));
        assert_eq!(frames.poses[0].rotation, Mat3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0));
    }

    #[test]
    fn errors_name_the_row() {
        let ok = "0,0,1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1";
        let e = err(&[ok, "1,0,1,0,0,0,0,1,0,0,0,0,2,0,0,0,0,1"]);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 3"));
        let e = err(&[ok, "1,0,1,0,0,0,0,1,0,0,0,0,1,0,0,0,1e-6,1"]);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 3"));
        // A reflection has orthonormal columns but determinant −1.
        let e = err(&["0,0,-1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1"]);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 2"));
        let e = err(&[ok, "1,0,1,0,0"]);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 3"));
        let e = err(&[ok, "1,0,1,0,0,x,0,1,0,0,0,0,1,0,0,0,0,1"]);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Malformed, "row 3, column m03"));
        let e = err(&[ok, "1,0,1,0,0,NaN,0,1,0,0,0,0,1,0,0,0,0,1"]);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 3, column m03"));
        let e = err(&[ok, "1,inf,1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1"]);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 3, column time"));
        let e = err(&[ok, ok]);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "row 3, column frame"));
        let e = err(&[ok, "1.5,0,1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1"]);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Malformed, "row 3, column frame"));
        let e = err(&[]);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "frames"));
        let e = parse(b"").unwrap_err();
        assert_eq!(e.kind, ImportErrorKind::Malformed);
        let e = parse(b"frame,time,m00\n").unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Malformed, "row 1"));
    }

    #[test]
    fn near_rotations_within_tolerance_pass() {
        let r = format!("0,0,{},0,0,0,0,1,0,0,0,0,1,0,0,0,0,1", 1.0 + 4e-7);
        assert!(parse(body(&[&r]).as_bytes()).is_ok());
    }
}
