//! Convolution of a small image with the pixels as the GEMM's rows:
//! `C^T [oh*ow, out_c] = im2col(x)^T [oh*ow, K] * W^T [K, out_c]`, then `C^T` is transposed
//! into the NCHW output with the epilogue.
//!
//! For a 7x7 map (ResNet-18's layer4) the usual `W * im2col` product has only 49 columns,
//! which fill a 48-wide microkernel tile once and a second one with a single column, and
//! every thread packs the same B. With the roles swapped the 49 pixels are rows (7 panels
//! of 8) and the 512 output channels are columns; `W^T` is packed once (at first use) and
//! each thread streams its own half of it. The transpose of `C^T` is the size of the
//! output.

use super::ConvGeom;
use crate::nn::kernels::{self, Epilogue, GatherA, PackedB};
use crate::nn::layers::{with_scratch, with_small_scratch};
use rayon::prelude::*;

/// One image: `x` `[in_c, h, w]` into `out` `[out_c, oh, ow]`; `wt` is `W^T` packed.
///
/// The transposed im2col matrix is never built: A is gathered while it is packed, with one
/// offset per output pixel and one per tap, from the input itself (no padding) or from a
/// zero-padded copy (ResNet-18's layer4 3x3 s2 and its 1x1 s2 downsample: ...).
#[allow(clippy::too_many_arguments)]
pub fn forward(
    g: &ConvGeom,
    wt: &PackedB,
    x: &[f32],
    h: usize,
    w: usize,
    oh: usize,
    ow: usize,
    out: &mut [f32],
    ep: &Epilogue,
) {
    forward_batch(g, wt, x, 1, h, w, oh, ow, out, ep)
}

/// `n` images at once (`x` `[n, in_c, h, w]`, `out` `[n, out_c, oh, ow]`, a residual in
/// `ep` laid out like `out`): one product whose rows are the pixels of every image.
#[allow(clippy::too_many_arguments)]
pub fn forward_batch(
    g: &ConvGeom,
    wt: &PackedB,
    x: &[f32],
    n: usize,
    h: usize,
    w: usize,
    oh: usize,
    ow: usize,
    out: &mut [f32],
    ep: &Epilogue,
) {
    let (pix, oc) = (oh * ow, g.out_c);
    let isz = g.in_c * h * w;
    // A is gathered from the input itself when the layer has no padding (a 1x1 stride-2
    // downsample), else from a zero-padded copy: rows of `wp` floats, `hp` per channel (no
    // stride-phase split: the gather does not need contiguous runs).
    let padded = g.ph > 0 || g.pw > 0;
    let (hp, wp) = if padded {
        ((oh - 1) * g.sh + g.kh, (ow - 1) * g.sw + g.kw)
    } else {
        (h, w)
    };
    let plen = g.in_c * hp * wp;
    let pixels: Vec<usize> = (0..n * pix)
        .map(|r| {
            let (b, j) = (r / pix, r % pix);
            b * plen + (j / ow) * g.sh * wp + (j % ow) * g.sw
        })
        .collect();
    let mut taps = Vec::with_capacity(g.k());
    for c in 0..g.in_c {
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                taps.push((c * hp + ky) * wp + kx);
            }
        }
    }
    let pad_len = if padded { n * plen } else { 0 };
    with_scratch(pad_len + n * pix * oc, |buf| {
        let (pbuf, ct) = buf.split_at_mut(pad_len);
        let data: &[f32] = if padded {
            let _s = crate::nn::profile::span(|| "  im2col_t: pad".into());
            let one = |(b, pb): (usize, &mut [f32])| {
                pad_plain(&x[b * isz..(b + 1) * isz], g, h, w, hp, wp, pb)
            };
            if n > 1 && rayon::current_num_threads() > 1 {
                pbuf.par_chunks_exact_mut(plen).enumerate().for_each(one);
            } else {
                pbuf.chunks_exact_mut(plen).enumerate().for_each(one);
            }
            pbuf
        } else {
            &x[..n * isz]
        };
        {
            let _s = crate::nn::profile::span(|| "  im2col_t: gemm".into());
            let a = GatherA {
                data,
                row_offs: &pixels,
                col_offs: &taps,
            };
            kernels::sgemm_gather_a_packed_b(&a, wt, ct, oc, &Epilogue::default());
        }
        let _s = crate::nn::profile::span(|| "  im2col_t: transpose + epilogue".into());
        transpose_epilogue(ct, n, pix, oc, out, ep);
    });
}

/// Zero-padded copy of one image `x` `[in_c, h, w]` into `dst` `[in_c, hp, wp]`: padded
/// row `y`, column `j` is input row `y - ph`, column `j - pw` (zero outside the image).
fn pad_plain(x: &[f32], g: &ConvGeom, h: usize, w: usize, hp: usize, wp: usize, dst: &mut [f32]) {
    for (c, dc) in dst.chunks_exact_mut(hp * wp).enumerate() {
        let plane = &x[c * h * w..(c + 1) * h * w];
        for (y, row) in dc.chunks_exact_mut(wp).enumerate() {
            let iy = y as isize - g.ph as isize;
            if iy < 0 || iy as usize >= h {
                row.fill(0.0);
                continue;
            }
            let src = &plane[iy as usize * w..(iy as usize + 1) * w];
            let pw = g.pw.min(wp);
            let len = w.min(wp - pw);
            row[..pw].fill(0.0);
            super::copy_short(&mut row[pw..pw + len], &src[..len]);
            row[pw + len..].fill(0.0);
        }
    }
}

/// `out` `[n, oc, pix]` = epilogue of `ct` `[n * pix, oc]` (pixels as rows, channels as
/// columns) transposed, one (image, output channel) row per task; a residual in `ep` is
/// laid out like `out`.
pub(super) fn transpose_epilogue(
    ct: &[f32],
    n: usize,
    pix: usize,
    oc: usize,
    out: &mut [f32],
    ep: &Epilogue,
) {
    // C^T row `b*pix + j` holds pixel j of image b.
    let one = |(bo, dst): (usize, &mut [f32])| {
        let (b, o) = (bo / oc, bo % oc);
        let bep = Epilogue {
            residual: ep.residual.map(|(r, ld)| (&r[b * oc * ld..], ld)),
            ..*ep
        };
        with_small_scratch(pix, |row| {
            for (j, r) in row.iter_mut().enumerate() {
                *r = ct[(b * pix + j) * oc + o];
            }
            kernels::epilogue_row(dst, row, o, 0, &bep);
        })
    };
    let total = n * oc * pix;
    if total >= 1 << 14 && rayon::current_num_threads() > 1 {
        out[..total].par_chunks_mut(pix).enumerate().for_each(one);
    } else {
        out[..total].chunks_mut(pix).enumerate().for_each(one);
    }
}
