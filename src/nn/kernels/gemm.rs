//! The BLIS-style five-loop GEMM over a family's microkernel, its threading, and the
//! small-`n` (GEMV-like) paths.
//!
//! ```text
//! loop 5  jc over N in steps of NC      B block columns           (task split over n)
//!  loop 4  pc over K in steps of KC     pack B[pc.., jc..] -> KC x NC in NR-wide panels (L3)
//!   loop 3  ic over M in steps of MC    A block MC x KC (packed once, in PackedA; L2)
//!    loop 2  jr over NC in steps of NR  B micro-panel KC x NR (L1)
//!     loop 1  ir over MC in steps of MR A micro-panel KC x MR, microkernel -> C tile
//! ```
//! The epilogue is applied by the microkernel's store in the last `pc` block; earlier
//! blocks store (first) or accumulate into C.
//!
//! Loops 1 and 2 swap when the packed B block is at most [`IR_OUTER_B_BYTES`] (short-K
//! products such as YOLOv5's 1x1 convs): each A micro-panel then sweeps the whole block
//! from L2, so C is written as `MR` row streams at a time instead of a column of tiles
//! across all `MC` rows (64-256 streams, more than the prefetchers follow; the stores then
//! stall the next microkernel call).

use super::dispatch::Kernels;
use super::pack::{ABuf, BIn, gather_b, pack_b, panel_width};
use super::simd::Tail;
use super::{Epilogue, PackedA, PackedB};
use crate::nn::SendPtr;
use rayon::prelude::*;
use std::cell::Cell;

/// Products below this many FLOPs stay on the calling thread.
const PARALLEL_MIN_FLOPS: usize = 1 << 21;
/// Up to this `n`, the packed path uses the GEMV-like panel product instead of packing B.
pub(crate) const GEMV_MAX_N: usize = 4;

/// Bytes of A [`run_rows`] keeps in cache while the tiles pass over it (an L2 share).
/// Session 38 on the Zen 5 VM (1 MB L2 per core), in the network, paired at 640x640 / 640x480
/// (`twinchange --threads 2 bench yolo --config s --imgsz 640 --imgsz 640x480 --alternate
/// GEMM_ROWS_A_BLOCK_BYTES=262144,524288 --min-seconds 3`): 512 KB 0.999 / 0.998 (controls
/// 0.989 / 0.998): level. [`crate::tuning::GEMM_ROWS_A_BLOCK_BYTES`] overrides it.
pub(crate) const ROWS_A_BLOCK_BYTES: usize = 256 * 1024;

// Per-thread scratch, taken out while in use (so a nested call on the same thread, e.g. a
// rayon steal while waiting, simply gets a fresh buffer) and put back for the next call.
thread_local! {
    static BT: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// `C = ep(A * B)` for packed `A` (`a.m x a.k`) and `B` (`a.k x n`), `C` at `c` with
/// leading dimension `ldc`, over the pool when `parallel` and the product is large enough,
/// else on this thread. The caller has checked every size.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_packed(
    kern: &Kernels,
    a: &PackedA,
    n: usize,
    b: BIn,
    c: *mut f32,
    ldc: usize,
    ep: &Epilogue,
    parallel: bool,
) {
    let (m, k) = (a.m(), a.k());
    if m == 0 || n == 0 {
        return;
    }
    let c = SendPtr(c);
    if k == 0 {
        for i in 0..m {
            for j in 0..n {
                // SAFETY: (i, j) is inside C (checked by the caller).
                unsafe { *c.ptr().add(i * ldc + j) = ep.apply(i, j, 0.0) };
            }
        }
        return;
    }
    if n <= GEMV_MAX_N {
        return gemv_packed(kern, a, n, b, c, ldc, ep, parallel);
    }
    let threads = if parallel {
        rayon::current_num_threads()
    } else {
        1
    };
    let flops = 2 * m * n * k;
    let (mr, nr) = (kern.mr, kern.nr);
    let (mp, np) = (m.div_ceil(mr), n.div_ceil(nr));
    let (mut mt, mut nt) = (1, 1);
    if threads > 1 && flops >= PARALLEL_MIN_FLOPS {
        // Split n first (each task packs only its own B columns), into chunks of at least
        // two panels; then m for what is left (each m-task packs its own copy of B).
        nt = threads.min(np / 2).max(1);
        mt = (threads / nt).min(mp).max(1);
    }
    let tasks = mt * nt;
    let task = |t: usize| {
        let (ti, tj) = (t / nt, t % nt);
        let i0 = (mp * ti / mt) * mr;
        let i1 = ((mp * (ti + 1) / mt) * mr).min(m);
        let j0 = (np * tj / nt) * nr;
        let j1 = ((np * (tj + 1) / nt) * nr).min(n);
        if i0 < i1 && j0 < j1 {
            // SAFETY: tasks cover disjoint [i0, i1) x [j0, j1) rectangles of C.
            unsafe { run_block(kern, a, &b, c, ldc, ep, i0, i1, j0, j1) };
        }
    };
    if tasks == 1 {
        task(0);
    } else {
        (0..tasks).into_par_iter().for_each(task);
    }
}

/// The five loops over `C[i0..i1, j0..j1]` (`i0` a multiple of MR).
///
/// # Safety
/// `c` must be valid for the rectangle and nobody else may write it concurrently.
#[allow(clippy::too_many_arguments)]
unsafe fn run_block(
    kern: &Kernels,
    a: &PackedA,
    b: &BIn,
    c: SendPtr,
    ldc: usize,
    ep: &Epilogue,
    i0: usize,
    i1: usize,
    j0: usize,
    j1: usize,
) {
    let (m, k) = (a.m(), a.k());
    let (kc_max, mc_max, nc_max) = kern.blocks();
    let (mr, nr, w) = (kern.mr, kern.nr, kern.w);
    let nc_max = if k <= kc_max {
        single_k_nc(nc_max, k, nr)
    } else {
        nc_max
    };
    let apanel = a.data();
    let direct = match *b {
        BIn::Mat { b, ldb } if i1 - i0 <= 2 * mr => Some((b, ldb)),
        _ => None,
    };
    let nc_cap = nc_max.min((j1 - j0).div_ceil(nr) * nr);
    super::pack::with_pooled(kc_max.min(k) * nc_cap, |bbuf| unsafe {
        // loop 5: jc
        let mut jc = j0;
        while jc < j1 {
            let nc = nc_max.min(j1 - jc);
            // loop 4: pc
            let mut pc = 0;
            while pc < k {
                let kc = kc_max.min(k - pc);
                // Few rows of A (at most two micro-panels reuse each B panel): read the
                // full-width B panels in place instead of packing them; pack only the
                // narrower last panel.
                let full = if direct.is_some() { nc / nr * nr } else { 0 };
                if full < nc {
                    pack_b(b, pc, kc, jc + full, nc - full, nr, w, bbuf);
                }
                let last = pc + kc == k;
                // loop 3: ic
                let mut ic = i0;
                while ic < i1 {
                    let mc = mc_max.min(i1 - ic);
                    // One microkernel call: B panel `q` (columns `jr ..`), A panel at row `i`.
                    let tile = |jr: usize, q: usize, ir: usize| {
                        let wp = panel_width(nc - jr, nr, w);
                        let cols = (nc - jr).min(wp);
                        let (bp, bs) = match direct {
                            Some((bm, ldb)) if jr < full => {
                                (bm.as_ptr().add((pc) * ldb + jc + jr), ldb)
                            }
                            _ => (bbuf.as_ptr().add((q - full / nr) * nr * kc), wp),
                        };
                        let i = ic + ir;
                        let rows = mr.min(m - i);
                        let ap = apanel.as_ptr().add((i / mr) * k * mr + pc * mr);
                        let tail = Tail {
                            load_c: pc > 0,
                            ep: if last { Some(ep) } else { None },
                            i0: i,
                            j0: jc + jr,
                        };
                        (kern.micro)(
                            wp / w,
                            kc,
                            ap,
                            bp,
                            bs,
                            c.ptr().add(i * ldc + jc + jr),
                            ldc,
                            rows,
                            cols,
                            &tail,
                        );
                        cols
                    };
                    if direct.is_none() && ir_outer(kc * nc * 4) {
                        // loop 1 outside loop 2: one A micro-panel over the B block.
                        let mut ir = 0;
                        while ir < mc {
                            let (mut jr, mut q) = (0, 0);
                            while jr < nc {
                                jr += tile(jr, q, ir);
                                q += 1;
                            }
                            ir += mr;
                        }
                    } else {
                        // loop 2: jr
                        let (mut jr, mut q) = (0, 0);
                        while jr < nc {
                            // loop 1: ir
                            let mut cols = 0;
                            let mut ir = 0;
                            while ir < mc {
                                cols = tile(jr, q, ir);
                                ir += mr;
                            }
                            jr += cols;
                            q += 1;
                        }
                    }
                    ic += mc;
                }
                pc += kc;
            }
            jc += nc;
        }
    })
}

/// Whether [`run_block`] runs loop 1 (A micro-panels) outside loop 2 (B micro-panels) for a
/// packed B block of `b_bytes`: when the block stays in L2 while every A micro-panel sweeps
/// it. `TWINCHANGE_IR_OUTER=1` / `=0` forces either order (for tuning runs).
fn ir_outer(b_bytes: usize) -> bool {
    static V: std::sync::OnceLock<Option<bool>> = std::sync::OnceLock::new();
    let o = *V.get_or_init(|| match std::env::var("TWINCHANGE_IR_OUTER").as_deref() {
        Ok("1") => Some(true),
        Ok("0") => Some(false),
        _ => None,
    });
    o.unwrap_or(b_bytes <= crate::tuning::GEMM_IR_OUTER_B_BYTES.get())
}

/// Bytes of a packed B block when K fits one block ([`single_k_nc`]): half of a 512 KB L2.
/// Session 38 on the Zen 5 VM (1 MB L2 per core), in the network, paired at 640x640 / 640x480
/// (`twinchange --threads 2 bench yolo --config s --imgsz 640 --imgsz 640x480 --alternate
/// GEMM_SINGLE_K_B_BYTES=262144,524288,131072 --min-seconds 3`): 512 KB 1.003 / 1.010, 128 KB
/// 0.997 / 0.995 (controls 0.994 / 0.995): level. [`crate::tuning::GEMM_SINGLE_K_B_BYTES`]
/// overrides it.
pub(crate) const SINGLE_K_B_BYTES: usize = 256 * 1024;

/// The B block width for a product whose K fits one block (the 1x1 convolutions: K = the
/// input channels): narrow enough that the block packed from the activations stays in L2
/// ([`SINGLE_K_B_BYTES`]: 512 columns for K = 128, 256 for K = 256) instead of the family's
/// `nc` (3072 columns for AVX2, up to 3 MB). Each block is then packed, swept by every A
/// micro-panel ([`ir_outer`]) and left, without a trip to L3 and back: with one K block
/// and M no larger than a few `mc` rows, nothing gains from a wider block. Measured on the
/// 2-vCPU Zen 2 VM (`tools/ab_interleave.py 4` of `twinchange --threads 2 bench conv --case
/// yolov5s_c3_1x1,yolov5n_c3_1x1 --act silu --rotate 4`, minima, `TWINCHANGE_GEMM_BLOCKS`
/// setting the width): YOLOv5s 64->32 and 64->64 on 160x160 0.80-0.86x, 128->128 on 80x80
/// 0.90x (medians 0.81x), 256->64 on 80x80 0.93x, 256->256 on 40x40 0.98x; YOLOv5n 32->32
/// on 160x160 0.80x, 64->64 on 80x80 0.87x; the K = 512 layers (two K blocks, unchanged
/// here) 0.98-1.03x with narrower blocks.
pub(crate) fn single_k_nc(nc_max: usize, k: usize, nr: usize) -> usize {
    let nr = nr.max(1);
    let cols = crate::tuning::GEMM_SINGLE_K_B_BYTES.get() / (4 * k.max(1));
    (cols / nr * nr).clamp(nr, nc_max.max(nr))
}

/// Packed B blocks up to this size are swept by each A micro-panel in turn ([`ir_outer`]):
/// half of a 512 KB L2, KC x NC = 64 x 1024 floats.
/// Session 38 on the Zen 5 VM (1 MB L2 per core), in the network, paired at 640x640 / 640x480
/// (`twinchange --threads 2 bench yolo --config s --imgsz 640 --imgsz 640x480 --alternate
/// GEMM_IR_OUTER_B_BYTES=262144,524288 --min-seconds 3`): 512 KB 1.001 / 0.994 (controls 1.003
/// / 1.002): level. [`crate::tuning::GEMM_IR_OUTER_B_BYTES`] overrides it.
pub(crate) const IR_OUTER_B_BYTES: usize = 256 * 1024;

/// Small `n`: stream each packed A panel once against the compact `k x n` B.
#[allow(clippy::too_many_arguments)]
fn gemv_packed(
    kern: &Kernels,
    a: &PackedA,
    n: usize,
    b: BIn,
    c: SendPtr,
    ldc: usize,
    ep: &Epilogue,
    parallel: bool,
) {
    let (m, k, mr) = (a.m(), a.k(), kern.mr);
    let mut bt = BT.take();
    bt.resize(k * n, 0.0);
    gather_b(&b, k, n, &mut bt);
    let panels = m.div_ceil(mr);
    let data = a.data();
    let one = |q: usize| {
        let mut out = [0.0f32; 64];
        // SAFETY: panel q has k*mr floats plus the buffer's slack; out holds n*mr <= 64.
        unsafe {
            (kern.gemv)(
                n,
                k,
                data.as_ptr().add(q * k * mr),
                bt.as_ptr(),
                out.as_mut_ptr(),
            )
        };
        let i0 = q * mr;
        for r in 0..mr.min(m - i0) {
            for j in 0..n {
                // SAFETY: (i0 + r, j) is inside C; rows are disjoint between panels.
                unsafe { *c.ptr().add((i0 + r) * ldc + j) = ep.apply(i0 + r, j, out[j * mr + r]) };
            }
        }
    };
    let threads = rayon::current_num_threads();
    if parallel && threads > 1 && 2 * m * n * k >= PARALLEL_MIN_FLOPS / 4 && panels > 1 {
        let chunk = panels.div_ceil(threads);
        (0..threads).into_par_iter().for_each(|t| {
            for q in t * chunk..((t + 1) * chunk).min(panels) {
                one(q);
            }
        });
    } else {
        (0..panels).for_each(one);
    }
    BT.set(bt);
}

/// Small `n` with unpacked A: dot products of A's rows with B's columns.
#[allow(clippy::too_many_arguments)]
pub(crate) fn dot_unpacked(
    kern: &Kernels,
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: BIn,
    c: *mut f32,
    ldc: usize,
    ep: &Epilogue,
) {
    let c = SendPtr(c);
    // bt: B transposed, n x k.
    let mut bt = BT.take();
    bt.resize(n * k, 0.0);
    let mut row = [0.0f32; GEMV_MAX_N];
    for p in 0..k {
        b.row(p, 0, &mut row[..n]);
        for (j, &x) in row[..n].iter().enumerate() {
            bt[j * k + p] = x;
        }
    }
    let one = |i: usize| {
        let mut out = [0.0f32; GEMV_MAX_N];
        // SAFETY: row i of A has k floats; out holds n <= GEMV_MAX_N.
        unsafe { (kern.dot)(k, a.as_ptr().add(i * lda), bt.as_ptr(), n, out.as_mut_ptr()) };
        for (j, &x) in out.iter().enumerate().take(n) {
            // SAFETY: (i, j) inside C, rows disjoint between tasks.
            unsafe { *c.ptr().add(i * ldc + j) = ep.apply(i, j, x) };
        }
    };
    let threads = rayon::current_num_threads();
    if threads > 1 && 2 * m * n * k >= PARALLEL_MIN_FLOPS / 4 && m > 1 {
        let chunk = m.div_ceil(threads);
        (0..threads).into_par_iter().for_each(|t| {
            for i in t * chunk..((t + 1) * chunk).min(m) {
                one(i);
            }
        });
    } else {
        (0..m).for_each(one);
    }
    BT.set(bt);
}

/// `C = ep(A * B)` for packed `A` and a B whose rows are read in place (see
/// [`super::RowsB`]): no B packing at all. Columns are tiled output row by output row
/// (tiles of at most `NR` columns that never cross a row), K in `KC` blocks so that a tile's B rows stay
/// in L1 while every A panel passes over them; (tile, A panel) pairs are split evenly over
/// the threads. The caller has checked every size.
/// A is `apanel`: the panels of `m x k` packed as in [`PackedA`] for `kern`'s family.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_rows(
    kern: &Kernels,
    apanel: &[f32],
    (m, k): (usize, usize),
    b: &super::RowsB,
    c: *mut f32,
    ldc: usize,
    ep: &Epilogue,
    parallel: bool,
) {
    // Rows that follow each other in memory form one long row.
    let (rows, cols) = if b.rows == 1 || b.row_stride == b.cols {
        (1, b.rows * b.cols)
    } else {
        (b.rows, b.cols)
    };
    let n = rows * cols;
    if m == 0 || n == 0 {
        return;
    }
    let c = SendPtr(c);
    let (mr, nr, w) = (kern.mr, kern.nr, kern.w);
    let kc_max = even_kc(k, kern.blocks().0);
    // Tiles per row, with the row's vectors spread evenly over them (160 columns of 16-lane
    // vectors: 3+3+2+2 vectors rather than 3+3+3+1).
    let tpr = cols.div_ceil(nr);
    let vecs = cols.div_ceil(w);
    let tiles = rows * tpr;
    let mp = m.div_ceil(mr);
    let threads = rayon::current_num_threads();
    // Work units are (tile, A panel) pairs in tile-major order, split evenly over the tasks:
    // a task takes whole tiles where it can and shares a tile's A panels at its ends (9
    // tiles of a 20x20 map on 2 threads split 4.5 / 4.5, not 4 / 5).
    let units = tiles * mp;
    let tasks = if parallel && threads > 1 && 2 * m * n * k >= PARALLEL_MIN_FLOPS {
        threads.min(units)
    } else {
        1
    };
    // A larger than an L2 share is multiplied in blocks of `mcp` panels: every tile of the
    // task passes over one block (for one K block) before the next, so A comes from memory
    // once per call instead of once per tile (YOLOv5s's 3x3 s2 256->512: 4.7 MB of weights,
    // 2 tiles per band). On the 2-vCPU Intel VM this measured equal within noise (yolov5s
    // minima 70.9 vs 71.0 ms), where the weights stay in its large L3; it bounds the traffic
    // on machines with less. Smaller A keeps the tile-major order, every panel in cache.
    let a_bytes = mp * mr * k * 4;
    let a_block = crate::tuning::GEMM_ROWS_A_BLOCK_BYTES.get();
    let mcp = if a_bytes > a_block {
        (a_block / (mr * kc_max.min(k) * 4)).max(1)
    } else {
        mp
    };
    let task = |t: usize| {
        let (u0, u1) = (units * t / tasks, units * (t + 1) / tasks);
        if u0 == u1 {
            return;
        }
        let (t0, t1) = (u0 / mp, (u1 - 1) / mp);
        // One (tile, K block, panels) step: the microkernel over panels `qs` of `tile`.
        let run = |tile: usize, pc: usize, kc: usize, qs: std::ops::Range<usize>| {
            let (y, tx) = (tile / tpr, tile % tpr);
            let (v0, v1) = (vecs * tx / tpr, vecs * (tx + 1) / tpr);
            let x0 = v0 * w;
            let tcols = (v1 * w).min(cols) - x0;
            let nv = v1 - v0;
            let j0 = y * cols + x0;
            let last = pc + kc == k;
            // SAFETY: the caller checked that every row read lies inside `b.data` and
            // that the C tile lies inside C; tasks write disjoint (tile, panel) blocks of C.
            unsafe {
                let bp = b.data.as_ptr().add(y * b.row_stride + x0);
                for q in qs {
                    let i = q * mr;
                    let tail = Tail {
                        load_c: pc > 0,
                        ep: if last { Some(ep) } else { None },
                        i0: i,
                        j0,
                    };
                    (kern.micro_rows)(
                        nv,
                        kc,
                        apanel.as_ptr().add(q * k * mr + pc * mr),
                        bp,
                        b.offs.as_ptr().add(pc),
                        c.ptr().add(i * ldc + j0),
                        ldc,
                        mr.min(m - i),
                        tcols,
                        &tail,
                    );
                }
            }
        };
        // The task's panels of `tile` (it may share the first and last tile).
        let panels =
            |tile: usize| u0.max(tile * mp) - tile * mp..u1.min((tile + 1) * mp) - tile * mp;
        if a_bytes <= a_block {
            for tile in t0..=t1 {
                let mut pc = 0;
                while pc < k {
                    let kc = kc_max.min(k - pc);
                    run(tile, pc, kc, panels(tile));
                    pc += kc;
                }
            }
            return;
        }
        let mut pc = 0;
        while pc < k {
            let kc = kc_max.min(k - pc);
            for qb in (0..mp).step_by(mcp) {
                for tile in t0..=t1 {
                    let ps = panels(tile);
                    let qs = ps.start.max(qb)..ps.end.min(qb + mcp);
                    if !qs.is_empty() {
                        run(tile, pc, kc, qs);
                    }
                }
            }
            pc += kc;
        }
    };
    if tasks == 1 {
        task(0);
    } else {
        (0..tasks).into_par_iter().for_each(task);
    }
}

/// The K block length for `k` in blocks of at most `kc_max`: the blocks as even as
/// possible (288 = 144 + 144 rather than 256 + 32), so no block is a short pass that
/// reloads and stores the C tile for a few rank-1 updates. 3x3 s2 32->64 (k = 288) on
/// 320x320: 4.28 -> 4.15 ms, on 160x160: 1.015 -> 0.985 ms; layers whose k splits evenly
/// already are unchanged (minima of four interleaved rounds, 2 threads, Intel VM).
pub(crate) fn even_kc(k: usize, kc_max: usize) -> usize {
    let blocks = k.div_ceil(kc_max.max(1)).max(1);
    k.div_ceil(blocks).max(1)
}

/// `C = A * B` for `A` given transposed (`at`, `k x m` at `ldat`) and pre-packed `B`:
/// A is packed once into MR-row panels (shared by all tasks), the tasks split the
/// (B panel, A panel) tiles in B-panel order (each streams its part of B, the weights,
/// about once); K in `KC` blocks so that a B panel
/// block stays in L1 while every A panel passes over it.
/// Pack a gathered A ([`super::GatherA`]) into MR-row panels in `buf` (panel `q`, column
/// `p`: the `mr` values `A[q*mr + r, p]`, zero past `m`), panels in parallel when there
/// are several. The caller has checked that every offset pair lies inside `a.data`.
pub(crate) fn pack_gather_a(a: &super::GatherA, mr: usize, buf: &mut ABuf, parallel: bool) {
    let (m, k) = (a.row_offs.len(), a.col_offs.len());
    let mp = m.div_ceil(mr);
    *buf = std::mem::take(buf).resized(mp * mr * k + 16);
    let _s = crate::nn::profile::span(|| "  packed_b: pack A".into());
    let ap = &mut buf.as_mut_slice()[..mp * mr * k];
    // Rows at consecutive offsets (a transposed NCHW map): each panel column is one
    // contiguous run.
    let consecutive = a.row_offs.windows(2).all(|w| w[1] == w[0] + 1);
    let one = |(q, panel): (usize, &mut [f32])| {
        let (i0, rows) = (q * mr, mr.min(m - q * mr));
        let ro = &a.row_offs[i0..i0 + rows];
        if consecutive {
            for (col, &co) in panel.chunks_exact_mut(mr).zip(a.col_offs) {
                let src = &a.data[co + ro[0]..co + ro[0] + rows];
                // Fixed-size copies for the families' MR (a runtime length is a memcpy
                // call per panel column).
                match (rows, mr) {
                    (8, 8) => copy_fixed::<8>(col, src),
                    (6, 6) => copy_fixed::<6>(col, src),
                    (4, 4) => copy_fixed::<4>(col, src),
                    _ => {
                        col[..rows].copy_from_slice(src);
                        col[rows..].fill(0.0);
                    }
                }
            }
            return;
        }
        for (col, &co) in panel.chunks_exact_mut(mr).zip(a.col_offs) {
            for (x, &o) in col.iter_mut().zip(ro) {
                // SAFETY: every row offset plus every column offset is inside `a.data`
                // (checked by the caller against the largest of each).
                *x = unsafe { *a.data.get_unchecked(co + o) };
            }
            if rows < mr {
                col[rows..].fill(0.0);
            }
        }
    };
    // In parallel only for large A (1 MB and up: a YOLOv5 Detect head's cells): a small one
    // packs faster on one core than split over cores whose caches then trade its source
    // lines (ResNet-18's layer4 3x3 s2 with 49 pixel rows, 0.5 MB: 0.09 -> 0.07 ms).
    if parallel && mp > 1 && mp * mr * k >= 1 << 18 && rayon::current_num_threads() > 1 {
        ap.par_chunks_mut(k * mr).enumerate().for_each(one);
    } else {
        ap.chunks_mut(k * mr).enumerate().for_each(one);
    }
}

/// `C = ep(A * B)` for A already in MR-row panels (`apk`, `m` rows, depth `b.k()`) and a
/// pre-packed `B`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_packed_b(
    kern: &Kernels,
    apk: &[f32],
    m: usize,
    b: &PackedB,
    c: *mut f32,
    ldc: usize,
    ep: &Epilogue,
    parallel: bool,
) {
    let (k, n) = (b.k(), b.n());
    let (mr, nr, w) = (kern.mr, kern.nr, kern.w);
    let mp = m.div_ceil(mr);
    let np = n.div_ceil(nr);
    let threads = rayon::current_num_threads();
    let nt = if parallel && threads > 1 && 2 * m * n * k >= PARALLEL_MIN_FLOPS {
        threads.min(np * mp)
    } else {
        1
    };
    // K is blocked only beyond 4096: a B panel of the full depth (a 4608-deep 3x3x512 conv:
    // 884 KB) stays in L2 while the few A panels pass over it, and C is stored once
    // (measured: 512->512 3x3 on 7x7, 0.74 ms at KC = 256, 0.64 ms unblocked, 2 threads).
    let kc_max = 4096;
    let c = SendPtr(c);
    let bdata = b.data();
    // Work units are (B panel, A panel) pairs, split evenly over the tasks. With few A
    // panels (a 7x7 map) in B-panel order, so that each task streams its part of B (the
    // weights) once and 11 B panels on 2 threads do not split 6/5; with many (a Detect
    // head over 4800 cells) in A-panel order, so that each task writes whole rows of C
    // (split by B panel, two threads would share every row's cache lines).
    let units = np * mp;
    let a_major = mp >= 4 * nt;
    let task = |t: usize| {
        let (u0, u1) = (units * t / nt, units * (t + 1) / nt);
        for pc in (0..k).step_by(kc_max) {
            let kc = kc_max.min(k - pc);
            for u in u0..u1 {
                let (q, ai) = if a_major {
                    (u % np, u / np)
                } else {
                    (u / mp, u % mp)
                };
                let j0 = q * nr;
                let cols = nr.min(n - j0);
                let nv = panel_width(cols, nr, w) / w;
                let i = ai * mr;
                let tail = Tail {
                    load_c: pc > 0,
                    ep: if pc + kc == k { Some(ep) } else { None },
                    i0: i,
                    j0,
                };
                // SAFETY: panels hold k*mr (A) and k*nr (B) floats; the C tile lies inside
                // C (checked by the caller); tasks write disjoint tiles.
                unsafe {
                    (kern.micro)(
                        nv,
                        kc,
                        apk.as_ptr().add(ai * k * mr + pc * mr),
                        bdata.as_ptr().add((q * k + pc) * nr),
                        nr,
                        c.ptr().add(i * ldc + j0),
                        ldc,
                        mr.min(m - i),
                        cols,
                        &tail,
                    )
                };
            }
        }
    };
    if nt == 1 {
        task(0);
    } else {
        (0..nt).into_par_iter().for_each(task);
    }
}

#[inline(always)]
fn copy_fixed<const N: usize>(dst: &mut [f32], src: &[f32]) {
    let v: [f32; N] = src[..N].try_into().expect("N floats");
    dst[..N].copy_from_slice(&v);
}
