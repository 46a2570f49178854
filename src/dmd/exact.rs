//! Exact DMD of a block of snapshots (Tu et al. 2014, as used for background/foreground
//! separation by Grosek & Kutz 2014), with the compressed variant of Erichson et al. 2016.
//!
//! With snapshots `D = [x1 .. xm]` (one frame per column), `X = [x1 .. x_{m-1}]`,
//! `X' = [x2 .. xm]`:
//! 1. rank-r SVD `X = U S V*`;
//! 2. `A~ = U* X' V S^-1` (r x r);
//! 3. `A~ W = W Lambda` (complex);
//! 4. modes `Psi = X' V S^-1 W`, amplitudes `b` = least squares of `Psi b = x1`;
//! 5. `omega = ln(lambda) / dt`; the background is the mode of smallest `|omega|`.
//!
//! Nothing of size n x n is formed. Two routes give the same `A~`:
//! - [`Method::Gram`] (default, method of snapshots): the m x m Gram matrix `K = D^T D`
//!   holds `X^T X` (its eigen-decomposition is `V S^2 V^T`), `X^T X'`, `X'^T X'` and `X'^T x1`,
//!   so `A~ = S^-1 V^T (X^T X') V S^-1` and the amplitudes solve the r x r normal equations
//!   `(G* X'^T X' G) b = G* X'^T x1` with `G = V S^-1 W`. Cost: one n m^2 product, then
//!   only m x m work. It squares the condition number: singular values below ~1e-7 of the
//!   largest are dropped.
//! - [`Method::Svd`]: faer's thin SVD of X and a QR least-squares solve for `b` on the
//!   explicit n x r modes. Slower for n >> m, accurate to machine precision.

use faer::linalg::solvers::{Solve, SolveLstsq};
use faer::{Mat, MatRef, Par, Side, c64};

use crate::{Error, Result};

/// How many singular values of X to keep.
#[derive(Clone, Debug, PartialEq)]
pub enum Rank {
    /// Exactly r (fewer if X has lower numerical rank).
    Fixed(usize),
    /// The smallest r whose singular values hold this fraction (0, 1] of `sum s^2`.
    Energy(f64),
    /// Gavish & Donoho (2014) optimal hard threshold for unknown noise:
    /// `s > omega(beta) * median(s)`, `omega(beta) ~ 0.56 b^3 - 0.95 b^2 + 1.82 b + 1.43`.
    Optimal,
}

impl std::str::FromStr for Rank {
    type Err = String;
    /// `"12"` (fixed), `"0.99"` (energy fraction), `"optimal"`/`"auto"` (Gavish-Donoho).
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let s = s.trim();
        if s.eq_ignore_ascii_case("optimal")
            || s.eq_ignore_ascii_case("auto")
            || s.eq_ignore_ascii_case("gd")
        {
            return Ok(Rank::Optimal);
        }
        if let Ok(r) = s.parse::<usize>() {
            return if r == 0 {
                Err("rank must be at least 1".into())
            } else {
                Ok(Rank::Fixed(r))
            };
        }
        match s.parse::<f64>() {
            Ok(f) if f > 0.0 && f <= 1.0 => Ok(Rank::Energy(f)),
            _ => Err(format!(
                "rank {s:?}: use an integer, an energy fraction in (0, 1], or 'optimal'"
            )),
        }
    }
}

/// How the SVD of X is computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Method of snapshots through the m x m Gram matrix (fast for n >> m).
    Gram,
    /// faer's thin SVD of X.
    Svd,
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "gram" | "snapshots" => Ok(Method::Gram),
            "svd" | "thin" => Ok(Method::Svd),
            _ => Err(format!("unknown DMD method {s:?} (gram or svd)")),
        }
    }
}

/// Compressed DMD: compute the decomposition on `rows` randomly chosen pixels (a row-
/// selection sketch), then lift the modes with the full X'.
#[derive(Clone, Debug, PartialEq)]
pub struct Compression {
    pub rows: usize,
    pub seed: u64,
}

/// Options of [`fit`].
#[derive(Clone, Debug, PartialEq)]
pub struct DmdOptions {
    pub rank: Rank,
    pub method: Method,
    /// Time between snapshots (omega = ln(lambda) / dt).
    pub dt: f64,
    pub compression: Option<Compression>,
}

impl Default for DmdOptions {
    fn default() -> Self {
        Self {
            rank: Rank::Optimal,
            method: Method::Gram,
            dt: 1.0,
            compression: None,
        }
    }
}

/// Pick the rank from singular values `s` (descending) of an `rows x cols` matrix.
pub fn select_rank(s: &[f64], rank: &Rank, rows: usize, cols: usize) -> usize {
    if s.is_empty() {
        return 0;
    }
    let r = match *rank {
        Rank::Fixed(r) => r,
        Rank::Energy(f) => {
            let total: f64 = s.iter().map(|v| v * v).sum();
            let mut acc = 0.0;
            let mut r = s.len();
            for (i, v) in s.iter().enumerate() {
                acc += v * v;
                if acc >= f * total * (1.0 - 1e-12) {
                    r = i + 1;
                    break;
                }
            }
            r
        }
        Rank::Optimal => {
            let (a, b) = (rows.min(cols) as f64, rows.max(cols) as f64);
            let beta = a / b;
            let w = 0.56 * beta.powi(3) - 0.95 * beta.powi(2) + 1.82 * beta + 1.43;
            let mut sorted = s.to_vec();
            sorted.sort_by(|x, y| x.total_cmp(y));
            let k = sorted.len();
            let med = if k % 2 == 1 {
                sorted[k / 2]
            } else {
                0.5 * (sorted[k / 2 - 1] + sorted[k / 2])
            };
            s.iter().filter(|&&v| v > w * med).count()
        }
    };
    r.clamp(1, s.len())
}

/// The small (m-sized) part of a fit: everything but the n x r modes.
#[derive(Clone, Debug)]
pub(crate) struct Core {
    /// Singular values of X above the numerical floor (descending).
    pub s: Vec<f64>,
    pub rank: usize,
    pub lambda: Vec<c64>,
    /// `G = V S^-1 W`, (m-1) x r: the modes are `X' G`.
    pub g: Mat<c64>,
    pub b: Vec<c64>,
}

/// Relative floor under which singular values count as zero.
const GRAM_FLOOR: f64 = 1e-7;
const SVD_FLOOR: f64 = 1e-12;

fn rank0(what: &str) -> Error {
    Error::invalid(format!(
        "{what}: the snapshot matrix has rank 0 (all frames are zero, e.g. an all-black stream); DMD is undefined"
    ))
}

/// Eigen-decomposition of `A~` and `G = V S^-1 W`.
fn eig_part(atilde: &Mat<f64>, v: MatRef<'_, f64>, s: &[f64]) -> Result<(Vec<c64>, Mat<c64>)> {
    let r = s.len();
    let evd = atilde.eigen().map_err(|e| {
        Error::invalid(format!(
            "DMD: eigen-decomposition of A~ did not converge: {e:?}"
        ))
    })?;
    let lambda: Vec<c64> = (0..r).map(|i| evd.S()[i]).collect();
    let w = evd.U();
    let m1 = v.nrows();
    let g = Mat::<c64>::from_fn(m1, r, |i, j| {
        let mut acc = c64::new(0.0, 0.0);
        for k in 0..r {
            acc += w[(k, j)] * (v[(i, k)] / s[k]);
        }
        acc
    });
    Ok((lambda, g))
}

/// Solve the small complex system `a x = y` (full pivoting); `None` if not finite.
fn solve_small(a: &Mat<c64>, y: &[c64]) -> Option<Vec<c64>> {
    let rhs = Mat::<c64>::from_fn(y.len(), 1, |i, _| y[i]);
    let x = a.full_piv_lu().solve(&rhs);
    let out: Vec<c64> = (0..y.len()).map(|i| x[(i, 0)]).collect();
    out.iter()
        .all(|z| z.re.is_finite() && z.im.is_finite())
        .then_some(out)
}

/// Core fit from the Gram matrix `k = D^T D` (m x m) of `m` snapshots of `rows` pixels.
pub(crate) fn core_from_gram(k: MatRef<'_, f64>, rank: &Rank, rows: usize) -> Result<Core> {
    let m = k.nrows();
    if m < 2 {
        return Err(Error::invalid(format!(
            "DMD needs at least 2 snapshots, got {m}"
        )));
    }
    let m1 = m - 1;
    let k11 = k.submatrix(0, 0, m1, m1);
    let evd = k11
        .self_adjoint_eigen(Side::Lower)
        .map_err(|e| Error::invalid(format!("DMD: eigen-decomposition of X^T X failed: {e:?}")))?;
    // Ascending -> descending.
    let order: Vec<usize> = (0..m1).rev().collect();
    let s_all: Vec<f64> = order.iter().map(|&i| evd.S()[i].max(0.0).sqrt()).collect();
    let s0 = s_all[0];
    if s0.is_nan() || s0 <= 0.0 || !s0.is_finite() {
        return Err(rank0("DMD"));
    }
    let s_kept: Vec<f64> = s_all
        .iter()
        .copied()
        .take_while(|&v| v > GRAM_FLOOR * s0)
        .collect();
    let r = select_rank(&s_kept, rank, rows, m1);
    let s = &s_kept[..r];
    let u = evd.U();
    let v = Mat::<f64>::from_fn(m1, r, |i, j| u[(i, order[j])]);
    // A~ = S^-1 V^T K12 V S^-1, K12 = X^T X'.
    let k12 = k.submatrix(0, 1, m1, m1);
    let t = k12 * &v; // (m-1) x r
    let at = v.transpose() * &t; // r x r
    let atilde = Mat::<f64>::from_fn(r, r, |i, j| at[(i, j)] / (s[i] * s[j]));
    let (lambda, g) = eig_part(&atilde, v.as_ref(), s)?;
    // Normal equations for b: (G* K22 G) b = G* K21[:, 0], K22 = X'^T X', K21 = X'^T x1.
    let k22 = k.submatrix(1, 1, m1, m1);
    let k22c = Mat::<c64>::from_fn(m1, m1, |i, j| c64::new(k22[(i, j)], 0.0));
    let kg = &k22c * &g;
    let gh = g.adjoint().to_owned();
    let a = &gh * &kg;
    let y: Vec<c64> = (0..r)
        .map(|i| {
            let mut acc = c64::new(0.0, 0.0);
            for j in 0..m1 {
                acc += gh[(i, j)] * k[(1 + j, 0)];
            }
            acc
        })
        .collect();
    let b = match solve_small(&a, &y) {
        Some(b) => b,
        // Fall back to the projected amplitudes b = (W Lambda)^-1 U^T x1 if the normal
        // equations are singular (modes numerically parallel).
        None => projected_amplitudes(&g, &lambda, &v, s, |j| k[(j, 0)])?,
    };
    Ok(Core {
        s: s_kept,
        rank: r,
        lambda,
        g,
        b,
    })
}

fn projected_amplitudes(
    g: &Mat<c64>,
    lambda: &[c64],
    v: &Mat<f64>,
    s: &[f64],
    xtx1: impl Fn(usize) -> f64,
) -> Result<Vec<c64>> {
    // U^T x1 = S^-1 V^T X^T x1; W = S V^T G (since G = V S^-1 W and V^T V = I).
    let (m1, r) = (v.nrows(), s.len());
    let ux1: Vec<c64> = (0..r)
        .map(|i| {
            c64::new(
                (0..m1).map(|j| v[(j, i)] * xtx1(j)).sum::<f64>() / s[i],
                0.0,
            )
        })
        .collect();
    let wl = Mat::<c64>::from_fn(r, r, |i, j| {
        let mut acc = c64::new(0.0, 0.0);
        for k in 0..m1 {
            acc += g[(k, j)] * v[(k, i)];
        }
        acc * s[i] * lambda[j]
    });
    solve_small(&wl, &ux1)
        .ok_or_else(|| Error::invalid("DMD: amplitudes are not finite (degenerate modes)"))
}

/// Core fit through faer's thin SVD of X (rows x (m-1)).
pub(crate) fn core_from_svd(d: MatRef<'_, f64>, rank: &Rank) -> Result<Core> {
    let (n, m) = d.shape();
    if m < 2 {
        return Err(Error::invalid(format!(
            "DMD needs at least 2 snapshots, got {m}"
        )));
    }
    let m1 = m - 1;
    let x = d.subcols(0, m1);
    let xp = d.subcols(1, m1);
    let svd = x
        .thin_svd()
        .map_err(|e| Error::invalid(format!("DMD: SVD did not converge: {e:?}")))?;
    let kk = n.min(m1);
    let s_all: Vec<f64> = (0..kk).map(|i| svd.S()[i]).collect();
    let s0 = s_all[0];
    if s0.is_nan() || s0 <= 0.0 || !s0.is_finite() {
        return Err(rank0("DMD"));
    }
    let s_kept: Vec<f64> = s_all
        .iter()
        .copied()
        .take_while(|&v| v > SVD_FLOOR * s0)
        .collect();
    let r = select_rank(&s_kept, rank, n, m1);
    let s = &s_kept[..r];
    let u = svd.U().subcols(0, r);
    let v = svd.V().subcols(0, r).to_owned();
    let utxp = u.transpose() * xp; // r x (m-1)
    let at = &utxp * &v;
    let atilde = Mat::<f64>::from_fn(r, r, |i, j| at[(i, j)] / s[j]);
    let (lambda, g) = eig_part(&atilde, v.as_ref(), s)?;
    let psi = lift(xp, &g, Par::Seq);
    let x1 = Mat::<c64>::from_fn(n, 1, |i, _| c64::new(d[(i, 0)], 0.0));
    let sol = psi.qr().solve_lstsq(&x1);
    let b: Vec<c64> = (0..r).map(|i| sol[(i, 0)]).collect();
    if !b.iter().all(|z| z.re.is_finite() && z.im.is_finite()) {
        return Err(Error::invalid(
            "DMD: amplitudes are not finite (degenerate modes)",
        ));
    }
    Ok(Core {
        s: s_kept,
        rank: r,
        lambda,
        g,
        b,
    })
}

/// `X' G` as a complex n x r matrix with one real product. The columns of G of a real
/// A~ are real (real eigenvalues) or come in conjugate pairs, so only `r` real columns
/// are multiplied: the real part of a real column, the real and imaginary parts of one
/// column of each pair (its partner is the conjugate).
pub(crate) fn lift(xp: MatRef<'_, f64>, g: &Mat<c64>, par: Par) -> Mat<c64> {
    let (m1, r) = g.shape();
    #[derive(Clone, Copy)]
    enum Src {
        Real(usize),
        Cplx(usize, usize),
        Conj(usize),
    }
    let mut srcs: Vec<Src> = Vec::with_capacity(r);
    let mut cols: Vec<(usize, bool)> = Vec::new(); // (column of G, imaginary part?)
    for j in 0..r {
        if (0..m1).all(|i| g[(i, j)].im == 0.0) {
            srcs.push(Src::Real(cols.len()));
            cols.push((j, false));
            continue;
        }
        let partner = (0..j).find(|&k| {
            matches!(srcs[k], Src::Cplx(..)) && (0..m1).all(|i| g[(i, k)] == g[(i, j)].conj())
        });
        match partner {
            Some(k) => srcs.push(Src::Conj(k)),
            None => {
                srcs.push(Src::Cplx(cols.len(), cols.len() + 1));
                cols.push((j, false));
                cols.push((j, true));
            }
        }
    }
    let gg = Mat::<f64>::from_fn(m1, cols.len(), |i, c| {
        let (j, im) = cols[c];
        if im { g[(i, j)].im } else { g[(i, j)].re }
    });
    let mut p = Mat::<f64>::zeros(xp.nrows(), cols.len());
    faer::linalg::matmul::matmul(p.as_mut(), faer::Accum::Replace, xp, gg.as_ref(), 1.0, par);
    let mut out = Mat::<c64>::zeros(xp.nrows(), r);
    for j in 0..r {
        let (src, conj) = match srcs[j] {
            Src::Conj(k) => (srcs[k], true),
            s => (s, false),
        };
        for i in 0..xp.nrows() {
            let v = match src {
                Src::Real(c) => c64::new(p[(i, c)], 0.0),
                Src::Cplx(a, b) => c64::new(p[(i, a)], p[(i, b)]),
                Src::Conj(_) => unreachable!("partner is never a conjugate"),
            };
            out[(i, j)] = if conj { v.conj() } else { v };
        }
    }
    out
}

/// `D^T D` for an n x m matrix (lower triangle computed, then mirrored).
pub(crate) fn gram(d: MatRef<'_, f64>, par: Par) -> Mat<f64> {
    use faer::linalg::matmul::triangular::{BlockStructure, matmul};
    let m = d.ncols();
    let mut k = Mat::<f64>::zeros(m, m);
    matmul(
        k.as_mut(),
        BlockStructure::TriangularLower,
        faer::Accum::Replace,
        d.transpose(),
        BlockStructure::Rectangular,
        d,
        BlockStructure::Rectangular,
        1.0,
        par,
    );
    for j in 0..m {
        for i in 0..j {
            k[(i, j)] = k[(j, i)];
        }
    }
    k
}

/// A fitted DMD.
#[derive(Clone, Debug)]
pub struct DmdFit {
    /// Singular values of X above the numerical floor, descending.
    pub singular_values: Vec<f64>,
    pub rank: usize,
    /// Discrete-time eigenvalues of A~.
    pub eigenvalues: Vec<c64>,
    /// Continuous-time eigenvalues `ln(lambda) / dt`.
    pub omegas: Vec<c64>,
    /// Amplitudes (least squares of `Psi b = x1`).
    pub amplitudes: Vec<c64>,
    /// Modes `Psi`, n x r.
    pub modes: Mat<c64>,
    /// Index of the background mode (smallest `|omega|`).
    pub background: usize,
    pub dt: f64,
}

/// Background / foreground split of one frame (Grosek & Kutz 2014, eqs. 12-14): with the
/// residual `x - |background|` and `R = min(residual, 0)`, the corrected background is
/// `|background| + R` and the foreground `residual - R` (non-negative); they sum to `x`.
#[derive(Clone, Debug)]
pub struct Separation {
    pub residual: Vec<f64>,
    pub background: Vec<f64>,
    pub foreground: Vec<f64>,
}

/// Index of the eigenvalue whose `|ln(lambda)|` is smallest (the background mode).
pub(crate) fn background_index(omegas: &[c64], lambda: &[c64]) -> usize {
    let mut best = None;
    for (i, w) in omegas.iter().enumerate() {
        let a = w.norm();
        if a.is_finite() && best.is_none_or(|(_, b)| a < b) {
            best = Some((i, a));
        }
    }
    best.map(|(i, _)| i).unwrap_or_else(|| {
        // Every eigenvalue is zero: take the largest |lambda| (index 0 if all equal).
        (0..lambda.len())
            .max_by(|&a, &b| lambda[a].norm().total_cmp(&lambda[b].norm()))
            .unwrap_or(0)
    })
}

/// Exact (or compressed) DMD of `data`, an n x m matrix whose columns are snapshots.
pub fn fit(data: MatRef<'_, f64>, opts: &DmdOptions) -> Result<DmdFit> {
    let (n, m) = data.shape();
    if n == 0 {
        return Err(Error::invalid("DMD: snapshots have 0 pixels"));
    }
    if m < 2 {
        return Err(Error::invalid(format!(
            "DMD needs at least 2 snapshots, got {m}"
        )));
    }
    if !(opts.dt > 0.0 && opts.dt.is_finite()) {
        return Err(Error::invalid(format!(
            "DMD: dt must be positive, got {}",
            opts.dt
        )));
    }
    if !data.col_iter().all(|c| c.iter().all(|v| v.is_finite())) {
        return Err(Error::invalid("DMD: snapshots contain NaN or infinity"));
    }
    let par = faer::get_global_parallelism();
    let core = match &opts.compression {
        None => match opts.method {
            Method::Gram => core_from_gram(gram(data, par).as_ref(), &opts.rank, n)?,
            Method::Svd => core_from_svd(data, &opts.rank)?,
        },
        Some(c) => {
            let p = c.rows.clamp(1, n);
            let rows = sample_rows(n, p, c.seed);
            let y = Mat::<f64>::from_fn(p, m, |i, j| data[(rows[i], j)]);
            match opts.method {
                Method::Gram => core_from_gram(gram(y.as_ref(), par).as_ref(), &opts.rank, p)?,
                Method::Svd => core_from_svd(y.as_ref(), &opts.rank)?,
            }
        }
    };
    let modes = lift(data.subcols(1, m - 1), &core.g, par);
    let omegas: Vec<c64> = core.lambda.iter().map(|l| l.ln() / opts.dt).collect();
    let background = background_index(&omegas, &core.lambda);
    Ok(DmdFit {
        singular_values: core.s,
        rank: core.rank,
        eigenvalues: core.lambda,
        omegas,
        amplitudes: core.b,
        modes,
        background,
        dt: opts.dt,
    })
}

/// Convenience: stack frames (equal lengths) as columns and [`fit`].
pub fn fit_frames(frames: &[Vec<f64>], opts: &DmdOptions) -> Result<DmdFit> {
    let n = frames.first().map(|f| f.len()).unwrap_or(0);
    if let Some((i, f)) = frames.iter().enumerate().find(|(_, f)| f.len() != n) {
        return Err(Error::shape(format!("DMD snapshot {i}"), n, f.len()));
    }
    let d = Mat::<f64>::from_fn(n, frames.len(), |i, j| frames[j][i]);
    fit(d.as_ref(), opts)
}

/// `p` distinct indices of `0..n` (partial Fisher-Yates with SplitMix64), sorted.
pub fn sample_rows(n: usize, p: usize, seed: u64) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..n).collect();
    let mut state = seed;
    for i in 0..p.min(n) {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        let j = i + (z % (n - i) as u64) as usize;
        idx.swap(i, j);
    }
    idx.truncate(p.min(n));
    idx.sort_unstable();
    idx
}

impl DmdFit {
    /// Number of pixels per snapshot.
    pub fn pixels(&self) -> usize {
        self.modes.nrows()
    }

    /// `b_p e^(omega_p t)` of mode `p` at time `t` (t = 0 at the first snapshot).
    pub fn coefficient(&self, p: usize, t: f64) -> c64 {
        self.amplitudes[p] * (self.omegas[p] * t).exp()
    }

    /// `|b_p psi_p e^(omega_p t)|` of the background mode, elementwise.
    pub fn background_frame(&self, t: f64) -> Vec<f64> {
        let p = self.background;
        let c = self.coefficient(p, t);
        let c = if c.re.is_finite() && c.im.is_finite() {
            c
        } else {
            c64::new(0.0, 0.0)
        };
        (0..self.pixels())
            .map(|i| (c * self.modes[(i, p)]).norm())
            .collect()
    }

    /// The DMD reconstruction `sum_p b_p psi_p e^(omega_p t)` (real part).
    pub fn reconstruct(&self, t: f64) -> Vec<f64> {
        let cs: Vec<c64> = (0..self.rank).map(|p| self.coefficient(p, t)).collect();
        (0..self.pixels())
            .map(|i| {
                cs.iter()
                    .enumerate()
                    .map(|(p, c)| (c * self.modes[(i, p)]).re)
                    .sum()
            })
            .collect()
    }

    /// Split frame `x` at time `t` into background and foreground (see [`Separation`]).
    pub fn separate(&self, x: &[f64], t: f64) -> Result<Separation> {
        if x.len() != self.pixels() {
            return Err(Error::shape("frame to separate", self.pixels(), x.len()));
        }
        let bg = self.background_frame(t);
        let residual: Vec<f64> = x.iter().zip(&bg).map(|(a, b)| a - b).collect();
        let background = bg
            .iter()
            .zip(&residual)
            .map(|(b, r)| b + r.min(0.0))
            .collect();
        let foreground = residual.iter().map(|r| r - r.min(0.0)).collect();
        Ok(Separation {
            residual,
            background,
            foreground,
        })
    }
}
