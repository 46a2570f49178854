//! AVX2 + FMA family: 8 lanes, `6 x 16` register tile (12 accumulators, 2 B vectors,
//! 1 broadcast of 16 ymm registers).

use crate::nn::kernels::simd::{Simd, exp2_frac, family_entries};
use std::arch::x86_64::*;

pub(crate) const MR: usize = 6;
pub(crate) const NR: usize = 16;

#[derive(Clone, Copy)]
pub(crate) struct Avx2;

#[inline(always)]
unsafe fn mask(n: usize) -> __m256i {
    // Lane l is on when l < n.
    unsafe {
        _mm256_cmpgt_epi32(
            _mm256_set1_epi32(n as i32),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        )
    }
}

impl Simd for Avx2 {
    const W: usize = 8;
    type V = __m256;
    /// 8 groups (32 floats, 4 vectors) per step: 128-bit halves regrouped so that each
    /// lane holds groups `e` and `e + 4`, then two rounds of in-lane unpacks.
    #[inline(always)]
    unsafe fn deinterleave4(src: *const f32, d: [*mut f32; 4], n: usize) {
        unsafe {
            let full = n / 8 * 8;
            let mut e = 0;
            while e < full {
                let s = src.add(4 * e);
                let (v0, v1) = (_mm256_loadu_ps(s), _mm256_loadu_ps(s.add(8)));
                let (v2, v3) = (_mm256_loadu_ps(s.add(16)), _mm256_loadu_ps(s.add(24)));
                // u0 = groups 0 | 4, u1 = 1 | 5, u2 = 2 | 6, u3 = 3 | 7.
                let u0 = _mm256_permute2f128_ps(v0, v2, 0x20);
                let u1 = _mm256_permute2f128_ps(v0, v2, 0x31);
                let u2 = _mm256_permute2f128_ps(v1, v3, 0x20);
                let u3 = _mm256_permute2f128_ps(v1, v3, 0x31);
                // t0 = a0 a1 b0 b1, t1 = c0 c1 d0 d1, t2 = a2 a3 b2 b3, t3 = c2 c3 d2 d3.
                let t0 = _mm256_castps_pd(_mm256_unpacklo_ps(u0, u1));
                let t1 = _mm256_castps_pd(_mm256_unpackhi_ps(u0, u1));
                let t2 = _mm256_castps_pd(_mm256_unpacklo_ps(u2, u3));
                let t3 = _mm256_castps_pd(_mm256_unpackhi_ps(u2, u3));
                _mm256_storeu_ps(d[0].add(e), _mm256_castpd_ps(_mm256_unpacklo_pd(t0, t2)));
                _mm256_storeu_ps(d[1].add(e), _mm256_castpd_ps(_mm256_unpackhi_pd(t0, t2)));
                _mm256_storeu_ps(d[2].add(e), _mm256_castpd_ps(_mm256_unpacklo_pd(t1, t3)));
                _mm256_storeu_ps(d[3].add(e), _mm256_castpd_ps(_mm256_unpackhi_pd(t1, t3)));
                e += 8;
            }
            crate::nn::kernels::simd::deinterleave4_scalar(src, d, n, full);
        }
    }
    /// The inverse of [`Avx2::deinterleave4`]: in-lane unpacks make groups `e | e + 4` per
    /// vector, then the 128-bit halves are put in order.
    #[inline(always)]
    unsafe fn interleave4(s: [*const f32; 4], dst: *mut f32, n: usize) {
        unsafe {
            let full = n / 8 * 8;
            let mut e = 0;
            while e < full {
                let (a, b) = (_mm256_loadu_ps(s[0].add(e)), _mm256_loadu_ps(s[1].add(e)));
                let (c, d) = (_mm256_loadu_ps(s[2].add(e)), _mm256_loadu_ps(s[3].add(e)));
                // t0 = a0 b0 a1 b1, t1 = a2 b2 a3 b3, t2 = c0 d0 c1 d1, t3 = c2 d2 c3 d3.
                let t0 = _mm256_castps_pd(_mm256_unpacklo_ps(a, b));
                let t1 = _mm256_castps_pd(_mm256_unpackhi_ps(a, b));
                let t2 = _mm256_castps_pd(_mm256_unpacklo_ps(c, d));
                let t3 = _mm256_castps_pd(_mm256_unpackhi_ps(c, d));
                // u0 = groups 0 | 4, u1 = 1 | 5, u2 = 2 | 6, u3 = 3 | 7.
                let u0 = _mm256_castpd_ps(_mm256_unpacklo_pd(t0, t2));
                let u1 = _mm256_castpd_ps(_mm256_unpackhi_pd(t0, t2));
                let u2 = _mm256_castpd_ps(_mm256_unpacklo_pd(t1, t3));
                let u3 = _mm256_castpd_ps(_mm256_unpackhi_pd(t1, t3));
                let o = dst.add(4 * e);
                _mm256_storeu_ps(o, _mm256_permute2f128_ps(u0, u1, 0x20));
                _mm256_storeu_ps(o.add(8), _mm256_permute2f128_ps(u2, u3, 0x20));
                _mm256_storeu_ps(o.add(16), _mm256_permute2f128_ps(u0, u1, 0x31));
                _mm256_storeu_ps(o.add(24), _mm256_permute2f128_ps(u2, u3, 0x31));
                e += 8;
            }
            crate::nn::kernels::simd::interleave4_scalar(s, dst, n, full);
        }
    }
    /// As for AVX-512 (see [`Simd::PREFETCH_NEXT_TILE`]).
    const PREFETCH_NEXT_TILE: bool = false;
    const K_UNROLL: usize = 4;
    const PREFETCH_B_ROWS: bool = false;
    const PREFETCH_A_ROWS: bool = false;
    #[inline(always)]
    unsafe fn zero() -> __m256 {
        unsafe { _mm256_setzero_ps() }
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> __m256 {
        unsafe { _mm256_set1_ps(x) }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m256 {
        unsafe { _mm256_loadu_ps(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m256) {
        unsafe { _mm256_storeu_ps(p, v) }
    }
    #[inline(always)]
    unsafe fn load_part(p: *const f32, n: usize) -> __m256 {
        unsafe { _mm256_maskload_ps(p, mask(n)) }
    }
    #[inline(always)]
    unsafe fn store_part(p: *mut f32, v: __m256, n: usize) {
        unsafe { _mm256_maskstore_ps(p, mask(n), v) }
    }
    #[inline(always)]
    unsafe fn fma(a: __m256, b: __m256, c: __m256) -> __m256 {
        unsafe { _mm256_fmadd_ps(a, b, c) }
    }
    #[inline(always)]
    unsafe fn fmsub(a: __m256, b: __m256, c: __m256) -> __m256 {
        unsafe { _mm256_fmsub_ps(a, b, c) }
    }
    #[inline(always)]
    unsafe fn add(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_add_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn sub(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_sub_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn mul(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_mul_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn div(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_div_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn max(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_max_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn min(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_min_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn round(a: __m256) -> __m256 {
        unsafe { _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a) }
    }
    #[inline(always)]
    unsafe fn pow2i(n: __m256) -> __m256 {
        unsafe {
            let e = _mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127));
            _mm256_castsi256_ps(_mm256_slli_epi32::<23>(e))
        }
    }
    /// `e^-x = 2^n * 2^f` with `2^n` added into the exponent field (no `vscalefps` here):
    /// `x` clamped to `[-88, 87]` keeps `n` in `[-126, 127]`, where the sum is still a finite
    /// float (at `n = -126` possibly a subnormal's bits, off by a few 1e-39), and e^-x has
    /// saturated for SiLU, the sigmoid and tanh beyond (SiLU of -1e30 is -6e-9, as with
    /// `simd::exp_vec`'s clamp at e^88). One FMA gives `n` rounded: `-x log2 e + 1.5 * 2^23`
    /// rounds to an integer, whose low bits, shifted into the exponent field, are `n << 23`
    /// (no `vroundps` / `vcvtps2dq`); `f = -x log2 e - n` by a second FMA, without
    /// `simd::exp_neg_parts`' low part of log2 e (`|x| * 1.9e-8` in `f`: 1.2e-6 relative at
    /// |x| = 88, under 3e-7 for |x| <= 16, where SiLU and the sigmoid have not saturated)
    /// and `simd::exp2_frac`. 12 vector operations instead of 15; SiLU over an L1-resident
    /// array (`tools/avx2_silu_model.c`) 3.12 -> 2.55 ns per vector on the Zen 3 VM.
    #[inline(always)]
    unsafe fn exp_neg(x: __m256) -> __m256 {
        unsafe {
            let x = _mm256_min_ps(
                _mm256_max_ps(x, _mm256_set1_ps(-88.0)),
                _mm256_set1_ps(87.0),
            );
            let nl = _mm256_set1_ps(-std::f32::consts::LOG2_E);
            let magic = _mm256_set1_ps(12_582_912.0);
            let nm = _mm256_fmadd_ps(x, nl, magic);
            let n = _mm256_sub_ps(nm, magic);
            let f = _mm256_fmsub_ps(x, nl, n);
            let p = exp2_frac::<Self>(f);
            let e = _mm256_slli_epi32::<23>(_mm256_castps_si256(nm));
            _mm256_castsi256_ps(_mm256_add_epi32(_mm256_castps_si256(p), e))
        }
    }
    #[inline(always)]
    unsafe fn prefetch(p: *const f32) {
        unsafe { _mm_prefetch::<_MM_HINT_T0>(p as *const i8) }
    }
    #[inline(always)]
    unsafe fn hsum(v: __m256) -> f32 {
        unsafe {
            let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
            let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
            let s = _mm_add_ss(s, _mm_shuffle_ps::<1>(s, s));
            _mm_cvtss_f32(s)
        }
    }
}

family_entries!(Avx2, MR, 1, 2, ["avx2", "fma"]);
