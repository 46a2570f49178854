//! Compute kernels: the only place in twinchange with SIMD intrinsics.
//!
//! Contract (used by `nn::ops`): a single-precision GEMM with a fused epilogue,
//!
//! ```text
//! C[i, j] = epilogue( sum_p A[i, p] * B[p, j] )     i < m, j < n, p < k
//! epilogue(x) = act(x + bias[i] + residual[i, j])   (residual_after_act == false)
//!             = act(x + bias[i]) + residual[i, j]   (residual_after_act == true)
//! (plus `col_bias[j]` beside `bias[i]` where a product's columns are its channels)
//! ```
//!
//! All matrices are row-major with explicit leading dimensions (`lda >= k`, `ldb >= n`,
//! `ldc >= n`). In the NCHW conv lowering, `A` is the weight matrix `[c_out, c_in*kh*kw]`,
//! `B` the (implicit or im2col'd) input `[c_in*kh*kw, h_out*w_out]` and `C` the output
//! plane block, so `bias` is per output channel (per row).
//!
//! [`sgemm_reference`] is the portable ground truth every family is tested against.
//!
//! The fast path is a BLIS-style packed GEMM (`gemm.rs`: five loops, B packed into
//! KC x NC blocks of NR-wide panels, A into MR-row panels, once at load for weights via
//! [`PackedA`]) over register-blocked microkernels, one generic body (`simd.rs`)
//! instantiated per family: `scalar.rs`, `x86_64/avx2.rs`, `x86_64/avx512.rs`,
//! `aarch64/neon.rs`. The family is chosen once ([`init`], `dispatch.rs`) from the CPU's
//! features or `TWINCHANGE_KERNEL=scalar|avx2|avx512|neon`. Bias, activation and residual
//! are applied by the microkernel's store ([`Epilogue`]), never as an extra pass over C.
//! Convolutions pass an implicit B ([`BSource`]) so im2col is never materialised.

#[cfg(target_arch = "aarch64")]
mod aarch64;
mod dispatch;
mod emulated;
pub(crate) mod gemm;
mod pack;
pub(crate) use pack::with_pooled;
mod scalar;
mod simd;
#[cfg(test)]
mod tests;
#[cfg(target_arch = "x86_64")]
mod x86_64;

pub use dispatch::{Family, available_families, best_family, family, init, select, select_as};

use crate::{Error, Result};
use pack::{ABuf, BIn};

/// Activation fused into the GEMM store.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum Act {
    #[default]
    None,
    Relu,
    Silu,
    LeakyRelu(f32),
    Sigmoid,
    Tanh,
    /// `x * relu6(x + 3) / 6` (torch's `nn.Hardswish`; YOLOv5 v2-v3 checkpoints).
    Hardswish,
}

impl Act {
    /// Apply the activation to one value (scalar reference semantics).
    #[inline]
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Act::None => x,
            Act::Relu => x.max(0.0),
            Act::Silu => x / (1.0 + (-x).exp()),
            Act::LeakyRelu(a) => {
                if x >= 0.0 {
                    x
                } else {
                    a * x
                }
            }
            Act::Sigmoid => 1.0 / (1.0 + (-x).exp()),
            Act::Tanh => x.tanh(),
            Act::Hardswish => x * (x + 3.0).clamp(0.0, 6.0) / 6.0,
        }
    }
}

/// What happens to each accumulator before it is stored.
#[derive(Clone, Copy, Debug, Default)]
pub struct Epilogue<'a> {
    /// One value per row of C (per output channel), length `m`.
    pub bias: Option<&'a [f32]>,
    /// One value per column of C, length `n` (for products whose columns are the output
    /// channels: pixels-as-rows convolutions, a transposed Detect head). Added with `bias`.
    pub col_bias: Option<&'a [f32]>,
    pub act: Act,
    /// Residual matrix `[m, n]` with its leading dimension.
    pub residual: Option<(&'a [f32], usize)>,
    /// Add the residual after the activation (YOLO bottleneck) instead of before (ResNet).
    pub residual_after_act: bool,
}

impl Epilogue<'_> {
    /// Apply to accumulator `x` at (row i, col j).
    #[inline]
    pub fn apply(&self, i: usize, j: usize, mut x: f32) -> f32 {
        if let Some(b) = self.bias {
            x += b[i];
        }
        if let Some(b) = self.col_bias {
            x += b[j];
        }
        let r = self.residual.map(|(r, ld)| r[i * ld + j]);
        match (r, self.residual_after_act) {
            (Some(r), false) => self.act.apply(x + r),
            (Some(r), true) => self.act.apply(x) + r,
            (None, _) => self.act.apply(x),
        }
    }
}

/// Naive reference GEMM with epilogue (triple loop, f32 accumulation in `p` order).
/// Slow on purpose: it is the ground truth for the optimised families.
#[allow(clippy::too_many_arguments)]
pub fn sgemm_reference(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    ep: &Epilogue,
) {
    for i in 0..m {
        for j in 0..n {
            let mut acc = 0.0f32;
            for p in 0..k {
                acc += a[i * lda + p] * b[p * ldb + j];
            }
            c[i * ldc + j] = ep.apply(i, j, acc);
        }
    }
}

/// An implicit B operand (`k x n`), produced row segment by row segment while B is
/// packed: conv passes its input image and produces im2col rows on the fly.
///
/// The packer calls `fill_row(p, j0, out)` for each row `p < rows()` of the current K
/// block and each panel of columns: `out` must receive `B[p, j0 .. j0 + out.len()]`
/// (`out.len()` is at most the family's NR, e.g. 48, and never runs past `cols()`). For a
/// convolution, row `p = (c, ky, kx)` at columns `j = oy * w_out + ox` is the input pixel
/// `(c, oy*sh + ky - ph, ox*sw + kx - pw)` or zero: a shifted, strided run of one input
/// row with zero padding at both ends, possibly wrapping to the next output row.
pub trait BSource: Sync {
    /// `k`: rows of B.
    fn rows(&self) -> usize;
    /// `n`: columns of B.
    fn cols(&self) -> usize;
    /// Fill `out` with `B[p, j0 .. j0 + out.len()]`.
    fn fill_row(&self, p: usize, j0: usize, out: &mut [f32]);
}

/// A row-major matrix viewed as a [`BSource`] (for tests and benches of the implicit path).
#[derive(Clone, Copy, Debug)]
pub struct MatSource<'a> {
    pub b: &'a [f32],
    pub k: usize,
    pub n: usize,
    pub ldb: usize,
}

impl BSource for MatSource<'_> {
    fn rows(&self) -> usize {
        self.k
    }
    fn cols(&self) -> usize {
        self.n
    }
    fn fill_row(&self, p: usize, j0: usize, out: &mut [f32]) {
        let s = p * self.ldb + j0;
        out.copy_from_slice(&self.b[s..s + out.len()]);
    }
}

/// `B` (`k x n`) packed once, in the microkernel's B-panel layout of one family: panels of
/// `NR` columns over the full depth (panel `q`, row `p` at `(q * k + p) * NR`, columns past
/// `n` zero). For products whose weights are the B operand: a convolution over a small
/// image computes `C^T = im2col^T * W^T` (pixels as rows), and `W^T` is packed here at
/// load time.
#[derive(Clone, Debug)]
pub struct PackedB {
    k: usize,
    n: usize,
    family: Family,
    data: ABuf,
}

impl PackedB {
    /// Pack `B = W^T` for the row-major `n x k` matrix `w` (leading dimension `ldw`):
    /// `B[p, j] = w[j * ldw + p]`, for the process's family.
    ///
    /// # Panics
    /// If `w` is too short (a programming error).
    pub fn from_transposed(n: usize, k: usize, w: &[f32], ldw: usize) -> Self {
        Self::from_transposed_for(family(), n, k, w, ldw)
    }

    fn from_transposed_for(family: Family, n: usize, k: usize, w: &[f32], ldw: usize) -> Self {
        check_mat("W", n, k, w.len(), ldw);
        let (_, nr) = family.tile();
        let panels = n.div_ceil(nr);
        let mut data = ABuf::default().resized(panels * k * nr);
        let d = data.as_mut_slice();
        d.fill(0.0);
        for j in 0..n {
            let (q, r) = (j / nr, j % nr);
            for p in 0..k {
                d[(q * k + p) * nr + r] = w[j * ldw + p];
            }
        }
        PackedB { k, n, family, data }
    }

    pub fn k(&self) -> usize {
        self.k
    }
    pub fn n(&self) -> usize {
        self.n
    }
    pub fn family(&self) -> Family {
        self.family
    }
    /// Bytes held.
    pub fn bytes(&self) -> usize {
        4 * self.data.as_slice().len()
    }
    pub(crate) fn data(&self) -> &[f32] {
        self.data.as_slice()
    }
}

/// An A operand (`m x k`) gathered through two offset tables:
/// `A[i, p] = data[row_offs[i] + col_offs[p]]`. A convolution over a small image passes
/// its zero-padded input with one offset per output pixel and one per tap `(c, ky, kx)`:
/// A is then the transposed im2col matrix, packed straight from the image.
#[derive(Clone, Copy, Debug)]
pub struct GatherA<'a> {
    pub data: &'a [f32],
    pub row_offs: &'a [usize],
    pub col_offs: &'a [usize],
}

/// `C = ep(A * B)` on the calling thread for an A its producer wrote straight into the
/// microkernel's panel layout (`apk`: panel `q`, column `p`, row `r` at
/// `(q * k + p) * mr + r`, `mr = b.family().tile().0`, rows past `m` ignored) and a
/// pre-packed `B` (`k = b.k()`): for transforms that can lay their output out as A panels
/// while it is still in cache (Winograd with the tiles as the GEMMs' rows), instead of a
/// [`GatherA`] packed afterwards.
///
/// # Panics
/// If `apk` is shorter than the panels of `m` rows, or C / the epilogue are too short (a
/// programming error).
pub fn sgemm_panels_packed_b_serial(
    apk: &[f32],
    m: usize,
    b: &PackedB,
    c: &mut [f32],
    ldc: usize,
    ep: &Epilogue,
) {
    let kern = dispatch::kernels(b.family).expect("PackedB is only built for supported families");
    let need = m.div_ceil(kern.mr) * kern.mr * b.k;
    assert!(
        apk.len() >= need,
        "sgemm_panels_packed_b: {} floats of A panels, {m} rows need {need}",
        apk.len()
    );
    packed_a_b(kern, apk, m, b, c, ldc, ep, false)
}

/// `C = epilogue(A * B)` for a gathered `A` ([`GatherA`], `m = row_offs.len()`,
/// `k = col_offs.len() = b.k()`) and a pre-packed `B`, with B's family. A is packed per
/// call into a per-thread buffer (it is small: the products this serves have few rows).
///
/// # Panics
/// If an offset pair reaches past `a.data`, `k` disagrees, or C / the epilogue are too
/// short (a programming error).
pub fn sgemm_gather_a_packed_b(a: &GatherA, b: &PackedB, c: &mut [f32], ldc: usize, ep: &Epilogue) {
    with_gathered(a, b, true, |kern, apk| {
        packed_a_b(kern, apk, a.row_offs.len(), b, c, ldc, ep, true)
    });
}

/// One product of [`sgemm_gather_a_packed_bs_serial`]: `C = ep(A * b)`, C at `c` with
/// leading dimension `ldc`.
pub struct GatherProduct<'a> {
    pub b: &'a PackedB,
    pub c: &'a mut [f32],
    pub ldc: usize,
    pub ep: &'a Epilogue<'a>,
}

/// Several products `C_i = ep_i(A * B_i)` of one gathered `A` ([`GatherA`]) on the calling
/// thread: A is packed once into a per-thread buffer and stays in cache for every `B_i`
/// (a YOLOv5 Detect head: one block of cells against its three anchors' weights).
///
/// # Panics
/// If an offset pair reaches past `a.data`, a `B_i` disagrees with A's depth or the others'
/// family, or a C / epilogue is too short (a programming error).
pub fn sgemm_gather_a_packed_bs_serial(a: &GatherA, products: &mut [GatherProduct]) {
    let Some(first) = products.first() else {
        return;
    };
    let family = first.b.family;
    assert!(
        products
            .iter()
            .all(|p| p.b.family == family && p.b.k == first.b.k),
        "sgemm_gather_a_packed_bs: B operands of different depths or families"
    );
    let m = a.row_offs.len();
    with_gathered(a, first.b, false, |kern, apk| {
        for p in products.iter_mut() {
            packed_a_b(kern, apk, m, p.b, p.c, p.ldc, p.ep, false);
        }
    });
}

/// Pack the gathered `a` for `b`'s family and depth into this thread's buffer (over the
/// threads if `parallel` and large) and run `f` with the family's kernels and the panels.
fn with_gathered<R>(
    a: &GatherA,
    b: &PackedB,
    parallel: bool,
    f: impl FnOnce(&dispatch::Kernels, &[f32]) -> R,
) -> R {
    assert_eq!(
        a.col_offs.len(),
        b.k,
        "sgemm_gather_a: A has {} columns, B {} rows",
        a.col_offs.len(),
        b.k
    );
    check_gather(a);
    thread_local! {
        static GBUF: std::cell::Cell<ABuf> = std::cell::Cell::new(ABuf::default());
    }
    let kern = dispatch::kernels(b.family).expect("PackedB is only built for supported families");
    let mut buf = GBUF.take();
    gemm::pack_gather_a(a, kern.mr, &mut buf, parallel);
    let r = f(
        kern,
        &buf.as_slice()[..a.row_offs.len().div_ceil(kern.mr) * kern.mr * b.k],
    );
    GBUF.set(buf);
    r
}

fn check_gather(a: &GatherA) {
    if a.row_offs.is_empty() || a.col_offs.is_empty() {
        return;
    }
    let far = a.row_offs.iter().max().copied().unwrap_or(0)
        + a.col_offs.iter().max().copied().unwrap_or(0);
    assert!(
        far < a.data.len(),
        "GatherA: offset {far} past {} floats of data",
        a.data.len()
    );
}

impl PackedA {
    /// Re-pack this buffer from a gathered `A` (reusing the allocation; the family stays).
    ///
    /// # Panics
    /// If an offset pair reaches past `a.data` (a programming error).
    pub fn repack_gather(&mut self, a: &GatherA) {
        check_gather(a);
        let (mr, _) = self.family.tile();
        gemm::pack_gather_a(a, mr, &mut self.data, true);
        self.m = a.row_offs.len();
        self.k = a.col_offs.len();
    }

    /// Pack a gathered `A` ([`GatherA`]) for the process's family: e.g. the transposed
    /// im2col matrix of a convolution, or the transposed input of a 1x1 layer, gathered
    /// straight from the image.
    ///
    /// # Panics
    /// If an offset pair reaches past `a.data` (a programming error).
    pub fn from_gather(a: &GatherA) -> PackedA {
        check_gather(a);
        let family = family();
        let (mr, _) = family.tile();
        let mut data = ABuf::default();
        gemm::pack_gather_a(a, mr, &mut data, true);
        PackedA {
            m: a.row_offs.len(),
            k: a.col_offs.len(),
            family,
            data,
        }
    }
}

/// `C = epilogue(A * B)` for a pre-packed `A` and a pre-packed `B` (`a.k() == b.k()`,
/// same family).
///
/// # Panics
/// If the depths or families disagree, or C / the epilogue are too short (a programming
/// error).
pub fn sgemm_packed_a_b(a: &PackedA, b: &PackedB, c: &mut [f32], ldc: usize, ep: &Epilogue) {
    assert_eq!(
        a.k, b.k,
        "sgemm_packed_a_b: A has {} columns, B {} rows",
        a.k, b.k
    );
    assert_eq!(
        a.family, b.family,
        "sgemm_packed_a_b: A and B packed for different families"
    );
    let kern = dispatch::kernels(b.family).expect("PackedB is only built for supported families");
    packed_a_b(kern, a.data.as_slice(), a.m, b, c, ldc, ep, true)
}

#[allow(clippy::too_many_arguments)]
fn packed_a_b(
    kern: &dispatch::Kernels,
    apk: &[f32],
    m: usize,
    b: &PackedB,
    c: &mut [f32],
    ldc: usize,
    ep: &Epilogue,
    parallel: bool,
) {
    check_mat("C", m, b.n, c.len(), ldc);
    check_ep(m, b.n, ep);
    if m == 0 || b.n == 0 {
        return;
    }
    if b.k == 0 {
        for i in 0..m {
            for j in 0..b.n {
                c[i * ldc + j] = ep.apply(i, j, 0.0);
            }
        }
        return;
    }
    gemm::run_packed_b(kern, apk, m, b, c.as_mut_ptr(), ldc, ep, parallel);
}

/// A B operand whose rows are read in place, for [`sgemm_packed_rows`]: `B` has
/// `k = offs.len()` rows and `n = rows * cols` columns, and
/// `B[p, y * cols + x] = data[offs[p] + y * row_stride + x]` (`y < rows`, `x < cols`).
/// A convolution passes its zero-padded (for strides, phase-split) input, with one offset
/// per tap `(c, ky, kx)`: every tap of an output row is then a contiguous run.
#[derive(Clone, Copy, Debug)]
pub struct RowsB<'a> {
    pub data: &'a [f32],
    pub offs: &'a [usize],
    pub rows: usize,
    pub cols: usize,
    pub row_stride: usize,
}

/// Floats spare at the end of packed A (the GEMV path reads up to one vector past a panel).
const A_SLACK: usize = 16;

/// `A` (the weights) packed once at load time, in the microkernel layout of one family,
/// for repeated products `A * B`.
#[derive(Clone, Debug)]
pub struct PackedA {
    m: usize,
    k: usize,
    family: Family,
    data: ABuf,
}

impl PackedA {
    /// Pack the row-major `m x k` matrix `a` (leading dimension `lda`) for the process's
    /// kernel family ([`family`]).
    ///
    /// # Panics
    /// If `lda < k` or `a` is too short for `m x k` at `lda` (a programming error).
    pub fn new(m: usize, k: usize, a: &[f32], lda: usize) -> Self {
        Self::pack(family(), m, k, a, lda)
    }

    /// As [`PackedA::new`] for an explicit family; an error if this CPU cannot run it.
    pub fn new_for(family: Family, m: usize, k: usize, a: &[f32], lda: usize) -> Result<Self> {
        supported(family)?;
        Ok(Self::pack(family, m, k, a, lda))
    }

    fn pack(family: Family, m: usize, k: usize, a: &[f32], lda: usize) -> Self {
        check_mat("A", m, k, a.len(), lda);
        Self::pack_into(family, m, k, a, lda, ABuf::default())
    }

    fn pack_into(family: Family, m: usize, k: usize, a: &[f32], lda: usize, mut buf: ABuf) -> Self {
        let (mr, _) = family.tile();
        pack::pack_a_into(&mut buf, mr, m, k, a, lda, A_SLACK);
        Self {
            m,
            k,
            family,
            data: buf,
        }
    }

    pub fn m(&self) -> usize {
        self.m
    }
    pub fn k(&self) -> usize {
        self.k
    }
    /// The family whose layout this is (and whose kernels multiply it).
    pub fn family(&self) -> Family {
        self.family
    }
    pub(crate) fn data(&self) -> &[f32] {
        self.data.as_slice()
    }

    /// The row-major `m x k` matrix this was packed from (layers keep only the packed
    /// form; this recovers the plain one when another algorithm needs it).
    pub fn unpack(&self) -> Vec<f32> {
        let (mr, _) = self.family.tile();
        let d = self.data.as_slice();
        let mut a = vec![0.0; self.m * self.k];
        for i in 0..self.m {
            let (q, r) = (i / mr, i % mr);
            for p in 0..self.k {
                a[i * self.k + p] = d[(q * self.k + p) * mr + r];
            }
        }
        a
    }

    /// Bytes held by the packed matrix.
    pub fn bytes(&self) -> usize {
        4 * self.data.as_slice().len()
    }
}

fn supported(f: Family) -> Result<&'static dispatch::Kernels> {
    dispatch::kernels(f).ok_or_else(|| {
        Error::Unsupported(format!(
            "the {f} kernel family cannot run on this machine (available: {})",
            available_families()
                .iter()
                .map(|f| f.name())
                .collect::<Vec<_>>()
                .join(", ")
        ))
    })
}

fn need(rows: usize, cols: usize, ld: usize) -> usize {
    if rows == 0 || cols == 0 {
        0
    } else {
        (rows - 1) * ld + cols
    }
}

fn check_mat(what: &str, rows: usize, cols: usize, len: usize, ld: usize) {
    assert!(
        ld >= cols || rows <= 1,
        "sgemm: {what} leading dimension {ld} < {cols} columns"
    );
    assert!(
        len >= need(rows, cols, ld),
        "sgemm: {what} has {len} elements, needs {} for {rows} x {cols} at leading dimension {ld}",
        need(rows, cols, ld)
    );
}

fn check_ep(m: usize, n: usize, ep: &Epilogue) {
    if let Some(b) = ep.bias {
        assert!(
            b.len() >= m,
            "sgemm: bias has {} values for {m} rows",
            b.len()
        );
    }
    if let Some(b) = ep.col_bias {
        assert!(
            b.len() >= n,
            "sgemm: column bias has {} values for {n} columns",
            b.len()
        );
    }
    if let Some((r, ld)) = ep.residual {
        check_mat("residual", m, n, r.len(), ld);
    }
}

/// `C = epilogue(A * B)` with the process's kernel family ([`family`]), on rayon's pool.
///
/// # Panics
/// If a buffer is too short or a leading dimension too small for the given sizes (a
/// programming error; the nn layers check shapes and return errors before calling).
#[allow(clippy::too_many_arguments)]
pub fn sgemm(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    ep: &Epilogue,
) {
    let kern = process_kernels();
    sgemm_kern(kern, m, n, k, a, lda, b, ldb, c, ldc, ep)
}

/// [`sgemm`] with an explicit kernel family (tests, benches); an error if this CPU cannot
/// run it.
#[allow(clippy::too_many_arguments)]
pub fn sgemm_with(
    family: Family,
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    ep: &Epilogue,
) -> Result<()> {
    let kern = supported(family)?;
    sgemm_kern(kern, m, n, k, a, lda, b, ldb, c, ldc, ep);
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn sgemm_kern(
    kern: &dispatch::Kernels,
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    ep: &Epilogue,
) {
    check_mat("A", m, k, a.len(), lda);
    check_mat("B", k, n, b.len(), ldb);
    check_mat("C", m, n, c.len(), ldc);
    check_ep(m, n, ep);
    if m == 0 || n == 0 {
        return;
    }
    let bin = BIn::Mat { b, ldb };
    if n <= gemm::GEMV_MAX_N && k > 0 {
        gemm::dot_unpacked(kern, m, n, k, a, lda, bin, c.as_mut_ptr(), ldc, ep);
    } else {
        // A is packed into a per-thread buffer kept for the next call.
        thread_local! {
            static APACK: std::cell::Cell<ABuf> = std::cell::Cell::new(ABuf::default());
        }
        let pa = PackedA::pack_into(kern.family, m, k, a, lda, APACK.take());
        gemm::run_packed(kern, &pa, n, bin, c.as_mut_ptr(), ldc, ep, true);
        APACK.set(pa.data);
    }
}

/// `C = epilogue(A * B)` for a pre-packed `A` (`m = a.m()`, `k = a.k()`), with A's family.
///
/// # Panics
/// As [`sgemm`].
pub fn sgemm_packed(
    a: &PackedA,
    n: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    ep: &Epilogue,
) {
    check_mat("B", a.k, n, b.len(), ldb);
    packed(a, n, BIn::Mat { b, ldb }, c, ldc, ep)
}

/// [`sgemm_packed`] on this thread only: for products that are one task's share of a
/// parallel region already (a chained convolution's rows).
///
/// # Safety
/// `c` must be valid for writes of the `m x n` product at leading dimension `ldc`, and no
/// one else may access those elements meanwhile.
///
/// # Panics
/// As [`sgemm_packed`].
pub unsafe fn sgemm_packed_serial(
    a: &PackedA,
    n: usize,
    b: &[f32],
    ldb: usize,
    c: *mut f32,
    ldc: usize,
    ep: &Epilogue,
) {
    check_mat("B", a.k, n, b.len(), ldb);
    assert!(
        a.m <= 1 || ldc >= n,
        "sgemm: C leading dimension {ldc} < {n} columns"
    );
    check_ep(a.m, n, ep);
    if a.m == 0 || n == 0 {
        return;
    }
    let kern = dispatch::kernels(a.family).expect("PackedA's family runs here");
    gemm::run_packed(kern, a, n, BIn::Mat { b, ldb }, c, ldc, ep, false);
}

/// `C = epilogue(A * B)` for a pre-packed `A` and an implicit `B` (`b.rows() == a.k()`,
/// `n = b.cols()`); B's rows are produced while packing, never materialised whole.
///
/// # Panics
/// If `b.rows() != a.k()` or C / the epilogue are too small (a programming error).
pub fn sgemm_packed_src(a: &PackedA, b: &dyn BSource, c: &mut [f32], ldc: usize, ep: &Epilogue) {
    assert_eq!(
        b.rows(),
        a.k,
        "sgemm_packed_src: B has {} rows, A has {} columns",
        b.rows(),
        a.k
    );
    packed(a, b.cols(), BIn::Src(b), c, ldc, ep)
}

fn packed(a: &PackedA, n: usize, b: BIn, c: &mut [f32], ldc: usize, ep: &Epilogue) {
    check_mat("C", a.m, n, c.len(), ldc);
    check_ep(a.m, n, ep);
    let kern = dispatch::kernels(a.family).expect("PackedA is only built for supported families");
    gemm::run_packed(kern, a, n, b, c.as_mut_ptr(), ldc, ep, true);
}

/// `C = epilogue(A * B)` for a pre-packed `A` and a B read in place ([`RowsB`],
/// `b.offs.len() == a.k()`, `n = b.rows * b.cols`), with A's family. B is never packed:
/// the right product when A has few rows (few output channels), where packing B would
/// cost more than the multiplies.
///
/// # Panics
/// If a row of B runs past `b.data`, `b.offs.len() != a.k()`, or C / the epilogue are too
/// small (a programming error).
pub fn sgemm_packed_rows(a: &PackedA, b: &RowsB, c: &mut [f32], ldc: usize, ep: &Epilogue) {
    let n = b.rows * b.cols;
    check_mat("C", a.m, n, c.len(), ldc);
    // SAFETY: C was checked for the product and is borrowed mutably.
    unsafe { rows_checked(a, b, c.as_mut_ptr(), ldc, ep, true) }
}

/// [`sgemm_packed_rows`] on the calling thread only, into C at a raw pointer: for callers
/// that already split the work over threads (a convolution split into bands of output
/// rows, each band's C a column range of one shared output).
///
/// # Safety
/// `c` must be valid for writes of the `a.m() x (b.rows * b.cols)` matrix at leading
/// dimension `ldc`, and nothing else may access that region during the call.
///
/// # Panics
/// As [`sgemm_packed_rows`].
pub unsafe fn sgemm_packed_rows_serial(
    a: &PackedA,
    b: &RowsB,
    c: *mut f32,
    ldc: usize,
    ep: &Epilogue,
) {
    assert!(
        a.m <= 1 || ldc >= b.rows * b.cols,
        "sgemm: C leading dimension {ldc} < {} columns",
        b.rows * b.cols
    );
    // SAFETY: forwarded from the caller.
    unsafe { rows_checked(a, b, c, ldc, ep, false) }
}

/// [`sgemm_packed_rows`] (over the threads) for an A given as raw panels, as
/// [`sgemm_panels_rows_serial`].
///
/// # Panics
/// As [`sgemm_panels_rows_serial`], or if C is too small.
#[allow(clippy::too_many_arguments)]
pub fn sgemm_panels_rows(
    family: Family,
    a: &[f32],
    m: usize,
    k: usize,
    b: &RowsB,
    c: &mut [f32],
    ldc: usize,
    ep: &Epilogue,
) {
    let kern = panels_kernels(family, a, m, k);
    check_mat("C", m, b.rows * b.cols, c.len(), ldc);
    // SAFETY: C was checked for the product and is borrowed mutably.
    unsafe { rows_checked_raw(kern, a, (m, k), b, c.as_mut_ptr(), ldc, ep, true) }
}

/// The kernels of `family`, after checking that `a` holds the panels of `m x k`.
fn panels_kernels(family: Family, a: &[f32], m: usize, k: usize) -> &'static dispatch::Kernels {
    let kern = dispatch::kernels(family).expect("sgemm_panels_rows: family not supported");
    let need = m.div_ceil(kern.mr) * kern.mr * k;
    assert!(
        a.len() >= need,
        "sgemm_panels_rows: {} floats of A panels, {m} x {k} needs {need}",
        a.len()
    );
    kern
}

/// [`sgemm_packed_rows_serial`] for an A given as raw panels in the layout [`PackedA`]
/// has for `family` (`a` holds the `ceil(m / MR)` panels of `m x k`): for an A made per
/// call, panel by panel, and used while it is still in cache (Winograd weights transformed
/// on the fly).
///
/// # Safety
/// As [`sgemm_packed_rows_serial`].
///
/// # Panics
/// If `a` is shorter than those panels, `family` cannot run here, or as
/// [`sgemm_packed_rows`].
#[allow(clippy::too_many_arguments)]
pub unsafe fn sgemm_panels_rows_serial(
    family: Family,
    a: &[f32],
    m: usize,
    k: usize,
    b: &RowsB,
    c: *mut f32,
    ldc: usize,
    ep: &Epilogue,
) {
    let kern = panels_kernels(family, a, m, k);
    assert!(
        m <= 1 || ldc >= b.rows * b.cols,
        "sgemm: C leading dimension {ldc} < {} columns",
        b.rows * b.cols
    );
    // SAFETY: forwarded from the caller.
    unsafe { rows_checked_raw(kern, a, (m, k), b, c, ldc, ep, false) }
}

/// # Safety
/// As [`sgemm_packed_rows_serial`].
unsafe fn rows_checked(
    a: &PackedA,
    b: &RowsB,
    c: *mut f32,
    ldc: usize,
    ep: &Epilogue,
    parallel: bool,
) {
    let kern = dispatch::kernels(a.family).expect("PackedA is only built for supported families");
    // SAFETY: forwarded from the caller.
    unsafe { rows_checked_raw(kern, a.data(), (a.m, a.k), b, c, ldc, ep, parallel) }
}

/// # Safety
/// As [`sgemm_packed_rows_serial`]; `a` holds the panels of `m x k` for `kern`.
#[allow(clippy::too_many_arguments)]
unsafe fn rows_checked_raw(
    kern: &dispatch::Kernels,
    a: &[f32],
    (m, k): (usize, usize),
    b: &RowsB,
    c: *mut f32,
    ldc: usize,
    ep: &Epilogue,
    parallel: bool,
) {
    assert_eq!(
        b.offs.len(),
        k,
        "sgemm_packed_rows: B has {} rows, A has {k} columns",
        b.offs.len(),
    );
    let n = b.rows * b.cols;
    check_ep(m, n, ep);
    if n == 0 || m == 0 {
        return;
    }
    assert!(
        b.rows <= 1 || b.row_stride >= b.cols,
        "sgemm_packed_rows: row stride {} < {} columns",
        b.row_stride,
        b.cols
    );
    if k == 0 {
        for i in 0..m {
            for j in 0..n {
                // SAFETY: (i, j) inside C (caller's contract).
                unsafe { *c.add(i * ldc + j) = ep.apply(i, j, 0.0) };
            }
        }
        return;
    }
    let reach = (b.rows - 1) * b.row_stride + b.cols;
    let mut far = 0;
    max_offset(b.offs, &mut far);
    assert!(
        far + reach <= b.data.len(),
        "sgemm_packed_rows: a row at offset {far} reaches {} past {} floats of B",
        far + reach,
        b.data.len()
    );
    gemm::run_rows(kern, a, (m, k), b, c, ldc, ep, parallel);
}

crate::nn::conv::multiversion! {
    /// `*far` = the largest of `offs` (0 if empty). Compiled per x86-64 family: the
    /// baseline's unsigned 64-bit max is a five-instruction SSE2 sequence per pair, and
    /// this check runs once per product (36 per F(4,3) unit, up to 512 offsets each):
    /// 2.7% of `twinchange --threads 1 bench conv --case yolov5s_c3_bottleneck_3x3_256`'s
    /// samples, 0.5% of a yolov5s pass.
    fn max_offset => max_offset_body(offs: &[usize], far: &mut usize)
}

#[inline(always)]
fn max_offset_body(offs: &[usize], far: &mut usize) {
    *far = offs.iter().copied().fold(0, usize::max);
}

/// The kernels of the process's family (scalar if that family were unavailable).
fn process_kernels() -> &'static dispatch::Kernels {
    dispatch::kernels(family()).unwrap_or_else(|| dispatch::kernels(Family::Scalar).unwrap())
}

/// Hint the cache lines of `data` into L2 ahead of their use: for the short runs a layer
/// reads from each channel plane of its input (a band's rows), which the hardware
/// prefetchers pick up only after a few misses each. x86-64 only (`prefetcht1`); elsewhere
/// a no-op (not measured on a Cortex-A72).
#[inline]
pub fn prefetch_l2(data: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    x86_64::prefetch_l2(data);
    #[cfg(not(target_arch = "x86_64"))]
    let _ = data;
}

/// `d[k][e] = src[4e + k]` for `e < n = d[0].len()` (all four the same length, `src` at
/// least `4n` floats): a 4-way de-interleave by column phase, vectorised with the process's
/// kernel family (a per-element loop does not vectorise).
///
/// # Panics
/// If the lengths disagree (a programming error).
pub fn deinterleave4(src: &[f32], d: [&mut [f32]; 4]) {
    let n = d[0].len();
    assert!(
        d.iter().all(|x| x.len() == n) && src.len() >= 4 * n,
        "deinterleave4: {} source floats for 4 x {n}",
        src.len()
    );
    let kern = process_kernels();
    let [a, b, c, e] = d;
    // SAFETY: lengths checked above; the destinations are distinct mutable borrows.
    unsafe {
        (kern.deinterleave4)(
            src.as_ptr(),
            [
                a.as_mut_ptr(),
                b.as_mut_ptr(),
                c.as_mut_ptr(),
                e.as_mut_ptr(),
            ],
            n,
        )
    }
}

/// Join four phase streams into one interleaved row: `dst[4e + k] = s[k][e]` for `e` below
/// the streams' common length `n` (`dst` holds at least `4n` floats), with the process's
/// kernel family.
///
/// # Panics
/// If the streams differ in length or `dst` is shorter than `4n` (a programming error).
pub fn interleave4(s: [&[f32]; 4], dst: &mut [f32]) {
    let n = s[0].len();
    assert!(
        s.iter().all(|x| x.len() == n) && dst.len() >= 4 * n,
        "interleave4: 4 x {n} floats into {}",
        dst.len()
    );
    let kern = process_kernels();
    // SAFETY: lengths checked above; `dst` is a mutable borrow, so it overlaps no source.
    unsafe {
        (kern.interleave4)(
            [s[0].as_ptr(), s[1].as_ptr(), s[2].as_ptr(), s[3].as_ptr()],
            dst.as_mut_ptr(),
            n,
        )
    }
}

/// `dst[e] = epilogue(src[e])` for row `i` (output channel), columns `j0 .. j0 + dst.len()`
/// of C, vectorised with the process's kernel family: for algorithms that produce C
/// outside the microkernel (the Winograd output transform).
///
/// # Panics
/// If `src` is shorter than `dst`, or the bias / residual do not cover row `i` and those
/// columns (a programming error).
pub fn epilogue_row(dst: &mut [f32], src: &[f32], i: usize, j0: usize, ep: &Epilogue) {
    let kern = process_kernels();
    epilogue_row_kern(kern, dst, src, i, j0, ep)
}

fn epilogue_row_kern(
    kern: &dispatch::Kernels,
    dst: &mut [f32],
    src: &[f32],
    i: usize,
    j0: usize,
    ep: &Epilogue,
) {
    let n = dst.len();
    assert!(
        src.len() >= n,
        "epilogue_row: source shorter than destination"
    );
    if let Some(b) = ep.bias {
        assert!(i < b.len(), "epilogue_row: no bias for row {i}");
    }
    if let Some((r, ld)) = ep.residual {
        assert!(
            n == 0 || i * ld + j0 + n <= r.len(),
            "epilogue_row: residual too short for row {i}, columns {j0}..{}",
            j0 + n
        );
    }
    // SAFETY: bounds checked above; dst and src are distinct borrows.
    unsafe { (kern.epilogue)(dst.as_mut_ptr(), src.as_ptr(), n, i, j0, ep) }
}
