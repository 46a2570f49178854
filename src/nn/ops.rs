//! Functional ops without weights (NCHW): pooling, upsampling, concat, add, activations,
//! softmax. Each checks its shapes, resizes `out` (reusing its allocation) and runs per
//! plane in parallel (rayon) when the tensor is large enough to pay for it.

use super::kernels::Act;
use super::tensor::Tensor;
use crate::{Error, Result};
use rayon::prelude::*;

/// Below this many output elements the ops stay on the calling thread.
const PAR_MIN: usize = 1 << 14;

fn par_planes(out: &mut [f32], plane: usize, f: impl Fn(usize, &mut [f32]) + Sync + Send) {
    if plane == 0 {
        return;
    }
    if out.len() >= PAR_MIN && rayon::current_num_threads() > 1 {
        out.par_chunks_mut(plane)
            .enumerate()
            .for_each(|(i, p)| f(i, p));
    } else {
        out.chunks_mut(plane).enumerate().for_each(|(i, p)| f(i, p));
    }
}

/// Max pooling with a square `k x k` window, `stride`, `pad` (padding counts as -inf, floor
/// mode; torch's `F.max_pool2d` defaults). Requires `pad <= k / 2` like torch.
pub fn max_pool2d(x: &Tensor, out: &mut Tensor, k: usize, stride: usize, pad: usize) -> Result<()> {
    let (n, c, h, w) = x.dims4()?;
    if k == 0 || stride == 0 {
        return Err(Error::invalid(format!(
            "max_pool2d: kernel {k} and stride {stride} must be positive"
        )));
    }
    if pad > k / 2 {
        return Err(Error::invalid(format!(
            "max_pool2d: pad {pad} must be at most half the kernel {k}"
        )));
    }
    if h + 2 * pad < k || w + 2 * pad < k || h == 0 || w == 0 {
        return Err(Error::shape(
            format!("max_pool2d input (k {k}, pad {pad})"),
            format!("padded spatial size >= {k}"),
            x.shape(),
        ));
    }
    let oh = (h + 2 * pad - k) / stride + 1;
    let ow = (w + 2 * pad - k) / stride + 1;
    out.resize(&[n, c, oh, ow]);
    max_pool_planes(x.data(), out.data_mut(), n * c, h, w, k, stride, pad);
    Ok(())
}

/// [`max_pool2d`] on plain slices: `planes` planes `src` `[planes, h, w]` into `dst`
/// `[planes, oh, ow]` (for models that keep activations in their own buffers). The
/// geometry must be valid (as [`max_pool2d`] checks): positive `k`, `stride`, `pad <= k/2`,
/// padded sides at least `k`.
///
/// # Panics
/// If the geometry is invalid or a slice is too short (a programming error).
#[allow(clippy::too_many_arguments)]
pub fn max_pool_planes(
    src: &[f32],
    dst: &mut [f32],
    planes: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    pad: usize,
) {
    assert!(
        k > 0
            && stride > 0
            && pad <= k / 2
            && h > 0
            && w > 0
            && h + 2 * pad >= k
            && w + 2 * pad >= k,
        "max_pool_planes: invalid geometry"
    );
    let oh = (h + 2 * pad - k) / stride + 1;
    let ow = (w + 2 * pad - k) / stride + 1;
    let (src, dst) = (&src[..planes * h * w], &mut dst[..planes * oh * ow]);
    let g = PoolGeom {
        h,
        w,
        k,
        stride,
        pad,
        oh,
        ow,
    };
    let q = ((ow - 1) * stride + k)
        .div_ceil(stride)
        .max(w.div_ceil(stride) + pad + 1);
    let scratch = 2 * stride * q;
    let threads = rayon::current_num_threads();
    if dst.len() >= PAR_MIN && threads > 1 && h * w >= 1 << 12 && oh >= 2 * threads {
        // Large planes: bands of output rows across all planes, one per task, as the
        // convolution before wrote them (ResNet-18's stem pool: 0.16 -> 0.14 ms, 2 threads;
        // YOLOv5's 20x20 SPPF pools stay split by plane, 0.25 vs 0.26 ms).
        let bands = 2 * threads;
        let out = crate::nn::SendPtr(dst.as_mut_ptr());
        (0..bands).into_par_iter().for_each(|bi| {
            let (y0, y1) = (oh * bi / bands, oh * (bi + 1) / bands);
            crate::nn::layers::with_small_scratch(scratch, |tmp| {
                for (pl, ip) in src.chunks_exact(h * w).enumerate() {
                    // SAFETY: band `bi` writes rows y0..y1 of each plane, disjoint from
                    // every other band; `dst` holds planes * oh * ow floats.
                    let op = unsafe {
                        std::slice::from_raw_parts_mut(
                            out.ptr().add((pl * oh + y0) * ow),
                            (y1 - y0) * ow,
                        )
                    };
                    max_pool_plane(ip, &g, tmp, op, y0);
                }
            })
        });
        return;
    }
    // A few planes per task: one small plane is too little work for a task of its own.
    let per = planes.div_ceil(4 * threads).max(1);
    // "Same" stride-1 pools (YOLOv5's SPPF) on small planes go over each plane as one
    // flat array: rows as short as 15 or 20 floats leave most of a row pass to scalar
    // remainders (SPPF at 640x480, 20x15 planes: 0.50 ms for its three pools against
    // 0.25 on 20x20 at 640x640).
    let flat = stride == 1 && k % 2 == 1 && pad == k / 2;
    let scratch = if flat { h * w } else { scratch };
    let run = |(d, s): (&mut [f32], &[f32])| {
        crate::nn::layers::with_small_scratch(scratch, |tmp| {
            for (op, ip) in d.chunks_exact_mut(oh * ow).zip(s.chunks_exact(h * w)) {
                if flat {
                    max_pool_plane_same(ip, h, w, k, tmp, op);
                } else {
                    max_pool_plane(ip, &g, tmp, op, 0);
                }
            }
        })
    };
    if dst.len() >= PAR_MIN && threads > 1 {
        dst.par_chunks_mut(per * oh * ow)
            .zip(src.par_chunks(per * h * w))
            .for_each(run);
    } else {
        run((dst, src));
    }
}

#[derive(Clone, Copy)]
struct PoolGeom {
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    pad: usize,
    oh: usize,
    ow: usize,
}

/// The max that propagates NaN, as torch's.
#[inline(always)]
fn nan_max(m: f32, v: f32) -> f32 {
    if v > m || v.is_nan() { v } else { m }
}

/// `dst[o] = max(srcs[0][o], srcs[1][o], ...)` (NaN propagating) in one pass: each output
/// is computed in registers and stored once (a `dst = max(dst, src)` pass per source
/// compiles to masked stores that stall on the next pass's loads).
#[inline(always)]
fn max_of(dst: &mut [f32], srcs: &[&[f32]]) {
    let n = dst.len();
    match *srcs {
        [a] => dst.copy_from_slice(&a[..n]),
        [a, b] => {
            for ((d, &x), &y) in dst.iter_mut().zip(&a[..n]).zip(&b[..n]) {
                *d = nan_max(x, y);
            }
        }
        [a, b, c] => {
            for (((d, &x), &y), &z) in dst.iter_mut().zip(&a[..n]).zip(&b[..n]).zip(&c[..n]) {
                *d = nan_max(nan_max(x, y), z);
            }
        }
        [a, b, c, e] => {
            for (i, d) in dst.iter_mut().enumerate() {
                *d = nan_max(nan_max(a[i], b[i]), nan_max(c[i], e[i]));
            }
        }
        [a, b, c, e, f] => {
            let (a, b, c, e, f) = (&a[..n], &b[..n], &c[..n], &e[..n], &f[..n]);
            for (i, d) in dst.iter_mut().enumerate() {
                *d = nan_max(nan_max(nan_max(a[i], b[i]), nan_max(c[i], e[i])), f[i]);
            }
        }
        _ => {
            dst.copy_from_slice(&srcs[0][..n]);
            for s in &srcs[1..] {
                for (d, &v) in dst.iter_mut().zip(&s[..n]) {
                    *d = nan_max(*d, v);
                }
            }
        }
    }
}

super::conv::multiversion! {
    /// One plane of a stride-1 pool with odd `k` and padding `k / 2` (output `h x w`),
    /// separably over the plane as one flat array: the column pass for all interior rows
    /// at once (`k` copies of the plane shifted by whole rows), then the row pass over the
    /// whole plane (shifted by single floats) with the `k / 2` columns at each row end
    /// redone afterwards, where the flat pass read across a row boundary. `tmp`: `h * w`.
    fn max_pool_plane_same => max_pool_plane_same_body(
        ip: &[f32], h: usize, w: usize, k: usize, tmp: &mut [f32], op: &mut [f32],
    )
}

#[inline(always)]
fn max_pool_plane_same_body(
    ip: &[f32],
    h: usize,
    w: usize,
    k: usize,
    tmp: &mut [f32],
    op: &mut [f32],
) {
    let r = k / 2;
    let n = h * w;
    let (ip, vb, op) = (&ip[..n], &mut tmp[..n], &mut op[..n]);
    // Column pass: rows r .. h - r see all k rows of their window.
    let max_rows = |dst: &mut [f32], first: usize, rows: usize, len: usize| {
        let mut srcs: [&[f32]; 5] = [&[]; 5];
        let taps = rows.min(5);
        for (d, sl) in srcs.iter_mut().enumerate().take(taps) {
            *sl = &ip[(first + d) * w..(first + d) * w + len];
        }
        max_of(dst, &srcs[..taps]);
        for d in taps..rows {
            let src = &ip[(first + d) * w..(first + d) * w + len];
            for (o, &v) in dst.iter_mut().zip(src) {
                *o = nan_max(*o, v);
            }
        }
    };
    if h > 2 * r {
        max_rows(&mut vb[r * w..(h - r) * w], 0, k, (h - 2 * r) * w);
    }
    for y in (0..h).filter(|&y| y < r || y + r >= h) {
        let y0 = y.saturating_sub(r);
        let y1 = (y + r + 1).min(h);
        max_rows(&mut vb[y * w..(y + 1) * w], y0, y1 - y0, w);
    }
    // Row pass, flat: right for every column at least r from both row ends.
    if n > 2 * r {
        let len = n - 2 * r;
        let mut srcs: [&[f32]; 5] = [&[]; 5];
        let taps = k.min(5);
        for (d, sl) in srcs.iter_mut().enumerate().take(taps) {
            *sl = &vb[d..d + len];
        }
        max_of(&mut op[r..n - r], &srcs[..taps]);
        for d in taps..k {
            for (o, &v) in op[r..n - r].iter_mut().zip(&vb[d..d + len]) {
                *o = nan_max(*o, v);
            }
        }
    }
    // The row ends, where the flat pass crossed into the neighbouring rows.
    for y in 0..h {
        let row = &vb[y * w..(y + 1) * w];
        for x in (0..w).filter(|&x| x < r || x + r >= w) {
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let mut m = row[x0];
            for &v in &row[x0 + 1..x1] {
                m = nan_max(m, v);
            }
            op[y * w + x] = m;
        }
    }
}

super::conv::multiversion! {
    /// One plane, separably: per output row from `oy0` (`op` holds whole rows) the column
    /// pass, then the row pass (`tmp`: two padded rows).
    fn max_pool_plane => max_pool_plane_body(
        ip: &[f32], g: &PoolGeom, tmp: &mut [f32], op: &mut [f32], oy0: usize,
    )
}

#[inline(always)]
fn max_pool_plane_body(ip: &[f32], g: &PoolGeom, tmp: &mut [f32], op: &mut [f32], oy0: usize) {
    let PoolGeom {
        h,
        w,
        k,
        stride: s,
        pad: p,
        oh,
        ow,
    } = *g;
    // Per output row: the column pass first, straight from the input rows (clipped to the
    // image: no vertical padding needed), into a -inf padded row; that row split by stride
    // phase so that tap kx of every output is the contiguous run `phase[kx % s][kx / s ..]`,
    // then the row pass. One padded row per output row, not per input row.
    let q = ((ow - 1) * s + k).div_ceil(s).max(w.div_ceil(s) + p + 1);
    let (padded, rest) = tmp.split_at_mut(s * q);
    let phases = &mut rest[..s * q];
    padded.fill(f32::NEG_INFINITY);
    debug_assert!(op.len().is_multiple_of(ow) && oy0 + op.len() / ow <= oh);
    for oy in oy0..oy0 + op.len() / ow {
        let y0 = (oy * s) as isize - p as isize;
        let (ys, ye) = (y0.max(0) as usize, ((y0 + k as isize) as usize).min(h));
        {
            let mut srcs: [&[f32]; 5] = [&[]; 5];
            let rows = (ye - ys).min(5);
            for (r, sl) in srcs.iter_mut().enumerate().take(rows) {
                *sl = &ip[(ys + r) * w..(ys + r + 1) * w];
            }
            let row = &mut padded[p..p + w];
            max_of(row, &srcs[..rows]);
            for yy in ys + rows..ye {
                for (o, &v) in row.iter_mut().zip(&ip[yy * w..(yy + 1) * w]) {
                    *o = nan_max(*o, v);
                }
            }
        }
        let phases: &[f32] = if s == 1 {
            &padded[..q]
        } else if s == 2 {
            let (e, o) = phases.split_at_mut(q);
            crate::nn::conv::split_pairs(padded, e, o);
            phases
        } else {
            for j in 0..s {
                for (qq, d) in phases[j * q..(j + 1) * q].iter_mut().enumerate() {
                    *d = padded[qq * s + j];
                }
            }
            phases
        };
        let out = &mut op[(oy - oy0) * ow..(oy - oy0 + 1) * ow];
        let mut srcs: [&[f32]; 5] = [&[]; 5];
        let taps = k.min(5);
        for (kx, sl) in srcs.iter_mut().enumerate().take(taps) {
            *sl = &phases[(kx % s) * q + kx / s..(kx % s) * q + kx / s + ow];
        }
        max_of(out, &srcs[..taps]);
        for kx in taps..k {
            let src = &phases[(kx % s) * q + kx / s..(kx % s) * q + kx / s + ow];
            for (d, &v) in out.iter_mut().zip(src) {
                *d = nan_max(*d, v);
            }
        }
    }
}

/// `[N, C, H, W] -> [N, C, 1, 1]`: the mean of each plane.
pub fn adaptive_avg_pool_1x1(x: &Tensor, out: &mut Tensor) -> Result<()> {
    let (n, c, h, w) = x.dims4()?;
    let hw = h * w;
    if hw == 0 {
        return Err(Error::shape(
            "adaptive_avg_pool_1x1 input",
            "H, W >= 1",
            x.shape(),
        ));
    }
    out.resize(&[n, c, 1, 1]);
    let xd = x.data();
    let od = out.data_mut();
    let mean = |p: &[f32]| -> f32 {
        let mut acc = [0.0f32; 8];
        let mut it = p.chunks_exact(8);
        for ch in &mut it {
            for l in 0..8 {
                acc[l] += ch[l];
            }
        }
        let s: f32 = acc.iter().sum::<f32>() + it.remainder().iter().sum::<f32>();
        s / hw as f32
    };
    if xd.len() >= PAR_MIN && rayon::current_num_threads() > 1 {
        od.par_iter_mut()
            .zip(xd.par_chunks(hw))
            .for_each(|(o, p)| *o = mean(p));
    } else {
        for (o, p) in od.iter_mut().zip(xd.chunks(hw)) {
            *o = mean(p);
        }
    }
    Ok(())
}

/// Nearest-neighbour 2x upsample: `[N, C, H, W] -> [N, C, 2H, 2W]`.
pub fn upsample_nearest2x(x: &Tensor, out: &mut Tensor) -> Result<()> {
    let (n, c, h, w) = x.dims4()?;
    out.resize(&[n, c, 2 * h, 2 * w]);
    let xd = x.data();
    par_planes(out.data_mut(), 4 * h * w, |pi, op| {
        let ip = &xd[pi * h * w..(pi + 1) * h * w];
        for y in 0..h {
            let src = &ip[y * w..(y + 1) * w];
            let (r0, r1) = op[2 * y * 2 * w..(2 * y + 2) * 2 * w].split_at_mut(2 * w);
            for (d, &v) in r0.chunks_exact_mut(2).zip(src) {
                d[0] = v;
                d[1] = v;
            }
            r1.copy_from_slice(r0);
        }
    });
    Ok(())
}

/// Concatenate along C: every input `[N, C_i, H, W]` with the same N, H, W.
pub fn concat_channels(inputs: &[&Tensor], out: &mut Tensor) -> Result<()> {
    let first = inputs
        .first()
        .ok_or_else(|| Error::invalid("concat_channels: no inputs"))?;
    let (n, _, h, w) = first.dims4()?;
    let mut ctot = 0;
    for t in inputs {
        let (tn, tc, th, tw) = t.dims4()?;
        if (tn, th, tw) != (n, h, w) {
            return Err(Error::shape(
                "concat_channels input (N, H, W)",
                (n, h, w),
                (tn, th, tw),
            ));
        }
        ctot += tc;
    }
    out.resize(&[n, ctot, h, w]);
    let hw = h * w;
    let od = out.data_mut();
    for b in 0..n {
        let mut off = b * ctot * hw;
        for t in inputs {
            let sz = t.shape()[1] * hw;
            od[off..off + sz].copy_from_slice(&t.data()[b * sz..(b + 1) * sz]);
            off += sz;
        }
    }
    Ok(())
}

/// Elementwise `out = a + b` (same shape).
pub fn add(a: &Tensor, b: &Tensor, out: &mut Tensor) -> Result<()> {
    if a.shape() != b.shape() {
        return Err(Error::shape("add operands", a.shape(), b.shape()));
    }
    out.resize(a.shape());
    let (ad, bd) = (a.data(), b.data());
    let od = out.data_mut();
    const CH: usize = 1 << 13;
    if od.len() >= PAR_MIN && rayon::current_num_threads() > 1 {
        od.par_chunks_mut(CH)
            .zip(ad.par_chunks(CH).zip(bd.par_chunks(CH)))
            .for_each(|(o, (x, y))| {
                for i in 0..o.len() {
                    o[i] = x[i] + y[i];
                }
            });
    } else {
        for i in 0..od.len() {
            od[i] = ad[i] + bd[i];
        }
    }
    Ok(())
}

/// Apply `act` to every element in place.
pub fn act_inplace(t: &mut Tensor, act: Act) {
    if act == Act::None {
        return;
    }
    let d = t.data_mut();
    const CH: usize = 1 << 12;
    if d.len() >= PAR_MIN && rayon::current_num_threads() > 1 {
        d.par_chunks_mut(CH)
            .for_each(|c| c.iter_mut().for_each(|v| *v = act.apply(*v)));
    } else {
        d.iter_mut().for_each(|v| *v = act.apply(*v));
    }
}

/// Numerically stable softmax of a vector (max subtracted first).
pub fn softmax(x: &[f32]) -> Vec<f32> {
    if x.is_empty() {
        return Vec::new();
    }
    let m = x.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
    let mut e: Vec<f32> = x.iter().map(|&v| (v - m).exp()).collect();
    let s: f32 = e.iter().sum();
    e.iter_mut().for_each(|v| *v /= s);
    e
}

/// Logistic sigmoid `1 / (1 + e^-x)`.
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::rng::SplitMix64;

    fn rand(shape: &[usize], seed: u64) -> Tensor {
        let n = shape.iter().product();
        Tensor::from_vec(shape, SplitMix64::new(seed).fill(n, -2.0, 2.0)).unwrap()
    }

    /// Exact (max is exact): compared with a naive window scan.
    #[test]
    fn max_pool_matches_naive() {
        for &(k, s, p, h, w) in &[
            (3, 2, 1, 9, 8),
            (5, 1, 2, 6, 7),
            (2, 2, 0, 7, 5),
            (3, 1, 1, 1, 1),
        ] {
            let x = rand(&[2, 3, h, w], 5);
            let mut out = Tensor::new();
            max_pool2d(&x, &mut out, k, s, p).unwrap();
            let (_, _, oh, ow) = out.dims4().unwrap();
            assert_eq!((oh, ow), ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1));
            for pl in 0..6 {
                for oy in 0..oh {
                    for ox in 0..ow {
                        let mut m = f32::NEG_INFINITY;
                        for ky in 0..k {
                            for kx in 0..k {
                                let iy = (oy * s + ky) as isize - p as isize;
                                let ix = (ox * s + kx) as isize - p as isize;
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    m = m.max(x.data()[pl * h * w + iy as usize * w + ix as usize]);
                                }
                            }
                        }
                        assert_eq!(out.data()[pl * oh * ow + oy * ow + ox], m);
                    }
                }
            }
        }
        assert!(max_pool2d(&rand(&[1, 1, 4, 4], 1), &mut Tensor::new(), 3, 1, 2).is_err());
    }

    /// Exact for upsample/concat/add; avg pool within 1e-6 relative.
    #[test]
    fn pool_upsample_concat_add() {
        let x = rand(&[2, 3, 5, 7], 9);
        let mut o = Tensor::new();
        adaptive_avg_pool_1x1(&x, &mut o).unwrap();
        assert_eq!(o.shape(), &[2, 3, 1, 1]);
        for p in 0..6 {
            let m: f64 = x.data()[p * 35..(p + 1) * 35]
                .iter()
                .map(|&v| v as f64)
                .sum::<f64>()
                / 35.0;
            assert!((o.data()[p] as f64 - m).abs() <= 1e-6 * 2.0);
        }
        upsample_nearest2x(&x, &mut o).unwrap();
        assert_eq!(o.shape(), &[2, 3, 10, 14]);
        for p in 0..6 {
            for y in 0..10 {
                for xx in 0..14 {
                    assert_eq!(
                        o.data()[p * 140 + y * 14 + xx],
                        x.data()[p * 35 + (y / 2) * 7 + xx / 2]
                    );
                }
            }
        }
        let y = rand(&[2, 2, 5, 7], 10);
        concat_channels(&[&x, &y], &mut o).unwrap();
        assert_eq!(o.shape(), &[2, 5, 5, 7]);
        assert_eq!(&o.data()[..105], &x.data()[..105]);
        assert_eq!(&o.data()[105..175], &y.data()[..70]);
        assert_eq!(&o.data()[175..280], &x.data()[105..]);
        assert!(concat_channels(&[&x, &rand(&[2, 2, 5, 6], 1)], &mut o).is_err());
        add(&x, &x, &mut o).unwrap();
        assert!(o.data().iter().zip(x.data()).all(|(a, b)| *a == 2.0 * b));
        assert!(add(&x, &y, &mut o).is_err());
    }

    #[test]
    fn softmax_and_acts() {
        let s = softmax(&[1.0, 2.0, 3.0, 1000.0]);
        assert!((s.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((s[3] - 1.0).abs() < 1e-6);
        assert!((sigmoid(0.0) - 0.5).abs() < 1e-7);
        let mut t = Tensor::from_vec(&[4], vec![-2.0, -0.5, 0.0, 3.0]).unwrap();
        act_inplace(&mut t, Act::LeakyRelu(0.1));
        assert_eq!(t.data(), &[-0.2, -0.05, 0.0, 3.0]);
    }
}
#[cfg(test)]
mod pool_tests {
    use super::*;

    fn naive(x: &[f32], h: usize, w: usize, k: usize, s: usize, p: usize) -> Vec<f32> {
        let oh = (h + 2 * p - k) / s + 1;
        let ow = (w + 2 * p - k) / s + 1;
        let mut out = vec![0.0; oh * ow];
        for oy in 0..oh {
            for ox in 0..ow {
                let mut m = f32::NEG_INFINITY;
                let mut nan = false;
                for ky in 0..k {
                    for kx in 0..k {
                        let (iy, ix) = (
                            (oy * s + ky) as isize - p as isize,
                            (ox * s + kx) as isize - p as isize,
                        );
                        if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                            let v = x[iy as usize * w + ix as usize];
                            nan |= v.is_nan();
                            m = m.max(v);
                        }
                    }
                }
                out[oy * ow + ox] = if nan { f32::NAN } else { m };
            }
        }
        out
    }

    /// Large planes take the row-band split (each task all planes' rows y0..y1), on 2 and 3
    /// threads; the result must equal the naive scan there too (NaN included).
    #[test]
    fn max_pool_row_bands_match_naive() {
        for threads in [2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            for &(k, s, p, h, w) in &[(3, 2, 1, 113, 80), (5, 1, 2, 70, 61)] {
                let mut v = crate::nn::rng::SplitMix64::new(9).fill(8 * h * w, -1.0, 1.0);
                v[3 * h * w + 17] = f32::NAN;
                let x = Tensor::from_vec(&[1, 8, h, w], v.clone()).unwrap();
                let mut y = Tensor::new();
                pool.install(|| max_pool2d(&x, &mut y, k, s, p).unwrap());
                let (_, _, oh, _) = y.dims4().unwrap();
                assert!(
                    y.data().len() >= PAR_MIN && h * w >= 1 << 12 && oh >= 2 * threads,
                    "case takes the band path"
                );
                for c in 0..8 {
                    let want = naive(&v[c * h * w..(c + 1) * h * w], h, w, k, s, p);
                    let got = &y.data()[c * want.len()..(c + 1) * want.len()];
                    for (i, (g, w_)) in got.iter().zip(&want).enumerate() {
                        assert!(
                            g == w_ || (g.is_nan() && w_.is_nan()),
                            "{threads} threads, k{k} s{s}: plane {c} [{i}] {g} vs {w_}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn max_pool_matches_naive_on_every_geometry() {
        let mut seed = 1u64;
        for &(h, w) in &[(1, 1), (2, 3), (5, 4), (7, 9), (13, 6), (20, 33), (20, 15)] {
            for k in 1..=7 {
                for s in 1..=3 {
                    for p in 0..=k / 2 {
                        if h + 2 * p < k || w + 2 * p < k {
                            continue;
                        }
                        seed += 1;
                        let mut r = crate::nn::rng::SplitMix64::new(seed);
                        let mut v = r.fill(2 * h * w, -1.0, 1.0);
                        if seed.is_multiple_of(3) {
                            v[(seed as usize * 7) % (2 * h * w)] = f32::NAN;
                        }
                        let x = Tensor::from_vec(&[1, 2, h, w], v.clone()).unwrap();
                        let mut y = Tensor::new();
                        max_pool2d(&x, &mut y, k, s, p).unwrap();
                        for c in 0..2 {
                            let want = naive(&v[c * h * w..(c + 1) * h * w], h, w, k, s, p);
                            let n = want.len();
                            let got = &y.data()[c * n..(c + 1) * n];
                            for (g, w_) in got.iter().zip(&want) {
                                assert!(
                                    g == w_ || (g.is_nan() && w_.is_nan()),
                                    "{h}x{w} k{k} s{s} p{p}: {g} vs {w_}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}
