//! MJPEG: JPEG images back to back (optionally with bytes between them, such as multipart
//! boundaries). Frames are split by walking the JPEG marker structure, not by searching for
//! the EOI bytes: marker segments are skipped by their length (so an EXIF thumbnail's own
//! SOI/EOI cannot end the frame early), and entropy-coded data ends only at a marker that is
//! not a stuffed `FF 00`, a fill byte or a restart marker.

use super::{Frame, FrameSource, Original, SizeGuard};
use crate::{Error, Result};
use std::io::Read;

struct Bytes<R: Read> {
    r: R,
    buf: Box<[u8]>,
    pos: usize,
    len: usize,
}

impl<R: Read> Bytes<R> {
    fn new(r: R) -> Self {
        Self {
            r,
            buf: vec![0; 1 << 16].into_boxed_slice(),
            pos: 0,
            len: 0,
        }
    }
    #[inline]
    fn byte(&mut self) -> std::io::Result<Option<u8>> {
        if self.pos == self.len {
            loop {
                match self.r.read(&mut self.buf) {
                    Ok(0) => return Ok(None),
                    Ok(k) => {
                        self.pos = 0;
                        self.len = k;
                        break;
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => return Err(e),
                }
            }
        }
        let b = self.buf[self.pos];
        self.pos += 1;
        Ok(Some(b))
    }
}

/// Concatenated JPEGs over any byte stream, each decoded to gray.
pub struct MjpegReader<R: Read> {
    what: String,
    bytes: Bytes<R>,
    fps: f64,
    next: usize,
    done: bool,
    guard: SizeGuard,
}

/// At most this many bytes per JPEG (guards against a stream that never ends a frame).
const MAX_JPEG: usize = 256 << 20;

impl<R: Read> MjpegReader<R> {
    pub fn new(r: R, what: impl Into<String>, fps: f64) -> Self {
        Self {
            what: what.into(),
            bytes: Bytes::new(r),
            fps: if fps > 0.0 { fps } else { 30.0 },
            next: 0,
            done: false,
            guard: SizeGuard::default(),
        }
    }

    /// The next JPEG's bytes, SOI to EOI inclusive; `Ok(None)` when the stream ends
    /// before another SOI.
    pub fn next_jpeg(&mut self) -> Result<Option<Vec<u8>>> {
        let index = self.next;
        let what = self.what.clone();
        let io = |e| Error::io(&what, e);
        let trunc = |msg: &str| {
            Error::format(
                &what,
                format!("truncated at frame {index}: {msg} ({index} complete frames were read)"),
            )
        };
        // Find SOI (FF D8).
        let mut prev = 0u8;
        loop {
            match self.bytes.byte().map_err(io)? {
                None => return Ok(None),
                Some(0xD8) if prev == 0xFF => break,
                Some(b) => prev = b,
            }
        }
        let mut out = vec![0xFF, 0xD8];
        let mut in_scan = false;
        loop {
            if out.len() > MAX_JPEG {
                return Err(Error::format(
                    &what,
                    format!(
                        "frame {index}: JPEG larger than {MAX_JPEG} bytes without an end marker"
                    ),
                ));
            }
            let b = self
                .bytes
                .byte()
                .map_err(io)?
                .ok_or_else(|| trunc("stream ended inside a JPEG"))?;
            if b != 0xFF {
                if in_scan {
                    out.push(b);
                    continue;
                }
                return Err(Error::format(
                    &what,
                    format!(
                        "frame {index}: corrupt JPEG: expected a marker at byte {}, got {b:#04x}",
                        out.len()
                    ),
                ));
            }
            // A marker, a stuffed FF 00, or fill bytes.
            let mut code = 0xFF;
            while code == 0xFF {
                code = self
                    .bytes
                    .byte()
                    .map_err(io)?
                    .ok_or_else(|| trunc("stream ended inside a JPEG"))?;
            }
            if in_scan && (code == 0x00 || (0xD0..=0xD7).contains(&code)) {
                out.extend_from_slice(&[0xFF, code]);
                continue;
            }
            out.extend_from_slice(&[0xFF, code]);
            match code {
                0xD9 => {
                    self.next += 1;
                    return Ok(Some(out));
                }
                0xD8 => {
                    return Err(Error::format(
                        &what,
                        format!(
                            "frame {index}: corrupt JPEG: a new start-of-image before the end of the previous one"
                        ),
                    ));
                }
                0x01 | 0xD0..=0xD7 => {} // standalone markers
                _ => {
                    let hi = self
                        .bytes
                        .byte()
                        .map_err(io)?
                        .ok_or_else(|| trunc("stream ended inside a marker"))?;
                    let lo = self
                        .bytes
                        .byte()
                        .map_err(io)?
                        .ok_or_else(|| trunc("stream ended inside a marker"))?;
                    let len = u16::from_be_bytes([hi, lo]) as usize;
                    if len < 2 {
                        return Err(Error::format(
                            &what,
                            format!(
                                "frame {index}: corrupt JPEG: marker {code:#04x} has length {len}"
                            ),
                        ));
                    }
                    out.extend_from_slice(&[hi, lo]);
                    for _ in 0..len - 2 {
                        let b = self
                            .bytes
                            .byte()
                            .map_err(io)?
                            .ok_or_else(|| trunc("stream ended inside a marker segment"))?;
                        out.push(b);
                    }
                    in_scan = code == 0xDA;
                }
            }
        }
    }
}

impl<R: Read> FrameSource for MjpegReader<R> {
    fn next_frame(&mut self) -> Result<Option<Frame>> {
        if self.done {
            return Ok(None);
        }
        self.done = true;
        let index = self.next;
        let Some(jpeg) = self.next_jpeg()? else {
            return Ok(None);
        };
        let (w, h, data) = decode_gray(&jpeg, &self.what, index)?;
        self.guard
            .check(&format!("{} frame {index}", self.what), w, h)?;
        self.done = false;
        let len = jpeg.len();
        Ok(Some(
            Frame::of_stream(index, self.fps, w, h, data)
                .with_original(jpeg_original(std::sync::Arc::new(jpeg)), len),
        ))
    }

    fn describe(&self) -> String {
        format!("mjpeg {}", self.what)
    }
}

/// A stream's JPEG frame as the frame's [`Original`].
pub(crate) fn jpeg_original(jpeg: std::sync::Arc<Vec<u8>>) -> Original {
    Original::Encoded {
        bytes: jpeg,
        ext: "jpg".to_string(),
        stream: true,
    }
}

/// One JPEG frame of a stream (`what`, frame `index`) as 8-bit gray: (width, height, luma).
/// A frame without Huffman tables gets the standard ones
/// ([`crate::yolo::jpeg::with_default_huffman`]); progressive and multi-scan frames go
/// through twinchange's decoder ([`crate::yolo::jpeg::decode_image`]), baseline ones through
/// the `image` crate's faster one.
pub(crate) fn decode_gray(
    jpeg: &[u8],
    what: &str,
    index: usize,
) -> Result<(usize, usize, Vec<u8>)> {
    if !jpeg.starts_with(&[0xFF, 0xD8]) {
        return Err(Error::format(
            what,
            format!("frame {index}: cannot decode JPEG: no SOI marker"),
        ));
    }
    let img = crate::yolo::jpeg::decode_image(jpeg, false)
        .map_err(|e| Error::format(what, format!("frame {index}: cannot decode JPEG: {e}")))?;
    let gray = img.to_luma8();
    let (w, h) = (gray.width() as usize, gray.height() as usize);
    Ok((w, h, gray.into_raw()))
}
