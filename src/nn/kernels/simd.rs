//! The kernel bodies, written once and generic over a vector type.
//!
//! Every family (scalar, AVX2, AVX-512, NEON) implements [`Simd`] for a zero-sized marker
//! type with `#[inline(always)]` methods over its intrinsics, and instantiates the bodies
//! below inside its own `#[target_feature(enable = ...)]` wrappers, so that the whole
//! microkernel (loads, FMAs, epilogue, stores) is compiled for that instruction set.
//!
//! Layouts (shared with `pack.rs`):
//! - packed A: panels of `MR` rows; inside a panel, column `p` of the panel is the `MR`
//!   consecutive values `A[i0..i0+MR, p]` (zero padded past `m`).
//! - packed B: panels of `nv * W` columns; inside a panel, row `p` is `nv * W` consecutive
//!   values `B[p, j0..j0 + nv*W]` (zero padded past `n`).

use super::{Act, Epilogue};
use std::mem::MaybeUninit;

/// The vector operations the kernel bodies need. All methods are `unsafe` because they
/// are only sound inside a function compiled with the family's target features, and the
/// pointer ones read or write `W` (or `n`) floats.
pub(crate) trait Simd: Copy {
    /// Lanes per vector.
    const W: usize;
    type V: Copy;
    unsafe fn zero() -> Self::V;
    unsafe fn splat(x: f32) -> Self::V;
    unsafe fn load(p: *const f32) -> Self::V;
    unsafe fn store(p: *mut f32, v: Self::V);
    /// Load `n < W` lanes, the others are zero.
    unsafe fn load_part(p: *const f32, n: usize) -> Self::V;
    /// Store the first `n < W` lanes.
    unsafe fn store_part(p: *mut f32, v: Self::V, n: usize);
    /// `a * b + c`.
    unsafe fn fma(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// `a * b - c`, rounded once.
    // Used by the x86-64 families' exponentials only (unused in an aarch64 build).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    #[inline(always)]
    unsafe fn fmsub(a: Self::V, b: Self::V, c: Self::V) -> Self::V {
        unsafe { Self::fma(a, b, Self::sub(Self::zero(), c)) }
    }
    unsafe fn add(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn sub(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn mul(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn div(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn max(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn min(a: Self::V, b: Self::V) -> Self::V;
    /// Round to nearest (ties to even).
    unsafe fn round(a: Self::V) -> Self::V;
    /// `2^n` for integral `n` in `[-126, 127]`.
    unsafe fn pow2i(n: Self::V) -> Self::V;
    /// Sum of the lanes.
    unsafe fn hsum(v: Self::V) -> f32;
    /// `e^-x` (what SiLU and the sigmoid need; tanh takes `e^-(-2x)`): [`exp_vec`] of the
    /// negated argument unless the family has something faster.
    #[inline(always)]
    unsafe fn exp_neg(x: Self::V) -> Self::V {
        unsafe { exp_vec::<Self>(Self::sub(Self::zero(), x)) }
    }
    /// Whether the offset-row microkernel ([`micro_rows`]) prefetches, on each rank-1 step,
    /// the lines the next tile of the same output row will read. Where the hardware
    /// prefetchers follow those row streams by themselves the hints only take load slots:
    /// on the 2-vCPU Intel VM both x86-64 families run faster without them (3x3 s2 layers,
    /// interleaved minima, 2 threads, AVX-512: YOLOv5n's 16->32 on 320x320 1.15 -> 1.11 ms,
    /// YOLOv5s's 64->128 on 160x160 3.64 -> 3.53 ms; AVX2: 1.53 -> 1.44 ms, 5.75 -> 5.48 ms).
    /// NEON keeps them (not measured on a Cortex-A72 yet).
    const PREFETCH_NEXT_TILE: bool = true;
    /// Rank-1 steps per trip of the microkernels' K loops (the rest of `kc` runs one step
    /// per trip). Where the core retires the loop's pointer steps, compare and branch
    /// in the same slots as the loads and FMAs, a longer body leaves more of them to the
    /// FMAs; the sums are the same (the steps keep their order).
    const K_UNROLL: usize = 1;
    /// Whether the packed microkernel ([`micro`]) prefetches the B row 64 steps ahead.
    const PREFETCH_B_ROWS: bool = true;
    /// Whether the offset-row microkernel ([`micro_rows`]) prefetches packed A 128 steps
    /// ahead.
    const PREFETCH_A_ROWS: bool = true;
    /// Hint that the cache line at `p` will be read soon (no-op where unsupported).
    #[inline(always)]
    unsafe fn prefetch(p: *const f32) {
        let _ = p;
    }
    /// `d[k][e] = src[4e + k]` for `e < n`, `k < 4` (see [`Deint4Fn`]); families with a
    /// de-interleaving load or a two-source permute override this loop.
    #[inline(always)]
    unsafe fn deinterleave4(src: *const f32, d: [*mut f32; 4], n: usize) {
        unsafe { deinterleave4_scalar(src, d, n, 0) }
    }
    /// `dst[4e + k] = s[k][e]` for `e < n`, `k < 4` (see [`Int4Fn`]): the inverse of
    /// [`Simd::deinterleave4`]; families with an interleaving store or in-lane unpacks
    /// override this loop.
    #[inline(always)]
    unsafe fn interleave4(s: [*const f32; 4], dst: *mut f32, n: usize) {
        unsafe { interleave4_scalar(s, dst, n, 0) }
    }
}

/// The scalar de-interleave of groups `e0 .. n` (the tail of a vector version).
#[inline(always)]
pub(crate) unsafe fn deinterleave4_scalar(src: *const f32, d: [*mut f32; 4], n: usize, e0: usize) {
    unsafe {
        for e in e0..n {
            for (k, dk) in d.iter().enumerate() {
                *dk.add(e) = *src.add(4 * e + k);
            }
        }
    }
}

/// The scalar interleave of groups `e0 .. n` (the tail of a vector version).
#[inline(always)]
pub(crate) unsafe fn interleave4_scalar(s: [*const f32; 4], dst: *mut f32, n: usize, e0: usize) {
    unsafe {
        for e in e0..n {
            for (k, sk) in s.iter().enumerate() {
                *dst.add(4 * e + k) = *sk.add(e);
            }
        }
    }
}

/// Join 4 phase streams of `n` floats into `4n` interleaved ones: `dst[4e + k] = s[k][e]`
/// (Winograd F(4,3)'s output tiles, four columns each, into output rows). No two overlap.
pub(crate) type Int4Fn = unsafe fn(s: [*const f32; 4], dst: *mut f32, n: usize);

/// Split `4n` interleaved floats by phase: `d[k][e] = src[4e + k]` (a 4-way column-phase
/// split, as Winograd F(4,3)'s input transform needs). `src` holds `4n` floats, each
/// `d[k]` `n`; none overlap.
pub(crate) type Deint4Fn = unsafe fn(src: *const f32, d: [*mut f32; 4], n: usize);

/// What the microkernel does with its accumulators when it stores the tile.
pub(crate) struct Tail<'a> {
    /// Add the current contents of C (a later `pc` block of the K loop).
    pub load_c: bool,
    /// Apply the epilogue (the last `pc` block); `(i0, j0)` is the tile's origin in C.
    pub ep: Option<&'a Epilogue<'a>>,
    pub i0: usize,
    pub j0: usize,
}

/// The microkernel signature every family exposes: `nv` vectors of `W` columns, `kc` steps
/// of the K loop, packed A panel `a` (`MR` rows), B panel `b` whose rows of `nv * W`
/// values are `bs` floats apart (`bs = nv * W` when packed, `ldb` when read in place), C
/// tile at `c` with leading dimension `ldc`, of which `rows x cols` are inside C.
pub(crate) type MicroFn = unsafe fn(
    nv: usize,
    kc: usize,
    a: *const f32,
    b: *const f32,
    bs: usize,
    c: *mut f32,
    ldc: usize,
    rows: usize,
    cols: usize,
    tail: &Tail,
);

/// GEMV-like product for a small `n` over one packed A panel: see [`gemv_panel`].
pub(crate) type GemvFn =
    unsafe fn(n: usize, k: usize, a: *const f32, bt: *const f32, out: *mut f32);

/// Row-dot product for unpacked A: see [`dot_rows`].
pub(crate) type DotFn = unsafe fn(k: usize, a: *const f32, bt: *const f32, n: usize, out: *mut f32);

/// Rows of B ahead that [`micro`] prefetches.
const PREFETCH_ROWS: usize = 64;
/// Steps of packed A ahead that [`micro_rows`] prefetches (4 KB of an 8-row panel): a
/// direct convolution's A is its weights, streamed once per band of output rows (YOLOv5s's
/// 3x3 s2 256->512 layer in the network, 2 threads: 3.10 -> 2.69 ms).
const PREFETCH_A_STEPS: usize = 128;

/// `R x (NV*W)` register-blocked microkernel: `kc` rank-1 updates from the packed panels
/// (`MR` rows per step, of which the first `R <= MR` are computed: the last panel of an A
/// whose row count is not a multiple of `MR`), then the fused store (see [`store_tile`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn micro<S: Simd, const MR: usize, const R: usize, const NV: usize>(
    kc: usize,
    a: *const f32,
    b: *const f32,
    bs: usize,
    c: *mut f32,
    ldc: usize,
    rows: usize,
    cols: usize,
    tail: &Tail,
) {
    unsafe {
        prefetch_c_tile::<S, R, NV>(c, ldc, rows, tail);
        let mut acc = [[S::zero(); NV]; R];
        let mut a = a;
        let mut b = b;
        let mut left = kc;
        while left >= S::K_UNROLL && S::K_UNROLL > 1 {
            for _ in 0..S::K_UNROLL {
                packed_step::<S, MR, R, NV>(&mut acc, &mut a, &mut b, bs);
            }
            left -= S::K_UNROLL;
        }
        for _ in 0..left {
            packed_step::<S, MR, R, NV>(&mut acc, &mut a, &mut b, bs);
        }
        store_tile::<S, R, NV>(&acc, c, ldc, rows, cols, tail);
    }
}

/// A later K block adds into the C tile an earlier one stored, by now out of L1 (a band of
/// tiles lies between the two): prefetch its rows while the K loop runs, so the epilogue's
/// loads do not stall it. That stall is what the fused SiLU felt: its long dependency chain
/// per vector waits on the load, and the next tile's FMAs wait behind it (YOLOv5s's 32->64
/// on 320x320, K = 288 in two blocks, one thread: 13.4 ms with SiLU against 12.0 without, and
/// 12.8 with SiLU when K is not split). Measured on the 2-vCPU Zen 2 VM (`tools/ab_interleave.py
/// 6` of `twinchange --threads 2 bench conv --case yolov5s_conv3x3s2_32to64,...
/// --act silu --rotate 4`, minima): that layer 7.28 -> 6.98 ms (one thread 14.11 -> 13.67),
/// 64->128 on 160x160 6.28 -> 6.12, the 1x1 layers with K = 512 level (0.98-1.02).
#[inline(always)]
unsafe fn prefetch_c_tile<S: Simd, const R: usize, const NV: usize>(
    c: *mut f32,
    ldc: usize,
    rows: usize,
    tail: &Tail,
) {
    if !tail.load_c {
        return;
    }
    unsafe {
        for r in 0..R.min(rows) {
            let p = c.wrapping_add(r * ldc);
            S::prefetch(p as *const f32);
            S::prefetch(p.wrapping_add(NV * S::W - 1) as *const f32);
        }
    }
}

/// One rank-1 step of [`micro`], then both panels move on a row. B panels stream from
/// memory when they are weights read once (a Winograd position's `U^T`, a small map's
/// `W^T`): prefetch the row 64 steps ahead (12 KB of a 48-wide panel), further than the
/// hardware prefetcher runs. ResNet-18, 2 threads: 7.84 -> 7.37 ms (16 rows ahead: 7.69;
/// 128: 7.38; the 1024^3 SGEMM, B in cache, unchanged). `wrapping_add`: the address may lie
/// past the panel, and a prefetch never faults. (A function, not a closure: a closure does
/// not inherit the caller's target features, so its intrinsics would not inline.)
#[inline(always)]
unsafe fn packed_step<S: Simd, const MR: usize, const R: usize, const NV: usize>(
    acc: &mut [[S::V; NV]; R],
    a: &mut *const f32,
    b: &mut *const f32,
    bs: usize,
) {
    unsafe {
        if S::PREFETCH_B_ROWS {
            for v in 0..NV {
                S::prefetch(b.wrapping_add(PREFETCH_ROWS * bs + v * S::W));
            }
        }
        rank1::<S, R, NV>(acc, *a, load_b::<S, NV>(*b));
        *a = a.add(MR);
        *b = b.add(bs);
    }
}

/// One rank-1 step of [`micro_rows`] (row `p` of B at `b + offs[p]`), then A moves on.
#[inline(always)]
unsafe fn rows_step<S: Simd, const MR: usize, const R: usize, const NV: usize>(
    acc: &mut [[S::V; NV]; R],
    a: &mut *const f32,
    b: *const f32,
    offs: *const usize,
    p: usize,
) {
    unsafe {
        let bp = b.add(*offs.add(p));
        // The next tile of the same output row reads the rows' next columns.
        if S::PREFETCH_NEXT_TILE {
            for v in 0..NV {
                S::prefetch(bp.add((NV + v) * S::W));
            }
        }
        if S::PREFETCH_A_ROWS {
            S::prefetch(a.wrapping_add(PREFETCH_A_STEPS * MR));
        }
        rank1::<S, R, NV>(acc, *a, load_b::<S, NV>(bp));
        *a = a.add(MR);
    }
}

/// The in-place-B microkernel signature: as [`MicroFn`], but row `p` of the B panel starts
/// at `b + offs[p]` (rows anywhere in memory: the taps of a convolution read straight from
/// the zero-padded input). Exactly `cols` columns of each row are read (the last vector
/// with a masked load), so nothing past the rows is touched.
pub(crate) type MicroRowsFn = unsafe fn(
    nv: usize,
    kc: usize,
    a: *const f32,
    b: *const f32,
    offs: *const usize,
    c: *mut f32,
    ldc: usize,
    rows: usize,
    cols: usize,
    tail: &Tail,
);

/// `R x (NV*W)` microkernel over B rows given by offsets (see [`MicroRowsFn`]); `MR` and
/// `R` as in [`micro`].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn micro_rows<S: Simd, const MR: usize, const R: usize, const NV: usize>(
    kc: usize,
    a: *const f32,
    b: *const f32,
    offs: *const usize,
    c: *mut f32,
    ldc: usize,
    rows: usize,
    cols: usize,
    tail: &Tail,
) {
    unsafe {
        prefetch_c_tile::<S, R, NV>(c, ldc, rows, tail);
        let mut acc = [[S::zero(); NV]; R];
        let mut a = a;
        if cols >= NV * S::W {
            let mut p = 0;
            while p + S::K_UNROLL <= kc && S::K_UNROLL > 1 {
                for u in 0..S::K_UNROLL {
                    rows_step::<S, MR, R, NV>(&mut acc, &mut a, b, offs, p + u);
                }
                p += S::K_UNROLL;
            }
            while p < kc {
                rows_step::<S, MR, R, NV>(&mut acc, &mut a, b, offs, p);
                p += 1;
            }
        } else {
            let last = cols - (NV - 1) * S::W;
            for p in 0..kc {
                let bp = b.add(*offs.add(p));
                let mut bv = [S::zero(); NV];
                for (v, x) in bv.iter_mut().enumerate().take(NV - 1) {
                    *x = S::load(bp.add(v * S::W));
                }
                bv[NV - 1] = S::load_part(bp.add((NV - 1) * S::W), last);
                rank1::<S, R, NV>(&mut acc, a, bv);
                a = a.add(MR);
            }
        }
        store_tile::<S, R, NV>(&acc, c, ldc, rows, cols, tail);
    }
}

/// Load one row of a B panel: `NV` vectors at `b`.
#[inline(always)]
unsafe fn load_b<S: Simd, const NV: usize>(b: *const f32) -> [S::V; NV] {
    unsafe {
        let mut bv = [S::zero(); NV];
        for (v, x) in bv.iter_mut().enumerate() {
            *x = S::load(b.add(v * S::W));
        }
        bv
    }
}

/// One step of the K loop: `acc[r] += A[r] * bv` for the `MR` values of A at `a`.
#[inline(always)]
unsafe fn rank1<S: Simd, const MR: usize, const NV: usize>(
    acc: &mut [[S::V; NV]; MR],
    a: *const f32,
    bv: [S::V; NV],
) {
    unsafe {
        for (r, accr) in acc.iter_mut().enumerate() {
            let ar = S::splat(*a.add(r));
            for v in 0..NV {
                accr[v] = S::fma(ar, bv[v], accr[v]);
            }
        }
    }
}

/// The accumulators copied out with constant indices only, into memory that starts
/// uninitialised, for [`store_tile`] to read. Any run-time index into the K loop's `acc`
/// (the edge tiles' loops, a tile loop the compiler does not unroll) puts `acc` on the
/// stack, where it is zeroed up front: for the 8x48 AVX-512 tile that was a 1.5 KB memset
/// call in every microkernel call, hoisted ahead of the K loop (5% of the time of a 1x1
/// 64->64 layer in `perf`). The copy is never zeroed, and `acc` stays in registers.
#[inline(always)]
unsafe fn detach<S: Simd, const MR: usize, const NV: usize>(
    acc: &[[S::V; NV]; MR],
) -> [[S::V; NV]; MR] {
    unsafe {
        let mut t = MaybeUninit::<[[S::V; NV]; MR]>::uninit();
        let p = t.as_mut_ptr() as *mut S::V;
        for (r, row) in acc.iter().enumerate() {
            for (v, &x) in row.iter().enumerate() {
                p.add(r * NV + v).write(x);
            }
        }
        // SAFETY: all MR x NV elements were written above.
        t.assume_init()
    }
}

/// Store an accumulator tile: optionally add C, optionally apply the epilogue, then write
/// only the `rows x cols` part that lies inside C (partial vectors at the right edge).
#[inline(always)]
pub(crate) unsafe fn store_tile<S: Simd, const MR: usize, const NV: usize>(
    acc: &[[S::V; NV]; MR],
    c: *mut f32,
    ldc: usize,
    rows: usize,
    cols: usize,
    tail: &Tail,
) {
    unsafe {
        let tile = detach::<S, MR, NV>(acc);
        let acc = &tile;
        if rows == MR && cols == NV * S::W {
            // Full tile: no edge tests, so the accumulators stay in registers.
            match (tail.load_c, tail.ep) {
                (false, None) => {
                    for (r, accr) in acc.iter().enumerate() {
                        for (v, &x) in accr.iter().enumerate() {
                            S::store(c.add(r * ldc + v * S::W), x);
                        }
                    }
                }
                (true, None) => {
                    for (r, accr) in acc.iter().enumerate() {
                        for (v, &x) in accr.iter().enumerate() {
                            let p = c.add(r * ldc + v * S::W);
                            S::store(p, S::add(x, S::load(p)));
                        }
                    }
                }
                (false, Some(ep))
                    if ep.bias.is_none()
                        && ep.residual.is_none()
                        && ep.act == Act::Sigmoid
                        && ep.col_bias.is_some() =>
                {
                    // A transposed product's per-column bias (the Detect head, whose columns
                    // are its outputs): one bias vector per tile column, for every row.
                    let cb = ep.col_bias.unwrap_or_default();
                    let mut bv = [S::zero(); NV];
                    for (v, b) in bv.iter_mut().enumerate() {
                        *b = S::load(cb.as_ptr().add(tail.j0 + v * S::W));
                    }
                    for (r, accr) in acc.iter().enumerate() {
                        for (v, &x) in accr.iter().enumerate() {
                            let y = act_vec::<S>(Act::Sigmoid, S::add(x, bv[v]));
                            S::store(c.add(r * ldc + v * S::W), y);
                        }
                    }
                }
                (load_c, Some(ep))
                    if ep.col_bias.is_none()
                        && ep.residual.is_none()
                        && act_code(ep.act).is_some() =>
                {
                    // The common case (a conv's bias and activation, after the last K block
                    // or the only one): the activation chosen once per tile, so the tile's
                    // vectors run as one straight-line block.
                    let (b, i0) = (ep.bias, tail.i0);
                    with_act!(act_code(ep.act).unwrap_or(ACT_NONE), |A| {
                        store_tile_act::<S, MR, NV, A>(acc, c, ldc, b, i0, load_c)
                    })
                }
                (load_c, Some(ep)) => {
                    for (r, accr) in acc.iter().enumerate() {
                        for (v, &x0) in accr.iter().enumerate() {
                            let p = c.add(r * ldc + v * S::W);
                            let x = if load_c { S::add(x0, S::load(p)) } else { x0 };
                            let x = epilogue_vec::<S>(ep, tail.i0 + r, tail.j0 + v * S::W, S::W, x);
                            S::store(p, x);
                        }
                    }
                }
            }
            return;
        }
        // Edge tile: `acc` is the detached copy, so indexing it at run time is fine.
        for (r, accr) in acc.iter().enumerate() {
            if r >= rows {
                break;
            }
            let crow = c.add(r * ldc);
            for (v, &x0) in accr.iter().enumerate() {
                let col = v * S::W;
                if col >= cols {
                    break;
                }
                let nl = (cols - col).min(S::W);
                let p = crow.add(col);
                let mut x = x0;
                if tail.load_c {
                    x = S::add(x, load_n::<S>(p, nl));
                }
                if let Some(ep) = tail.ep {
                    x = epilogue_vec::<S>(ep, tail.i0 + r, tail.j0 + col, nl, x);
                }
                if nl == S::W {
                    S::store(p, x)
                } else {
                    S::store_part(p, x, nl)
                }
            }
        }
    }
}

/// The whole vectors of [`epilogue_run`]'s row with bias `b` (`-0.0` for none: `x + -0.0
/// == x` for every `x`), the activation `A` and the residual `res` (its row, and whether it
/// is added after the activation); returns how many values it wrote.
#[inline(always)]
unsafe fn run_act<S: Simd, const A: u8>(
    dst: *mut f32,
    src: *const f32,
    n: usize,
    b: f32,
    res: Option<(*const f32, bool)>,
) -> usize {
    unsafe {
        let act = act_of(A);
        let bv = S::splat(b);
        let whole = n / S::W * S::W;
        let mut e = 0;
        match res {
            None => {
                while e < whole {
                    let x = S::add(S::load(src.add(e)), bv);
                    S::store(dst.add(e), act_vec::<S>(act, x));
                    e += S::W;
                }
            }
            Some((r, true)) => {
                while e < whole {
                    let x = act_vec::<S>(act, S::add(S::load(src.add(e)), bv));
                    S::store(dst.add(e), S::add(x, S::load(r.add(e))));
                    e += S::W;
                }
            }
            Some((r, false)) => {
                while e < whole {
                    let x = S::add(S::add(S::load(src.add(e)), bv), S::load(r.add(e)));
                    S::store(dst.add(e), act_vec::<S>(act, x));
                    e += S::W;
                }
            }
        }
        whole
    }
}

/// The activation an `ACT_*` constant names.
#[inline(always)]
const fn act_of(a: u8) -> Act {
    match a {
        ACT_RELU => Act::Relu,
        ACT_SILU => Act::Silu,
        ACT_SIGMOID => Act::Sigmoid,
        _ => Act::None,
    }
}

/// The `ACT_*` constant of an activation that has a straight-line epilogue path (the
/// inverse of [`act_of`]); the others take the per-vector [`epilogue_vec`].
#[inline(always)]
const fn act_code(act: Act) -> Option<u8> {
    match act {
        Act::None => Some(ACT_NONE),
        Act::Relu => Some(ACT_RELU),
        Act::Silu => Some(ACT_SILU),
        Act::Sigmoid => Some(ACT_SIGMOID),
        _ => None,
    }
}

const ACT_NONE: u8 = 0;
const ACT_RELU: u8 = 1;
const ACT_SILU: u8 = 2;
const ACT_SIGMOID: u8 = 3;

/// Run `$e` with the const `$a` = the `ACT_*` code `$code` (one [`act_code`] returned; any
/// other value runs as `ACT_NONE`).
macro_rules! with_act {
    ($code:expr, |$a:ident| $e:expr) => {
        match $code {
            ACT_RELU => {
                const $a: u8 = ACT_RELU;
                $e
            }
            ACT_SILU => {
                const $a: u8 = ACT_SILU;
                $e
            }
            ACT_SIGMOID => {
                const $a: u8 = ACT_SIGMOID;
                $e
            }
            _ => {
                const $a: u8 = ACT_NONE;
                $e
            }
        }
    };
}
use with_act;

/// A full tile stored with a per-row bias (if any) and the activation `A` (one of the
/// `ACT_*` constants, so no branch is left between the tile's vectors), first adding the
/// partial sums already in C when `load_c` (a later K block).
#[inline(always)]
unsafe fn store_tile_act<S: Simd, const MR: usize, const NV: usize, const A: u8>(
    acc: &[[S::V; NV]; MR],
    c: *mut f32,
    ldc: usize,
    bias: Option<&[f32]>,
    i0: usize,
    load_c: bool,
) {
    unsafe {
        if load_c {
            tile_act_body::<S, MR, NV, A, true>(acc, c, ldc, bias, i0)
        } else {
            tile_act_body::<S, MR, NV, A, false>(acc, c, ldc, bias, i0)
        }
    }
}

/// [`store_tile_act`] with `load_c` as the constant `L`.
#[inline(always)]
unsafe fn tile_act_body<S: Simd, const MR: usize, const NV: usize, const A: u8, const L: bool>(
    acc: &[[S::V; NV]; MR],
    c: *mut f32,
    ldc: usize,
    bias: Option<&[f32]>,
    i0: usize,
) {
    unsafe {
        let act = act_of(A);
        // No bias adds -0.0: `x + -0.0 == x` for every `x`, -0.0 included.
        let bias_of = |r: usize| S::splat(bias.map_or(-0.0, |b| *b.get_unchecked(i0 + r)));
        for (r, accr) in acc.iter().enumerate() {
            let br = bias_of(r);
            for (v, &x) in accr.iter().enumerate() {
                let p = c.add(r * ldc + v * S::W);
                let x = if L { S::add(x, S::load(p)) } else { x };
                S::store(p, act_vec::<S>(act, S::add(x, br)));
            }
        }
    }
}

#[inline(always)]
unsafe fn load_n<S: Simd>(p: *const f32, n: usize) -> S::V {
    unsafe {
        if n == S::W {
            S::load(p)
        } else {
            S::load_part(p, n)
        }
    }
}

/// [`Epilogue::apply`] on `nl` lanes at row `i`, columns `j..j+nl`.
#[inline(always)]
pub(crate) unsafe fn epilogue_vec<S: Simd>(
    ep: &Epilogue,
    i: usize,
    j: usize,
    nl: usize,
    mut x: S::V,
) -> S::V {
    unsafe {
        if let Some(b) = ep.bias {
            x = S::add(x, S::splat(*b.get_unchecked(i)));
        }
        if let Some(b) = ep.col_bias {
            x = S::add(x, load_n::<S>(b.as_ptr().add(j), nl));
        }
        match ep.residual {
            Some((r, ld)) => {
                let rv = load_n::<S>(r.as_ptr().add(i * ld + j), nl);
                if ep.residual_after_act {
                    S::add(act_vec::<S>(ep.act, x), rv)
                } else {
                    act_vec::<S>(ep.act, S::add(x, rv))
                }
            }
            None => act_vec::<S>(ep.act, x),
        }
    }
}

/// [`Act::apply`] on a vector.
#[inline(always)]
pub(crate) unsafe fn act_vec<S: Simd>(act: Act, x: S::V) -> S::V {
    unsafe {
        match act {
            Act::None => x,
            Act::Relu => S::max(x, S::zero()),
            Act::LeakyRelu(a) => {
                // x >= 0: x + a*0 = x;  x < 0: 0 + a*x.
                let z = S::zero();
                S::fma(S::splat(a), S::min(x, z), S::max(x, z))
            }
            Act::Silu => {
                let one = S::splat(1.0);
                S::div(x, S::add(one, S::exp_neg(x)))
            }
            Act::Sigmoid => {
                let one = S::splat(1.0);
                S::div(one, S::add(one, S::exp_neg(x)))
            }
            Act::Hardswish => {
                // As torch's CPU kernel: x * min(max(x + 3, 0), 6) / 6.
                let six = S::splat(6.0);
                let r6 = S::min(S::max(S::add(x, S::splat(3.0)), S::zero()), six);
                S::div(S::mul(x, r6), six)
            }
            Act::Tanh => {
                // tanh(x) = 1 - 2 / (1 + e^{2x}); saturates correctly at both ends.
                let one = S::splat(1.0);
                let two = S::splat(2.0);
                S::sub(
                    one,
                    S::div(two, S::add(one, S::exp_neg(S::mul(S::splat(-2.0), x)))),
                )
            }
        }
    }
}

/// `c[0] x^(N-1) + ... + c[N-1]` by Horner's rule, one FMA per coefficient after the first.
#[inline(always)]
unsafe fn horner<S: Simd, const N: usize>(x: S::V, c: [f32; N]) -> S::V {
    unsafe {
        let mut p = S::splat(c[0]);
        for &ci in &c[1..] {
            p = S::fma(p, x, S::splat(ci));
        }
        p
    }
}

/// The two parts of `e^-x = 2^n * 2^f` that AVX-512's `exp_neg` scales with `vscalefps`:
/// `n = round(-x log2 e)` and `2^f` for `f = -x log2 e - n` in `[-1/2, 1/2]` (the product taken
/// exactly by the FMA, log2 e in two parts: log2 e - f32(log2 e) = 1.926e-8), by
/// [`exp2_frac`]. `x` must be clamped so that `f` stays in range (|x| <= 128). (AVX2 rounds
/// `n` its own way and shares only [`exp2_frac`]; NEON takes [`exp_vec`].)
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
#[inline(always)]
pub(crate) unsafe fn exp_neg_parts<S: Simd>(x: S::V) -> (S::V, S::V) {
    unsafe {
        let nl = S::splat(-std::f32::consts::LOG2_E);
        let n = S::round(S::mul(x, nl));
        let f = S::fmsub(x, nl, n);
        let f = S::fma(x, S::splat(-1.925_963e-8), f);
        (n, exp2_frac::<S>(f))
    }
}

/// `2^f` for `f` in `[-1/2, 1/2]`: a degree-5 near-minimax polynomial (relative error 7.5e-8
/// in exact arithmetic, 2.4e-7 in f32).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
#[inline(always)]
pub(crate) unsafe fn exp2_frac<S: Simd>(f: S::V) -> S::V {
    unsafe {
        horner::<S, 6>(
            f,
            [
                1.327_673_3e-3,
                9.675_544e-3,
                5.550_712_3e-2,
                2.402_212e-1,
                6.931_469_4e-1,
                1.000_000_1,
            ],
        )
    }
}

/// `e^x` (Cephes-style: `x = n ln2 + r`, degree-6 polynomial in `r`, times `2^n`);
/// relative error ~2 ulp on `[-87, 88]`, arguments outside are clamped.
#[inline(always)]
pub(crate) unsafe fn exp_vec<S: Simd>(x: S::V) -> S::V {
    unsafe {
        let x = S::min(S::max(x, S::splat(-87.0)), S::splat(88.0));
        let n = S::round(S::mul(x, S::splat(std::f32::consts::LOG2_E)));
        let r = S::fma(n, S::splat(-0.693_359_4), x);
        let r = S::fma(n, S::splat(2.121_944_4e-4), r);
        let p = horner::<S, 6>(
            r,
            [
                1.987_569_1e-4,
                1.398_199_9e-3,
                8.333_452e-3,
                4.166_579_6e-2,
                1.666_666_5e-1,
                0.5,
            ],
        );
        let r2 = S::mul(r, r);
        let y = S::fma(p, r2, S::add(r, S::splat(1.0)));
        S::mul(y, S::pow2i(n))
    }
}

/// The epilogue alone over one run of a row: `dst[e] = ep(src[e])` at row `i`, columns
/// `j0 + e`, `e < n` (for algorithms that produce C outside the microkernel, e.g. the
/// Winograd output transform).
pub(crate) type EpilogueFn =
    unsafe fn(dst: *mut f32, src: *const f32, n: usize, i: usize, j0: usize, ep: &Epilogue);

#[inline(always)]
pub(crate) unsafe fn epilogue_run<S: Simd>(
    dst: *mut f32,
    src: *const f32,
    n: usize,
    i: usize,
    j0: usize,
    ep: &Epilogue,
) {
    unsafe {
        let mut e = 0;
        if ep.col_bias.is_none() {
            // The common epilogues with the activation chosen once per run (see
            // `store_tile_act`); the whole vectors here, the rest below.
            let b = ep.bias.map_or(-0.0, |b| *b.get_unchecked(i));
            let res = ep
                .residual
                .map(|(r, ld)| (r.as_ptr().add(i * ld + j0), ep.residual_after_act));
            if let Some(code) = act_code(ep.act) {
                e = with_act!(code, |A| run_act::<S, A>(dst, src, n, b, res));
            }
        }
        while e + S::W <= n {
            let x = epilogue_vec::<S>(ep, i, j0 + e, S::W, S::load(src.add(e)));
            S::store(dst.add(e), x);
            e += S::W;
        }
        if e < n {
            let nl = n - e;
            let x = epilogue_vec::<S>(ep, i, j0 + e, nl, S::load_part(src.add(e), nl));
            S::store_part(dst.add(e), x, nl);
        }
    }
}

/// Small-`n` product over one packed A panel of `MR` rows and full depth `k`:
/// `out[j * MR + r] = sum_p A[r, p] * bt[p * N + j]` for `j < N`, `r < MR`.
/// `bt` is B's `k x N` block, row-major and compact. Memory bound on A, so it streams the
/// panel once with `U`-fold unrolled independent accumulators; `TN = ceil(MR / W)` vectors
/// cover a panel column (lanes past `MR` belong to the next column and are ignored). Reads
/// up to `W` floats past the end of the panel (the packed A buffer has that slack).
#[inline(always)]
pub(crate) unsafe fn gemv_panel<
    S: Simd,
    const MR: usize,
    const TN: usize,
    const N: usize,
    const U: usize,
>(
    k: usize,
    a: *const f32,
    bt: *const f32,
    out: *mut f32,
) {
    unsafe {
        debug_assert!(TN * S::W >= MR && TN * S::W <= 64);
        let mut acc = [[[S::zero(); TN]; N]; U];
        let mut p = 0;
        while p + U <= k {
            for (u, accu) in acc.iter_mut().enumerate() {
                let ap = a.add((p + u) * MR);
                let mut av = [S::zero(); TN];
                for (t, x) in av.iter_mut().enumerate() {
                    *x = S::load(ap.add(t * S::W));
                }
                for (j, accj) in accu.iter_mut().enumerate() {
                    let bj = S::splat(*bt.add((p + u) * N + j));
                    for t in 0..TN {
                        accj[t] = S::fma(av[t], bj, accj[t]);
                    }
                }
            }
            p += U;
        }
        while p < k {
            let ap = a.add(p * MR);
            for (j, accj) in acc[0].iter_mut().enumerate() {
                let bj = S::splat(*bt.add(p * N + j));
                for (t, x) in accj.iter_mut().enumerate() {
                    *x = S::fma(S::load(ap.add(t * S::W)), bj, *x);
                }
            }
            p += 1;
        }
        let mut tmp = [0.0f32; 64];
        for j in 0..N {
            for t in 0..TN {
                let mut s = acc[0][j][t];
                for accu in acc.iter().skip(1) {
                    s = S::add(s, accu[j][t]);
                }
                S::store(tmp.as_mut_ptr().add(t * S::W), s);
            }
            std::ptr::copy_nonoverlapping(tmp.as_ptr(), out.add(j * MR), MR);
        }
    }
}

/// Dot products of one row of A (`k` contiguous values) with `n` rows of `bt`
/// (B transposed, `n x k`, compact): `out[j] = sum_p a[p] * bt[j*k + p]`.
#[inline(always)]
pub(crate) unsafe fn dot_rows<S: Simd>(
    k: usize,
    a: *const f32,
    bt: *const f32,
    n: usize,
    out: *mut f32,
) {
    unsafe {
        let w = S::W;
        for j in 0..n {
            let b = bt.add(j * k);
            let mut acc = [S::zero(); 4];
            let mut p = 0;
            while p + 4 * w <= k {
                for (u, x) in acc.iter_mut().enumerate() {
                    *x = S::fma(S::load(a.add(p + u * w)), S::load(b.add(p + u * w)), *x);
                }
                p += 4 * w;
            }
            while p + w <= k {
                acc[0] = S::fma(S::load(a.add(p)), S::load(b.add(p)), acc[0]);
                p += w;
            }
            let s = S::add(S::add(acc[0], acc[1]), S::add(acc[2], acc[3]));
            let mut total = S::hsum(s);
            while p < k {
                total += *a.add(p) * *b.add(p);
                p += 1;
            }
            *out.add(j) = total;
        }
    }
}

/// Instantiate a family's entry points from the generic bodies. `$tf` is the
/// `target_feature` list (empty for the scalar family), `$s` the [`Simd`] type.
macro_rules! family_entries {
    ($s:ty, $mr:expr, $tn:expr, $nvmax:tt, [$($tf:literal),*]) => {
        /// The family's microkernel (see `simd::MicroFn`).
        #[allow(clippy::too_many_arguments)]
        $(#[target_feature(enable = $tf)])*
        pub(crate) unsafe fn micro(
            nv: usize,
            kc: usize,
            a: *const f32,
            b: *const f32,
            bs: usize,
            c: *mut f32,
            ldc: usize,
            rows: usize,
            cols: usize,
            tail: &$crate::nn::kernels::simd::Tail,
        ) {
            use $crate::nn::kernels::simd::micro as m;
            unsafe {
                crate::nn::kernels::simd::seq_rows!($mr, rows, |R| {
                    crate::nn::kernels::simd::seq_nv!($nvmax, nv, |NV| m::<$s, { $mr }, R, NV>(
                        kc, a, b, bs, c, ldc, rows, cols, tail
                    ))
                })
            }
        }

        $crate::nn::kernels::simd::family_entries!(@rest $s, $mr, $tn, $nvmax, [$($tf),*]);
    };
    (@rest $s:ty, $mr:expr, $tn:expr, $nvmax:tt, [$($tf:literal),*]) => {
        /// The family's in-place-B microkernel (see `simd::MicroRowsFn`).
        #[allow(clippy::too_many_arguments)]
        $(#[target_feature(enable = $tf)])*
        pub(crate) unsafe fn micro_rows(
            nv: usize,
            kc: usize,
            a: *const f32,
            b: *const f32,
            offs: *const usize,
            c: *mut f32,
            ldc: usize,
            rows: usize,
            cols: usize,
            tail: &$crate::nn::kernels::simd::Tail,
        ) {
            use $crate::nn::kernels::simd::micro_rows as m;
            unsafe {
                crate::nn::kernels::simd::seq_rows!($mr, rows, |R| {
                    crate::nn::kernels::simd::seq_nv!($nvmax, nv, |NV| m::<$s, { $mr }, R, NV>(
                        kc, a, b, offs, c, ldc, rows, cols, tail
                    ))
                })
            }
        }

        /// The family's epilogue over a row run (see `simd::EpilogueFn`).
        $(#[target_feature(enable = $tf)])*
        pub(crate) unsafe fn epilogue(
            dst: *mut f32,
            src: *const f32,
            n: usize,
            i: usize,
            j0: usize,
            ep: &$crate::nn::kernels::Epilogue,
        ) {
            unsafe { $crate::nn::kernels::simd::epilogue_run::<$s>(dst, src, n, i, j0, ep) }
        }

        /// The family's small-`n` packed-A product (see `simd::gemv_panel`), `n <= 4`.
        $(#[target_feature(enable = $tf)])*
        pub(crate) unsafe fn gemv(n: usize, k: usize, a: *const f32, bt: *const f32, out: *mut f32) {
            use $crate::nn::kernels::simd::gemv_panel as g;
            unsafe {
                match n {
                    1 => g::<$s, { $mr }, { $tn }, 1, 4>(k, a, bt, out),
                    2 => g::<$s, { $mr }, { $tn }, 2, 2>(k, a, bt, out),
                    3 => g::<$s, { $mr }, { $tn }, 3, 1>(k, a, bt, out),
                    _ => g::<$s, { $mr }, { $tn }, 4, 1>(k, a, bt, out),
                }
            }
        }

        /// The family's 4-way de-interleave (see `simd::Deint4Fn`).
        $(#[target_feature(enable = $tf)])*
        pub(crate) unsafe fn deinterleave4(src: *const f32, d: [*mut f32; 4], n: usize) {
            unsafe { <$s as $crate::nn::kernels::simd::Simd>::deinterleave4(src, d, n) }
        }

        /// The family's 4-way interleave (see `simd::Int4Fn`).
        $(#[target_feature(enable = $tf)])*
        pub(crate) unsafe fn interleave4(s: [*const f32; 4], dst: *mut f32, n: usize) {
            unsafe { <$s as $crate::nn::kernels::simd::Simd>::interleave4(s, dst, n) }
        }

        /// The family's row-dot product (see `simd::dot_rows`).
        $(#[target_feature(enable = $tf)])*
        pub(crate) unsafe fn dot(k: usize, a: *const f32, bt: *const f32, n: usize, out: *mut f32) {
            unsafe { $crate::nn::kernels::simd::dot_rows::<$s>(k, a, bt, n, out) }
        }
    };
}
pub(crate) use family_entries;

/// Run `$e` with the const `$r` = the rows a microkernel computes for a tile of `$rows`
/// valid rows: the family's `MR` above 4, else 4, else 2 (the last A panel of a 16- or
/// 32-row product on a 6-row family: 4 or 2 rows instead of 6, 11% of those layers'
/// multiply-adds).
macro_rules! seq_rows {
    ($mr:expr, $rows:expr, |$r:ident| $e:expr) => {{
        if $rows > 4 {
            const $r: usize = $mr;
            $e
        } else if $rows > 2 {
            const $r: usize = 4;
            $e
        } else {
            const $r: usize = 2;
            $e
        }
    }};
}
pub(crate) use seq_rows;

/// `match nv { 1 => f::<1>, ..., NVMAX => f::<NVMAX> }` for a literal `NVMAX` in 1..=4.
macro_rules! seq_nv {
    (1, $nv:expr, |$c:ident| $e:expr) => {{
        let _ = $nv;
        const $c: usize = 1;
        $e
    }};
    (2, $nv:expr, |$c:ident| $e:expr) => {
        match $nv {
            1 => {
                const $c: usize = 1;
                $e
            }
            _ => {
                const $c: usize = 2;
                $e
            }
        }
    };
    (3, $nv:expr, |$c:ident| $e:expr) => {
        match $nv {
            1 => {
                const $c: usize = 1;
                $e
            }
            2 => {
                const $c: usize = 2;
                $e
            }
            _ => {
                const $c: usize = 3;
                $e
            }
        }
    };
    (4, $nv:expr, |$c:ident| $e:expr) => {
        match $nv {
            1 => {
                const $c: usize = 1;
                $e
            }
            2 => {
                const $c: usize = 2;
                $e
            }
            3 => {
                const $c: usize = 3;
                $e
            }
            _ => {
                const $c: usize = 4;
                $e
            }
        }
    };
}
pub(crate) use seq_nv;
