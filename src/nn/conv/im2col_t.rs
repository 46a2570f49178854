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
use super::direct_nchw::{PhasePlanes, offsets, pad_image};
use crate::nn::kernels::{self, Epilogue, GatherA, PackedB};
use crate::nn::layers::{with_scratch, with_small_scratch};
use rayon::prelude::*;

/// One image: `x` `[in_c, h, w]` into `out` `[out_c, oh, ow]`; `wt` is `W^T` packed.
///
/// The transposed im2col matrix is never built: the input is zero-padded (and split by
/// stride phase) once, as for the direct algorithm, and A is gathered from it with one
/// offset per output pixel and one per tap while it is packed.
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
    let pp = PhasePlanes::new(g, oh, ow);
    let plen = pp.len(g);
    let mut taps = Vec::with_capacity(g.k());
    offsets(g, pp, &mut taps);
    let pixels: Vec<usize> = (0..n * pix)
        .map(|r| {
            let (b, j) = (r / pix, r % pix);
            b * plen + (j / ow) * pp.wq + j % ow
        })
        .collect();
    let isz = g.in_c * h * w;
    with_scratch(n * plen + n * pix * oc, |buf| {
        let (padded, ct) = buf.split_at_mut(n * plen);
        {
            let _s = crate::nn::profile::span(|| "  im2col_t: pad".into());
            for (b, pb) in padded.chunks_exact_mut(plen).enumerate() {
                pad_image(g, &x[b * isz..(b + 1) * isz], h, w, pp, pb);
            }
        }
        {
            let _s = crate::nn::profile::span(|| "  im2col_t: gemm".into());
            let a = GatherA {
                data: padded,
                row_offs: &pixels,
                col_offs: &taps,
            };
            kernels::sgemm_gather_a_packed_b(&a, wt, ct, oc, &Epilogue::default());
        }
        let _s = crate::nn::profile::span(|| "  im2col_t: transpose + epilogue".into());
        transpose_epilogue(ct, n, pix, oc, out, ep);
    });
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
