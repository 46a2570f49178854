//! Writing Motion JPEG AVI files (the layout [`super::AviReader`] reads, and what OpenCV's
//! `VideoWriter(..., fourcc('M','J','P','G'))` and ffmpeg's `-c:v mjpeg out.avi` write): one
//! video stream whose `00dc` chunks are JPEG frames, with the AVI 1.0 index (`idx1`) for the
//! first RIFF and the OpenDML indexes (`indx` super index, one `ix00` per RIFF, `dmlh` total)
//! so that files past 1 GiB go on in `RIFF AVIX` extensions and every player still seeks.
//!
//! Sizes are written as 0 (a live recording's "unbounded") until [`AviWriter::finish`]
//! patches them: a run cut short leaves a file whose complete frames still read.
//!
//! Layout (sizes in bytes; `*` patched at the end):
//! ```text
//! RIFF *  'AVI '
//!   LIST hdrl: avih (56), LIST strl: strh (56), strf (BITMAPINFOHEADER, 40),
//!              indx (24 + 16 x SUPER_ENTRIES); LIST odml: dmlh (248)
//!   LIST * 'movi'  00dc frame ... ix00 (this RIFF's frames)
//!   idx1 (the first RIFF's frames)
//! RIFF * 'AVIX'
//!   LIST * 'movi'  00dc frame ... ix00
//! ...
//! ```

use crate::{Error, Result};
use std::io::{Seek, SeekFrom, Write};

/// A RIFF is closed before it would pass this size (OpenDML readers take up to 4 GiB; 1 GiB
/// is what ffmpeg and OpenCV keep to, for AVI 1.0 readers of the first one).
const RIFF_LIMIT: u64 = 1 << 30;
/// Entries of the super index, so at most this many RIFFs (256 GiB at [`RIFF_LIMIT`]).
const SUPER_ENTRIES: usize = 256;
const AVIF_HASINDEX: u32 = 0x10;
const AVIF_ISINTERLEAVED: u32 = 0x100;
const AVIIF_KEYFRAME: u32 = 0x10;
/// `hdrl`'s size: the list type, `avih`, the `strl` list (strh, strf, indx) and the `odml` list.
const HDRL_SIZE: u32 = 4 + (8 + 56) + (8 + 4 + (8 + 56) + (8 + 40) + INDX_SIZE) + (8 + 4 + 8 + 248);
const INDX_SIZE: u32 = 8 + 24 + 16 * SUPER_ENTRIES as u32;

/// `fps` as AVI's `dwRate / dwScale`: the smallest scale up to 1001 that gives it exactly
/// (`25 / 2`, NTSC's `30000 / 1001`), else scale 1e6.
fn avi_rate(fps: f64) -> Result<(u32, u32)> {
    if !(fps.is_finite() && fps > 0.0 && fps <= 1e6) {
        return Err(Error::invalid(format!(
            "frame rate {fps}: an AVI needs a positive rate up to 1e6 fps"
        )));
    }
    for scale in (1..=1001u32).chain([1_000_000]) {
        let rate = (fps * f64::from(scale)).round();
        if rate >= 1.0
            && rate <= f64::from(u32::MAX)
            && (rate / f64::from(scale) - fps).abs() <= fps * 1e-9
        {
            return Ok((rate as u32, scale));
        }
    }
    let scale = (f64::from(u32::MAX) / fps).clamp(1.0, 1e6);
    Ok(((fps * scale).round().max(1.0) as u32, scale as u32))
}

/// A Motion JPEG AVI being written to `w` (a file: the sizes are patched by seeking back).
pub struct AviWriter<W: Write + Seek> {
    w: W,
    what: String,
    width: u32,
    height: u32,
    rate: u32,
    scale: u32,
    riff_limit: u64,
    /// Where the file is (bytes written through this writer, from the start).
    pos: u64,
    /// Where the open RIFF and its `movi` LIST start (their `RIFF` / `LIST` tags).
    riff_at: u64,
    movi_at: u64,
    /// The open RIFF's frames: (offset of the chunk header from the `movi` tag, size).
    frames: Vec<(u32, u32)>,
    /// The first RIFF's frames (its `idx1`), once it is closed.
    first_frames: Option<u32>,
    /// The super index: (offset of an `ix00`, its size with the header, frames in it).
    super_index: Vec<(u64, u32, u32)>,
    total: u64,
    max_chunk: u32,
}

/// Offsets in the header of the fields patched at the end.
const AVIH_TOTAL: u64 = 12 + 12 + 8 + 16;
const AVIH_BUFFER: u64 = 12 + 12 + 8 + 28;
const AVIH_MAX_BYTES: u64 = 12 + 12 + 8 + 4;
const STRH_AT: u64 = 12 + 12 + (8 + 56) + 12;
const INDX_AT: u64 = STRH_AT + (8 + 56) + (8 + 40);
/// `dmlh`'s body: after the `odml` LIST's header and type and the chunk's header.
const DMLH_AT: u64 = INDX_AT + INDX_SIZE as u64 + 12 + 8;

impl<W: Write + Seek> AviWriter<W> {
    /// Start a `width x height` Motion JPEG AVI at `fps` frames per second on `w`, whose
    /// first byte is the file's; `what` names it in errors.
    pub fn new(
        w: W,
        what: impl Into<String>,
        width: usize,
        height: usize,
        fps: f64,
    ) -> Result<Self> {
        Self::with_riff_limit(w, what, width, height, fps, RIFF_LIMIT)
    }

    /// As [`AviWriter::new`], closing each RIFF before it passes `riff_limit` bytes (tests
    /// make OpenDML files of a few KB with it).
    pub fn with_riff_limit(
        w: W,
        what: impl Into<String>,
        width: usize,
        height: usize,
        fps: f64,
        riff_limit: u64,
    ) -> Result<Self> {
        let what = what.into();
        if width == 0 || height == 0 || width > 65535 || height > 65535 {
            return Err(Error::invalid(format!(
                "{what}: a {width}x{height} Motion JPEG video (JPEG frames are 1 to 65535 pixels a side)"
            )));
        }
        let (rate, scale) = avi_rate(fps).map_err(|e| Error::invalid(format!("{what}: {e}")))?;
        let mut a = AviWriter {
            w,
            what,
            width: width as u32,
            height: height as u32,
            rate,
            scale,
            riff_limit: riff_limit.min(u64::from(u32::MAX)),
            pos: 0,
            riff_at: 0,
            movi_at: 0,
            frames: Vec::new(),
            first_frames: None,
            super_index: Vec::new(),
            total: 0,
            max_chunk: 0,
        };
        let head = a.header();
        a.put(&head)?;
        a.movi_at = a.pos;
        a.put(b"LIST\0\0\0\0movi")?;
        Ok(a)
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.total
    }

    fn io(&self, e: std::io::Error) -> Error {
        Error::io(&self.what, e)
    }

    fn put(&mut self, b: &[u8]) -> Result<()> {
        self.w.write_all(b).map_err(|e| self.io(e))?;
        self.pos += b.len() as u64;
        Ok(())
    }

    /// The RIFF header and `hdrl` list, counters at 0.
    fn header(&self) -> Vec<u8> {
        let mut h = Vec::with_capacity(12 + 8 + HDRL_SIZE as usize);
        let u32s = |h: &mut Vec<u8>, v: &[u32]| {
            for x in v {
                h.extend_from_slice(&x.to_le_bytes());
            }
        };
        h.extend_from_slice(b"RIFF\0\0\0\0AVI LIST");
        u32s(&mut h, &[HDRL_SIZE]);
        h.extend_from_slice(b"hdrlavih");
        let us_per_frame = (1e6 * f64::from(self.scale) / f64::from(self.rate)).round();
        #[rustfmt::skip]
        u32s(&mut h, &[
            56,
            us_per_frame.min(f64::from(u32::MAX)) as u32,
            0, // max bytes per second (patched)
            0, // padding granularity
            AVIF_HASINDEX | AVIF_ISINTERLEAVED,
            0, // total frames of the first RIFF (patched)
            0, // initial frames
            1, // streams
            0, // suggested buffer size (patched)
            self.width,
            self.height,
            0, 0, 0, 0,
        ]);
        h.extend_from_slice(b"LIST");
        u32s(&mut h, &[4 + (8 + 56) + (8 + 40) + INDX_SIZE]);
        h.extend_from_slice(b"strlstrh");
        u32s(&mut h, &[56]);
        h.extend_from_slice(b"vidsMJPG");
        #[rustfmt::skip]
        u32s(&mut h, &[
            0, // flags
            0, // priority, language
            0, // initial frames
            self.scale,
            self.rate,
            0, // start
            0, // length in frames (patched)
            0, // suggested buffer size (patched)
            u32::MAX, // quality: default
            0, // sample size: frames vary
        ]);
        let clamp = |v: u32| v.min(i16::MAX as u32) as u16;
        for v in [0, 0, clamp(self.width), clamp(self.height)] {
            h.extend_from_slice(&v.to_le_bytes());
        }
        h.extend_from_slice(b"strf");
        #[rustfmt::skip]
        u32s(&mut h, &[
            40,
            40, // biSize
            self.width,
            self.height,
        ]);
        h.extend_from_slice(&1u16.to_le_bytes()); // planes
        h.extend_from_slice(&24u16.to_le_bytes()); // bits per pixel
        h.extend_from_slice(b"MJPG");
        u32s(
            &mut h,
            &[
                self.width.saturating_mul(self.height).saturating_mul(3),
                0,
                0,
                0,
                0,
            ],
        );
        // The super index, its entries filled in at the end.
        h.extend_from_slice(b"indx");
        u32s(&mut h, &[INDX_SIZE - 8]);
        h.extend_from_slice(&4u16.to_le_bytes()); // longs per entry
        h.push(0); // sub type
        h.push(0); // AVI_INDEX_OF_INDEXES
        u32s(&mut h, &[0]); // entries in use (patched)
        h.extend_from_slice(b"00dc");
        h.resize(h.len() + 12 + 16 * SUPER_ENTRIES, 0);
        h.extend_from_slice(b"LIST");
        u32s(&mut h, &[4 + 8 + 248]);
        h.extend_from_slice(b"odmldmlh");
        u32s(&mut h, &[248]);
        h.resize(h.len() + 248, 0);
        debug_assert_eq!(h.len() as u64, DMLH_AT + 248);
        debug_assert_eq!(h.len(), 12 + 8 + HDRL_SIZE as usize);
        h
    }

    /// Append one frame, the bytes of a JPEG image of the video's size.
    pub fn write_frame(&mut self, jpeg: &[u8]) -> Result<()> {
        let Ok(len) = u32::try_from(jpeg.len()) else {
            return Err(Error::invalid(format!(
                "{}: a frame of {} bytes (an AVI chunk holds at most 4 GiB)",
                self.what,
                jpeg.len()
            )));
        };
        let padded = u64::from(len) + u64::from(len % 2);
        // This RIFF with the frame, its ix00 and (the first) its idx1.
        let n = self.frames.len() as u64 + 1;
        let mut after = self.pos + 8 + padded - self.riff_at + 8 + 24 + 8 * n;
        if self.first_frames.is_none() {
            after += 8 + 16 * n;
        }
        if after > self.riff_limit && !self.frames.is_empty() {
            self.close_riff()?;
            if self.super_index.len() == SUPER_ENTRIES {
                return Err(Error::invalid(format!(
                    "{}: more than {SUPER_ENTRIES} RIFFs of {} MiB (the video's index is full)",
                    self.what,
                    self.riff_limit >> 20
                )));
            }
            self.riff_at = self.pos;
            self.put(b"RIFF\0\0\0\0AVIX")?;
            self.movi_at = self.pos;
            self.put(b"LIST\0\0\0\0movi")?;
        }
        let off = self.pos - (self.movi_at + 8);
        let mut head = [0u8; 8];
        head[..4].copy_from_slice(b"00dc");
        head[4..].copy_from_slice(&len.to_le_bytes());
        self.put(&head)?;
        self.put(jpeg)?;
        if len % 2 == 1 {
            self.put(&[0])?;
        }
        self.frames.push((off as u32, len));
        self.total += 1;
        self.max_chunk = self.max_chunk.max(len);
        Ok(())
    }

    /// Close the open RIFF: its `ix00` (into the super index), the `movi` and RIFF sizes,
    /// and for the first RIFF its `idx1`.
    fn close_riff(&mut self) -> Result<()> {
        let n = self.frames.len() as u32;
        let ix_at = self.pos;
        let mut ix = Vec::with_capacity(32 + 8 * self.frames.len());
        ix.extend_from_slice(b"ix00");
        ix.extend_from_slice(&(24 + 8 * n).to_le_bytes());
        ix.extend_from_slice(&2u16.to_le_bytes()); // longs per entry
        ix.push(0); // sub type
        ix.push(1); // AVI_INDEX_OF_CHUNKS
        ix.extend_from_slice(&n.to_le_bytes());
        ix.extend_from_slice(b"00dc");
        // Base: the `movi` tag; each entry points at its frame's data.
        ix.extend_from_slice(&(self.movi_at + 8).to_le_bytes());
        ix.extend_from_slice(&0u32.to_le_bytes());
        for &(off, len) in &self.frames {
            ix.extend_from_slice(&(off + 8).to_le_bytes());
            ix.extend_from_slice(&len.to_le_bytes());
        }
        self.put(&ix)?;
        self.super_index.push((ix_at, ix.len() as u32, n));
        let movi_end = self.pos;
        if self.first_frames.is_none() {
            let mut idx = Vec::with_capacity(8 + 16 * self.frames.len());
            idx.extend_from_slice(b"idx1");
            idx.extend_from_slice(&(16 * n).to_le_bytes());
            for &(off, len) in &self.frames {
                idx.extend_from_slice(b"00dc");
                idx.extend_from_slice(&AVIIF_KEYFRAME.to_le_bytes());
                idx.extend_from_slice(&off.to_le_bytes());
                idx.extend_from_slice(&len.to_le_bytes());
            }
            self.put(&idx)?;
            self.first_frames = Some(n);
        }
        let end = self.pos;
        self.patch(self.movi_at + 4, (movi_end - self.movi_at - 8) as u32)?;
        self.patch(self.riff_at + 4, (end - self.riff_at - 8) as u32)?;
        self.w.seek(SeekFrom::Start(end)).map_err(|e| self.io(e))?;
        self.frames.clear();
        Ok(())
    }

    fn patch(&mut self, at: u64, v: u32) -> Result<()> {
        self.patch_bytes(at, &v.to_le_bytes())
    }

    fn patch_bytes(&mut self, at: u64, b: &[u8]) -> Result<()> {
        self.w.seek(SeekFrom::Start(at)).map_err(|e| self.io(e))?;
        self.w.write_all(b).map_err(|e| self.io(e))
    }

    /// Write the indexes and the sizes and counts, flush, and give the stream back.
    pub fn finish(mut self) -> Result<W> {
        self.close_riff()?;
        let total = u32::try_from(self.total).unwrap_or(u32::MAX);
        let first = self.first_frames.unwrap_or(0);
        let per_s = f64::from(self.max_chunk) * f64::from(self.rate) / f64::from(self.scale);
        self.patch(AVIH_MAX_BYTES, per_s.min(f64::from(u32::MAX)) as u32)?;
        self.patch(AVIH_TOTAL, first)?;
        self.patch(AVIH_BUFFER, self.max_chunk)?;
        // strh: length, suggested buffer size.
        self.patch(STRH_AT + 8 + 32, total)?;
        self.patch(STRH_AT + 8 + 36, self.max_chunk)?;
        // indx: entries in use, then the entries after its 24-byte header.
        self.patch(INDX_AT + 8 + 4, self.super_index.len() as u32)?;
        let mut e = Vec::with_capacity(16 * self.super_index.len());
        for &(off, size, frames) in &self.super_index {
            e.extend_from_slice(&off.to_le_bytes());
            e.extend_from_slice(&size.to_le_bytes());
            e.extend_from_slice(&frames.to_le_bytes());
        }
        self.patch_bytes(INDX_AT + 8 + 24, &e)?;
        self.patch(DMLH_AT, total)?;
        self.w
            .seek(SeekFrom::Start(self.pos))
            .map_err(|e| self.io(e))?;
        self.w.flush().map_err(|e| self.io(e))?;
        Ok(self.w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_are_exact_where_they_can_be() {
        assert_eq!(avi_rate(30.0).unwrap(), (30, 1));
        assert_eq!(avi_rate(30000.0 / 1001.0).unwrap(), (30000, 1001));
        assert_eq!(avi_rate(24000.0 / 1001.0).unwrap(), (24000, 1001));
        assert_eq!(avi_rate(12.5).unwrap(), (25, 2));
        let (r, s) = avi_rate(std::f64::consts::PI).unwrap();
        assert!((f64::from(r) / f64::from(s) - std::f64::consts::PI).abs() < 1e-6);
        let (r, s) = avi_rate(1e-3).unwrap();
        assert!((f64::from(r) / f64::from(s) - 1e-3).abs() < 1e-9);
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e7] {
            assert!(avi_rate(bad).is_err(), "{bad}");
        }
    }
}
