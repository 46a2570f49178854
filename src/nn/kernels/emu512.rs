//! The emulated AVX-512 family: AVX-512's shapes in portable Rust, to test on machines
//! without AVX-512 the code that AVX-512 machines run.
//!
//! [`super::x86_64::avx512`] instantiates the generic bodies of [`super::simd`] with 16 lanes,
//! an `8 x 48` register tile (up to three vectors per tile row) and its own constants. Those
//! shapes take paths through the GEMM loops, the packing, the convolutions' tile and band
//! arithmetic and the Winograd transforms that no other family takes. The bodies stay the
//! same when only the vector type changes, so this family runs them with the same `W`, `MR`,
//! `NR` and constants as AVX-512, on `[f32; 16]` arrays. `TWINCHANGE_KERNEL=emu512` runs
//! any command or test that way. It is a test family: [`super::best_family`] never picks it.
//!
//! Each operation does what the AVX-512 intrinsic does lane by lane: fused multiply-add,
//! `vminps` / `vmaxps` (the second operand where either is NaN), rounding to nearest even,
//! masked loads and stores of the first `n` lanes, and `e^-x` as AVX-512's `vscalefps` form
//! computes it. Only the instructions themselves go untested: the intrinsic calls in
//! `avx512.rs`.
//!
//! On x86-64 the entry points are compiled for AVX2 + FMA (the arrays then run as pairs of
//! ymm registers, and `mul_add` is one instruction); the family is available where the
//! CPU has both. On aarch64 NEON's FMA is baseline.

use super::simd::{Simd, exp_neg_parts, family_entries};

/// AVX-512's register tile (see [`super::x86_64::avx512`]).
pub(crate) const MR: usize = 8;
pub(crate) const NR: usize = 48;

const W: usize = 16;

#[derive(Clone, Copy)]
pub(crate) struct Emu512;

#[inline(always)]
fn map(a: [f32; W], f: impl Fn(f32) -> f32) -> [f32; W] {
    std::array::from_fn(|l| f(a[l]))
}

#[inline(always)]
fn zip(a: [f32; W], b: [f32; W], f: impl Fn(f32, f32) -> f32) -> [f32; W] {
    std::array::from_fn(|l| f(a[l], b[l]))
}

impl Simd for Emu512 {
    const W: usize = W;
    type V = [f32; W];
    /// As AVX-512's (see [`Simd::PREFETCH_NEXT_TILE`]); the other constants are the
    /// defaults there too.
    const PREFETCH_NEXT_TILE: bool = false;
    #[inline(always)]
    unsafe fn zero() -> [f32; W] {
        [0.0; W]
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> [f32; W] {
        [x; W]
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> [f32; W] {
        unsafe { std::ptr::read_unaligned(p as *const [f32; W]) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: [f32; W]) {
        unsafe { std::ptr::write_unaligned(p as *mut [f32; W], v) }
    }
    /// The first `n` lanes, the rest zero; nothing past them is read (as a masked load).
    #[inline(always)]
    unsafe fn load_part(p: *const f32, n: usize) -> [f32; W] {
        let mut v = [0.0; W];
        for (l, x) in v.iter_mut().enumerate().take(n) {
            *x = unsafe { *p.add(l) };
        }
        v
    }
    #[inline(always)]
    unsafe fn store_part(p: *mut f32, v: [f32; W], n: usize) {
        for (l, &x) in v.iter().enumerate().take(n) {
            unsafe { *p.add(l) = x };
        }
    }
    #[inline(always)]
    unsafe fn fma(a: [f32; W], b: [f32; W], c: [f32; W]) -> [f32; W] {
        std::array::from_fn(|l| a[l].mul_add(b[l], c[l]))
    }
    #[inline(always)]
    unsafe fn fmsub(a: [f32; W], b: [f32; W], c: [f32; W]) -> [f32; W] {
        std::array::from_fn(|l| a[l].mul_add(b[l], -c[l]))
    }
    #[inline(always)]
    unsafe fn add(a: [f32; W], b: [f32; W]) -> [f32; W] {
        zip(a, b, |x, y| x + y)
    }
    #[inline(always)]
    unsafe fn sub(a: [f32; W], b: [f32; W]) -> [f32; W] {
        zip(a, b, |x, y| x - y)
    }
    #[inline(always)]
    unsafe fn mul(a: [f32; W], b: [f32; W]) -> [f32; W] {
        zip(a, b, |x, y| x * y)
    }
    #[inline(always)]
    unsafe fn div(a: [f32; W], b: [f32; W]) -> [f32; W] {
        zip(a, b, |x, y| x / y)
    }
    /// `vmaxps`: `a > b ? a : b`, so `b` where either is NaN.
    #[inline(always)]
    unsafe fn max(a: [f32; W], b: [f32; W]) -> [f32; W] {
        zip(a, b, |x, y| if x > y { x } else { y })
    }
    /// `vminps`: `a < b ? a : b`.
    #[inline(always)]
    unsafe fn min(a: [f32; W], b: [f32; W]) -> [f32; W] {
        zip(a, b, |x, y| if x < y { x } else { y })
    }
    #[inline(always)]
    unsafe fn round(a: [f32; W]) -> [f32; W] {
        map(a, f32::round_ties_even)
    }
    #[inline(always)]
    unsafe fn pow2i(n: [f32; W]) -> [f32; W] {
        map(n, |x| {
            f32::from_bits(((x.round_ties_even() as i32 + 127) as u32) << 23)
        })
    }
    /// AVX-512's `e^-x`: the argument clamped to `[-128, 128]`, [`exp_neg_parts`], then
    /// `vscalefps` (`p * 2^n` rounded once, to zero or infinity where it leaves the range).
    #[inline(always)]
    unsafe fn exp_neg(x: [f32; W]) -> [f32; W] {
        let x = map(x, |v| {
            let v = if v > -128.0 { v } else { -128.0 };
            if v < 128.0 { v } else { 128.0 }
        });
        let (n, p) = unsafe { exp_neg_parts::<Self>(x) };
        zip(p, n, |p, n| (p as f64 * 2f64.powi(n as i32)) as f32)
    }
    /// Pairwise, as `_mm512_reduce_add_ps` adds the halves.
    #[inline(always)]
    unsafe fn hsum(v: [f32; W]) -> f32 {
        let h8: [f32; 8] = std::array::from_fn(|l| v[l] + v[l + 8]);
        let h4: [f32; 4] = std::array::from_fn(|l| h8[l] + h8[l + 4]);
        (h4[0] + h4[2]) + (h4[1] + h4[3])
    }
}

#[cfg(target_arch = "x86_64")]
family_entries!(Emu512, MR, 1, 3, ["avx2", "fma"]);
#[cfg(target_arch = "aarch64")]
family_entries!(Emu512, MR, 1, 3, ["neon"]);
#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
family_entries!(Emu512, MR, 1, 3, []);
