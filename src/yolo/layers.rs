//! The compute pieces of the YOLOv5 graph, on slices of the model's activation buffers so
//! that every producer can write straight into its channel slice of a concat (no concat
//! copies): a conv (BN folded at load; bias + activation + residual fused into the GEMM
//! store by the engine), stride-1 max pool, nearest 2x upsample.

use crate::nn::Conv2d;
use crate::nn::kernels::Act;
use crate::{Error, Result};
use rayon::prelude::*;

/// A convolution with BatchNorm folded in, ready for the packed GEMM.
#[derive(Clone, Debug)]
pub struct PConv {
    pub c1: usize,
    pub c2: usize,
    pub kh: usize,
    pub kw: usize,
    pub sh: usize,
    pub sw: usize,
    pub ph: usize,
    pub pw: usize,
    conv: Conv2d,
}

impl PConv {
    /// `weight` `[c2, c1, kh, kw]`, `bias` `[c2]`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        weight: Vec<f32>,
        bias: Vec<f32>,
        c1: usize,
        c2: usize,
        (kh, kw): (usize, usize),
        (sh, sw): (usize, usize),
        (ph, pw): (usize, usize),
    ) -> Result<PConv> {
        if c1 == 0 || c2 == 0 || kh == 0 || kw == 0 || sh == 0 || sw == 0 {
            return Err(Error::invalid(format!(
                "conv {c1}->{c2} k {kh}x{kw} s {sh}x{sw}: sizes must be positive"
            )));
        }
        if weight.len() != c2 * c1 * kh * kw || bias.len() != c2 {
            return Err(Error::shape(
                "conv weight/bias",
                format!("[{c2}, {c1}, {kh}, {kw}] / [{c2}]"),
                format!("{} / {} values", weight.len(), bias.len()),
            ));
        }
        Ok(PConv {
            c1,
            c2,
            kh,
            kw,
            sh,
            sw,
            ph,
            pw,
            conv: Conv2d::new(weight, Some(bias), c1, c2, (kh, kw), (sh, sw), (ph, pw))?,
        })
    }

    /// Bytes of weights held (packed, plus any transformed copy).
    pub fn weight_bytes(&self) -> usize {
        self.conv.weight_bytes()
    }

    pub fn out_hw(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        let (hp, wp) = (h + 2 * self.ph, w + 2 * self.pw);
        if hp < self.kh || wp < self.kw {
            return Err(Error::shape(
                format!("conv input {h}x{w} for kernel {}x{}", self.kh, self.kw),
                format!("at least {}x{} with padding", self.kh, self.kw),
                format!("{hp}x{wp}"),
            ));
        }
        Ok(((hp - self.kh) / self.sh + 1, (wp - self.kw) / self.sw + 1))
    }

    /// Multiply-adds x 2 for an `h x w` input.
    pub fn flops(&self, h: usize, w: usize) -> f64 {
        let (oh, ow) = self.out_hw(h, w).unwrap_or((0, 0));
        2.0 * (self.c2 * oh * ow) as f64 * (self.c1 * self.kh * self.kw) as f64
    }

    /// `dst = act(conv(src) + bias) [+ res]` for one image: `src` `[c1, h, w]`, `dst` and
    /// `res` `[c2, oh, ow]` (residual added after the activation, as YOLOv5's Bottleneck).
    /// The engine's `Conv2d::forward_image` picks the algorithm (1x1 direct GEMM, implicit
    /// im2col, Winograd F(4,3)) and writes straight into the given slice.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        src: &[f32],
        h: usize,
        w: usize,
        dst: &mut [f32],
        res: Option<&[f32]>,
        act: Act,
    ) -> Result<()> {
        self.forward_with(src, h, w, dst, res, act, true)
    }

    /// As [`PConv::forward`], the residual added after the activation (`res_after_act`)
    /// or before it: `dst = act(conv(src) + bias + res)`.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_with(
        &self,
        src: &[f32],
        h: usize,
        w: usize,
        dst: &mut [f32],
        res: Option<&[f32]>,
        act: Act,
        res_after_act: bool,
    ) -> Result<()> {
        self.conv
            .forward_image(src, h, w, res, dst, act, res_after_act)
    }

    /// `dst = act(self(act_prev(prev(src) + bias)) + bias)` with `prev`'s output never
    /// materialised ([`crate::nn::Conv2d::forward_chained`]); `Ok(false)` (nothing computed)
    /// where the two do not both run the direct algorithm at these sizes.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_chained(
        &self,
        prev: &PConv,
        src: &[f32],
        h: usize,
        w: usize,
        act_prev: Act,
        dst: &mut [f32],
        act: Act,
    ) -> Result<bool> {
        self.conv
            .forward_chained(&prev.conv, src, h, w, act_prev, dst, act)
    }

    /// Whether this conv can be the second of a chain ([`PConv::forward_chained`]): a
    /// padded geometry whose load-time algorithm is the direct convolution.
    pub fn chains(&self) -> bool {
        self.conv.algo() == crate::nn::ConvAlgo::Direct
            && crate::nn::conv::direct_nchw::chains(self.conv.geom())
    }

    /// Whether this conv can be the first of a chain: as [`PConv::chains`], or a 1x1 GEMM.
    pub fn chains_first(&self) -> bool {
        self.chains() || self.conv.algo() == crate::nn::ConvAlgo::Direct1x1
    }

    /// Whether this is a 1x1 stride-1 unpadded conv (a per-pixel matrix product).
    pub fn is_pointwise(&self) -> bool {
        (self.kh, self.kw, self.sh, self.sw, self.ph, self.pw) == (1, 1, 1, 1, 0, 0)
    }

    /// Split a pointwise conv by input channels: the conv on channels `lo` (bias zero) and
    /// the conv on the others (with the bias), `conv(x) = lo(x[lo]) + rest(x[rest])`.
    pub fn split_inputs(&self, lo: std::ops::Range<usize>) -> Result<(PConv, PConv)> {
        let w = self.conv.weight();
        let (c1, c2) = (self.c1, self.c2);
        let mut wl = Vec::with_capacity(c2 * lo.len());
        let mut wr = Vec::with_capacity(c2 * (c1 - lo.len()));
        for row in w.chunks_exact(c1) {
            wl.extend_from_slice(&row[lo.clone()]);
            wr.extend_from_slice(&row[..lo.start]);
            wr.extend_from_slice(&row[lo.end..]);
        }
        let bias = self
            .conv
            .bias()
            .map_or_else(|| vec![0.0; c2], <[f32]>::to_vec);
        let one = (1, 1);
        Ok((
            PConv::new(wl, vec![0.0; c2], lo.len(), c2, one, one, (0, 0))?,
            PConv::new(wr, bias, c1 - lo.len(), c2, one, one, (0, 0))?,
        ))
    }
}

/// Max pool `k x k`, stride 1, padding `k / 2` (-inf padding, as torch), per channel:
/// `src`, `dst` `[c, h, w]` (the engine's separable pool, `nn::ops::max_pool_planes`).
pub fn max_pool_s1(src: &[f32], dst: &mut [f32], c: usize, h: usize, w: usize, k: usize) {
    if c == 0 || h == 0 || w == 0 {
        return;
    }
    crate::nn::ops::max_pool_planes(src, dst, c, h, w, k, 1, k / 2);
}

/// `nn.MaxPool2d(k, s, p)` per channel (-inf padding, floor rounding): `src` `[c, h, w]` ->
/// `dst` `[c, oh, ow]`, the geometry checked by the model's shape inference.
pub fn max_pool(
    src: &[f32],
    dst: &mut [f32],
    c: usize,
    (h, w): (usize, usize),
    (oh, ow): (usize, usize),
    (k, s, p): (usize, usize, usize),
) {
    if c == 0 || oh == 0 || ow == 0 {
        return;
    }
    crate::nn::ops::max_pool_planes(src, dst, c, h, w, k, s, p);
}

/// `nn.ZeroPad2d((left, right, top, bottom))` per channel: `src` `[c, h, w]` -> `dst`
/// `[c, h + top + bottom, w + left + right]`.
pub fn zero_pad(src: &[f32], dst: &mut [f32], c: usize, h: usize, w: usize, pad: [usize; 4]) {
    let [l, r, t, b] = pad;
    let (oh, ow) = (h + t + b, w + l + r);
    if h * w == 0 {
        dst[..c * oh * ow].fill(0.0);
        return;
    }
    dst[..c * oh * ow]
        .par_chunks_mut(oh * ow)
        .zip(src[..c * h * w].par_chunks(h * w))
        .for_each(|(d, s)| {
            d.fill(0.0);
            for y in 0..h {
                d[(t + y) * ow + l..(t + y) * ow + l + w].copy_from_slice(&s[y * w..(y + 1) * w]);
            }
        });
}

/// Nearest-neighbour 2x upsample per channel: `src` `[c, h, w]` -> `dst` `[c, 2h, 2w]`.
pub fn upsample2x(src: &[f32], dst: &mut [f32], c: usize, h: usize, w: usize) {
    let (oh, ow) = (2 * h, 2 * w);
    dst[..c * oh * ow]
        .par_chunks_mut(oh * ow)
        .zip(src[..c * h * w].par_chunks(h * w))
        .for_each(|(d, s)| {
            for y in 0..h {
                let line = &s[y * w..(y + 1) * w];
                let (r0, r1) = d[2 * y * ow..(2 * y + 2) * ow].split_at_mut(ow);
                for (x, &v) in line.iter().enumerate() {
                    r0[2 * x] = v;
                    r0[2 * x + 1] = v;
                }
                r1.copy_from_slice(r0);
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::rng::SplitMix64;

    fn conv_ref(
        x: &[f32],
        wt: &[f32],
        b: &[f32],
        (c1, c2, h, w): (usize, usize, usize, usize),
        (k, s, p): (usize, usize, usize),
    ) -> Vec<f32> {
        let oh = (h + 2 * p - k) / s + 1;
        let ow = (w + 2 * p - k) / s + 1;
        let mut out = vec![0f32; c2 * oh * ow];
        for o in 0..c2 {
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut acc = b[o] as f64;
                    for c in 0..c1 {
                        for ky in 0..k {
                            for kx in 0..k {
                                let iy = (oy * s + ky) as isize - p as isize;
                                let ix = (ox * s + kx) as isize - p as isize;
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    acc += (wt[((o * c1 + c) * k + ky) * k + kx]
                                        * x[(c * h + iy as usize) * w + ix as usize])
                                        as f64;
                                }
                            }
                        }
                    }
                    out[(o * oh + oy) * ow + ox] = acc as f32;
                }
            }
        }
        out
    }

    #[test]
    fn conv_matches_direct_definition_on_awkward_shapes() {
        let mut rng = SplitMix64::new(5);
        // (c1, c2, h, w, k, s, p): stem 6x6 s2 p2, 3x3 s2, 3x3 s1, 1x1, even/odd sizes.
        for &(c1, c2, h, w, k, s, p) in &[
            (3, 5, 12, 10, 6, 2, 2),
            (4, 3, 9, 7, 3, 2, 1),
            (5, 6, 7, 11, 3, 1, 1),
            (7, 4, 5, 6, 1, 1, 0),
            (2, 3, 4, 4, 2, 2, 0),
        ] {
            let x = rng.fill(c1 * h * w, -1.0, 1.0);
            let wt = rng.fill(c2 * c1 * k * k, -1.0, 1.0);
            let b = rng.fill(c2, -1.0, 1.0);
            let conv = PConv::new(wt.clone(), b.clone(), c1, c2, (k, k), (s, s), (p, p)).unwrap();
            let (oh, ow) = conv.out_hw(h, w).unwrap();
            let mut out = vec![0f32; c2 * oh * ow];
            let res = rng.fill(c2 * oh * ow, -1.0, 1.0);
            conv.forward(&x, h, w, &mut out, Some(&res), Act::None)
                .unwrap();
            let want = conv_ref(&x, &wt, &b, (c1, c2, h, w), (k, s, p));
            for i in 0..out.len() {
                // tolerance: 1e-4 absolute on values of magnitude <= ~20
                assert!(
                    (out[i] - (want[i] + res[i])).abs() < 1e-4,
                    "{c1} {c2} {k} {s} {i}"
                );
            }
        }
    }

    #[test]
    fn pool_and_upsample() {
        // Every plane size around the window (edges overlapping, interior empty or not).
        for &(h, w, k) in &[
            (4, 5, 3),
            (1, 1, 5),
            (2, 3, 5),
            (5, 4, 5),
            (7, 20, 5),
            (9, 13, 9),
            (20, 20, 13),
        ] {
            let c = 3;
            let x: Vec<f32> = (0..c * h * w)
                .map(|i| ((i * 37) % 11) as f32 - 5.0)
                .collect();
            let mut y = vec![0f32; c * h * w];
            max_pool_s1(&x, &mut y, c, h, w, k);
            let r = (k / 2) as i32;
            for ch in 0..c {
                for yy in 0..h {
                    for xx in 0..w {
                        let mut m = f32::NEG_INFINITY;
                        for dy in -r..=r {
                            for dx in -r..=r {
                                let (a, b) = (yy as i32 + dy, xx as i32 + dx);
                                if (0..h as i32).contains(&a) && (0..w as i32).contains(&b) {
                                    m = m.max(x[ch * h * w + a as usize * w + b as usize]);
                                }
                            }
                        }
                        assert_eq!(
                            y[ch * h * w + yy * w + xx],
                            m,
                            "{h}x{w} k{k} at {ch},{yy},{xx}"
                        );
                    }
                }
            }
        }
        let x: Vec<f32> = (0..2 * 4 * 5).map(|i| ((i * 37) % 11) as f32).collect();
        let mut u = vec![0f32; 2 * 8 * 10];
        upsample2x(&x, &mut u, 2, 4, 5);
        assert_eq!(u[10 * 3 + 5], x[5 + 2]);
        assert_eq!(u[80 + 10 * 7 + 9], x[20 + 3 * 5 + 4]);
    }
}
