//! Winograd F(4x4, 3x3) for 3x3 stride-2 convolutions with padding 1, by polyphase
//! decomposition (the decomposable Winograd method, Huang et al., AAAI 2020).
//!
//! Along one axis a stride-2 3-tap output `y[i] = g0 x[2i-1] + g1 x[2i] + g2 x[2i+1]` is the
//! 1-tap product `g1 e[i]` on the even phase `e[k] = x[2k]` plus the stride-1 2-tap
//! correlation of the odd phase `o[k] = x[2k-1]` with `[g0, g2]`, which Winograd F(4,2) computes
//! for four outputs with five multiplies (points 0, 1, -1, 2 and infinity). Four outputs then
//! take 4 + 5 = 9 products instead of 12, and a 4x4 output tile, its 9x9 input window taken
//! apart the same way along both axes, 81 instead of 144 (1.78x fewer multiply-adds).
//!
//! The 81 points (`py`, `px` in `0..9`: `0..4` the even phase, `4..9` the F(4,2) points) use
//! only 36 distinct weight matrices: the even-even block is the centre tap for all its 16
//! points, each F(4,2) point of the even-odd block shares one matrix over its four even rows
//! (and the odd-even block likewise), the odd-odd block has 25 of its own. Each distinct
//! matrix is one GEMM `M[u] (out_c x np T) = U[u] (out_c x in_c) * V[u] (in_c x np T)`
//! over all its `np` points' tiles at once (`group_points`): 36 products whose columns
//! are 16 T, 4 T or T wide (`T` tiles per image). The transforms are exact in integers:
//! `B^T` and `A^T` have small integer entries, `G` (the weights, per call) the sixths.
//!
//! Layouts: `V` is group-major, each group's `in_c` rows `np T` long (padded to whole cache
//! lines, read in place as the GEMM's B), a row holding its points one after the other and
//! each point's tiles in order. `M` is group-major too, `out_c` rows of `np T`.

use super::ConvGeom;
use crate::nn::kernels::{self, Epilogue, PackedA};
use crate::nn::layers::{with_scratch, with_small_scratch};
use rayon::prelude::*;

/// Distinct weight matrices (GEMMs): 1 + 5 + 5 + 25.
const GROUPS: usize = 36;

/// `B^T` of F(4,2): the five transformed values of five odd-phase inputs.
#[inline(always)]
fn bt5(d0: f32, d1: f32, d2: f32, d3: f32, d4: f32) -> [f32; 5] {
    [
        2.0 * (d0 - d2) + (d3 - d1),
        d3 - d2 - 2.0 * d1,
        d3 + 2.0 * d1 - 3.0 * d2,
        d3 - d1,
        d4 - d2 + 2.0 * (d1 - d3),
    ]
}

/// `A^T` of F(4,2) with the even phase added: output `i` of four from the even value `e` of
/// that output and the five F(4,2) products `m`.
#[inline(always)]
fn at5(e: [f32; 4], m: [f32; 5]) -> [f32; 4] {
    let (s, d) = (m[1] + m[2], m[1] - m[2]);
    [
        e[0] + m[0] + s + m[3],
        e[1] + d + 2.0 * m[3],
        e[2] + s + 4.0 * m[3],
        e[3] + d + 8.0 * m[3] + m[4],
    ]
}

/// Group and index in the group of point (`py`, `px`).
#[inline]
fn group_of(py: usize, px: usize) -> (usize, usize) {
    match (py < 4, px < 4) {
        (true, true) => (0, py * 4 + px),
        (true, false) => (1 + (px - 4), py),
        (false, true) => (6 + (py - 4), px),
        (false, false) => (11 + (py - 4) * 5 + (px - 4), 0),
    }
}

/// Points sharing group `u`'s weight matrix.
#[inline]
fn group_points(u: usize) -> usize {
    match u {
        0 => 16,
        1..=10 => 4,
        _ => 1,
    }
}

/// Floats of one row of `V` for a group of `np` points over `t` tiles: rounded up to whole
/// 64-byte lines so every row the GEMM reads in place starts on one.
fn v_row_len(np: usize, t: usize) -> usize {
    (np * t).div_ceil(16) * 16
}

/// The F(4x4, 3x3) stride-2 form of a 3x3 stride-2 pad-1 `in_c -> out_c` layer; `U` is made
/// from the layer's packed 3x3 weights per call, per block of output channels and group.
#[derive(Clone, Copy, Debug)]
pub struct WinogradS2 {
    in_c: usize,
    out_c: usize,
}

impl WinogradS2 {
    pub fn new(in_c: usize, out_c: usize) -> WinogradS2 {
        WinogradS2 { in_c, out_c }
    }

    /// Whether this form computes `g`: 3x3, stride 2, padding 1.
    pub fn supports(g: &ConvGeom) -> bool {
        g.kh == 3 && g.kw == 3 && g.sh == 2 && g.sw == 2 && g.ph == 1 && g.pw == 1
    }

    /// One image: `x` `[in_c, h, w]` into `out` `[out_c, oh, ow]`, `w_packed` the layer's
    /// packed 3x3 weights `[out_c, in_c * 9]`.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        w_packed: &PackedA,
        x: &[f32],
        h: usize,
        w: usize,
        oh: usize,
        ow: usize,
        out: &mut [f32],
        ep: &Epilogue,
    ) {
        let (ic, oc) = (self.in_c, self.out_c);
        assert!(
            w_packed.m() == oc && w_packed.k() == 9 * ic,
            "winograd_s2: weights {}x{} for a {ic}->{oc} 3x3 layer",
            w_packed.m(),
            w_packed.k()
        );
        assert!(
            oh == h.div_ceil(2) && ow == w.div_ceil(2),
            "winograd_s2: output size"
        );
        assert!(x.len() >= ic * h * w && out.len() >= oc * oh * ow);
        let (th, tw) = (oh.div_ceil(4), ow.div_ceil(4));
        let t = th * tw;
        let family = w_packed.family();
        let (mr, _) = family.tile();
        let panels = oc.div_ceil(mr);
        let mut vbase = [0usize; GROUPS + 1];
        for u in 0..GROUPS {
            vbase[u + 1] = vbase[u] + ic * v_row_len(group_points(u), t);
        }
        let vlen = vbase[GROUPS];
        let (blocks, per_block) = plan(oc, mr, t, rayon::current_num_threads());
        with_scratch(vlen, |v| {
            {
                let _s = crate::nn::profile::span(|| "  winograd_s2: input transform".into());
                let vp = crate::nn::SendPtr(v.as_mut_ptr());
                (0..ic).into_par_iter().for_each(|c| {
                    // SAFETY: channel c's row of each group (`v_row_len` floats at `vbase[g] + c
                    // * v_row_len`), disjoint from every other task's.
                    let mut rows: [&mut [f32]; GROUPS] = std::array::from_fn(|g| unsafe {
                        let rl = v_row_len(group_points(g), t);
                        std::slice::from_raw_parts_mut(vp.ptr().add(vbase[g] + c * rl), rl)
                    });
                    with_small_scratch(input_scratch_len(th, t), |s| {
                        input_transform(&x[c * h * w..(c + 1) * h * w], h, w, th, tw, &mut rows, s);
                    });
                });
            }
            let _s = crate::nn::profile::span(|| "  winograd_s2: weights, gemms, output".into());
            let v = &*v;
            let offs: Vec<Vec<usize>> = [16usize, 4, 1]
                .iter()
                .map(|&np| (0..ic).map(|c| c * v_row_len(np, t)).collect())
                .collect();
            let src = w_packed.data();
            let dst = crate::nn::SendPtr(out.as_mut_ptr());
            let none = Epilogue::default();
            (0..blocks).into_par_iter().for_each(|bk| {
                let (q0, q1) = (bk * per_block, ((bk + 1) * per_block).min(panels));
                let (i0, i1) = (q0 * mr, (q1 * mr).min(oc));
                let (rows, nt) = (i1 - i0, t);
                let pc = (q1 - q0) * ic;
                let mut mb = [0usize; GROUPS + 1];
                for g in 0..GROUPS {
                    mb[g + 1] = mb[g] + rows * group_points(g) * nt;
                }
                let (plen, ulen) = (9 * pc * mr, pc * mr + 16);
                let olen = output_scratch_len(th, tw);
                with_small_scratch(plen + ulen + mb[GROUPS] + olen, |s| {
                    let (planes, rest) = s.split_at_mut(plen);
                    let (u, rest) = rest.split_at_mut(ulen);
                    let (m, os) = rest.split_at_mut(mb[GROUPS]);
                    // The panels' slack (a GEMV step may read a vector past the last panel)
                    // holds zeros, not a previous task's floats.
                    u[pc * mr..].fill(0.0);
                    let wsrc = &src[q0 * 9 * ic * mr..q1 * 9 * ic * mr];
                    tap_planes(wsrc, pc, mr, planes);
                    for g in 0..GROUPS {
                        let np = group_points(g);
                        weight_group(planes, pc * mr, g, &mut u[..pc * mr]);
                        let b = kernels::RowsB {
                            data: &v[vbase[g]..vbase[g + 1]],
                            offs: &offs[match np {
                                16 => 0,
                                4 => 1,
                                _ => 2,
                            }],
                            rows: 1,
                            cols: np * nt,
                            row_stride: np * nt,
                        };
                        let mg = &mut m[mb[g]..mb[g + 1]];
                        // SAFETY: `mg` is this unit's `rows x np nt` matrix of group g.
                        unsafe {
                            kernels::sgemm_panels_rows_serial(
                                family,
                                u,
                                rows,
                                ic,
                                &b,
                                mg.as_mut_ptr(),
                                np * nt,
                                &none,
                            )
                        };
                    }
                    let m = &*m;
                    for o in i0..i1 {
                        // SAFETY: plane o of `out` (asserted in range); blocks write disjoint
                        // planes.
                        let op = unsafe {
                            std::slice::from_raw_parts_mut(dst.ptr().add(o * oh * ow), oh * ow)
                        };
                        output_transform(m, &mb, o - i0, o, nt, tw, oh, ow, op, 0, ep, os);
                    }
                });
            });
        });
    }
}

/// Floats of one block's `M` (81 points of its output channels over all tiles) that the
/// blocks of output channels are sized to: 512 KB, one core's L2.
/// Session 38 on the Zen 5 VM (1 MB L2 per core), in the network, paired at 640x640 / 640x480
/// (`twinchange --threads 2 bench yolo --config s --imgsz 640 --imgsz 640x480 --alternate
/// WINOGRAD_S2_BLOCK_M_FLOATS=131072,262144 --min-seconds 3`): twice as many 1.010 / 1.014
/// (controls 1.009 / 1.000): level. [`crate::tuning::WINOGRAD_S2_BLOCK_M_FLOATS`] overrides it.
pub(crate) const BLOCK_M_FLOATS: usize = 128 * 1024;

/// Taps and `G` coefficients of group `u`'s weight matrix: `U = sum coef[k] * w[tap[k]]`
/// over the first `n` (taps numbered `ky * 3 + kx`; zero coefficients left out).
fn group_taps(u: usize) -> ([usize; 4], [f32; 4], usize) {
    // Rows of G for F(4,2): the weights of [a, b] at each of the five points.
    const G: [[f64; 2]; 5] = [
        [0.5, 0.0],
        [-0.5, -0.5],
        [-1.0 / 6.0, 1.0 / 6.0],
        [1.0 / 6.0, 1.0 / 3.0],
        [0.0, 1.0],
    ];
    let mut taps = [0usize; 4];
    let mut coef = [0f32; 4];
    let mut n = 0;
    let mut add = |tap: usize, c: f64| {
        if c != 0.0 {
            taps[n] = tap;
            coef[n] = c as f32;
            n += 1;
        }
    };
    match u {
        0 => add(4, 1.0),
        1..=5 => {
            let q = G[u - 1];
            add(3, q[0]);
            add(5, q[1]);
        }
        6..=10 => {
            let q = G[u - 6];
            add(1, q[0]);
            add(7, q[1]);
        }
        _ => {
            let (a, b) = (G[(u - 11) / 5], G[(u - 11) % 5]);
            add(0, a[0] * b[0]);
            add(2, a[0] * b[1]);
            add(6, a[1] * b[0]);
            add(8, a[1] * b[1]);
        }
    }
    (taps, coef, n)
}

/// (blocks, panels per block) for an `out_c`-channel layer on `t` tiles: blocks as wide
/// as keep a block's `M` within [`BLOCK_M_FLOATS`], at least two per thread.
fn plan(oc: usize, mr: usize, t: usize, threads: usize) -> (usize, usize) {
    let panels = oc.div_ceil(mr);
    let per_block = (crate::tuning::WINOGRAD_S2_BLOCK_M_FLOATS.get() / (81 * mr * t))
        .min(panels.div_ceil(2 * threads))
        .max(1);
    (panels.div_ceil(per_block), per_block)
}

super::multiversion! {
    /// The 3x3 weights `src` (`pc` packed rows of `mr` lanes, `[pc][9][mr]`) as nine tap
    /// planes of `pc * mr` floats (`[9][pc][mr]`), in one pass over `src`.
    fn tap_planes => tap_planes_body(src: &[f32], pc: usize, mr: usize, planes: &mut [f32])
}

#[inline(always)]
fn tap_planes_body(src: &[f32], pc: usize, mr: usize, planes: &mut [f32]) {
    assert!(src.len() >= pc * 9 * mr && planes.len() >= 9 * pc * mr);
    #[inline(always)]
    fn run<const MR: usize>(src: &[f32], pc: usize, planes: &mut [f32]) {
        let mut it = planes.chunks_exact_mut(pc * MR);
        let mut p: [&mut [f32]; 9] = std::array::from_fn(|_| it.next().expect("9 planes"));
        for (j, s) in src[..pc * 9 * MR].chunks_exact(9 * MR).enumerate() {
            for (tap, pl) in p.iter_mut().enumerate() {
                let d: &mut [f32; MR] = (&mut pl[j * MR..(j + 1) * MR]).try_into().expect("MR");
                let v: &[f32; MR] = s[tap * MR..(tap + 1) * MR].try_into().expect("MR");
                *d = *v;
            }
        }
    }
    match mr {
        4 => run::<4>(src, pc, planes),
        6 => run::<6>(src, pc, planes),
        8 => run::<8>(src, pc, planes),
        _ => {
            for j in 0..pc {
                for tap in 0..9 {
                    let at = (j * 9 + tap) * mr;
                    planes[(tap * pc + j) * mr..(tap * pc + j + 1) * mr]
                        .copy_from_slice(&src[at..at + mr]);
                }
            }
        }
    }
}

super::multiversion! {
    /// Group `u`'s weight matrix (`len` floats: the packed panels of `U`) from the nine tap
    /// planes [`tap_planes`] makes.
    fn weight_group => weight_group_body(planes: &[f32], len: usize, u: usize, dst: &mut [f32])
}

#[inline(always)]
fn weight_group_body(planes: &[f32], len: usize, u: usize, dst: &mut [f32]) {
    let (gt, coef, n) = group_taps(u);
    debug_assert!(n != 3, "group {u}: three taps");
    let plane = |tap: usize| &planes[tap * len..(tap + 1) * len];
    let dst = &mut dst[..len];
    match n {
        1 => {
            let p0 = plane(gt[0]);
            for (d, &a) in dst.iter_mut().zip(p0) {
                *d = coef[0] * a;
            }
        }
        2 => {
            let (p0, p1) = (plane(gt[0]), plane(gt[1]));
            for e in 0..len {
                dst[e] = coef[0] * p0[e] + coef[1] * p1[e];
            }
        }
        _ => {
            // Four taps (no group has three: a zero of `G` removes a whole row or column
            // of the corner products).
            let (p0, p1, p2, p3) = (plane(gt[0]), plane(gt[1]), plane(gt[2]), plane(gt[3]));
            for e in 0..len {
                dst[e] = coef[0] * p0[e] + coef[1] * p1[e] + coef[2] * p2[e] + coef[3] * p3[e];
            }
        }
    }
}

/// Scratch floats of [`input_transform`]: the strip of the tiles' window rows (`72 t`), its
/// four-way split (`72 t`), the even column phases (`4 (9 t + 1)`), the windows' last
/// columns (`9 th`) and the 81 row-transformed streams of all `t` tiles.
fn input_scratch_len(th: usize, t: usize) -> usize {
    72 * t + 72 * t + 4 * (9 * t + 1) + 9 * th + 81 * t
}

super::multiversion! {
    /// One channel of the input transform: plane `x` (`h x w`) into its row of each group
    /// (`rows[u]`: the group's points one after the other, `th * tw` tiles each).
    fn input_transform => input_transform_body(
        x: &[f32], h: usize, w: usize, th: usize, tw: usize,
        rows: &mut [&mut [f32]; GROUPS], s: &mut [f32],
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn input_transform_body(
    x: &[f32],
    h: usize,
    w: usize,
    th: usize,
    tw: usize,
    rows: &mut [&mut [f32]; GROUPS],
    s: &mut [f32],
) {
    let t = th * tw;
    if t == 0 {
        return;
    }
    let base: [*mut f32; GROUPS] = std::array::from_fn(|u| rows[u].as_mut_ptr());
    let lens: [usize; GROUPS] = std::array::from_fn(|u| rows[u].len());
    let (strip, rest) = s.split_at_mut(72 * t);
    let (quad, rest) = rest.split_at_mut(72 * t);
    let (even, rest) = rest.split_at_mut(4 * (9 * t + 1));
    let (last, xr) = rest.split_at_mut(9 * th);
    let xr = &mut xr[..81 * t];
    // Row pass over the window rows of all tiles at once, so that every loop runs over
    // `9 t` tiles (a tile row holds as few as 5): the strip holds, window row r of tile row
    // ty at run `r th + ty` of `8 tw` floats, padded image row `8 ty + r - 1` (`[j]` = image
    // column `j - 1`, zero outside the image); `last` the column `8 tw` of each (the last
    // tile's ninth window column). Before session 35 each tile row's window rows were split
    // on their own (runs of 5-20 tiles: scalar code). The input transform's span in
    // `twinchange --threads 1 bench conv --case yolov5s_conv3x3s2 --act silu --rotate 4
    // --profile`, two rounds: 128->256 on 80x80 1.19-1.24 -> 0.89 ms, 256->512 on 40x40
    // 0.82-0.87 -> 0.78; in `bench yolo --config s --profile` (2 threads) 2.61 / 1.82 ->
    // 2.41 / 1.55 ms a pass; the whole pass level (8 interleaved rounds: paired 1.009, 0.983).
    for r in 0..9 {
        for ty in 0..th {
            let run = r * th + ty;
            let dst = &mut strip[run * 8 * tw..(run + 1) * 8 * tw];
            let iy = (8 * ty + r) as isize - 1;
            if iy < 0 || iy as usize >= h {
                dst.fill(0.0);
                last[run] = 0.0;
                continue;
            }
            let row = &x[iy as usize * w..(iy as usize + 1) * w];
            let n = w.min(8 * tw - 1);
            dst[0] = 0.0;
            dst[1..1 + n].copy_from_slice(&row[..n]);
            dst[1 + n..].fill(0.0);
            last[run] = if 8 * tw <= w { row[8 * tw - 1] } else { 0.0 };
        }
    }
    // Window column j of tile i (of `9 t`, in strip order) is `strip[8 i + j]` for j < 8:
    // split four ways by j % 4 (quarter k holds `strip[4 e + k]`, e = 2 i + j / 4), then
    // each quarter two ways by j / 4, into the odd columns' streams (`xr[cx][r][t]`, cx
    // 0..4: columns 1, 3, 5, 7) and the even columns (0, 2, 4, 6).
    let n9 = 9 * t;
    {
        let mut q = quad.chunks_exact_mut(18 * t);
        let q: [&mut [f32]; 4] = std::array::from_fn(|_| q.next().expect("4 quarters"));
        kernels::deinterleave4(strip, q);
    }
    let (e0, rest) = even.split_at_mut(n9 + 1);
    let (e2, rest) = rest.split_at_mut(n9 + 1);
    let (e4, e6) = rest.split_at_mut(n9 + 1);
    let (xo, xb) = xr.split_at_mut(4 * n9);
    let (c1, rest) = xo.split_at_mut(n9);
    let (c3, rest) = rest.split_at_mut(n9);
    let (c5, c7) = rest.split_at_mut(n9);
    let quarter = |k: usize| &quad[k * 18 * t..(k + 1) * 18 * t];
    super::split_pairs(quarter(0), &mut e0[..n9], &mut e4[..n9]);
    super::split_pairs(quarter(1), c1, c5);
    super::split_pairs(quarter(2), &mut e2[..n9], &mut e6[..n9]);
    super::split_pairs(quarter(3), c3, c7);
    // B^T over the even columns, the ninth column being the next tile's first (then the
    // last tile of each run corrected with its own).
    e0[n9] = 0.0;
    {
        let (b0, rest) = xb.split_at_mut(n9);
        let (b1, rest) = rest.split_at_mut(n9);
        let (b2, rest) = rest.split_at_mut(n9);
        let (b3, b4) = rest.split_at_mut(n9);
        let (p0, p0n) = (&e0[..n9], &e0[1..n9 + 1]);
        let (p2, p4, p6) = (&e2[..n9], &e4[..n9], &e6[..n9]);
        for i in 0..n9 {
            let b = bt5(p0[i], p2[i], p4[i], p6[i], p0n[i]);
            b0[i] = b[0];
            b1[i] = b[1];
            b2[i] = b[2];
            b3[i] = b[3];
            b4[i] = b[4];
        }
        for (run, &l) in last.iter().enumerate() {
            let i = run * tw + tw - 1;
            let b = bt5(e0[i], e2[i], e4[i], e6[i], l);
            b0[i] = b[0];
            b1[i] = b[1];
            b2[i] = b[2];
            b3[i] = b[3];
            b4[i] = b[4];
        }
    }
    // Column pass over all tiles at once, per column point cx: even rows pass through, odd
    // rows through B^T, into the nine points (py, cx) of `V`.
    let xr = &*xr;
    let xs = |r: usize, cx: usize| &xr[(cx * 9 + r) * t..(cx * 9 + r + 1) * t];
    for cx in 0..9 {
        let o: [&mut [f32]; 9] = std::array::from_fn(|py| {
            let (u, p) = group_of(py, cx);
            let at = p * t;
            assert!(at + t <= lens[u]);
            // SAFETY: in bounds (asserted) of group u's row; the nine (u, p) differ, so the
            // runs are disjoint, and `rows` is not used while they live.
            unsafe { std::slice::from_raw_parts_mut(base[u].add(at), t) }
        });
        let [o0, o1, o2, o3, o4, o5, o6, o7, o8] = o;
        let d: [&[f32]; 9] = std::array::from_fn(|r| &xs(r, cx)[..t]);
        split9(
            |e| std::array::from_fn(|r| d[r][e]),
            o0,
            o1,
            o2,
            o3,
            o4,
            o5,
            o6,
            o7,
            o8,
        );
    }
}

/// Nine output streams from nine inputs per element (`get(e)`: window rows or columns 0..9
/// of element `e`): the even ones (1, 3, 5, 7) pass through to `o0..o3`, the odd ones (0, 2,
/// ..., 8) through `B^T` to `o4..o8`. Separate parameters, so that the loop vectorises once
/// inlined (the outputs provably do not overlap).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn split9(
    get: impl Fn(usize) -> [f32; 9],
    o0: &mut [f32],
    o1: &mut [f32],
    o2: &mut [f32],
    o3: &mut [f32],
    o4: &mut [f32],
    o5: &mut [f32],
    o6: &mut [f32],
    o7: &mut [f32],
    o8: &mut [f32],
) {
    let n = o0.len();
    let (o1, o2, o3, o4) = (&mut o1[..n], &mut o2[..n], &mut o3[..n], &mut o4[..n]);
    let (o5, o6, o7, o8) = (&mut o5[..n], &mut o6[..n], &mut o7[..n], &mut o8[..n]);
    for e in 0..n {
        let d = get(e);
        o0[e] = d[1];
        o1[e] = d[3];
        o2[e] = d[5];
        o3[e] = d[7];
        let b = bt5(d[0], d[2], d[4], d[6], d[8]);
        o4[e] = b[0];
        o5[e] = b[1];
        o6[e] = b[2];
        o7[e] = b[3];
        o8[e] = b[4];
    }
}

/// Scratch floats of [`output_transform`]: the 36 x-transformed streams and the 16 output
/// streams of every tile, and the interleaved output rows.
fn output_scratch_len(th: usize, tw: usize) -> usize {
    let t = th * tw;
    36 * t + 16 * t + 16 * t + 8
}

super::multiversion! {
    /// Output channel `oc_at` (row `o` of the unit's `m`, group `u` at `mbase[u]`, `t` tiles
    /// of `tw` per tile row): its 81 streams through `A^T` along x then y, the tiles
    /// interleaved into rows and the epilogue applied, into `op` (`oh` rows of `ow`, the
    /// plane's columns `j0 ..`).
    fn output_transform => output_transform_body(
        m: &[f32], mbase: &[usize; GROUPS + 1], o: usize, oc_at: usize, t: usize, tw: usize,
        oh: usize, ow: usize, op: &mut [f32], j0: usize, ep: &Epilogue, s: &mut [f32],
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn output_transform_body(
    m: &[f32],
    mbase: &[usize; GROUPS + 1],
    o: usize,
    oc_at: usize,
    t: usize,
    tw: usize,
    oh: usize,
    ow: usize,
    op: &mut [f32],
    j0: usize,
    ep: &Epilogue,
    s: &mut [f32],
) {
    let (z, rest) = s.split_at_mut(36 * t);
    let (y, rows) = rest.split_at_mut(16 * t);
    let mrow = |py: usize, px: usize| {
        let (u, p) = group_of(py, px);
        let at = mbase[u] + o * group_points(u) * t + p * t;
        &m[at..at + t]
    };
    // z[py][x] = A^T along x of row py (9 rows, 4 outputs each), layout [py][x][t].
    for py in 0..9 {
        let (e0, e1, e2, e3) = (mrow(py, 0), mrow(py, 1), mrow(py, 2), mrow(py, 3));
        let (m0, m1, m2, m3, m4) = (
            mrow(py, 4),
            mrow(py, 5),
            mrow(py, 6),
            mrow(py, 7),
            mrow(py, 8),
        );
        let zr = &mut z[py * 4 * t..(py + 1) * 4 * t];
        let (z0, zr) = zr.split_at_mut(t);
        let (z1, zr) = zr.split_at_mut(t);
        let (z2, z3) = zr.split_at_mut(t);
        for e in 0..t {
            let a = at5(
                [e0[e], e1[e], e2[e], e3[e]],
                [m0[e], m1[e], m2[e], m3[e], m4[e]],
            );
            z0[e] = a[0];
            z1[e] = a[1];
            z2[e] = a[2];
            z3[e] = a[3];
        }
    }
    // y[r][x] = A^T along y of column x, layout [r][x][t].
    let zs = |py: usize, x: usize| &z[(py * 4 + x) * t..(py * 4 + x + 1) * t];
    for x in 0..4 {
        let (e0, e1, e2, e3) = (zs(0, x), zs(1, x), zs(2, x), zs(3, x));
        let (m0, m1, m2, m3, m4) = (zs(4, x), zs(5, x), zs(6, x), zs(7, x), zs(8, x));
        for e in 0..t {
            let a = at5(
                [e0[e], e1[e], e2[e], e3[e]],
                [m0[e], m1[e], m2[e], m3[e], m4[e]],
            );
            for r in 0..4 {
                y[(r * 4 + x) * t + e] = a[r];
            }
        }
    }
    // Interleave the tiles of each output row, then the epilogue over the plane.
    let rw = 4 * tw;
    for oy in 0..oh {
        let (ty, r) = (oy / 4, oy % 4);
        let ys = |x: usize| &y[(r * 4 + x) * t + ty * tw..(r * 4 + x) * t + (ty + 1) * tw];
        kernels::interleave4(
            [ys(0), ys(1), ys(2), ys(3)],
            &mut rows[oy * rw..(oy + 1) * rw],
        );
    }
    if rw == ow {
        kernels::epilogue_row(&mut op[..oh * ow], &rows[..oh * ow], oc_at, j0, ep);
    } else {
        for oy in 0..oh {
            kernels::epilogue_row(
                &mut op[oy * ow..(oy + 1) * ow],
                &rows[oy * rw..oy * rw + ow],
                oc_at,
                j0 + oy * ow,
                ep,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::kernels::Act;
    use crate::nn::rng::SplitMix64;

    /// Against the direct reference on odd and even map sizes (partial last tiles), channel
    /// counts that leave partial panels, weights packed for every family this CPU runs, on
    /// one and three threads (one block of output channels, or several).
    #[test]
    fn matches_the_reference() {
        let mut r = SplitMix64::new(23);
        let families = kernels::available_families();
        for &(ic, oc, h, w) in &[
            (1, 1, 1, 1),
            (3, 5, 2, 3),
            (5, 7, 13, 14),
            (16, 9, 22, 9),
            (8, 20, 17, 30),
            (33, 70, 16, 16),
            (64, 13, 40, 41),
            (128, 100, 20, 19),
            // Maps of more tiles than the automatic choice gives it (169 and 190).
            (4, 10, 100, 98),
            (7, 3, 77, 150),
        ] {
            let g = ConvGeom {
                in_c: ic,
                out_c: oc,
                kh: 3,
                kw: 3,
                sh: 2,
                sw: 2,
                ph: 1,
                pw: 1,
            };
            let (oh, ow) = g.out_hw(h, w).unwrap();
            let wt = r.fill(oc * ic * 9, -1.0, 1.0);
            let bias = r.fill(oc, -1.0, 1.0);
            let x = r.fill(ic * h * w, -1.0, 1.0);
            let ep = Epilogue {
                bias: Some(&bias),
                col_bias: None,
                act: Act::Silu,
                residual: None,
                residual_after_act: false,
            };
            let mut want = vec![0.0; oc * oh * ow];
            super::super::conv2d_reference(&g, &x, 1, h, w, &wt, Some(&bias), &mut want);
            for v in want.iter_mut() {
                *v = Act::Silu.apply(*v);
            }
            // Measured: 1.0e-4 at 1152 products per output (128 inputs, outputs of magnitude
            // ~10), 4.5e-5 at 576; direct f32 summation order differs by about a third of that.
            let tol = 1e-5 + 1e-6 * (9 * ic) as f32;
            for (&f, threads) in families.iter().flat_map(|f| [(f, 1), (f, 3)]) {
                let pw = PackedA::new_for(f, oc, ic * 9, &wt, ic * 9).unwrap();
                let mut out = vec![f32::NAN; oc * oh * ow];
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                pool.install(|| {
                    WinogradS2::new(ic, oc).forward(&pw, &x, h, w, oh, ow, &mut out, &ep)
                });
                let err = out
                    .iter()
                    .zip(&want)
                    .map(|(a, b)| {
                        if a.is_finite() {
                            (a - b).abs()
                        } else {
                            f32::INFINITY
                        }
                    })
                    .fold(0.0f32, f32::max);
                assert!(
                    err <= tol,
                    "{f} {threads} threads {ic}->{oc} {h}x{w}: err {err} (tolerance {tol})"
                );
            }
        }
    }
}
