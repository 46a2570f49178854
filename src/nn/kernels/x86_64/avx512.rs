//! AVX-512F family: 16 lanes. Register tile `MR x NR` (`NR = 3 * 16`): 24 zmm
//! accumulators, 3 B vectors per step and A broadcast straight from memory into the FMA,
//! which keeps both FMA ports busy with few loads (chosen by measurement on the Zen 5 machine of
//! sessions 1-4).

use crate::nn::kernels::simd::{Simd, exp_neg_parts, family_entries};
use std::arch::x86_64::*;

pub(crate) const MR: usize = 8;
pub(crate) const NR: usize = 48;

#[derive(Clone, Copy)]
pub(crate) struct Avx512;

#[inline(always)]
fn mask(n: usize) -> __mmask16 {
    ((1u32 << n) - 1) as __mmask16
}

impl Simd for Avx512 {
    const W: usize = 16;
    type V = __m512;
    /// The hardware prefetchers follow the rows (measured, see [`Simd::PREFETCH_NEXT_TILE`]).
    const PREFETCH_NEXT_TILE: bool = false;
    #[inline(always)]
    unsafe fn zero() -> __m512 {
        unsafe { _mm512_setzero_ps() }
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> __m512 {
        unsafe { _mm512_set1_ps(x) }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m512 {
        unsafe { _mm512_loadu_ps(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m512) {
        unsafe { _mm512_storeu_ps(p, v) }
    }
    #[inline(always)]
    unsafe fn load_part(p: *const f32, n: usize) -> __m512 {
        unsafe { _mm512_maskz_loadu_ps(mask(n), p) }
    }
    #[inline(always)]
    unsafe fn store_part(p: *mut f32, v: __m512, n: usize) {
        unsafe { _mm512_mask_storeu_ps(p, mask(n), v) }
    }
    #[inline(always)]
    unsafe fn fma(a: __m512, b: __m512, c: __m512) -> __m512 {
        unsafe { _mm512_fmadd_ps(a, b, c) }
    }
    #[inline(always)]
    unsafe fn fmsub(a: __m512, b: __m512, c: __m512) -> __m512 {
        unsafe { _mm512_fmsub_ps(a, b, c) }
    }
    #[inline(always)]
    unsafe fn add(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_add_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn sub(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_sub_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn mul(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_mul_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn div(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_div_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn max(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_max_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn min(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_min_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn round(a: __m512) -> __m512 {
        unsafe { _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a) }
    }
    #[inline(always)]
    unsafe fn pow2i(n: __m512) -> __m512 {
        unsafe {
            let e = _mm512_add_epi32(_mm512_cvtps_epi32(n), _mm512_set1_epi32(127));
            _mm512_castsi512_ps(_mm512_slli_epi32::<23>(e))
        }
    }
    #[inline(always)]
    unsafe fn prefetch(p: *const f32) {
        unsafe { _mm_prefetch::<_MM_HINT_T0>(p as *const i8) }
    }
    /// `e^-x = 2^n * 2^f` ([`exp_neg_parts`]), then one `vscalefps`: it saturates to 0 and
    /// infinity by itself, so there is no exponent-field arithmetic. 13 vector operations
    /// instead of [`exp_vec`]'s 19 (plus the negation). Interleaved minima on the Intel VM,
    /// 2 threads: `twinchange --threads 2 bench conv --case c3_1x1 --act silu`: 32->16 on
    /// 160x160 0.190 -> 0.177 ms, 64->32 0.612 -> 0.581 ms; `bench yolo --config s`: 71.6 ->
    /// 69.2 ms.
    #[inline(always)]
    unsafe fn exp_neg(x: __m512) -> __m512 {
        unsafe {
            // |x| <= 128 keeps f exact (beyond, the FMA's residual is no longer in [-1/2,
            // 1/2]); e^-x has long saturated there (to 0 or infinity).
            let x = _mm512_min_ps(
                _mm512_max_ps(x, _mm512_set1_ps(-128.0)),
                _mm512_set1_ps(128.0),
            );
            let (n, p) = exp_neg_parts::<Self>(x);
            _mm512_scalef_ps(p, n)
        }
    }
    #[inline(always)]
    unsafe fn hsum(v: __m512) -> f32 {
        unsafe { _mm512_reduce_add_ps(v) }
    }
    /// 16 groups (64 floats, 4 vectors) per step: two rounds of two-source permutes,
    /// first into (phase 0 | phase 1) and (phase 2 | phase 3) halves per vector pair, then
    /// the halves of the two pairs joined.
    #[inline(always)]
    unsafe fn deinterleave4(src: *const f32, d: [*mut f32; 4], n: usize) {
        unsafe {
            let i01 = _mm512_setr_epi32(0, 4, 8, 12, 16, 20, 24, 28, 1, 5, 9, 13, 17, 21, 25, 29);
            let i23 = _mm512_setr_epi32(2, 6, 10, 14, 18, 22, 26, 30, 3, 7, 11, 15, 19, 23, 27, 31);
            let lo = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 22, 23);
            let hi =
                _mm512_setr_epi32(8, 9, 10, 11, 12, 13, 14, 15, 24, 25, 26, 27, 28, 29, 30, 31);
            let full = n / 16 * 16;
            let mut e = 0;
            while e < full {
                let s = src.add(4 * e);
                let (a, b) = (_mm512_loadu_ps(s), _mm512_loadu_ps(s.add(16)));
                let (c, dd) = (_mm512_loadu_ps(s.add(32)), _mm512_loadu_ps(s.add(48)));
                let ab01 = _mm512_permutex2var_ps(a, i01, b);
                let ab23 = _mm512_permutex2var_ps(a, i23, b);
                let cd01 = _mm512_permutex2var_ps(c, i01, dd);
                let cd23 = _mm512_permutex2var_ps(c, i23, dd);
                _mm512_storeu_ps(d[0].add(e), _mm512_permutex2var_ps(ab01, lo, cd01));
                _mm512_storeu_ps(d[1].add(e), _mm512_permutex2var_ps(ab01, hi, cd01));
                _mm512_storeu_ps(d[2].add(e), _mm512_permutex2var_ps(ab23, lo, cd23));
                _mm512_storeu_ps(d[3].add(e), _mm512_permutex2var_ps(ab23, hi, cd23));
                e += 16;
            }
            crate::nn::kernels::simd::deinterleave4_scalar(src, d, n, full);
        }
    }
}

family_entries!(Avx512, MR, 1, 3, ["avx512f", "avx2", "fma"]);
