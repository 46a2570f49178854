//! Depthwise convolution (groups = channels, one `k x k` filter per channel), NCHW: what
//! YOLOv5's `DWConv` and `GhostConv`'s cheap half compute. Each plane is independent: a
//! rayon task per plane, and per output row one pass per filter tap over the row's valid
//! span (`out[x] += w * in[x * s + kx - p]`), which the auto-vectoriser widens for stride 1
//! (the body is plain Rust, compiled per kernel family by `conv::multiversion!`). Bias and
//! the activation are applied in the same pass over the row.

use crate::nn::kernels::Act;
use rayon::prelude::*;

/// The geometry of one depthwise layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DwGeom {
    /// Channels (in = out).
    pub c: usize,
    pub k: usize,
    pub s: usize,
    pub p: usize,
}

impl DwGeom {
    /// Output size for an `h x w` input (floor mode), `None` when the padded input is
    /// smaller than the kernel.
    pub fn out_hw(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let (hp, wp) = (h + 2 * self.p, w + 2 * self.p);
        (self.k > 0 && self.s > 0 && h > 0 && w > 0 && hp >= self.k && wp >= self.k)
            .then(|| ((hp - self.k) / self.s + 1, (wp - self.k) / self.s + 1))
    }
}

/// `dst[c][oh][ow] = act(bias[c] + sum_taps weight[c][ky][kx] * src[c][..])` for `src`
/// `[c, h, w]`, `weight` `[c, k, k]`, `bias` `[c]` (zero padding).
///
/// # Panics
/// If the geometry is invalid or a slice is too short (a programming error: the model's
/// shape inference checks the sizes).
#[allow(clippy::too_many_arguments)]
pub fn depthwise_conv(
    g: &DwGeom,
    src: &[f32],
    h: usize,
    w: usize,
    weight: &[f32],
    bias: &[f32],
    act: Act,
    dst: &mut [f32],
) {
    let (oh, ow) = g.out_hw(h, w).expect("depthwise_conv: invalid geometry");
    let (c, kk) = (g.c, g.k * g.k);
    assert!(src.len() >= c * h * w && dst.len() >= c * oh * ow);
    assert!(weight.len() >= c * kk && bias.len() >= c);
    let run = |(ch, out): (usize, &mut [f32])| {
        plane(
            &src[ch * h * w..(ch + 1) * h * w],
            h,
            w,
            &weight[ch * kk..(ch + 1) * kk],
            bias[ch],
            g.k,
            g.s,
            g.p,
            act,
            out,
            oh,
            ow,
        )
    };
    let out = &mut dst[..c * oh * ow];
    if c > 1 && c * oh * ow >= 1 << 14 && rayon::current_num_threads() > 1 {
        out.par_chunks_mut(oh * ow).enumerate().for_each(run);
    } else {
        out.chunks_mut(oh * ow).enumerate().for_each(run);
    }
}

super::multiversion! {
    /// One plane of [`depthwise_conv`].
    fn plane => plane_impl(
        src: &[f32],
        h: usize,
        w: usize,
        wt: &[f32],
        bias: f32,
        k: usize,
        s: usize,
        p: usize,
        act: Act,
        out: &mut [f32],
        oh: usize,
        ow: usize,
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn plane_impl(
    src: &[f32],
    h: usize,
    w: usize,
    wt: &[f32],
    bias: f32,
    k: usize,
    s: usize,
    p: usize,
    act: Act,
    out: &mut [f32],
    oh: usize,
    ow: usize,
) {
    for oy in 0..oh {
        let row = &mut out[oy * ow..(oy + 1) * ow];
        row.fill(bias);
        for ky in 0..k {
            let iy = (oy * s + ky) as isize - p as isize;
            if iy < 0 || iy >= h as isize {
                continue;
            }
            let line = &src[iy as usize * w..(iy as usize + 1) * w];
            for kx in 0..k {
                let wv = wt[ky * k + kx];
                // Output columns whose input column `x * s + kx - p` lies in 0..w.
                let x0 = p.saturating_sub(kx).div_ceil(s);
                let x1 = (w + p).saturating_sub(kx).div_ceil(s).min(ow);
                if x0 >= x1 {
                    continue;
                }
                if s == 1 {
                    let off = x0 + kx - p;
                    for (o, &v) in row[x0..x1].iter_mut().zip(&line[off..off + (x1 - x0)]) {
                        *o += wv * v;
                    }
                } else {
                    for (x, o) in row[x0..x1].iter_mut().enumerate() {
                        *o += wv * line[(x0 + x) * s + kx - p];
                    }
                }
            }
        }
        if act != Act::None {
            for o in row.iter_mut() {
                *o = act.apply(*o);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::conv::{ConvGeom, conv2d_reference};
    use crate::nn::rng::SplitMix64;

    /// Against the naive convolution, one channel at a time (a depthwise layer is `c`
    /// single-channel convolutions), for odd sizes, strides, paddings and activations.
    #[test]
    fn matches_per_channel_reference() {
        let mut rng = SplitMix64::new(3);
        for &(c, h, w, k, s, p, act) in &[
            (3, 7, 9, 5, 1, 2, Act::Silu),
            (4, 1, 1, 5, 1, 2, Act::None),
            (2, 6, 5, 3, 2, 1, Act::LeakyRelu(0.1)),
            (5, 13, 11, 3, 1, 0, Act::Relu),
            (1, 4, 17, 5, 2, 2, Act::Silu),
            (130, 20, 24, 5, 1, 2, Act::Silu),
        ] {
            let g = DwGeom { c, k, s, p };
            let x = rng.fill(c * h * w, -1.0, 1.0);
            let wt = rng.fill(c * k * k, -0.5, 0.5);
            let b = rng.fill(c, -0.2, 0.2);
            let (oh, ow) = g.out_hw(h, w).unwrap();
            let mut got = vec![f32::NAN; c * oh * ow];
            depthwise_conv(&g, &x, h, w, &wt, &b, act, &mut got);
            let one = ConvGeom {
                in_c: 1,
                out_c: 1,
                kh: k,
                kw: k,
                sh: s,
                sw: s,
                ph: p,
                pw: p,
            };
            for ch in 0..c {
                let mut want = vec![0f32; oh * ow];
                conv2d_reference(
                    &one,
                    &x[ch * h * w..(ch + 1) * h * w],
                    1,
                    h,
                    w,
                    &wt[ch * k * k..(ch + 1) * k * k],
                    Some(&b[ch..ch + 1]),
                    &mut want,
                );
                for (i, (&a, &r)) in got[ch * oh * ow..(ch + 1) * oh * ow]
                    .iter()
                    .zip(&want)
                    .enumerate()
                {
                    let r = act.apply(r);
                    assert!(
                        (a - r).abs() <= 1e-5 * (1.0 + r.abs()),
                        "c{c} {h}x{w} k{k} s{s} p{p}: channel {ch} index {i}: {a} vs {r}"
                    );
                }
            }
        }
        assert_eq!(
            DwGeom {
                c: 1,
                k: 5,
                s: 1,
                p: 1
            }
            .out_hw(2, 2),
            None
        );
    }
}
