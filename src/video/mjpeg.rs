//! MJPEG: JPEG images back to back (optionally with bytes between them, such as multipart
//! boundaries). Frames are split by walking the JPEG marker structure, not by searching for
//! the EOI bytes: marker segments are skipped by their length (so an EXIF thumbnail's own
//! SOI/EOI cannot end the frame early), and entropy-coded data ends only at a marker that is
//! not a stuffed `FF 00`, a fill byte or a restart marker.

use super::{Frame, FrameSource, SizeGuard};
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
        Ok(Some(Frame {
            index,
            name: Frame::stream_name(index),
            timestamp: index as f64 / self.fps,
            width: w,
            height: h,
            data,
        }))
    }

    fn describe(&self) -> String {
        format!("mjpeg {}", self.what)
    }
}

/// One JPEG frame of a stream (`what`, frame `index`) as 8-bit gray: (width, height, luma).
/// A frame without Huffman tables gets the standard ones ([`with_default_huffman`]).
pub(crate) fn decode_gray(
    jpeg: &[u8],
    what: &str,
    index: usize,
) -> Result<(usize, usize, Vec<u8>)> {
    let fixed = with_default_huffman(jpeg);
    let jpeg = fixed.as_deref().unwrap_or(jpeg);
    let img = image::load_from_memory_with_format(jpeg, image::ImageFormat::Jpeg)
        .map_err(|e| Error::format(what, format!("frame {index}: cannot decode JPEG: {e}")))?;
    let gray = img.to_luma8();
    let (w, h) = (gray.width() as usize, gray.height() as usize);
    Ok((w, h, gray.into_raw()))
}

/// (class and id, code counts per length, symbols) of the four tables of ITU-T T.81 Annex
/// K.3: DC and AC, luminance and chrominance.
const STD_HUFFMAN: [(u8, [u8; 16], &[u8]); 4] = [
    (
        0x00,
        [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0],
        &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
    ),
    (
        0x01,
        [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0],
        &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
    ),
    (
        0x10,
        [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 0x7d],
        &[
            0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51,
            0x61, 0x07, 0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42, 0xb1, 0xc1,
            0x15, 0x52, 0xd1, 0xf0, 0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0a, 0x16, 0x17, 0x18,
            0x19, 0x1a, 0x25, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39,
            0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57,
            0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75,
            0x76, 0x77, 0x78, 0x79, 0x7a, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92,
            0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7,
            0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3,
            0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8,
            0xd9, 0xda, 0xe1, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf1, 0xf2,
            0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa,
        ],
    ),
    (
        0x11,
        [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 0x77],
        &[
            0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07,
            0x61, 0x71, 0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xa1, 0xb1, 0xc1, 0x09,
            0x23, 0x33, 0x52, 0xf0, 0x15, 0x62, 0x72, 0xd1, 0x0a, 0x16, 0x24, 0x34, 0xe1, 0x25,
            0xf1, 0x17, 0x18, 0x19, 0x1a, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x35, 0x36, 0x37, 0x38,
            0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56,
            0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74,
            0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89,
            0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5,
            0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba,
            0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6,
            0xd7, 0xd8, 0xd9, 0xda, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf2,
            0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa,
        ],
    ),
];

/// `jpeg` with the standard Huffman tables inserted before its scan, if it defines none:
/// Motion JPEG frames from many webcams and capture cards (the "AVI1" convention) leave them
/// out and rely on the decoder knowing them, as ffmpeg's `mjpeg2jpeg` does. `None` when the
/// frame has tables of its own (or its markers cannot be walked: the decoder reports that).
pub(crate) fn with_default_huffman(jpeg: &[u8]) -> Option<Vec<u8>> {
    if !jpeg.starts_with(&[0xFF, 0xD8]) {
        return None;
    }
    let mut i = 2;
    let sos = loop {
        while jpeg.get(i) == Some(&0xFF) && jpeg.get(i + 1) == Some(&0xFF) {
            i += 1;
        }
        if jpeg.get(i) != Some(&0xFF) {
            return None;
        }
        match *jpeg.get(i + 1)? {
            0xC4 => return None,
            0xDA => break i,
            0x01 | 0xD0..=0xD7 => i += 2,
            _ => {
                let len = u16::from_be_bytes([*jpeg.get(i + 2)?, *jpeg.get(i + 3)?]) as usize;
                if len < 2 {
                    return None;
                }
                i += 2 + len;
            }
        }
    };
    let mut body = Vec::new();
    for (class_id, counts, symbols) in &STD_HUFFMAN {
        body.push(*class_id);
        body.extend_from_slice(counts);
        body.extend_from_slice(symbols);
    }
    let mut out = Vec::with_capacity(jpeg.len() + body.len() + 4);
    out.extend_from_slice(&jpeg[..sos]);
    out.extend_from_slice(&[0xFF, 0xC4]);
    out.extend_from_slice(&((body.len() + 2) as u16).to_be_bytes());
    out.extend_from_slice(&body);
    out.extend_from_slice(&jpeg[sos..]);
    Some(out)
}
