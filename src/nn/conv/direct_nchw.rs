//! Direct convolution on NCHW as an implicit GEMM that reads its B operand in place.
//!
//! The input of one image is copied once into a zero-padded buffer, split by stride phase
//! (`P[c][py][px][qy][qx] = padded[c][qy*sh + py][qx*sw + px]`, `padded` being the input
//! shifted by the padding with zeros around it). Tap `(c, ky, kx)` at output `(oy, ox)`
//! then reads `P[c][ky % sh][kx % sw][oy + ky / sh][ox + kx / sw]`: for one output row,
//! every tap is a contiguous run of one phase plane, at a fixed offset per tap. The GEMM
//! `W[out_c, in_c*kh*kw] * B` takes those offsets ([`kernels::RowsB`]) and its microkernel
//! loads B straight from `P`: no im2col matrix, no B packing. That is what few-channel,
//! large-image layers need (YOLOv5's 6x6 stem, the 16/32-channel 3x3 convs, ResNet's 7x7
//! stem), where packing B costs more than the multiply-adds; the copy into `P` is the size of
//! the input, not `kh*kw` times it. For 1x1 stride-1 unpadded layers `P` is the input
//! itself (no copy).

use super::ConvGeom;
use crate::nn::kernels::{self, Epilogue, PackedA, RowsB};
use crate::nn::layers::with_scratch;
use rayon::prelude::*;

/// Geometry of the padded phase planes for an `h x w` input with output `oh x ow`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PhasePlanes {
    /// Rows and columns of one phase plane.
    pub hq: usize,
    pub wq: usize,
}

impl PhasePlanes {
    pub fn new(g: &ConvGeom, oh: usize, ow: usize) -> PhasePlanes {
        PhasePlanes {
            hq: oh + (g.kh - 1) / g.sh,
            wq: ow + (g.kw - 1) / g.sw,
        }
    }
    /// Floats of the whole buffer.
    pub fn len(&self, g: &ConvGeom) -> usize {
        g.in_c * g.sh * g.sw * self.hq * self.wq
    }
    pub fn is_empty(&self) -> bool {
        self.hq == 0 || self.wq == 0
    }
}

/// Whether the input can serve as `P` unchanged (1x1, stride 1, no padding).
pub fn in_place(g: &ConvGeom) -> bool {
    g.is_pointwise()
}

/// The offset of each tap `p = (c*kh + ky)*kw + kx` in `P`.
pub fn offsets(g: &ConvGeom, pp: PhasePlanes, out: &mut Vec<usize>) {
    out.clear();
    let plane = pp.hq * pp.wq;
    for c in 0..g.in_c {
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let ph = (c * g.sh + ky % g.sh) * g.sw + kx % g.sw;
                out.push(ph * plane + (ky / g.sh) * pp.wq + kx / g.sw);
            }
        }
    }
}

/// Fill `P` (`pp.len(g)` floats) from one image `x` `[in_c, h, w]`. Work is split into
/// bands of phase rows (all channels' bands in parallel), so a 3-channel stem keeps every
/// thread busy too.
pub fn pad_phases(g: &ConvGeom, x: &[f32], h: usize, w: usize, pp: PhasePlanes, out: &mut [f32]) {
    let (sh, sw, hq, wq) = (g.sh, g.sw, pp.hq, pp.wq);
    let pq = hq * wq;
    assert_eq!(out.len(), pp.len(g), "pad_phases: buffer size");
    assert!(x.len() >= g.in_c * h * w, "pad_phases: input size");
    let threads = rayon::current_num_threads();
    // Bands of rows of one (channel, row phase): `bands` per (c, py).
    let parallel = out.len() >= 1 << 15 && threads > 1;
    let bands = if parallel {
        (4 * threads).div_ceil(g.in_c * sh).min(hq).max(1)
    } else {
        1
    };
    let dst = SendPtr(out.as_mut_ptr());
    let job = |t: usize| {
        let (cp, band) = (t / bands, t % bands);
        let (c, py) = (cp / sh, cp % sh);
        let (q0, q1) = (hq * band / bands, hq * (band + 1) / bands);
        let plane = &x[c * h * w..(c + 1) * h * w];
        for qy in q0..q1 {
            for px in 0..sw {
                let o = ((c * sh + py) * sw + px) * pq + qy * wq;
                // SAFETY: (c, py, px, qy) rows are disjoint between jobs and inside `out`.
                let row = unsafe { std::slice::from_raw_parts_mut(dst.get().add(o), wq) };
                pad_row(plane, h, w, qy * sh + py, px, g, row);
            }
        }
    };
    let jobs = g.in_c * sh * bands;
    if parallel && jobs > 1 {
        (0..jobs).into_par_iter().for_each(job);
    } else {
        (0..jobs).for_each(job);
    }
}

#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
// SAFETY: jobs write disjoint rows through it (see `pad_phases`).
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

impl SendPtr {
    #[inline(always)]
    fn get(self) -> *mut f32 {
        self.0
    }
}

super::multiversion! {
    /// Row `yy` of the padded image, column phase `px`, into `dst` (`wq` floats):
    /// `dst[qx] = padded[yy][qx*sw + px]`.
    fn pad_row => pad_row_body(
        plane: &[f32], h: usize, w: usize, yy: usize, px: usize, g: &ConvGeom, dst: &mut [f32],
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn pad_row_body(
    plane: &[f32],
    h: usize,
    w: usize,
    yy: usize,
    px: usize,
    g: &ConvGeom,
    dst: &mut [f32],
) {
    let (sw, pw) = (g.sw, g.pw);
    let wq = dst.len();
    let iy = yy as isize - g.ph as isize;
    if iy < 0 || iy as usize >= h {
        dst.fill(0.0);
        return;
    }
    let src = &plane[iy as usize * w..(iy as usize + 1) * w];
    // Padded column qx*sw + px is input column qx*sw + off, inside for qx in [lo, hi).
    let off = px as isize - pw as isize;
    let lo = if off >= 0 {
        0
    } else {
        ((-off) as usize).div_ceil(sw)
    };
    let hi = if (w as isize) <= off {
        0
    } else {
        ((w as isize - off) as usize).div_ceil(sw)
    };
    let (lo, hi) = (lo.min(wq), hi.clamp(lo.min(wq), wq));
    dst[..lo].fill(0.0);
    dst[hi..].fill(0.0);
    let n = hi - lo;
    if n == 0 {
        return;
    }
    let s = &src[((lo * sw) as isize + off) as usize..];
    let d = &mut dst[lo..hi];
    match sw {
        1 => d.copy_from_slice(&s[..n]),
        2 => {
            // Whole pairs as a de-interleave (vectorises), then the last odd element.
            let pairs = n.min(s.len() / 2);
            for (x, ch) in d[..pairs].iter_mut().zip(s.chunks_exact(2)) {
                *x = ch[0];
            }
            for i in pairs..n {
                d[i] = s[2 * i];
            }
        }
        _ => {
            for (i, x) in d.iter_mut().enumerate() {
                *x = s[i * sw];
            }
        }
    }
}

/// One image: `x` `[in_c, h, w]` into `out` `[out_c, oh, ow]`, `a` the packed weights.
#[allow(clippy::too_many_arguments)]
pub fn forward(
    g: &ConvGeom,
    a: &PackedA,
    x: &[f32],
    h: usize,
    w: usize,
    oh: usize,
    ow: usize,
    out: &mut [f32],
    ep: &Epilogue,
) {
    let mut offs = Vec::with_capacity(g.k());
    if in_place(g) {
        let pp = PhasePlanes { hq: h, wq: w };
        offsets(g, pp, &mut offs);
        let b = RowsB {
            data: x,
            offs: &offs,
            rows: oh,
            cols: ow,
            row_stride: w,
        };
        kernels::sgemm_packed_rows(a, &b, out, oh * ow, ep);
        return;
    }
    let pp = PhasePlanes::new(g, oh, ow);
    offsets(g, pp, &mut offs);
    with_scratch(pp.len(g), |buf| {
        {
            let _s = crate::nn::profile::span(|| "  direct: pad + phase split".into());
            pad_phases(g, x, h, w, pp, buf);
        }
        let _s = crate::nn::profile::span(|| "  direct: gemm".into());
        let b = RowsB {
            data: buf,
            offs: &offs,
            rows: oh,
            cols: ow,
            row_stride: pp.wq,
        };
        kernels::sgemm_packed_rows(a, &b, out, oh * ow, ep);
    });
}
