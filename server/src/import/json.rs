//! `json`: the two documents of docs/api.md,
//! `{"kind": "markers", "frame_rate_hz"?: R, "markers": [ids], "frames": [{"t", "positions": [[x, y, z] | null, ...]}]}`
//! and `{"kind": "poses", "frame_rate_hz"?: R, "frames": [{"t", "matrix": [[4 rows of 4]]}]}`.
//!
//! Numbers are read by serde_json with `float_roundtrip` (correctly rounded),
//! so every value is kept exactly. A leading UTF-8 byte-order mark is
//! skipped. Text that is not JSON → 400 naming `line L, column C`; values
//! of the wrong JSON type and unknown keys (`"frame_rate": 100`) → 400
//! naming the path (`frames[1].t`; the message adds line and column); wrong array lengths, unknown or repeated marker
//! ids, non-rotations, a bad frame rate, frame times that do not strictly
//! increase → 422 naming the path (`frames[3].positions[1]`). Marker
//! documents need the tool: `markers` ids are mapped onto its marker order.

use super::csv_poses::pose_from_row_major;
use super::grid::MarkerGrid;
use super::order::{At, FrameOrder};
use super::{ImportError, Limits, POSE_SAMPLES, ParsedSession, check_usable, require_tool};
use serde::Deserialize;
use trackerr_core::Vec3;
use trackerr_core::frames::PoseFrames;
use trackerr_core::tool::Tool;

/// The document, both kinds in one shape (one pass, no buffering).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Doc {
    kind: String,
    #[serde(default)]
    frame_rate_hz: Option<f64>,
    #[serde(default)]
    markers: Option<Vec<String>>,
    frames: Vec<Frame>,
}

/// One frame of either kind.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Frame {
    #[serde(deserialize_with = "budget::frame_time")]
    t: f64,
    #[serde(default, deserialize_with = "budget::positions")]
    positions: budget::Positions,
    #[serde(default)]
    matrix: Option<Vec<Vec<f64>>>,
}

/// The document is parsed whole before the grid is checked, so its parts are
/// counted while it is parsed: one per frame, one per position, within
/// [`budget::allowance`] of [`Limits::max_samples`]. A document over it
/// stops parsing at once (413 naming `frames`) instead of growing with the
/// body.
mod budget {
    use serde::Deserialize;
    use serde::de::{Deserializer, Error, SeqAccess, Visitor};
    use std::cell::Cell;

    thread_local! {
        /// Parts left to parse on this thread (parsing is synchronous).
        static LEFT: Cell<usize> = const { Cell::new(usize::MAX) };
        /// Whether the allowance ran out.
        static OVER: Cell<bool> = const { Cell::new(false) };
    }

    /// The parts a document within `max_samples` can have: a markers frame
    /// counts 1 plus one per listed marker, and is at least 3 samples.
    pub(super) fn allowance(max_samples: usize) -> usize {
        max_samples.saturating_add(max_samples / 2).saturating_add(16)
    }

    /// Runs `parse` with `parts` parts allowed; also says whether they ran out.
    pub(super) fn with<T>(parts: usize, parse: impl FnOnce() -> T) -> (T, bool) {
        LEFT.with(|l| l.set(parts));
        OVER.with(|o| o.set(false));
        let out = parse();
        LEFT.with(|l| l.set(usize::MAX));
        (out, OVER.with(|o| o.replace(false)))
    }

    fn charge<E: Error>() -> Result<(), E> {
        LEFT.with(|l| match l.get().checked_sub(1) {
            Some(left) => {
                l.set(left);
                Ok(())
            }
            None => {
                OVER.with(|o| o.set(true));
                Err(E::custom("more frames and positions than the sample limit allows"))
            }
        })
    }

    /// A frame's `t`, counting the frame.
    pub(super) fn frame_time<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        charge()?;
        f64::deserialize(d)
    }

    /// A frame's positions as uploaded: `[x, y, z]` or `null` each.
    pub(super) type Positions = Option<Vec<Option<Vec<f64>>>>;

    /// A frame's `positions`, counting each.
    pub(super) fn positions<'de, D: Deserializer<'de>>(d: D) -> Result<Positions, D::Error> {
        struct Seq;
        impl<'de> Visitor<'de> for Seq {
            type Value = Positions;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an array of positions ([x, y, z] or null)")
            }
            fn visit_none<E: Error>(self) -> Result<Self::Value, E> {
                Ok(None)
            }
            fn visit_unit<E: Error>(self) -> Result<Self::Value, E> {
                Ok(None)
            }
            fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
                d.deserialize_seq(self)
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let mut out = Vec::new();
                while let Some(p) = seq.next_element::<Option<Vec<f64>>>()? {
                    charge()?;
                    out.push(p);
                }
                Ok(Some(out))
            }
        }
        d.deserialize_option(Seq)
    }
}

/// Parses a `json` body within the default [`Limits`]; `tool` is needed for
/// `"kind": "markers"`.
pub fn parse(bytes: &[u8], tool: Option<&Tool>) -> Result<ParsedSession, ImportError> {
    parse_with(bytes, tool, &Limits::default())
}

/// [`parse`] within `limits`: the frame count times the tool's marker count
/// (or [`POSE_SAMPLES`] per pose) is checked before the grid is reserved.
pub fn parse_with(bytes: &[u8], tool: Option<&Tool>, limits: &Limits) -> Result<ParsedSession, ImportError> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    if bytes.trim_ascii().is_empty() {
        return Err(ImportError::malformed("body", "empty body: expected a JSON document"));
    }
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let (doc, over) =
        budget::with(budget::allowance(limits.max_samples), || serde_path_to_error::deserialize::<_, Doc>(&mut de));
    if over {
        return Err(ImportError::new(
            super::ImportErrorKind::TooLarge,
            "frames",
            format!(
                "the document has more frames and positions than {} samples allow (--max-upload-samples); split the \
                 session",
                limits.max_samples
            ),
        ));
    }
    let doc: Doc = doc.map_err(|e| {
        let path = e.path().to_string();
        let e = e.into_inner();
        // Text that is not JSON has no path yet: name where it breaks. A
        // value of the wrong type or an unknown key is named by its path.
        let field = if e.is_syntax() || e.is_eof() {
            format!("line {}, column {}", e.line(), e.column())
        } else if path == "." || path.is_empty() {
            "body".to_string()
        } else {
            path
        };
        ImportError::malformed(field, e.to_string())
    })?;
    de.end().map_err(|e| ImportError::malformed("body", e.to_string()))?;
    if let Some(r) = doc.frame_rate_hz
        && !(r.is_finite() && r > 0.0)
    {
        return Err(ImportError::unusable("frame_rate_hz", format!("frame rate {r} must be a positive number")));
    }
    match doc.kind.as_str() {
        "markers" => {
            let tool = require_tool(tool)?;
            limits.check_samples(doc.frames.len(), tool.markers.len())?;
            markers(doc, tool)
        }
        "poses" => {
            limits.check_samples(doc.frames.len(), POSE_SAMPLES)?;
            poses(doc)
        }
        other => Err(ImportError::unusable("kind", format!("kind {other:?} must be \"markers\" or \"poses\""))),
    }
}

/// A markers document.
fn markers(doc: Doc, tool: &Tool) -> Result<ParsedSession, ImportError> {
    let ids = doc.markers.ok_or_else(|| ImportError::unusable("markers", "a markers document needs \"markers\""))?;
    let mut columns = Vec::with_capacity(ids.len());
    let mut used = vec![false; tool.markers.len()];
    for (k, id) in ids.iter().enumerate() {
        let index = tool.index_of(id).ok_or_else(|| {
            ImportError::unusable(
                format!("markers[{k}]"),
                format!("marker id {id:?} is not a marker of tool {:?}", tool.name),
            )
        })?;
        if std::mem::replace(&mut used[index], true) {
            return Err(ImportError::unusable(format!("markers[{k}]"), format!("marker id {id:?} appears twice")));
        }
        columns.push(index);
    }
    let n = tool.markers.len();
    let mut frames = MarkerGrid::with_capacity(n, doc.frames.len());
    let mut buf: Vec<Option<Vec3>> = vec![None; n];
    let mut order = FrameOrder::new();
    for (j, frame) in doc.frames.into_iter().enumerate() {
        order.next(None, frame.t, At::Json(j))?;
        let positions = frame.positions.ok_or_else(|| {
            ImportError::unusable(format!("frames[{j}].positions"), "a markers frame needs \"positions\"")
        })?;
        if positions.len() != columns.len() {
            return Err(ImportError::unusable(
                format!("frames[{j}].positions"),
                format!("{} positions for {} markers", positions.len(), columns.len()),
            ));
        }
        buf.fill(None);
        for (i, p) in positions.into_iter().enumerate() {
            if let Some(p) = p {
                let [x, y, z] = p[..] else {
                    return Err(ImportError::unusable(
                        format!("frames[{j}].positions[{i}]"),
                        format!("a position needs 3 coordinates, got {}", p.len()),
                    ));
                };
                buf[columns[i]] = Some(Vec3::new(x, y, z));
            }
        }
        frames.push(frame.t, buf.iter().copied());
    }
    check_usable(&frames)?;
    Ok(ParsedSession::Markers {
        tracker_rms_mm: Vec::new(),
        frame_rate_hz: doc.frame_rate_hz,
        frames,
        marker_ids: tool.markers.iter().map(|m| m.id.clone()).collect(),
        ignored_labels: Vec::new(),
    })
}

/// A poses document.
fn poses(doc: Doc) -> Result<ParsedSession, ImportError> {
    let mut frames =
        PoseFrames { times: Vec::with_capacity(doc.frames.len()), poses: Vec::with_capacity(doc.frames.len()) };
    let mut last_rows = Vec::with_capacity(doc.frames.len());
    let mut order = FrameOrder::new();
    for (j, frame) in doc.frames.into_iter().enumerate() {
        order.next(None, frame.t, At::Json(j))?;
        let field = format!("frames[{j}].matrix");
        let rows = frame.matrix.ok_or_else(|| ImportError::unusable(&field, "a poses frame needs \"matrix\""))?;
        if rows.len() != 4 || rows.iter().any(|r| r.len() != 4) {
            return Err(ImportError::unusable(field, "the matrix must be 4 rows of 4 numbers"));
        }
        let mut m = [0.0; 16];
        for (k, v) in rows.iter().flatten().enumerate() {
            m[k] = *v;
        }
        let pose = pose_from_row_major(&m).map_err(|why| ImportError::unusable(field, why))?;
        frames.times.push(frame.t);
        frames.poses.push(pose);
        last_rows.push([m[12], m[13], m[14], m[15]]);
    }
    if frames.poses.is_empty() {
        return Err(ImportError::unusable("frames", "no usable frame: the document has no pose"));
    }
    Ok(ParsedSession::Poses { frame_rate_hz: doc.frame_rate_hz, frames, last_rows, tracker_rms_mm: Vec::new() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::ImportErrorKind;
    use crate::import::test_support::tool;

    fn markers_doc(frames: &str) -> String {
        format!(r#"{{"kind": "markers", "frame_rate_hz": 30, "markers": ["C", "A"], "frames": [{frames}]}}"#)
    }

    fn err(body: &str) -> (ImportErrorKind, String) {
        let e = parse(body.as_bytes(), Some(&tool(&["A", "B", "C"]))).unwrap_err();
        (e.kind, e.field)
    }

    #[test]
    fn markers_happy_path() {
        let body = markers_doc(
            r#"{"t": 0.0, "positions": [[1, 2, 3], null]}, {"t": 0.1, "positions": [null, [0.1, 0.2, 0.30000000000000004]]}"#,
        );
        let ParsedSession::Markers { frame_rate_hz, frames, marker_ids, .. } =
            parse(body.as_bytes(), Some(&tool(&["A", "B", "C"]))).unwrap()
        else {
            panic!()
        };
        let frames = frames.to_frames();
        assert_eq!(frame_rate_hz, Some(30.0));
        assert_eq!(marker_ids, ["A", "B", "C"]);
        assert_eq!(frames.times, [0.0, 0.1]);
        assert_eq!(frames.frame(0).1, [false, false, true]);
        assert_eq!(frames.frame(0).0[2], Vec3::new(1.0, 2.0, 3.0));
        assert_eq!(frames.frame(1).0[0], Vec3::new(0.1, 0.2, 0.30000000000000004));
    }

    #[test]
    fn poses_happy_path() {
        let body = r#"{"kind": "poses", "frames": [{"t": 1.5, "matrix": [[1,0,0,-805.285123456789],[0,1,0,2],[0,0,1,3],[0,0,0,1]]}]}"#;
        let ParsedSession::Poses { frame_rate_hz, frames, .. } = parse(body.as_bytes(), None).unwrap() else {
            panic!()
        };
        assert_eq!(frame_rate_hz, None);
        assert_eq!(frames.times, [1.5]);
        assert_eq!(frames.poses[0].translation, Vec3::new(-805.285123456789, 2.0, 3.0));
    }

    #[test]
    fn errors_name_the_path() {
        let u = ImportErrorKind::Unusable;
        assert_eq!(err(&markers_doc(r#"{"t": 0, "positions": [[1, 2], null]}"#)), (u, "frames[0].positions[0]".into()));
        assert_eq!(err(&markers_doc(r#"{"t": 0, "positions": [null]}"#)), (u, "frames[0].positions".into()));
        assert_eq!(err(&markers_doc(r#"{"t": 0, "positions": [null, null]}"#)), (u, "frames".into()));
        assert_eq!(err(r#"{"kind": "markers", "markers": ["Q"], "frames": []}"#), (u, "markers[0]".into()));
        assert_eq!(err(r#"{"kind": "markers", "markers": ["A", "A"], "frames": []}"#), (u, "markers[1]".into()));
        assert_eq!(err(r#"{"kind": "poses", "frame_rate_hz": -1, "frames": []}"#), (u, "frame_rate_hz".into()));
        assert_eq!(err(r#"{"kind": "poses", "frames": []}"#), (u, "frames".into()));
        assert_eq!(err(r#"{"kind": "other", "frames": []}"#), (u, "kind".into()));
        assert_eq!(
            err(r#"{"kind": "poses", "frames": [{"t": 0, "matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0]]}]}"#),
            (u, "frames[0].matrix".into())
        );
        assert_eq!(
            err(r#"{"kind": "poses", "frames": [{"t": 0, "matrix": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#),
            (u, "frames[0].matrix".into())
        );
        let (k, f) = err(&markers_doc(r#"{"t": 0, "positions": [[1, 2, "x"], null]}"#));
        assert_eq!((k, f.as_str()), (ImportErrorKind::Malformed, "frames[0].positions[0][2]"));
        let (k, f) = err(&markers_doc(r#"{"t": 0, "positions": [null, null]}, {"t": "x", "positions": [null, null]}"#));
        assert_eq!((k, f.as_str()), (ImportErrorKind::Malformed, "frames[1].t"));
        let (k, f) = err(r#"{"kind": "poses", "frame_rate": 100, "frames": []}"#);
        assert_eq!((k, f.as_str()), (ImportErrorKind::Malformed, "frame_rate"));
        let (k, f) = err(&markers_doc(r#"{"t": 0, "positions": [null, null], "seen": 1}"#));
        assert_eq!((k, f.as_str()), (ImportErrorKind::Malformed, "frames[0].seen"));
        let ok = markers_doc(r#"{"t": 0, "positions": [[1, 2, 3], null]}"#);
        assert!(parse(format!("\u{feff}{ok}").as_bytes(), Some(&tool(&["A", "B", "C"]))).is_ok());
        assert_eq!(err(&format!("{ok} x")).0, ImportErrorKind::Malformed);
        let frame = r#"{"t": 0.5, "positions": [[1, 2, 3], null]}"#;
        assert_eq!(err(&markers_doc(&format!("{frame}, {frame}"))), (u, "frames[1].t".into()));
        let later = r#"{"t": 0.4, "positions": [[1, 2, 3], null]}"#;
        assert_eq!(err(&markers_doc(&format!("{frame}, {later}"))), (u, "frames[1].t".into()));
        // The document stops parsing once its frames and positions exceed the cap.
        let many: Vec<String> = (0..100).map(|j| format!(r#"{{"t": {j}, "positions": [null, null]}}"#)).collect();
        let e = parse_with(
            markers_doc(&many.join(",")).as_bytes(),
            Some(&tool(&["A", "B", "C"])),
            &Limits { max_samples: 30 },
        )
        .unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::TooLarge, "frames"));
        assert!(e.message.contains("more frames and positions"), "{}", e.message);
        assert_eq!(err(&markers_doc(r#"{"t": NaN, "positions": [null, null]}"#)).0, ImportErrorKind::Malformed);
        assert_eq!(err("").0, ImportErrorKind::Malformed);
        let e = parse(markers_doc("").as_bytes(), None).unwrap_err();
        assert_eq!((e.kind, e.field.as_str()), (u, "tool"));
    }
}
