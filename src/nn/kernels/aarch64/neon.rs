//! NEON family (AArch64 Advanced SIMD with FMA; Cortex-A72: 32 q registers, no SVE):
//! 4 lanes, `8 x 12` register tile: 24 accumulators, 3 B vectors and the 8 A values of a
//! step in 2 vectors, multiplied by lane (`fmla v.4s, v.4s, v.s[l]`), so one step is
//! 5 loads for 24 FMAs.

use crate::nn::kernels::simd::{Simd, Tail, family_entries, seq_nv, store_tile};
use std::arch::aarch64::*;

pub(crate) const MR: usize = 8;
pub(crate) const NR: usize = 12;

#[derive(Clone, Copy)]
pub(crate) struct Neon;

impl Simd for Neon {
    const W: usize = 4;
    type V = float32x4_t;
    /// 4 groups per step with the de-interleaving load `ld4`.
    #[inline(always)]
    unsafe fn deinterleave4(src: *const f32, d: [*mut f32; 4], n: usize) {
        unsafe {
            let full = n / 4 * 4;
            let mut e = 0;
            while e < full {
                let v = vld4q_f32(src.add(4 * e));
                vst1q_f32(d[0].add(e), v.0);
                vst1q_f32(d[1].add(e), v.1);
                vst1q_f32(d[2].add(e), v.2);
                vst1q_f32(d[3].add(e), v.3);
                e += 4;
            }
            crate::nn::kernels::simd::deinterleave4_scalar(src, d, n, full);
        }
    }
    /// 4 groups per step with the interleaving store `st4`.
    #[inline(always)]
    unsafe fn interleave4(s: [*const f32; 4], dst: *mut f32, n: usize) {
        unsafe {
            let full = n / 4 * 4;
            let mut e = 0;
            while e < full {
                let v = float32x4x4_t(
                    vld1q_f32(s[0].add(e)),
                    vld1q_f32(s[1].add(e)),
                    vld1q_f32(s[2].add(e)),
                    vld1q_f32(s[3].add(e)),
                );
                vst4q_f32(dst.add(4 * e), v);
                e += 4;
            }
            crate::nn::kernels::simd::interleave4_scalar(s, dst, n, full);
        }
    }
    #[inline(always)]
    unsafe fn zero() -> float32x4_t {
        unsafe { vdupq_n_f32(0.0) }
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> float32x4_t {
        unsafe { vdupq_n_f32(x) }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> float32x4_t {
        unsafe { vld1q_f32(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: float32x4_t) {
        unsafe { vst1q_f32(p, v) }
    }
    #[inline(always)]
    unsafe fn load_part(p: *const f32, n: usize) -> float32x4_t {
        unsafe {
            let mut t = [0.0f32; 4];
            std::ptr::copy_nonoverlapping(p, t.as_mut_ptr(), n);
            vld1q_f32(t.as_ptr())
        }
    }
    #[inline(always)]
    unsafe fn store_part(p: *mut f32, v: float32x4_t, n: usize) {
        unsafe {
            let mut t = [0.0f32; 4];
            vst1q_f32(t.as_mut_ptr(), v);
            std::ptr::copy_nonoverlapping(t.as_ptr(), p, n);
        }
    }
    #[inline(always)]
    unsafe fn fma(a: float32x4_t, b: float32x4_t, c: float32x4_t) -> float32x4_t {
        unsafe { vfmaq_f32(c, a, b) }
    }
    #[inline(always)]
    unsafe fn add(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vaddq_f32(a, b) }
    }
    #[inline(always)]
    unsafe fn sub(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vsubq_f32(a, b) }
    }
    #[inline(always)]
    unsafe fn mul(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vmulq_f32(a, b) }
    }
    #[inline(always)]
    unsafe fn div(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vdivq_f32(a, b) }
    }
    #[inline(always)]
    unsafe fn max(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vmaxq_f32(a, b) }
    }
    #[inline(always)]
    unsafe fn min(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe { vminq_f32(a, b) }
    }
    #[inline(always)]
    unsafe fn round(a: float32x4_t) -> float32x4_t {
        unsafe { vrndnq_f32(a) }
    }
    #[inline(always)]
    unsafe fn pow2i(n: float32x4_t) -> float32x4_t {
        unsafe {
            let e = vaddq_s32(vcvtnq_s32_f32(n), vdupq_n_s32(127));
            vreinterpretq_f32_s32(vshlq_n_s32::<23>(e))
        }
    }
    #[inline(always)]
    unsafe fn hsum(v: float32x4_t) -> f32 {
        unsafe { vaddvq_f32(v) }
    }
}

/// The NEON microkernel body: `8 x (NV*4)` tile, A multiplied by lane.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn micro_lane<const NV: usize>(
    kc: usize,
    a: *const f32,
    b: *const f32,
    bs: usize,
    c: *mut f32,
    ldc: usize,
    rows: usize,
    cols: usize,
    tail: &Tail,
) {
    const { assert!(MR == 8) };
    unsafe {
        let z = vdupq_n_f32(0.0);
        let mut acc = [[z; NV]; MR];
        let mut a = a;
        let mut b = b;
        for _ in 0..kc {
            let a0 = vld1q_f32(a);
            let a1 = vld1q_f32(a.add(4));
            for v in 0..NV {
                let bv = vld1q_f32(b.add(4 * v));
                acc[0][v] = vfmaq_laneq_f32::<0>(acc[0][v], bv, a0);
                acc[1][v] = vfmaq_laneq_f32::<1>(acc[1][v], bv, a0);
                acc[2][v] = vfmaq_laneq_f32::<2>(acc[2][v], bv, a0);
                acc[3][v] = vfmaq_laneq_f32::<3>(acc[3][v], bv, a0);
                acc[4][v] = vfmaq_laneq_f32::<0>(acc[4][v], bv, a1);
                acc[5][v] = vfmaq_laneq_f32::<1>(acc[5][v], bv, a1);
                acc[6][v] = vfmaq_laneq_f32::<2>(acc[6][v], bv, a1);
                acc[7][v] = vfmaq_laneq_f32::<3>(acc[7][v], bv, a1);
            }
            a = a.add(MR);
            b = b.add(bs);
        }
        store_tile::<Neon, MR, NV>(&acc, c, ldc, rows, cols, tail);
    }
}

/// The family's microkernel (see `simd::MicroFn`).
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "neon")]
pub(crate) unsafe fn micro(
    nv: usize,
    kc: usize,
    a: *const f32,
    b: *const f32,
    bs: usize,
    c: *mut f32,
    ldc: usize,
    rows: usize,
    cols: usize,
    tail: &Tail,
) {
    unsafe {
        seq_nv!(3, nv, |NV| micro_lane::<NV>(
            kc, a, b, bs, c, ldc, rows, cols, tail
        ))
    }
}

family_entries!(@rest Neon, MR, 2, 3, ["neon"]);
