//! Image loading as ultralytics' `cv2.imread(path)` sees it: 3-channel 8-bit colour, EXIF
//! orientation applied, alpha dropped (not blended), gray replicated, 16-bit samples reduced
//! by `v >> 8` (what OpenCV's PNG reader does without IMREAD_ANYDEPTH). Kept here as RGB.

use crate::{Error, Result};
use image::{DynamicImage, ImageDecoder, ImageReader};
use std::path::Path;

/// An 8-bit RGB image, row-major HWC.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

/// Largest accepted image side and pixel count (a 20000x20000 RGB image is 1.2 GB).
pub const MAX_SIDE: usize = 65535;
pub const MAX_PIXELS: usize = 400_000_000;

/// Why a WebP file is truncated, if it is: shorter than its RIFF header says. libwebp (and so
/// cv2.imread and PIL) refuses such a file, while `image-webp` decodes a lossy file missing
/// its last bytes as if they were zeros. `None` for a whole file (or not a WebP).
pub(crate) fn webp_truncation(bytes: &[u8]) -> Option<String> {
    if bytes.len() < 12 || &bytes[..4] != b"RIFF" || &bytes[8..12] != b"WEBP" {
        return None;
    }
    let n = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]) as u64 + 8;
    (n > bytes.len() as u64).then(|| {
        format!(
            "truncated WebP: its RIFF header says {n} bytes, the file has {}",
            bytes.len()
        )
    })
}

impl RgbImage {
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<RgbImage> {
        let n = width
            .checked_mul(height)
            .and_then(|p| p.checked_mul(3))
            .ok_or_else(|| Error::invalid("image size overflows"))?;
        if n != data.len() {
            return Err(Error::shape("RGB image data", n, data.len()));
        }
        Ok(RgbImage {
            width,
            height,
            data,
        })
    }

    /// Load a JPEG, PNG (8/16-bit, gray, gray+alpha, RGB, RGBA, palette), BMP, WebP (lossy
    /// or lossless, alpha dropped; `image-webp` gives libwebp's pixels, as cv2) or TIFF (see
    /// [`super::tiff`]) file.
    pub fn open(path: impl AsRef<Path>) -> Result<RgbImage> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::decode(&path.display().to_string(), &bytes)
    }

    /// Decode an in-memory image file; `label` names it in errors.
    pub fn decode(label: &str, bytes: &[u8]) -> Result<RgbImage> {
        // A JPEG without Huffman tables (a Motion JPEG frame saved as is) gets the standard
        // ones, as libjpeg-turbo (and so cv2.imread) supplies them.
        let fixed = super::jpeg::with_default_huffman(bytes);
        let bytes = fixed.as_deref().unwrap_or(bytes);
        if super::tiff::is_tiff(bytes) {
            return super::tiff::decode_tiff(label, bytes);
        }
        let fmt = image::guess_format(bytes).map_err(|_| {
            Error::format(
                label,
                "not a recognised image file (expected JPEG, PNG, BMP, WebP or TIFF)",
            )
        })?;
        if !matches!(
            fmt,
            image::ImageFormat::Jpeg
                | image::ImageFormat::Png
                | image::ImageFormat::Bmp
                | image::ImageFormat::WebP
        ) {
            return Err(Error::format(
                label,
                format!("{fmt:?} images are not supported (JPEG, PNG, BMP, WebP, TIFF)"),
            ));
        }
        if let Some(e) = webp_truncation(bytes) {
            return Err(Error::format(label, e));
        }
        let mut reader = ImageReader::with_format(std::io::Cursor::new(bytes), fmt);
        let mut limits = image::Limits::default();
        limits.max_image_width = Some(MAX_SIDE as u32);
        limits.max_image_height = Some(MAX_SIDE as u32);
        limits.max_alloc = Some(3 * 1024 * 1024 * 1024);
        reader.limits(limits);
        let mut decoder = reader
            .into_decoder()
            .map_err(|e| Error::format(label, format!("cannot decode: {e}")))?;
        let (w, h) = decoder.dimensions();
        if w == 0 || h == 0 {
            return Err(Error::format(label, "image has zero width or height"));
        }
        if (w as usize).saturating_mul(h as usize) > MAX_PIXELS {
            return Err(Error::format(
                label,
                format!("image is {w}x{h}, more than {MAX_PIXELS} pixels"),
            ));
        }
        let orientation = decoder.orientation().ok();
        let mut img = if fmt == image::ImageFormat::Jpeg {
            // libjpeg-turbo-exact for baseline files (what cv2.imread gives).
            match super::jpeg::decode(bytes).map_err(|e| Error::format(label, e))? {
                Some((w, h, rgb)) => {
                    drop(decoder);
                    DynamicImage::ImageRgb8(
                        image::RgbImage::from_raw(w as u32, h as u32, rgb)
                            .ok_or_else(|| Error::format(label, "JPEG size mismatch"))?,
                    )
                }
                None => DynamicImage::from_decoder(decoder)
                    .map_err(|e| Error::format(label, format!("cannot decode: {e}")))?,
            }
        } else {
            DynamicImage::from_decoder(decoder)
                .map_err(|e| Error::format(label, format!("cannot decode: {e}")))?
        };
        if let Some(o) = orientation {
            img.apply_orientation(o);
        }
        Ok(match img {
            // Already what cv2 gives (every JPEG the decoder here takes): no copy.
            DynamicImage::ImageRgb8(b) => RgbImage {
                width: b.width() as usize,
                height: b.height() as usize,
                data: b.into_raw(),
            },
            other => Self::from_dynamic(&other),
        })
    }

    /// Convert any decoded image to 8-bit RGB the way cv2.imread(IMREAD_COLOR) does.
    pub fn from_dynamic(img: &DynamicImage) -> RgbImage {
        let (w, h) = (img.width() as usize, img.height() as usize);
        let mut data = Vec::with_capacity(w * h * 3);
        match img {
            DynamicImage::ImageRgb8(b) => data.extend_from_slice(b.as_raw()),
            DynamicImage::ImageRgba8(b) => {
                for p in b.as_raw().chunks_exact(4) {
                    data.extend_from_slice(&p[..3]);
                }
            }
            DynamicImage::ImageLuma8(b) => {
                for &v in b.as_raw() {
                    data.extend_from_slice(&[v, v, v]);
                }
            }
            DynamicImage::ImageLumaA8(b) => {
                for p in b.as_raw().chunks_exact(2) {
                    data.extend_from_slice(&[p[0], p[0], p[0]]);
                }
            }
            DynamicImage::ImageRgb16(b) => data.extend(b.as_raw().iter().map(|&v| (v >> 8) as u8)),
            DynamicImage::ImageRgba16(b) => {
                for p in b.as_raw().chunks_exact(4) {
                    data.extend(p[..3].iter().map(|&v| (v >> 8) as u8));
                }
            }
            DynamicImage::ImageLuma16(b) => {
                for &v in b.as_raw() {
                    let v = (v >> 8) as u8;
                    data.extend_from_slice(&[v, v, v]);
                }
            }
            DynamicImage::ImageLumaA16(b) => {
                for p in b.as_raw().chunks_exact(2) {
                    let v = (p[0] >> 8) as u8;
                    data.extend_from_slice(&[v, v, v]);
                }
            }
            other => data.extend_from_slice(other.to_rgb8().as_raw()),
        }
        RgbImage {
            width: w,
            height: h,
            data,
        }
    }

    /// Save as PNG or JPEG (by extension).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let buf =
            image::RgbImage::from_raw(self.width as u32, self.height as u32, self.data.clone())
                .ok_or_else(|| Error::invalid("image buffer size does not match its dimensions"))?;
        buf.save(path)
            .map_err(|e| Error::io(path, std::io::Error::other(e.to_string())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sixteen_bit_gray_is_truncated_like_opencv() {
        let img =
            image::ImageBuffer::<image::Luma<u16>, _>::from_raw(3, 1, vec![383u16, 51_328, 65_535])
                .unwrap();
        let rgb = RgbImage::from_dynamic(&DynamicImage::ImageLuma16(img));
        assert_eq!(rgb.data, vec![1, 1, 1, 200, 200, 200, 255, 255, 255]);
    }

    #[test]
    fn rejects_non_images_and_truncated_files() {
        assert!(RgbImage::decode("x.txt", b"hello world, not an image").is_err());
        let mut png = Vec::new();
        let img = image::RgbImage::from_pixel(64, 64, image::Rgb([1, 2, 3]));
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let ok = RgbImage::decode("ok.png", &png).unwrap();
        assert_eq!(
            (ok.width, ok.height, &ok.data[..3]),
            (64, 64, &[1u8, 2, 3][..])
        );
        assert!(RgbImage::decode("cut.png", &png[..png.len() / 2]).is_err());
    }
}
