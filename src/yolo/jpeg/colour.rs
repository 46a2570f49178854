//! Upsampling and colour conversion, one output row at a time, bit for bit as libjpeg-turbo's
//! `jdsample.c` ("fancy" triangular h2v1, h2v2 and h1v2; integral box otherwise, edge rows
//! duplicated) and `jdcolor.c` (its fixed-point YCbCr -> RGB; CMYK and YCCK as [`Cmyk`]
//! says). Output row `y` reads the sample rows around `y`'s only (one row of context each
//! side at most), so a decoder can emit rows while later MCU rows are still being decoded.

use super::{Cmyk, Colour, Comp, Geometry, Plane};
use rayon::prelude::*;

/// How the upsampled components become RGB.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Space {
    /// One component: replicated into R, G and B (no upsampling).
    Gray,
    /// Three components coded as RGB (Adobe transform 0, or components named R, G, B).
    Rgb,
    Ycc,
    /// Four components, in libjpeg's colour space (`jdapimin.c` `default_decompress_parms`):
    /// YCCK where an Adobe marker's transform is not 0, CMYK otherwise. YCCK becomes CMYK by
    /// `ycck_cmyk_convert` (255 - the YCbCr -> RGB result, K passed through), CMYK becomes
    /// RGB as the reader ([`Cmyk`]) does.
    Cmyk {
        ycck: bool,
    },
}

/// Makes RGB rows of a frame from its sample planes.
pub(super) struct Rows {
    space: Space,
    colour: Colour,
    width: usize,
    /// Each component's upsampling factors (`hmax / h`, `vmax / v`).
    factors: Vec<(usize, usize)>,
    /// Each component's upsampled row (at least `width` long; the first `width` count).
    bufs: Vec<Vec<u8>>,
    /// The h2v2 column sums.
    cs: Vec<i32>,
    ycc: YccTables,
}

impl Rows {
    /// Checks the sampling factors (integral ratios only, as libjpeg's upsampler).
    pub(super) fn new(comps: &[Comp], geo: &Geometry, colour: Colour) -> Result<Rows, String> {
        let space = if geo.single {
            Space::Gray
        } else if comps.len() == 4 {
            Space::Cmyk {
                ycck: colour.adobe_transform.is_some_and(|t| t != 0),
            }
        } else if colour.adobe_transform == Some(0)
            || (colour.adobe_transform.is_none() && comps.iter().map(|c| c.id).eq(*b"RGB"))
        {
            Space::Rgb
        } else {
            Space::Ycc
        };
        let mut factors = Vec::new();
        let mut bufs = Vec::new();
        if space != Space::Gray {
            for c in comps {
                if c.h == 0
                    || c.v == 0
                    || !geo.hmax.is_multiple_of(c.h)
                    || !geo.vmax.is_multiple_of(c.v)
                {
                    return Err("unsupported JPEG sampling factors".into());
                }
                let (hr, vr) = (geo.hmax / c.h, geo.vmax / c.v);
                factors.push((hr, vr));
                // The fancy h2 rows cover the plane's whole width, twice.
                let dw = (geo.width * c.h).div_ceil(geo.hmax);
                bufs.push(vec![0u8; geo.width.max(2 * dw)]);
            }
        }
        let dw_max = comps
            .iter()
            .map(|c| (geo.width * c.h).div_ceil(geo.hmax))
            .max()
            .unwrap_or(0);
        Ok(Rows {
            space,
            colour,
            width: geo.width,
            factors,
            bufs,
            cs: vec![0; dw_max],
            ycc: YccTables::new(),
        })
    }

    /// RGB row `oy` (`out`: `3 * width` bytes) from `planes`, whose sample rows up to one
    /// past `oy`'s (in each component's own rows) must be decoded.
    pub(super) fn row(&mut self, planes: &[Plane], oy: usize, out: &mut [u8]) {
        let w = self.width;
        let out = &mut out[..3 * w];
        if self.space == Space::Gray {
            let p = &planes[0];
            let src = &p.data[oy * p.stride..oy * p.stride + w];
            for (o, &v) in out.chunks_exact_mut(3).zip(src) {
                o.copy_from_slice(&[v, v, v]);
            }
            return;
        }
        for ((p, &(hr, vr)), buf) in planes.iter().zip(&self.factors).zip(&mut self.bufs) {
            upsample_row(p, hr, vr, oy, w, buf, &mut self.cs);
        }
        let b = &self.bufs;
        match self.space {
            Space::Ycc => ycc_to_rgb(&b[0][..w], &b[1][..w], &b[2][..w], out),
            Space::Rgb => {
                for (i, o) in out.chunks_exact_mut(3).enumerate() {
                    o.copy_from_slice(&[b[0][i], b[1][i], b[2][i]]);
                }
            }
            Space::Cmyk { ycck } => {
                let t = ycck.then_some(&self.ycc);
                for (i, o) in out.chunks_exact_mut(3).enumerate() {
                    let k = b[3][i] as i32;
                    let cmy = match t {
                        Some(t) => t.rgb(b[0][i], b[1][i], b[2][i]).map(|v| 255 - v),
                        None => [b[0][i], b[1][i], b[2][i]],
                    };
                    for (d, &v) in o.iter_mut().zip(&cmy) {
                        *d = cmyk_channel(v as i32, k, self.colour.cmyk);
                    }
                }
            }
            Space::Gray => unreachable!("handled above"),
        }
    }
}

/// One channel of a CMYK pixel (the stored, inverted samples `v` and `k`) as the reader
/// `cmyk` converts it.
#[inline]
fn cmyk_channel(v: i32, k: i32, cmyk: Cmyk) -> u8 {
    match cmyk {
        Cmyk::Cv2 => (k - (((255 - v) * k) >> 8)) as u8,
        Cmyk::Pil => {
            // Un-inverted ("CMYK;I") with or without an Adobe marker: nk = 255 - K.
            let (v, nk) = (255 - v, k);
            let t = v * nk + 128;
            (nk - (((t >> 8) + t) >> 8)).clamp(0, 255) as u8
        }
    }
}

/// Output row `oy` of one component upsampled by `(hr, vr)` to `out_w` samples, into
/// `out[..out_w]` (`out` at least `2 * p.w` long for the fancy h2 forms; `cs` at least
/// `p.w`), as jdsample.c computes it.
fn upsample_row(
    p: &Plane,
    hr: usize,
    vr: usize,
    oy: usize,
    out_w: usize,
    out: &mut [u8],
    cs: &mut [i32],
) {
    let dw = p.w;
    let row = |y: usize| &p.data[y * p.stride..y * p.stride + p.stride];
    let clamped = |y: isize| y.clamp(0, p.h as isize - 1) as usize;
    match (hr, vr) {
        (1, 1) => out[..out_w].copy_from_slice(&row(oy)[..out_w]),
        (2, 1) if dw > 2 => {
            let r = &row(oy)[..dw];
            out[0] = r[0];
            out[1] = ((r[0] as i32 * 3 + r[1] as i32 + 2) >> 2) as u8;
            for (w, o) in r.windows(3).zip(out[2..2 * dw - 2].chunks_exact_mut(2)) {
                let v = w[1] as i32 * 3;
                o[0] = ((v + w[0] as i32 + 1) >> 2) as u8;
                o[1] = ((v + w[2] as i32 + 2) >> 2) as u8;
            }
            let l = dw - 1;
            out[2 * l] = ((r[l] as i32 * 3 + r[l - 1] as i32 + 1) >> 2) as u8;
            out[2 * l + 1] = r[l];
        }
        (2, 2) if dw > 2 => {
            // Column sums of this row (x3) and its nearer neighbour row, then the horizontal
            // triangle over them.
            let y = oy / 2;
            let other = if oy.is_multiple_of(2) {
                clamped(y as isize - 1)
            } else {
                clamped(y as isize + 1)
            };
            let cs = &mut cs[..dw];
            for ((d, &a), &b) in cs.iter_mut().zip(&row(y)[..dw]).zip(&row(other)[..dw]) {
                *d = a as i32 * 3 + b as i32;
            }
            out[0] = ((cs[0] * 4 + 8) >> 4) as u8;
            out[1] = ((cs[0] * 3 + cs[1] + 7) >> 4) as u8;
            for (w, o) in cs.windows(3).zip(out[2..2 * dw - 2].chunks_exact_mut(2)) {
                let t = w[1] * 3;
                o[0] = ((t + w[0] + 8) >> 4) as u8;
                o[1] = ((t + w[2] + 7) >> 4) as u8;
            }
            let (l, this, last) = (dw - 1, cs[dw - 1], cs[dw - 2]);
            out[2 * l] = ((this * 3 + last + 8) >> 4) as u8;
            out[2 * l + 1] = ((this * 4 + 7) >> 4) as u8;
        }
        (1, 2) => {
            let y = oy / 2;
            let (other, bias) = if oy.is_multiple_of(2) {
                (clamped(y as isize - 1), 1)
            } else {
                (clamped(y as isize + 1), 2)
            };
            let (a, b) = (&row(y)[..out_w], &row(other)[..out_w]);
            for ((o, &a), &b) in out[..out_w].iter_mut().zip(a).zip(b) {
                *o = ((a as i32 * 3 + b as i32 + bias) >> 2) as u8;
            }
        }
        (hr, vr) => {
            let r = row(oy / vr);
            for (x, o) in out[..out_w].iter_mut().enumerate() {
                *o = r[x / hr];
            }
        }
    }
}

/// jdcolor.c's constants (SCALEBITS 16): `FIX(x) = x * 65536 + 0.5`.
const FIX_1_40200: i32 = 91881;
const FIX_1_77200: i32 = 116130;
const FIX_0_71414: i32 = 46802;
const FIX_0_34414: i32 = 22554;
const ONE_HALF: i32 = 1 << 15;

crate::nn::conv::multiversion! {
    /// One row of YCbCr samples to interleaved RGB, in the arithmetic of jdcolor.c's tables
    /// (each entry computed per pixel instead of looked up: the same values), 16 pixels at a
    /// time in 32-bit lanes.
    fn ycc_to_rgb => ycc_to_rgb_body(y: &[u8], cb: &[u8], cr: &[u8], out: &mut [u8])
}

/// One pixel in jdcolor.c's arithmetic (each table entry computed, not looked up).
#[inline(always)]
fn ycc_pixel(y: u8, cb: u8, cr: u8) -> [u8; 3] {
    let (y, xb, xr) = (y as i32, cb as i32 - 128, cr as i32 - 128);
    let clamp = |v: i32| v.clamp(0, 255) as u8;
    [
        clamp(y + ((FIX_1_40200 * xr + ONE_HALF) >> 16)),
        clamp(y + ((ONE_HALF - FIX_0_34414 * xb - FIX_0_71414 * xr) >> 16)),
        clamp(y + ((FIX_1_77200 * xb + ONE_HALF) >> 16)),
    ]
}

#[inline(always)]
fn ycc_to_rgb_body(y: &[u8], cb: &[u8], cr: &[u8], out: &mut [u8]) {
    const N: usize = 16;
    let n = y.len();
    let (cb, cr, out) = (&cb[..n], &cr[..n], &mut out[..3 * n]);
    let full = n / N * N;
    for (((y, cb), cr), o) in y[..full]
        .chunks_exact(N)
        .zip(cb.chunks_exact(N))
        .zip(cr.chunks_exact(N))
        .zip(out.chunks_exact_mut(3 * N))
    {
        // The channels in separate arrays first (vector lanes), then interleaved.
        let (mut r, mut g, mut b) = ([0u8; N], [0u8; N], [0u8; N]);
        for i in 0..N {
            [r[i], g[i], b[i]] = ycc_pixel(y[i], cb[i], cr[i]);
        }
        for i in 0..N {
            o[3 * i] = r[i];
            o[3 * i + 1] = g[i];
            o[3 * i + 2] = b[i];
        }
    }
    for i in full..n {
        out[3 * i..3 * i + 3].copy_from_slice(&ycc_pixel(y[i], cb[i], cr[i]));
    }
}

/// Rows per parallel band of [`planes_to_rgb`].
const BAND_ROWS: usize = 32;

/// RGB of whole, decoded sample planes (bands of rows in parallel).
pub(super) fn planes_to_rgb(
    planes: Vec<Plane>,
    comps: &[Comp],
    geo: &Geometry,
    colour: Colour,
) -> Result<(usize, usize, Vec<u8>), String> {
    let proto = Rows::new(comps, geo, colour)?;
    let (width, height) = (geo.width, geo.height);
    let mut rgb = vec![0u8; width * height * 3];
    if width == 0 {
        return Ok((width, height, rgb));
    }
    rgb.par_chunks_mut(3 * width * BAND_ROWS)
        .enumerate()
        .for_each_init(
            || proto.fork(),
            |rows, (band, out)| {
                for (i, o) in out.chunks_exact_mut(3 * width).enumerate() {
                    rows.row(&planes, band * BAND_ROWS + i, o);
                }
            },
        );
    Ok((width, height, rgb))
}

impl Rows {
    /// A converter for the same frame with its own row buffers (for another thread).
    pub(super) fn fork(&self) -> Rows {
        Rows {
            space: self.space,
            colour: self.colour,
            width: self.width,
            factors: self.factors.clone(),
            bufs: self.bufs.clone(),
            cs: self.cs.clone(),
            ycc: YccTables::new(),
        }
    }
}

/// jdcolor.c `build_ycc_rgb_table` (SCALEBITS 16): R = Y + cr_r[Cr], B = Y + cb_b[Cb],
/// G = Y + ((cb_g[Cb] + cr_g[Cr]) >> 16) (`cb_g` carries the rounding half).
#[derive(Clone)]
pub(crate) struct YccTables {
    cr_r: [i32; 256],
    cb_b: [i32; 256],
    cr_g: [i32; 256],
    cb_g: [i32; 256],
}

impl YccTables {
    pub(crate) fn new() -> YccTables {
        let mut t = YccTables {
            cr_r: [0; 256],
            cb_b: [0; 256],
            cr_g: [0; 256],
            cb_g: [0; 256],
        };
        for i in 0..256 {
            let x = i as i32 - 128;
            t.cr_r[i] = (FIX_1_40200 * x + ONE_HALF) >> 16;
            t.cb_b[i] = (FIX_1_77200 * x + ONE_HALF) >> 16;
            t.cr_g[i] = -FIX_0_71414 * x;
            t.cb_g[i] = -FIX_0_34414 * x + ONE_HALF;
        }
        t
    }

    /// One pixel, clamped as libjpeg's range limit does.
    #[inline(always)]
    pub(crate) fn rgb(&self, y: u8, cb: u8, cr: u8) -> [u8; 3] {
        let (y, cb, cr) = (y as i32, cb as usize, cr as usize);
        let clamp = |v: i32| v.clamp(0, 255) as u8;
        [
            clamp(y + self.cr_r[cr]),
            clamp(y + ((self.cb_g[cb] + self.cr_g[cr]) >> 16)),
            clamp(y + self.cb_b[cb]),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_point_constants_are_jdcolors() {
        let fix = |x: f64| (x * 65536.0 + 0.5) as i32;
        assert_eq!(FIX_1_40200, fix(1.40200));
        assert_eq!(FIX_1_77200, fix(1.77200));
        assert_eq!(FIX_0_71414, fix(0.71414));
        assert_eq!(FIX_0_34414, fix(0.34414));
    }

    #[test]
    fn vector_ycc_rows_match_the_tables() {
        // Every (Cb, Cr) pair against a few luma values, in rows whose length is not a
        // multiple of the vector width.
        let t = YccTables::new();
        for yv in [0u8, 1, 77, 128, 200, 254, 255] {
            let n = 256 * 256;
            let y = vec![yv; n + 5];
            let cb: Vec<u8> = (0..n + 5).map(|i| (i % 256) as u8).collect();
            let cr: Vec<u8> = (0..n + 5).map(|i| ((i / 256) % 256) as u8).collect();
            let mut out = vec![0u8; 3 * (n + 5)];
            ycc_to_rgb(&y, &cb, &cr, &mut out);
            for i in 0..n + 5 {
                assert_eq!(
                    out[3 * i..3 * i + 3],
                    t.rgb(y[i], cb[i], cr[i]),
                    "pixel {i}"
                );
            }
        }
    }
}
