//! detect.py's `--augment`: ultralytics' test-time augmentation (`BaseModel._forward_augment`,
//! v7.0). The network runs on the letterboxed input at scales 1, 0.83 (flipped left to right)
//! and 0.67; each output is de-scaled (and de-flipped) to the input's coordinates; the first
//! output loses its coarsest level's rows (large objects) and the last its finest level's
//! (small objects: `_clip_augmented`); the rest, concatenated, goes to NMS as usual.
//!
//! A scaled input is `scale_img`: `F.interpolate(bilinear, align_corners=False)` to
//! `(int(h * s), int(w * s))`, padded right and bottom with 0.447 (ImageNet's mean) up to the
//! next multiple of the largest stride. All arithmetic in f32, as on the torch tensors.

use super::model::YoloModel;
use crate::Result;
use crate::nn::Tensor;

/// The scales and left-right flips of `_forward_augment`, in its order.
pub const PASSES: [(f64, bool); 3] = [(1.0, false), (0.83, true), (0.67, false)];

/// `scale_img`'s padding value.
pub const PAD_VALUE: f32 = 0.447;

/// The head output rows (`rows x no`) of the augmented passes over `x` (`[1, 3, h, w]`, the
/// letterboxed input), de-scaled, clipped and concatenated as ultralytics does.
pub fn augmented_output(model: &mut YoloModel, x: &Tensor) -> Result<Vec<f32>> {
    let (_, _, _, w) = x.dims4()?;
    let strides = model.strides()?;
    let (gs, nl) = (strides.iter().copied().max().unwrap_or(32), strides.len());
    let no = model.no();
    // Rows of a pass per row of its coarsest level: sum of 4^k over the levels.
    let g: usize = (0..nl).map(|k| 1usize << (2 * k)).sum();
    let mut out = Vec::new();
    for (pass, &(s, flip)) in PASSES.iter().enumerate() {
        let scaled = match (s == 1.0, flip) {
            (true, false) => None,
            (_, true) => Some(scale_img(&flip_lr(x)?, s, gs)?),
            (false, false) => Some(scale_img(x, s, gs)?),
        };
        // Read in place from the model's output buffer (valid until its next pass).
        let rows = model.forward(scaled.as_ref().unwrap_or(x))?;
        let n = rows.len() / no;
        // `_clip_augmented`: the first pass without its last (coarsest) level, the last
        // without its first (finest, 4^(nl-1) times the coarsest level's rows).
        let (r0, r1) = match pass {
            0 => (0, n - n / g),
            p if p == PASSES.len() - 1 => ((n / g) << (2 * (nl - 1)), n),
            _ => (0, n),
        };
        let sf = s as f32;
        for r in rows[r0 * no..r1 * no].chunks_exact(no) {
            let start = out.len();
            out.extend_from_slice(r);
            let p = &mut out[start..start + 4];
            // `_descale_pred` (inplace): `p[..., :4] /= scale`, then `x = w - x` if flipped.
            for v in p.iter_mut() {
                *v /= sf;
            }
            if flip {
                p[0] = w as f32 - p[0];
            }
        }
    }
    Ok(out)
}

/// `x.flip(3)`: every row of every channel reversed.
pub fn flip_lr(x: &Tensor) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    let mut v = x.data().to_vec();
    for row in v.chunks_exact_mut(w.max(1)) {
        row.reverse();
    }
    Tensor::from_vec(&[n, c, h, w], v)
}

/// `scale_img(x, ratio, gs=gs)` of ultralytics for `x` `[n, c, h, w]`: bilinear resize to
/// `(int(h * ratio), int(w * ratio))` as `F.interpolate(..., mode='bilinear',
/// align_corners=False)`, then padding with [`PAD_VALUE`] on the right and bottom to
/// `ceil(side * ratio / gs) * gs`.
pub fn scale_img(x: &Tensor, ratio: f64, gs: usize) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    if h == 0 || w == 0 {
        return Err(crate::Error::invalid("scale_img: empty input"));
    }
    let (nh, nw) = ((h as f64 * ratio) as usize, (w as f64 * ratio) as usize);
    let pad_to = |side: usize| ((side as f64 * ratio / gs as f64).ceil() as usize) * gs;
    let (ph, pw) = (pad_to(h).max(nh), pad_to(w).max(nw));
    let ys = taps(h, nh);
    let xs = taps(w, nw);
    let mut out = vec![PAD_VALUE; n * c * ph * pw];
    for (plane, dst) in x
        .data()
        .chunks_exact(h * w)
        .zip(out.chunks_exact_mut(ph * pw))
    {
        for (oy, &(y0, y1, ly)) in ys.iter().enumerate() {
            let (r0, r1) = (&plane[y0 * w..(y0 + 1) * w], &plane[y1 * w..(y1 + 1) * w]);
            let (wy0, wy1) = (1.0 - ly, ly);
            for (o, &(x0, x1, lx)) in dst[oy * pw..oy * pw + nw].iter_mut().zip(&xs) {
                let (wx0, wx1) = (1.0 - lx, lx);
                let top = r0[x0] * wx0 + r0[x1] * wx1;
                let bot = r1[x0] * wx0 + r1[x1] * wx1;
                *o = top * wy0 + bot * wy1;
            }
        }
    }
    Tensor::from_vec(&[n, c, ph, pw], out)
}

/// Source taps of each output coordinate of a linear resize from `input` to `output`
/// samples as torch computes them (`align_corners=False`, no antialias, f32): the scale
/// `input / output`, source `scale * (i + 0.5) - 0.5` clamped at 0, index its floor (at
/// most `input - 1`), the next one unless at the end, weight of the next `src - index` in
/// [0, 1].
fn taps(input: usize, output: usize) -> Vec<(usize, usize, f32)> {
    let scale = input as f32 / output as f32;
    (0..output)
        .map(|i| {
            let src = (scale * (i as f32 + 0.5) - 0.5).max(0.0);
            let i0 = (src.floor() as usize).min(input - 1);
            let l = (src - i0 as f32).clamp(0.0, 1.0);
            let i1 = if i0 < input - 1 { i0 + 1 } else { i0 };
            (i0, i1, l)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_img_sizes_padding_and_values() {
        // 64x96 at 0.83: (53, 79) resized, padded to (64, 96) with 32.
        let (h, w) = (64, 96);
        let v: Vec<f32> = (0..3 * h * w).map(|i| (i % 97) as f32 / 97.0).collect();
        let x = Tensor::from_vec(&[1, 3, h, w], v).unwrap();
        let y = scale_img(&x, 0.83, 32).unwrap();
        assert_eq!(y.shape(), &[1, 3, 64, 96]);
        let d = y.data();
        // Padding right of column 79 and below row 53, in every channel.
        assert_eq!(d[53 * 96], PAD_VALUE);
        assert_eq!(d[2 * 64 * 96 + 10 * 96 + 79], PAD_VALUE);
        assert_ne!(d[2 * 64 * 96 + 10 * 96 + 78], PAD_VALUE);
        // 0.67 of 640x480: (428, 321) in (448, 352).
        let x = Tensor::from_vec(&[1, 1, 480, 640], vec![0.5; 480 * 640]).unwrap();
        let y = scale_img(&x, 0.67, 32).unwrap();
        assert_eq!(y.shape(), &[1, 1, 352, 448]);
        // A constant plane stays constant where it is resized.
        assert!(
            y.data()[..321 * 448]
                .chunks(448)
                .all(|r| r[..428].iter().all(|&v| v == 0.5))
        );
        assert!(y.data()[321 * 448..].iter().all(|&v| v == PAD_VALUE));
    }

    #[test]
    fn bilinear_taps_follow_torch() {
        // Downscaling 4 -> 2: sources at 0.5 and 2.5, halfway between their neighbours.
        assert_eq!(taps(4, 2), vec![(0, 1, 0.5), (2, 3, 0.5)]);
        // Upscaling 2 -> 4: the first source clamps to 0, the last stays at the end.
        assert_eq!(
            taps(2, 4),
            vec![(0, 1, 0.0), (0, 1, 0.25), (0, 1, 0.75), (1, 1, 0.25)]
        );
        let x = Tensor::from_vec(&[1, 1, 1, 4], vec![0.0, 1.0, 2.0, 3.0]).unwrap();
        let f = flip_lr(&x).unwrap();
        assert_eq!(f.data(), &[3.0, 2.0, 1.0, 0.0]);
    }
}
