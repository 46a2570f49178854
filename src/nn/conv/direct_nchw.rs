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
    row0: usize,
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
    let r = iy as usize - row0;
    let src = &plane[r * w..(r + 1) * w];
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

/// Rows `row0 .. row0 + rows` of a `[c, h, w]` image, channel `c`'s first row at
/// `data[c * ch_stride]`: the whole image (`row0` 0, `rows` `h`, `ch_stride` `h * w`), or a
/// window of rows produced on demand (a chained convolution, [`forward_chained`]).
#[derive(Clone, Copy, Debug)]
pub struct InputRows<'a> {
    pub data: &'a [f32],
    pub row0: usize,
    pub rows: usize,
    pub ch_stride: usize,
}

impl<'a> InputRows<'a> {
    /// The whole `[c, h, w]` image `x`.
    pub fn whole(x: &'a [f32], h: usize, w: usize) -> Self {
        InputRows {
            data: x,
            row0: 0,
            rows: h,
            ch_stride: h * w,
        }
    }
}

/// Fill the band of phase rows `q0 .. q0 + pp.hq` of `P` (all planes) into `out`
/// (`pp.len(g)` floats, laid out as `P` with `pp.hq` rows per plane), on this thread, from
/// the rows of `x` (which must hold every image row those phase rows read).
pub fn pad_band(
    g: &ConvGeom,
    x: InputRows,
    h: usize,
    w: usize,
    q0: usize,
    pp: PhasePlanes,
    out: &mut [f32],
) {
    assert_eq!(out.len(), pp.len(g), "pad_band: buffer size");
    let (npy, npx) = phases(g);
    let per_c = npy * npx * pp.hq * pp.wq;
    // The image rows the band reads (padded rows `q0 * sh .. (q0 + hq - 1) * sh + npy`),
    // counted from `x.row0`, for the next channel's prefetch.
    let lo = (q0 * g.sh)
        .saturating_sub(g.ph)
        .clamp(x.row0, x.row0 + x.rows)
        - x.row0;
    let hi = ((q0 + pp.hq) * g.sh + npy)
        .saturating_sub(g.sh + g.ph)
        .clamp(x.row0, x.row0 + x.rows)
        - x.row0;
    let hint = hi > lo && (hi - lo) * w * 4 <= PREFETCH_MAX_BYTES;
    let channels = out.len() / per_c;
    for (c, oc) in out.chunks_exact_mut(per_c).enumerate() {
        if hint && c + 1 < channels {
            let next = (c + 1) * x.ch_stride;
            kernels::prefetch_l2(&x.data[next + lo * w..next + hi * w]);
        }
        let plane = &x.data[c * x.ch_stride..c * x.ch_stride + x.rows * w];
        pad_channel_band(plane, x.row0, h, w, q0, pp.hq, pp.wq, g, oc);
    }
}

super::multiversion! {
    /// Phase rows `q0 .. q0 + hq` of one channel's planes ([`phases`]) into `oc`.
    fn pad_channel_band => pad_channel_band_body(
        plane: &[f32], row0: usize, h: usize, w: usize, q0: usize, hq: usize, wq: usize,
        g: &ConvGeom, oc: &mut [f32],
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn pad_channel_band_body(
    plane: &[f32],
    row0: usize,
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
        // Phase rows in the order of the image rows they read (`(q0 + r) * sh + py`, `py`
        // inner), so the input is read front to back, as the prefetchers expect.
        let mut prow = [0.0f32; PAIR_ROW_MAX];
        let prow = &mut prow[..2 * wq];
        for r in 0..hq {
            for py in 0..npy {
                let o = py * 2 * pq + r * wq;
                let (p0, p1) = oc[o..o + pq + wq].split_at_mut(pq);
                padded_row(plane, row0, h, w, (q0 + r) * g.sh + py, g, prow);
                super::split_pairs(prow, &mut p0[..wq], &mut p1[..wq]);
            }
        }
        return;
    }
    for py in 0..npy {
        for px in 0..npx {
            let o = (py * npx + px) * pq;
            for (r, row) in oc[o..o + pq].chunks_exact_mut(wq).enumerate() {
                pad_row_body(plane, row0, h, w, (q0 + r) * g.sh + py, px, g, row);
            }
        }
    }
}

/// Largest run of a channel's band rows that [`pad_band`] prefetches one channel ahead.
const PREFETCH_MAX_BYTES: usize = 8 * 1024;

/// Longest padded row (floats) split into two column phases in one pass.
const PAIR_ROW_MAX: usize = 1024;

/// Padded row `yy` (input row `yy - ph`, zero outside) of one channel whose rows from
/// `row0` on are `plane`: `dst[j]` = input column `j - pw`, zero outside the image.
#[inline(always)]
fn padded_row(
    plane: &[f32],
    row0: usize,
    h: usize,
    w: usize,
    yy: usize,
    g: &ConvGeom,
    dst: &mut [f32],
) {
    let iy = yy as isize - g.ph as isize;
    if iy < 0 || iy as usize >= h {
        dst.fill(0.0);
        return;
    }
    let r = iy as usize - row0;
    let src = &plane[r * w..(r + 1) * w];
    let pw = g.pw.min(dst.len());
    let n = w.min(dst.len() - pw);
    dst[..pw].fill(0.0);
    super::copy_short(&mut dst[pw..pw + n], &src[..n]);
    dst[pw + n..].fill(0.0);
}

/// Scratch floats per band of a banded direct convolution (see [`forward`]).
/// Session 38 on the Zen 5 VM (1 MB L2 per core), in the network, paired at 640x640 / 640x480
/// (`twinchange --threads 2 bench yolo --config s --imgsz 640 --imgsz 640x480 --alternate
/// DIRECT_BAND_FLOATS=98304,196608,49152 --min-seconds 3`): twice as many 0.999 / 1.004, half
/// 1.001 / 0.999 (controls 0.990 / 0.983): level. [`crate::tuning::DIRECT_BAND_FLOATS`]
/// overrides it.
pub(crate) const BAND_FLOATS: usize = 96 * 1024;
/// Scratch floats per band when the layer's packed weights exceed [`BIG_A_BYTES`]: more
/// output rows per pass over the weights, and a smaller share of halo rows padded twice.
/// YOLOv5s's 3x3 s2 layers (`twinchange --threads 2 bench conv --case yolov5s_conv3x3s2
/// --act silu`, interleaved minima): 128->256 on 80x80 3.79-3.88 -> 3.41-3.45 ms, 128->128
/// 1.96-1.99 -> 1.76 ms, 256->512 on 40x40 3.72-3.73 -> 3.63-3.66; the small-weight
/// 32->64 and 64->128 unchanged, so they keep the smaller bands (and their RSS).
/// Session 38 on the Zen 5 VM (1 MB L2 per core), in the network, paired at 640x640 / 640x480
/// (`twinchange --threads 2 bench yolo --config s --imgsz 640 --imgsz 640x480 --alternate
/// DIRECT_BAND_FLOATS_BIG_A=196608,393216 --min-seconds 3`): twice as many 1.018 / 1.002
/// (controls 1.000 / 1.002): level. [`crate::tuning::DIRECT_BAND_FLOATS_BIG_A`] overrides it.
pub(crate) const BAND_FLOATS_BIG_A: usize = 192 * 1024;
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
    if in_place(g) {
        let pp = PhasePlanes { hq: h, wq: w };
        let mut offs = Vec::with_capacity(g.k());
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
    let bands = Bands::new(g, a, h, w, oh, ow);
    let ohw = oh * ow;
    assert!(out.len() >= g.out_c * ohw, "direct conv: output too small");
    let dst = SendPtr(out.as_mut_ptr());
    let band = |bi: usize| {
        let (y0, y1) = bands.range(bi);
        // SAFETY: band `bi` writes rows y0..y1 of every channel of `out` (`[out_c, oh*ow]`,
        // checked above), disjoint from every other band.
        unsafe { bands.run(InputRows::whole(x, h, w), y0, y1, dst.ptr(), ohw, 0, ep) };
    };
    if bands.n > 1 && rayon::current_num_threads() > 1 {
        (0..bands.n).into_par_iter().for_each(band);
    } else {
        (0..bands.n).for_each(band);
    }
}

/// Whether [`forward_chained`] can take a layer's input from a [`RowSource`] (a padded
/// layer: 1x1 stride-1 unpadded ones read their input in place).
pub fn chains(g: &ConvGeom) -> bool {
    !in_place(g)
}

/// The input of a chained convolution, produced a window of rows at a time.
pub trait RowSource: Sync {
    /// Channels, rows and columns of the whole input.
    fn dims(&self) -> (usize, usize, usize);
    /// Rows `r0 .. r1` of every channel into `out`, channel `c` at `out[c * ch_stride ..]`
    /// (`(r1 - r0) * w` floats each), on this thread.
    fn rows(&self, r0: usize, r1: usize, out: &mut [f32], ch_stride: usize);
}

/// A direct convolution as a [`RowSource`]: its output rows computed on demand.
pub struct DirectRows<'a> {
    bands: Bands<'a>,
    x: &'a [f32],
    ep: Epilogue<'a>,
}

impl<'a> DirectRows<'a> {
    /// The padded conv `g` with weights `a` and epilogue `ep` (no residual) on the image
    /// `x` `[in_c, h, w]`, whose output is `oh x ow`.
    ///
    /// # Panics
    /// If `g` reads its input in place (see [`chains`]), `ep` has a residual, or `x` is
    /// short (programming errors).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        g: &'a ConvGeom,
        a: &'a PackedA,
        x: &'a [f32],
        h: usize,
        w: usize,
        oh: usize,
        ow: usize,
        ep: Epilogue<'a>,
    ) -> Self {
        assert!(
            chains(g),
            "DirectRows: a 1x1 stride-1 layer reads its input in place"
        );
        assert!(ep.residual.is_none(), "DirectRows: no residual");
        assert!(x.len() >= g.in_c * h * w, "DirectRows: input too small");
        DirectRows {
            bands: Bands::new(g, a, h, w, oh, ow),
            x,
            ep,
        }
    }
}

impl RowSource for DirectRows<'_> {
    fn dims(&self) -> (usize, usize, usize) {
        (self.bands.g.out_c, self.bands.oh, self.bands.ow)
    }
    fn rows(&self, r0: usize, r1: usize, out: &mut [f32], ch_stride: usize) {
        let b = &self.bands;
        assert!(
            r0 <= r1 && r1 <= b.oh,
            "DirectRows: rows {r0}..{r1} of {}",
            b.oh
        );
        assert!(
            r1 == r0
                || (ch_stride >= (r1 - r0) * b.ow
                    && out.len() >= (b.g.out_c - 1) * ch_stride + (r1 - r0) * b.ow),
            "DirectRows: output too small"
        );
        // In steps of this layer's own band height, so its padded band stays L2-sized.
        let step = b.oh.div_ceil(b.n).max(1);
        let x = InputRows::whole(self.x, b.h, b.w);
        let mut y = r0;
        while y < r1 {
            let y1 = (y + step).min(r1);
            // SAFETY: rows y..y1 of every channel lie inside `out` (checked above; row r0
            // is at offset 0), which this call borrows mutably.
            unsafe { b.run(x, y, y1, out.as_mut_ptr(), ch_stride, r0, &self.ep) };
            y = y1;
        }
    }
}

/// A 1x1 stride-1 unpadded conv as a [`RowSource`]: its output rows (pixel runs of the
/// plane) computed on demand by the packed GEMM on this thread.
pub struct PointwiseRows<'a> {
    a: &'a PackedA,
    x: &'a [f32],
    h: usize,
    w: usize,
    ep: Epilogue<'a>,
}

impl<'a> PointwiseRows<'a> {
    /// Weights `a` (`[out_c, in_c]`), image `x` `[in_c, h, w]`, epilogue `ep` (no residual).
    ///
    /// # Panics
    /// If `ep` has a residual or `x` is short (programming errors).
    pub fn new(a: &'a PackedA, x: &'a [f32], h: usize, w: usize, ep: Epilogue<'a>) -> Self {
        assert!(ep.residual.is_none(), "PointwiseRows: no residual");
        assert!(x.len() >= a.k() * h * w, "PointwiseRows: input too small");
        PointwiseRows { a, x, h, w, ep }
    }
}

impl RowSource for PointwiseRows<'_> {
    fn dims(&self) -> (usize, usize, usize) {
        (self.a.m(), self.h, self.w)
    }
    fn rows(&self, r0: usize, r1: usize, out: &mut [f32], ch_stride: usize) {
        let (m, hw) = (self.a.m(), self.h * self.w);
        assert!(
            r0 <= r1 && r1 <= self.h,
            "PointwiseRows: rows {r0}..{r1} of {}",
            self.h
        );
        let n = (r1 - r0) * self.w;
        if n == 0 {
            return;
        }
        assert!(
            ch_stride >= n && out.len() >= (m - 1) * ch_stride + n,
            "PointwiseRows: output too small"
        );
        // Columns r0*w .. r1*w of B = X[in_c, h*w]; no residual, so the epilogue's column
        // index may start at the run.
        let b = &self.x[r0 * self.w..(self.a.k() - 1) * hw + r1 * self.w];
        // SAFETY: `out` holds the m x n product at leading dimension `ch_stride` (checked)
        // and is borrowed mutably.
        unsafe {
            kernels::sgemm_packed_serial(self.a, n, b, hw, out.as_mut_ptr(), ch_stride, &self.ep)
        };
    }
}

/// [`forward`] for a layer whose input comes from `src` (the previous layer's output, never
/// materialised whole): each task takes a run of consecutive bands, produces the input rows
/// they read into a window of its own (the rows two neighbouring bands share are kept, not
/// produced twice) and pads and multiplies them while they are in its L2. The output of a
/// stem-like layer (YOLOv5's 6x6 s2 conv, 13 MB at 640) then never goes to memory and back.
///
/// # Panics
/// If `g` is a 1x1 stride-1 unpadded layer (see [`chains`]), the shapes disagree, or `out`
/// is too small.
#[allow(clippy::too_many_arguments)]
pub fn forward_chained(
    g: &ConvGeom,
    a: &PackedA,
    src: &dyn RowSource,
    oh: usize,
    ow: usize,
    out: &mut [f32],
    ep: &Epilogue,
) {
    assert!(
        chains(g),
        "forward_chained: a 1x1 stride-1 layer reads its input in place"
    );
    let (c, h, w) = src.dims();
    assert_eq!(c, g.in_c, "forward_chained: input channels");
    let bands = Bands::new(g, a, h, w, oh, ow);
    let ohw = oh * ow;
    assert!(
        out.len() >= g.out_c * ohw,
        "forward_chained: output too small"
    );
    let cap = (0..bands.n)
        .map(|bi| {
            let (y0, y1) = bands.range(bi);
            let (lo, hi) = bands.input_rows(y0, y1);
            hi - lo
        })
        .max()
        .unwrap_or(0)
        .max(1);
    let tasks = rayon::current_num_threads().min(bands.n).max(1);
    let dst = SendPtr(out.as_mut_ptr());
    let task = |t: usize| {
        let (b0, b1) = (bands.n * t / tasks, bands.n * (t + 1) / tasks);
        let cs = cap * w;
        with_scratch(c * cs, |win| {
            // The window holds input rows wlo..whi.
            let (mut wlo, mut whi) = (0usize, 0usize);
            for bi in b0..b1 {
                let (y0, y1) = bands.range(bi);
                let (lo, hi) = bands.input_rows(y0, y1);
                if lo < whi && lo >= wlo {
                    // Keep the rows this band shares with the last one.
                    let (s0, n) = ((lo - wlo) * w, (whi - lo) * w);
                    if s0 > 0 {
                        for ch in 0..c {
                            win.copy_within(ch * cs + s0..ch * cs + s0 + n, ch * cs);
                        }
                    }
                    wlo = lo;
                } else {
                    (wlo, whi) = (lo, lo);
                }
                if hi > whi {
                    src.rows(whi, hi, &mut win[(whi - wlo) * w..], cs);
                    whi = hi;
                }
                let x = InputRows {
                    data: win,
                    row0: wlo,
                    rows: whi - wlo,
                    ch_stride: cs,
                };
                // SAFETY: band `bi` writes rows y0..y1 of every channel of `out` (checked
                // above), disjoint from every other band.
                unsafe { bands.run(x, y0, y1, dst.ptr(), ohw, 0, ep) };
            }
        })
    };
    if tasks > 1 {
        (0..tasks).into_par_iter().for_each(task);
    } else {
        task(0);
    }
}

/// How a padded layer splits into bands of output rows, and what each band needs.
struct Bands<'a> {
    g: &'a ConvGeom,
    a: &'a PackedA,
    h: usize,
    w: usize,
    oh: usize,
    ow: usize,
    /// Number of bands; a band has `oh / n` rows (`short`) or one more.
    n: usize,
    short: usize,
    halo: usize,
    /// Rows narrower than their vectors are multiplied joined end to end (see `new`).
    wide: bool,
    wq_al: usize,
    per_row: usize,
    /// Tap offsets for a band of `short` rows and of `short + 1`.
    offs: Vec<usize>,
    offs_long: Vec<usize>,
}

impl<'a> Bands<'a> {
    fn new(g: &'a ConvGeom, a: &'a PackedA, h: usize, w: usize, oh: usize, ow: usize) -> Self {
        let full = PhasePlanes::new(g, oh, ow);
        let halo = (g.kh - 1) / g.sh;
        let threads = rayon::current_num_threads();
        let band_floats = if a.bytes() > BIG_A_BYTES {
            crate::tuning::DIRECT_BAND_FLOATS_BIG_A.get()
        } else {
            crate::tuning::DIRECT_BAND_FLOATS.get()
        }
        .max(1);
        let want = full.len(g).div_ceil(band_floats).max(2 * threads);
        let n = want
            .div_ceil(threads)
            .saturating_mul(threads)
            .clamp(1, oh.max(1));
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
        // And rows whose vectors split into tiles with a one-vector tile among them, for
        // kernels larger than 1x1 on families whose tile is wider than a vector (AVX2's 16
        // columns: 40 columns are five vectors, tiles 1 + 2 + 2): the one-vector tile runs
        // its FMA chains at about half speed, which costs more than the joined rows' dropped
        // columns (YOLOv5s's 3x3 s2 128->256 and 256->512 to 40 and 20 columns). Long rows
        // keep their tiles (one short tile among many).
        let (_, nr) = a.family().tile();
        let vecs = ow.div_ceil(lanes);
        let tpr = ow.div_ceil(nr.max(lanes));
        let single = spatial && nr > lanes && vecs < 2 * tpr && vecs <= 9;
        let wide = oh > 1 && (fill || (ow <= lanes && spatial) || single);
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
        let per_row = g.in_c * phases(g).0 * phases(g).1 * wq_al;
        let short = oh / n;
        // Bands have `short` or `short + 1` rows: the two tap-offset tables, made once.
        let table = |rows: usize| {
            let mut o = Vec::with_capacity(g.k());
            offsets(
                g,
                PhasePlanes {
                    hq: rows + halo,
                    wq: wq_al,
                },
                &mut o,
            );
            o
        };
        Bands {
            g,
            a,
            h,
            w,
            oh,
            ow,
            n,
            short,
            halo,
            wide,
            wq_al,
            per_row,
            offs: table(short),
            offs_long: table(short + 1),
        }
    }

    fn plane_of(&self, rows: usize) -> PhasePlanes {
        PhasePlanes {
            hq: rows + self.halo,
            wq: self.wq_al,
        }
    }

    /// Output rows of band `bi`.
    fn range(&self, bi: usize) -> (usize, usize) {
        (self.oh * bi / self.n, self.oh * (bi + 1) / self.n)
    }

    /// The image rows (clipped to the image) that padding the band of output rows
    /// `y0 .. y1` reads: every phase plane's `y1 - y0 + halo` rows (one more than the taps
    /// use in some planes).
    fn input_rows(&self, y0: usize, y1: usize) -> (usize, usize) {
        let g = self.g;
        if y0 >= y1 {
            return (0, 0);
        }
        let hq = y1 - y0 + self.halo;
        let lo = (y0 * g.sh).saturating_sub(g.ph);
        let hi = ((y0 + hq - 1) * g.sh + phases(g).0)
            .saturating_sub(g.ph)
            .min(self.h);
        (lo.min(hi), hi)
    }

    /// Output rows `y0 .. y1` (at most one band's worth) from the image rows in `x`, on
    /// this thread: channel `o`'s row `y` goes to `dst[o * ldc + (y - dst_row0) * ow]`.
    ///
    /// # Safety
    /// Those rows of `dst` must be valid for writes and not accessed by anyone else
    /// meanwhile; with a residual in `ep`, `dst` must be the whole output (`dst_row0` 0,
    /// `ldc` `oh * ow`).
    #[allow(clippy::too_many_arguments)]
    unsafe fn run(
        &self,
        x: InputRows,
        y0: usize,
        y1: usize,
        dst: *mut f32,
        ldc: usize,
        dst_row0: usize,
        ep: &Epilogue,
    ) {
        if y0 == y1 {
            return;
        }
        let (g, ow) = (self.g, self.ow);
        assert!(
            ep.residual.is_none() || (dst_row0 == 0 && ldc == self.oh * ow),
            "direct conv: a residual needs the whole output"
        );
        let pp = self.plane_of(y1 - y0);
        // SAFETY (the three calls): forwarded from the caller.
        if y1 - y0 == self.short {
            unsafe { self.run_with(&self.offs, x, y0, y1, pp, dst, ldc, dst_row0, ep) };
        } else if y1 - y0 == self.short + 1 {
            unsafe { self.run_with(&self.offs_long, x, y0, y1, pp, dst, ldc, dst_row0, ep) };
        } else {
            // A chained layer's rows come in runs of any length (`DirectRows`): their tap
            // offsets in a per-thread table, reused from call to call.
            thread_local! {
                static OFFS: std::cell::Cell<Vec<usize>> = const { std::cell::Cell::new(Vec::new()) };
            }
            let mut offs = OFFS.take();
            offsets(g, pp, &mut offs);
            unsafe { self.run_with(&offs, x, y0, y1, pp, dst, ldc, dst_row0, ep) };
            OFFS.set(offs);
        }
    }

    /// [`Bands::run`] with the band's tap offsets.
    ///
    /// # Safety
    /// As [`Bands::run`].
    #[allow(clippy::too_many_arguments)]
    unsafe fn run_with(
        &self,
        offs: &[usize],
        x: InputRows,
        y0: usize,
        y1: usize,
        pp: PhasePlanes,
        dst: *mut f32,
        ldc: usize,
        dst_row0: usize,
        ep: &Epilogue,
    ) {
        let (g, a, ow) = (self.g, self.a, self.ow);
        with_scratch(self.per_row * pp.hq, |buf| {
            {
                let _s = crate::nn::profile::span(|| "  direct: pad + phase split".into());
                pad_band(g, x, self.h, self.w, y0, pp, buf);
            }
            let _s = crate::nn::profile::span(|| "  direct: gemm".into());
            if self.wide {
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
                            // SAFETY: row y0 + r of channel o belongs to this call (the
                            // caller's contract).
                            let d = unsafe {
                                std::slice::from_raw_parts_mut(
                                    dst.add(o * ldc + (y0 + r - dst_row0) * ow),
                                    ow,
                                )
                            };
                            let src = &stage[o * cols + r * pp.wq..o * cols + r * pp.wq + ow];
                            kernels::epilogue_row(d, src, o, j0, ep);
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
            // SAFETY: rows y0..y1 of every channel at `dst` (leading dimension `ldc`) are
            // this call's (the caller's contract).
            unsafe {
                kernels::sgemm_packed_rows_serial(a, &b, dst.add((y0 - dst_row0) * ow), ldc, &bep)
            };
        });
    }
}
