//! Winograd F(4x4, 3x3) for 3x3 stride-1 convolutions (Lavin & Gray 2016).
//!
//! Each 4x4 output tile comes from a 6x6 input tile: `Y = A^T [ (G g G^T) .* (B^T d B) ] A`.
//! The 36 element-wise products over all channels become 36 independent GEMMs
//! `M[xi] (out_c x T) = U[xi] (out_c x in_c) * V[xi] (in_c x T)`, T = tiles per image, 4x fewer
//! multiply-adds than direct convolution. `U` is made from the packed 3x3 weights per call (see
//! [`WinogradF43`]); the input transform writes `V` channel by channel into a position-major
//! layout (`[xi][c][T]`, rows padded to whole cache lines, so each GEMM reads its B as one
//! contiguous block: `v_row_len`), the output transform fuses bias, activation and residual.
//! Transforms run vectorised across the tiles of one tile row; channels run in parallel.
//!
//! Points 0, +-1, +-2 (and infinity): f32 error stays around 1e-6 relative for the layer sizes
//! of ResNet-18 and YOLOv5 (tested against the direct reference and torch).

use super::ConvGeom;
use crate::nn::kernels::{self, Epilogue, PackedA};
use crate::nn::layers::{with_scratch, with_small_scratch};
use rayon::prelude::*;

/// How one layer's F(4,3) weights `U = G g G^T` are made: never kept, always from the
/// layer's packed 3x3 weights (the `w_packed` of [`WinogradF43::forward`]), per call.
#[derive(Clone, Copy, Debug)]
pub struct WinogradF43 {
    in_c: usize,
    out_c: usize,
    /// All 36 matrices at once into a pooled scratch buffer at the start of each call (small
    /// layers: 126 multiply-adds per weight, about 0.03 ms for 64->64), then the GEMMs as if kept;
    /// otherwise per block of output channels and tile row inside the GEMMs ("streamed").
    whole: bool,
}

/// `U` as the GEMMs get it.
#[derive(Clone, Copy)]
enum UForm<'a> {
    /// All 36 position matrices, each the `ceil(out_c / MR)` packed panels of `[out_c,
    /// in_c]`, position `xi` at `xi * stride`.
    Whole {
        u: &'a [f32],
        stride: usize,
        family: kernels::Family,
    },
    /// Made block by block from the layer's packed 3x3 weights.
    Streamed(&'a PackedA),
}

/// Floats of the six `U` matrices of one block of output channels (one tile row) that
/// streamed weights ([`WinogradF43::new`]) are made in: 384 KB, in L2 with the positions'
/// `V` while the GEMMs read them. Each `V` is read from L2 once per block, so the blocks are
/// as wide as that allows (128 channels of 128 inputs, 64 of 256); measured (`twinchange
/// --threads 2 bench conv --case yolov5s_c3_bottleneck_3x3_128`, minima): blocks of 32 / 64
/// / 128 channels 1.15 / 1.11 / 0.93 ms (weights kept transformed, as before: 0.84).
/// Session 38 on the Zen 5 VM (1 MB L2 per core), in the network, paired at 640x640 / 640x480
/// (`twinchange --threads 2 bench yolo --config s --imgsz 640 --imgsz 640x480 --alternate
/// WINOGRAD_STREAM_BLOCK_FLOATS=98304,196608 --min-seconds 3`): twice as many 1.004 / 1.007
/// (controls 1.007 / 1.011): level. [`crate::tuning::WINOGRAD_STREAM_BLOCK_FLOATS`] overrides
/// it.
pub(crate) const STREAM_BLOCK_FLOATS: usize = 96 * 1024;

/// `G g` for one 3-vector: the 6 rows of the kernel transform.
#[inline]
pub(super) fn g_col(g0: f64, g1: f64, g2: f64) -> [f64; 6] {
    [
        g0 / 4.0,
        -(g0 + g1 + g2) / 6.0,
        -(g0 - g1 + g2) / 6.0,
        g0 / 24.0 + g1 / 12.0 + g2 / 6.0,
        g0 / 24.0 - g1 / 12.0 + g2 / 6.0,
        g2,
    ]
}

impl WinogradF43 {
    /// The F(4,3) form of a 3x3 `in_c -> out_c` layer: with `whole`, `U` is made whole at
    /// the start of each call (its `36 * in_c * out_c` floats from the scratch pool, so
    /// only for small layers); otherwise streamed: per block of output channels and tile
    /// row, each block used by the GEMMs while it is in L2: no memory beyond the layer's
    /// own weights, 126 multiply-adds per weight and call (5-20% of the GEMMs' on YOLOv5
    /// maps), and 4x less weight traffic than kept transformed weights.
    pub fn new(in_c: usize, out_c: usize, whole: bool) -> WinogradF43 {
        WinogradF43 { in_c, out_c, whole }
    }

    /// Run `f` with this call's `U` made from `w`, the layer's packed 3x3 weights.
    fn with_u<R>(&self, w: &PackedA, f: impl FnOnce(UForm) -> R) -> R {
        let (ic, oc) = (self.in_c, self.out_c);
        assert!(
            w.m() == oc && w.k() == 9 * ic,
            "winograd_f43: weights {}x{} for a {ic}->{oc} 3x3 layer",
            w.m(),
            w.k()
        );
        if !self.whole {
            return f(UForm::Streamed(w));
        }
        let (mr, _) = w.family().tile();
        let panels = oc.div_ceil(mr);
        let (panel, stride) = (9 * ic * mr, panels * ic * mr);
        let src = w.data();
        with_scratch(36 * stride, |u| {
            let span = crate::nn::profile::span(|| "  winograd: weight transform".into());
            // Tile row r makes positions r*6 .. r*6+6: one contiguous chunk per row.
            let row = |(r, ur): (usize, &mut [f32])| {
                for q in 0..panels {
                    let s = &src[q * panel..(q + 1) * panel];
                    transform_row(s, mr, ic, r, &mut ur[q * ic * mr..], stride);
                }
            };
            if 36 * stride >= 1 << 18 && rayon::current_num_threads() > 1 {
                u.par_chunks_mut(6 * stride).enumerate().for_each(row);
            } else {
                u.chunks_mut(6 * stride).enumerate().for_each(row);
            }
            drop(span);
            f(UForm::Whole {
                u,
                stride,
                family: w.family(),
            })
        })
    }

    /// The 36 products `M[xi] = U[xi] V[xi]` (`M[xi]` is `out_c x t` at `xi * out_c * t`;
    /// `V[xi]` is `in_c` rows of `t` at `xi * in_c * tp`, row `c` at `offs[c] = c * tp`:
    /// see [`v_row_len`]), over the threads if `parallel`.
    #[allow(clippy::too_many_arguments)]
    fn gemms(
        &self,
        uf: UForm,
        v: &[f32],
        t: usize,
        tp: usize,
        offs: &[usize],
        m: &mut [f32],
        parallel: bool,
    ) {
        let (ic, oc) = (self.in_c, self.out_c);
        let none = Epilogue::default();
        let b_at = |xi: usize| kernels::RowsB {
            data: &v[xi * ic * tp..],
            offs,
            rows: 1,
            cols: t,
            row_stride: t,
        };
        let (u, stride, family) = match uf {
            UForm::Streamed(w) => return self.gemms_streamed(w, &b_at, t, m, parallel),
            UForm::Whole { u, stride, family } => (u, stride, family),
        };
        let a_at = |xi: usize| &u[xi * stride..(xi + 1) * stride];
        if parallel {
            m.par_chunks_mut(oc * t).enumerate().for_each(|(xi, mx)| {
                kernels::sgemm_panels_rows(family, a_at(xi), oc, ic, &b_at(xi), mx, t, &none);
            });
        } else {
            for (xi, mx) in m.chunks_exact_mut(oc * t).enumerate() {
                // SAFETY: `mx` is this position's `oc x t` block of M, borrowed mutably.
                unsafe {
                    kernels::sgemm_panels_rows_serial(
                        family,
                        a_at(xi),
                        oc,
                        ic,
                        &b_at(xi),
                        mx.as_mut_ptr(),
                        t,
                        &none,
                    )
                };
            }
        }
    }

    /// [`WinogradF43::gemms`] with `U` made from `w` per block of output channels and tile
    /// row: the block's six `U` of row `r` (panels in `w`'s layout) are transformed into a
    /// per-thread buffer and multiplied at once. Blocks run in parallel.
    fn gemms_streamed<'v>(
        &self,
        w: &PackedA,
        b_at: &(dyn Fn(usize) -> kernels::RowsB<'v> + Sync),
        t: usize,
        m: &mut [f32],
        parallel: bool,
    ) {
        let (ic, oc) = (self.in_c, self.out_c);
        assert!(m.len() >= 36 * oc * t);
        let family = w.family();
        let (mr, _) = family.tile();
        let panel = 9 * ic * mr;
        let panels = oc.div_ceil(mr);
        let per_block = (crate::tuning::WINOGRAD_STREAM_BLOCK_FLOATS.get() / (6 * ic * mr)).max(1);
        let blocks = panels.div_ceil(per_block);
        let src = w.data();
        let mp = crate::nn::SendPtr(m.as_mut_ptr());
        let none = Epilogue::default();
        // Work units: (block, tile row r) pairs, each the six U of its row for its block
        // of output channels and their six GEMMs (fine enough to balance two cores), in
        // row-major order: consecutive units share the six positions' V (`in_c x t` each),
        // which stays in L2 from one block to the next, and each thread of a split reads
        // about its share of V instead of all of it. YOLOv5s 256->256 on 20x20 (five
        // blocks; `twinchange --threads 2 bench conv --case yolov5s_c3_bottleneck_3x3_256
        // --act silu --rotate 4`, minima of five interleaved rounds): 1.52 -> 1.36 ms, at
        // 640x480 1.38 -> 1.25; 128->128 on 40x40 (two blocks) 1.13 -> 1.11; one thread
        // level. In the network (`bench yolo --config s --profile`, two pairs) the two
        // 20x20 layers 3.72 / 3.81 -> 3.41 / 3.38 ms per pass.
        let unit = |un: usize| {
            let (bk, r) = (un % blocks, un / blocks);
            let (q0, q1) = (bk * per_block, ((bk + 1) * per_block).min(panels));
            let np = q1 - q0;
            let (i0, i1) = (q0 * mr, (q1 * mr).min(oc));
            let us = np * ic * mr;
            with_small_scratch(6 * us, |u| {
                for (j, q) in (q0..q1).enumerate() {
                    transform_row(
                        &src[q * panel..(q + 1) * panel],
                        mr,
                        ic,
                        r,
                        &mut u[j * ic * mr..],
                        us,
                    );
                }
                for s in 0..6 {
                    let xi = r * 6 + s;
                    // SAFETY: rows i0..i1 of M[xi] lie inside `m` (asserted); units write
                    // disjoint (rows, position) blocks.
                    unsafe {
                        kernels::sgemm_panels_rows_serial(
                            family,
                            &u[s * us..(s + 1) * us],
                            i1 - i0,
                            ic,
                            &b_at(xi),
                            mp.ptr().add(xi * oc * t + i0 * t),
                            t,
                            &none,
                        )
                    };
                }
            });
        };
        if parallel && rayon::current_num_threads() > 1 {
            (0..6 * blocks).into_par_iter().for_each(unit);
        } else {
            (0..6 * blocks).for_each(unit);
        }
    }

    /// One image: `x` `[in_c, h, w]` into `out` `[out_c, oh, ow]` (stride 1, pad `g.ph/pw`),
    /// `w_packed` the layer's packed 3x3 weights `[out_c, in_c * 9]` that `U` is made from.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        g: &ConvGeom,
        w_packed: &PackedA,
        x: &[f32],
        h: usize,
        w: usize,
        oh: usize,
        ow: usize,
        out: &mut [f32],
        ep: &Epilogue,
    ) {
        self.with_u(w_packed, |uf| {
            self.forward_u(g, uf, x, h, w, oh, ow, out, ep)
        })
    }

    /// [`WinogradF43::forward`] with this call's `U`.
    #[allow(clippy::too_many_arguments)]
    fn forward_u(
        &self,
        g: &ConvGeom,
        uf: UForm,
        x: &[f32],
        h: usize,
        w: usize,
        oh: usize,
        ow: usize,
        out: &mut [f32],
        ep: &Epilogue,
    ) {
        let (th, tw) = (oh.div_ceil(4), ow.div_ceil(4));
        // Columns of V and M: tile (ty, tx) at ty * ts + tx. With one spare tile per tile
        // row (ts = tw + 1, see `input_transform_body`) unless that costs the GEMMs more than
        // 1/8 extra vectors of columns; compact (ts = tw) then (4x4 tiles: 16 vs 20 columns).
        let lanes = kernels::family().lanes();
        let ts = if (th * (tw + 1)).div_ceil(lanes) * 8 <= (th * tw).div_ceil(lanes) * 9 {
            tw + 1
        } else {
            tw
        };
        let t = th * ts;
        let (ic, oc) = (self.in_c, self.out_c);
        let bands = band_count(t, th, rayon::current_num_threads());
        if bands > 1 {
            return self.forward_bands(g, uf, x, h, w, oh, ow, ts, bands, out, ep);
        }
        let tp = v_row_len(t);
        with_scratch(ic * 36 * tp + 36 * oc * t, |buf| {
            let (v, m) = buf.split_at_mut(ic * 36 * tp);
            // Input transform, one channel per task.
            let span = crate::nn::profile::span(|| "  winograd: input transform".into());
            let vp = crate::nn::SendPtr(v.as_mut_ptr());
            let tr_in = |c: usize| {
                let plane = &x[c * h * w..(c + 1) * h * w];
                let len = input_scratch_len(th, tw);
                // SAFETY: channel c's 36 rows of `v` (`V` position-major, see
                // `v_row_len`), written by this task only.
                let rows = unsafe { VRows::of_channel(vp, c, ic, t, tp) };
                with_small_scratch(len, |s| {
                    input_transform(plane, h, w, g.ph, g.pw, 0, th, tw, ts, rows, s)
                });
            };
            if rayon::current_num_threads() > 1 && ic > 1 {
                (0..ic).into_par_iter().for_each(tr_in);
            } else {
                (0..ic).for_each(tr_in);
            }
            drop(span);
            // 36 GEMMs.
            let span = crate::nn::profile::span(|| "  winograd: 36 gemms".into());
            // B = V[xi] (`[c][T]`, rows `tp` apart) is read in place: no packing.
            let offs: Vec<usize> = (0..ic).map(|c| c * tp).collect();
            self.gemms(uf, v, t, tp, &offs, m, true);
            drop(span);
            // Output transform with the fused epilogue, one output channel per task.
            let _span = crate::nn::profile::span(|| "  winograd: output transform".into());
            let m = &*m;
            let ohw = oh * ow;
            let tr_out = |o: usize, op: &mut [f32]| {
                with_small_scratch(40 * t, |s| {
                    output_transform(m, o, oc, t, th, tw, ts, 0, oh, ow, op, ep, s)
                });
            };
            if rayon::current_num_threads() > 1 && oc > 1 {
                out.par_chunks_mut(ohw)
                    .enumerate()
                    .for_each(|(o, op)| tr_out(o, op));
            } else {
                out.chunks_mut(ohw)
                    .enumerate()
                    .for_each(|(o, op)| tr_out(o, op));
            }
        });
    }
}

/// Tiles per band that [`band_count`] aims at: enough GEMM columns (about three 16-lane
/// vectors) that the 36 products per band stay efficient.
const BAND_TILES: usize = 52;

/// Bands of tile rows to run [`WinogradF43::forward`] in (`t` tiles in `th` tile rows).
/// Banded, V and M of a band (`(in_c + out_c) * 36 * tiles` floats: 0.7 MB for 52 tiles
/// of a 64-channel layer) stay in one core's L2 between the input transform, the GEMMs and
/// the output transform, instead of going to L3 and back between those phases. Bands of
/// about [`BAND_TILES`] tiles but no fewer than one tile row (wide maps: one row per band),
/// their count a multiple of `threads` (bands differ by at most one tile row) and at least
/// two per thread (balance); otherwise 1: the whole map at once, each phase split over the
/// threads. (Wide maps ran unbanded until session 23, their V and M of the whole map going
/// through L3: YOLOv5s at 1280, 32->32 on 320x320, 2 threads, `bench conv --case
/// yolov5s_1280_c3_bottleneck_3x3_32 --act silu --rotate 4`, medians 8.6-9.9 -> 7.6-7.9 ms.) Measured (`twinchange bench conv --algo
/// winograd_f43`, medians): ResNet-18 layer1 64->64 on 56x56, 1 thread 0.96 -> 0.58 ms, 2
/// threads 0.40 -> 0.33 (4 bands); YOLOv5s 64->64 on 80x80, 1.71 -> 1.07 and 0.73 -> 0.65
/// (8 bands); narrower bands (YOLOv5n 64->64 on 40x40 in 4 bands of 27 tiles, 2 threads)
/// were slower than one.
fn band_count(t: usize, th: usize, threads: usize) -> usize {
    let nb = ((t / BAND_TILES).min(th)) / threads * threads;
    if nb >= 2 * threads { nb } else { 1 }
}

impl WinogradF43 {
    /// [`WinogradF43::forward`] in `bands` bands of tile rows, one task each: its input
    /// transform, 36 GEMMs and output transform run back to back on one core, so V and M
    /// (sized to fit its L2) never leave it. Tiles per row `ts` as in `forward`.
    #[allow(clippy::too_many_arguments)]
    fn forward_bands(
        &self,
        g: &ConvGeom,
        uf: UForm,
        x: &[f32],
        h: usize,
        w: usize,
        oh: usize,
        ow: usize,
        ts: usize,
        bands: usize,
        out: &mut [f32],
        ep: &Epilogue,
    ) {
        let (th, tw) = (oh.div_ceil(4), ow.div_ceil(4));
        let (ic, oc) = (self.in_c, self.out_c);
        let ohw = oh * ow;
        assert!(out.len() >= oc * ohw && x.len() >= ic * h * w);
        let dst = crate::nn::SendPtr(out.as_mut_ptr());
        // B row offsets (channel c of V[xi] at c * tp) for the two band heights, made once.
        let short = th / bands;
        let offs_of =
            |rows: usize| -> Vec<usize> { (0..ic).map(|c| c * v_row_len(rows * ts)).collect() };
        let (offs_short, offs_long) = (offs_of(short), offs_of(short + 1));
        let band = |b: usize| {
            let (ty0, ty1) = (th * b / bands, th * (b + 1) / bands);
            let rows = ty1 - ty0;
            let tt = rows * ts;
            let tp = v_row_len(tt);
            with_scratch(36 * ic * tp + 36 * oc * tt, |buf| {
                let (v, m) = buf.split_at_mut(ic * 36 * tp);
                {
                    let _s = crate::nn::profile::span(|| "  winograd: input transform".into());
                    let len = input_scratch_len(rows, tw);
                    let vp = crate::nn::SendPtr(v.as_mut_ptr());
                    with_small_scratch(len, |s| {
                        // The band's input rows of channel `c` (`iy0 .. iy1`), prefetched
                        // one channel ahead: 12 rows of 80 floats per channel for 64->64 on
                        // 80x80, short runs 25 KB apart (see `kernels::prefetch_l2`).
                        let iy0 = (4 * ty0).saturating_sub(g.ph).min(h);
                        let iy1 = (4 * ty1 + 2).saturating_sub(g.ph).min(h);
                        let band_rows = |c: usize| &x[c * h * w + iy0 * w..c * h * w + iy1 * w];
                        for c in 0..ic {
                            if c + 1 < ic {
                                kernels::prefetch_l2(band_rows(c + 1));
                            }
                            let plane = &x[c * h * w..(c + 1) * h * w];
                            // SAFETY: channel c's rows of this band's `v`, this task's own.
                            let vr = unsafe { VRows::of_channel(vp, c, ic, tt, tp) };
                            input_transform(plane, h, w, g.ph, g.pw, ty0, rows, tw, ts, vr, s);
                        }
                    });
                }
                {
                    let _s = crate::nn::profile::span(|| "  winograd: 36 gemms".into());
                    let offs = if rows == short {
                        &offs_short
                    } else {
                        &offs_long
                    };
                    self.gemms(uf, v, tt, tp, offs, m, false);
                }
                let _s = crate::nn::profile::span(|| "  winograd: output transform".into());
                let m = &*m;
                let (oy0, oy1) = (4 * ty0, (4 * ty1).min(oh));
                with_small_scratch(40 * tt, |s| {
                    for o in 0..oc {
                        // SAFETY: rows oy0..oy1 of plane o lie inside `out` (asserted);
                        // bands write disjoint rows.
                        let op = unsafe {
                            std::slice::from_raw_parts_mut(
                                dst.ptr().add(o * ohw + oy0 * ow),
                                (oy1 - oy0) * ow,
                            )
                        };
                        output_transform(m, o, oc, tt, rows, tw, ts, oy0, oy1 - oy0, ow, op, ep, s);
                    }
                });
            });
        };
        (0..bands).into_par_iter().for_each(band);
    }
}

super::multiversion! {
    /// Row `r` of `U = G g G^T` for one panel of packed 3x3 weights: `src` is the panel
    /// (`[in_c][9][mr]`, a packed `[out, in_c * 9]` panel of `mr` rows), and position
    /// `r * 6 + s` goes to `dst[s * stride ..]` as a packed `[in_c][mr]` panel.
    fn transform_row => transform_row_body(
        src: &[f32], mr: usize, ic: usize, r: usize, dst: &mut [f32], stride: usize,
    )
}

#[inline(always)]
fn transform_row_body(src: &[f32], mr: usize, ic: usize, r: usize, dst: &mut [f32], stride: usize) {
    assert!(src.len() >= 9 * ic * mr && dst.len() >= 5 * stride + ic * mr);
    // `P` rows of the panel per step, `N = P * MR` lanes: a whole number of vectors where
    // the panel height is not one (8 rows on AVX-512: two rows, 16 lanes; 6 on AVX2: four
    // rows, three 8-lane vectors); the last rows of the panel one at a time.
    macro_rules! rows {
        ($mr:literal, $n:literal) => {{
            let main = ic / ($n / $mr) * ($n / $mr);
            match r {
                0 => transform_rows::<$mr, $n, 0>(src, 0, main, dst, stride),
                1 => transform_rows::<$mr, $n, 1>(src, 0, main, dst, stride),
                2 => transform_rows::<$mr, $n, 2>(src, 0, main, dst, stride),
                3 => transform_rows::<$mr, $n, 3>(src, 0, main, dst, stride),
                4 => transform_rows::<$mr, $n, 4>(src, 0, main, dst, stride),
                _ => transform_rows::<$mr, $n, 5>(src, 0, main, dst, stride),
            }
            if main < ic {
                match r {
                    0 => transform_rows::<$mr, $mr, 0>(src, main, ic, dst, stride),
                    1 => transform_rows::<$mr, $mr, 1>(src, main, ic, dst, stride),
                    2 => transform_rows::<$mr, $mr, 2>(src, main, ic, dst, stride),
                    3 => transform_rows::<$mr, $mr, 3>(src, main, ic, dst, stride),
                    4 => transform_rows::<$mr, $mr, 4>(src, main, ic, dst, stride),
                    _ => transform_rows::<$mr, $mr, 5>(src, main, ic, dst, stride),
                }
            }
        }};
    }
    match mr {
        4 => rows!(4, 16),
        6 => rows!(6, 24),
        8 => rows!(8, 16),
        // Every family's panels have 4, 6 or 8 rows (`kernels::*::MR`).
        _ => unreachable!("winograd_f43: no weight transform for {mr}-row panels"),
    }
}

/// [`transform_row_body`] for panels of `MR` rows, tile row `R`, inputs `i0 .. i1` (a
/// multiple of `N / MR` of them), `N / MR` inputs per step in vectors of `N` lanes: the
/// `N` values of a tap are `N / MR` runs of `MR`, and the six outputs of a step are
/// contiguous runs of `N` in the packed `[in_c][MR]` panels.
#[inline(always)]
fn transform_rows<const MR: usize, const N: usize, const R: usize>(
    src: &[f32],
    i0: usize,
    i1: usize,
    dst: &mut [f32],
    stride: usize,
) {
    let p = N / MR;
    let mut i = i0;
    while i < i1 {
        let g = &src[i * 9 * MR..(i + p) * 9 * MR];
        let tap = |k: usize| -> [f32; N] {
            let mut x = [0.0f32; N];
            for q in 0..p {
                x[q * MR..(q + 1) * MR].copy_from_slice(&g[(q * 9 + k) * MR..(q * 9 + k + 1) * MR]);
            }
            x
        };
        // t[b] = row R of G applied down column b (ky), then U[R][s] = t G^T.
        let mut t = [[0.0f32; N]; 3];
        for (b, tb) in t.iter_mut().enumerate() {
            let (x0, x1, x2) = (tap(b), tap(3 + b), tap(6 + b));
            for l in 0..N {
                tb[l] = g_row(R, x0[l], x1[l], x2[l]);
            }
        }
        let mut u = [[0.0f32; N]; 6];
        for l in 0..N {
            let v = g6(t[0][l], t[1][l], t[2][l]);
            for s in 0..6 {
                u[s][l] = v[s];
            }
        }
        for (s, us) in u.iter().enumerate() {
            dst[s * stride + i * MR..s * stride + i * MR + N].copy_from_slice(us);
        }
        i += p;
    }
}

/// Row `r` of `G (x0, x1, x2)^T` (F(4,3)'s kernel transform, as [`g_col`] in f32).
#[inline(always)]
fn g_row(r: usize, x0: f32, x1: f32, x2: f32) -> f32 {
    match r {
        0 => x0 * 0.25,
        1 => (x0 + x1 + x2) * (-1.0 / 6.0),
        2 => (x0 - x1 + x2) * (-1.0 / 6.0),
        3 => x0 * (1.0 / 24.0) + x1 * (1.0 / 12.0) + x2 * (1.0 / 6.0),
        4 => x0 * (1.0 / 24.0) - x1 * (1.0 / 12.0) + x2 * (1.0 / 6.0),
        _ => x2,
    }
}

/// All six rows of `G (x0, x1, x2)^T` with the shared sums computed once.
#[inline(always)]
fn g6(x0: f32, x1: f32, x2: f32) -> [f32; 6] {
    let a = x0 + x2;
    let p = x0 * (1.0 / 24.0) + x2 * (1.0 / 6.0);
    let q = x1 * (1.0 / 12.0);
    [
        x0 * 0.25,
        (a + x1) * (-1.0 / 6.0),
        (a - x1) * (-1.0 / 6.0),
        p + q,
        p - q,
        x2,
    ]
}

/// `B^T d` of F(4,3) for one 6-vector (applied lane by lane).
#[inline(always)]
pub(super) fn bt6(d: [f32; 6]) -> [f32; 6] {
    let [d0, d1, d2, d3, d4, d5] = d;
    [
        4.0 * d0 - 5.0 * d2 + d4,
        -4.0 * d1 - 4.0 * d2 + d3 + d4,
        4.0 * d1 - 4.0 * d2 - d3 + d4,
        -2.0 * d1 - d2 + 2.0 * d3 + d4,
        2.0 * d1 - d2 - 2.0 * d3 + d4,
        4.0 * d1 - 5.0 * d3 + d5,
    ]
}

/// Scratch floats of [`input_transform`] for a `th x tw` tile grid.
fn input_scratch_len(th: usize, tw: usize) -> usize {
    let q = tw + 1;
    2 * 4 * (th + 2) * 4 * q + 24 * (th * q + 1) + 6 * th * q
}

super::multiversion! {
    /// Transform tile rows `ty0 .. ty0 + th` of one input channel into `vc` `[36][th*ts]`
    /// (tile `(ty0 + ty, tx)` at column `ty*ts + tx`, `ts` = `tw + 1` or `tw`).
    ///
    /// The zero-padded input split by row and column phase (mod 4) once, so that row `i`
    /// of every tile's column phase `k` is one contiguous run: the vertical `B^T` pass runs
    /// over all tiles at once into `P[i][k][ty][qx]`. Then the horizontal pass: tap `k` of
    /// every tile is the contiguous run `P[i][k % 4][.. + k / 4]`, again one long vector
    /// loop over all tiles of the image. Each tile row carries one spare tile (column `tw`), computed from the
    /// neighbouring row's values and dropped by the output transform: the price of never
    /// copying short runs. With `ts == tw` the spare tiles are dropped while copying out.
    fn input_transform => input_transform_body(
        plane: &[f32], h: usize, w: usize, ph: usize, pw: usize, ty0: usize, th: usize, tw: usize,
        ts: usize, vc: VRows, scratch: &mut [f32],
    )
}

/// Floats per row of `V` (one channel of one position, `t` tiles): `t` rounded up to whole
/// 64-byte lines. `V` is position-major (`V[xi][c][..t]` at `(xi * in_c + c) * tp`), so each
/// GEMM's B operand is one contiguous block whose rows start on a line: the products read it
/// as a sequential stream. Channel-major (`[c][xi][t]`, rows `36 t` apart) made the B rows of
/// small maps (20x20: `t` = 30) straddle cache lines in an L1-sized scatter. Measured
/// (`twinchange --threads 2 bench conv --case bottleneck_3x3 --act silu --rotate 4`, minima of
/// six interleaved rounds): YOLOv5s 256->256 on 20x20 1.23-1.27 -> 1.00-1.04 ms, 128->128 on
/// 40x40 0.89-0.93 -> 0.76-0.80, 64->64 on 80x80 1.00-1.05 -> 0.95-0.98; YOLOv5n 128->128 on
/// 20x20 0.30-0.31 -> 0.27-0.28; ResNet-18 128->128 on 28x28 0.52 -> 0.46.
fn v_row_len(t: usize) -> usize {
    t.div_ceil(16) * 16
}

/// One channel's 36 rows of `V` (position-major, see [`v_row_len`]): row `xi` at
/// `base + xi * rs`, `t` floats each.
#[derive(Clone, Copy)]
struct VRows {
    base: crate::nn::SendPtr,
    rs: usize,
    t: usize,
}

impl VRows {
    /// Channel `c` of `in_c` in a buffer of `36 * in_c * tp` floats at `v`.
    ///
    /// # Safety
    /// `v` must hold `36 * in_c * tp` floats, `c < in_c`, `t <= tp`, and nothing else may
    /// access channel `c`'s rows while the result is in use.
    unsafe fn of_channel(
        v: crate::nn::SendPtr,
        c: usize,
        in_c: usize,
        t: usize,
        tp: usize,
    ) -> VRows {
        debug_assert!(c < in_c && t <= tp);
        // SAFETY: c * tp < in_c * tp <= the buffer (caller).
        VRows {
            base: crate::nn::SendPtr(unsafe { v.ptr().add(c * tp) }),
            rs: in_c * tp,
            t,
        }
    }

    /// Row `xi` (`t` floats).
    ///
    /// # Safety
    /// `xi < 36`, and no other live reference to that row (each row is handed out once).
    #[allow(clippy::mut_from_ref)]
    unsafe fn row(&self, xi: usize) -> &mut [f32] {
        debug_assert!(xi < 36);
        // SAFETY: inside the buffer and exclusive (`of_channel`'s and this contract).
        unsafe { std::slice::from_raw_parts_mut(self.base.ptr().add(xi * self.rs), self.t) }
    }
}

/// `B^T` applied to 6 input streams, written to 6 output streams, over `n` lanes.
#[inline(always)]
fn bt_pass(d: [&[f32]; 6], o: [&mut [f32]; 6], n: usize) {
    let [d0, d1, d2, d3, d4, d5] = d;
    let [o0, o1, o2, o3, o4, o5] = o;
    bt_streams(d0, d1, d2, d3, d4, d5, o0, o1, o2, o3, o4, o5, n);
}

/// [`bt_pass`] on twelve separate slice parameters: as references passed to a function
/// they are known not to overlap (the optimiser keeps that through inlining), so the loop
/// needs no run-time overlap checks.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn bt_streams(
    d0: &[f32],
    d1: &[f32],
    d2: &[f32],
    d3: &[f32],
    d4: &[f32],
    d5: &[f32],
    o0: &mut [f32],
    o1: &mut [f32],
    o2: &mut [f32],
    o3: &mut [f32],
    o4: &mut [f32],
    o5: &mut [f32],
    n: usize,
) {
    let (d0, d1, d2, d3, d4, d5) = (&d0[..n], &d1[..n], &d2[..n], &d3[..n], &d4[..n], &d5[..n]);
    let (o0, o1, o2) = (&mut o0[..n], &mut o1[..n], &mut o2[..n]);
    let (o3, o4, o5) = (&mut o3[..n], &mut o4[..n], &mut o5[..n]);
    for e in 0..n {
        let v = bt6([d0[e], d1[e], d2[e], d3[e], d4[e], d5[e]]);
        o0[e] = v[0];
        o1[e] = v[1];
        o2[e] = v[2];
        o3[e] = v[3];
        o4[e] = v[4];
        o5[e] = v[5];
    }
}

/// Split `s` into six consecutive `n`-float streams.
#[inline(always)]
fn six_mut(s: &mut [f32], n: usize) -> [&mut [f32]; 6] {
    let (a, r) = s.split_at_mut(n);
    let (b, r) = r.split_at_mut(n);
    let (c, r) = r.split_at_mut(n);
    let (d, r) = r.split_at_mut(n);
    let (e, f) = r.split_at_mut(n);
    [a, b, c, d, e, &mut f[..n]]
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn input_transform_body(
    plane: &[f32],
    h: usize,
    w: usize,
    ph: usize,
    pw: usize,
    ty0: usize,
    th: usize,
    tw: usize,
    ts: usize,
    vc: VRows,
    scratch: &mut [f32],
) {
    assert_eq!(vc.t, th * ts, "input_transform: V rows of {} floats", vc.t);
    let q = tw + 1;
    let l = 4 * q; // padded row length (>= 4*tw + 2)
    let t = th * q;
    let ps = t + 1; // one phase plane, plus the float the last spare tile reads
    let hy = th + 2; // rows per row phase: 4*hy >= 4*th + 6
    let (padded, rest) = scratch.split_at_mut(4 * hy * l);
    let (xp, rest) = rest.split_at_mut(4 * hy * l);
    let (pp, rest) = rest.split_at_mut(24 * ps);
    let vt = &mut rest[..6 * t];
    // The zero-padded plane with its rows in row-phase order: row (py, Y) is padded row
    // 4Y + py. Then one de-interleave of the whole buffer by column phase:
    // xp[px][py][Y][X] = padded row 4Y + py, column 4X + px (a full 2-D phase split).
    // Filled in the order of the image rows they read (`yy` outer, `py` inner), one forward
    // stream through the cold input plane instead of four interleaved ones, 4 rows apart
    // (the copy's loads held 42% of the transform's samples). `twinchange --threads 1 bench
    // conv --case yolov5s_c3_bottleneck_3x3 --act silu --rotate 4`, 8 interleaved rounds,
    // minima: 64->64 on 80x80 3.27 -> 3.01 ms, 128->128 on 40x40 2.93 -> 2.71, 256->256 on
    // 20x20 2.93 -> 2.86, 32->32 on 160x160 4.83 -> 4.64.
    for (yy, py) in (0..hy).flat_map(|yy| (0..4).map(move |py| (yy, py))) {
        let r = py * hy + yy;
        let dst = &mut padded[r * l..(r + 1) * l];
        let iy = (4 * (ty0 + yy) + py) as isize - ph as isize;
        if iy < 0 || iy as usize >= h {
            dst.fill(0.0);
            continue;
        }
        let src = &plane[iy as usize * w..(iy as usize + 1) * w];
        let n = w.min(l.saturating_sub(pw));
        dst[..pw.min(l)].fill(0.0);
        super::copy_short(&mut dst[pw..pw + n], &src[..n]);
        dst[pw + n..].fill(0.0);
    }
    {
        let m = hy * q * 4;
        let (x0, rest) = xp.split_at_mut(m);
        let (x1, rest) = rest.split_at_mut(m);
        let (x2, x3) = rest.split_at_mut(m);
        kernels::deinterleave4(padded, [x0, x1, x2, x3]);
    }
    // Vertical pass over every tile at once, per column phase px: input row i of tile row
    // ty is padded row 4ty + i = row phase i % 4, row ty + i / 4; the result goes straight
    // to P[i][px][ty*q + qx].
    let m = hy * q * 4;
    for px in 0..4 {
        let xpp = &xp[px * m..(px + 1) * m];
        let row = |i: usize| &xpp[((i % 4) * hy + i / 4) * q..((i % 4) * hy + i / 4) * q + t];
        let d = [row(0), row(1), row(2), row(3), row(4), row(5)];
        let (o0, rest) = pp[px * ps..].split_at_mut(4 * ps);
        let (o1, rest) = rest.split_at_mut(4 * ps);
        let (o2, rest) = rest.split_at_mut(4 * ps);
        let (o3, rest) = rest.split_at_mut(4 * ps);
        let (o4, o5) = rest.split_at_mut(4 * ps);
        bt_pass(
            d,
            [
                &mut o0[..t],
                &mut o1[..t],
                &mut o2[..t],
                &mut o3[..t],
                &mut o4[..t],
                &mut o5[..t],
            ],
            t,
        );
    }
    for i in 0..6 {
        pp[(i * 4 + 1) * ps - 1..(i * 4 + 4) * ps]
            .iter_mut()
            .step_by(ps)
            .for_each(|x| *x = 0.0);
    }
    // Horizontal pass: V[i*6 + j][u] = sum_k BT[j][k] P[i][k % 4][u + k / 4], all tiles.
    for i in 0..6 {
        let pi = &pp[i * 4 * ps..(i + 1) * 4 * ps];
        let p = |k: usize| &pi[(k & 3) * ps + (k >> 2)..(k & 3) * ps + (k >> 2) + t];
        let d = [p(0), p(1), p(2), p(3), p(4), p(5)];
        if ts == q {
            // SAFETY: six distinct rows of this channel (`VRows::row`).
            let o = unsafe { [0, 1, 2, 3, 4, 5].map(|j| vc.row(i * 6 + j)) };
            bt_pass(d, o, t);
        } else {
            bt_pass(d, six_mut(vt, t), t);
            for j in 0..6 {
                // SAFETY: as above, one row at a time.
                let dst = unsafe { vc.row(i * 6 + j) };
                for ty in 0..th {
                    let src = &vt[j * t + ty * q..j * t + ty * q + tw];
                    super::copy_short(&mut dst[ty * tw..(ty + 1) * tw], src);
                }
            }
        }
    }
}

/// `A^T m` of F(4,3) for one 6-vector.
#[inline(always)]
pub(super) fn at6(m: [f32; 6]) -> [f32; 4] {
    let [m0, m1, m2, m3, m4, m5] = m;
    let (a, b) = (m1 + m2, m1 - m2);
    let (c, d) = (m3 + m4, m3 - m4);
    [m0 + a + c, b + 2.0 * d, a + 4.0 * c, b + 8.0 * d + m5]
}

super::multiversion! {
    /// Output channel `o`: `Y = A^T M A` per tile (both passes over all tiles at once),
    /// then the tiles are interleaved into the `oh` output rows `op` (rows `oy0 ..` of the
    /// channel's plane, which the epilogue's columns count from) with the fused epilogue.
    fn output_transform => output_transform_body(
        m: &[f32], o: usize, oc: usize, t: usize, th: usize, tw: usize, ts: usize, oy0: usize,
        oh: usize, ow: usize, op: &mut [f32], ep: &Epilogue, scratch: &mut [f32],
    )
}

/// `A^T` applied to 6 input streams, written to 4 output streams, over `n` lanes.
#[inline(always)]
fn at_pass(d: [&[f32]; 6], o: [&mut [f32]; 4], n: usize) {
    let [d0, d1, d2, d3, d4, d5] = d;
    let [o0, o1, o2, o3] = o;
    at_streams(d0, d1, d2, d3, d4, d5, o0, o1, o2, o3, n);
}

/// [`at_pass`] on separate slice parameters (see [`bt_streams`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn at_streams(
    d0: &[f32],
    d1: &[f32],
    d2: &[f32],
    d3: &[f32],
    d4: &[f32],
    d5: &[f32],
    o0: &mut [f32],
    o1: &mut [f32],
    o2: &mut [f32],
    o3: &mut [f32],
    n: usize,
) {
    let (d0, d1, d2, d3, d4, d5) = (&d0[..n], &d1[..n], &d2[..n], &d3[..n], &d4[..n], &d5[..n]);
    let (o0, o1, o2, o3) = (&mut o0[..n], &mut o1[..n], &mut o2[..n], &mut o3[..n]);
    for e in 0..n {
        let v = at6([d0[e], d1[e], d2[e], d3[e], d4[e], d5[e]]);
        o0[e] = v[0];
        o1[e] = v[1];
        o2[e] = v[2];
        o3[e] = v[3];
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn output_transform_body(
    m: &[f32],
    o: usize,
    oc: usize,
    t: usize,
    th: usize,
    tw: usize,
    ts: usize,
    oy0: usize,
    oh: usize,
    ow: usize,
    op: &mut [f32],
    ep: &Epilogue,
    scratch: &mut [f32],
) {
    // m is [36][oc][t]; position xi of channel o starts at (xi*oc + o)*t, t = th*ts.
    debug_assert_eq!(t, th * ts);
    let (tmp, rest) = scratch.split_at_mut(24 * t);
    let y = &mut rest[..16 * t];
    let mrow = |xi: usize| &m[(xi * oc + o) * t..(xi * oc + o + 1) * t];
    // Step 1: tmp[r][j] = sum_i AT[r][i] M[i*6 + j]   (layout [r][j][t]).
    for j in 0..6 {
        let d = [
            mrow(j),
            mrow(6 + j),
            mrow(12 + j),
            mrow(18 + j),
            mrow(24 + j),
            mrow(30 + j),
        ];
        let (t0, rest) = tmp.split_at_mut(6 * t);
        let (t1, rest) = rest.split_at_mut(6 * t);
        let (t2, t3) = rest.split_at_mut(6 * t);
        let s = j * t;
        at_pass(
            d,
            [
                &mut t0[s..s + t],
                &mut t1[s..s + t],
                &mut t2[s..s + t],
                &mut t3[s..s + t],
            ],
            t,
        );
    }
    // Step 2: y[r][s] = sum_j AT[s][j] tmp[r][j]   (layout [r][s][t]).
    for r in 0..4 {
        let tr = &tmp[r * 6 * t..(r + 1) * 6 * t];
        let d = [
            &tr[..t],
            &tr[t..2 * t],
            &tr[2 * t..3 * t],
            &tr[3 * t..4 * t],
            &tr[4 * t..5 * t],
            &tr[5 * t..6 * t],
        ];
        let yr = &mut y[r * 4 * t..(r + 1) * 4 * t];
        let (y0, rest) = yr.split_at_mut(t);
        let (y1, rest) = rest.split_at_mut(t);
        let (y2, y3) = rest.split_at_mut(t);
        at_pass(d, [y0, y1, y2, y3], t);
    }
    // Interleave the tiles into output rows (skipping each tile row's spare tile) in `tmp`
    // (free again after step 2: 24t floats, at least the 16t + 3 the rows take), each row
    // written whole (4 * tw columns, the next row overwriting the overhang), then the
    // epilogue over all of them in one call: on 20- and 40-column maps a call per row cost
    // about as much as its SiLU.
    for oy in 0..oh {
        let (ty, r) = (oy >> 2, oy & 3);
        let base = ty * ts;
        let y0 = &y[(r * 4) * t + base..(r * 4) * t + base + tw];
        let y1 = &y[(r * 4 + 1) * t + base..(r * 4 + 1) * t + base + tw];
        let y2 = &y[(r * 4 + 2) * t + base..(r * 4 + 2) * t + base + tw];
        let y3 = &y[(r * 4 + 3) * t + base..(r * 4 + 3) * t + base + tw];
        // One vector interleave per row (it was a scalar loop: a third of the transform's
        // samples on 80x80 maps; with it and AVX2's vector `deinterleave4`, 64->64 on 80x80,
        // 1 thread, minima 2.90 -> 2.80 ms, 32->32 on 160x160 4.38 -> 4.16).
        kernels::interleave4([y0, y1, y2, y3], &mut tmp[oy * ow..oy * ow + 4 * tw]);
    }
    let n = oh * ow;
    kernels::epilogue_row(&mut op[..n], &tmp[..n], o, oy0 * ow, ep);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::kernels::Act;
    use crate::nn::rng::SplitMix64;

    /// Any split into bands of tile rows gives the whole-map result (bias, residual and
    /// activation included), on maps whose last tile row and column are partial, with `U`
    /// made whole per call and streamed, from weights packed in the panel layout of every
    /// kernel family this CPU runs (4-, 6- and 8-row panels), and the unbanded parallel
    /// path too.
    #[test]
    fn bands_and_streamed_weights_match_the_reference() {
        let mut r = SplitMix64::new(11);
        let families = kernels::available_families();
        // (in_c, out_c, h, w, tolerance on the largest absolute error).
        for &(ic, oc, h, w, tol) in &[
            (5, 7, 13, 14, 1e-4f32),
            (16, 9, 22, 9, 1e-4),
            (3, 4, 17, 30, 1e-4),
            (9, 70, 8, 12, 1e-4),
            // Streamed `U` in more than one block of output channels (`STREAM_BLOCK_FLOATS`:
            // 9 panels of 300 inputs on AVX2's 6-row panels, so 70 outputs make two blocks).
            // 2700 products per output: f32 rounding in the transforms reaches 4.5e-4 here
            // (outputs of magnitude ~20), so 1e-3.
            (300, 70, 8, 9, 1e-3),
        ] {
            let g = ConvGeom {
                in_c: ic,
                out_c: oc,
                kh: 3,
                kw: 3,
                sh: 1,
                sw: 1,
                ph: 1,
                pw: 1,
            };
            let wt = r.fill(oc * ic * 9, -1.0, 1.0);
            let bias = r.fill(oc, -1.0, 1.0);
            let x = r.fill(ic * h * w, -1.0, 1.0);
            let res = r.fill(oc * h * w, -1.0, 1.0);
            let ep = Epilogue {
                bias: Some(&bias),
                col_bias: None,
                act: Act::Relu,
                residual: Some((&res, h * w)),
                residual_after_act: true,
            };
            let mut want = vec![0.0; oc * h * w];
            super::super::conv2d_reference(&g, &x, 1, h, w, &wt, Some(&bias), &mut want);
            for (v, &rv) in want.iter_mut().zip(&res) {
                *v = v.max(0.0) + rv;
            }
            let check = |out: &[f32], what: &str| {
                let err = out
                    .iter()
                    .zip(&want)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max);
                assert!(
                    err <= tol,
                    "{ic}->{oc} {h}x{w} {what}: err {err} (tolerance {tol})"
                );
            };
            let whole = WinogradF43::new(ic, oc, true);
            let streamed = WinogradF43::new(ic, oc, false);
            let mut forms = Vec::new();
            for &f in &families {
                let pw = PackedA::new_for(f, oc, ic * 9, &wt, ic * 9).unwrap();
                forms.push((format!("whole {f}"), &whole, pw.clone()));
                forms.push((format!("streamed {f}"), &streamed, pw));
            }
            let th = h.div_ceil(4);
            for (name, wg, pw) in &forms {
                for ts in [w.div_ceil(4), w.div_ceil(4) + 1] {
                    for bands in 1..=th {
                        let mut out = vec![f32::NAN; oc * h * w];
                        wg.with_u(pw, |uf| {
                            wg.forward_bands(&g, uf, &x, h, w, h, w, ts, bands, &mut out, &ep)
                        });
                        check(&out, &format!("{name} ts {ts} bands {bands}"));
                    }
                }
                // The unbanded parallel phases (2 threads).
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(2)
                    .build()
                    .unwrap();
                let mut out = vec![f32::NAN; oc * h * w];
                pool.install(|| wg.forward(&g, pw, &x, h, w, h, w, &mut out, &ep));
                check(&out, &format!("{name} whole map"));
            }
        }
    }
}
