//! im2col lowering: the receptive fields of one image become the columns of a
//! `[in_c*kh*kw, oh*ow]` row-major matrix `B`, so the convolution is one GEMM
//! `W[out_c, in_c*kh*kw] * B` with bias/activation/residual fused into its store.

use super::ConvGeom;
use rayon::prelude::*;

/// Fill row `p = (c*kh + ky)*kw + kx` of the im2col matrix, columns `j0..j0+out.len()`
/// (column `j = oy*ow + ox`), for one image `x` `[in_c, h, w]`. Out-of-image taps are 0.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn fill_row(
    g: &ConvGeom,
    x: &[f32],
    h: usize,
    w: usize,
    ow: usize,
    p: usize,
    j0: usize,
    out: &mut [f32],
) {
    let kx = p % g.kw;
    let ky = (p / g.kw) % g.kh;
    let c = p / (g.kw * g.kh);
    let plane = &x[c * h * w..(c + 1) * h * w];
    let mut j = j0;
    let end = j0 + out.len();
    let mut o = 0usize;
    while j < end {
        let oy = j / ow;
        let ox0 = j % ow;
        let run = (ow - ox0).min(end - j);
        let dst = &mut out[o..o + run];
        let iy = (oy * g.sh + ky) as isize - g.ph as isize;
        if iy < 0 || iy >= h as isize {
            dst.fill(0.0);
        } else {
            let row = &plane[iy as usize * w..(iy as usize + 1) * w];
            // ix = ox*sw + kx - pw must lie in [0, w): ox in [lo, hi).
            let off = kx as isize - g.pw as isize;
            let lo = if off >= 0 {
                0
            } else {
                ((-off) as usize).div_ceil(g.sw)
            };
            let hi = if (w as isize) <= off {
                0
            } else {
                ((w as isize - off) as usize).div_ceil(g.sw)
            };
            let (lo, hi) = (lo.clamp(ox0, ox0 + run), hi.clamp(ox0, ox0 + run));
            let (lo, hi) = (lo, hi.max(lo));
            dst[..lo - ox0].fill(0.0);
            dst[hi - ox0..].fill(0.0);
            let seg = &mut dst[lo - ox0..hi - ox0];
            if g.sw == 1 {
                let s = (lo as isize + off) as usize;
                seg.copy_from_slice(&row[s..s + seg.len()]);
            } else {
                for (i, d) in seg.iter_mut().enumerate() {
                    *d = row[(((lo + i) * g.sw) as isize + off) as usize];
                }
            }
        }
        o += run;
        j += run;
    }
}

/// Lower one image `x` `[in_c, h, w]` into `cols` `[in_c*kh*kw, oh*ow]` (rows in parallel).
pub fn im2col(g: &ConvGeom, x: &[f32], h: usize, w: usize, oh: usize, ow: usize, cols: &mut [f32]) {
    let n = oh * ow;
    let k = g.k();
    debug_assert_eq!(cols.len(), k * n);
    let work = k * n;
    if work < 1 << 15 || rayon::current_num_threads() == 1 {
        for (p, row) in cols.chunks_mut(n).enumerate() {
            fill_row(g, x, h, w, ow, p, 0, row);
        }
    } else {
        cols.par_chunks_mut(n)
            .enumerate()
            .for_each(|(p, row)| fill_row(g, x, h, w, ow, p, 0, row));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(g: &ConvGeom, x: &[f32], h: usize, w: usize, oh: usize, ow: usize) -> Vec<f32> {
        let mut v = vec![0.0; g.k() * oh * ow];
        for c in 0..g.in_c {
            for ky in 0..g.kh {
                for kx in 0..g.kw {
                    let p = (c * g.kh + ky) * g.kw + kx;
                    for oy in 0..oh {
                        for ox in 0..ow {
                            let iy = (oy * g.sh + ky) as isize - g.ph as isize;
                            let ix = (ox * g.sw + kx) as isize - g.pw as isize;
                            if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                v[p * oh * ow + oy * ow + ox] =
                                    x[(c * h + iy as usize) * w + ix as usize];
                            }
                        }
                    }
                }
            }
        }
        v
    }

    #[test]
    fn fill_row_matches_naive_for_any_split() {
        for &(k, s, p, h, w) in &[
            (3, 1, 1, 5, 7),
            (3, 2, 1, 7, 9),
            (6, 2, 2, 9, 8),
            (7, 2, 3, 11, 10),
            (1, 2, 0, 5, 5),
            (5, 3, 4, 4, 6),
            (3, 2, 0, 8, 8),
            (6, 2, 2, 7, 7),
            (2, 3, 1, 10, 11),
            (3, 1, 0, 3, 3),
            (7, 2, 3, 13, 11),
            (7, 2, 3, 5, 3),
        ] {
            let g = ConvGeom {
                in_c: 2,
                out_c: 1,
                kh: k,
                kw: k,
                sh: s,
                sw: s,
                ph: p,
                pw: p,
            };
            let (oh, ow) = g.out_hw(h, w).unwrap();
            let x: Vec<f32> = (0..2 * h * w).map(|i| i as f32 + 1.0).collect();
            let want = naive(&g, &x, h, w, oh, ow);
            let mut got = vec![f32::NAN; want.len()];
            im2col(&g, &x, h, w, oh, ow, &mut got);
            assert_eq!(got, want, "k{k} s{s} p{p} {h}x{w}");
            // Arbitrary column windows, as an implicit-B GEMM asks for them, from the image
            // and from its phase planes.
            let n = oh * ow;
            let (hq, wq) = (h.div_ceil(s), w.div_ceil(s));
            let mut phases = vec![f32::NAN; 2 * s * s * hq * wq];
            split_phases(&g, &x, h, w, &mut phases);
            let view = PhaseView {
                data: &phases,
                hq,
                wq,
            };
            for pr in 0..g.k() {
                // Every start column with short windows (a GEMM panel may end anywhere).
                let mut wins = vec![(0, n), (1, n - 1), (n / 3, n / 2), (n - 1, 1)];
                for j0 in 0..n {
                    wins.push((j0, 1));
                    wins.push((j0, 3.min(n - j0)));
                }
                for (j0, len) in wins {
                    let mut row = vec![f32::NAN; len];
                    fill_row(&g, &x, h, w, ow, pr, j0, &mut row);
                    assert_eq!(row[..], want[pr * n + j0..pr * n + j0 + len]);
                    let mut row = vec![f32::NAN; len];
                    fill_row_phased(&g, &view, ow, pr, j0, &mut row);
                    assert_eq!(
                        row[..],
                        want[pr * n + j0..pr * n + j0 + len],
                        "phased p{pr} j0 {j0}"
                    );
                }
            }
        }
    }
}

/// The input of one image split into `sh x sw` phase planes, so that strided taps become
/// contiguous runs: `q[c][py][px][qy][qx] = x[c][qy*sh + py][qx*sw + px]` (zero past the
/// image). For stride 1 it is the image itself.
#[derive(Clone, Copy, Debug)]
pub struct PhaseView<'a> {
    pub data: &'a [f32],
    /// Rows and columns of each phase plane: `ceil(h / sh)`, `ceil(w / sw)`.
    pub hq: usize,
    pub wq: usize,
}

/// Split one image `x` `[in_c, h, w]` into phase planes (`out` has
/// `in_c * sh * sw * ceil(h/sh) * ceil(w/sw)` elements). Channels run in parallel.
pub fn split_phases(g: &ConvGeom, x: &[f32], h: usize, w: usize, out: &mut [f32]) {
    let (hq, wq) = (h.div_ceil(g.sh), w.div_ceil(g.sw));
    let per_c = g.sh * g.sw * hq * wq;
    let one = |c: usize, oc: &mut [f32]| {
        split_channel(&x[c * h * w..(c + 1) * h * w], h, w, g.sh, g.sw, hq, wq, oc)
    };
    if x.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
        out.par_chunks_mut(per_c)
            .enumerate()
            .for_each(|(c, oc)| one(c, oc));
    } else {
        out.chunks_mut(per_c)
            .enumerate()
            .for_each(|(c, oc)| one(c, oc));
    }
}

super::multiversion! {
    fn split_channel => split_channel_body(
        plane: &[f32], h: usize, w: usize, sh: usize, sw: usize, hq: usize, wq: usize,
        oc: &mut [f32],
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn split_channel_body(
    plane: &[f32],
    h: usize,
    w: usize,
    sh: usize,
    sw: usize,
    hq: usize,
    wq: usize,
    oc: &mut [f32],
) {
    let pq = hq * wq;
    for py in 0..sh {
        for qy in 0..hq {
            let iy = qy * sh + py;
            if iy >= h {
                for px in 0..sw {
                    let o = (py * sw + px) * pq + qy * wq;
                    oc[o..o + wq].fill(0.0);
                }
                continue;
            }
            let src = &plane[iy * w..(iy + 1) * w];
            let full = w / sw;
            if sw == 2 {
                let o0 = py * 2 * pq + qy * wq;
                let o1 = o0 + pq;
                let (a, b) = oc.split_at_mut(o1);
                let (d0, d1) = (&mut a[o0..o0 + full], &mut b[..full]);
                super::split_pairs(src, d0, d1);
            } else {
                for px in 0..sw {
                    let o = (py * sw + px) * pq + qy * wq;
                    for (d, ch) in oc[o..o + full].iter_mut().zip(src.chunks_exact(sw)) {
                        *d = ch[px];
                    }
                }
            }
            // The tail: the last partial group of columns, then zeros.
            for px in 0..sw {
                let o = (py * sw + px) * pq + qy * wq;
                for qx in full..wq {
                    let ix = qx * sw + px;
                    oc[o + qx] = if ix < w { src[ix] } else { 0.0 };
                }
            }
        }
    }
}

/// One row of the implicit im2col matrix, precomputed per layer: the phase plane it reads
/// (`(c*sh + py)*sw + px`) and the tap's offset in phase-plane rows and columns.
#[derive(Clone, Copy, Debug)]
pub struct Tap {
    pub plane: u32,
    pub dy: i32,
    pub dx: i32,
}

/// The tap table of a layer: entry `p = (c*kh + ky)*kw + kx`.
pub fn taps(g: &ConvGeom) -> Vec<Tap> {
    let mut t = Vec::with_capacity(g.k());
    for p in 0..g.k() {
        let kx = p % g.kw;
        let ky = (p / g.kw) % g.kh;
        let c = p / (g.kw * g.kh);
        let a = ky as isize - g.ph as isize;
        let b = kx as isize - g.pw as isize;
        let (sh, sw) = (g.sh as isize, g.sw as isize);
        let (py, dy) = (a.rem_euclid(sh) as usize, a.div_euclid(sh));
        let (px, dx) = (b.rem_euclid(sw) as usize, b.div_euclid(sw));
        t.push(Tap {
            plane: ((c * g.sh + py) * g.sw + px) as u32,
            dy: dy as i32,
            dx: dx as i32,
        });
    }
    t
}

/// Row `p` of the im2col matrix, columns `j0..j0+out.len()`, from the phase planes using
/// the layer's precomputed [`Tap`].
#[inline]
pub fn fill_row_tap(tap: Tap, xs: &PhaseView, ow: usize, j0: usize, out: &mut [f32]) {
    let (hq, wq) = (xs.hq, xs.wq);
    let pl = tap.plane as usize * hq * wq;
    let plane = &xs.data[pl..pl + hq * wq];
    let (dy, dx) = (tap.dy as isize, tap.dx as isize);
    let lo = (-dx).max(0) as usize;
    let hi = (wq as isize - dx).clamp(0, ow as isize) as usize;
    let mut oy = j0 / ow;
    let mut ox0 = j0 - oy * ow;
    let mut o = 0usize;
    let n = out.len();
    while o < n {
        let run = (ow - ox0).min(n - o);
        let dst = &mut out[o..o + run];
        let qy = oy as isize + dy;
        if qy < 0 || qy >= hq as isize {
            dst.fill(0.0);
        } else {
            let row = &plane[qy as usize * wq..(qy as usize + 1) * wq];
            let a = lo.clamp(ox0, ox0 + run);
            let b = hi.clamp(a, ox0 + run);
            dst[..a - ox0].fill(0.0);
            dst[b - ox0..].fill(0.0);
            if b > a {
                let s = (a as isize + dx) as usize;
                super::copy_short(&mut dst[a - ox0..b - ox0], &row[s..s + (b - a)]);
            }
        }
        o += run;
        oy += 1;
        ox0 = 0;
    }
}

/// Row `p = (c*kh + ky)*kw + kx` of the im2col matrix, columns `j0..j0+out.len()`, read from
/// the phase planes: tap `(ky, kx)` of output `(oy, ox)` is phase
/// `((ky-ph) mod sh, (kx-pw) mod sw)` at `(oy + floor((ky-ph)/sh), ox + floor((kx-pw)/sw))`,
/// so every run is a contiguous copy with zeros at the borders.
#[inline]
pub fn fill_row_phased(
    g: &ConvGeom,
    xs: &PhaseView,
    ow: usize,
    p: usize,
    j0: usize,
    out: &mut [f32],
) {
    let kx = p % g.kw;
    let ky = (p / g.kw) % g.kh;
    let c = p / (g.kw * g.kh);
    let a = ky as isize - g.ph as isize;
    let b = kx as isize - g.pw as isize;
    let (sh, sw) = (g.sh as isize, g.sw as isize);
    let (py, dy) = (a.rem_euclid(sh) as usize, a.div_euclid(sh));
    let (px, dx) = (b.rem_euclid(sw) as usize, b.div_euclid(sw));
    let (hq, wq) = (xs.hq, xs.wq);
    let pl = ((c * g.sh + py) * g.sw + px) * hq * wq;
    let plane = &xs.data[pl..pl + hq * wq];
    // Columns ox with 0 <= ox + dx < wq.
    let lo = (-dx).max(0) as usize;
    let hi = (wq as isize - dx).clamp(0, ow as isize) as usize;
    let mut j = j0;
    let end = j0 + out.len();
    let mut o = 0usize;
    while j < end {
        let oy = j / ow;
        let ox0 = j % ow;
        let run = (ow - ox0).min(end - j);
        let dst = &mut out[o..o + run];
        let qy = oy as isize + dy;
        if qy < 0 || qy >= hq as isize {
            dst.fill(0.0);
        } else {
            let row = &plane[qy as usize * wq..(qy as usize + 1) * wq];
            let a = lo.clamp(ox0, ox0 + run);
            let b = hi.clamp(a, ox0 + run);
            dst[..a - ox0].fill(0.0);
            dst[b - ox0..].fill(0.0);
            if b > a {
                let s = (a as isize + dx) as usize;
                dst[a - ox0..b - ox0].copy_from_slice(&row[s..s + (b - a)]);
            }
        }
        o += run;
        j += run;
    }
}

/// The im2col matrix of one image as an implicit GEMM operand: rows are produced on the fly
/// while the GEMM packs B, so the `[in_c*kh*kw, oh*ow]` matrix is never materialised.
pub struct Im2colSource<'a> {
    pub g: &'a ConvGeom,
    /// The layer's [`taps`].
    pub taps: &'a [Tap],
    pub xs: PhaseView<'a>,
    pub oh: usize,
    pub ow: usize,
}

impl crate::nn::kernels::BSource for Im2colSource<'_> {
    fn rows(&self) -> usize {
        self.g.k()
    }
    fn cols(&self) -> usize {
        self.oh * self.ow
    }
    fn fill_row(&self, p: usize, j0: usize, out: &mut [f32]) {
        fill_row_tap(self.taps[p], &self.xs, self.ow, j0, out)
    }
}
