//! AVI files whose video stream is Motion JPEG: what USB webcams, IP cameras and OpenCV's
//! `VideoWriter(..., fourcc('M','J','P','G'))` record. The RIFF structure is read front to
//! back, without seeking (stdin works): the header list gives the frame rate and the video
//! stream's codec, each `NNdc` / `NNdb` chunk of the `movi` list is one JPEG frame, and
//! OpenDML's `RIFF AVIX` extensions (files past 1 GB) continue the list. Audio, index and
//! junk chunks are skipped; a zero-length video chunk repeats the previous frame (how AVI
//! records a dropped frame, so the timestamps stay right). Other codecs are refused by name.

use super::mjpeg::{decode_gray, jpeg_original};
use super::{Frame, FrameSource, SizeGuard};
use crate::{Error, Result};
use std::io::Read;

/// Header lists larger than this are not AVI headers (guards the one list read whole).
const MAX_HEADER: u32 = 16 << 20;
/// One video chunk at most (as `MjpegReader`'s frame limit).
const MAX_FRAME: u32 = 256 << 20;

/// Codec tags of Motion JPEG video streams (`strf`'s compression or `strh`'s handler).
const MJPEG_TAGS: [&[u8; 4]; 8] = [
    b"MJPG", b"mjpg", b"JPEG", b"jpeg", b"AVRn", b"AVDJ", b"dmb1", b"MJPA",
];

/// A Motion JPEG AVI over any byte stream, each frame decoded to gray.
pub struct AviReader<R: Read> {
    what: String,
    r: R,
    fps: f64,
    /// The frame rate the file states (`fps` is the caller's without one).
    stated_fps: Option<f64>,
    /// The video stream's two-digit chunk prefix (`00` for `00dc`).
    stream: [u8; 2],
    codec: [u8; 4],
    size: (usize, usize),
    total: Option<usize>,
    /// Bytes left in each open RIFF / LIST (outermost first); `None`: unbounded (a size of
    /// 0, as live recorders write).
    open: Vec<Option<u64>>,
    /// The position in `open` of the `movi` list being read.
    movi: Option<usize>,
    next: usize,
    done: bool,
    /// The last frame's JPEG, decoded again for a repeat (kept compressed: no copy of
    /// every decoded frame for the rare dropped one).
    prev: Option<std::sync::Arc<Vec<u8>>>,
    guard: SizeGuard,
}

/// The four bytes at `at` (zeros past the end).
fn four(b: &[u8], at: usize) -> [u8; 4] {
    b.get(at..at + 4)
        .map_or([0; 4], |s| [s[0], s[1], s[2], s[3]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(four(b, at))
}

fn tag(t: &[u8]) -> String {
    t.iter()
        .map(|&c| {
            if c.is_ascii_graphic() || c == b' ' {
                c as char
            } else {
                '?'
            }
        })
        .collect()
}

impl<R: Read> AviReader<R> {
    /// Read the RIFF header and the `hdrl` list of `r` (which starts at the file's first
    /// byte); `fps` is used only if the file gives no frame rate.
    pub fn new(mut r: R, what: impl Into<String>, fps: f64) -> Result<Self> {
        let what = what.into();
        let bad = |msg: String| Error::format(&what, msg);
        let mut head = [0u8; 12];
        let got = super::read_full(&mut r, &mut head).map_err(|e| Error::io(&what, e))?;
        if got < 12 || &head[0..4] != b"RIFF" || &head[8..12] != b"AVI " {
            return Err(bad("not an AVI file (no RIFF AVI header)".into()));
        }
        let riff = u32_at(&head, 4);
        let mut me = AviReader {
            what: what.clone(),
            r,
            fps: if fps > 0.0 && fps.is_finite() {
                fps
            } else {
                30.0
            },
            stated_fps: None,
            stream: *b"00",
            codec: [0; 4],
            size: (0, 0),
            total: None,
            open: vec![(riff != 0).then(|| u64::from(riff).saturating_sub(4))],
            movi: None,
            next: 0,
            done: false,
            prev: None,
            guard: SizeGuard::default(),
        };
        // The header list comes first; read chunks until it has been seen.
        loop {
            let Some((id, size)) = me.chunk_header()? else {
                return Err(bad("the file ends before its header list (hdrl)".into()));
            };
            if &id == b"LIST" {
                let kind = me.list_kind(size)?;
                if size < 4 {
                    return Err(bad(format!("list '{}' of unknown size", tag(&kind))));
                }
                if &kind == b"hdrl" {
                    if size > MAX_HEADER {
                        return Err(bad(format!("header list of {size} bytes")));
                    }
                    let mut h = vec![0u8; size as usize - 4];
                    me.read_exact(&mut h, "the header list")?;
                    me.consume(u64::from(size) - 4);
                    me.skip_pad(size)?;
                    me.parse_hdrl(&h)?;
                    return Ok(me);
                }
                // Anything else before the header: skip it whole.
                me.skip_rest(u64::from(size) - 4, size)?;
            } else {
                me.skip_rest(u64::from(size), size)?;
            }
        }
    }

    /// Frames per second the file gives (`strh` rate / scale, else `avih`), else the
    /// caller's.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    fn read_exact(&mut self, buf: &mut [u8], inside: &str) -> Result<()> {
        let got = super::read_full(&mut self.r, buf).map_err(|e| Error::io(&self.what, e))?;
        if got < buf.len() {
            return Err(Error::format(
                &self.what,
                format!(
                    "truncated inside {inside} ({} complete frames were read)",
                    self.next
                ),
            ));
        }
        Ok(())
    }

    /// Count `n` bytes as read from every open list.
    fn consume(&mut self, n: u64) {
        for left in self.open.iter_mut().flatten() {
            *left = left.saturating_sub(n);
        }
    }

    fn skip(&mut self, n: u64) -> Result<()> {
        let mut left = n;
        let mut buf = [0u8; 8192];
        while left > 0 {
            let k = left.min(buf.len() as u64) as usize;
            self.read_exact(&mut buf[..k], "a chunk")?;
            left -= k as u64;
        }
        self.consume(n);
        Ok(())
    }

    /// Skip the `n` bytes left of a chunk of `size` bytes, and its pad byte.
    fn skip_rest(&mut self, n: u64, size: u32) -> Result<()> {
        self.skip(n)?;
        self.skip_pad(size)
    }

    /// RIFF chunks are padded to an even size.
    fn skip_pad(&mut self, size: u32) -> Result<()> {
        if size % 2 == 1 {
            // A missing pad byte at the very end of the file is tolerated.
            let mut b = [0u8; 1];
            let got =
                super::read_full(&mut self.r, &mut b).map_err(|e| Error::io(&self.what, e))?;
            self.consume(got as u64);
        }
        Ok(())
    }

    /// The next chunk header (id, size) inside the innermost open list, closing lists that
    /// are used up; at the end of the outer RIFF, an OpenDML `RIFF AVIX` continues it.
    /// `None` at the clean end of the file.
    fn chunk_header(&mut self) -> Result<Option<([u8; 4], u32)>> {
        loop {
            while let Some(Some(0)) = self.open.last() {
                self.open.pop();
                if self.movi == Some(self.open.len()) {
                    self.movi = None;
                }
            }
            let mut h = [0u8; 8];
            let got =
                super::read_full(&mut self.r, &mut h).map_err(|e| Error::io(&self.what, e))?;
            if got == 0 {
                // The end of the file between chunks is clean unless it cuts the frame list
                // short (a missing index after it loses no frame).
                let left = self.movi.and_then(|i| self.open.get(i).copied().flatten());
                return match left {
                    Some(l) if l > 0 => Err(Error::format(
                        &self.what,
                        format!(
                            "truncated: the file ends {l} bytes before the end of its frame list \
                             ({} complete frames were read)",
                            self.next
                        ),
                    )),
                    _ => Ok(None),
                };
            }
            if self.open.is_empty() && !(got == 8 && &h[0..4] == b"RIFF") {
                // Past the outer RIFF only an AVIX extension counts; anything else (the
                // zero padding or junk some writers leave after it) ends the file.
                return Ok(None);
            }
            if got < 8 {
                return Err(Error::format(
                    &self.what,
                    format!(
                        "truncated inside a chunk header ({} complete frames were read)",
                        self.next
                    ),
                ));
            }
            self.consume(8);
            let id = [h[0], h[1], h[2], h[3]];
            let size = u32_at(&h, 4);
            if !self.open.is_empty() {
                return Ok(Some((id, size)));
            }
            let kind = self.list_kind(size)?;
            if &kind != b"AVIX" {
                return Err(Error::format(
                    &self.what,
                    format!("a second RIFF of type '{}' (expected AVIX)", tag(&kind)),
                ));
            }
            self.open
                .push((size != 0).then(|| u64::from(size).saturating_sub(4)));
        }
    }

    /// The 4-byte type of a LIST / RIFF whose header was just read.
    fn list_kind(&mut self, size: u32) -> Result<[u8; 4]> {
        if size != 0 && size < 4 {
            return Err(Error::format(&self.what, format!("a list of {size} bytes")));
        }
        let mut k = [0u8; 4];
        self.read_exact(&mut k, "a list header")?;
        self.consume(4);
        Ok(k)
    }

    /// `avih`, and the `strl` list of each stream: the first video stream is the one read.
    fn parse_hdrl(&mut self, h: &[u8]) -> Result<()> {
        let bad = |msg: String| Error::format(&self.what, msg);
        let mut avih_fps = None;
        let mut video: Option<(usize, f64, [u8; 4], [u8; 4])> = None;
        let mut length = 0usize;
        let mut streams = 0usize;
        let mut at = 0usize;
        while at + 8 <= h.len() {
            let (id, size) = (&h[at..at + 4], u32_at(h, at + 4) as usize);
            let body = &h[(at + 8).min(h.len())..(at + 8 + size).min(h.len())];
            match id {
                b"avih" => {
                    let us = u32_at(body, 0);
                    if us > 0 {
                        avih_fps = Some(1e6 / f64::from(us));
                    }
                    let total = u32_at(body, 16) as usize;
                    self.total = (total > 0).then_some(total);
                    self.size = (u32_at(body, 32) as usize, u32_at(body, 36) as usize);
                }
                b"LIST" if body.get(0..4) == Some(b"strl") => {
                    let s = &body[4..];
                    let (mut strh, mut strf) = (None, None);
                    let mut p = 0usize;
                    while p + 8 <= s.len() {
                        let n = u32_at(s, p + 4) as usize;
                        let b = &s[(p + 8).min(s.len())..(p + 8 + n).min(s.len())];
                        match &s[p..p + 4] {
                            b"strh" => strh = Some(b),
                            b"strf" => strf = Some(b),
                            _ => {}
                        }
                        p += 8 + n + n % 2;
                    }
                    if let Some(strh) = strh
                        && strh.get(0..4) == Some(b"vids")
                        && video.is_none()
                    {
                        let (scale, rate) = (u32_at(strh, 20), u32_at(strh, 24));
                        let fps = if scale > 0 && rate > 0 {
                            f64::from(rate) / f64::from(scale)
                        } else {
                            0.0
                        };
                        let handler = four(strh, 4);
                        let compression = strf.map_or([0; 4], |f| four(f, 16));
                        video = Some((streams, fps, handler, compression));
                        length = u32_at(strh, 32) as usize;
                    }
                    streams += 1;
                }
                _ => {}
            }
            at += 8 + size + size % 2;
        }
        let Some((index, fps, handler, compression)) = video else {
            return Err(bad("no video stream in the header list".into()));
        };
        if index > 99 {
            return Err(bad(format!("video stream {index}: more than 100 streams")));
        }
        let is_mjpeg = |t: &[u8; 4]| MJPEG_TAGS.contains(&t);
        if !is_mjpeg(&compression) && !is_mjpeg(&handler) {
            let c = if compression == [0; 4] {
                "uncompressed (BI_RGB)".to_string()
            } else {
                format!("'{}'", tag(&compression))
            };
            return Err(bad(format!(
                "video codec {c} (handler '{}') is not supported: AVI is read for Motion JPEG \
                 only; other codecs can be piped in as y4m (ffmpeg -i IN -f yuv4mpegpipe - | \
                 twinchange motion -, or detect --weights W -)",
                tag(&handler)
            )));
        }
        self.codec = if is_mjpeg(&compression) {
            compression
        } else {
            handler
        };
        self.stream = [b'0' + (index / 10) as u8, b'0' + (index % 10) as u8];
        if fps > 0.0 && fps.is_finite() {
            self.stated_fps = Some(fps);
        } else if let Some(f) = avih_fps.filter(|f| f.is_finite() && *f > 0.0) {
            self.stated_fps = Some(f);
        }
        if let Some(f) = self.stated_fps {
            self.fps = f;
        }
        if length > 0 {
            // The stream's length counts every RIFF of an OpenDML file (avih only the first).
            self.total = Some(length);
        }
        Ok(())
    }

    /// The next video chunk's payload (empty: a repeated frame); `None` at the end.
    fn next_payload(&mut self) -> Result<Option<Vec<u8>>> {
        loop {
            let Some((id, size)) = self.chunk_header()? else {
                return Ok(None);
            };
            if &id == b"LIST" || &id == b"RIFF" {
                let kind = self.list_kind(size)?;
                if &kind == b"movi" || &kind == b"rec " {
                    if &kind == b"movi" {
                        self.movi = Some(self.open.len());
                    }
                    self.open
                        .push((size != 0).then(|| u64::from(size).saturating_sub(4)));
                } else {
                    if size < 4 {
                        return Err(Error::format(
                            &self.what,
                            format!("list '{}' of unknown size", tag(&kind)),
                        ));
                    }
                    self.skip_rest(u64::from(size) - 4, size)?;
                }
                continue;
            }
            let video = self.movi.is_some()
                && id[0..2] == self.stream
                && (&id[2..4] == b"dc" || &id[2..4] == b"db");
            if !video {
                self.skip_rest(u64::from(size), size)?;
                continue;
            }
            if size > MAX_FRAME {
                return Err(Error::format(
                    &self.what,
                    format!("frame {}: a video chunk of {size} bytes", self.next),
                ));
            }
            // Grown as the bytes arrive: a corrupt size cannot make a large allocation.
            let mut data = Vec::new();
            let index = self.next;
            (&mut self.r)
                .take(u64::from(size))
                .read_to_end(&mut data)
                .map_err(|e| Error::io(&self.what, e))?;
            if data.len() < size as usize {
                return Err(Error::format(
                    &self.what,
                    format!("truncated inside frame {index} ({index} complete frames were read)"),
                ));
            }
            self.consume(u64::from(size));
            self.skip_pad(size)?;
            return Ok(Some(data));
        }
    }
}

impl<R: Read> FrameSource for AviReader<R> {
    fn next_frame(&mut self) -> Result<Option<Frame>> {
        if self.done {
            return Ok(None);
        }
        self.done = true;
        let index = self.next;
        let Some(payload) = self.next_payload()? else {
            return Ok(None);
        };
        // A repeat (an empty chunk) took no bytes of the file.
        let len = payload.len();
        if len > 0 {
            self.prev = Some(std::sync::Arc::new(payload));
        }
        let Some(jpeg) = &self.prev else {
            return Err(Error::format(
                &self.what,
                "frame 0: an empty video chunk (a repeat) before any frame",
            ));
        };
        let (w, h, data) = decode_gray(jpeg, &self.what, index)?;
        self.guard
            .check(&format!("{} frame {index}", self.what), w, h)?;
        self.next += 1;
        self.done = false;
        Ok(Some(
            Frame::of_stream(index, self.fps, w, h, data)
                .with_original(jpeg_original(jpeg.clone()), len),
        ))
    }

    fn describe(&self) -> String {
        format!(
            "avi {} {}x{} '{}' {:.3} fps",
            self.what,
            self.size.0,
            self.size.1,
            tag(&self.codec),
            self.fps
        )
    }

    fn len_hint(&self) -> Option<usize> {
        self.total
    }

    fn fps(&self) -> Option<f64> {
        self.stated_fps
    }
}
