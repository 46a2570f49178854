//! Packing A and B into the microkernel layouts (see `simd.rs` for the layouts), into
//! 64-byte aligned buffers.

use super::BSource;

/// One cache line of floats; the unit of the aligned buffers.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
pub(crate) struct Line([f32; 16]);

/// A 64-byte aligned, zero-initialised `f32` buffer.
#[derive(Clone, Debug, Default)]
pub(crate) struct ABuf {
    lines: Vec<Line>,
    len: usize,
}

impl ABuf {
    /// This buffer with exactly `len` floats, reusing the allocation when large enough;
    /// contents unspecified.
    pub fn resized(mut self, len: usize) -> Self {
        if self.lines.len() * 16 < len {
            // The old buffer goes first, so the two are never resident at once.
            self.lines = Vec::new();
            self.lines = crate::runtime::zeroed_vec(len.div_ceil(16));
        }
        self.len = len;
        self
    }
    /// Floats this buffer can hold without reallocating.
    pub fn capacity(&self) -> usize {
        self.lines.len() * 16
    }
    pub fn as_slice(&self) -> &[f32] {
        // SAFETY: `Line` is `repr(C)` over `[f32; 16]`, so the lines are contiguous floats.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr() as *const f32, self.len) }
    }
    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        // SAFETY: as in `as_slice`.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr() as *mut f32, self.len) }
    }
}

/// The large scratch buffers, shared by all threads: the GEMM's packed B blocks and the
/// layers' working buffers (`nn::layers::with_scratch`). A call takes one for its duration
/// and puts it back, so the process holds as many as ever ran at once, sized by the largest
/// uses, instead of one per thread and purpose (the B blocks of YOLOv5s's 1x1 layers reuse
/// the buffers its 3x3 layers used: peak RSS 78.5 -> 74.6 MB, `twinchange --threads 2
/// bench yolo --config s`, with 3 MB B blocks).
static POOL: std::sync::Mutex<Vec<ABuf>> = std::sync::Mutex::new(Vec::new());

/// The pooled buffer to use for `len` floats: the smallest that holds them, else the
/// largest (to be grown), else a new one.
fn take_pooled(len: usize) -> ABuf {
    let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
    let fits = (0..pool.len())
        .filter(|&i| pool[i].capacity() >= len)
        .min_by_key(|&i| pool[i].capacity());
    match fits.or_else(|| (0..pool.len()).max_by_key(|&i| pool[i].capacity())) {
        Some(i) => pool.swap_remove(i),
        None => ABuf::default(),
    }
}

/// Run `f` with a 64-byte aligned scratch buffer of `len` floats (reused across calls,
/// contents unspecified) from the process-wide pool. Concurrent and nested calls (rayon
/// work stealing) get separate buffers.
pub(crate) fn with_pooled<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    let mut buf = take_pooled(len).resized(len);
    let r = f(buf.as_mut_slice());
    POOL.lock().unwrap_or_else(|e| e.into_inner()).push(buf);
    r
}

/// Pack the row-major `m x k` matrix `a` (leading dimension `lda`) into panels of `mr`
/// rows: panel `q`, column `p`, row `r` at `(q * k + p) * mr + r`; rows past `m` are zero.
/// The buffer (reused, grown if needed) gets `slack` extra zero floats at the end. Large
/// matrices are packed in parallel, panel by panel.
pub(crate) fn pack_a_into(
    buf: &mut ABuf,
    mr: usize,
    m: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    slack: usize,
) {
    use rayon::prelude::*;
    let panels = m.div_ceil(mr);
    let body = panels * mr * k;
    *buf = std::mem::take(buf).resized(body + slack);
    let dst = buf.as_mut_slice();
    let (main, tail) = dst.split_at_mut(body);
    tail.fill(0.0);
    if k == 0 {
        return;
    }
    let one = |(q, panel): (usize, &mut [f32])| {
        for r in 0..mr {
            let i = q * mr + r;
            if i < m {
                let row = &a[i * lda..i * lda + k];
                for (p, &x) in row.iter().enumerate() {
                    panel[p * mr + r] = x;
                }
            } else {
                for p in 0..k {
                    panel[p * mr + r] = 0.0;
                }
            }
        }
    };
    if body >= 1 << 18 && rayon::current_num_threads() > 1 {
        main.par_chunks_mut(k * mr).enumerate().for_each(one);
    } else {
        main.chunks_mut(k * mr).enumerate().for_each(one);
    }
}

/// Where the B operand comes from.
#[derive(Clone, Copy)]
pub(crate) enum BIn<'a> {
    /// Row-major `k x n` with leading dimension `ldb`.
    Mat { b: &'a [f32], ldb: usize },
    /// Rows produced on demand (implicit im2col).
    Src(&'a dyn BSource),
}

impl BIn<'_> {
    /// `out = B[p, j0 .. j0 + out.len()]`.
    #[inline]
    pub fn row(&self, p: usize, j0: usize, out: &mut [f32]) {
        match *self {
            BIn::Mat { b, ldb } => {
                let s = p * ldb + j0;
                out.copy_from_slice(&b[s..s + out.len()]);
            }
            BIn::Src(s) => s.fill_row(p, j0, out),
        }
    }
}

/// Width of the packed B panel that starts `rem` columns before the block's end: `nr`
/// when a full tile fits, else `rem` rounded up to whole vectors of `w` lanes.
#[inline]
pub(crate) fn panel_width(rem: usize, nr: usize, w: usize) -> usize {
    if rem >= nr { nr } else { rem.div_ceil(w) * w }
}

crate::nn::conv::multiversion! {
    /// Pack `B[pc .. pc+kc, jc .. jc+nc]` into panels (see [`panel_width`]); panel `q`
    /// starts at `q * nr * kc`, row `p` of a panel of width `wp` at `p * wp` inside it;
    /// columns past `nc` are zero. Compiled per x86-64 family, so that the moves are whole
    /// ymm / zmm ones (1x1 64->64 on 160x160, AVX2, 1 thread: medians 3.89 -> 3.47-3.76 ms).
    pub(crate) fn pack_b => pack_b_body(
        b: &BIn, pc: usize, kc: usize, jc: usize, nc: usize, nr: usize, w: usize,
        dst: &mut [f32],
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn pack_b_body(
    b: &BIn,
    pc: usize,
    kc: usize,
    jc: usize,
    nc: usize,
    nr: usize,
    w: usize,
    dst: &mut [f32],
) {
    // Four rows of B at a time across all the block's panels, then the next four: four
    // forward streams the hardware prefetchers keep up with, where a panel at a time walks
    // all `kc` rows at once (64 to 256 streams; B is a layer's input fresh from memory).
    // YOLOv5s's 1x1 64->64 on 160x160 in the network (`twinchange --threads 2 bench yolo
    // --config s --profile`, its row): 2.48-2.69 -> 2.25-2.31 ms per pass (rows in twos
    // 2.32-2.46, eights 2.27-2.46, sixteens 2.27-2.52); in isolation (`bench conv --case
    // c3_1x1 --act silu`) 64->32 0.571-0.578 -> 0.531-0.552 ms, K = 256 layers within 1-3%.
    const ROWS: usize = 4;
    let mut p0 = 0;
    while p0 < kc {
        let p1 = kc.min(p0 + ROWS);
        if let BIn::Mat { b: bm, ldb } = *b
            && ldb >= nc + 1024
        {
            // The next group's rows: short runs (`nc` floats of each channel plane, pages
            // apart) that the hardware prefetchers catch only after a few misses each.
            for p in p1..kc.min(p1 + ROWS) {
                let r0 = (pc + p) * ldb + jc;
                super::prefetch_l2(&bm[r0..(r0 + nc).min(bm.len())]);
            }
        }
        let mut j = 0;
        let mut q = 0;
        while j < nc {
            let wp = panel_width(nc - j, nr, w);
            let cols = (nc - j).min(wp);
            let panel = &mut dst[q * nr * kc..q * nr * kc + wp * kc];
            match *b {
                // Whole panels of a plain matrix: fixed-size moves instead of a `memmove`
                // call per row (AVX2's 16 columns, AVX-512's 48, NEON's 12; 1x1 32->16 on
                // 160x160, AVX2, 1 thread: 0.75-0.80 -> 0.67-0.68 ms).
                BIn::Mat { b: bm, ldb } if cols == wp && matches!(wp, 12 | 16 | 48) => {
                    let src = &bm[(pc + p0) * ldb + jc + j..];
                    let rows = &mut panel[p0 * wp..p1 * wp];
                    match wp {
                        12 => copy_rows::<12>(rows, src, ldb),
                        16 => copy_rows::<16>(rows, src, ldb),
                        _ => copy_rows::<48>(rows, src, ldb),
                    }
                }
                _ => {
                    for p in p0..p1 {
                        let row = &mut panel[p * wp..(p + 1) * wp];
                        b.row(pc + p, jc + j, &mut row[..cols]);
                        row[cols..].fill(0.0);
                    }
                }
            }
            j += wp.min(nc - j);
            q += 1;
        }
        p0 = p1;
    }
}

/// Rows of `N` floats, `ld` apart in `src`, into the consecutive rows of `dst`, each as
/// one fixed-size move (a few vector loads and stores, no `memmove` call).
#[inline(always)]
fn copy_rows<const N: usize>(dst: &mut [f32], src: &[f32], ld: usize) {
    for (r, d) in dst.chunks_exact_mut(N).enumerate() {
        let v: [f32; N] = src[r * ld..r * ld + N].try_into().expect("N floats");
        d.copy_from_slice(&v);
    }
}

/// Gather `B[0..k, 0..n]` into the compact row-major `k x n` buffer `dst` (small `n`).
pub(crate) fn gather_b(b: &BIn, k: usize, n: usize, dst: &mut [f32]) {
    for p in 0..k {
        b.row(p, 0, &mut dst[p * n..(p + 1) * n]);
    }
}
