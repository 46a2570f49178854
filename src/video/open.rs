//! Pick a frame source from a command-line input.

use super::{
    AviReader, FrameSource, GifReader, ImageFolder, MjpegReader, RawReader, SyntheticSource,
    Y4mReader,
};
use crate::{Error, Result};
use std::io::{Cursor, Read};
use std::path::Path;

/// Raw frame layout for `--format`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RawFormat {
    /// Planar YUV 4:2:0 (Y plane, then U and V at half size each way).
    I420,
    /// Semi-planar YUV 4:2:0 (Y plane, then one plane of interleaved U, V pairs).
    Nv12,
    /// Packed YUV 4:2:2, `Y0 U Y1 V` per two pixels (USB webcams' YUYV / YUY2); even widths.
    Yuyv,
    /// 8-bit luma only.
    Gray,
}

impl RawFormat {
    pub fn name(self) -> &'static str {
        match self {
            RawFormat::I420 => "i420",
            RawFormat::Nv12 => "nv12",
            RawFormat::Yuyv => "yuyv",
            RawFormat::Gray => "gray",
        }
    }
}

impl std::str::FromStr for RawFormat {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "i420" | "yuv420" | "yuv420p" => Ok(RawFormat::I420),
            "nv12" => Ok(RawFormat::Nv12),
            "yuyv" | "yuy2" | "yuyv422" => Ok(RawFormat::Yuyv),
            "gray" | "grey" | "y8" | "y800" => Ok(RawFormat::Gray),
            _ => Err(format!(
                "unknown raw format {s:?} (use i420, nv12, yuyv or gray)"
            )),
        }
    }
}

/// How to read an input that does not describe itself.
#[derive(Clone, Debug, Default)]
pub struct InputOptions {
    /// Raw frame layout; when set the input is read as raw frames.
    pub format: Option<RawFormat>,
    pub width: Option<usize>,
    pub height: Option<usize>,
    /// Frame rate for timestamps of sources that have none (folders, raw, MJPEG); default 30.
    pub fps: Option<f64>,
}

/// Open `input`: `None` is the built-in synthetic clip, `-` is stdin, a directory is an
/// image folder, a file is y4m / MJPEG / Motion JPEG AVI / GIF (recognised by content) or raw (with
/// `--format`).
pub fn open(input: Option<&str>, opts: &InputOptions) -> Result<Box<dyn FrameSource>> {
    let fps = opts.fps.unwrap_or(30.0);
    if !(fps > 0.0 && fps.is_finite()) {
        return Err(Error::invalid(format!("--fps must be positive, got {fps}")));
    }
    let Some(input) = input else {
        return Ok(Box::new(SyntheticSource::default_clip()));
    };
    if input == "-" {
        return from_reader(std::io::stdin().lock(), "stdin", opts, fps);
    }
    let path = Path::new(input);
    if path.is_dir() {
        if opts.format.is_some() {
            return Err(Error::invalid(format!(
                "{input} is a folder: --format is for raw streams"
            )));
        }
        return Ok(Box::new(ImageFolder::open(path, fps)?));
    }
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    from_reader(
        std::io::BufReader::with_capacity(1 << 20, file),
        input,
        opts,
        fps,
    )
}

fn from_reader<R: Read + 'static>(
    mut r: R,
    what: &str,
    opts: &InputOptions,
    fps: f64,
) -> Result<Box<dyn FrameSource>> {
    if let Some(format) = opts.format {
        let (Some(w), Some(h)) = (opts.width, opts.height) else {
            return Err(Error::invalid(format!(
                "{what}: --format {} needs --width and --height",
                format.name()
            )));
        };
        return Ok(Box::new(RawReader::new(r, what, w, h, format, fps)?));
    }
    let mut head = [0u8; 12];
    let got = super::read_full(&mut r, &mut head).map_err(|e| Error::io(what, e))?;
    let head = head[..got].to_vec();
    let is_y4m = head.starts_with(b"YUV4MPEG2");
    let is_jpeg = head.starts_with(&[0xFF, 0xD8]);
    let is_avi = head.starts_with(b"RIFF") && head.get(8..12) == Some(b"AVI ");
    let is_gif = super::is_gif(&head);
    let container = if head.get(4..8) == Some(b"ftyp") {
        Some("an MP4 / MOV file")
    } else if head.starts_with(&[0x1A, 0x45, 0xDF, 0xA3]) {
        Some("a Matroska / WebM file")
    } else {
        None
    };
    let mut r = Cursor::new(head.clone()).chain(r);
    if is_gif {
        // Read whole: the decoder seeks, and GIFs are small.
        let mut bytes = Vec::new();
        r.read_to_end(&mut bytes).map_err(|e| Error::io(what, e))?;
        Ok(Box::new(GifReader::new(bytes, what)?))
    } else if is_y4m {
        Ok(Box::new(Y4mReader::new(r, what)?))
    } else if is_jpeg {
        Ok(Box::new(MjpegReader::new(r, what, fps)))
    } else if is_avi {
        Ok(Box::new(AviReader::new(r, what, fps)?))
    } else if got == 0 {
        Err(Error::format(what, "empty input (no frames)"))
    } else if let Some(kind) = container {
        Err(Error::format(
            what,
            format!(
                "{kind}: its compressed video is not decoded here; pipe it in as y4m \
                 (ffmpeg -i IN -f yuv4mpegpipe - | twinchange motion -, or detect --weights W -)"
            ),
        ))
    } else {
        Err(Error::format(
            what,
            "not YUV4MPEG2, MJPEG, a Motion JPEG AVI or a GIF; for raw frames pass --format i420|nv12|yuyv|gray --width W --height H",
        ))
    }
}
