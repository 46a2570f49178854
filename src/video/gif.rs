//! Animated GIF as a video, as ultralytics' detect.py takes it (`cv2.VideoCapture`, i.e.
//! ffmpeg's GIF decoder, libavcodec/gifdec.c). The `gif` crate parses the stream and undoes
//! the LZW coding; the frames are composited here by ffmpeg's rules, which are not those of
//! browsers or PIL where they differ:
//!
//! - The canvas starts as the global palette's background colour when the first frame has
//!   no transparent colour and the file has a global palette, otherwise as ffmpeg's
//!   `trans_color` 0x00ffffff (white once cv2 drops the alpha).
//! - A frame's transparent pixels leave what lies below.
//! - Disposal 2 fills the frame's rectangle, before the next frame is drawn, with white when
//!   that frame had a transparent colour, with the background colour when it had not (black
//!   without a global palette); disposal 3 puts back what the rectangle held before the
//!   frame; 0, 1 and unknown methods leave it.
//! - A frame wider or taller than the canvas (or of width or height 0) is read as lines of
//!   the canvas' size from its pixel stream, interlaced by that size; a frame reaching past
//!   the right or bottom edge is clipped; one starting past it is an error, as in ffmpeg.
//! - A colour index past the end of its palette is black.
//!
//! Timestamps from the frame delays; a delay under 20 ms counts as 100 ms, as ffmpeg's GIF
//! demuxer and browsers treat it. A frame cut short or damaged ends the stream with an
//! error naming the file and the frames read before it.

use super::{Frame, FrameSource, Original};
use crate::{Error, Result};
use image::buffer::ConvertBuffer;
use std::io::Cursor;

/// Largest GIF canvas accepted (pixels), before any frame is decoded: frames are composited
/// at full size (40 M pixels: 120 MB of RGB).
const MAX_PIXELS: u64 = 40_000_000;

/// Most bytes one frame's colour indices may take (a frame may be larger than its canvas).
const MAX_FRAME_BYTES: u64 = 2 * MAX_PIXELS;

/// ffmpeg's default `trans_color` with the alpha dropped.
const WHITE: [u8; 3] = [255, 255, 255];

/// What the previous frame's disposal does to the canvas before the next frame is drawn.
enum Pending {
    None,
    /// Fill the rectangle with a colour.
    Fill(Rect, [u8; 3]),
    /// Put back the rectangle's saved RGB rows.
    Restore(Rect, Vec<u8>),
}

#[derive(Clone, Copy)]
struct Rect {
    left: usize,
    top: usize,
    width: usize,
    height: usize,
}

/// The frames of a GIF held in memory.
pub struct GifReader {
    what: String,
    dec: gif::Decoder<Cursor<Vec<u8>>>,
    width: usize,
    height: usize,
    /// The global palette's background colour as ffmpeg takes it, and whether there is a
    /// global palette.
    background: [u8; 3],
    global_palette: bool,
    /// The composited picture, RGB.
    canvas: Vec<u8>,
    pending: Pending,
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
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::Indexed);
        opts.set_memory_limit(gif::MemoryLimit::Bytes(
            std::num::NonZeroU64::new(MAX_FRAME_BYTES).expect("non-zero"),
        ));
        let dec = opts
            .read_info(Cursor::new(bytes))
            .map_err(|e| Error::format(&what, format!("cannot read GIF: {e}")))?;
        let (w, h) = (dec.width(), dec.height());
        if w == 0 || h == 0 || u64::from(w) * u64::from(h) > MAX_PIXELS {
            return Err(Error::format(
                &what,
                format!("GIF canvas of {w}x{h} pixels"),
            ));
        }
        let global_palette = dec.global_palette().is_some();
        // The gif crate drops a background index past the palette's end; ffmpeg reads a
        // zero (black) entry there.
        let background = match (dec.global_palette(), dec.bg_color()) {
            (Some(pal), Some(i)) => colour(pal, i),
            _ => [0; 3],
        };
        Ok(Self {
            what,
            dec,
            width: w as usize,
            height: h as usize,
            background,
            global_palette,
            canvas: Vec::new(),
            pending: Pending::None,
            file_bytes,
            next: 0,
            time_ms: 0,
            done: false,
        })
    }

    fn fail(&mut self, index: usize, msg: impl std::fmt::Display) -> Error {
        self.done = true;
        Error::format(
            &self.what,
            format!("frame {index}: {msg} ({index} complete frames were read)"),
        )
    }

    /// Decode the next frame onto the canvas; its delay (centiseconds), or None at the end.
    fn composite(&mut self, index: usize) -> Result<Option<u16>> {
        let info = match self.dec.next_frame_info() {
            Ok(Some(f)) => f,
            Ok(None) => return Ok(None),
            Err(e) => return Err(self.fail(index, e)),
        };
        let (left, top) = (usize::from(info.left), usize::from(info.top));
        let (fw, fh) = (usize::from(info.width), usize::from(info.height));
        let interlaced = info.interlaced;
        let transparent = info.transparent;
        let dispose = info.dispose;
        let delay = info.delay;
        let palette: Vec<u8> = match &info.palette {
            Some(p) => p.clone(),
            None => self.dec.global_palette().unwrap_or_default().to_vec(),
        };
        // The frame's rows (the gif crate deinterlaces them). Its descriptor may claim up to
        // 65535x65535 pixels whatever the canvas: refused past the limit before allocating.
        let size = self.dec.buffer_size();
        if size as u64 > MAX_FRAME_BYTES {
            return Err(self.fail(
                index,
                format!("a {fw}x{fh} frame, more than {MAX_FRAME_BYTES} pixels"),
            ));
        }
        let mut rows = vec![0u8; size];
        if let Err(e) = self.dec.read_into_buffer(&mut rows) {
            return Err(self.fail(index, e));
        }

        let (cw, ch) = (self.width, self.height);
        if index == 0 {
            let fill = if transparent.is_none() && self.global_palette {
                self.background
            } else {
                WHITE
            };
            self.canvas = fill.repeat(cw * ch);
        }
        // ffmpeg's size checks: lines of the canvas' size when the frame's exceeds it.
        let w = if fw == 0 || fw > cw { cw } else { fw };
        if left >= cw {
            return Err(self.fail(
                index,
                format!("left edge {left} is past the {cw}-pixel canvas"),
            ));
        }
        let h = if fh == 0 || fh > ch { ch } else { fh };
        if top >= ch {
            return Err(self.fail(
                index,
                format!("top edge {top} is past the {ch}-pixel canvas"),
            ));
        }
        // An interlaced frame re-read at another line size or cut by the bottom edge has
        // its coded lines laid out by ffmpeg's interlacing of the new height: put the rows
        // back in coded order for that. Otherwise the rows are the picture's.
        let (lines, reinterlace) = if interlaced && (w != fw || h.min(ch - top) != fh) && fw > 0 {
            let mut coded = Vec::with_capacity(rows.len());
            for y in interlace_rows(fh) {
                coded.extend_from_slice(&rows[y * fw..(y + 1) * fw]);
            }
            (coded, true)
        } else {
            (rows, false)
        };
        let pw = w.min(cw - left);
        let h = h.min(ch - top);
        let rect = Rect {
            left,
            top,
            width: pw,
            height: h,
        };

        match std::mem::replace(&mut self.pending, Pending::None) {
            Pending::None => {}
            Pending::Fill(r, c) => {
                for y in r.top..r.top + r.height {
                    let row =
                        &mut self.canvas[(y * cw + r.left) * 3..(y * cw + r.left + r.width) * 3];
                    for p in row.chunks_exact_mut(3) {
                        p.copy_from_slice(&c);
                    }
                }
            }
            Pending::Restore(r, saved) => {
                for (i, y) in (r.top..r.top + r.height).enumerate() {
                    let at = (y * cw + r.left) * 3;
                    self.canvas[at..at + r.width * 3]
                        .copy_from_slice(&saved[i * r.width * 3..(i + 1) * r.width * 3]);
                }
            }
        }
        self.pending = match dispose {
            gif::DisposalMethod::Background => Pending::Fill(
                rect,
                if transparent.is_some() {
                    WHITE
                } else {
                    self.background
                },
            ),
            gif::DisposalMethod::Previous => {
                let mut saved = Vec::with_capacity(pw * h * 3);
                for y in top..top + h {
                    let at = (y * cw + left) * 3;
                    saved.extend_from_slice(&self.canvas[at..at + pw * 3]);
                }
                Pending::Restore(rect, saved)
            }
            _ => Pending::None,
        };

        // Lines of `w` indices from the stream, onto the rows ffmpeg assigns them; a stream
        // too short for a line ends the drawing there, as in ffmpeg.
        let order: Box<dyn Iterator<Item = usize>> = if reinterlace {
            Box::new(interlace_rows(h))
        } else {
            Box::new(0..h)
        };
        for (line, y) in lines.chunks_exact(w).take(h).zip(order) {
            let at = ((top + y) * cw + left) * 3;
            let row = &mut self.canvas[at..at + pw * 3];
            for (p, &i) in row.chunks_exact_mut(3).zip(&line[..pw]) {
                if Some(i) != transparent {
                    p.copy_from_slice(&colour(&palette, usize::from(i)));
                }
            }
        }
        Ok(Some(delay))
    }
}

/// Colour `i` of an RGB palette; black past its end.
fn colour(palette: &[u8], i: usize) -> [u8; 3] {
    match palette.get(i * 3..i * 3 + 3) {
        Some(c) => [c[0], c[1], c[2]],
        None => [0; 3],
    }
}

/// The rows of an interlaced picture of `height` rows in the order they are coded: every
/// 8th from 0, every 8th from 4, every 4th from 2, every 2nd from 1.
fn interlace_rows(height: usize) -> impl Iterator<Item = usize> {
    [(0, 8), (4, 8), (2, 4), (1, 2)]
        .into_iter()
        .flat_map(move |(start, step)| (start..height).step_by(step))
}

impl FrameSource for GifReader {
    fn next_frame(&mut self) -> Result<Option<Frame>> {
        if self.done {
            return Ok(None);
        }
        let index = self.next;
        let Some(delay_cs) = self.composite(index)? else {
            self.done = true;
            return Ok(None);
        };
        let delay = u64::from(delay_cs) * 10;
        // The luma as image folders compute it (`to_luma8`'s conversion), off the canvas.
        let (w, h) = (self.width as u32, self.height as u32);
        let gray: image::GrayImage =
            image::ImageBuffer::<image::Rgb<u8>, &[u8]>::from_raw(w, h, &self.canvas[..])
                .expect("canvas is width x height x 3")
                .convert();
        let gray = gray.into_raw();
        let rgb = self.canvas.clone();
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

    /// The first frame's rate (its delay as the timestamps count it), once it is read.
    fn fps(&self) -> Option<f64> {
        (self.next > 0 && self.time_ms > 0).then(|| 1000.0 / self.time_ms as f64)
    }
}
