//! Planar YUV (Y'CbCr) to RGB for the frames a pipeline keeps from a YUV stream, with the
//! arithmetic of the reader detect.py would take the same frames from ([`Converter`]):
//!
//! - [`Converter::OpenCv`], for camera frames (raw I420 / NV12 / YUYV, as OpenCV's V4L2
//!   backend converts them with `cvtColor`):
//!   - [`Range::Limited`] (video levels, Y' 16-235): BT.601 in OpenCV's fixed point
//!     (`COLOR_YUV2RGB_I420`, 20 fraction bits: `R = (max(Y' - 16, 0) * 1220542 + 1673527
//!     (Cr - 128) + 2^19) >> 20`, likewise G with -852492 / -409993 and B with 2116026,
//!     saturated), so a kept frame has the pixels `cv2.cvtColor(frame,
//!     cv2.COLOR_YUV2RGB_I420)` gives.
//!   - [`Range::Full`] (Y' 0-255, JPEG levels): JFIF's conversion in libjpeg's tables
//!     (`jdcolor.c`), as a JPEG decoder makes it.
//! - [`Converter::Ffmpeg`], for y4m streams (detect.py reads a `.y4m`, and the video an
//!   `ffmpeg -f yuv4mpegpipe` pipe was made from, with `cv2.VideoCapture`, i.e. ffmpeg):
//!   4:2:0 and 4:2:2 pictures of even height take libswscale's unscaled converter in its x86
//!   SSSE3 form (`ff_yuv2rgb_c_init_tables`' 16-bit coefficients, each product `pmulhw`'d:
//!   `y = ((8 Y' - 128) * 9539) >> 16`, `R = y + ((8 Cr - 1024) * 13075) >> 16`, G with
//!   -3209 / -6660, B with 16525, saturated; full range from the same derivation), which is
//!   what cv2.VideoCapture gives on this project's x86 machines. Other layouts go through
//!   ffmpeg's scaler (interpolated chroma) and get the OpenCV conversion, within a few levels
//!   of it (4:4:4) or not (4:1:1, odd heights).
//!
//! Chroma is not interpolated: each pixel takes the sample of its `sx x sy` block, as OpenCV
//! and libswscale's unscaled converters do.

use crate::{Error, Result};

/// The levels of the samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Range {
    /// Video levels (BT.601 limited range).
    Limited,
    /// Full range (JPEG / JFIF).
    Full,
}

/// Whose arithmetic a YUV picture is made RGB with (see the module's documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Converter {
    /// OpenCV's `cvtColor` (limited range) / libjpeg's tables (full range).
    OpenCv,
    /// libswscale's unscaled converter (x86 SSSE3 form) where ffmpeg takes it, else OpenCv.
    Ffmpeg,
}

/// One 8-bit YUV picture: `y` is `width x height`, `cb` and `cr` are
/// `width.div_ceil(sx) x height.div_ceil(sy)`, all row-major.
pub struct Planes<'a> {
    pub y: &'a [u8],
    pub cb: &'a [u8],
    pub cr: &'a [u8],
    pub width: usize,
    pub height: usize,
    pub sx: usize,
    pub sy: usize,
}

const SHIFT: u32 = 20;
const CY: i32 = 1_220_542;
const CVR: i32 = 1_673_527;
const CVG: i32 = -852_492;
const CUG: i32 = -409_993;
const CUB: i32 = 2_116_026;

/// libswscale's 16-bit coefficients for BT.601 (`ff_yuv2rgb_c_init_tables` with contrast
/// and saturation 1, brightness 0): y, y offset, v->r, u->b, u->g, v->g.
fn swscale_coefficients(range: Range) -> [i64; 6] {
    // roundToInt16 of a 16.16 value times 2^13.
    let q = |f: i64| ((f * 8192 + (1 << 15)) >> 16).clamp(-0x7fff, 0x7fff);
    let (mut crv, mut cbu, mut cgu, mut cgv) = (104_597i64, 132_201i64, -25_675i64, -53_279i64);
    let (cy, oy) = match range {
        Range::Limited => ((1i64 << 16) * 255 / 219, 16i64 << 16),
        Range::Full => {
            // C's division, truncating toward zero as Rust's does.
            crv = crv * 224 / 255;
            cbu = cbu * 224 / 255;
            cgu = cgu * 224 / 255;
            cgv = cgv * 224 / 255;
            (1 << 16, 0)
        }
    };
    let y_offset = ((oy * 8 + (1 << 15)) >> 16).clamp(-0x7fff, 0x7fff);
    [q(cy), y_offset, q(crv), q(cbu), q(cgu), q(cgv)]
}

/// libswscale's unscaled 4:2:0 / 4:2:2 to RGB24 as its SSSE3 code computes it: 16-bit
/// lanes, each product `(a * b) >> 16`, sums saturated to 0..=255. (In 32 bits here: the
/// products stay under 2^26.) Rows in parallel.
fn swscale_rgb(p: &Planes, range: Range, rgb: &mut [u8]) {
    let [cy, oy, vr, ub, ug, vg] = swscale_coefficients(range).map(|c| c as i32);
    let mul = |a: i32, b: i32| (a * b) >> 16;
    let sat = |v: i32| v.clamp(0, 255) as u8;
    for_pixels(p, rgb, |y, cb, cr| {
        let (u, v) = (i32::from(cb) * 8 - 1024, i32::from(cr) * 8 - 1024);
        let y = mul(i32::from(y) * 8 - oy, cy);
        [
            sat(y + mul(v, vr)),
            sat(y + mul(u, ug) + mul(v, vg)),
            sat(y + mul(u, ub)),
        ]
    });
}

/// Fill `rgb` with `f(y, cb, cr)` of every pixel of `p` (each pixel with the chroma sample
/// of its block), rows in parallel.
fn for_pixels(p: &Planes, rgb: &mut [u8], f: impl Fn(u8, u8, u8) -> [u8; 3] + Sync) {
    use rayon::prelude::*;
    let (w, cw) = (p.width, p.width.div_ceil(p.sx));
    if w == 0 {
        return;
    }
    // Each column's chroma sample, once.
    let cx: Vec<usize> = (0..w).map(|x| x / p.sx).collect();
    rgb.par_chunks_mut(w * 3)
        .enumerate()
        .with_min_len(16)
        .for_each(|(yy, row)| {
            let cs = (yy / p.sy) * cw;
            let (ys, cb, cr) = (
                &p.y[yy * w..(yy + 1) * w],
                &p.cb[cs..cs + cw],
                &p.cr[cs..cs + cw],
            );
            for ((px, &y), &c) in row.chunks_exact_mut(3).zip(ys).zip(&cx) {
                px.copy_from_slice(&f(y, cb[c], cr[c]));
            }
        });
}

/// Whether libswscale converts a picture of this chroma subsampling and height with its
/// unscaled converter (YUV420P / YUV422P, even heights), which [`Converter::Ffmpeg`]
/// reproduces exactly; other pictures go through its scaler.
pub fn swscale_unscaled(sx: usize, sy: usize, height: usize) -> bool {
    sx == 2 && matches!(sy, 1 | 2) && height.is_multiple_of(2)
}

/// Gray samples replicated into RGB, as cv2 shows a gray picture in colour.
pub fn gray_to_rgb(y: &[u8]) -> Vec<u8> {
    y.iter().flat_map(|&v| [v; 3]).collect()
}

/// Interleaved RGB (`width * height * 3` bytes) of `p`, by `converter`'s arithmetic; an
/// error when a plane has the wrong size.
pub fn to_rgb(p: &Planes, range: Range, converter: Converter) -> Result<Vec<u8>> {
    let (w, h) = (p.width, p.height);
    if p.sx == 0 || p.sy == 0 {
        return Err(Error::invalid("YUV chroma subsampling must be at least 1"));
    }
    let (cw, ch) = (w.div_ceil(p.sx), h.div_ceil(p.sy));
    if p.y.len() != w * h || p.cb.len() != cw * ch || p.cr.len() != cw * ch {
        return Err(Error::invalid(format!(
            "YUV planes of {} / {} / {} bytes for a {w}x{h} picture with {cw}x{ch} chroma",
            p.y.len(),
            p.cb.len(),
            p.cr.len()
        )));
    }
    let mut rgb = vec![0u8; w * h * 3];
    if converter == Converter::Ffmpeg && swscale_unscaled(p.sx, p.sy, h) {
        swscale_rgb(p, range, &mut rgb);
        return Ok(rgb);
    }
    if range == Range::Full {
        let t = crate::yolo::jpeg::YccTables::new();
        for_pixels(p, &mut rgb, |y, cb, cr| t.rgb(y, cb, cr));
    } else {
        let sat = |v: i32| (v >> SHIFT).clamp(0, 255) as u8;
        for_pixels(p, &mut rgb, |y, cb, cr| {
            let (u, v) = (i32::from(cb) - 128, i32::from(cr) - 128);
            let y = (i32::from(y) - 16).max(0) * CY + (1 << (SHIFT - 1));
            [
                sat(y + CVR * v),
                sat(y + CVG * v + CUG * u),
                sat(y + CUB * u),
            ]
        });
    }
    Ok(rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The conversions pixel by pixel in 64-bit arithmetic, as first written (the reference
    /// for the row-parallel 32-bit forms).
    fn to_rgb_scalar(p: &Planes, range: Range, converter: Converter) -> Vec<u8> {
        let (w, cw) = (p.width, p.width.div_ceil(p.sx));
        let mut rgb = vec![0u8; w * p.height * 3];
        let swscale = converter == Converter::Ffmpeg && swscale_unscaled(p.sx, p.sy, p.height);
        let [cy, oy, vr, ub, ug, vg] = swscale_coefficients(range);
        let mul = |a: i64, b: i64| (a * b) >> 16;
        let sat = |v: i64| v.clamp(0, 255) as u8;
        let t = crate::yolo::jpeg::YccTables::new();
        for (yy, row) in rgb.chunks_exact_mut(w * 3).enumerate() {
            let (ys, cs) = (&p.y[yy * w..(yy + 1) * w], (yy / p.sy) * cw);
            for (x, px) in row.chunks_exact_mut(3).enumerate() {
                let (cb, cr) = (p.cb[cs + x / p.sx], p.cr[cs + x / p.sx]);
                let out = if swscale {
                    let u = i64::from(cb) * 8 - 1024;
                    let v = i64::from(cr) * 8 - 1024;
                    let y = mul(i64::from(ys[x]) * 8 - oy, cy);
                    [
                        sat(y + mul(v, vr)),
                        sat(y + mul(u, ug) + mul(v, vg)),
                        sat(y + mul(u, ub)),
                    ]
                } else if range == Range::Full {
                    t.rgb(ys[x], cb, cr)
                } else {
                    let (u, v) = (i64::from(cb) - 128, i64::from(cr) - 128);
                    let y = (i64::from(ys[x]) - 16).max(0) * CY as i64 + (1 << (SHIFT - 1));
                    let s = |v: i64| (v >> SHIFT).clamp(0, 255) as u8;
                    [
                        s(y + CVR as i64 * v),
                        s(y + CVG as i64 * v + CUG as i64 * u),
                        s(y + CUB as i64 * u),
                    ]
                };
                px.copy_from_slice(&out);
            }
        }
        rgb
    }

    #[test]
    fn row_parallel_conversions_match_the_scalar_reference() {
        let mut r = crate::nn::rng::SplitMix64::new(11);
        for (w, h) in [(1, 1), (2, 2), (3, 5), (7, 4), (33, 18), (640, 480)] {
            for (sx, sy) in [(1, 1), (2, 1), (2, 2), (4, 1), (1, 2)] {
                let (cw, ch) = (usize::div_ceil(w, sx), usize::div_ceil(h, sy));
                let mut bytes = |n: usize| (0..n).map(|_| r.next_u64() as u8).collect::<Vec<u8>>();
                let (y, cb, cr) = (bytes(w * h), bytes(cw * ch), bytes(cw * ch));
                let p = Planes {
                    y: &y,
                    cb: &cb,
                    cr: &cr,
                    width: w,
                    height: h,
                    sx,
                    sy,
                };
                for range in [Range::Limited, Range::Full] {
                    for conv in [Converter::OpenCv, Converter::Ffmpeg] {
                        assert_eq!(
                            to_rgb(&p, range, conv).unwrap(),
                            to_rgb_scalar(&p, range, conv),
                            "{w}x{h} {sx}x{sy} {range:?} {conv:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn grey_levels_and_primaries() {
        // Limited range: Y' 16 is black and 235 white whatever the neutral chroma; full
        // range: Y' passes through.
        let planes = |y: u8, cb: u8, cr: u8| (vec![y; 4], vec![cb], vec![cr]);
        let conv = |(y, cb, cr): (Vec<u8>, Vec<u8>, Vec<u8>), r| {
            let p = Planes {
                y: &y,
                cb: &cb,
                cr: &cr,
                width: 2,
                height: 2,
                sx: 2,
                sy: 2,
            };
            to_rgb(&p, r, Converter::OpenCv).unwrap()[..3].to_vec()
        };
        assert_eq!(conv(planes(16, 128, 128), Range::Limited), [0, 0, 0]);
        assert_eq!(conv(planes(235, 128, 128), Range::Limited), [255, 255, 255]);
        assert_eq!(conv(planes(0, 128, 128), Range::Limited), [0, 0, 0]);
        assert_eq!(conv(planes(100, 128, 128), Range::Full), [100, 100, 100]);
        // BT.601 red (Y' 81, Cb 90, Cr 240) is (255, 0, 0) within rounding.
        let red = conv(planes(81, 90, 240), Range::Limited);
        assert!(red[0] >= 254 && red[1] <= 1 && red[2] <= 1, "{red:?}");
    }

    #[test]
    fn swscale_coefficients_are_ffmpegs() {
        // libswscale's BT.601 16-bit coefficients (yCoeff, yOffset, vrCoeff, ubCoeff,
        // ugCoeff, vgCoeff as ff_yuv2rgb_c_init_tables sets them).
        assert_eq!(
            swscale_coefficients(Range::Limited),
            [9539, 128, 13075, 16525, -3209, -6660]
        );
        let [cy, oy, ..] = swscale_coefficients(Range::Full);
        assert_eq!((cy, oy), (8192, 0));
        // Limited-range black and white; odd heights and 4:4:4 fall back to OpenCV's.
        let (y, c) = (vec![16u8, 235, 16, 235], vec![128u8]);
        let p = Planes {
            y: &y,
            cb: &c,
            cr: &c,
            width: 2,
            height: 2,
            sx: 2,
            sy: 2,
        };
        let rgb = to_rgb(&p, Range::Limited, Converter::Ffmpeg).unwrap();
        assert_eq!(rgb, [0, 0, 0, 255, 255, 255, 0, 0, 0, 255, 255, 255]);
        let (y3, c3) = (vec![100u8; 6], vec![200u8; 2]);
        let odd = Planes {
            y: &y3,
            cb: &c3,
            cr: &c3,
            width: 2,
            height: 3,
            ..p
        };
        assert_eq!(
            to_rgb(&odd, Range::Limited, Converter::Ffmpeg).unwrap(),
            to_rgb(&odd, Range::Limited, Converter::OpenCv).unwrap()
        );
    }

    #[test]
    fn odd_sizes_take_their_block_and_wrong_planes_are_refused() {
        // 3x3 at 4:2:0: chroma 2x2; pixel (2, 2) takes chroma sample (1, 1).
        let y = vec![128u8; 9];
        let (cb, cr) = (vec![128, 128, 128, 255], vec![128u8; 4]);
        let p = Planes {
            y: &y,
            cb: &cb,
            cr: &cr,
            width: 3,
            height: 3,
            sx: 2,
            sy: 2,
        };
        let rgb = to_rgb(&p, Range::Limited, Converter::OpenCv).unwrap();
        assert!(rgb[8 * 3 + 2] > rgb[8 * 3]);
        assert_eq!(rgb[0], rgb[2]);
        let short = Planes { cb: &cb[..3], ..p };
        assert!(to_rgb(&short, Range::Limited, Converter::OpenCv).is_err());
        assert!(to_rgb(&short, Range::Limited, Converter::Ffmpeg).is_err());
    }
}
