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
    let (pix, oc) = (oh * ow, g.out_c);
    let pp = PhasePlanes::new(g, oh, ow);
    let mut taps = Vec::with_capacity(g.k());
    offsets(g, pp, &mut taps);
    let pixels: Vec<usize> = (0..pix).map(|j| (j / ow) * pp.wq + j % ow).collect();
    with_scratch(pp.len(g) + pix * oc, |buf| {
        let (padded, ct) = buf.split_at_mut(pp.len(g));
        {
            let _s = crate::nn::profile::span(|| "  im2col_t: pad".into());
            pad_image(g, x, h, w, pp, padded);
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
        let ct = &*ct;
        // Transpose with the epilogue, output channel by output channel.
        let one = |(o, dst): (usize, &mut [f32])| {
            with_small_scratch(pix, |row| {
                for (j, r) in row.iter_mut().enumerate() {
                    *r = ct[j * oc + o];
                }
                kernels::epilogue_row(dst, row, o, 0, ep);
            })
        };
        if oc * pix >= 1 << 14 && rayon::current_num_threads() > 1 {
            out[..oc * pix]
                .par_chunks_mut(pix)
                .enumerate()
                .for_each(one);
        } else {
            out[..oc * pix].chunks_mut(pix).enumerate().for_each(one);
        }
    });
}
