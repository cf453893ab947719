//! The three C3D processor formats and their word decoding.
//!
//! The processor byte is the fourth byte of the parameter section (0x54
//! Intel, 0x55 DEC, 0x56 SGI/MIPS). Intel is little endian IEEE; SGI/MIPS is
//! big endian IEEE; DEC stores integers little endian and floats as VAX
//! F-floats: the two 16-bit halves swapped relative to IEEE little endian and
//! an exponent bias two higher, so a DEC float is the IEEE value of the
//! half-swapped bits divided by 4 (exponent 0 is zero).

/// A C3D processor type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Processor {
    /// Intel: little endian, IEEE floats.
    Intel,
    /// DEC (VAX): little endian integers, VAX F-floats.
    Dec,
    /// SGI/MIPS: big endian, IEEE floats.
    Mips,
}

impl Processor {
    /// The processor of a parameter-section processor byte.
    pub fn from_byte(b: u8) -> Option<Self> {
        match b {
            0x54 => Some(Self::Intel),
            0x55 => Some(Self::Dec),
            0x56 => Some(Self::Mips),
            _ => None,
        }
    }

    /// A 16-bit unsigned word.
    #[inline]
    pub fn u16(self, b: [u8; 2]) -> u16 {
        match self {
            Self::Mips => u16::from_be_bytes(b),
            Self::Intel | Self::Dec => u16::from_le_bytes(b),
        }
    }

    /// A 16-bit signed word.
    #[inline]
    pub fn i16(self, b: [u8; 2]) -> i16 {
        self.u16(b) as i16
    }

    /// A 32-bit float.
    #[inline]
    pub fn f32(self, b: [u8; 4]) -> f32 {
        match self {
            Self::Intel => f32::from_le_bytes(b),
            Self::Mips => f32::from_be_bytes(b),
            Self::Dec => {
                let v = f32::from_le_bytes([b[2], b[3], b[0], b[1]]);
                if (v.to_bits() >> 23) & 0xFF == 0 { 0.0 } else { v / 4.0 }
            }
        }
    }

    /// A float point's four words (x, y, z, residual), decoded by one
    /// choice of processor rather than one per word.
    #[inline]
    pub fn point_f32(self, words: [[u8; 4]; 4]) -> [f32; 4] {
        let [x, y, z, r] = words;
        match self {
            Self::Intel => [f32::from_le_bytes(x), f32::from_le_bytes(y), f32::from_le_bytes(z), f32::from_le_bytes(r)],
            _ => [self.f32(x), self.f32(y), self.f32(z), self.f32(r)],
        }
    }

    /// A 16-bit word at `at` of `bytes`, if in range.
    #[inline]
    pub fn u16_at(self, bytes: &[u8], at: usize) -> Option<u16> {
        Some(self.u16(bytes.get(at..at.checked_add(2)?)?.try_into().ok()?))
    }

    /// A float at `at` of `bytes`, if in range.
    #[inline]
    pub fn f32_at(self, bytes: &[u8], at: usize) -> Option<f32> {
        Some(self.f32(bytes.get(at..at.checked_add(4)?)?.try_into().ok()?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_all_three() {
        let v = -805.285f32;
        assert_eq!(Processor::Intel.f32(v.to_le_bytes()), v);
        assert_eq!(Processor::Mips.f32(v.to_be_bytes()), v);
        // DEC: IEEE bits ×4 (exponent + 2), halves swapped.
        let d = (v * 4.0).to_le_bytes();
        assert_eq!(Processor::Dec.f32([d[2], d[3], d[0], d[1]]), v);
        assert_eq!(Processor::Dec.f32([0, 0, 0, 0]), 0.0);
        let words = [[1, 2, 3, 4], [0x40, 0x49, 0x0f, 0xdb], [0xdb, 0x0f, 0x49, 0x40], [0, 0, 0x80, 0xbf]];
        for p in [Processor::Intel, Processor::Mips, Processor::Dec] {
            assert_eq!(p.point_f32(words).map(f32::to_bits), words.map(|w| p.f32(w).to_bits()), "{p:?}");
        }
        assert_eq!(Processor::Mips.i16((-2i16).to_be_bytes()), -2);
        assert_eq!(Processor::Dec.i16((-2i16).to_le_bytes()), -2);
        assert_eq!(Processor::from_byte(0x57), None);
    }
}
