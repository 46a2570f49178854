//! Letterbox exactly as ultralytics `utils/augmentations.py::letterbox` with cv2:
//! `r = min(new_h / h, new_w / w)`, `new_unpad = (round(w r), round(h r))` (Python's
//! round-half-even), padding `dw, dh` (modulo the stride with `auto`), split as
//! `round(d - 0.1)` / `round(d + 0.1)`, colour 114, and the resize bit-exact with
//! `cv2.resize(..., INTER_LINEAR)` on 8-bit images (OpenCV's 11-bit fixed-point bilinear,
//! including its switch to INTER_AREA for an exact 2x downscale).

use super::image_io::RgbImage;
use super::spec::round_half_even;
use crate::nn::Tensor;
use crate::{Error, Result};
use rayon::prelude::*;

/// What the letterbox did: output size, scale and padding (for mapping boxes back).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LetterboxInfo {
    /// Letterboxed (network input) size.
    pub out_w: usize,
    pub out_h: usize,
    /// Resized image size inside the padding.
    pub unpad_w: usize,
    pub unpad_h: usize,
    /// Scale factor `r`.
    pub ratio: f64,
    /// Half paddings (`dw`, `dh`) as ultralytics returns them.
    pub pad: (f64, f64),
    pub left: usize,
    pub top: usize,
}

/// ultralytics `check_img_size`: each of `[h, w]` rounded up to a multiple of `stride`.
pub fn check_img_size(imgsz: [usize; 2], stride: usize) -> Result<[usize; 2]> {
    let s = stride.max(1);
    let mut out = [0; 2];
    for (o, &x) in out.iter_mut().zip(imgsz.iter()) {
        if x == 0 || x > 16384 {
            return Err(Error::invalid(format!(
                "image size {x} must be between 1 and 16384"
            )));
        }
        *o = x.div_ceil(s) * s;
    }
    Ok(out)
}

/// Compute the letterbox geometry for an `h x w` image into `new_shape` `[h, w]`.
pub fn letterbox_geometry(
    w: usize,
    h: usize,
    new_shape: [usize; 2],
    auto: bool,
    stride: usize,
    scaleup: bool,
) -> Result<LetterboxInfo> {
    if w == 0 || h == 0 {
        return Err(Error::invalid("image has zero width or height"));
    }
    let (nh, nw) = (new_shape[0] as f64, new_shape[1] as f64);
    let mut r = (nh / h as f64).min(nw / w as f64);
    if !scaleup {
        r = r.min(1.0);
    }
    // ultralytics would hand cv2 a 0-pixel side for extreme aspect ratios; keep one pixel.
    let unpad_w = (round_half_even(w as f64 * r) as usize).max(1);
    let unpad_h = (round_half_even(h as f64 * r) as usize).max(1);
    let mut dw = new_shape[1] as f64 - unpad_w as f64;
    let mut dh = new_shape[0] as f64 - unpad_h as f64;
    if auto {
        let s = stride.max(1) as f64;
        dw = dw.rem_euclid(s);
        dh = dh.rem_euclid(s);
    }
    dw /= 2.0;
    dh /= 2.0;
    let top = round_half_even(dh - 0.1).max(0.0) as usize;
    let bottom = round_half_even(dh + 0.1).max(0.0) as usize;
    let left = round_half_even(dw - 0.1).max(0.0) as usize;
    let right = round_half_even(dw + 0.1).max(0.0) as usize;
    Ok(LetterboxInfo {
        out_w: unpad_w + left + right,
        out_h: unpad_h + top + bottom,
        unpad_w,
        unpad_h,
        ratio: r,
        pad: (dw, dh),
        left,
        top,
    })
}

const COEF_BITS: i32 = 11;
const COEF_SCALE: f32 = (1 << COEF_BITS) as f32;

/// OpenCV's per-destination source index and 11-bit weights for one axis.
fn linear_coeffs(ssize: usize, dsize: usize, clamp: bool) -> (Vec<i64>, Vec<[i32; 2]>) {
    let scale = 1.0 / (dsize as f64 / ssize as f64);
    let mut ofs = Vec::with_capacity(dsize);
    let mut al = Vec::with_capacity(dsize);
    for d in 0..dsize {
        let mut f = ((d as f64 + 0.5) * scale - 0.5) as f32;
        let mut s = f.floor() as i64;
        f -= s as f32;
        if clamp {
            if s < 0 {
                f = 0.0;
                s = 0;
            }
            if s >= ssize as i64 - 1 {
                f = 0.0;
                s = ssize as i64 - 1;
            }
        }
        // saturate_cast<short>(x * 2048): round to nearest (ties to even, as lrint).
        let a0 = ((1.0 - f) * COEF_SCALE).round_ties_even() as i32;
        let a1 = (f * COEF_SCALE).round_ties_even() as i32;
        ofs.push(s);
        al.push([a0, a1]);
    }
    (ofs, al)
}

/// `cv2.resize(src, (dw, dh), interpolation=cv2.INTER_LINEAR)` of a 3-channel 8-bit
/// image, one destination row at a time, bit-exact with OpenCV's fixed-point path.
struct Resize<'a> {
    src: &'a [u8],
    sw: usize,
    dw: usize,
    kind: ResizeKind,
}

enum ResizeKind {
    /// Same size: the source rows as they are.
    Copy,
    /// OpenCV switches INTER_LINEAR to INTER_AREA for an exact 2x downscale.
    Area2,
    Linear {
        /// Per destination column: the byte offsets of its two source pixels and weights.
        xs: Vec<(usize, usize, [i32; 2])>,
        /// Per destination row: its two source rows and weights.
        ys: Vec<(usize, usize, [i32; 2])>,
    },
}

/// Scratch rows of one thread's [`Resize::row`] calls: the output row and the two
/// horizontally resized source rows, tagged with their source row so that the next output
/// row reuses them where it reads the same (as OpenCV's row buffer does).
#[derive(Default)]
struct ResizeRows {
    out: Vec<u8>,
    h0: Vec<i32>,
    h1: Vec<i32>,
    t0: Option<usize>,
    t1: Option<usize>,
}

const CN: usize = 3;

impl<'a> Resize<'a> {
    fn new(src: &'a [u8], sw: usize, sh: usize, dw: usize, dh: usize) -> Resize<'a> {
        let kind = if sw == dw && sh == dh {
            ResizeKind::Copy
        } else if sw == 2 * dw && sh == 2 * dh {
            ResizeKind::Area2
        } else {
            let (xo, xa) = linear_coeffs(sw, dw, true);
            let (yo, ya) = linear_coeffs(sh, dh, false);
            let xs = xo
                .iter()
                .zip(xa)
                .map(|(&s0, a)| {
                    let s0 = s0 as usize;
                    (s0 * CN, (s0 + 1).min(sw - 1) * CN, a)
                })
                .collect();
            let ys = yo
                .iter()
                .zip(ya)
                .map(|(&y, b)| {
                    let clamp = |y: i64| y.clamp(0, sh as i64 - 1) as usize;
                    (clamp(y), clamp(y + 1), b)
                })
                .collect();
            ResizeKind::Linear { xs, ys }
        };
        Resize { src, sw, dw, kind }
    }

    /// Destination row `y` (`3 * dw` bytes), in `rows.out` or borrowed from the source.
    fn row<'r>(&'r self, y: usize, rows: &'r mut ResizeRows) -> &'r [u8] {
        let (sw, dw, src) = (self.sw, self.dw, self.src);
        let n = dw * CN;
        let src_row = |sy: usize| &src[sy * sw * CN..(sy + 1) * sw * CN];
        match &self.kind {
            ResizeKind::Copy => src_row(y),
            ResizeKind::Area2 => {
                rows.out.resize(n, 0);
                let (r0, r1) = (src_row(2 * y), src_row(2 * y + 1));
                for x in 0..dw {
                    for c in 0..CN {
                        let i = 2 * x * CN + c;
                        let s = r0[i] as u32 + r0[i + CN] as u32 + r1[i] as u32 + r1[i + CN] as u32;
                        rows.out[x * CN + c] = ((s + 2) >> 2) as u8;
                    }
                }
                &rows.out
            }
            ResizeKind::Linear { xs, ys } => {
                let hrow = |sy: usize, out: &mut Vec<i32>| {
                    out.resize(n, 0);
                    let row = src_row(sy);
                    for (o, &(s0, s1, [a0, a1])) in out.chunks_exact_mut(CN).zip(xs) {
                        for c in 0..CN {
                            o[c] = row[s0 + c] as i32 * a0 + row[s1 + c] as i32 * a1;
                        }
                    }
                };
                let (sy0, sy1, [b0, b1]) = ys[y];
                if rows.t0 != Some(sy0) {
                    if rows.t1 == Some(sy0) {
                        std::mem::swap(&mut rows.h0, &mut rows.h1);
                        rows.t0 = rows.t1.take();
                    } else {
                        hrow(sy0, &mut rows.h0);
                        rows.t0 = Some(sy0);
                    }
                }
                if rows.t1 != Some(sy1) {
                    hrow(sy1, &mut rows.h1);
                    rows.t1 = Some(sy1);
                }
                rows.out.resize(n, 0);
                for ((o, &h0), &h1) in rows.out.iter_mut().zip(&rows.h0).zip(&rows.h1) {
                    let v = (((b0 * (h0 >> 4)) >> 16) + ((b1 * (h1 >> 4)) >> 16) + 2) >> 2;
                    *o = v.clamp(0, 255) as u8;
                }
                &rows.out
            }
        }
    }
}

/// `cv2.resize(src, (dw, dh), interpolation=cv2.INTER_LINEAR)` for 3-channel 8-bit images,
/// bit-exact with OpenCV's fixed-point path.
pub fn resize_linear(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<u8> {
    let mut dst = vec![0u8; dw * dh * CN];
    if dw == 0 || dh == 0 || sw == 0 || sh == 0 {
        return dst;
    }
    let r = Resize::new(src, sw, sh, dw, dh);
    dst.par_chunks_mut(dw * CN)
        .enumerate()
        .for_each_init(ResizeRows::default, |rows, (y, out)| {
            out.copy_from_slice(r.row(y, rows));
        });
    dst
}

/// Letterbox `img` into `new_shape` `[h, w]`; returns the padded RGB image (HWC, u8).
pub fn letterbox(
    img: &RgbImage,
    new_shape: [usize; 2],
    auto: bool,
    stride: usize,
) -> Result<(Vec<u8>, LetterboxInfo)> {
    let info = letterbox_geometry(img.width, img.height, new_shape, auto, stride, true)?;
    let resized;
    let inner: &[u8] = if info.unpad_w == img.width && info.unpad_h == img.height {
        &img.data
    } else {
        resized = resize_linear(&img.data, img.width, img.height, info.unpad_w, info.unpad_h);
        &resized
    };
    let (ow, oh) = (info.out_w, info.out_h);
    let mut out = vec![114u8; ow * oh * 3];
    for y in 0..info.unpad_h {
        let d = ((y + info.top) * ow + info.left) * 3;
        out[d..d + info.unpad_w * 3]
            .copy_from_slice(&inner[y * info.unpad_w * 3..(y + 1) * info.unpad_w * 3]);
    }
    Ok((out, info))
}

/// HWC RGB u8 -> `[1, 3, h, w]` f32 `x / 255` (as `torch.from_numpy(im).float() / 255`).
pub fn to_tensor(hwc: &[u8], w: usize, h: usize, out: &mut Tensor) {
    out.resize(&[1, 3, h, w]);
    let plane = w * h;
    let lut = unit_lut();
    let d = out.data_mut();
    let (r, rest) = d.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    for (i, px) in hwc.chunks_exact(3).enumerate().take(plane) {
        r[i] = lut[px[0] as usize];
        g[i] = lut[px[1] as usize];
        b[i] = lut[px[2] as usize];
    }
}

/// `v as f32 / 255.0` for every byte (the same division, made once).
fn unit_lut() -> [f32; 256] {
    std::array::from_fn(|v| v as f32 / 255.0)
}

/// [`letterbox`] then [`to_tensor`] in one parallel pass over the output rows, without
/// the intermediate images: the same values.
pub fn letterbox_tensor(
    img: &RgbImage,
    new_shape: [usize; 2],
    auto: bool,
    stride: usize,
    out: &mut Tensor,
) -> Result<LetterboxInfo> {
    let info = letterbox_geometry(img.width, img.height, new_shape, auto, stride, true)?;
    let (ow, oh) = (info.out_w, info.out_h);
    out.resize(&[1, 3, oh, ow]);
    let r = Resize::new(&img.data, img.width, img.height, info.unpad_w, info.unpad_h);
    let lut = unit_lut();
    let pad = lut[114];
    let (left, top, uw, uh) = (info.left, info.top, info.unpad_w, info.unpad_h);
    let d = out.data_mut();
    let (pr, rest) = d.split_at_mut(ow * oh);
    let (pg, pb) = rest.split_at_mut(ow * oh);
    pr.par_chunks_mut(ow)
        .zip(pg.par_chunks_mut(ow))
        .zip(pb.par_chunks_mut(ow))
        .enumerate()
        .with_min_len(8)
        .for_each_init(ResizeRows::default, |rows, (y, ((rr, gg), bb))| {
            if y < top || y >= top + uh {
                for p in [rr, gg, bb] {
                    p.fill(pad);
                }
                return;
            }
            let src = r.row(y - top, rows);
            for p in [&mut *rr, &mut *gg, &mut *bb] {
                p[..left].fill(pad);
                p[left + uw..].fill(pad);
            }
            let px = src.chunks_exact(CN);
            let dst = rr[left..left + uw]
                .iter_mut()
                .zip(&mut gg[left..left + uw])
                .zip(&mut bb[left..left + uw]);
            for (((r, g), b), px) in dst.zip(px) {
                *r = lut[px[0] as usize];
                *g = lut[px[1] as usize];
                *b = lut[px[2] as usize];
            }
        });
    Ok(info)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_geometry_matches_ultralytics() {
        // bus.jpg is 810x1080: rect -> 480x640 with no padding, square -> 80 px each side.
        let g = letterbox_geometry(810, 1080, [640, 640], true, 32, true).unwrap();
        assert_eq!(
            (g.out_w, g.out_h, g.unpad_w, g.unpad_h),
            (480, 640, 480, 640)
        );
        let g = letterbox_geometry(810, 1080, [640, 640], false, 32, true).unwrap();
        assert_eq!((g.out_w, g.out_h, g.left, g.top), (640, 640, 80, 0));
        assert_eq!(g.pad, (80.0, 0.0));
        // 1x1 and very thin images still give a valid, non-empty input.
        let g = letterbox_geometry(1, 1, [640, 640], true, 32, true).unwrap();
        assert_eq!((g.out_w, g.out_h), (640, 640));
        let g = letterbox_geometry(10000, 1, [640, 640], true, 32, true).unwrap();
        assert_eq!((g.unpad_w, g.unpad_h, g.out_w, g.out_h), (640, 1, 640, 32));
    }

    #[test]
    fn odd_padding_splits_like_python() {
        // 500x375 into 640: r = 1.28, unpad 640x480, square pad dh = 80 -> 80/80.
        let g = letterbox_geometry(500, 375, [640, 640], false, 32, true).unwrap();
        assert_eq!((g.unpad_w, g.unpad_h, g.top, g.out_h), (640, 480, 80, 640));
        // dh = 0.5 -> top round(0.4) = 0, bottom round(0.6) = 1.
        let g = letterbox_geometry(640, 639, [640, 640], false, 32, false).unwrap();
        assert_eq!((g.top, g.out_h), (0, 640));
    }

    /// The fused letterbox gives the tensor of [`letterbox`] and [`to_tensor`], and the
    /// resize's reused source rows what fresh ones give: downscales, upscales, the exact 2x
    /// downscale, no resize, padding on either axis, thin images.
    #[test]
    fn fused_letterbox_matches_the_two_steps() {
        let mut r = crate::nn::rng::SplitMix64::new(3);
        let cases = [
            (810, 1080, [640, 640], true),
            (810, 1080, [640, 640], false),
            (1280, 1280, [640, 640], false),
            (640, 480, [640, 640], true),
            (333, 217, [640, 640], false),
            (17, 9, [320, 320], true),
            (1, 1, [64, 64], false),
            (5000, 3, [640, 640], true),
        ];
        for (w, h, shape, auto) in cases {
            let data: Vec<u8> = (0..w * h * 3).map(|_| r.next_u64() as u8).collect();
            let img = RgbImage::new(w, h, data).unwrap();
            let (buf, want_info) = letterbox(&img, shape, auto, 32).unwrap();
            // Rows reused between output rows give what fresh ones do.
            let (uw, uh) = (want_info.unpad_w, want_info.unpad_h);
            let resized = resize_linear(&img.data, w, h, uw, uh);
            let r = Resize::new(&img.data, w, h, uw, uh);
            for (y, row) in resized.chunks_exact(uw * CN).enumerate() {
                assert_eq!(r.row(y, &mut ResizeRows::default()), row, "{w}x{h} row {y}");
            }
            let mut want = Tensor::new();
            to_tensor(&buf, want_info.out_w, want_info.out_h, &mut want);
            let mut got = Tensor::new();
            let info = letterbox_tensor(&img, shape, auto, 32, &mut got).unwrap();
            assert_eq!(info, want_info, "{w}x{h}");
            assert_eq!(got.shape(), want.shape(), "{w}x{h}");
            assert!(
                got.data()
                    .iter()
                    .zip(want.data())
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{w}x{h} {shape:?} auto {auto}"
            );
        }
    }

    #[test]
    fn resize_identity_and_constant() {
        let src: Vec<u8> = (0..4 * 3 * 3).map(|i| (i * 7 % 256) as u8).collect();
        assert_eq!(resize_linear(&src, 4, 3, 4, 3), src);
        let c = vec![77u8; 5 * 7 * 3];
        assert!(resize_linear(&c, 5, 7, 13, 3).iter().all(|&v| v == 77));
    }
}
