//! YUV4MPEG2 (`.y4m`): a text header line, then per frame a `FRAME` line and the planes.
//! The luma plane is the frame; the chroma planes are kept beside it ([`Original::Chroma`],
//! limited range unless the header says `XCOLORRANGE=FULL`, as ffmpeg writes it); an alpha
//! plane is dropped.

use super::yuv::Range;
use super::{Frame, FrameSource, Original, read_full};
use crate::{Error, Result};
use std::io::Read;

/// Chroma layout of a y4m stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Y4mColorspace {
    /// Horizontal and vertical chroma subsampling; `None` for mono.
    pub chroma: Option<(usize, usize)>,
    /// An extra full-size alpha plane (`C444alpha`).
    pub alpha: bool,
    /// Bits per sample (8..=16); above 8 each sample is 2 bytes, little-endian.
    pub bits: u32,
}

impl Y4mColorspace {
    fn parse(tag: &str) -> Option<Self> {
        let (base, bits) = match tag.find('p') {
            Some(i) if tag[i + 1..].chars().all(|c| c.is_ascii_digit()) && i + 1 < tag.len() => {
                (&tag[..i], tag[i + 1..].parse::<u32>().ok()?)
            }
            _ => (tag, 8),
        };
        if !(8..=16).contains(&bits) {
            return None;
        }
        let (chroma, alpha, bits) = match base {
            "420" | "420jpeg" | "420paldv" | "420mpeg2" => (Some((2, 2)), false, bits),
            "422" => (Some((2, 1)), false, bits),
            "444" => (Some((1, 1)), false, bits),
            "411" => (Some((4, 1)), false, bits),
            "444alpha" => (Some((1, 1)), true, bits),
            "mono" => (None, false, bits),
            "mono16" => (None, false, 16),
            _ => return None,
        };
        Some(Self {
            chroma,
            alpha,
            bits,
        })
    }

    /// Bytes of one frame (all planes) for a `w x h` picture, checked.
    fn frame_bytes(&self, w: usize, h: usize) -> Option<(usize, usize)> {
        let bps = if self.bits > 8 { 2 } else { 1 };
        let luma = w.checked_mul(h)?.checked_mul(bps)?;
        let mut total = luma;
        if let Some((sx, sy)) = self.chroma {
            let c = w
                .div_ceil(sx)
                .checked_mul(h.div_ceil(sy))?
                .checked_mul(bps)?;
            total = total.checked_add(c.checked_mul(2)?)?;
        }
        if self.alpha {
            total = total.checked_add(luma)?;
        }
        Some((luma, total))
    }
}

/// A YUV4MPEG2 reader over any byte stream (a file, or stdin for `ffmpeg ... -f yuv4mpegpipe -`).
pub struct Y4mReader<R: Read> {
    what: String,
    r: R,
    pub width: usize,
    pub height: usize,
    /// Frame rate (frames per second) from the `F` parameter (30 if absent).
    pub fps: f64,
    pub colorspace: Y4mColorspace,
    /// Sample levels (`XCOLORRANGE=FULL` in the header: full; else limited).
    pub range: Range,
    cs_tag: String,
    luma_bytes: usize,
    frame_bytes: usize,
    buf: Vec<u8>,
    next: usize,
    done: bool,
}

/// Read one `\n`-terminated line (at most `max` bytes). `Ok(None)` on EOF before any byte.
fn read_line(r: &mut impl Read, max: usize) -> std::io::Result<Option<(Vec<u8>, bool)>> {
    let mut line = Vec::new();
    let mut b = [0u8; 1];
    loop {
        let k = read_full(r, &mut b)?;
        if k == 0 {
            return Ok(if line.is_empty() {
                None
            } else {
                Some((line, false))
            });
        }
        if b[0] == b'\n' {
            return Ok(Some((line, true)));
        }
        line.push(b[0]);
        if line.len() > max {
            return Ok(Some((line, false)));
        }
    }
}

impl<R: Read> Y4mReader<R> {
    /// Parse the stream header. `what` names the stream in errors (a path or `stdin`).
    pub fn new(mut r: R, what: impl Into<String>) -> Result<Self> {
        let what = what.into();
        let io = |e| Error::io(&what, e);
        let (line, complete) = read_line(&mut r, 4096)
            .map_err(io)?
            .ok_or_else(|| Error::format(&what, "empty stream (no YUV4MPEG2 header)"))?;
        if !complete {
            return Err(Error::format(&what, "y4m header line is not terminated"));
        }
        let text = String::from_utf8_lossy(&line).into_owned();
        let mut tokens = text.split(' ').filter(|t| !t.is_empty());
        if tokens.next() != Some("YUV4MPEG2") {
            return Err(Error::format(
                &what,
                "not a YUV4MPEG2 stream (header must start with 'YUV4MPEG2 ')",
            ));
        }
        let (mut w, mut h, mut fps) = (None, None, 30.0);
        let mut cs_tag = "420jpeg".to_string();
        let mut range = Range::Limited;
        for t in tokens {
            // The first character is the key (a header that is not ASCII has replacement
            // characters here, several bytes long).
            let mut chars = t.chars();
            let key = chars.next();
            let val = chars.as_str();
            match key {
                Some('W') => w = val.parse::<usize>().ok(),
                Some('H') => h = val.parse::<usize>().ok(),
                Some('F') => {
                    let mut it = val.split(':');
                    let n = it.next().and_then(|s| s.parse::<f64>().ok());
                    let d = it.next().and_then(|s| s.parse::<f64>().ok());
                    match (n, d) {
                        (Some(n), Some(d)) if n > 0.0 && d > 0.0 => fps = n / d,
                        _ => return Err(Error::format(&what, format!("bad y4m frame rate {t:?}"))),
                    }
                }
                Some('C') => cs_tag = val.to_string(),
                Some('X') if val.eq_ignore_ascii_case("COLORRANGE=FULL") => range = Range::Full,
                _ => {} // I (interlacing), A (aspect), other X (comments) do not matter
            }
        }
        let (w, h) = match (w, h) {
            (Some(w), Some(h)) if w > 0 && h > 0 => (w, h),
            _ => {
                return Err(Error::format(
                    &what,
                    format!("y4m header lacks a valid W and H: {text:?}"),
                ));
            }
        };
        let colorspace = Y4mColorspace::parse(&cs_tag)
            .ok_or_else(|| Error::format(&what, format!("unsupported y4m colorspace C{cs_tag}")))?;
        let (luma_bytes, frame_bytes) = colorspace
            .frame_bytes(w, h)
            .filter(|&(_, t)| t <= 1 << 31)
            .ok_or_else(|| Error::format(&what, format!("y4m frame size {w}x{h} is too large")))?;
        Ok(Self {
            what,
            r,
            width: w,
            height: h,
            fps,
            colorspace,
            range,
            cs_tag,
            luma_bytes,
            frame_bytes,
            buf: vec![0; frame_bytes],
            next: 0,
            done: false,
        })
    }
}

impl<R: Read> FrameSource for Y4mReader<R> {
    fn next_frame(&mut self) -> Result<Option<Frame>> {
        if self.done {
            return Ok(None);
        }
        let index = self.next;
        self.done = true; // until this frame is complete
        let what = &self.what;
        let Some((line, complete)) =
            read_line(&mut self.r, 4096).map_err(|e| Error::io(what, e))?
        else {
            return Ok(None); // clean end between frames
        };
        if !line.starts_with(b"FRAME") {
            return Err(Error::format(
                what,
                format!(
                    "frame {index}: expected a FRAME header, got {:?}",
                    String::from_utf8_lossy(&line[..line.len().min(16)])
                ),
            ));
        }
        if !complete {
            return Err(Error::format(
                what,
                format!(
                    "truncated at frame {index}: FRAME header has no end ({index} complete frames were read)"
                ),
            ));
        }
        let got = read_full(&mut self.r, &mut self.buf).map_err(|e| Error::io(what, e))?;
        if got < self.frame_bytes {
            return Err(Error::format(
                what,
                format!(
                    "truncated at frame {index}: got {got} of {} bytes ({index} complete frames were read)",
                    self.frame_bytes
                ),
            ));
        }
        let bits = self.colorspace.bits;
        let to_8bit = |plane: &[u8]| -> Vec<u8> {
            if bits > 8 {
                plane
                    .chunks_exact(2)
                    .map(|c| (u16::from_le_bytes([c[0], c[1]]) >> (bits - 8)).min(255) as u8)
                    .collect()
            } else {
                plane.to_vec()
            }
        };
        let l = self.luma_bytes;
        let frame = Frame::of_stream(
            index,
            self.fps,
            self.width,
            self.height,
            to_8bit(&self.buf[..l]),
        );
        self.done = false;
        self.next += 1;
        Ok(Some(match self.colorspace.chroma {
            Some((sx, sy)) => {
                let c = (self.frame_bytes - l - if self.colorspace.alpha { l } else { 0 }) / 2;
                let original = Original::Chroma {
                    cb: to_8bit(&self.buf[l..l + c]),
                    cr: to_8bit(&self.buf[l + c..l + 2 * c]),
                    sx,
                    sy,
                    range: self.range,
                    converter: super::yuv::Converter::Ffmpeg,
                };
                frame.with_original(original, self.frame_bytes)
            }
            None => Frame {
                input_bytes: self.frame_bytes,
                ..frame
            },
        }))
    }

    fn describe(&self) -> String {
        format!(
            "y4m {} {}x{} C{} {:.3} fps",
            self.what, self.width, self.height, self.cs_tag, self.fps
        )
    }
    fn fps(&self) -> Option<f64> {
        Some(self.fps)
    }
}
