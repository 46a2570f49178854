//! Emulated families: another family's shapes in portable Rust, so that a machine without
//! its instruction set runs the code that machines with it run.
//!
//! Each SIMD family instantiates the generic bodies of [`super::simd`] with its own lanes
//! `W`, register tile `MR x NR`, cache blocks and constants. Those shapes take paths through
//! the GEMM loops, the packing, the convolutions' tile and band arithmetic and the Winograd
//! transforms that no other family takes. The bodies stay the same when only the vector
//! type changes, so [`Lanes`] runs them with a family's numbers on `[f32; W]` arrays:
//! - `emu512` ([`emu512`]): AVX-512's 16 lanes, `8 x 48` tile and blocks;
//! - `emuneon` ([`emuneon`]): NEON's 4 lanes, `8 x 12` tile and blocks, i.e. the Raspberry
//!   Pi's paths.
//!
//! `TWINCHANGE_KERNEL=emu512|emuneon` runs any command or test that way. They are test
//! families, 2-2.5x slower than AVX2 on a 1024^3 SGEMM (`twinchange bench gemm --family
//! all`): [`super::best_family`] never picks them. Each operation does what the instruction
//! does lane by lane: fused multiply-add, min and max in the instruction set's NaN order
//! (x86's `vminps` returns the second operand where either is NaN; NEON's `fmin` returns
//! NaN), rounding to nearest even, masked loads and stores of the first `n` lanes, and the
//! family's own `e^-x`. Only the instructions themselves go unrun: the intrinsic calls in
//! `x86_64/avx512.rs` and `aarch64/neon.rs`, and NEON's by-lane FMA microkernel (here the
//! generic one, with the same tile and the same order of products). The kernel test
//! `emulated_families_equal_their_twins` checks, where both run, that a twin gives its real
//! family's results bit for bit (`emuneon` and `neon` do, under qemu).
//!
//! On x86-64 the entry points are compiled for AVX2 + FMA (an array then runs as ymm or xmm
//! registers, and `mul_add` is one instruction); the families are available where the CPU
//! has both. On aarch64 NEON's FMA is baseline.

use super::simd::{Simd, exp_neg_parts};

/// Which instruction set's semantics [`Lanes`] follows where they differ.
pub(crate) const X86: u8 = 0;
pub(crate) const ARM: u8 = 1;

/// `W` lanes of f32 with instruction set `ISA`'s semantics ([`X86`] or [`ARM`]).
#[derive(Clone, Copy)]
pub(crate) struct Lanes<const W: usize, const ISA: u8>;

impl<const W: usize, const ISA: u8> Simd for Lanes<W, ISA> {
    const W: usize = W;
    type V = [f32; W];
    /// AVX-512 turns it off, NEON keeps the default (see [`Simd::PREFETCH_NEXT_TILE`]); the
    /// other constants are the defaults in both.
    const PREFETCH_NEXT_TILE: bool = ISA != X86;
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
    /// x86 `vmaxps`: `a > b ? a : b` (so `b` where either is NaN); NEON `fmax`: NaN where
    /// either is, `+0` over `-0`.
    #[inline(always)]
    unsafe fn max(a: [f32; W], b: [f32; W]) -> [f32; W] {
        zip(a, b, min_max::<ISA, true>)
    }
    /// x86 `vminps`: `a < b ? a : b`; NEON `fmin`: NaN where either is, `-0` under `+0`.
    #[inline(always)]
    unsafe fn min(a: [f32; W], b: [f32; W]) -> [f32; W] {
        zip(a, b, min_max::<ISA, false>)
    }
    #[inline(always)]
    unsafe fn round(a: [f32; W]) -> [f32; W] {
        std::array::from_fn(|l| a[l].round_ties_even())
    }
    #[inline(always)]
    unsafe fn pow2i(n: [f32; W]) -> [f32; W] {
        std::array::from_fn(|l| {
            f32::from_bits(((n[l].round_ties_even() as i32 + 127) as u32) << 23)
        })
    }
    /// AVX-512's `e^-x`: the argument clamped to `[-128, 128]` (by `vmaxps` then `vminps`,
    /// so NaN becomes -128), [`exp_neg_parts`], then `vscalefps` (`p * 2^n` rounded once, to
    /// zero or infinity where it leaves the range). NEON's: the generic `exp_vec` of `-x`.
    #[inline(always)]
    unsafe fn exp_neg(x: [f32; W]) -> [f32; W] {
        unsafe {
            if ISA != X86 {
                return super::simd::exp_vec::<Self>(Self::sub(Self::zero(), x));
            }
            let x = Self::min(Self::max(x, Self::splat(-128.0)), Self::splat(128.0));
            let (n, p) = exp_neg_parts::<Self>(x);
            zip(p, n, |p, n| (p as f64 * 2f64.powi(n as i32)) as f32)
        }
    }
    /// In the instruction's order: halves added (`_mm512_reduce_add_ps`), or neighbours
    /// (NEON's `faddp`: `(v0 + v1) + (v2 + v3)`).
    #[inline(always)]
    unsafe fn hsum(v: [f32; W]) -> f32 {
        let mut t = v;
        let mut n = W;
        while n > 1 {
            n /= 2;
            for l in 0..n {
                t[l] = if ISA == X86 {
                    t[l] + t[l + n]
                } else {
                    t[2 * l] + t[2 * l + 1]
                };
            }
        }
        t[0]
    }
}

/// The larger (`MAX`) or smaller of `x` and `y` as instruction set `ISA`'s vector max / min
/// picks it.
#[inline(always)]
fn min_max<const ISA: u8, const MAX: bool>(x: f32, y: f32) -> f32 {
    let first = if MAX { x > y } else { x < y };
    if ISA == X86 {
        return if first { x } else { y };
    }
    if x.is_nan() || y.is_nan() {
        f32::NAN
    } else if x == y {
        // Equal values differ only in the sign of a zero.
        let (xb, yb) = (x.to_bits(), y.to_bits());
        f32::from_bits(if MAX { xb & yb } else { xb | yb })
    } else if first {
        x
    } else {
        y
    }
}

#[inline(always)]
fn zip<const W: usize>(a: [f32; W], b: [f32; W], f: impl Fn(f32, f32) -> f32) -> [f32; W] {
    std::array::from_fn(|l| f(a[l], b[l]))
}

/// The emulated families' entry points (compiled for AVX2 + FMA on x86-64).
macro_rules! emulated_entries {
    ($s:ty, $mr:expr, $tn:expr, $nvmax:tt) => {
        #[cfg(target_arch = "x86_64")]
        crate::nn::kernels::simd::family_entries!($s, $mr, $tn, $nvmax, ["avx2", "fma"]);
        #[cfg(target_arch = "aarch64")]
        crate::nn::kernels::simd::family_entries!($s, $mr, $tn, $nvmax, ["neon"]);
        #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
        crate::nn::kernels::simd::family_entries!($s, $mr, $tn, $nvmax, []);
    };
}

/// AVX-512's shapes (see [`super::x86_64`]'s `avx512`: `MR`, `NR`, the GEMV's tile, three
/// vectors per tile row).
pub(crate) mod emu512 {
    pub(crate) const MR: usize = 8;
    pub(crate) const NR: usize = 48;
    pub(crate) type S = super::Lanes<16, { super::X86 }>;
    emulated_entries!(S, MR, 1, 3);
}

/// NEON's shapes (see `aarch64/neon.rs`: `MR`, `NR`, the GEMV's tile, three vectors per tile
/// row). The packed microkernel is the generic one: on a last panel of 4 or 2 valid rows it
/// computes those rows only, where NEON's by-lane kernel computes all 8 and stores the valid
/// ones; the valid rows' products are the same, in the same order.
pub(crate) mod emuneon {
    pub(crate) const MR: usize = 8;
    pub(crate) const NR: usize = 12;
    pub(crate) type S = super::Lanes<4, { super::ARM }>;
    emulated_entries!(S, MR, 2, 3);
}
