//! A JPEG decoded as ffmpeg's MJPEG decoder (libavcodec/mjpegdec.c) decodes it,
//! which is what `cv2.VideoCapture` reads from a Motion JPEG video: the DC predictor starts
//! at 1024 (the level shift carried in the coefficient, `4 << bits`), the coefficients are
//! 16-bit, the IDCT is ffmpeg's "simple" integer IDCT (`simple_idct_template.c`, 8-bit:
//! 14-bit weights, row pass with a DC-only shortcut and shift 11, column pass shift 20, each
//! sample clipped) and the output is the component planes at their own sampling, cropped to
//! the picture: no upsampling, no colour conversion (libswscale does those, see
//! `video::yuv`). Single-scan files are decoded here block by block; progressive and
//! multi-scan ones go through `multiscan.rs`'s coefficient buffer and
//! `Coefs::finish_ffmpeg`, which gives the same blocks ffmpeg's progressive path IDCTs at
//! EOI.

use super::SeqScan;

/// The planes of a YCbCr (or gray) frame as ffmpeg outputs them.
#[derive(Clone, Debug, PartialEq)]
pub struct Planes {
    pub width: usize,
    pub height: usize,
    pub y: Vec<u8>,
    /// `None` for a one-component (gray) frame.
    pub chroma: Option<Chroma>,
}

/// The chroma planes, each `width.div_ceil(sx) x height.div_ceil(sy)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Chroma {
    pub cb: Vec<u8>,
    pub cr: Vec<u8>,
    pub sx: usize,
    pub sy: usize,
}

// simple_idct_template.c, BIT_DEPTH 8: round(cos(i pi / 16) sqrt(2) 2^14), W4 one less.
const W1: i32 = 22725;
const W2: i32 = 21407;
const W3: i32 = 19266;
const W4: i32 = 16383;
const W5: i32 = 12873;
const W6: i32 = 8867;
const W7: i32 = 4520;
const ROW_SHIFT: u32 = 11;
const COL_SHIFT: u32 = 20;
const DC_SHIFT: u32 = 3;

/// `idctRowCondDC`: one row in place; the arithmetic wraps as ffmpeg's unsigned ints do.
fn idct_row(row: &mut [i16]) {
    if row[1..8].iter().all(|&v| v == 0) {
        let t = (i32::from(row[0]) << DC_SHIFT) as i16;
        row[..8].fill(t);
        return;
    }
    let r = |i: usize| i32::from(row[i]);
    let m = |w: i32, v: i32| w.wrapping_mul(v);
    let a = m(W4, r(0)).wrapping_add(1 << (ROW_SHIFT - 1));
    let (mut a0, mut a1, mut a2, mut a3) = (a, a, a, a);
    a0 = a0.wrapping_add(m(W2, r(2)));
    a1 = a1.wrapping_add(m(W6, r(2)));
    a2 = a2.wrapping_sub(m(W6, r(2)));
    a3 = a3.wrapping_sub(m(W2, r(2)));
    let mut b0 = m(W1, r(1)).wrapping_add(m(W3, r(3)));
    let mut b1 = m(W3, r(1)).wrapping_add(m(-W7, r(3)));
    let mut b2 = m(W5, r(1)).wrapping_add(m(-W1, r(3)));
    let mut b3 = m(W7, r(1)).wrapping_add(m(-W5, r(3)));
    if row[4..8].iter().any(|&v| v != 0) {
        a0 = a0.wrapping_add(m(W4, r(4))).wrapping_add(m(W6, r(6)));
        a1 = a1.wrapping_add(m(-W4, r(4))).wrapping_sub(m(W2, r(6)));
        a2 = a2.wrapping_add(m(-W4, r(4))).wrapping_add(m(W2, r(6)));
        a3 = a3.wrapping_add(m(W4, r(4))).wrapping_sub(m(W6, r(6)));
        b0 = b0.wrapping_add(m(W5, r(5))).wrapping_add(m(W7, r(7)));
        b1 = b1.wrapping_add(m(-W1, r(5))).wrapping_add(m(-W5, r(7)));
        b2 = b2.wrapping_add(m(W7, r(5))).wrapping_add(m(W3, r(7)));
        b3 = b3.wrapping_add(m(W3, r(5))).wrapping_add(m(-W1, r(7)));
    }
    let s = |v: i32| (v >> ROW_SHIFT) as i16;
    row[0] = s(a0.wrapping_add(b0));
    row[7] = s(a0.wrapping_sub(b0));
    row[1] = s(a1.wrapping_add(b1));
    row[6] = s(a1.wrapping_sub(b1));
    row[2] = s(a2.wrapping_add(b2));
    row[5] = s(a2.wrapping_sub(b2));
    row[3] = s(a3.wrapping_add(b3));
    row[4] = s(a3.wrapping_sub(b3));
}

/// `idctSparseColPut`: column `c` of `block` into `out` (stride `stride`), clipped.
fn idct_col_put(block: &[i16; 64], c: usize, out: &mut [u8], stride: usize) {
    let r = |i: usize| i32::from(block[i * 8 + c]);
    let m = |w: i32, v: i32| w.wrapping_mul(v);
    let a = m(W4, r(0) + ((1 << (COL_SHIFT - 1)) / W4));
    let (mut a0, mut a1, mut a2, mut a3) = (a, a, a, a);
    a0 = a0.wrapping_add(m(W2, r(2)));
    a1 = a1.wrapping_add(m(W6, r(2)));
    a2 = a2.wrapping_add(m(-W6, r(2)));
    a3 = a3.wrapping_add(m(-W2, r(2)));
    let mut b0 = m(W1, r(1)).wrapping_add(m(W3, r(3)));
    let mut b1 = m(W3, r(1)).wrapping_add(m(-W7, r(3)));
    let mut b2 = m(W5, r(1)).wrapping_add(m(-W1, r(3)));
    let mut b3 = m(W7, r(1)).wrapping_add(m(-W5, r(3)));
    a0 = a0.wrapping_add(m(W4, r(4)));
    a1 = a1.wrapping_add(m(-W4, r(4)));
    a2 = a2.wrapping_add(m(-W4, r(4)));
    a3 = a3.wrapping_add(m(W4, r(4)));
    b0 = b0.wrapping_add(m(W5, r(5)));
    b1 = b1.wrapping_add(m(-W1, r(5)));
    b2 = b2.wrapping_add(m(W7, r(5)));
    b3 = b3.wrapping_add(m(W3, r(5)));
    a0 = a0.wrapping_add(m(W6, r(6)));
    a1 = a1.wrapping_add(m(-W2, r(6)));
    a2 = a2.wrapping_add(m(W2, r(6)));
    a3 = a3.wrapping_add(m(-W6, r(6)));
    b0 = b0.wrapping_add(m(W7, r(7)));
    b1 = b1.wrapping_add(m(-W5, r(7)));
    b2 = b2.wrapping_add(m(W3, r(7)));
    b3 = b3.wrapping_add(m(-W1, r(7)));
    let px = |v: i32| (v >> COL_SHIFT).clamp(0, 255) as u8;
    let vals = [
        a0.wrapping_add(b0),
        a1.wrapping_add(b1),
        a2.wrapping_add(b2),
        a3.wrapping_add(b3),
        a3.wrapping_sub(b3),
        a2.wrapping_sub(b2),
        a1.wrapping_sub(b1),
        a0.wrapping_sub(b0),
    ];
    for (i, v) in vals.into_iter().enumerate() {
        out[i * stride + c] = px(v);
    }
}

/// `ff_simple_idct_put_int16_8bit`: rows, then columns, into `out`.
pub(super) fn idct_put(block: &mut [i16; 64], out: &mut [u8], stride: usize) {
    for row in block.chunks_exact_mut(8) {
        idct_row(row);
    }
    for c in 0..8 {
        idct_col_put(block, c, out, stride);
    }
}

/// Decode a single-scan sequential frame to ffmpeg's planes; `None` for what this path does
/// not take (four components).
pub(super) fn decode(scan: &SeqScan) -> Result<Option<Planes>, String> {
    let (comps, geo) = (scan.comps, &scan.geo);
    if comps.len() != 1 && comps.len() != 3 {
        return Ok(None);
    }
    let mut rows = Rows {
        scan,
        planes: geo.planes(comps),
        next: 0,
    };
    scan.run(&mut rows)?;
    Ok(output(geo, comps, rows.planes))
}

/// The MCU rows of a frame, each block through ffmpeg's IDCT into the planes.
struct Rows<'s> {
    scan: &'s SeqScan<'s>,
    planes: Vec<super::Plane>,
    next: usize,
}

impl super::McuRows for Rows<'_> {
    fn taken(&self) -> usize {
        self.next
    }

    fn take(&mut self, coefs: &[i32]) {
        let (scan, planes) = (self.scan, &mut self.planes);
        let mut block = [0i16; 64];
        scan.place(self.next, coefs, |ci, x0, y0, coef| {
            let q = &scan.qt[scan.comps[ci].tq];
            // mjpegdec.c: the DC dequantised onto the predictor that starts at 1024 and
            // saturated to 16 bits; the ACs dequantised into 16 bits.
            let dc = (i64::from(coef[0]) * i64::from(q[0]) + 1024)
                .clamp(i64::from(i16::MIN), i64::from(i16::MAX));
            block[0] = dc as i16;
            for k in 1..64 {
                block[k] = coef[k].wrapping_mul(q[k]) as i16;
            }
            let p = &mut planes[ci];
            let stride = p.stride;
            idct_put(&mut block, &mut p.data[y0 * stride + x0..], stride);
        });
        self.next += 1;
    }
}

/// `ff_mjpeg_decode_frame`'s output: the component planes (whole blocks, as decoded) cropped
/// to the picture; `None` where the frame has no ffmpeg YUV / gray pixel format this path
/// takes (four components, or chroma planes sampled differently).
pub(super) fn output(
    geo: &super::Geometry,
    comps: &[super::Comp],
    planes: Vec<super::Plane>,
) -> Option<Planes> {
    let (width, height) = (geo.width, geo.height);
    if comps.len() != 1 && comps.len() != 3 {
        return None;
    }
    let crop = |p: &super::Plane| -> Vec<u8> {
        let mut out = Vec::with_capacity(p.w * p.h);
        for y in 0..p.h {
            out.extend_from_slice(&p.data[y * p.stride..y * p.stride + p.w]);
        }
        out
    };
    if geo.single {
        return Some(Planes {
            width,
            height,
            y: crop(&planes[0]),
            chroma: None,
        });
    }
    // The chroma planes' subsampling relative to the luma: ffmpeg's yuvj4xxp formats have
    // both chroma planes alike and the luma at the maximum factors.
    let (y, cb, cr) = (&comps[0], &comps[1], &comps[2]);
    if (cb.h, cb.v) != (cr.h, cr.v)
        || (y.h, y.v) != (geo.hmax, geo.vmax)
        || !geo.hmax.is_multiple_of(cb.h)
        || !geo.vmax.is_multiple_of(cb.v)
    {
        return None;
    }
    // Each plane cropped to its real size: the chroma ones are then the picture's size
    // divided up by the subsampling, rounded up, as ffmpeg crops them.
    Some(Planes {
        width,
        height,
        y: crop(&planes[0]),
        chroma: Some(Chroma {
            cb: crop(&planes[1]),
            cr: crop(&planes[2]),
            sx: geo.hmax / cb.h,
            sy: geo.vmax / cb.v,
        }),
    })
}
