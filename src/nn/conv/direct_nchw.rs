//! Direct convolution on NCHW as an implicit GEMM that reads its B operand in place.
//!
//! The input of one image is copied once into a zero-padded buffer, split by stride phase
//! (`P[c][py][px][qy][qx] = padded[c][qy*sh + py][qx*sw + px]`, only the phases a tap reads, `padded` being the input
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
use crate::nn::SendPtr;
use crate::nn::kernels::{self, Epilogue, PackedA, RowsB};
use crate::nn::layers::{with_scratch, with_small_scratch};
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
        let (py, px) = phases(g);
        g.in_c * py * px * self.hq * self.wq
    }
    pub fn is_empty(&self) -> bool {
        self.hq == 0 || self.wq == 0
    }
}

/// Stride phases `P` holds per channel, rows and columns: only those some tap reads
/// (`min(stride, kernel)`; a 1x1 stride-2 layer needs one of its four).
pub fn phases(g: &ConvGeom) -> (usize, usize) {
    (g.sh.min(g.kh), g.sw.min(g.kw))
}

/// Whether the input can serve as `P` unchanged (1x1, stride 1, no padding).
pub fn in_place(g: &ConvGeom) -> bool {
    g.is_pointwise()
}

/// The offset of each tap `p = (c*kh + ky)*kw + kx` in `P`.
pub fn offsets(g: &ConvGeom, pp: PhasePlanes, out: &mut Vec<usize>) {
    out.clear();
    let plane = pp.hq * pp.wq;
    let (npy, npx) = phases(g);
    for c in 0..g.in_c {
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let ph = (c * npy + ky % g.sh) * npx + kx % g.sw;
                out.push(ph * plane + (ky / g.sh) * pp.wq + kx / g.sw);
            }
        }
    }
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
    if wq <= 32 {
        // Short rows (small maps): one select loop; the fills and copies below would be
        // calls to memset / memcpy for a handful of floats each.
        for (qx, d) in dst.iter_mut().enumerate() {
            *d = if qx >= lo && qx < hi {
                src[((qx * sw) as isize + off) as usize]
            } else {
                0.0
            };
        }
        return;
    }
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

/// Fill the band of phase rows `q0 .. q0 + pp.hq` of `P` (all planes) into `out`
/// (`pp.len(g)` floats, laid out as `P` with `pp.hq` rows per plane), on this thread.
pub fn pad_band(
    g: &ConvGeom,
    x: &[f32],
    h: usize,
    w: usize,
    q0: usize,
    pp: PhasePlanes,
    out: &mut [f32],
) {
    assert_eq!(out.len(), pp.len(g), "pad_band: buffer size");
    let (npy, npx) = phases(g);
    let per_c = npy * npx * pp.hq * pp.wq;
    for (c, oc) in out.chunks_exact_mut(per_c).enumerate() {
        pad_channel_band(
            &x[c * h * w..(c + 1) * h * w],
            h,
            w,
            q0,
            pp.hq,
            pp.wq,
            g,
            oc,
        );
    }
}

super::multiversion! {
    /// Phase rows `q0 .. q0 + hq` of one channel's planes ([`phases`]) into `oc`.
    fn pad_channel_band => pad_channel_band_body(
        plane: &[f32], h: usize, w: usize, q0: usize, hq: usize, wq: usize, g: &ConvGeom,
        oc: &mut [f32],
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn pad_channel_band_body(
    plane: &[f32],
    h: usize,
    w: usize,
    q0: usize,
    hq: usize,
    wq: usize,
    g: &ConvGeom,
    oc: &mut [f32],
) {
    let pq = hq * wq;
    let (npy, npx) = phases(g);
    if g.sw == 2 && npx == 2 && 2 * wq <= PAIR_ROW_MAX {
        // Both column phases of each padded row in one pass: the row zero-padded into a
        // stack buffer, then split into the two phase rows (one vectorised de-interleave
        // instead of two strided picks per row; ResNet-18's 3x3 s2 64->128 on 56x56 ...).
        let mut prow = [0.0f32; PAIR_ROW_MAX];
        let prow = &mut prow[..2 * wq];
        for py in 0..npy {
            let (p0, p1) = oc[py * 2 * pq..(py * 2 + 2) * pq].split_at_mut(pq);
            for (r, (d0, d1)) in p0
                .chunks_exact_mut(wq)
                .zip(p1.chunks_exact_mut(wq))
                .enumerate()
            {
                padded_row(plane, h, w, (q0 + r) * g.sh + py, g, prow);
                for ((a, b), pair) in d0.iter_mut().zip(d1.iter_mut()).zip(prow.chunks_exact(2)) {
                    *a = pair[0];
                    *b = pair[1];
                }
            }
        }
        return;
    }
    for py in 0..npy {
        for px in 0..npx {
            let o = (py * npx + px) * pq;
            for (r, row) in oc[o..o + pq].chunks_exact_mut(wq).enumerate() {
                pad_row_body(plane, h, w, (q0 + r) * g.sh + py, px, g, row);
            }
        }
    }
}

/// Longest padded row (floats) split into two column phases in one pass.
const PAIR_ROW_MAX: usize = 1024;

/// Padded row `yy` (input row `yy - ph`, zero outside) of one channel: `dst[j]` = input
/// column `j - pw`, zero outside the image.
#[inline(always)]
fn padded_row(plane: &[f32], h: usize, w: usize, yy: usize, g: &ConvGeom, dst: &mut [f32]) {
    let iy = yy as isize - g.ph as isize;
    if iy < 0 || iy as usize >= h {
        dst.fill(0.0);
        return;
    }
    let src = &plane[iy as usize * w..(iy as usize + 1) * w];
    let pw = g.pw.min(dst.len());
    let n = w.min(dst.len() - pw);
    dst[..pw].fill(0.0);
    super::copy_short(&mut dst[pw..pw + n], &src[..n]);
    dst[pw + n..].fill(0.0);
}

/// Scratch floats per band of a banded direct convolution (see [`forward`]).
const BAND_FLOATS: usize = 96 * 1024;
/// Scratch floats per band when the layer's packed weights exceed [`BIG_A_BYTES`]: more
/// output rows per pass over the weights, and a smaller share of halo rows padded twice.
/// YOLOv5s's 3x3 s2 layers (`twinchange --threads 2 bench conv --case yolov5s_conv3x3s2
/// --act silu`, interleaved minima): 128->256 on 80x80 3.79-3.88 -> 3.41-3.45 ms, 128->128
/// 1.96-1.99 -> 1.76 ms, 256->512 on 40x40 3.72-3.73 -> 3.63-3.66; the small-weight
/// 32->64 and 64->128 unchanged, so they keep the smaller bands (and their RSS).
const BAND_FLOATS_BIG_A: usize = 192 * 1024;
/// See [`BAND_FLOATS_BIG_A`].
const BIG_A_BYTES: usize = 512 * 1024;

/// One image: `x` `[in_c, h, w]` into `out` `[out_c, oh, ow]`, `a` the packed weights.
///
/// Padded layers run in bands of output rows, one band per task: each task pads its band
/// of `P` (the rows its taps read, halo included) into its own scratch and multiplies it
/// while it is still in L2, so `P` is never materialised whole (scratch stays at about
/// `BAND_FLOATS` or `BAND_FLOATS_BIG_A` per thread whatever the image size).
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
    let full = PhasePlanes::new(g, oh, ow);
    let halo = (g.kh - 1) / g.sh;
    let threads = rayon::current_num_threads();
    let band_floats = if a.bytes() > BIG_A_BYTES {
        BAND_FLOATS_BIG_A
    } else {
        BAND_FLOATS
    };
    let want = full.len(g).div_ceil(band_floats).max(2 * threads);
    let bands = want.div_ceil(threads).saturating_mul(threads).clamp(1, oh);
    let ohw = oh * ow;
    // Output rows that fill less than 3/4 of their vectors (20 columns in two 16-lane
    // vectors), or for kernels larger than 1x1 less than 9/10 (40 columns in three), are
    // multiplied as padded rows joined end to end (see below): the lanes of those tiles
    // are wasted, the joined rows waste only the `wq - ow` columns between rows (YOLOv5s's
    // 3x3 s2 128->256 on 80x80, 40 columns: 4.01 -> 3.84 ms; 128->128 2.06 -> 1.99 ms,
    // interleaved minima, 2 threads). For a 1x1 layer the staging pass costs more than
    // the lanes save below 3/4. Rows longer than two vectors join below 95% (YOLOv5s at
    // 640x480, 3x3 s2 32->64 to 120 columns and 64->128 to 60, `twinchange --threads 2
    // bench conv --case yolov5s_480_conv --act silu --rotate 4`, minima of three
    // interleaved rounds: 3.68-3.80 -> 3.51-3.57 ms, 3.24-3.29 -> 3.03-3.14 ms); rows of
    // two vectors do not (128->256 to 30 columns: 2.87-2.90 -> 3.00-3.04 ms).
    let lanes = a.family().lanes();
    let spatial = g.kh * g.kw > 1;
    let fill_max = match (spatial, ow > 2 * lanes) {
        (false, _) => 0.75,
        (true, false) => 0.9,
        (true, true) => 0.95,
    };
    let fill = (ow as f64) < fill_max * (ow.div_ceil(lanes) * lanes) as f64;
    // So are rows of at most one vector for kernels larger than 1x1: one-vector tiles
    // load a B vector per 8 multiply-adds (ResNet-18's 3x3 s2 128->256 to 14x14: 0.42 ->
    // 0.36 ms, 2 threads).
    let wide = oh > 1 && (fill || (ow <= lanes && spatial));
    let dst = SendPtr(out.as_mut_ptr());
    // Phase rows padded to a whole number of vectors, so that every tap whose column shift
    // is even starts its B loads on a vector boundary instead of splitting cache lines
    // (YOLOv5s's 3x3 s2 32->64 on 320x320: 4.34 -> 3.91 ms, 64->128 on 160x160: 3.84 ->
    // 3.52 ms; interleaved minima, 2 threads). Joined rows keep the tight stride (the
    // columns between rows are computed).
    let wq_al = if wide {
        full.wq
    } else {
        full.wq.div_ceil(lanes) * lanes
    };
    let plane_of = |rows: usize| PhasePlanes {
        hq: rows + halo,
        wq: wq_al,
    };
    let per_row = g.in_c * phases(g).0 * phases(g).1 * wq_al;
    // Bands have `oh / bands` or one more rows: the two tap-offset tables, made once.
    let short = oh / bands;
    offsets(g, plane_of(short), &mut offs);
    let mut offs_long = Vec::with_capacity(g.k());
    offsets(g, plane_of(short + 1), &mut offs_long);
    let band = |bi: usize| {
        let (y0, y1) = (oh * bi / bands, oh * (bi + 1) / bands);
        if y0 == y1 {
            return;
        }
        let pp = plane_of(y1 - y0);
        let offs: &[usize] = if y1 - y0 == short { &offs } else { &offs_long };
        with_scratch(per_row * pp.hq, |buf| {
            {
                let _s = crate::nn::profile::span(|| "  direct: pad + phase split".into());
                pad_band(g, x, h, w, y0, pp, buf);
            }
            let _s = crate::nn::profile::span(|| "  direct: gemm".into());
            if wide {
                // Rows narrower than their vectors: multiply whole padded rows as one long
                // row (tiles cross output rows; the `wq - ow` columns per row in between are
                // computed and dropped), into a staging block, then the epilogue while
                // copying each output row out.
                let rows = y1 - y0;
                let cols = (rows - 1) * pp.wq + ow;
                let b = RowsB {
                    data: buf,
                    offs,
                    rows: 1,
                    cols,
                    row_stride: cols,
                };
                with_small_scratch(g.out_c * cols, |stage| {
                    // SAFETY: `stage` holds out_c x cols floats, this thread's own.
                    unsafe {
                        kernels::sgemm_packed_rows_serial(
                            a,
                            &b,
                            stage.as_mut_ptr(),
                            cols,
                            &Epilogue::default(),
                        )
                    };
                    for o in 0..g.out_c {
                        for r in 0..rows {
                            let j0 = (y0 + r) * ow;
                            // SAFETY: row o, columns j0 .. j0 + ow of `out` belong to this band.
                            let dst = unsafe {
                                std::slice::from_raw_parts_mut(dst.ptr().add(o * ohw + j0), ow)
                            };
                            let src = &stage[o * cols + r * pp.wq..o * cols + r * pp.wq + ow];
                            kernels::epilogue_row(dst, src, o, j0, ep);
                        }
                    }
                });
                return;
            }
            let b = RowsB {
                data: buf,
                offs,
                rows: y1 - y0,
                cols: ow,
                row_stride: pp.wq,
            };
            let bep = Epilogue {
                residual: ep.residual.map(|(r, ld)| (&r[y0 * ow..], ld)),
                ..*ep
            };
            // SAFETY: band `bi` writes columns y0*ow .. y1*ow of every row of `out`
            // (`[out_c, oh*ow]`), disjoint from every other band.
            unsafe { kernels::sgemm_packed_rows_serial(a, &b, dst.ptr().add(y0 * ow), ohw, &bep) };
        });
    };
    assert!(out.len() >= g.out_c * ohw, "direct conv: output too small");
    if bands > 1 && threads > 1 {
        (0..bands).into_par_iter().for_each(band);
    } else {
        (0..bands).for_each(band);
    }
}
