//! Winograd convolution for 3x3 stride-1 layers on small maps, with the tiles as the
//! GEMMs' rows: `M[xi]^T (T x out_c) = V[xi]^T (T x in_c) * U[xi]^T (in_c x out_c)`.
//!
//! On a 14x14 map F(4x4, 3x3) has 16 tiles: as the columns of `U * V` (`winograd_f43`)
//! they fill a third of a 48-wide microkernel tile, as rows they are two full 8-row
//! panels, and the output channels (256, 512) fill the columns. Two tile sizes:
//!
//! - F(4x4, 3x3) (36 positions, 4x fewer multiplies, weights 4x the layer's);
//! - F(2x2, 3x3) (16 positions, 2.25x fewer multiplies, weights 1.8x): on a 7x7 map the
//!   4x4 tiles of F(4,3) waste 24% of their outputs and its 512x512 weights (38 MB) stream
//!   from memory; F(2,3) reads 17 MB.
//!
//! The input transform runs per group of 32 channels laid side by side, and each group's
//! task writes its results straight into every position's A (tiles x channels) in the
//! microkernel's panel layout while they are still in its cache: no gather and pack per
//! GEMM, whose A would otherwise come from lines the other core just wrote (ResNet-18
//! layer3, 2 threads: 0.39 -> 0.31 ms). The GEMMs run one position per task. The output
//! transform runs vectorised across output channels (`C^T` has them contiguous) into a
//! pixels x channels map, which is transposed into NCHW with the fused epilogue (as
//! `im2col_t`).

use super::ConvGeom;
use super::winograd_f43::{at6, bt6, g_col};
use crate::nn::kernels::{self, Epilogue, PackedB};
use crate::nn::layers::{with_scratch, with_small_scratch};
use rayon::prelude::*;

/// The output tile of a Winograd variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tile {
    /// F(2x2, 3x3): 4x4 input tiles, 16 positions.
    F23,
    /// F(4x4, 3x3): 6x6 input tiles, 36 positions.
    F43,
}

impl Tile {
    /// Output tile side.
    pub fn m(self) -> usize {
        match self {
            Tile::F23 => 2,
            Tile::F43 => 4,
        }
    }
    /// Input tile side (`m + 2`).
    pub fn alpha(self) -> usize {
        self.m() + 2
    }
}

/// `G g` of F(2,3) for one 3-vector.
#[inline]
fn g_col23(g0: f64, g1: f64, g2: f64) -> [f64; 4] {
    [g0, (g0 + g1 + g2) / 2.0, (g0 - g1 + g2) / 2.0, g2]
}

/// `U = G g G^T` of every (output, input) channel pair of `weight` `[out_c, in_c, 3, 3]`, in
/// f64, handed to `f` one position `xi = r * alpha + s` at a time as the matrix
/// `[out_c, in_c]`, in position order. Built one row `r` of the tile at a time (`alpha`
/// matrices), so the transient is `alpha` matrices, not all `alpha^2` (YOLOv5s's 256-channel
/// F(4,3) layer: 1.6 MB instead of 9.4).
pub(super) fn for_each_transformed(
    tile: Tile,
    weight: &[f32],
    in_c: usize,
    out_c: usize,
    mut f: impl FnMut(usize, &[f32]),
) {
    let a = tile.alpha();
    let plane = out_c * in_c;
    let mut mats = vec![0.0f32; a * plane];
    let gc = |g0: f64, g1: f64, g2: f64| -> [f64; 6] {
        match tile {
            Tile::F43 => g_col(g0, g1, g2),
            Tile::F23 => {
                let v = g_col23(g0, g1, g2);
                [v[0], v[1], v[2], v[3], 0.0, 0.0]
            }
        }
    };
    for r in 0..a {
        for o in 0..out_c {
            for c in 0..in_c {
                let k = &weight[(o * in_c + c) * 9..(o * in_c + c) * 9 + 9];
                // Row r of t = G g (alpha x 3), then U[r][..] = t[r] G^T.
                let mut t = [0.0f64; 3];
                for (col, tc) in t.iter_mut().enumerate() {
                    *tc = gc(k[col] as f64, k[3 + col] as f64, k[6 + col] as f64)[r];
                }
                let v = gc(t[0], t[1], t[2]);
                for s in 0..a {
                    mats[s * plane + o * in_c + c] = v[s] as f32;
                }
            }
        }
        for s in 0..a {
            f(r * a + s, &mats[s * plane..(s + 1) * plane]);
        }
    }
}

/// Transformed weights of one layer, each position's `U^T` packed as a B operand.
#[derive(Clone, Debug)]
pub struct WinogradT {
    tile: Tile,
    in_c: usize,
    out_c: usize,
    /// `alpha^2` matrices `U[xi]^T` (`in_c x out_c`).
    u: Vec<PackedB>,
}

impl WinogradT {
    /// `weight` `[out_c, in_c, 3, 3]`.
    pub fn new(tile: Tile, weight: &[f32], in_c: usize, out_c: usize) -> WinogradT {
        let a = tile.alpha();
        let x = a * a;
        let mut u = Vec::with_capacity(x);
        for_each_transformed(tile, weight, in_c, out_c, |_, m| {
            u.push(PackedB::from_transposed(out_c, in_c, m, in_c))
        });
        WinogradT {
            tile,
            in_c,
            out_c,
            u,
        }
    }

    pub fn tile(&self) -> Tile {
        self.tile
    }

    /// Bytes held by the transformed weights.
    pub fn bytes(&self) -> usize {
        self.u.iter().map(PackedB::bytes).sum()
    }

    /// One image: `x` `[in_c, h, w]` into `out` `[out_c, oh, ow]` (stride 1, pad `g.ph/pw`).
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        g: &ConvGeom,
        x: &[f32],
        h: usize,
        w: usize,
        oh: usize,
        ow: usize,
        out: &mut [f32],
        ep: &Epilogue,
    ) {
        self.forward_batch(g, x, 1, h, w, oh, ow, out, ep)
    }

    /// `n` images at once (`x` `[n, in_c, h, w]`, `out` `[n, out_c, oh, ow]`, a residual in
    /// `ep` laid out like `out`): the GEMMs' rows are the tiles of every image, so each
    /// position's weights are read once per batch (12 views of a 7x7 layer4 map: 16.8 MB
    /// once instead of twelve times).
    #[allow(clippy::too_many_arguments)]
    pub fn forward_batch(
        &self,
        g: &ConvGeom,
        x: &[f32],
        n: usize,
        h: usize,
        w: usize,
        oh: usize,
        ow: usize,
        out: &mut [f32],
        ep: &Epilogue,
    ) {
        let m = self.tile.m();
        let a = self.tile.alpha();
        let xs = a * a;
        let (th, tw) = (oh.div_ceil(m), ow.div_ceil(m));
        // GEMM rows: the tiles, compact (each channel's spare tile is never copied to A),
        // image after image.
        let t = th * tw;
        let nt = n * t;
        let (ic, oc) = (self.in_c, self.out_c);
        let pix = oh * ow;
        let threads = rayon::current_num_threads() > 1;
        let gr = Groups {
            g: GROUP.min(ic),
            q: tw + 1,
            th,
            xs,
        };
        let ng = ic.div_ceil(gr.g);
        let isz = ic * h * w;
        // Each position's A (tiles x channels) in the microkernel's panel layout, written by
        // the input transform while its results are still in cache (no gather afterwards).
        let mr = self.u[0].family().tile().0;
        let pa_len = nt.div_ceil(mr) * mr * ic;
        with_scratch(xs * pa_len + xs * nt * oc + n * pix * oc, |buf| {
            let (pa, rest) = buf.split_at_mut(xs * pa_len);
            let (ct, y) = rest.split_at_mut(xs * nt * oc);
            if !nt.is_multiple_of(mr) {
                // Rows past the last tile: multiplied, never stored; kept finite.
                let (q, r) = (nt / mr, nt % mr);
                for pxi in pa.chunks_exact_mut(pa_len) {
                    for col in pxi[q * ic * mr..].chunks_exact_mut(mr) {
                        col[r..].fill(0.0);
                    }
                }
            }
            // Input transform, one (image, channel group) per task, each into its channels'
            // columns of every position's panels.
            let span = crate::nn::profile::span(|| "  winograd_t: input transform".into());
            let panels = crate::nn::SendPtr(pa.as_mut_ptr());
            let lay = PanelLayout {
                mr,
                ic,
                len: pa_len,
            };
            let tr_in = |bg: usize| {
                let (b, gi) = (bg / ng, bg % ng);
                let (c0, nc) = (gi * gr.g, gr.g.min(ic - gi * gr.g));
                let xb = &x[b * isz..(b + 1) * isz];
                with_small_scratch(gr.block() + group_scratch_len(&gr, m), |s| {
                    let (vg, s) = s.split_at_mut(gr.block());
                    input_group(self.tile, xb, h, w, g.ph, g.pw, c0, nc, gr, vg, s);
                    // SAFETY: this task writes only the columns of channels c0..c0+nc for
                    // the tiles of image b, disjoint from every other task's.
                    unsafe { scatter_panels(vg, &gr, b * t, tw, c0, nc, &lay, panels) };
                });
            };
            if threads && n * ng > 1 {
                (0..n * ng).into_par_iter().for_each(tr_in);
            } else {
                (0..n * ng).for_each(tr_in);
            }
            drop(span);
            // One GEMM per position, one position per task.
            let span = crate::nn::profile::span(|| "  winograd_t: gemms".into());
            let pa = &*pa;
            let none = Epilogue::default();
            let gemm = |(xi, cx): (usize, &mut [f32])| {
                kernels::sgemm_panels_packed_b_serial(
                    &pa[xi * pa_len..(xi + 1) * pa_len],
                    nt,
                    &self.u[xi],
                    cx,
                    oc,
                    &none,
                );
            };
            if threads {
                ct.par_chunks_mut(nt * oc).enumerate().for_each(gemm);
            } else {
                ct.chunks_mut(nt * oc).enumerate().for_each(gemm);
            }
            drop(span);
            // Output transform across channels into y [image][pixel][oc], one tile row per
            // task (image b's tile row ty is C^T's tile row b*th + ty).
            let span = crate::nn::profile::span(|| "  winograd_t: output transform".into());
            let ct = &*ct;
            let tr_out = |b: usize, ty: usize, yr: &mut [f32]| match self.tile {
                Tile::F23 => output_rows23(ct, nt, oc, b * th + ty, tw, ow, yr),
                Tile::F43 => output_rows43(ct, nt, oc, b * th + ty, tw, ow, yr),
            };
            let chunk = m * ow * oc;
            if threads && n * th > 1 {
                y[..n * pix * oc]
                    .par_chunks_mut(pix * oc)
                    .enumerate()
                    .for_each(|(b, yb)| {
                        yb.par_chunks_mut(chunk)
                            .enumerate()
                            .for_each(|(ty, yr)| tr_out(b, ty, yr))
                    });
            } else {
                for (b, yb) in y[..n * pix * oc].chunks_mut(pix * oc).enumerate() {
                    for (ty, yr) in yb.chunks_mut(chunk).enumerate() {
                        tr_out(b, ty, yr);
                    }
                }
            }
            drop(span);
            let _span = crate::nn::profile::span(|| "  winograd_t: transpose + epilogue".into());
            super::im2col_t::transpose_epilogue(y, n, pix, oc, out, ep);
        });
    }
}

/// Where [`scatter_panels`] writes: per position `len` floats of A panels of `mr` tile
/// rows over `ic` channels (tile `r`, channel `c` at `((r / mr) * ic + c) * mr + r % mr`).
struct PanelLayout {
    mr: usize,
    ic: usize,
    len: usize,
}

/// Copy a group's transformed block `vg` (`[xi][ty][run]`, channel `j`'s tile `tx` at
/// `j * q + tx`) into the A panels at `dst` (see [`PanelLayout`]), the image's tiles
/// numbered from `r0`, the group's channels from `c0`.
///
/// # Safety
/// `dst` must hold `gr.xs` positions of `lay.len` floats; no one else may access the
/// columns of channels `c0 .. c0 + nc` for tiles `r0 .. r0 + th * tw` meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn scatter_panels(
    vg: &[f32],
    gr: &Groups,
    r0: usize,
    tw: usize,
    c0: usize,
    nc: usize,
    lay: &PanelLayout,
    dst: crate::nn::SendPtr,
) {
    let (mr, ic) = (lay.mr, lay.ic);
    let run = gr.run();
    for xi in 0..gr.xs {
        let base = xi * lay.len;
        for ty in 0..gr.th {
            let row = &vg[(xi * gr.th + ty) * run..(xi * gr.th + ty + 1) * run];
            // The row's first tile: panel q0, slot s0 (no division per element).
            let rt = r0 + ty * tw;
            let (q0, s0) = (rt / mr, rt % mr);
            for j in 0..nc {
                let src = &row[j * gr.q..j * gr.q + tw];
                let c = c0 + j;
                if s0 + tw <= mr {
                    // The row's tiles within one panel column (7x7 and 14x14 maps): one
                    // fixed-size copy (a per-element loop costs 3x the whole transform).
                    let at = base + (q0 * ic + c) * mr + s0;
                    // SAFETY: as below; the `tw` floats stay inside this panel column.
                    let d = unsafe { dst.ptr().add(at) };
                    let done = unsafe {
                        match tw {
                            1 => put::<1>(d, src),
                            2 => put::<2>(d, src),
                            3 => put::<3>(d, src),
                            4 => put::<4>(d, src),
                            5 => put::<5>(d, src),
                            6 => put::<6>(d, src),
                            7 => put::<7>(d, src),
                            8 => put::<8>(d, src),
                            _ => false,
                        }
                    };
                    if done {
                        continue;
                    }
                }
                let (mut q, mut sl) = (q0, s0);
                for &v in src {
                    let at = base + (q * ic + c) * mr + sl;
                    debug_assert!(at < base + lay.len);
                    // SAFETY: inside position xi's panels (the caller's contract).
                    unsafe { *dst.ptr().add(at) = v };
                    sl += 1;
                    if sl == mr {
                        sl = 0;
                        q += 1;
                    }
                }
            }
        }
    }
}

/// Write the `N` floats of `src` at `d`; `true` (for a `match` over run lengths).
///
/// # Safety
/// `d` must be valid for `N` float writes.
#[inline(always)]
unsafe fn put<const N: usize>(d: *mut f32, src: &[f32]) -> bool {
    let v: [f32; N] = src[..N].try_into().expect("N floats");
    // SAFETY: forwarded from the caller.
    unsafe { std::ptr::write_unaligned(d as *mut [f32; N], v) };
    true
}

/// Channels per input-transform task: their padded rows are laid side by side, so each
/// pass of the transform is one long vector loop even on a 7x7 map.
const GROUP: usize = 32;

/// Lanes per step of the transforms' vector loops (every stream is padded to a multiple).
const STEP: usize = 16;

/// The tile layout of one input-transform group (see [`input_group`]).
#[derive(Clone, Copy, Debug)]
struct Groups {
    /// Channels per group.
    g: usize,
    /// Tiles per channel and tile row, including the spare one (`tw + 1`).
    q: usize,
    /// Tile rows.
    th: usize,
    /// Positions (`alpha^2`).
    xs: usize,
}

impl Groups {
    /// Floats of one tile row of one position of one group: `g * q`, rounded up to `STEP`
    /// (plus the float the last spare tile reads).
    fn run(&self) -> usize {
        (self.g * self.q + 1).next_multiple_of(STEP)
    }
    /// Floats of one group's block `[xi][ty][run]`.
    fn block(&self) -> usize {
        self.xs * self.th * self.run()
    }
}

/// `B^T d` for one `alpha`-vector of tile size `m` (`alpha = m + 2`): F(2,3)'s here,
/// F(4,3)'s from `winograd_f43`.
#[inline(always)]
fn bt<const A: usize>(d: [f32; A]) -> [f32; A] {
    let mut o = [0.0f32; A];
    if A == 4 {
        let (d0, d1, d2, d3) = (d[0], d[1], d[2], d[3]);
        o[0] = d0 - d2;
        o[1] = d1 + d2;
        o[2] = d2 - d1;
        o[3] = d1 - d3;
    } else {
        let v = bt6(std::array::from_fn(|k| d[k]));
        o.copy_from_slice(&v[..A]);
    }
    o
}

/// `out[k][e] = bt(inp[0][e], .., inp[A-1][e])[k]` for `e < n`, `STEP` lanes at a time
/// (every stream holds at least `n` rounded up to `STEP` floats).
#[inline(always)]
fn bt_streams<const A: usize>(inp: [&[f32]; A], out: &mut [&mut [f32]; A], n: usize) {
    for e0 in (0..n).step_by(STEP) {
        let x: [[f32; STEP]; A] =
            std::array::from_fn(|k| inp[k][e0..e0 + STEP].try_into().expect("STEP floats"));
        let mut y = [[0.0f32; STEP]; A];
        for l in 0..STEP {
            let v = bt::<A>(std::array::from_fn(|k| x[k][l]));
            for k in 0..A {
                y[k][l] = v[k];
            }
        }
        for k in 0..A {
            out[k][e0..e0 + STEP].copy_from_slice(&y[k]);
        }
    }
}

/// Split `s` into `N` consecutive streams of `len` floats.
#[inline(always)]
fn streams_mut<const N: usize>(s: &mut [f32], len: usize) -> [&mut [f32]; N] {
    let mut rest = s;
    std::array::from_fn(|_| {
        let (a, r) = std::mem::take(&mut rest).split_at_mut(len);
        rest = r;
        a
    })
}

/// Scratch floats of [`input_group`].
fn group_scratch_len(gr: &Groups, m: usize) -> usize {
    let a = m + 2;
    let lw = (gr.g * m * gr.q).next_multiple_of(STEP);
    2 * a * lw + a * m * gr.run()
}

super::multiversion! {
    /// Transform the channels `c0 .. c0 + nc` (at most `gr.g`) into their group's block
    /// `vg` `[xi][ty][run]`, where tile `tx` of channel `c0 + j` is at `j * q + tx`.
    ///
    /// The channels' zero-padded rows (`m * q` floats each) are laid side by side into one
    /// row of the group; per tile row, the vertical `B^T` pass runs over the group's
    /// `alpha` rows, each result row is split by column phase (mod `m`), and the horizontal
    /// pass reads tap `k` of every tile as phase `k % m` shifted by `k / m`: each pass one
    /// vector loop over all tiles of the group. Each channel's spare tile (`tx = tw`) reads
    /// the next channel's first columns; it is never used.
    fn input_group => input_group_body(
        tile: Tile, x: &[f32], h: usize, w: usize, ph: usize, pw: usize, c0: usize, nc: usize,
        gr: Groups, vg: &mut [f32], scratch: &mut [f32],
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn input_group_body(
    tile: Tile,
    x: &[f32],
    h: usize,
    w: usize,
    ph: usize,
    pw: usize,
    c0: usize,
    nc: usize,
    gr: Groups,
    vg: &mut [f32],
    scratch: &mut [f32],
) {
    match tile {
        Tile::F23 => input_group_m::<2, 4>(x, h, w, ph, pw, c0, nc, gr, vg, scratch),
        Tile::F43 => input_group_m::<4, 6>(x, h, w, ph, pw, c0, nc, gr, vg, scratch),
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn input_group_m<const M: usize, const A: usize>(
    x: &[f32],
    h: usize,
    w: usize,
    ph: usize,
    pw: usize,
    c0: usize,
    nc: usize,
    gr: Groups,
    vg: &mut [f32],
    scratch: &mut [f32],
) {
    debug_assert_eq!(A, M + 2);
    let q = gr.q;
    let l = M * q; // one channel's padded row
    let lw = (gr.g * l).next_multiple_of(STEP);
    let run = gr.run();
    let n = gr.g * q; // tiles per tile row of the group
    let (rows, rest) = scratch.split_at_mut(A * lw);
    let (rr, rest) = rest.split_at_mut(A * lw);
    let pp = &mut rest[..A * M * run];
    // Each phase stream keeps zeros past its `n` tiles (the last spare tile reads one).
    pp.fill(0.0);
    for ty in 0..gr.th {
        for i in 0..A {
            let dst = &mut rows[i * lw..(i + 1) * lw];
            dst.fill(0.0);
            let iy = (M * ty + i) as isize - ph as isize;
            if iy < 0 || iy as usize >= h {
                continue;
            }
            let cols = w.min(l.saturating_sub(pw));
            for j in 0..nc {
                let src = &x[((c0 + j) * h + iy as usize) * w..][..cols];
                super::copy_short(&mut dst[j * l + pw..j * l + pw + cols], src);
            }
        }
        {
            let inp: [&[f32]; A] = std::array::from_fn(|i| &rows[i * lw..(i + 1) * lw]);
            let mut out = streams_mut::<A>(rr, lw);
            bt_streams::<A>(inp, &mut out, lw);
        }
        // Phase split: pp[i][p][e] = rr[i][M * e + p].
        for i in 0..A {
            let r = &rr[i * lw..i * lw + n * M];
            let ps = &mut pp[i * M * run..(i + 1) * M * run];
            for (e, ch) in r.chunks_exact(M).enumerate() {
                for p in 0..M {
                    ps[p * run + e] = ch[p];
                }
            }
        }
        // Horizontal pass: V[i*A + j][ty][e] = sum_s BT[j][s] pp[i][s % M][e + s / M].
        for i in 0..A {
            let ps = &pp[i * M * run..(i + 1) * M * run];
            let inp: [&[f32]; A] =
                std::array::from_fn(|s| &ps[(s % M) * run + s / M..(s % M) * run + s / M + n]);
            // Output j of row i: position i*A + j, tile row ty.
            let mut out: [&mut [f32]; A] = {
                let skip = (gr.th - 1) * run;
                let mut rest = &mut vg[i * A * gr.th * run + ty * run..];
                std::array::from_fn(|_| {
                    let (a, b) = std::mem::take(&mut rest).split_at_mut(run);
                    rest = if b.len() >= skip {
                        &mut b[skip..]
                    } else {
                        &mut []
                    };
                    a
                })
            };
            bt_rows::<A>(inp, &mut out, n);
        }
    }
}

/// [`bt_streams`] over `n` lanes of inputs that may end before a `STEP` multiple (the last
/// step runs on a zero-padded copy).
#[inline(always)]
fn bt_rows<const A: usize>(inp: [&[f32]; A], out: &mut [&mut [f32]; A], n: usize) {
    let full = n / STEP * STEP;
    if full > 0 {
        bt_streams::<A>(inp, out, full);
    }
    if full < n {
        let rem = n - full;
        let x: [[f32; STEP]; A] = std::array::from_fn(|k| {
            let mut v = [0.0f32; STEP];
            v[..rem].copy_from_slice(&inp[k][full..n]);
            v
        });
        let xin: [&[f32]; A] = std::array::from_fn(|k| &x[k][..]);
        let mut y = [[0.0f32; STEP]; A];
        {
            let mut yo: [&mut [f32]; A] = {
                let mut it = y.iter_mut();
                std::array::from_fn(|_| &mut it.next().expect("A rows")[..])
            };
            bt_streams::<A>(xin, &mut yo, STEP);
        }
        for k in 0..A {
            out[k][full..n].copy_from_slice(&y[k][..rem]);
        }
    }
}

/// Channels handled per step of the output transforms (fixed-size arrays the compiler
/// keeps in vector registers).
const OC_STEP: usize = 16;

/// The `alpha^2` values of channels `o .. o + OC_STEP` of tile column `tc` (`C^T` row), or
/// fewer channels (zero-filled) at the end.
#[inline(always)]
fn load_tile<const X: usize>(
    ct: &[f32],
    t: usize,
    oc: usize,
    tc: usize,
    o: usize,
) -> [[f32; OC_STEP]; X] {
    let n = OC_STEP.min(oc - o);
    std::array::from_fn(|k| {
        let s = &ct[(k * t + tc) * oc + o..];
        let mut v = [0.0f32; OC_STEP];
        if n == OC_STEP {
            v = s[..OC_STEP].try_into().expect("OC_STEP floats");
        } else {
            v[..n].copy_from_slice(&s[..n]);
        }
        v
    })
}

/// Store the `m x m` outputs `yv[r][s]` of tile `tx` (output rows of this tile row's
/// chunk `yr`, `[rows][ow][oc]`) for channels `o ..`, skipping pixels past the map.
#[inline(always)]
fn store_tile<const M: usize>(
    yr: &mut [f32],
    yv: &[[[f32; OC_STEP]; M]; M],
    ow: usize,
    oc: usize,
    tx: usize,
    o: usize,
) {
    let rows = yr.len() / (ow * oc);
    let n = OC_STEP.min(oc - o);
    for (r, yrow) in yv.iter().enumerate().take(rows) {
        for (s, v) in yrow.iter().enumerate() {
            let ox = tx * M + s;
            if ox >= ow {
                break;
            }
            let d = &mut yr[(r * ow + ox) * oc + o..];
            if n == OC_STEP {
                d[..OC_STEP].copy_from_slice(v);
            } else {
                d[..n].copy_from_slice(&v[..n]);
            }
        }
    }
}

/// `A^T m` of F(2,3) for one 4-vector.
#[inline(always)]
fn at23(m: [f32; 4]) -> [f32; 2] {
    [m[0] + m[1] + m[2], m[1] - m[2] - m[3]]
}

super::multiversion! {
    /// F(2,3) output transform of tile row `ty` into `yr` (its output rows, `[rows][ow][oc]`):
    /// `Y = A^T M A` per tile, across channels.
    fn output_rows23 => output_rows23_body(
        ct: &[f32], t: usize, oc: usize, ty: usize, tw: usize, ow: usize, yr: &mut [f32],
    )
}

#[inline(always)]
fn output_rows23_body(
    ct: &[f32],
    t: usize,
    oc: usize,
    ty: usize,
    tw: usize,
    ow: usize,
    yr: &mut [f32],
) {
    output_rows::<4, 2, 16>(ct, t, oc, ty, tw, ow, yr, at23)
}

super::multiversion! {
    /// F(4,3) output transform of tile row `ty` into `yr` (see [`output_rows23`]).
    fn output_rows43 => output_rows43_body(
        ct: &[f32], t: usize, oc: usize, ty: usize, tw: usize, ow: usize, yr: &mut [f32],
    )
}

#[inline(always)]
fn output_rows43_body(
    ct: &[f32],
    t: usize,
    oc: usize,
    ty: usize,
    tw: usize,
    ow: usize,
    yr: &mut [f32],
) {
    output_rows::<6, 4, 36>(ct, t, oc, ty, tw, ow, yr, at6)
}

/// `Y = A^T M A` for the `tw` tiles of tile row `ty` (`C^T` rows `ty * tw ..`), `OC_STEP`
/// channels at a time: `A` = alpha, `M` = output tile side, `X` = alpha^2.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn output_rows<const A: usize, const M: usize, const X: usize>(
    ct: &[f32],
    t: usize,
    oc: usize,
    ty: usize,
    tw: usize,
    ow: usize,
    yr: &mut [f32],
    at: impl Fn([f32; A]) -> [f32; M],
) {
    debug_assert_eq!(X, A * A);
    for tx in 0..tw {
        let tc = ty * tw + tx;
        for o in (0..oc).step_by(OC_STEP) {
            let mv = load_tile::<X>(ct, t, oc, tc, o);
            // tmp[r][j] = (A^T M)[r][j]; y[r][s] = (tmp A)[r][s].
            let mut tmp = [[[0.0f32; OC_STEP]; A]; M];
            for j in 0..A {
                for e in 0..OC_STEP {
                    let v = at(std::array::from_fn(|i| mv[i * A + j][e]));
                    for r in 0..M {
                        tmp[r][j][e] = v[r];
                    }
                }
            }
            let mut yv = [[[0.0f32; OC_STEP]; M]; M];
            for r in 0..M {
                for e in 0..OC_STEP {
                    let v = at(std::array::from_fn(|j| tmp[r][j][e]));
                    for s in 0..M {
                        yv[r][s][e] = v[s];
                    }
                }
            }
            store_tile::<M>(yr, &yv, ow, oc, tx, o);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::conv::conv2d_reference;

    fn lcg(seed: &mut u64) -> f32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }

    /// Both tiles against the naive convolution, on awkward sizes (maps not a multiple of
    /// the tile, channel counts not a multiple of the vector step, pad 0 and 1), with bias,
    /// activation and residual. Tolerance: 2e-4 relative to the largest output (f32
    /// transforms of +-1 inputs, depth up to 9 * 40).
    #[test]
    fn matches_reference() {
        crate::nn::kernels::init().expect("kernel family");
        let mut seed = 7u64;
        for &(ic, oc, h, w, p) in &[
            (3, 5, 7, 7, 1),
            (17, 33, 14, 14, 1),
            (40, 24, 5, 9, 1),
            (8, 19, 9, 6, 0),
            (16, 16, 1, 1, 1),
            (9, 40, 20, 20, 1),
        ] {
            let g = ConvGeom {
                in_c: ic,
                out_c: oc,
                kh: 3,
                kw: 3,
                sh: 1,
                sw: 1,
                ph: p,
                pw: p,
            };
            let (oh, ow) = g.out_hw(h, w).unwrap();
            let x: Vec<f32> = (0..ic * h * w).map(|_| lcg(&mut seed)).collect();
            let wt: Vec<f32> = (0..oc * ic * 9).map(|_| lcg(&mut seed)).collect();
            let bias: Vec<f32> = (0..oc).map(|_| lcg(&mut seed)).collect();
            let res: Vec<f32> = (0..oc * oh * ow).map(|_| lcg(&mut seed)).collect();
            let mut want = vec![0.0; oc * oh * ow];
            conv2d_reference(&g, &x, 1, h, w, &wt, Some(&bias), &mut want);
            for (o, v) in want.iter_mut().enumerate() {
                *v = (*v + res[o]).max(0.0);
            }
            let scale = want.iter().fold(1.0f32, |a, v| a.max(v.abs()));
            for tile in [Tile::F23, Tile::F43] {
                let wg = WinogradT::new(tile, &wt, ic, oc);
                let mut got = vec![f32::NAN; oc * oh * ow];
                let ep = Epilogue {
                    bias: Some(&bias),
                    act: kernels::Act::Relu,
                    residual: Some((&res, oh * ow)),
                    ..Default::default()
                };
                wg.forward(&g, &x, h, w, oh, ow, &mut got, &ep);
                for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        (a - b).abs() <= 2e-4 * scale,
                        "{tile:?} {ic}->{oc} {h}x{w} pad {p}: [{i}] {a} vs {b}"
                    );
                }
                // A batch of two (the image and its negation, residuals repeated) gives
                // exactly what the images give one by one.
                let x2: Vec<f32> = x.iter().copied().chain(x.iter().map(|v| -v)).collect();
                let r2: Vec<f32> = res.iter().chain(&res).copied().collect();
                let ep2 = Epilogue {
                    residual: Some((&r2, oh * ow)),
                    ..ep
                };
                let mut got2 = vec![f32::NAN; 2 * oc * oh * ow];
                wg.forward_batch(&g, &x2, 2, h, w, oh, ow, &mut got2, &ep2);
                let xn: Vec<f32> = x.iter().map(|v| -v).collect();
                let mut one = vec![f32::NAN; oc * oh * ow];
                wg.forward(&g, &xn, h, w, oh, ow, &mut one, &ep);
                assert_eq!(&got2[..oc * oh * ow], &got[..], "{tile:?} batch image 0");
                assert_eq!(&got2[oc * oh * ow..], &one[..], "{tile:?} batch image 1");
            }
        }
    }
}
