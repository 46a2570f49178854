//! 2-D convolution algorithms (NCHW, groups 1, dilation 1, zero padding). One file per
//! algorithm; [`crate::nn::Conv2d`] picks one per layer shape:
//!
//! - `direct_1x1`: 1x1 stride 1 pad 0, a GEMM straight on the NCHW plane
//!   (`W[out, in] * X[in, h*w]`).
//! - `direct_nchw`: any shape, an implicit GEMM reading the zero-padded, phase-split input
//!   in place (no B packing: for few output channels and large images).
//! - `im2col`: every other shape, lowering the receptive fields to a `[in*kh*kw, oh*ow]`
//!   matrix (kept in a reused scratch buffer) and one GEMM with a fused epilogue.
//! - `im2col_t`: small images (a 7x7 map), pixels as the GEMM's rows against the
//!   transposed weights.
//! - `winograd_f43`: Winograd F(4x4, 3x3) for 3x3 stride 1 (36 GEMMs, 4x fewer multiplies).
//! - `winograd_t`: Winograd F(2x2, 3x3) or F(4x4, 3x3) on small maps, tiles as the GEMMs'
//!   rows against the transposed transformed weights.
//! - `winograd_s2`: Winograd F(4x4, 3x3) for 3x3 stride 2 pad 1 by polyphase decomposition
//!   (36 GEMMs over 81 points, 1.78x fewer multiplies).
//!
//! - `depthwise_nchw`: groups = channels (YOLOv5's `DWConv`, `GhostConv`), per-plane taps.
//!
//! [`conv2d_reference`] is the naive definition all paths are tested against.

/// Define `$name` as the plain-Rust body `$imp` compiled three times on x86-64 (baseline,
/// AVX2+FMA, AVX-512) and dispatched on the kernel family chosen at start-up, so the
/// auto-vectoriser can use the wide registers. No intrinsics: the body is ordinary Rust (on
/// aarch64 NEON is baseline and the body is used as is).
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis fn $name:ident => $imp:ident ( $($arg:ident : $ty:ty),* $(,)? )) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                use crate::nn::kernels::{Family, family};
                #[target_feature(enable = "avx512f,avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn v512($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn v256($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                match family() {
                    // SAFETY: a family is only chosen when this CPU has its features.
                    Family::Avx512 => return unsafe { v512($($arg),*) },
                    Family::Avx2 => return unsafe { v256($($arg),*) },
                    _ => {}
                }
            }
            $imp($($arg),*)
        }
    };
}
pub(crate) use multiversion;

pub mod depthwise_nchw;
pub mod direct_1x1;
pub mod direct_nchw;
pub mod im2col;
pub mod im2col_t;
pub mod winograd_f43;
pub mod winograd_s2;
pub mod winograd_t;

use crate::{Error, Result};

/// Shape of one convolution layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeom {
    pub in_c: usize,
    pub out_c: usize,
    pub kh: usize,
    pub kw: usize,
    pub sh: usize,
    pub sw: usize,
    pub ph: usize,
    pub pw: usize,
}

impl ConvGeom {
    /// Check the parameters (all sizes positive).
    pub fn validate(&self) -> Result<()> {
        if self.in_c == 0 || self.out_c == 0 {
            return Err(Error::invalid(format!(
                "conv2d: channel counts must be positive, got in {} out {}",
                self.in_c, self.out_c
            )));
        }
        if self.kh == 0 || self.kw == 0 || self.sh == 0 || self.sw == 0 {
            return Err(Error::invalid(format!(
                "conv2d: kernel {}x{} and stride {}x{} must be positive",
                self.kh, self.kw, self.sh, self.sw
            )));
        }
        Ok(())
    }

    /// `in_c * kh * kw`: the GEMM depth.
    pub fn k(&self) -> usize {
        self.in_c * self.kh * self.kw
    }

    /// Output size for an `h x w` input (floor mode, as torch), or an error when the padded
    /// input is smaller than the kernel.
    pub fn out_hw(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        let hp = h + 2 * self.ph;
        let wp = w + 2 * self.pw;
        if hp < self.kh || wp < self.kw || h == 0 || w == 0 {
            return Err(Error::shape(
                format!(
                    "conv2d input {h}x{w} (pad {}x{}) for kernel {}x{}",
                    self.ph, self.pw, self.kh, self.kw
                ),
                format!("padded input at least {}x{}", self.kh, self.kw),
                format!("{hp}x{wp}"),
            ));
        }
        Ok(((hp - self.kh) / self.sh + 1, (wp - self.kw) / self.sw + 1))
    }

    /// Multiply-adds x 2 for one image of `h x w`.
    pub fn flops(&self, h: usize, w: usize) -> f64 {
        let (oh, ow) = self.out_hw(h, w).unwrap_or((0, 0));
        2.0 * (self.out_c * oh * ow) as f64 * self.k() as f64
    }

    pub fn is_pointwise(&self) -> bool {
        self.kh == 1 && self.kw == 1 && self.sh == 1 && self.sw == 1 && self.ph == 0 && self.pw == 0
    }
}

/// Naive direct convolution of one batch `x` `[n, in_c, h, w]` with `weight`
/// `[out_c, in_c, kh, kw]` and optional `bias`, into `out` `[n, out_c, oh, ow]`.
/// Accumulates in f64: the ground truth the fast paths are tested against.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_reference(
    g: &ConvGeom,
    x: &[f32],
    n: usize,
    h: usize,
    w: usize,
    weight: &[f32],
    bias: Option<&[f32]>,
    out: &mut [f32],
) {
    let (oh, ow) = g.out_hw(h, w).expect("valid geometry");
    for b in 0..n {
        for o in 0..g.out_c {
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut acc = bias.map_or(0.0, |b| b[o] as f64);
                    for c in 0..g.in_c {
                        for ky in 0..g.kh {
                            let iy = (oy * g.sh + ky) as isize - g.ph as isize;
                            if iy < 0 || iy >= h as isize {
                                continue;
                            }
                            for kx in 0..g.kw {
                                let ix = (ox * g.sw + kx) as isize - g.pw as isize;
                                if ix < 0 || ix >= w as isize {
                                    continue;
                                }
                                let xv = x[((b * g.in_c + c) * h + iy as usize) * w + ix as usize];
                                let wv = weight[((o * g.in_c + c) * g.kh + ky) * g.kw + kx];
                                acc += xv as f64 * wv as f64;
                            }
                        }
                    }
                    out[((b * g.out_c + o) * oh + oy) * ow + ox] = acc as f32;
                }
            }
        }
    }
}

/// `a[e] = src[2 e]`, `b[e] = src[2 e + 1]` for `e` below the shortest of `a`, `b` and half
/// of `src`: the two column phases of a row (a loop the compiler vectorises with two-source
/// permutes once inlined into a `target_feature` body).
#[inline(always)]
pub(crate) fn split_pairs(src: &[f32], a: &mut [f32], b: &mut [f32]) {
    let n = a.len().min(b.len()).min(src.len() / 2);
    let (a, b) = (&mut a[..n], &mut b[..n]);
    for (e, c) in src[..2 * n].chunks_exact(2).enumerate() {
        a[e] = c[0];
        b[e] = c[1];
    }
}

/// Copy without a call to `memcpy` for the short runs of a GEMM panel.
#[inline(always)]
pub(crate) fn copy_short(dst: &mut [f32], src: &[f32]) {
    let mut d = dst.chunks_exact_mut(8);
    let mut s = src.chunks_exact(8);
    for (d, s) in (&mut d).zip(&mut s) {
        let v: [f32; 8] = s.try_into().expect("8 lanes");
        d.copy_from_slice(&v);
    }
    for (d, s) in d.into_remainder().iter_mut().zip(s.remainder()) {
        *d = *s;
    }
}
