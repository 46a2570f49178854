//! Raw frames of a known size: planar I420 (what `libcamera-vid --codec yuv420 -o -` writes)
//! or 8-bit gray, back to back with no headers.

use super::{Frame, FrameSource, Original, RawFormat, read_full};
use crate::{Error, Result};
use std::io::Read;

/// Raw I420 or gray frames over any byte stream.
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
        let frame_bytes = match format {
            RawFormat::Gray => luma,
            RawFormat::I420 => luma + 2 * width.div_ceil(2) * height.div_ceil(2),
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
        let l = self.width * self.height;
        let frame = Frame::of_stream(
            index,
            self.fps,
            self.width,
            self.height,
            self.buf[..l].to_vec(),
        );
        Ok(Some(match self.format {
            RawFormat::Gray => frame,
            RawFormat::I420 => {
                let c = (self.frame_bytes - l) / 2;
                let original = Original::Chroma {
                    cb: self.buf[l..l + c].to_vec(),
                    cr: self.buf[l + c..].to_vec(),
                    sx: 2,
                    sy: 2,
                    range: super::yuv::Range::Limited,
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
