//! Raw frames of a known size, back to back with no headers: planar I420 (what
//! `libcamera-vid --codec yuv420 -o -` writes), semi-planar NV12, packed YUYV 4:2:2 (USB
//! webcams, `ffmpeg -f v4l2 ... -f rawvideo -`) or 8-bit gray. YUV frames keep their chroma
//! ([`Original::Chroma`], limited range).

use super::{Frame, FrameSource, Original, RawFormat, read_full};
use crate::{Error, Result};
use std::io::Read;

/// Raw I420, NV12, YUYV or gray frames over any byte stream.
pub struct RawReader<R: Read> {
    what: String,
    r: R,
    width: usize,
    height: usize,
    format: RawFormat,
    fps: f64,
    frame_bytes: usize,
    buf: Vec<u8>,
    next: usize,
    done: bool,
}

impl<R: Read> RawReader<R> {
    pub fn new(
        r: R,
        what: impl Into<String>,
        width: usize,
        height: usize,
        format: RawFormat,
        fps: f64,
    ) -> Result<Self> {
        let what = what.into();
        if width == 0 || height == 0 {
            return Err(Error::invalid(format!(
                "{what}: raw frames need --width and --height above 0"
            )));
        }
        let luma = width
            .checked_mul(height)
            .filter(|&n| n <= 1 << 30)
            .ok_or_else(|| {
                Error::invalid(format!("{what}: frame size {width}x{height} is too large"))
            })?;
        if format == RawFormat::Yuyv && width % 2 == 1 {
            return Err(Error::invalid(format!(
                "{what}: YUYV frames have an even width (two pixels per Y U Y V group), got {width}"
            )));
        }
        let frame_bytes = match format {
            RawFormat::Gray => luma,
            RawFormat::I420 | RawFormat::Nv12 => luma + 2 * width.div_ceil(2) * height.div_ceil(2),
            RawFormat::Yuyv => 2 * luma,
        };
        Ok(Self {
            what,
            r,
            width,
            height,
            format,
            fps: if fps > 0.0 { fps } else { 30.0 },
            frame_bytes,
            buf: vec![0; frame_bytes],
            next: 0,
            done: false,
        })
    }
}

impl<R: Read> FrameSource for RawReader<R> {
    fn next_frame(&mut self) -> Result<Option<Frame>> {
        if self.done {
            return Ok(None);
        }
        let index = self.next;
        self.done = true;
        let got = read_full(&mut self.r, &mut self.buf).map_err(|e| Error::io(&self.what, e))?;
        if got == 0 {
            return Ok(None);
        }
        if got < self.frame_bytes {
            return Err(Error::format(
                &self.what,
                format!(
                    "truncated at frame {index}: got {got} of {} bytes of a {}x{} {} frame ({index} complete frames were read)",
                    self.frame_bytes,
                    self.width,
                    self.height,
                    self.format.name()
                ),
            ));
        }
        self.done = false;
        self.next += 1;
        let (l, b) = (self.width * self.height, &self.buf[..]);
        // (luma, cb, cr, horizontal and vertical chroma subsampling)
        let (y, planes) = match self.format {
            RawFormat::Gray => (b[..l].to_vec(), None),
            RawFormat::I420 => {
                let c = (self.frame_bytes - l) / 2;
                let (cb, cr) = (b[l..l + c].to_vec(), b[l + c..].to_vec());
                (b[..l].to_vec(), Some((cb, cr, 2, 2)))
            }
            RawFormat::Nv12 => {
                let uv = &b[l..];
                let cb = uv.iter().step_by(2).copied().collect();
                let cr = uv.iter().skip(1).step_by(2).copied().collect();
                (b[..l].to_vec(), Some((cb, cr, 2, 2)))
            }
            RawFormat::Yuyv => {
                let y = b.iter().step_by(2).copied().collect();
                let cb = b.iter().skip(1).step_by(4).copied().collect();
                let cr = b.iter().skip(3).step_by(4).copied().collect();
                (y, Some((cb, cr, 2, 1)))
            }
        };
        let frame = Frame::of_stream(index, self.fps, self.width, self.height, y);
        Ok(Some(match planes {
            None => frame,
            Some((cb, cr, sx, sy)) => {
                let original = Original::Chroma {
                    cb,
                    cr,
                    sx,
                    sy,
                    range: super::yuv::Range::Limited,
                    converter: super::yuv::Converter::OpenCv,
                };
                frame.with_original(original, self.frame_bytes)
            }
        }))
    }

    fn describe(&self) -> String {
        format!(
            "raw {} {} {}x{} {:.3} fps",
            self.format.name(),
            self.what,
            self.width,
            self.height,
            self.fps
        )
    }
}
