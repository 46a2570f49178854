//! TIFF as `cv2.imread(path, IMREAD_COLOR)` reads it (ultralytics takes `.tif` / `.tiff`;
//! machine-vision cameras and scanners write them). For 8-bit output OpenCV goes through
//! libtiff's RGBA interface (`TIFFReadRGBAImage`), whose conversions are mirrored here:
//!
//! - gray 1 / 8 / 16 bits: 1-bit as 0 / 255, 16-bit by its high byte (`v >> 8`);
//!   WhiteIsZero inverted; a gray + alpha file's alpha dropped;
//! - RGB(A) 8 / 16 bits: 16-bit by `(v + 128) / 257` (`Bitdepth16To8`); unassociated alpha
//!   (`ExtraSamples` 2) premultiplied, `(c * a + 127) / 255` (`UaToAa`), then dropped;
//! - CMYK 8 bits: `r = (255 - k) * (255 - c) / 255` (truncated), likewise g, b;
//! - signed 8-bit samples as their bytes; the first page of a multi-page file; orientations
//!   2-4 as their flips (OpenCV's); chunky or planar; uncompressed, LZW, Deflate, PackBits,
//!   CCITT fax.
//!
//! Refused with the reason: JPEG-compressed TIFFs (lossy: libtiff's libjpeg would have to be
//! matched bit for bit), colour-mapped ones (the `tiff` crate does not decode them; cv2 maps
//! 16-bit entries by `>> 8`), floating-point samples (cv2.imread returns nothing for them),
//! 2- and 4-bit gray (OpenCV refuses them), orientations 5-8 (transposed: cv2.imread fails on
//! them), YCbCr, Lab and other colour spaces, `FillOrder` 2.
//! Each rule is checked against cv2 on the fixtures of `tools/goldens_tiff.py`.

use crate::{Error, Result};
use tiff::ColorType;
use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::tags::Tag;

use super::image_io::{MAX_PIXELS, MAX_SIDE, RgbImage};

/// True when `bytes` start with a TIFF (or BigTIFF) header.
pub fn is_tiff(bytes: &[u8]) -> bool {
    bytes.len() >= 4
        && (bytes[..4] == [b'I', b'I', 42, 0]
            || bytes[..4] == [b'M', b'M', 0, 42]
            || bytes[..4] == [b'I', b'I', 43, 0]
            || bytes[..4] == [b'M', b'M', 0, 43])
}

fn terr(e: impl std::fmt::Display) -> String {
    format!("cannot decode TIFF: {e}")
}

fn refuse(what: impl std::fmt::Display) -> String {
    format!("{what} TIFF images are not supported")
}

/// Decode a TIFF file's first page to 8-bit RGB as cv2.imread does; `label` names it in
/// errors.
pub fn decode_tiff(label: &str, bytes: &[u8]) -> Result<RgbImage> {
    decode(bytes).map_err(|e| Error::format(label, e))
}

/// [`decode_tiff`] with the error as text (for callers that name the file themselves).
pub fn decode(bytes: &[u8]) -> std::result::Result<RgbImage, String> {
    decode_as(bytes, false)
}

/// [`decode`]; with `pil`, only the kinds whose pixels Pillow's `Image.open(f).convert("RGB")`
/// gives the same (8-bit and bilevel samples, alpha other than unassociated; Pillow converts
/// 16-bit, CMYK and unassociated-alpha files otherwise than libtiff), the rest refused, for
/// the loaders that follow PIL.
pub fn decode_as(bytes: &[u8], pil: bool) -> std::result::Result<RgbImage, String> {
    let mut dec = Decoder::new(std::io::Cursor::new(bytes)).map_err(terr)?;
    let mut limits = Limits::default();
    limits.decoding_buffer_size = 3 << 30;
    limits.intermediate_buffer_size = 1 << 30;
    dec = dec.with_limits(limits);
    let (w, h) = dec.dimensions().map_err(terr)?;
    let (w, h) = (w as usize, h as usize);
    if w == 0 || h == 0 {
        return Err("image has zero width or height".into());
    }
    if w > MAX_SIDE || h > MAX_SIDE || w.saturating_mul(h) > MAX_PIXELS {
        return Err(format!(
            "image is {w}x{h}, larger than supported ({MAX_SIDE} per side, {MAX_PIXELS} pixels)"
        ));
    }
    // Nothing is allocated for more pixels than the file can code (4096 per byte is past
    // what LZW, Deflate or fax reach on a blank page).
    if w * h > 4096 * bytes.len() + (1 << 20) {
        return Err(format!(
            "TIFF header claims {w}x{h} pixels, more than a {}-byte file can code (truncated or corrupt)",
            bytes.len()
        ));
    }
    let tag = |dec: &mut Decoder<_>, t: Tag| -> std::result::Result<Option<Vec<u16>>, String> {
        dec.find_tag_unsigned_vec::<u16>(t).map_err(terr)
    };
    let compression = tag(&mut dec, Tag::Compression)?.and_then(|v| v.first().copied());
    if matches!(compression, Some(6 | 7)) {
        return Err(refuse("JPEG-compressed"));
    }
    let formats = tag(&mut dec, Tag::SampleFormat)?.unwrap_or_default();
    if formats.contains(&3) {
        return Err(refuse(
            "floating-point (cv2.imread cannot read them either)",
        ));
    }
    if tag(&mut dec, Tag::FillOrder)?.is_some_and(|v| v.first() == Some(&2)) {
        return Err(refuse("FillOrder 2 (bits in reverse order)"));
    }
    let orientation = tag(&mut dec, Tag::Orientation)?
        .and_then(|v| v.first().copied())
        .unwrap_or(1);
    if !(1..=4).contains(&orientation) {
        return Err(refuse(format!(
            "orientation {orientation} (transposed; cv2.imread cannot read them either)"
        )));
    }
    let extra = tag(&mut dec, Tag::ExtraSamples)?.unwrap_or_default();
    let unassociated = extra.first() == Some(&2);
    // Photometric 3: the `tiff` crate does not decode colour maps.
    if tag(&mut dec, Tag::PhotometricInterpretation)?.is_some_and(|v| v.first() == Some(&3)) {
        return Err(refuse("colour-mapped (palette)"));
    }
    let ct = dec.colortype().map_err(terr)?;
    let pil_same = match ct {
        ColorType::Gray(1 | 8) | ColorType::RGB(8) | ColorType::Multiband { bit_depth: 8, .. } => {
            true
        }
        ColorType::RGBA(8) => !unassociated,
        _ => false,
    };
    if pil && !pil_same {
        return Err(format!(
            "{ct:?}{} TIFF is not read here: this loader follows PIL, which converts 16-bit, CMYK \
             and unassociated-alpha TIFFs otherwise than OpenCV (not implemented); save the \
             image as PNG",
            if unassociated {
                " unassociated-alpha"
            } else {
                ""
            }
        ));
    }
    let planar = tag(&mut dec, Tag::PlanarConfiguration)?.is_some_and(|v| v.first() == Some(&2));
    let mut img = DecodingResult::U8(Vec::new());
    let layout = dec.read_image_to_buffer(&mut img).map_err(terr)?;
    if img.as_buffer(0).as_bytes().len() < layout.complete_len {
        return Err("TIFF planes larger than the decoding limit".into());
    }
    let n = w * h;
    if planar {
        // Plane-major `[spp][h][w]` to chunky `[h][w][spp]` (whole-byte samples only).
        img = interleave(img, n).ok_or_else(|| refuse("planar sub-byte"))?;
    }
    // Signed 8-bit samples as their bytes (libtiff's RGBA interface reads them so).
    if let DecodingResult::I8(v) = img {
        img = DecodingResult::U8(v.into_iter().map(|x| x as u8).collect());
    }
    let mut out = Vec::with_capacity(3 * n);
    let need = |len: usize, spp: usize| -> std::result::Result<(), String> {
        if len < n * spp {
            return Err(format!(
                "TIFF data holds {len} samples, {w}x{h}x{spp} expected"
            ));
        }
        Ok(())
    };
    let red16 = |v: u16| ((v as u32 + 128) / 257) as u8;
    let premul = |c: u8, a: u8| ((c as u32 * a as u32 + 127) / 255) as u8;
    // 16-bit samples to 8 bits as libtiff's RGBA interface reduces them: gray by its high
    // byte (`put16bitbwtile`), RGB(A) and its alpha by `Bitdepth16To8`.
    if let DecodingResult::U16(v) = img {
        let gray = matches!(
            ct,
            ColorType::Gray(16) | ColorType::Multiband { bit_depth: 16, .. }
        );
        img = DecodingResult::U8(
            v.into_iter()
                .map(|s| if gray { (s >> 8) as u8 } else { red16(s) })
                .collect(),
        );
    }
    let spp = match ct {
        ColorType::Multiband { num_samples, .. } => num_samples as usize,
        ColorType::RGB(_) => 3,
        ColorType::RGBA(_) | ColorType::CMYK(_) => 4,
        ColorType::CMYKA(_) => 5,
        _ => 1,
    };
    match (ct, &img) {
        (ColorType::Gray(8 | 16), DecodingResult::U8(v))
        | (
            ColorType::Multiband {
                bit_depth: 8 | 16, ..
            },
            DecodingResult::U8(v),
        ) => {
            need(v.len(), spp)?;
            for p in v.chunks_exact(spp).take(n) {
                out.extend_from_slice(&[p[0]; 3]);
            }
        }
        (ColorType::Gray(1), DecodingResult::U8(v)) => {
            let row = w.div_ceil(8);
            if v.len() < row * h {
                return Err("TIFF bilevel data is short".into());
            }
            for y in 0..h {
                for x in 0..w {
                    let bit = (v[y * row + x / 8] >> (7 - x % 8)) & 1;
                    out.extend_from_slice(&[bit * 255; 3]);
                }
            }
        }
        (ColorType::RGB(8 | 16), DecodingResult::U8(v))
        | (ColorType::RGBA(8 | 16), DecodingResult::U8(v)) => {
            need(v.len(), spp)?;
            for p in v.chunks_exact(spp).take(n) {
                if spp == 4 && unassociated {
                    out.extend(p[..3].iter().map(|&c| premul(c, p[3])));
                } else {
                    out.extend_from_slice(&p[..3]);
                }
            }
        }
        (ColorType::CMYK(8), DecodingResult::U8(v))
        | (ColorType::CMYKA(8), DecodingResult::U8(v)) => {
            need(v.len(), spp)?;
            for p in v.chunks_exact(spp).take(n) {
                let k = 255 - p[3] as u32;
                out.extend((0..3).map(|i| (k * (255 - p[i] as u32) / 255) as u8));
            }
        }
        (ct, _) => {
            return Err(refuse(format!("{ct:?}")));
        }
    }
    // Orientations 2-4 flip the stored rows as OpenCV does (1: as stored).
    let (hflip, vflip) = (matches!(orientation, 2 | 3), matches!(orientation, 3 | 4));
    if vflip {
        let row = 3 * w;
        for y in 0..h / 2 {
            let (a, b) = out.split_at_mut((h - 1 - y) * row);
            a[y * row..(y + 1) * row].swap_with_slice(&mut b[..row]);
        }
    }
    if hflip {
        for r in out.chunks_exact_mut(3 * w) {
            for x in 0..w / 2 {
                for c in 0..3 {
                    r.swap(3 * x + c, 3 * (w - 1 - x) + c);
                }
            }
        }
    }
    RgbImage::new(w, h, out).map_err(|e| e.to_string())
}

/// Planes `[spp][n]` as pixels `[n][spp]`.
fn interleave(img: DecodingResult, n: usize) -> Option<DecodingResult> {
    fn go<T: Copy>(v: Vec<T>, n: usize) -> Option<Vec<T>> {
        if n == 0 || !v.len().is_multiple_of(n) {
            return None;
        }
        let spp = v.len() / n;
        let mut out = Vec::with_capacity(v.len());
        for i in 0..n {
            out.extend((0..spp).map(|k| v[k * n + i]));
        }
        Some(out)
    }
    Some(match img {
        DecodingResult::U8(v) => DecodingResult::U8(go(v, n)?),
        DecodingResult::I8(v) => DecodingResult::I8(go(v, n)?),
        DecodingResult::U16(v) => DecodingResult::U16(go(v, n)?),
        _ => return None,
    })
}
