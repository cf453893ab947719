//! A bounds-checked reader of the 3-D points of a C3D file, straight from the
//! byte slice: header, parameter section, then each point decoded on demand.
//!
//! Layout: block 1 (512 bytes) is the header (16-bit words in the file's
//! processor format): byte 0 parameter block, byte 1 0x50, word 2 point
//! count, word 3 analog samples per frame, words 4–5 first and last frame,
//! words 7–8 scale (float; negative = float storage), word 9 data block,
//! words 11–12 frame rate. The data section holds per frame `points × (x, y,
//! z, residual word)` then the analog samples, as int16 (coordinates ×
//! scale) or as floats. A negative residual word marks a missing sample.

use super::params::Params;
use super::processor::Processor;
use crate::import::ImportError;

/// Bytes in a C3D block.
pub const BLOCK: usize = 512;

/// The points of a C3D file, decoded lazily.
#[derive(Debug)]
pub struct C3dPoints<'a> {
    /// The processor format of the file.
    pub processor: Processor,
    /// Point labels (`POINT:LABELS`, `LABELS2`…), trimmed; one per point
    /// (empty when the file names fewer).
    pub labels: Vec<String>,
    /// `POINT:UNITS`, trimmed (`"mm"` when absent).
    pub units: String,
    /// Millimetres per file unit (`m` → 1000, `cm` → 10, `mm` → 1).
    pub mm_per_unit: f64,
    /// `POINT:RATE` (or the header's rate), Hz.
    pub frame_rate_hz: f64,
    /// Number of frames.
    pub frames: usize,
    /// Number of points per frame.
    pub points: usize,
    /// Bytes of one frame's record in the data section.
    pub frame_bytes: usize,
    float: bool,
    scale: f64,
    data: &'a [u8],
}

impl<'a> C3dPoints<'a> {
    /// Reads the header and parameters and checks that the data section holds
    /// every frame. Structural damage or truncation → 400; unknown units, a
    /// bad rate or no points → 422.
    pub fn new(bytes: &'a [u8]) -> Result<Self, ImportError> {
        let mut points = Self::header(bytes)?;
        let need = points.data_needed(points.data.len())?;
        points.data = &points.data[..need];
        Ok(points)
    }

    /// Where the data section starts, from the header block and the
    /// parameter section's first 4 bytes: `None` unless `bytes` holds those
    /// and the data block follows the parameter block (otherwise [`Self::new`]
    /// reports the damage). A streamed file is read this far, then up to the
    /// data section, before [`Self::header`].
    pub fn data_start(bytes: &[u8]) -> Option<usize> {
        let section_start = (*bytes.first()? as usize).checked_sub(1)? * BLOCK;
        if bytes.len() < BLOCK || bytes[1] != 0x50 || bytes.len() < section_start + 4 {
            return None;
        }
        let processor = Processor::from_byte(bytes[section_start + 3])?;
        let data_block = processor.u16([bytes[16], bytes[17]]) as usize;
        data_block.checked_sub(1).map(|b| b * BLOCK).filter(|s| *s > section_start)
    }

    /// Every check of [`Self::new`] but the size of the data section:
    /// `bytes` need only reach the data section (its first
    /// [`Self::data_start`] bytes); the points then hold what `bytes` has of
    /// the data, which [`Self::data_needed`] checks.
    pub fn header(bytes: &'a [u8]) -> Result<Self, ImportError> {
        let bad = |field: &str, why: String| ImportError::malformed(field, why);
        if bytes.len() < BLOCK {
            return Err(bad("header", format!("truncated: {} bytes, a C3D header is 512", bytes.len())));
        }
        if bytes[1] != 0x50 {
            return Err(bad("header", "byte 2 is not 0x50: not a C3D file".into()));
        }
        let param_block = bytes[0] as usize;
        let section_start = param_block.checked_sub(1).map(|b| b * BLOCK).filter(|s| s + 4 <= bytes.len());
        let Some(section_start) = section_start else {
            return Err(bad("header", format!("parameter block {param_block} is outside the file")));
        };
        let processor = Processor::from_byte(bytes[section_start + 3])
            .ok_or_else(|| bad("parameters", format!("unknown processor type {:#04x}", bytes[section_start + 3])))?;
        let h = bytes;
        let word = |k: usize| processor.u16([h[2 * k], h[2 * k + 1]]);
        let points = word(1) as usize;
        let analog = word(2) as usize;
        let (first, last) = (word(3) as usize, word(4) as usize);
        let header_scale = processor.f32([h[12], h[13], h[14], h[15]]);
        let data_block = word(8) as usize;
        let header_rate = processor.f32([h[20], h[21], h[22], h[23]]);
        let data_start = data_block
            .checked_sub(1)
            .map(|b| b * BLOCK)
            .filter(|s| *s > section_start && *s <= bytes.len())
            .ok_or_else(|| bad("header", format!("data block {data_block} is outside the file")))?;
        let n_blocks = bytes[section_start + 2] as usize;
        let section_end = if n_blocks == 0 { data_start } else { (section_start + n_blocks * BLOCK).min(data_start) };
        let params =
            Params::parse_at(&bytes[section_start..section_end.max(section_start + 4)], processor, section_start)?;

        let float = header_scale < 0.0;
        let scale = params.number("POINT:SCALE", false).filter(|s| s.is_finite()).unwrap_or(header_scale as f64).abs();
        let usable_scale = scale.is_finite() && scale > 0.0;
        if !float && !usable_scale {
            return Err(ImportError::unusable(
                "POINT:SCALE",
                format!("integer points need a positive scale, got {scale}"),
            ));
        }
        let frame_rate_hz = params.number("POINT:RATE", false).unwrap_or(header_rate as f64);
        if !(frame_rate_hz.is_finite() && frame_rate_hz > 0.0) {
            return Err(ImportError::unusable("POINT:RATE", format!("frame rate {frame_rate_hz} Hz must be positive")));
        }
        let units = params.strings("POINT:UNITS").and_then(|u| u.into_iter().next()).unwrap_or_else(|| "mm".into());
        let mm_per_unit = match units.to_ascii_lowercase().as_str() {
            "mm" => 1.0,
            "cm" => 10.0,
            "m" => 1000.0,
            _ => {
                return Err(ImportError::unusable(
                    "POINT:UNITS",
                    format!("unknown units {units:?}: expected m, cm or mm"),
                ));
            }
        };
        if points == 0 {
            return Err(ImportError::unusable("POINT:USED", "the file has no 3-D points"));
        }
        let mut frames = if last >= first { last - first + 1 } else { 0 };
        for key in ["POINT:FRAMES", "POINT:LONG_FRAMES"] {
            if let Some(f) = params.number(key, true).filter(|f| f.is_finite() && *f > frames as f64) {
                frames = f as usize;
            }
        }
        let word_bytes = if float { 4 } else { 2 };
        let frame_bytes = (points * 4 + analog) * word_bytes;
        let mut labels = Vec::with_capacity(points);
        for key in ["POINT:LABELS", "POINT:LABELS2", "POINT:LABELS3", "POINT:LABELS4"] {
            if let Some(l) = params.strings(key) {
                labels.extend(l);
            }
        }
        labels.resize(points, String::new());
        Ok(Self {
            processor,
            labels,
            units,
            mm_per_unit,
            frame_rate_hz,
            frames,
            points,
            frame_bytes,
            float,
            scale,
            data: &bytes[data_start..],
        })
    }

    /// The bytes of the data section that the frames take, or the 400 of a
    /// data section of `available` bytes that is too short for them.
    pub fn data_needed(&self, available: usize) -> Result<usize, ImportError> {
        let (frames, frame_bytes) = (self.frames, self.frame_bytes);
        frames.checked_mul(frame_bytes).filter(|n| *n <= available).ok_or_else(|| {
            ImportError::malformed(
                "data",
                format!("truncated: {frames} frames of {frame_bytes} bytes need more than the {available} data bytes"),
            )
        })
    }

    /// Point `i` of frame `j` in millimetres and whether it was seen (not:
    /// a negative residual word or a non-finite coordinate, and then the
    /// coordinates mean nothing). Panics on indices out of range
    /// (`j < frames`, `i < points`).
    #[inline]
    pub fn point(&self, j: usize, i: usize) -> ([f64; 3], bool) {
        self.point_in(&self.data[j * self.frame_bytes..][..self.frame_bytes], i)
    }

    /// [`Self::point`] `i` of one frame's record (`frame_bytes` bytes, as a
    /// streamed file delivers it).
    #[inline]
    pub fn point_in(&self, frame: &[u8], i: usize) -> ([f64; 3], bool) {
        let p = self.processor;
        // `&`, not `&&`, and no early return: no branch depends on which
        // points a frame hid.
        if self.float {
            let b = &frame[i * 16..i * 16 + 16];
            let word = |o: usize| [b[o], b[o + 1], b[o + 2], b[o + 3]];
            let [x, y, z, residual] = p.point_f32([word(0), word(4), word(8), word(12)]);
            let xyz = [x as f64 * self.mm_per_unit, y as f64 * self.mm_per_unit, z as f64 * self.mm_per_unit];
            let hidden = residual < 0.0;
            (xyz, !hidden & xyz[0].is_finite() & xyz[1].is_finite() & xyz[2].is_finite())
        } else {
            let at = i * 8;
            let b = &frame[at..at + 8];
            let v = |o: usize| p.i16([b[o], b[o + 1]]);
            let unit = self.scale * self.mm_per_unit;
            ([v(0) as f64 * unit, v(2) as f64 * unit, v(4) as f64 * unit], v(6) >= 0)
        }
    }
}
