//! The arithmetic of four lanes behind the batched registrations
//! (docs/method.md §3.1; docs/performance.md "Batched kernels"), in two
//! builds: [`F4`] itself (element-wise loops, whatever the CPU) and, on
//! x86-64, [`Avx4`] (one 256-bit register, AVX intrinsics, for code that
//! runs only inside a function compiled for AVX2).
//!
//! Both do exactly the IEEE operations `+ − × ÷ √`, `|x|`, `−x` and ordered
//! comparisons of the scalar code lane by lane, so a kernel written once
//! against [`Lane4`] gives the same bits in either build. [`Avx4`] exists
//! because LLVM's vectoriser splits long chains of [`F4`] operations into
//! 128-bit halves; the intrinsics keep each operation one instruction.

use crate::batch::{F4, LANES};
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Four `f64` lanes with the scalar operations lane by lane: the operand of
/// the batched quaternion step of docs/method.md §3.1.
pub trait Lane4:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
{
    /// A lane-wise condition.
    type Mask: Copy;
    /// From four lanes.
    fn load(v: F4) -> Self;
    /// To four lanes.
    fn store(self) -> F4;
    /// All lanes `v`.
    fn splat(v: f64) -> Self;
    /// Lane-wise square root (correctly rounded).
    fn sqrt(self) -> Self;
    /// Lane-wise `|x|`.
    fn abs(self) -> Self;
    /// Lane-wise `self > o` (false with a NaN).
    fn gt(self, o: Self) -> Self::Mask;
    /// Lane-wise `self < o` (false with a NaN).
    fn lt(self, o: Self) -> Self::Mask;
    /// Lane-wise `self >= o` (false with a NaN).
    fn ge(self, o: Self) -> Self::Mask;
    /// Lane-wise `self <= o` (false with a NaN).
    fn le(self, o: Self) -> Self::Mask;
    /// Lane-wise `is_nan`.
    fn is_nan(self) -> Self::Mask;
    /// Lane-wise `is_finite`.
    fn is_finite(self) -> Self::Mask;
    /// Lane-wise `if m { a } else { b }`.
    fn select(m: Self::Mask, a: Self, b: Self) -> Self;
    /// Lane-wise `a && b`.
    fn and(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    /// Lane-wise `a || b`.
    fn or(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    /// Lane-wise `a && !b`.
    fn and_not(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    /// Whether any lane is true.
    fn any(m: Self::Mask) -> bool;
    /// From four booleans.
    fn mask(b: [bool; LANES]) -> Self::Mask;
    /// To four booleans.
    fn bools(m: Self::Mask) -> [bool; LANES];
}

impl Lane4 for F4 {
    type Mask = [bool; LANES];
    #[inline(always)]
    fn load(v: F4) -> Self {
        v
    }
    #[inline(always)]
    fn store(self) -> F4 {
        self
    }
    #[inline(always)]
    fn splat(v: f64) -> Self {
        F4::splat(v)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        F4::sqrt(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        F4::abs(self)
    }
    #[inline(always)]
    fn gt(self, o: Self) -> Self::Mask {
        std::array::from_fn(|k| self.0[k] > o.0[k])
    }
    #[inline(always)]
    fn lt(self, o: Self) -> Self::Mask {
        std::array::from_fn(|k| self.0[k] < o.0[k])
    }
    #[inline(always)]
    fn ge(self, o: Self) -> Self::Mask {
        std::array::from_fn(|k| self.0[k] >= o.0[k])
    }
    #[inline(always)]
    fn le(self, o: Self) -> Self::Mask {
        std::array::from_fn(|k| self.0[k] <= o.0[k])
    }
    #[inline(always)]
    fn is_nan(self) -> Self::Mask {
        self.0.map(f64::is_nan)
    }
    #[inline(always)]
    fn is_finite(self) -> Self::Mask {
        self.0.map(f64::is_finite)
    }
    #[inline(always)]
    fn select(m: Self::Mask, a: Self, b: Self) -> Self {
        F4::select(m, a, b)
    }
    #[inline(always)]
    fn and(a: Self::Mask, b: Self::Mask) -> Self::Mask {
        std::array::from_fn(|k| a[k] && b[k])
    }
    #[inline(always)]
    fn or(a: Self::Mask, b: Self::Mask) -> Self::Mask {
        std::array::from_fn(|k| a[k] || b[k])
    }
    #[inline(always)]
    fn and_not(a: Self::Mask, b: Self::Mask) -> Self::Mask {
        std::array::from_fn(|k| a[k] && !b[k])
    }
    #[inline(always)]
    fn any(m: Self::Mask) -> bool {
        m.iter().any(|&v| v)
    }
    #[inline(always)]
    fn mask(b: [bool; LANES]) -> Self::Mask {
        b
    }
    #[inline(always)]
    fn bools(m: Self::Mask) -> [bool; LANES] {
        m
    }
}

#[cfg(target_arch = "x86_64")]
pub use avx::Avx4;

#[cfg(target_arch = "x86_64")]
mod avx {
    // Every function here executes AVX instructions: call them only from
    // code that runs after `crate::batch::has_avx2()` returned true (they
    // are inlined into the `#[target_feature(enable = "avx2")]` functions
    // that use them).

    use super::{F4, LANES, Lane4};
    use std::arch::x86_64::*;
    use std::ops::{Add, Div, Mul, Neg, Sub};

    /// Four lanes in one 256-bit register ([`Lane4`] with AVX intrinsics).
    /// Only for code that runs once [`crate::batch::has_avx2`] is true.
    #[derive(Clone, Copy)]
    #[repr(transparent)]
    pub struct Avx4(__m256d);

    macro_rules! avx_op {
        ($trait:ident, $method:ident, $intrinsic:ident) => {
            impl $trait for Avx4 {
                type Output = Avx4;
                #[inline(always)]
                fn $method(self, rhs: Avx4) -> Avx4 {
                    // SAFETY: only run once the CPU is known to have AVX2.
                    Avx4(unsafe { $intrinsic(self.0, rhs.0) })
                }
            }
            impl $trait<f64> for Avx4 {
                type Output = Avx4;
                #[inline(always)]
                fn $method(self, rhs: f64) -> Avx4 {
                    self.$method(Avx4::splat(rhs))
                }
            }
            impl $trait<Avx4> for f64 {
                type Output = Avx4;
                #[inline(always)]
                fn $method(self, rhs: Avx4) -> Avx4 {
                    Avx4::splat(self).$method(rhs)
                }
            }
        };
    }
    avx_op!(Add, add, _mm256_add_pd);
    avx_op!(Sub, sub, _mm256_sub_pd);
    avx_op!(Mul, mul, _mm256_mul_pd);
    avx_op!(Div, div, _mm256_div_pd);

    impl Neg for Avx4 {
        type Output = Avx4;
        #[inline(always)]
        fn neg(self) -> Avx4 {
            // SAFETY: as above. Flips the sign bit, as f64's negation does.
            Avx4(unsafe { _mm256_xor_pd(self.0, _mm256_set1_pd(-0.0)) })
        }
    }

    /// Lane-wise comparison by predicate `P` (an `_CMP_*` constant).
    #[inline(always)]
    fn cmp<const P: i32>(a: Avx4, b: Avx4) -> __m256d {
        // SAFETY: as above.
        unsafe { _mm256_cmp_pd::<P>(a.0, b.0) }
    }

    impl Lane4 for Avx4 {
        /// All ones in a true lane, zero otherwise.
        type Mask = __m256d;
        #[inline(always)]
        fn load(v: F4) -> Self {
            // SAFETY: as above; F4 is 32-byte aligned.
            Avx4(unsafe { _mm256_load_pd(v.0.as_ptr()) })
        }
        #[inline(always)]
        fn store(self) -> F4 {
            let mut out = F4::splat(0.0);
            // SAFETY: as above; F4 is 32-byte aligned.
            unsafe { _mm256_store_pd(out.0.as_mut_ptr(), self.0) };
            out
        }
        #[inline(always)]
        fn splat(v: f64) -> Self {
            // SAFETY: as above.
            Avx4(unsafe { _mm256_set1_pd(v) })
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            // SAFETY: as above (vsqrtpd is correctly rounded).
            Avx4(unsafe { _mm256_sqrt_pd(self.0) })
        }
        #[inline(always)]
        fn abs(self) -> Self {
            // SAFETY: as above. Clears the sign bit, as f64::abs does.
            Avx4(unsafe { _mm256_andnot_pd(_mm256_set1_pd(-0.0), self.0) })
        }
        #[inline(always)]
        fn gt(self, o: Self) -> Self::Mask {
            cmp::<_CMP_GT_OQ>(self, o)
        }
        #[inline(always)]
        fn lt(self, o: Self) -> Self::Mask {
            cmp::<_CMP_LT_OQ>(self, o)
        }
        #[inline(always)]
        fn ge(self, o: Self) -> Self::Mask {
            cmp::<_CMP_GE_OQ>(self, o)
        }
        #[inline(always)]
        fn le(self, o: Self) -> Self::Mask {
            cmp::<_CMP_LE_OQ>(self, o)
        }
        #[inline(always)]
        fn is_nan(self) -> Self::Mask {
            cmp::<_CMP_UNORD_Q>(self, self)
        }
        #[inline(always)]
        fn is_finite(self) -> Self::Mask {
            cmp::<_CMP_LT_OQ>(self.abs(), Avx4::splat(f64::INFINITY))
        }
        #[inline(always)]
        fn select(m: Self::Mask, a: Self, b: Self) -> Self {
            // SAFETY: as above.
            Avx4(unsafe { _mm256_blendv_pd(b.0, a.0, m) })
        }
        #[inline(always)]
        fn and(a: Self::Mask, b: Self::Mask) -> Self::Mask {
            // SAFETY: as above.
            unsafe { _mm256_and_pd(a, b) }
        }
        #[inline(always)]
        fn or(a: Self::Mask, b: Self::Mask) -> Self::Mask {
            // SAFETY: as above.
            unsafe { _mm256_or_pd(a, b) }
        }
        #[inline(always)]
        fn and_not(a: Self::Mask, b: Self::Mask) -> Self::Mask {
            // SAFETY: as above.
            unsafe { _mm256_andnot_pd(b, a) }
        }
        #[inline(always)]
        fn any(m: Self::Mask) -> bool {
            // SAFETY: as above.
            unsafe { _mm256_movemask_pd(m) != 0 }
        }
        #[inline(always)]
        fn mask(b: [bool; LANES]) -> Self::Mask {
            let bit = |v: bool| if v { f64::from_bits(u64::MAX) } else { 0.0 };
            // SAFETY: as above.
            unsafe { _mm256_setr_pd(bit(b[0]), bit(b[1]), bit(b[2]), bit(b[3])) }
        }
        #[inline(always)]
        fn bools(m: Self::Mask) -> [bool; LANES] {
            // SAFETY: as above.
            let bits = unsafe { _mm256_movemask_pd(m) };
            std::array::from_fn(|k| bits & (1 << k) != 0)
        }
    }
}
