//! Input preprocessing exactly as the reference test path (`auxiliary/dataset.py`):
//!
//! * image: `PIL crop(box)` (coordinates rounded half-to-even, outside pixels black) ->
//!   `resize_pad(224)`: torchvision `resize(int(224 * short / long))` (short edge to that size,
//!   long edge `int(size * long / short)`, PIL bilinear with its antialiasing support and 8-bit
//!   fixed-point passes, ported here bit for bit) -> zero padding split `ceil` left/top and
//!   `floor` right/bottom -> `ToTensor` (/255) -> ImageNet `Normalize` (padding included, so padded
//!   pixels become `-mean/std`);
//! * rendered views: `ToTensor` only (/255; the renders have a black background).

use crate::nn::Tensor;
use crate::{Error, Result};
use image::RgbImage;

/// ImageNet statistics used by the reference `normalize`.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
/// The reference input size.
pub const INPUT_DIM: usize = 224;

/// Largest crop accepted (pixels), far above any camera frame.
const MAX_CROP_PIXELS: u64 = 1 << 28;

/// Python's `round()` (half to even) then `int`.
fn py_round(v: f64) -> Result<i64> {
    if !v.is_finite() || v.abs() > 1e12 {
        return Err(Error::invalid(format!(
            "bounding box coordinate {v} is out of range"
        )));
    }
    Ok(v.round_ties_even() as i64)
}

/// PIL `Image.crop((x1, y1, x2, y2))`: coordinates rounded half-to-even; pixels outside the
/// image are black. An empty or inverted box is an error.
pub fn crop(img: &RgbImage, bbox: [f64; 4]) -> Result<RgbImage> {
    let [x0, y0, x1, y1] = [
        py_round(bbox[0])?,
        py_round(bbox[1])?,
        py_round(bbox[2])?,
        py_round(bbox[3])?,
    ];
    if x1 <= x0 || y1 <= y0 {
        return Err(Error::invalid(format!(
            "empty crop: box {bbox:?} (rounded to {x0},{y0},{x1},{y1}) has no pixels; expected x1 > x0 and y1 > y0"
        )));
    }
    let (w, h) = ((x1 - x0) as u64, (y1 - y0) as u64);
    if w.saturating_mul(h) > MAX_CROP_PIXELS {
        return Err(Error::invalid(format!("crop {w}x{h} is too large")));
    }
    let (iw, ih) = (img.width() as i64, img.height() as i64);
    let mut out = RgbImage::new(w as u32, h as u32);
    let src = img.as_raw();
    let dst: &mut [u8] = &mut out;
    for y in 0..h as i64 {
        let sy = y0 + y;
        if sy < 0 || sy >= ih {
            continue;
        }
        let xs = x0.max(0);
        let xe = x1.min(iw);
        if xe <= xs {
            continue;
        }
        let so = ((sy * iw + xs) * 3) as usize;
        let len = ((xe - xs) * 3) as usize;
        let d = ((y * w as i64 + (xs - x0)) * 3) as usize;
        dst[d..d + len].copy_from_slice(&src[so..so + len]);
    }
    Ok(out)
}

const PRECISION_BITS: u32 = 32 - 8 - 2;

/// PIL `precompute_coeffs` for the bilinear filter (support 1), then `normalize_coeffs_8bpc`.
fn coeffs(in_size: usize, out_size: usize) -> (usize, Vec<(usize, usize)>, Vec<i32>) {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = filterscale; // bilinear support 1.0 * filterscale
    let ksize = support.ceil() as usize * 2 + 1;
    let mut bounds = Vec::with_capacity(out_size);
    let mut kk = vec![0i32; out_size * ksize];
    let mut k = vec![0f64; ksize];
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        let ss = 1.0 / filterscale;
        let xmin = ((center - support + 0.5) as i64).max(0) as usize;
        let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
        let xmax = xmax.saturating_sub(xmin);
        let mut ww = 0.0;
        for (x, kx) in k.iter_mut().enumerate().take(xmax) {
            let t = ((x + xmin) as f64 - center + 0.5) * ss;
            let t = t.abs();
            let w = if t < 1.0 { 1.0 - t } else { 0.0 };
            *kx = w;
            ww += w;
        }
        for x in 0..ksize {
            let v = if x < xmax {
                if ww != 0.0 { k[x] / ww } else { k[x] }
            } else {
                0.0
            };
            kk[xx * ksize + x] = if v < 0.0 {
                (-0.5 + v * (1u32 << PRECISION_BITS) as f64) as i32
            } else {
                (0.5 + v * (1u32 << PRECISION_BITS) as f64) as i32
            };
        }
        bounds.push((xmin, xmax));
    }
    (ksize, bounds, kk)
}

#[inline]
fn clip8(v: i32) -> u8 {
    (v >> PRECISION_BITS).clamp(0, 255) as u8
}

/// PIL `Image.resize((w, h), BILINEAR)` of an RGB image (8-bit fixed point, one pass per
/// axis), bit-identical to Pillow's `ImagingResample`: the horizontal pass first, except
/// (Pillow 13, python-pillow/Pillow#9549) when the height shrinks by more than twice as many
/// pixels as the width does, where the vertical pass goes first. Both orders are exact
/// integer passes that round in between, so the order changes results by one level here
/// and there; Pillow before 13 always went horizontal first.
pub fn resize_bilinear_pil(img: &RgbImage, out_w: usize, out_h: usize) -> Result<RgbImage> {
    let (iw, ih) = (img.width() as usize, img.height() as usize);
    if out_w == 0 || out_h == 0 || iw == 0 || ih == 0 {
        return Err(Error::invalid(format!(
            "cannot resize {iw}x{ih} to {out_w}x{out_h}"
        )));
    }
    if (iw, ih) == (out_w, out_h) {
        return Ok(img.clone());
    }
    let src = img.as_raw();
    let (need_h, need_v) = (out_w != iw, out_h != ih);
    let vertical_first =
        need_h && out_h < ih && (ih - out_h) as i64 > 2 * (iw as i64 - out_w as i64);
    let out = if !need_h {
        pass_v(src, iw, ih, out_h)
    } else if !need_v {
        pass_h(src, iw, 0, ih, out_w)
    } else if vertical_first {
        let t = pass_v(src, iw, ih, out_h);
        pass_h(&t, iw, 0, out_h, out_w)
    } else {
        // Only the source rows the vertical pass reads go through the horizontal one.
        let (_, vbounds, _) = coeffs(ih, out_h);
        let y_first = vbounds[0].0;
        let y_last = vbounds[out_h - 1].0 + vbounds[out_h - 1].1;
        let t = pass_h(src, iw, y_first, y_last - y_first, out_w);
        pass_v_rows(&t, out_w, ih, out_h, y_first)
    };
    RgbImage::from_raw(out_w as u32, out_h as u32, out)
        .ok_or_else(|| Error::invalid("resize: buffer size mismatch"))
}

/// Pillow's horizontal pass: rows `y0 .. y0 + rows` of the `iw`-wide RGB image `src`, each
/// resampled to `out_w` pixels.
fn pass_h(src: &[u8], iw: usize, y0: usize, rows: usize, out_w: usize) -> Vec<u8> {
    let (hk, hbounds, hkk) = coeffs(iw, out_w);
    let mut t = vec![0u8; rows * out_w * 3];
    for yy in 0..rows {
        let row = &src[(yy + y0) * iw * 3..(yy + y0 + 1) * iw * 3];
        for xx in 0..out_w {
            let (xmin, xmax) = hbounds[xx];
            let k = &hkk[xx * hk..xx * hk + xmax];
            let mut s = [1i32 << (PRECISION_BITS - 1); 3];
            for (x, &kx) in k.iter().enumerate() {
                let p = &row[(x + xmin) * 3..(x + xmin) * 3 + 3];
                s[0] += p[0] as i32 * kx;
                s[1] += p[1] as i32 * kx;
                s[2] += p[2] as i32 * kx;
            }
            let o = (yy * out_w + xx) * 3;
            t[o] = clip8(s[0]);
            t[o + 1] = clip8(s[1]);
            t[o + 2] = clip8(s[2]);
        }
    }
    t
}

/// Pillow's vertical pass of the `w`-wide RGB image `src` (`in_h` rows) to `out_h` rows.
fn pass_v(src: &[u8], w: usize, in_h: usize, out_h: usize) -> Vec<u8> {
    pass_v_rows(src, w, in_h, out_h, 0)
}

/// The vertical pass when `src` holds only source rows `y_first ..` (of `in_h`).
fn pass_v_rows(src: &[u8], w: usize, in_h: usize, out_h: usize, y_first: usize) -> Vec<u8> {
    let (vk, vbounds, vkk) = coeffs(in_h, out_h);
    let mut out = vec![0u8; w * out_h * 3];
    for yy in 0..out_h {
        let (ymin, ymax) = vbounds[yy];
        let ymin = ymin - y_first;
        let k = &vkk[yy * vk..yy * vk + ymax];
        for xx in 0..w {
            let mut s = [1i32 << (PRECISION_BITS - 1); 3];
            for (y, &ky) in k.iter().enumerate() {
                let o = ((y + ymin) * w + xx) * 3;
                s[0] += src[o] as i32 * ky;
                s[1] += src[o + 1] as i32 * ky;
                s[2] += src[o + 2] as i32 * ky;
            }
            let o = (yy * w + xx) * 3;
            out[o] = clip8(s[0]);
            out[o + 1] = clip8(s[1]);
            out[o + 2] = clip8(s[2]);
        }
    }
    out
}

/// The reference `resize_pad(im, dim)`: keep the aspect ratio, zero-pad to `dim x dim`.
pub fn resize_pad(img: &RgbImage, dim: usize) -> Result<RgbImage> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w == 0 || h == 0 {
        return Err(Error::invalid(format!(
            "empty image ({w}x{h}) cannot be resized"
        )));
    }
    let (short, long) = (w.min(h), w.max(h));
    // int(dim * min / max), then torchvision's int(size * long / short) for the long edge
    let size = ((dim * short) as f64 / long as f64) as usize;
    if size == 0 {
        return Err(Error::invalid(format!(
            "crop {w}x{h} is too thin: its short side would be resized to 0 pixels"
        )));
    }
    let new_long = ((size * long) as f64 / short as f64) as usize;
    let (nw, nh) = if w <= h {
        (size, new_long)
    } else {
        (new_long, size)
    };
    let r = resize_bilinear_pil(img, nw, nh)?;
    let left = (dim - nw).div_ceil(2);
    let top = (dim - nh).div_ceil(2);
    let mut out = RgbImage::new(dim as u32, dim as u32);
    let (src, dst): (&[u8], &mut [u8]) = (r.as_raw(), &mut out);
    for y in 0..nh {
        let d = ((y + top) * dim + left) * 3;
        dst[d..d + nw * 3].copy_from_slice(&src[y * nw * 3..(y + 1) * nw * 3]);
    }
    Ok(out)
}

/// `ToTensor` + ImageNet `Normalize` of an RGB image into `out` (CHW, `3*h*w` values).
pub fn normalize_imagenet_into(img: &RgbImage, out: &mut [f32]) -> Result<()> {
    let hw = (img.width() * img.height()) as usize;
    if out.len() != 3 * hw {
        return Err(Error::shape("normalized image buffer", 3 * hw, out.len()));
    }
    for (i, p) in img.as_raw().chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * hw + i] = (p[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    Ok(())
}

/// `ToTensor` (/255 only) of an RGB image into `out` (CHW).
pub fn to_tensor_into(img: &RgbImage, out: &mut [f32]) -> Result<()> {
    let hw = (img.width() * img.height()) as usize;
    if out.len() != 3 * hw {
        return Err(Error::shape("view buffer", 3 * hw, out.len()));
    }
    for (i, p) in img.as_raw().chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * hw + i] = p[c] as f32 / 255.0;
        }
    }
    Ok(())
}

/// The full image path: crop the box (or take the whole image), `resize_pad(224)`, normalize,
/// into `out` `[1, 3, 224, 224]`.
pub fn image_tensor_into(img: &RgbImage, bbox: Option<[f64; 4]>, out: &mut Tensor) -> Result<()> {
    if img.width() == 0 || img.height() == 0 {
        return Err(Error::invalid("the input image is empty"));
    }
    let box_ = bbox.unwrap_or([0.0, 0.0, img.width() as f64, img.height() as f64]);
    let c = crop(img, box_)?;
    let padded = resize_pad(&c, INPUT_DIM)?;
    out.resize(&[1, 3, INPUT_DIM, INPUT_DIM]);
    normalize_imagenet_into(&padded, out.data_mut())
}

/// The same, returning a new tensor.
pub fn image_tensor(img: &RgbImage, bbox: Option<[f64; 4]>) -> Result<Tensor> {
    let mut t = Tensor::new();
    image_tensor_into(img, bbox, &mut t)?;
    Ok(t)
}

/// Parse `x1,y1,x2,y2`.
pub fn parse_bbox(s: &str) -> Result<[f64; 4]> {
    let v: Vec<&str> = s.split(',').map(|p| p.trim()).collect();
    if v.len() != 4 {
        return Err(Error::invalid(format!(
            "--bbox expects x1,y1,x2,y2, got {s:?}"
        )));
    }
    let mut b = [0.0; 4];
    for (i, p) in v.iter().enumerate() {
        b[i] = p
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| Error::invalid(format!("--bbox coordinate {p:?} is not a number")))?;
    }
    Ok(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_rounds_like_python_and_fills_black() {
        let img = RgbImage::from_fn(4, 3, |x, y| image::Rgb([x as u8 * 10, y as u8 * 10, 1]));
        let c = crop(&img, [-1.0, 0.5, 2.5, 2.0]).unwrap(); // 0.5 -> 0, 2.5 -> 2
        assert_eq!((c.width(), c.height()), (3, 2));
        assert_eq!(c.get_pixel(0, 0).0, [0, 0, 0]);
        assert_eq!(c.get_pixel(2, 1).0, [10, 10, 1]);
        assert!(crop(&img, [2.0, 0.0, 2.0, 3.0]).is_err());
        assert!(crop(&img, [3.0, 0.0, 1.0, 3.0]).is_err());
        assert!(crop(&img, [f64::NAN, 0.0, 1.0, 3.0]).is_err());
        assert!(crop(&img, [10.0, 10.0, 12.0, 12.0]).is_ok()); // outside: all black
    }

    #[test]
    fn resize_pad_sizes() {
        let img = RgbImage::from_pixel(300, 200, image::Rgb([255, 255, 255]));
        let p = resize_pad(&img, 224).unwrap();
        assert_eq!((p.width(), p.height()), (224, 224));
        // 300x200 -> 223x149: 1 column left of padding (ceil), 38 rows on top
        assert_eq!(p.get_pixel(0, 100).0, [0, 0, 0]);
        assert_eq!(p.get_pixel(1, 100).0, [255, 255, 255]);
        assert_eq!(p.get_pixel(223, 100).0, [255, 255, 255]);
        assert_eq!(p.get_pixel(100, 37).0, [0, 0, 0]);
        assert_eq!(p.get_pixel(100, 38).0, [255, 255, 255]);
        assert_eq!(p.get_pixel(100, 186).0, [255, 255, 255]);
        assert_eq!(p.get_pixel(100, 187).0, [0, 0, 0]);
        let thin = RgbImage::new(1000, 2);
        assert!(resize_pad(&thin, 224).is_err());
        assert_eq!(parse_bbox("1, 2,3.5,4").unwrap(), [1.0, 2.0, 3.5, 4.0]);
        assert!(parse_bbox("1,2,3").is_err());
        assert!(parse_bbox("1,2,3,x").is_err());
    }
}
