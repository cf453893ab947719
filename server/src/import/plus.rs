//! `plus`: PLUS toolkit sequence files (`.mha`, `.mhd`, `.nrrd`), read as the
//! pose session of one tracked transform.
//!
//! # The format
//!
//! PLUS records a tracked acquisition as an image sequence whose text header
//! carries, frame by frame, the transforms its trackers reported. The source
//! is the PLUS toolkit's documentation of its sequence file ("Sequence file",
//! PlusLib documentation); the shared recordings, their provenance and what
//! they hold are in `testdata/plus-sequences/SOURCE.md`. Two flavours:
//!
//! * **MetaIO** (`.mha`: header and pixels in one file; `.mhd`: the header
//!   alone): text lines `Key = Value`. `ElementDataFile` is the last field:
//!   whatever follows its line (an `.mha`'s pixels, possibly none) belongs to
//!   the image and is not read. A header without it ends with the body.
//! * **NRRD** (`.nrrd`): the magic line `NRRD000x`, then `# comment` lines,
//!   NRRD fields `key: value` and key/value pairs `key:=value` (where PLUS
//!   puts its own fields), up to a blank line. The image data after that line
//!   (gzip-encoded in the shared file) is skipped: never decompressed, copied
//!   or decoded. A header without the blank line (a detached `.nhdr`) ends
//!   with the body.
//!
//! The flavour is taken from the content: NRRD when the first line starts
//! with `NRRD`, MetaIO when it is a `Key = Value` line, otherwise 400 naming
//! line 1. Lines end in LF or CRLF; keys and values are trimmed (PLUS leaves
//! trailing spaces); blank MetaIO lines are skipped.
//!
//! Per-frame fields are `Seq_Frame<index>_<field>`, the index decimal (PLUS
//! writes `%04d`, the first frame 0), in any order:
//!
//! * `<Name>Transform`: 16 numbers, the row-major homogeneous 4×4
//!   (`r11 r12 r13 tx … 0 0 0 1`) mapping the `Name` frame's source into its
//!   target, in mm; `StylusToTracker` maps stylus to tracker coordinates;
//! * `<Name>TransformStatus`: `OK` or `INVALID` (missing: `OK`);
//! * `Timestamp`: seconds (PLUS's filtered time stamp).
//!
//! Other fields (`FrameNumber`, `UnfilteredTimestamp`, `ImageStatus`, image
//! geometry, the frame count in `DimSize`/`sizes`) are not read, nor are the
//! values of transforms the upload did not ask for.
//!
//! # Decisions
//!
//! * **Which transform.** `options.transform` names it as in the file, with or
//!   without the `Transform` suffix (`StylusToTracker`,
//!   `StylusToTrackerTransform`), or by its source frame alone (`Stylus`) when
//!   exactly one transform of the file starts `StylusTo`. Missing, unknown or
//!   ambiguous → 422 naming `transform` and listing the transforms found.
//! * **Relative poses.** `options.relative_to` names a second transform the
//!   same ways (`Reference`, `ReferenceToTracker`,
//!   `ReferenceToTrackerTransform`; a bare `Reference` means the one into the
//!   transform's own target, `ReferenceToTracker`). The pose is then
//!   `inv(ReferenceToTracker) · StylusToTracker`, the stylus in reference
//!   coordinates, with the **exact inverse of the recorded 4×4** (a general
//!   inverse, not the transpose of its rotation block: with rotations
//!   orthonormal only to 5·10⁻⁴, `Rᵀ` would misplace a point 400 mm from the
//!   reference's origin by up to 0.2 mm; in EightLandmarkPoints it misses the
//!   stylus by up to 0.09 mm). Unknown, ambiguous, the transform itself, or a
//!   transform into another target frame → 422 naming `relative_to` and
//!   listing the names found.
//! * **Frames.** Frames are taken in the order of their index, whatever the
//!   order of the lines. Indices need not be contiguous or start at 0: a
//!   missing index is simply no frame (a hand-trimmed file loses nothing by
//!   it, and the time rule below still orders what is there). Every frame the
//!   file mentions (by a time stamp or a field of the transforms asked for)
//!   needs a time stamp; a frame whose status is `INVALID` in the transform
//!   or in `relative_to` is not seen and left out of the session (its matrix
//!   is parsed but need not be finite or a rotation). No frame left → 422
//!   naming `frames`, saying so. A status other than `OK`/`INVALID`, a key
//!   given twice, a matrix without 16 numbers → 422 naming the key.
//! * **Rotations.** Real recordings are orthonormal only approximately: max
//!   |RᵀR − I| is 5.1·10⁻⁴ in EightLandmarkPoints, 4.3·10⁻⁴ in WaterTank,
//!   2.5·10⁻⁶ in NwirePhantom (and 6.9·10⁻⁴ for EightLandmarkPoints' stylus
//!   relative to its reference). The 3×3 block of every seen matrix, and of
//!   every relative product, must be a proper rotation within
//!   [`ROTATION_TOLERANCE`] = 10⁻³ (max entry of |RᵀR − I| and |det R − 1|),
//!   else 422 naming the frame key. Why 10⁻³: it leaves 1.5–2× margin over
//!   the worst real file; it is the tolerance of the pivot calibration
//!   (`trackerr_core::pivot::ROTATION_TOLERANCE`), so every accepted session
//!   is one the calibration accepts; and a block with |RᵀR − I| = ε scales or
//!   shears by at most ≈ ε/2, i.e. 0.1 mm for a point 200 mm from the tool
//!   origin at ε = 10⁻³ — the localisation noise of optical trackers — and
//!   0.05 mm at the worst real value. Anything beyond is not a tracker's
//!   rounding but a wrong matrix. The last row must be `0 0 0 1` within
//!   [`LAST_ROW_TOLERANCE`](super::csv_poses::LAST_ROW_TOLERANCE) (the real
//!   files' are exact, `-0 0 -0 1`).
//! * **As recorded.** The [`Rigid`]'s rotation and translation are the
//!   recorded numbers (for `relative_to`, those of the computed product) and
//!   `last_rows` the recorded (computed) last row: nothing is orthonormalised
//!   here, so a stored session keeps the tracker's 16 values.
//! * **Times.** `Timestamp` of every frame, seen or not, must be finite and
//!   strictly increase in index order ([`FrameOrder`](super::order::FrameOrder);
//!   422 naming the `Seq_Frame…_Timestamp` key). The format has no frame-rate
//!   field, so `frame_rate_hz` is `None`.
//! * **Errors.** Text where a number is expected, a header line of neither
//!   flavour, a malformed frame key (`Seq_Frame` not followed by digits and
//!   `_`), a header line that is not UTF-8 → 400 naming the 1-based line
//!   (`line 17`). NaN or infinite numbers → 422 naming the key.
//! * **Memory.** The header is read in place, twice (the transforms' names,
//!   then the frames asked for); nothing is copied but the parsed numbers of
//!   the frames the file mentions, checked with [`Limits::check_samples`]
//!   (a frame counting [`POSE_SAMPLES`]; every frame mentioned counts, seen
//!   or not) before each new frame; the session's vectors are sized from
//!   those frames. No count field (`DimSize`, `sizes`) is trusted or read.
//!
//! # Where an exact rotation is needed
//!
//! The session keeps the recorded, approximately orthonormal matrices.
//! `simulate_calibration`, which takes a session's poses as ground truth
//! (placing the tool's markers and normals with them), uses each one's
//! nearest rotation in the Frobenius norm,
//! `trackerr_core::registration::nearest_rotation` (the polar factor
//! `U diag(1, 1, det(U Vᵀ)) Vᵀ` of `R = U Σ Vᵀ`; the translation as
//! recorded). Everything else uses the recorded matrices, as PLUS and
//! scikit-surgery do, and so inherits an error of at most about the
//! tolerance: pivot calibration (its least-squares tip is exact for them;
//! its tip covariance and condition number assume `R_iᵀR_i = I`, off by
//! ≈ ε relative), the pose session's statistics (markers placed with a
//! sheared `R`, ≤ ε/2·|p|), and any later `Rigid::inverse` (`Rᵀ`, ≈ ε·|x|).

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::Matrix4;
use trackerr_core::frames::PoseFrames;
use trackerr_core::geometry::Rigid;

use super::csv_poses::pose_from_row_major_within;
use super::order::{At, FrameOrder};
use super::{ImportError, Limits, Options, POSE_SAMPLES, ParsedSession, listing};

/// How far a rotation block may be from a proper rotation (max entry of
/// `RᵀR − I` and `|det R − 1|`): about twice the worst real recording, and the pivot
/// calibration's own tolerance (module docs, "Rotations").
pub const ROTATION_TOLERANCE: f64 = 1e-3;

// Whatever this importer accepts, the pivot calibration accepts.
const _: () = assert!(ROTATION_TOLERANCE <= trackerr_core::pivot::ROTATION_TOLERANCE);

/// Longest frame index, in digits (PLUS writes 4; 12 is far beyond any
/// recording and keeps the index in a `u64`).
const MAX_INDEX_DIGITS: usize = 12;

/// Parses a PLUS sequence file into the pose session of `options.transform`
/// (relative to `options.relative_to` if given) within `limits` (module docs).
pub fn parse_with(bytes: &[u8], options: &Options, limits: &Limits) -> Result<ParsedSession, ImportError> {
    let mut names = BTreeSet::new();
    for field in Fields::new(bytes)? {
        let field = field?;
        if let Some((_, _, kind)) = frame_key(&field)?
            && let FrameField::Transform(name) | FrameField::Status(name) = kind
        {
            names.insert(name);
        }
    }
    let transform = resolve(&names, options.transform.as_deref(), "transform", None)?;
    let reference = match options.relative_to.as_deref() {
        None => None,
        Some(wanted) => Some(resolve_reference(&names, wanted, transform)?),
    };
    let frames = collect(bytes, transform, reference, limits)?;
    assemble(&frames, transform, reference)
}

/// The two header flavours.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Flavour {
    /// `Key = Value` lines up to `ElementDataFile`.
    Meta,
    /// `NRRD000x`, fields and key/value pairs up to a blank line.
    Nrrd,
}

/// One header field.
#[derive(Debug, Clone, Copy)]
struct Field<'a> {
    /// 1-based line number.
    line: usize,
    key: &'a str,
    value: &'a str,
}

/// The header fields of a body, in file order, read in place.
struct Fields<'a> {
    rest: &'a [u8],
    /// Number of the next line.
    line: usize,
    flavour: Flavour,
    done: bool,
}

impl<'a> Fields<'a> {
    /// Detects the flavour from the first line.
    fn new(bytes: &'a [u8]) -> Result<Self, ImportError> {
        let mut fields = Fields { rest: bytes, line: 1, flavour: Flavour::Meta, done: false };
        let Some(first) = fields.next_line() else {
            return Err(ImportError::malformed("line 1", "empty body: not a PLUS sequence file"));
        };
        let first = first?;
        let first = first.strip_prefix('\u{feff}').unwrap_or(first).trim();
        if let Some(version) = first.strip_prefix("NRRD") {
            if !(version.len() == 4 && version.starts_with("000") && version.bytes().all(|b| b.is_ascii_digit())) {
                return Err(ImportError::malformed("line 1", format!("{first:?} is not a NRRD magic (NRRD000x)")));
            }
            fields.flavour = Flavour::Nrrd;
        } else if meta_field(first).is_some() {
            // Reread line 1 as the first field.
            fields.rest = bytes;
            fields.line = 1;
        } else {
            return Err(ImportError::malformed(
                "line 1",
                "not a PLUS sequence file: the first line is neither a NRRD magic (NRRD000x) nor a MetaIO \
                 `Key = Value` field",
            ));
        }
        Ok(fields)
    }

    /// The next line without its line end, as text (400 if it is not UTF-8).
    fn next_line(&mut self) -> Option<Result<&'a str, ImportError>> {
        if self.rest.is_empty() {
            return None;
        }
        let (raw, rest) = match self.rest.iter().position(|&b| b == b'\n') {
            Some(k) => (&self.rest[..k], &self.rest[k + 1..]),
            None => (self.rest, &self.rest[self.rest.len()..]),
        };
        self.rest = rest;
        let line = self.line;
        self.line += 1;
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        Some(std::str::from_utf8(raw).map_err(|_| {
            ImportError::malformed(format!("line {line}"), "header line is not text (UTF-8) before the header's end")
        }))
    }
}

impl<'a> Iterator for Fields<'a> {
    type Item = Result<Field<'a>, ImportError>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            let line = self.line;
            let text = match self.next_line()? {
                Ok(text) => text,
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            };
            let trimmed = text.trim();
            let parsed = match self.flavour {
                Flavour::Meta if trimmed.is_empty() => continue,
                Flavour::Meta => meta_field(trimmed),
                Flavour::Nrrd if trimmed.is_empty() => {
                    // The blank line: the data follow, unread.
                    self.done = true;
                    return None;
                }
                Flavour::Nrrd if trimmed.starts_with('#') => continue,
                Flavour::Nrrd => nrrd_field(trimmed),
            };
            let Some((key, value)) = parsed else {
                self.done = true;
                let expected = match self.flavour {
                    Flavour::Meta => "a MetaIO `Key = Value` field",
                    Flavour::Nrrd => "a NRRD `key: value` field, a `key:=value` pair or a `#` comment",
                };
                return Some(Err(ImportError::malformed(format!("line {line}"), format!("expected {expected}"))));
            };
            if self.flavour == Flavour::Meta && key == "ElementDataFile" {
                // The last field: what follows is image data, unread.
                self.done = true;
            }
            return Some(Ok(Field { line, key, value }));
        }
        None
    }
}

/// `Key = Value` (trimmed; the key non-empty and without blanks).
fn meta_field(line: &str) -> Option<(&str, &str)> {
    let (key, value) = line.split_once('=')?;
    let key = key.trim();
    (!key.is_empty() && !key.contains(char::is_whitespace)).then(|| (key, value.trim()))
}

/// `key: value` or `key:=value` (trimmed; the key non-empty).
fn nrrd_field(line: &str) -> Option<(&str, &str)> {
    let (key, value) = line.split_once(':')?;
    let key = key.trim();
    let value = value.strip_prefix('=').unwrap_or(value);
    (!key.is_empty()).then(|| (key, value.trim()))
}

/// What a frame field holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FrameField<'a> {
    /// `Timestamp`.
    Timestamp,
    /// `<Name>Transform`.
    Transform(&'a str),
    /// `<Name>TransformStatus`.
    Status(&'a str),
    /// Anything else (not read).
    Other,
}

/// `Seq_Frame<index>_<field>`: the index, its digits as written, and the
/// field; `None` for other keys; 400 for a malformed frame key.
fn frame_key<'a>(field: &Field<'a>) -> Result<Option<(u64, &'a str, FrameField<'a>)>, ImportError> {
    let Some(rest) = field.key.strip_prefix("Seq_Frame") else { return Ok(None) };
    let digits_len = rest.bytes().take_while(u8::is_ascii_digit).count();
    let (digits, tail) = rest.split_at(digits_len);
    let name = tail.strip_prefix('_').filter(|n| !n.is_empty());
    let (Some(name), 1..=MAX_INDEX_DIGITS) = (name, digits_len) else {
        return Err(ImportError::malformed(
            format!("line {}", field.line),
            format!(
                "frame key {:?} is not Seq_Frame<index>_<field> (index: 1 to {MAX_INDEX_DIGITS} digits)",
                field.key
            ),
        ));
    };
    let index =
        digits.parse::<u64>().map_err(|_| ImportError::malformed(format!("line {}", field.line), "bad index"))?;
    let kind = if name == "Timestamp" {
        FrameField::Timestamp
    } else if let Some(n) = name.strip_suffix("TransformStatus").filter(|n| !n.is_empty()) {
        FrameField::Status(n)
    } else if let Some(n) = name.strip_suffix("Transform").filter(|n| !n.is_empty()) {
        FrameField::Transform(n)
    } else {
        FrameField::Other
    };
    Ok(Some((index, digits, kind)))
}

/// `Source` and `Target` of a PLUS transform name `SourceToTarget`: split at
/// the one `To` that follows a character and precedes a capital
/// (`ToolToTracker` → `Tool`, `Tracker`); `None` if there is no such `To` or
/// more than one.
fn split_name(name: &str) -> Option<(&str, &str)> {
    let bytes = name.as_bytes();
    let mut splits =
        (1..bytes.len().saturating_sub(2)).filter(|&i| &bytes[i..i + 2] == b"To" && bytes[i + 2].is_ascii_uppercase());
    let i = splits.next()?;
    if splits.next().is_some() {
        return None;
    }
    Some((&name[..i], &name[i + 2..]))
}

/// The file's transform that `wanted` names (module docs, "Which transform"),
/// looking for `<wanted>To<target>` when `target` is given and for a unique
/// `<wanted>To…` otherwise; 422 naming `option` and listing names.
fn resolve<'a>(
    names: &BTreeSet<&'a str>,
    wanted: Option<&str>,
    option: &str,
    target: Option<&str>,
) -> Result<&'a str, ImportError> {
    let found = || listing(names.iter().copied());
    let Some(wanted) = wanted.map(str::trim) else {
        return Err(ImportError::unusable(
            option,
            format!("{option} required: name the transform to import; transforms found: {}", found()),
        ));
    };
    let stem = wanted.strip_suffix("Transform").unwrap_or(wanted);
    for candidate in [wanted, stem] {
        if let Some(name) = names.get(candidate) {
            return Ok(name);
        }
    }
    let matching: Vec<&'a str> = names
        .iter()
        .copied()
        .filter(|n| split_name(n).is_some_and(|(from, to)| from == stem && target.is_none_or(|t| t == to)))
        .collect();
    match matching.as_slice() {
        [one] => Ok(one),
        [] => Err(ImportError::unusable(
            option,
            format!("{option} {wanted:?} is not a transform of the file; transforms found: {}", found()),
        )),
        many => Err(ImportError::unusable(
            option,
            format!("{option} {wanted:?} is ambiguous: it could be {}", listing(many.iter().copied())),
        )),
    }
}

/// The transform `relative_to` names: into the same target frame as
/// `transform`, not `transform` itself.
fn resolve_reference<'a>(names: &BTreeSet<&'a str>, wanted: &str, transform: &str) -> Result<&'a str, ImportError> {
    let target = split_name(transform).map(|(_, to)| to);
    let reference = resolve(names, Some(wanted), "relative_to", target)?;
    if reference == transform {
        return Err(ImportError::unusable(
            "relative_to",
            format!(
                "relative_to {wanted:?} is the transform itself; transforms found: {}",
                listing(names.iter().copied())
            ),
        ));
    }
    if let (Some(ours), Some((_, theirs))) = (target, split_name(reference))
        && ours != theirs
    {
        return Err(ImportError::unusable(
            "relative_to",
            format!(
                "relative_to {reference} maps into {theirs:?} but transform {transform} into {ours:?}: \
                 inv({reference}) · {transform} needs both in one frame; transforms found: {}",
                listing(names.iter().copied())
            ),
        ));
    }
    Ok(reference)
}

/// A value and the line it came from.
type Slot<T> = Option<(T, usize)>;

/// What the file says about one frame.
#[derive(Debug, Default)]
struct Frame<'a> {
    /// The index as written (for keys in errors).
    digits: &'a str,
    time: Slot<f64>,
    matrix: Slot<[f64; 16]>,
    status: Slot<bool>,
    reference: Slot<[f64; 16]>,
    reference_status: Slot<bool>,
}

/// Second pass: the frames' time stamps and the fields of `transform` and
/// `reference`, by index.
fn collect<'a>(
    bytes: &'a [u8],
    transform: &str,
    reference: Option<&str>,
    limits: &Limits,
) -> Result<BTreeMap<u64, Frame<'a>>, ImportError> {
    let mut frames: BTreeMap<u64, Frame<'a>> = BTreeMap::new();
    for field in Fields::new(bytes)? {
        let field = field?;
        let Some((index, digits, kind)) = frame_key(&field)? else { continue };
        let ours = |name: &str| name == transform;
        let theirs = |name: &str| reference == Some(name);
        let relevant = match kind {
            FrameField::Timestamp => true,
            FrameField::Transform(n) | FrameField::Status(n) => ours(n) || theirs(n),
            FrameField::Other => false,
        };
        if !relevant {
            continue;
        }
        if !frames.contains_key(&index) {
            limits.check_samples(frames.len() + 1, POSE_SAMPLES)?;
        }
        let frame = frames.entry(index).or_insert_with(|| Frame { digits, ..Frame::default() });
        match kind {
            FrameField::Timestamp => set(&mut frame.time, number(&field)?, &field)?,
            FrameField::Transform(n) if ours(n) => set(&mut frame.matrix, matrix(&field)?, &field)?,
            FrameField::Transform(_) => set(&mut frame.reference, matrix(&field)?, &field)?,
            FrameField::Status(n) if ours(n) => set(&mut frame.status, status(&field)?, &field)?,
            FrameField::Status(_) => set(&mut frame.reference_status, status(&field)?, &field)?,
            FrameField::Other => {}
        }
    }
    Ok(frames)
}

/// Stores a field's value; a key given twice → 422 naming it.
fn set<T>(slot: &mut Slot<T>, value: T, field: &Field<'_>) -> Result<(), ImportError> {
    if let Some((_, first)) = slot {
        return Err(ImportError::unusable(
            field.key,
            format!("given twice (lines {first} and {}): one value per frame", field.line),
        ));
    }
    *slot = Some((value, field.line));
    Ok(())
}

/// A number (any `f64`, finiteness is checked later); 400 naming the line.
fn parse_number(token: &str, field: &Field<'_>) -> Result<f64, ImportError> {
    token.parse::<f64>().map_err(|_| {
        ImportError::malformed(format!("line {}", field.line), format!("{}: {token:?} is not a number", field.key))
    })
}

/// A field holding one number.
fn number(field: &Field<'_>) -> Result<f64, ImportError> {
    parse_number(field.value, field)
}

/// A field holding 16 numbers.
fn matrix(field: &Field<'_>) -> Result<[f64; 16], ImportError> {
    let mut m = [0.0; 16];
    let mut count = 0;
    for token in field.value.split_ascii_whitespace() {
        let v = parse_number(token, field)?;
        if let Some(slot) = m.get_mut(count) {
            *slot = v;
        }
        count += 1;
    }
    if count != 16 {
        return Err(ImportError::unusable(
            field.key,
            format!("{count} numbers: a transform is 16 numbers, a row-major 4×4 matrix"),
        ));
    }
    Ok(m)
}

/// A transform status: `OK` (seen) or `INVALID` (not seen).
fn status(field: &Field<'_>) -> Result<bool, ImportError> {
    match field.value {
        "OK" => Ok(true),
        "INVALID" => Ok(false),
        other => Err(ImportError::unusable(field.key, format!("status {other:?}: expected OK or INVALID"))),
    }
}

/// The session of the collected frames (module docs, "Frames", "Rotations",
/// "Times").
fn assemble(
    frames: &BTreeMap<u64, Frame<'_>>,
    transform: &str,
    reference: Option<&str>,
) -> Result<ParsedSession, ImportError> {
    let mut poses = PoseFrames { times: Vec::with_capacity(frames.len()), poses: Vec::with_capacity(frames.len()) };
    let mut last_rows = Vec::with_capacity(frames.len());
    let mut order = FrameOrder::new();
    for frame in frames.values() {
        let key = |field: &str| format!("Seq_Frame{}_{field}", frame.digits);
        let time_key = key("Timestamp");
        let Some((t, line)) = frame.time else {
            return Err(ImportError::unusable(time_key, "missing: every frame needs a time stamp"));
        };
        if !t.is_finite() {
            return Err(ImportError::unusable(time_key, format!("time {t} is not finite")));
        }
        order.next(None, t, At::Row(line)).map_err(|e| ImportError { field: time_key, ..e })?;
        let seen = |status: Slot<bool>| status.is_none_or(|(ok, _)| ok);
        if !seen(frame.status) || (reference.is_some() && !seen(frame.reference_status)) {
            continue;
        }
        let matrix_key = key(&format!("{transform}Transform"));
        let (m, pose) = recorded(frame.matrix, &matrix_key)?;
        let (m, pose) = match reference {
            None => (m, pose),
            Some(reference) => {
                let reference_key = key(&format!("{reference}Transform"));
                let (r, _) = recorded(frame.reference, &reference_key)?;
                let relative = relative(&r, &m)
                    .ok_or_else(|| ImportError::unusable(reference_key.as_str(), "the matrix is not invertible"))?;
                if !relative.iter().all(|v| v.is_finite()) {
                    return Err(ImportError::unusable(
                        matrix_key,
                        format!("inv({reference}) · {transform} is not finite"),
                    ));
                }
                let pose = pose_from_row_major_within(&relative, ROTATION_TOLERANCE).map_err(|why| {
                    let why = format!("relative to {reference}, inv({reference}) · {transform}: {why}");
                    ImportError::unusable(matrix_key.as_str(), why)
                })?;
                (relative, pose)
            }
        };
        poses.times.push(t);
        poses.poses.push(pose);
        last_rows.push([m[12], m[13], m[14], m[15]]);
    }
    if poses.poses.is_empty() {
        let which = match reference {
            None => format!("{transform} is INVALID in every one"),
            Some(r) => format!("{transform} or {r} is INVALID in every one"),
        };
        return Err(ImportError::unusable("frames", format!("no usable frame: of {} frames, {which}", frames.len())));
    }
    Ok(ParsedSession::Poses { frame_rate_hz: None, frames: poses, last_rows, tracker_rms_mm: Vec::new() })
}

/// A seen frame's recorded matrix and its pose, checked: present, finite,
/// last row `0 0 0 1`, rotation block within [`ROTATION_TOLERANCE`]; 422
/// naming `key`.
fn recorded(matrix: Slot<[f64; 16]>, key: &str) -> Result<([f64; 16], Rigid), ImportError> {
    let Some((m, _)) = matrix else {
        return Err(ImportError::unusable(key, "missing in a frame whose status is OK"));
    };
    if !m.iter().all(|v| v.is_finite()) {
        return Err(ImportError::unusable(key, "a number is not finite"));
    }
    let pose = pose_from_row_major_within(&m, ROTATION_TOLERANCE).map_err(|why| ImportError::unusable(key, why))?;
    Ok((m, pose))
}

/// `inv(reference) · matrix`, row-major, with the general inverse of the
/// recorded 4×4 (`None` if singular).
fn relative(reference: &[f64; 16], matrix: &[f64; 16]) -> Option<[f64; 16]> {
    let inverse = Matrix4::from_row_slice(reference).try_inverse()?;
    let product = inverse * Matrix4::from_row_slice(matrix);
    let mut out = [0.0; 16];
    for (k, v) in out.iter_mut().enumerate() {
        *v = product[(k / 4, k % 4)];
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::ImportErrorKind;
    use proptest::prelude::*;
    use trackerr_core::geometry::{Mat3, Vec3, is_rotation};

    const SYNTHETIC: &[u8] = include_bytes!("../../../testdata/plus-sequences/SyntheticTrackerBuffer20.igs.mha");

    fn options(transform: &str, relative_to: Option<&str>) -> Options {
        Options { transform: Some(transform.into()), relative_to: relative_to.map(Into::into), ..Options::default() }
    }

    fn parse(body: &[u8], transform: &str, relative_to: Option<&str>) -> Result<ParsedSession, ImportError> {
        parse_with(body, &options(transform, relative_to), &Limits::default())
    }

    fn poses(s: ParsedSession) -> (PoseFrames, Vec<[f64; 4]>) {
        match s {
            ParsedSession::Poses { frame_rate_hz, frames, last_rows, tracker_rms_mm } => {
                assert_eq!(frame_rate_hz, None);
                assert!(tracker_rms_mm.is_empty());
                (frames, last_rows)
            }
            other => panic!("not poses: {other:?}"),
        }
    }

    fn err(body: &str, transform: &str, relative_to: Option<&str>) -> ImportError {
        parse(body.as_bytes(), transform, relative_to).unwrap_err()
    }

    fn kind_field(e: &ImportError) -> (u16, &str) {
        (e.status(), e.field.as_str())
    }

    /// A MetaIO header around `frames` (one field per line).
    fn mha(frames: &str) -> String {
        format!("ObjectType = Image\nNDims = 3\nDimSize = 1 1 3\n{frames}ElementDataFile = LOCAL\n")
    }

    const I: &str = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1";

    /// CRLF, trailing spaces, keys shuffled across frames, a missing status,
    /// an INVALID frame, and pixel bytes (not UTF-8, with frame-like text)
    /// after ElementDataFile.
    #[test]
    fn mha_with_crlf_shuffled_keys_missing_status_and_invalid_frames() {
        let body = "ObjectType = Image\r\nNDims = 3\r\n\r\n\
            Seq_Frame0002_Timestamp = 2.5  \r\n\
            Seq_Frame0000_ToolToTrackerTransform = 1 0 0 10  0 1 0 20  0 0 1 30  -0 0 -0 1 \r\n\
            Seq_Frame0001_ToolToTrackerTransformStatus = INVALID \r\n\
            Seq_Frame0002_ToolToTrackerTransform = 0.36 0.48 -0.8 10  -0.8 0.6 0 20  0.48 0.64 0.6 33  0 0 0 1\r\n\
            Seq_Frame0000_Timestamp = 1.0\r\n\
            Seq_Frame0001_ToolToTrackerTransform = 7 7 7 7 7 7 7 7 7 7 7 7 7 7 7 7\r\n\
            Seq_Frame0002_ToolToTrackerTransformStatus = OK\r\n\
            Seq_Frame0001_Timestamp = 1.5\r\n\
            Seq_Frame0000_FrameNumber = x\r\n\
            ElementDataFile = LOCAL\r\n";
        let mut bytes = body.as_bytes().to_vec();
        bytes.extend_from_slice(&[0xff, 0xfe, 0, b'\n']);
        bytes.extend_from_slice(b"Seq_Frame0009_Timestamp = nope\n\x00\x01");
        let (frames, last_rows) = poses(parse(&bytes, "ToolToTracker", None).unwrap());
        assert_eq!(frames.times, [1.0, 2.5]);
        assert_eq!(frames.poses[0].translation, Vec3::new(10.0, 20.0, 30.0));
        assert_eq!(frames.poses[0].rotation, Mat3::identity());
        assert_eq!(frames.poses[1].rotation, Mat3::new(0.36, 0.48, -0.8, -0.8, 0.6, 0.0, 0.48, 0.64, 0.6));
        assert_eq!(frames.poses[1].translation, Vec3::new(10.0, 20.0, 33.0));
        assert_eq!(last_rows, [[-0.0, 0.0, -0.0, 1.0], [0.0, 0.0, 0.0, 1.0]]);
        assert!(last_rows[0][0].is_sign_negative(), "the last row is kept as recorded");
    }

    #[test]
    fn nrrd_with_comments_fields_pairs_and_gzip_data() {
        let mut bytes = b"NRRD0004\r\n# a comment\r\ndimension: 3\r\nencoding: gz\r\nsizes: 2 2 2\r\n\
            ultrasound image orientation:=MFA\r\n\
            Seq_Frame0001_StylusToTrackerTransform:=1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1 \r\n\
            Seq_Frame0000_StylusToTrackerTransform:=1 0 0 4 0 1 0 5 0 0 1 6 0 0 0 1\r\n\
            Seq_Frame0000_Timestamp:=345.627957\r\n\
            Seq_Frame0001_Timestamp:=345.7\r\n\
            Seq_Frame0001_StylusToTrackerTransformStatus:=OK\r\n\r\n"
            .to_vec();
        bytes.extend_from_slice(&[0x1f, 0x8b, 0x08, 0, 0, 0, 0, 0, 0, 0xff, b'\n', b'\n', 0x80, 0x81]);
        let (frames, _) = poses(parse(&bytes, "Stylus", None).unwrap());
        assert_eq!(frames.times, [345.627957, 345.7]);
        assert_eq!(frames.poses[0].translation, Vec3::new(4.0, 5.0, 6.0));
        assert_eq!(frames.poses[1].translation, Vec3::new(1.0, 2.0, 3.0));
        // A detached header (no blank line, no data) reads the same.
        let header_only = &bytes[..bytes.len() - 16];
        assert!(header_only.ends_with(b"OK\r\n"), "{:?}", String::from_utf8_lossy(header_only));
        assert_eq!(poses(parse(header_only, "StylusToTracker", None).unwrap()).0, frames);
    }

    #[test]
    fn mhd_header_only_and_missing_element_data_file() {
        let frames = format!("Seq_Frame0000_ToolToTrackerTransform = {I}\nSeq_Frame0000_Timestamp = 0\n");
        let mhd = format!("ObjectType = Image\n{frames}ElementDataFile = seq.raw\n");
        assert_eq!(parse(mhd.as_bytes(), "ToolToTracker", None).unwrap().len(), 1);
        let bare = format!("ObjectType = Image\n{frames}");
        assert_eq!(parse(bare.as_bytes(), "ToolToTracker", None).unwrap().len(), 1);
    }

    #[test]
    fn transform_names_with_or_without_suffix_or_source_alone() {
        let body = mha(&format!(
            "Seq_Frame0000_ToolToTrackerTransform = {I}\nSeq_Frame0000_ToolToReferenceTransform = {I}\n\
             Seq_Frame0000_StylusToTrackerTransform = {I}\nSeq_Frame0000_Timestamp = 0\n"
        ));
        for name in ["StylusToTracker", "StylusToTrackerTransform", "Stylus", " Stylus "] {
            assert_eq!(parse(body.as_bytes(), name, None).unwrap().len(), 1, "{name}");
        }
        // Two transforms start ToolTo: the source alone is ambiguous.
        let e = err(&body, "Tool", None);
        assert_eq!(kind_field(&e), (422, "transform"));
        assert!(e.message.contains("ambiguous") && e.message.contains("\"ToolToReference\""), "{}", e.message);
        // Case matters, as in PLUS.
        assert_eq!(kind_field(&err(&body, "stylustotracker", None)), (422, "transform"));
        assert_eq!(split_name("ToolToTracker"), Some(("Tool", "Tracker")));
        assert_eq!(split_name("TrackerToTool"), Some(("Tracker", "Tool")));
        assert_eq!(split_name("Tracker"), None);
        assert_eq!(split_name("AToBToC"), None);
    }

    /// A reference rotated 90° about z and moved; the stylus relative to it by
    /// hand: inv(Ref) = [Rᵀ | −Rᵀt], Rᵀ = [[0 1 0] [−1 0 0] [0 0 1]], t = (10, 20, 30).
    #[test]
    fn relative_to_reference() {
        let reference = "0 -1 0 10  1 0 0 20  0 0 1 30  0 0 0 1";
        let stylus = "1 0 0 11  0 1 0 22  0 0 1 33  0 0 0 1";
        let body = mha(&format!(
            "Seq_Frame0000_ReferenceToTrackerTransform = {reference}\n\
             Seq_Frame0000_StylusToTrackerTransform = {stylus}\n\
             Seq_Frame0000_Timestamp = 0\n\
             Seq_Frame0001_ReferenceToTrackerTransform = {reference}\n\
             Seq_Frame0001_ReferenceToTrackerTransformStatus = INVALID\n\
             Seq_Frame0001_StylusToTrackerTransform = {stylus}\n\
             Seq_Frame0001_Timestamp = 1\n"
        ));
        for name in ["Reference", "ReferenceToTracker", "ReferenceToTrackerTransform"] {
            let (frames, last_rows) = poses(parse(body.as_bytes(), "StylusToTracker", Some(name)).unwrap());
            // Frame 1 is INVALID in the reference: not seen.
            assert_eq!(frames.times, [0.0], "{name}");
            // Rᵀ·I = Rᵀ; Rᵀ·(11, 22, 33) − Rᵀ·(10, 20, 30) = Rᵀ·(1, 2, 3) = (2, −1, 3).
            assert_eq!(frames.poses[0].rotation, Mat3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0));
            assert_eq!(frames.poses[0].translation, Vec3::new(2.0, -1.0, 3.0));
            assert_eq!(last_rows, [[0.0, 0.0, 0.0, 1.0]]);
        }
        let e = err(&body, "StylusToTracker", Some("Phantom"));
        assert_eq!(kind_field(&e), (422, "relative_to"));
        assert!(e.message.contains("\"ReferenceToTracker\"") && e.message.contains("\"StylusToTracker\""), "{e}");
        let e = err(&body, "StylusToTracker", Some("Stylus"));
        assert_eq!(kind_field(&e), (422, "relative_to"));
        assert!(e.message.contains("itself"), "{e}");
    }

    #[test]
    fn relative_to_needs_one_target_frame() {
        let body = mha(&format!(
            "Seq_Frame0000_ReferenceToCameraTransform = {I}\nSeq_Frame0000_StylusToTrackerTransform = {I}\n\
             Seq_Frame0000_Timestamp = 0\n"
        ));
        let e = err(&body, "StylusToTracker", Some("ReferenceToCamera"));
        assert_eq!(kind_field(&e), (422, "relative_to"));
        assert!(e.message.contains("\"Camera\""), "{e}");
        // The bare name looks for ReferenceToTracker only.
        assert_eq!(kind_field(&err(&body, "StylusToTracker", Some("Reference"))), (422, "relative_to"));
    }

    /// A reference whose rotation block is a rotation scaled by 1 + 3e-4
    /// (within the tolerance): the product is the exact inverse, not Rᵀ.
    #[test]
    fn relative_to_uses_the_exact_inverse() {
        let s = 1.0 + 3e-4;
        let reference = [s, 0.0, 0.0, 300.0, 0.0, s, 0.0, -150.0, 0.0, 0.0, s, 400.0, 0.0, 0.0, 0.0, 1.0];
        let stylus = [0.0, -1.0, 0.0, 400.0, 1.0, 0.0, 0.0, -100.0, 0.0, 0.0, 1.0, 600.0, 0.0, 0.0, 0.0, 1.0];
        let text = |m: &[f64; 16]| m.iter().map(|v| format!("{v:?}")).collect::<Vec<_>>().join(" ");
        let body = mha(&format!(
            "Seq_Frame0000_ReferenceToTrackerTransform = {}\nSeq_Frame0000_StylusToTrackerTransform = {}\n\
             Seq_Frame0000_Timestamp = 0\n",
            text(&reference),
            text(&stylus)
        ));
        let (frames, _) = poses(parse(body.as_bytes(), "StylusToTracker", Some("Reference")).unwrap());
        // inv(Ref) = [I/s | −t/s]: the translation (100, 50, 200)/s.
        let expected = Vec3::new(100.0, 50.0, 200.0) / s;
        assert!((frames.poses[0].translation - expected).abs().max() < 1e-12, "{}", frames.poses[0].translation);
        assert!(
            (frames.poses[0].rotation - pose_from_row_major_within(&stylus, 1.0).unwrap().rotation / s).abs().max()
                < 1e-15
        );
        // The transpose would be off by (s − 1/s) · 229 mm ≈ 0.14 mm.
        let by_transpose = Rigid {
            rotation: pose_from_row_major_within(&reference, 1.0).unwrap().rotation,
            translation: Vec3::new(300.0, -150.0, 400.0),
        }
        .inverse()
        .compose(&Rigid {
            rotation: pose_from_row_major_within(&stylus, 1.0).unwrap().rotation,
            translation: Vec3::new(400.0, -100.0, 600.0),
        });
        assert!((by_transpose.translation - expected).norm() > 0.1);
    }

    #[test]
    fn frame_indices_need_not_be_contiguous() {
        let body = mha(&format!(
            "Seq_Frame0007_ToolToTrackerTransform = {I}\nSeq_Frame0007_Timestamp = 3\n\
             Seq_Frame2_ToolToTrackerTransform = {I}\nSeq_Frame2_Timestamp = 1\n\
             Seq_Frame0004_ToolToTrackerTransform = {I}\nSeq_Frame0004_Timestamp = 2\n"
        ));
        let (frames, _) = poses(parse(body.as_bytes(), "ToolToTracker", None).unwrap());
        assert_eq!(frames.times, [1.0, 2.0, 3.0]);
        // Times follow the indices, not the lines.
        let body = mha(&format!(
            "Seq_Frame0001_ToolToTrackerTransform = {I}\nSeq_Frame0001_Timestamp = 1\n\
             Seq_Frame0005_ToolToTrackerTransform = {I}\nSeq_Frame0005_Timestamp = 0.5\n"
        ));
        let e = err(&body, "ToolToTracker", None);
        assert_eq!(kind_field(&e), (422, "Seq_Frame0005_Timestamp"));
    }

    #[test]
    fn unknown_or_missing_transform_lists_the_names() {
        let body = mha(&format!(
            "Seq_Frame0000_ProbeToTrackerTransform = {I}\nSeq_Frame0000_ReferenceToTrackerTransformStatus = OK\n\
             Seq_Frame0000_Timestamp = 0\n"
        ));
        let e = err(&body, "StylusToTracker", None);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "transform"));
        assert!(e.message.contains("\"ProbeToTracker\", \"ReferenceToTracker\""), "{}", e.message);
        let e = parse_with(body.as_bytes(), &Options::default(), &Limits::default()).unwrap_err();
        assert_eq!(kind_field(&e), (422, "transform"));
        assert!(e.message.contains("required") && e.message.contains("\"ProbeToTracker\""), "{}", e.message);
        let e = err(&mha("Seq_Frame0000_Timestamp = 0\n"), "ToolToTracker", None);
        assert_eq!(kind_field(&e), (422, "transform"));
        assert!(e.message.contains("none"), "{}", e.message);
    }

    #[test]
    fn non_numbers_and_bad_headers_name_the_line() {
        let e = err(
            &mha(&format!("Seq_Frame0000_ToolToTrackerTransform = {I} \nSeq_Frame0000_Timestamp = 1,5\n")),
            "Tool",
            None,
        );
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Malformed, "line 5"));
        assert!(e.message.contains("Seq_Frame0000_Timestamp") && e.message.contains("\"1,5\""), "{}", e.message);
        let e = err(&mha("Seq_Frame0000_ToolToTrackerTransform = 1 0 0 x 0 1 0 0 0 0 1 0 0 0 0 1\n"), "Tool", None);
        assert_eq!(kind_field(&e), (400, "line 4"));
        // Header lines of neither flavour.
        assert_eq!(kind_field(&err("", "Tool", None)), (400, "line 1"));
        assert_eq!(kind_field(&err("frame,time,m00\n", "Tool", None)), (400, "line 1"));
        assert_eq!(kind_field(&err("NRRD5\n", "Tool", None)), (400, "line 1"));
        assert_eq!(kind_field(&err("ObjectType = Image\nNDims 3\n", "Tool", None)), (400, "line 2"));
        assert_eq!(kind_field(&err("NRRD0004\ndimension 3\n", "Tool", None)), (400, "line 2"));
        assert_eq!(kind_field(&err("ObjectType = Image\nSeq_FrameX_Timestamp = 0\n", "Tool", None)), (400, "line 2"));
        assert_eq!(kind_field(&err("ObjectType = Image\nSeq_Frame0001 = 0\n", "Tool", None)), (400, "line 2"));
        let e = parse(b"ObjectType = Image\nNDims = \xff\n", "Tool", None).unwrap_err();
        assert_eq!(kind_field(&e), (400, "line 2"));
    }

    #[test]
    fn non_rotations_name_the_frame_key() {
        let frame =
            |m: &str| mha(&format!("Seq_Frame0003_ToolToTrackerTransform = {m}\nSeq_Frame0003_Timestamp = 0\n"));
        let key = "Seq_Frame0003_ToolToTrackerTransform";
        for bad in [
            "1 0 0 0 0 1 0 0 0 0 2 0 0 0 0 1",      // stretched
            "-1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1",     // a reflection
            "1.0021 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1", // |RᵀR − I| = 4.2e-3
            "1 0 0 0 0 1 0 0 0 0 1 0 0 0 1e-6 1",   // last row
            "1 0 0 0 0 1 0 0 0 0 1 NaN 0 0 0 1",    // not finite
            "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0",        // 15 numbers
            "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 0",    // 17 numbers
        ] {
            let e = err(&frame(bad), "ToolToTracker", None);
            assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, key), "{bad}: {e}");
        }
        // Within the tolerance: |RᵀR − I| = 8.0e-4 passes and is kept as recorded.
        let (frames, _) = poses(parse(frame("1.0004 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1").as_bytes(), "Tool", None).unwrap());
        assert_eq!(frames.poses[0].rotation[(0, 0)], 1.0004);
        // An INVALID frame's matrix is not checked.
        let body = mha(&format!(
            "Seq_Frame0000_ToolToTrackerTransform = {I}\nSeq_Frame0000_Timestamp = 0\n\
             Seq_Frame0001_ToolToTrackerTransform = 0 0 0 nan 0 0 0 0 0 0 0 0 0 0 0 0\n\
             Seq_Frame0001_ToolToTrackerTransformStatus = INVALID\nSeq_Frame0001_Timestamp = 1\n"
        ));
        assert_eq!(parse(body.as_bytes(), "Tool", None).unwrap().len(), 1);
    }

    #[test]
    fn timestamps_must_strictly_increase() {
        let body = |t1: &str| {
            mha(&format!(
                "Seq_Frame0000_ToolToTrackerTransform = {I}\nSeq_Frame0000_Timestamp = 1\n\
                 Seq_Frame0001_ToolToTrackerTransform = {I}\nSeq_Frame0001_Timestamp = {t1}\n"
            ))
        };
        for t1 in ["0.5", "1", "1.0"] {
            let e = err(&body(t1), "ToolToTracker", None);
            assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "Seq_Frame0001_Timestamp"), "{t1}");
            assert!(e.message.contains("strictly increase"), "{}", e.message);
        }
        assert_eq!(kind_field(&err(&body("inf"), "ToolToTracker", None)), (422, "Seq_Frame0001_Timestamp"));
        // INVALID frames are ordered too: their time stamps are the frame's.
        let invalid = body("0.5").replace(
            "Seq_Frame0001_Timestamp",
            "Seq_Frame0001_ToolToTrackerTransformStatus = INVALID\nSeq_Frame0001_Timestamp",
        );
        assert_eq!(kind_field(&err(&invalid, "ToolToTracker", None)), (422, "Seq_Frame0001_Timestamp"));
        let missing = mha(&format!("Seq_Frame0000_ToolToTrackerTransform = {I}\n"));
        assert_eq!(kind_field(&err(&missing, "ToolToTracker", None)), (422, "Seq_Frame0000_Timestamp"));
    }

    #[test]
    fn no_usable_frame() {
        let body = mha(&format!(
            "Seq_Frame0000_StylusToTrackerTransform = {I}\nSeq_Frame0000_StylusToTrackerTransformStatus = INVALID\n\
             Seq_Frame0000_Timestamp = 0\nSeq_Frame0001_StylusToTrackerTransform = {I}\n\
             Seq_Frame0001_StylusToTrackerTransformStatus = INVALID\nSeq_Frame0001_Timestamp = 1\n"
        ));
        let e = err(&body, "StylusToTracker", None);
        assert_eq!((e.kind, e.field.as_str()), (ImportErrorKind::Unusable, "frames"));
        assert!(e.message.contains("no usable frame") && e.message.contains("of 2 frames"), "{}", e.message);
    }

    #[test]
    fn other_refusals_name_the_key() {
        let dup = mha(&format!(
            "Seq_Frame0000_ToolToTrackerTransform = {I}\nSeq_Frame0000_Timestamp = 0\nSeq_Frame0000_Timestamp = 0\n"
        ));
        let e = err(&dup, "Tool", None);
        assert_eq!(kind_field(&e), (422, "Seq_Frame0000_Timestamp"));
        assert!(e.message.contains("lines 5 and 6"), "{}", e.message);
        let status = mha(&format!(
            "Seq_Frame0000_ToolToTrackerTransform = {I}\nSeq_Frame0000_ToolToTrackerTransformStatus = ok\n\
             Seq_Frame0000_Timestamp = 0\n"
        ));
        assert_eq!(kind_field(&err(&status, "Tool", None)), (422, "Seq_Frame0000_ToolToTrackerTransformStatus"));
        let missing = mha("Seq_Frame0000_ToolToTrackerTransformStatus = OK\nSeq_Frame0000_Timestamp = 0\n");
        assert_eq!(kind_field(&err(&missing, "Tool", None)), (422, "Seq_Frame0000_ToolToTrackerTransform"));
    }

    #[test]
    fn limits_bound_the_frames() {
        let limits = Limits { max_samples: 19 * POSE_SAMPLES };
        let e = parse_with(SYNTHETIC, &options("ToolToTracker", None), &limits).unwrap_err();
        assert_eq!(kind_field(&e), (413, "frames"));
        let limits = Limits { max_samples: 20 * POSE_SAMPLES };
        assert_eq!(parse_with(SYNTHETIC, &options("ToolToTracker", None), &limits).unwrap().len(), 20);
    }

    /// The recipe of the module docs: `nearest_rotation` is the nearest
    /// rotation to an approximately orthonormal block.
    #[test]
    fn nearest_rotation_recipe() {
        let r = Mat3::new(
            0.6839311099507384,
            0.3606821426434717,
            -0.6342950669272663,
            0.5270621377504353,
            0.3570516157330754,
            0.7713825925993154,
            0.5046740226288615,
            -0.8617411412031651,
            0.0542060719254538,
        );
        assert!(is_rotation(&r, ROTATION_TOLERANCE) && !is_rotation(&r, 1e-6));
        let exact = trackerr_core::registration::nearest_rotation(&r).unwrap();
        assert!(is_rotation(&exact, 1e-12));
        assert!((exact - r).abs().max() < ROTATION_TOLERANCE);
        let svd = r.svd(true, true);
        let (u, v_t) = (svd.u.unwrap(), svd.v_t.unwrap());
        let d = Mat3::from_diagonal(&Vec3::new(1.0, 1.0, (u * v_t).determinant()));
        assert!((u * d * v_t - exact).abs().max() < 1e-12);
    }

    /// A successful parse is self-consistent.
    fn check(s: &ParsedSession) {
        let ParsedSession::Poses { frame_rate_hz, frames, last_rows, tracker_rms_mm } = s else {
            panic!("not poses");
        };
        assert!(frame_rate_hz.is_none() && tracker_rms_mm.is_empty());
        assert!(!frames.poses.is_empty());
        assert_eq!(frames.times.len(), frames.poses.len());
        assert_eq!(last_rows.len(), frames.poses.len());
        assert!(frames.times.iter().all(|t| t.is_finite()));
        assert!(frames.times.windows(2).all(|w| w[0] < w[1]));
        for (p, last) in frames.poses.iter().zip(last_rows) {
            assert!(is_rotation(&p.rotation, ROTATION_TOLERANCE));
            assert!(p.translation.iter().chain(last).all(|v| v.is_finite()));
        }
    }

    #[derive(Debug, Clone)]
    enum Mutation {
        Flip { at: usize, bit: u8 },
        Truncate { len: usize },
        Insert { at: usize, bytes: Vec<u8> },
    }

    fn mutation() -> impl Strategy<Value = Mutation> {
        prop_oneof![
            (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Mutation::Flip { at, bit }),
            any::<usize>().prop_map(|len| Mutation::Truncate { len }),
            (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..8))
                .prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
        ]
    }

    fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
        let n = bytes.len();
        match m {
            Mutation::Flip { at, bit } if n > 0 => bytes[at % n] ^= 1 << bit,
            Mutation::Truncate { len } => bytes.truncate(len % (n + 1)),
            Mutation::Insert { at, bytes: ins } => {
                let at = at % (n + 1);
                bytes.splice(at..at, ins.iter().copied());
            }
            Mutation::Flip { .. } => {}
        }
    }

    /// Every way this test asks for a transform.
    fn parse_all(bytes: &[u8]) {
        for (transform, relative_to) in [
            ("ToolToTracker", None),
            ("Tool", None),
            ("StylusToTracker", Some("Reference")),
            ("ToolToTracker", Some("Tool")),
        ] {
            if let Ok(s) = parse(bytes, transform, relative_to) {
                check(&s);
            }
        }
    }

    /// The NRRD seed: two tools, relative poses.
    fn nrrd_seed() -> Vec<u8> {
        let mut b = b"NRRD0004\n# c\nsizes: 1 1 2\nk:=v\n\
            Seq_Frame0000_StylusToTrackerTransform:=0 -1 0 1 1 0 0 2 0 0 1 3 0 0 0 1\n\
            Seq_Frame0000_ReferenceToTrackerTransform:=1 0 0 4 0 1 0 5 0 0 1 6 0 0 0 1\n\
            Seq_Frame0000_Timestamp:=1\n\
            Seq_Frame0001_StylusToTrackerTransform:=1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1\n\
            Seq_Frame0001_ReferenceToTrackerTransformStatus:=OK\n\
            Seq_Frame0001_ReferenceToTrackerTransform:=0 0 1 4 0 1 0 5 -1 0 0 6 0 0 0 1\n\
            Seq_Frame0001_Timestamp:=2\n\n"
            .to_vec();
        b.extend_from_slice(&[0x1f, 0x8b, 8, 0, 1, 2, 3]);
        b
    }

    #[test]
    fn seeds_parse() {
        check(&parse(SYNTHETIC, "ToolToTracker", None).unwrap());
        check(&parse(&nrrd_seed(), "StylusToTracker", Some("Reference")).unwrap());
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            parse_all(&bytes);
            let mut with_magic = b"NRRD0004\n".to_vec();
            with_magic.extend_from_slice(&bytes);
            parse_all(&with_magic);
        }

        #[test]
        fn mutated_files_never_panic(nrrd: bool, mutations in proptest::collection::vec(mutation(), 1..6)) {
            let mut bytes = if nrrd { nrrd_seed() } else { SYNTHETIC.to_vec() };
            for m in &mutations {
                apply(&mut bytes, m);
            }
            parse_all(&bytes);
        }
    }
}
