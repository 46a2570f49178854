//! Animated GIF as a video, as ultralytics' detect.py takes it (`cv2.VideoCapture`, i.e.
//! ffmpeg): every frame composited over the ones before by its disposal method (the `image`
//! crate's GIF decoder), transparent pixels showing what lies below, where nothing does
//! white (ffmpeg's default `trans_color`), RGB with the alpha dropped. (ffmpeg fills the
//! area a frame disposes to the background with the palette's background colour when that
//! frame has no transparent colour; here it is white too.) Timestamps from the frame delays; a delay under 20 ms counts as 100 ms, as
//! ffmpeg's GIF demuxer and browsers treat it.

use super::{Frame, FrameSource, Original};
use crate::{Error, Result};
use image::AnimationDecoder;
use std::io::Cursor;

/// Largest GIF canvas accepted (pixels), before any frame is decoded: each frame is
/// composited at full size (40 M pixels: 160 MB of RGBA).
const MAX_PIXELS: u64 = 40_000_000;

/// The frames of a GIF held in memory.
pub struct GifReader {
    what: String,
    frames: image::Frames<'static>,
    width: usize,
    height: usize,
    file_bytes: usize,
    next: usize,
    time_ms: u64,
    done: bool,
}

/// Whether `bytes` start as a GIF file does.
pub fn is_gif(bytes: &[u8]) -> bool {
    bytes.starts_with(b"GIF87a") || bytes.starts_with(b"GIF89a")
}

impl GifReader {
    /// Open the GIF `bytes` (`what` names it in errors).
    pub fn new(bytes: Vec<u8>, what: impl Into<String>) -> Result<Self> {
        let what = what.into();
        let file_bytes = bytes.len();
        if !is_gif(&bytes) {
            return Err(Error::format(
                &what,
                "not a GIF file (no GIF87a / GIF89a signature)",
            ));
        }
        let dec = image::codecs::gif::GifDecoder::new(Cursor::new(bytes))
            .map_err(|e| Error::format(&what, format!("cannot read GIF: {e}")))?;
        let (w, h) = image::ImageDecoder::dimensions(&dec);
        if w == 0 || h == 0 || u64::from(w) * u64::from(h) > MAX_PIXELS {
            return Err(Error::format(
                &what,
                format!("GIF canvas of {w}x{h} pixels"),
            ));
        }
        Ok(Self {
            what,
            frames: dec.into_frames(),
            width: w as usize,
            height: h as usize,
            file_bytes,
            next: 0,
            time_ms: 0,
            done: false,
        })
    }
}

impl FrameSource for GifReader {
    fn next_frame(&mut self) -> Result<Option<Frame>> {
        if self.done {
            return Ok(None);
        }
        let index = self.next;
        let Some(f) = self.frames.next() else {
            self.done = true;
            return Ok(None);
        };
        let f = f.map_err(|e| {
            self.done = true;
            Error::format(
                &self.what,
                format!("frame {index}: {e} ({index} complete frames were read)"),
            )
        })?;
        let (num, den) = f.delay().numer_denom_ms();
        let delay = u64::from(num.checked_div(den).unwrap_or(0));
        let rgba = f.into_buffer();
        if (rgba.width() as usize, rgba.height() as usize) != (self.width, self.height) {
            self.done = true;
            return Err(Error::format(
                &self.what,
                format!("frame {index} is not the size of the canvas"),
            ));
        }
        // A pixel no frame has painted (transparent, or disposed to the background) is
        // ffmpeg's `trans_color`, 0x00ffffff: white once cv2 drops the alpha. The luma as
        // image folders compute it.
        let mut rgba = rgba;
        for p in rgba.pixels_mut().filter(|p| p.0[3] == 0) {
            p.0 = [255, 255, 255, 0];
        }
        let img = image::DynamicImage::ImageRgb8(image::DynamicImage::ImageRgba8(rgba).into_rgb8());
        let gray = img.to_luma8().into_raw();
        let rgb = img.into_rgb8().into_raw();
        let timestamp = self.time_ms as f64 / 1000.0;
        self.time_ms += if delay < 20 { 100 } else { delay };
        self.next += 1;
        let mut frame = Frame::of_stream(index, 1.0, self.width, self.height, gray).with_original(
            Original::Rgb(rgb),
            if index == 0 { self.file_bytes } else { 0 },
        );
        frame.timestamp = timestamp;
        Ok(Some(frame))
    }

    fn describe(&self) -> String {
        format!("gif {} {}x{}", self.what, self.width, self.height)
    }
}
