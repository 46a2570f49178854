//! Frame sources for motion detection: every source yields 8-bit gray [`Frame`]s with an
//! index, a name (used to name the masks written for it) and a timestamp, and keeps what it
//! has of the frame's colour ([`Original`]: the frame's own image file, or its chroma planes)
//! so that a frame the pipeline keeps is stored as the camera sent it ([`Frame::kept_file`]).
//!
//! | source | what |
//! | --- | --- |
//! | [`ImageFolder`] | a folder of PNG/JPEG/BMP/WebP/TIFF/PGM/PPM images, sorted by file name |
//! | [`Y4mReader`] | YUV4MPEG2 (`ffmpeg -f yuv4mpegpipe`), file or stdin; C420*/C422/C444/C411/mono, 8 to 16 bits |
//! | [`RawReader`] | raw I420 (`libcamera-vid --codec yuv420`), NV12, YUYV or gray frames of a given size |
//! | [`MjpegReader`] | concatenated JPEGs (MJPEG), split on the JPEG marker structure |
//! | [`AviReader`] | AVI files of Motion JPEG (webcams, IP cameras, OpenCV's `MJPG` writer), OpenDML too |
//! | [`AviWriter`] | (the other way) writes Motion JPEG AVI, OpenDML past 1 GiB: `detect`'s annotated videos |
//! | [`GifReader`] | animated GIF, frames composited as ffmpeg (`cv2.VideoCapture`) shows them |
//! | [`SyntheticSource`] | the built-in procedurally generated clip with ground truth ([`synthetic`]) |
//!
//! [`open`] picks one from a path (`-` is stdin) and [`InputOptions`].
//!
//! A source that fails part-way (a truncated stream, a corrupt image, a frame of another size)
//! returns every frame before the failure and then an [`crate::Error`] naming the frame.

mod avi;
mod avi_write;
mod folder;
mod gif;
mod mjpeg;
mod open;
mod raw;
pub mod synthetic;
mod y4m;
pub mod yuv;

pub use avi::AviReader;
pub use avi_write::AviWriter;
pub use folder::ImageFolder;
pub use gif::{GifReader, is_gif};
pub use mjpeg::MjpegReader;
pub use open::{InputOptions, RawFormat, open};
pub use raw::RawReader;
pub use synthetic::{SyntheticClip, SyntheticSource};
pub use y4m::Y4mReader;

use crate::Result;
use std::borrow::Cow;
use std::sync::Arc;

/// What a source keeps of a frame besides its luma.
#[derive(Clone, Debug)]
pub enum Original {
    /// The frame's own encoded image: a file of an image folder, a JPEG of an MJPEG stream or
    /// AVI (`stream`; shared with the source, not copied), stored under `ext` (`jpg`, `png`,
    /// ...).
    Encoded {
        bytes: Arc<Vec<u8>>,
        ext: String,
        stream: bool,
    },
    /// Decoded RGB (`width * height * 3` bytes) of a frame that has no file of its own: a
    /// GIF's frame composited over the ones before.
    Rgb(Vec<u8>),
    /// The chroma planes of a YUV frame (y4m, raw I420 / NV12 / YUYV), 8-bit (reduced as the luma is), each
    /// `width.div_ceil(sx) x height.div_ceil(sy)`.
    Chroma {
        cb: Vec<u8>,
        cr: Vec<u8>,
        sx: usize,
        sy: usize,
        range: yuv::Range,
        /// Whose arithmetic makes it RGB: ffmpeg's for y4m streams, OpenCV's for camera
        /// formats.
        converter: yuv::Converter,
    },
}

/// One gray frame.
#[derive(Clone, Debug)]
pub struct Frame {
    /// 0-based position in the stream.
    pub index: usize,
    /// Name for outputs derived from this frame: the file stem for image folders
    /// (`in000123` for `in000123.jpg`), `frame000123` for streams.
    pub name: String,
    /// Seconds since the first frame (from the stream's frame rate, or `index / fps`).
    pub timestamp: f64,
    pub width: usize,
    pub height: usize,
    /// Row-major 8-bit luma, `width * height` bytes.
    pub data: Vec<u8>,
    /// The frame's colour as the source had it; `None` for gray sources.
    pub original: Option<Original>,
    /// Bytes the frame took in its input (its file or JPEG, all its YUV planes, its luma).
    pub input_bytes: usize,
}

impl Frame {
    /// The name a stream frame gets: `frame000123`.
    pub fn stream_name(index: usize) -> String {
        format!("frame{index:06}")
    }

    /// Frame `index` of a stream at `fps` frames per second: named [`Frame::stream_name`],
    /// timestamped `index / fps`.
    /// A gray frame's `input_bytes` are its luma's; [`Frame::with_original`] sets them.
    pub fn of_stream(index: usize, fps: f64, width: usize, height: usize, data: Vec<u8>) -> Frame {
        Frame {
            index,
            name: Frame::stream_name(index),
            timestamp: index as f64 / fps,
            width,
            height,
            input_bytes: data.len(),
            data,
            original: None,
        }
    }

    /// The frame with its colour `original`, which took `input_bytes` in the input.
    pub fn with_original(mut self, original: Original, input_bytes: usize) -> Frame {
        self.original = Some(original);
        self.input_bytes = input_bytes;
        self
    }

    /// The frame in colour, as the detector reads its [`Frame::kept_file`]: the image decoded
    /// as `detect` decodes a file (cv2's pixels), YUV converted by [`yuv::to_rgb`], gray
    /// replicated into three channels (as cv2.imread reads a gray file in colour).
    pub fn to_rgb(&self) -> Result<crate::yolo::RgbImage> {
        let data = match &self.original {
            Some(Original::Encoded { bytes, ext, .. }) => {
                return crate::yolo::RgbImage::decode(&format!("{}.{ext}", self.name), bytes);
            }
            Some(Original::Chroma {
                cb,
                cr,
                sx,
                sy,
                range,
                converter,
            }) => yuv::to_rgb(
                &yuv::Planes {
                    y: &self.data,
                    cb,
                    cr,
                    width: self.width,
                    height: self.height,
                    sx: *sx,
                    sy: *sy,
                },
                *range,
                *converter,
            )?,
            Some(Original::Rgb(rgb)) => rgb.clone(),
            None => yuv::gray_to_rgb(&self.data),
        };
        crate::yolo::RgbImage::new(self.width, self.height, data)
    }

    /// The frame in colour as `cv2.VideoCapture` gives it from its stream, which is what
    /// detect.py detects on in a video: a Motion JPEG frame (MJPEG stream or AVI) decoded as
    /// ffmpeg decodes it ([`crate::yolo::jpeg::decode_ffmpeg`]: its IDCT, the planes made RGB
    /// by libswscale's converter, no EXIF rotation), bit-exact for baseline 4:2:0 and 4:2:2
    /// frames of even height and gray ones, within a level for 4:4:4; other frames (and
    /// every other source) as [`Frame::to_rgb`]. A kept frame's file is still the JPEG itself,
    /// which detect.py reads as an image, i.e. as [`Frame::to_rgb`] does.
    pub fn video_rgb(&self) -> Result<crate::yolo::RgbImage> {
        if let Some(Original::Encoded {
            bytes,
            stream: true,
            ..
        }) = &self.original
        {
            let fixed = crate::yolo::jpeg::with_default_huffman(bytes);
            let jpeg = fixed.as_deref().unwrap_or(bytes);
            if let Ok(Some(p)) = crate::yolo::jpeg::decode_ffmpeg(jpeg) {
                let data = match &p.chroma {
                    None => Some(yuv::gray_to_rgb(&p.y)),
                    // libswscale's unscaled converter, or 4:4:4, where its scaler is within
                    // a level of the JFIF tables.
                    Some(c)
                        if yuv::swscale_unscaled(c.sx, c.sy, p.height)
                            || (c.sx, c.sy) == (1, 1) =>
                    {
                        Some(yuv::to_rgb(
                            &yuv::Planes {
                                y: &p.y,
                                cb: &c.cb,
                                cr: &c.cr,
                                width: p.width,
                                height: p.height,
                                sx: c.sx,
                                sy: c.sy,
                            },
                            yuv::Range::Full,
                            yuv::Converter::Ffmpeg,
                        )?)
                    }
                    Some(_) => None,
                };
                if let Some(data) = data {
                    return crate::yolo::RgbImage::new(p.width, p.height, data);
                }
            }
        }
        self.to_rgb()
    }

    /// The file to store when this frame is kept, and its extension: the frame's own image
    /// as it came (a Motion JPEG frame without Huffman tables gets the standard ones, so that
    /// any decoder reads it), YUV frames converted to RGB ([`yuv::to_rgb`]) as a PNG, gray
    /// frames as a gray PNG.
    pub fn kept_file(&self) -> Result<(Cow<'_, [u8]>, &str)> {
        let png = |data: &[u8], color| -> Result<Vec<u8>> {
            use image::ImageEncoder;
            let mut out = Vec::new();
            image::codecs::png::PngEncoder::new(&mut out)
                .write_image(data, self.width as u32, self.height as u32, color)
                .map_err(|e| crate::Error::format("png encoder", e))?;
            Ok(out)
        };
        match &self.original {
            Some(Original::Encoded { bytes, ext, .. }) => {
                Ok(match crate::yolo::jpeg::with_default_huffman(bytes) {
                    Some(fixed) => (Cow::Owned(fixed), ext.as_str()),
                    None => (Cow::Borrowed(&bytes[..]), ext.as_str()),
                })
            }
            Some(Original::Chroma { .. } | Original::Rgb(_)) => {
                let rgb = self.to_rgb()?;
                Ok((
                    Cow::Owned(png(&rgb.data, image::ExtendedColorType::Rgb8)?),
                    "png",
                ))
            }
            None => Ok((
                Cow::Owned(png(&self.data, image::ExtendedColorType::L8)?),
                "png",
            )),
        }
    }

    /// The luma as `f32` in 0..=255.
    pub fn to_f32(&self) -> Vec<f32> {
        self.data.iter().map(|&v| v as f32).collect()
    }
}

/// A stream of gray frames. `next_frame` returns `Ok(None)` at the clean end of the stream;
/// after an `Err` the source is finished.
pub trait FrameSource {
    fn next_frame(&mut self) -> Result<Option<Frame>>;
    /// Human-readable description (`y4m stdin 640x480 C420jpeg 30 fps`).
    fn describe(&self) -> String;
    /// Number of frames if known in advance.
    fn len_hint(&self) -> Option<usize> {
        None
    }
    /// Frames per second the stream states (a y4m's `F`, an AVI's header, a GIF's first
    /// delay once its first frame is read); `None` where it states none.
    fn fps(&self) -> Option<f64> {
        None
    }
}

impl<S: FrameSource + ?Sized> FrameSource for Box<S> {
    fn next_frame(&mut self) -> Result<Option<Frame>> {
        (**self).next_frame()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn len_hint(&self) -> Option<usize> {
        (**self).len_hint()
    }
    fn fps(&self) -> Option<f64> {
        (**self).fps()
    }
}

/// Iterator over a [`FrameSource`]: yields `Ok(frame)`s, then at most one `Err`, then ends.
pub struct Frames<S> {
    source: S,
    done: bool,
}

impl<S: FrameSource> Iterator for Frames<S> {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        match self.source.next_frame() {
            Ok(Some(f)) => Some(Ok(f)),
            Ok(None) => {
                self.done = true;
                None
            }
            Err(e) => {
                self.done = true;
                Some(Err(e))
            }
        }
    }
}

/// Wrap a source as an iterator.
pub fn frames<S: FrameSource>(source: S) -> Frames<S> {
    Frames {
        source,
        done: false,
    }
}

/// Read from `r` until `buf` is full or the stream ends; returns the bytes read.
pub(crate) fn read_full(r: &mut impl std::io::Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// Checks every frame of a stream has the first frame's size.
#[derive(Default)]
pub(crate) struct SizeGuard {
    size: Option<(usize, usize)>,
}

impl SizeGuard {
    pub(crate) fn check(&mut self, what: &str, w: usize, h: usize) -> Result<()> {
        match self.size {
            None => {
                self.size = Some((w, h));
                Ok(())
            }
            Some((w0, h0)) if (w0, h0) == (w, h) => Ok(()),
            Some((w0, h0)) => Err(crate::Error::format(
                what,
                format!(
                    "frame is {w}x{h} but the earlier frames are {w0}x{h0} (all frames must have one size)"
                ),
            )),
        }
    }
}
