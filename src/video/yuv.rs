//! Planar YUV (Y'CbCr) to RGB for the frames a pipeline keeps from a YUV stream.
//!
//! - [`Range::Limited`] (video levels, Y' 16-235: raw I420, y4m unless its header says
//!   `XCOLORRANGE=FULL`): BT.601 in OpenCV's fixed point (`COLOR_YUV2RGB_I420`, 20 fraction
//!   bits: `R = (max(Y' - 16, 0) * 1220542 + 1673527 (Cr - 128) + 2^19) >> 20`, likewise G with
//!   -852492 / -409993 and B with 2116026, saturated), so a kept frame has the pixels
//!   `cv2.cvtColor(frame, cv2.COLOR_YUV2RGB_I420)` gives.
//! - [`Range::Full`] (Y' 0-255, JPEG levels): JFIF's conversion in libjpeg's tables
//!   (`jdcolor.c`), as a JPEG decoder makes it.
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

/// Interleaved RGB (`width * height * 3` bytes) of `p`; an error when a plane has the wrong
/// size.
pub fn to_rgb(p: &Planes, range: Range) -> Result<Vec<u8>> {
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
    let full = (range == Range::Full).then(crate::yolo::jpeg::YccTables::new);
    let sat = |v: i32| (v >> SHIFT).clamp(0, 255) as u8;
    for (yy, row) in rgb.chunks_exact_mut(w * 3).enumerate() {
        let (ys, cs) = (&p.y[yy * w..(yy + 1) * w], (yy / p.sy) * cw);
        for (x, px) in row.chunks_exact_mut(3).enumerate() {
            let (cb, cr) = (p.cb[cs + x / p.sx], p.cr[cs + x / p.sx]);
            let out = match &full {
                Some(t) => t.rgb(ys[x], cb, cr),
                None => {
                    let (u, v) = (i32::from(cb) - 128, i32::from(cr) - 128);
                    let y = (i32::from(ys[x]) - 16).max(0) * CY + (1 << (SHIFT - 1));
                    [
                        sat(y + CVR * v),
                        sat(y + CVG * v + CUG * u),
                        sat(y + CUB * u),
                    ]
                }
            };
            px.copy_from_slice(&out);
        }
    }
    Ok(rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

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
            to_rgb(&p, r).unwrap()[..3].to_vec()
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
        let rgb = to_rgb(&p, Range::Limited).unwrap();
        assert!(rgb[8 * 3 + 2] > rgb[8 * 3]);
        assert_eq!(rgb[0], rgb[2]);
        let short = Planes { cb: &cb[..3], ..p };
        assert!(to_rgb(&short, Range::Limited).is_err());
    }
}
