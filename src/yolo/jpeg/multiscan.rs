//! Multi-scan JPEG files, decoded as libjpeg-turbo does: progressive files (SOF2: the
//! spectral-selection and successive-approximation scans of `jdphuff.c`) and sequential
//! files whose components come in separate scans. Every scan adds to a whole-image
//! coefficient buffer (16-bit, as libjpeg's `JCOEF`); at EOI the blocks go through the same
//! integer IDCT, upsampling and colour conversion as the single-scan path, which gives
//! cv2.imread's pixels bit for bit.
//!
//! libjpeg smooths the blocks of a progressive image whose first AC coefficients were left
//! approximate (`do_block_smoothing`, jdcoefct.c); a complete file refines them all, so
//! smoothing never runs on one. A file that leaves them approximate is handed to the caller's
//! fallback decoder (`Ok(None)`), not decoded differently from libjpeg.

use super::{Bits, Comp, Geometry, Huffman, ZIGZAG, decode_block, idct_islow, planes_to_rgb};

/// Coefficients libjpeg-turbo's smoothing looks at (DC and the first nine AC, `SAVED_COEFS`).
const SMOOTH_COEFS: usize = 10;

/// One scan's header: the components (index in the frame, DC and AC table), spectral
/// selection `ss..=se` and successive approximation `ah`, `al`.
pub(super) struct Scan {
    pub comps: Vec<(usize, usize, usize)>,
    pub ss: usize,
    pub se: usize,
    pub ah: u32,
    pub al: u32,
}

/// An AC scan's band of coefficients (`ss..=se`, zigzag order) and its point transform `al`.
#[derive(Clone, Copy)]
struct Band {
    ss: usize,
    se: usize,
    al: u32,
}

struct CompBuf {
    /// Blocks per row and rows of blocks in the buffer (whole MCUs).
    bw: usize,
    bh: usize,
    /// 64 coefficients per block, natural order.
    data: Vec<i16>,
    /// The quantisation table, latched at the component's first scan (libjpeg's
    /// `latch_quant_tables`); `None` while no scan has named the component.
    q: Option<[i32; 64]>,
    /// libjpeg's `coef_bits`: per coefficient the `al` of the last scan that coded it, -1
    /// before any.
    bits: [i32; 64],
}

/// The coefficient buffer of a multi-scan image.
pub(super) struct Coefs {
    geo: Geometry,
    progressive: bool,
    comps: Vec<Comp>,
    bufs: Vec<CompBuf>,
}

impl Coefs {
    pub fn new(geo: Geometry, comps: &[Comp], progressive: bool) -> Result<Coefs, String> {
        let mut bufs = Vec::with_capacity(comps.len());
        for c in comps {
            let (h, v) = geo.samp(c);
            let (bw, bh) = (geo.mcux * h, geo.mcuy * v);
            let n = bw
                .checked_mul(bh)
                .and_then(|b| b.checked_mul(64))
                .ok_or("JPEG too large")?;
            bufs.push(CompBuf {
                bw,
                bh,
                data: vec![0; n],
                q: None,
                bits: [-1; 64],
            });
        }
        Ok(Coefs {
            geo,
            progressive,
            comps: comps.to_vec(),
            bufs,
        })
    }

    /// Decode one scan whose entropy-coded data starts `data`; returns the offset of the
    /// marker that ends it.
    pub fn scan(
        &mut self,
        data: &[u8],
        scan: &Scan,
        qt: &[[i32; 64]; 4],
        dc_tabs: &[Option<Huffman>; 4],
        ac_tabs: &[Option<Huffman>; 4],
        restart: usize,
    ) -> Result<usize, String> {
        let (ss, se, ah, al) = (scan.ss, scan.se, scan.ah, scan.al);
        let dc_scan = ss == 0;
        if self.progressive {
            // jdphuff.c start_pass_phuff_decoder's checks.
            let bad = if dc_scan {
                se != 0
            } else {
                se < ss || se > 63 || scan.comps.len() != 1
            };
            if bad || (ah != 0 && al + 1 != ah) || al > 13 {
                return Err(format!(
                    "corrupt JPEG: invalid progressive scan (Ss {ss}, Se {se}, Ah {ah}, Al {al})"
                ));
            }
        }
        for &(ci, td, ta) in &scan.comps {
            let needs_dc = !self.progressive || (dc_scan && ah == 0);
            let needs_ac = !self.progressive || !dc_scan;
            if (needs_dc && dc_tabs[td].is_none()) || (needs_ac && ac_tabs[ta].is_none()) {
                return Err("JPEG scan uses an undefined Huffman table".into());
            }
            let b = &mut self.bufs[ci];
            if b.q.is_none() {
                b.q = Some(qt[self.comps[ci].tq]);
            }
            let (lo, hi) = if self.progressive { (ss, se) } else { (0, 63) };
            for k in lo..=hi {
                b.bits[k] = al as i32;
            }
        }
        let mut bits = Bits::new(data);
        let geo = self.geo;
        // Non-interleaved (one component): its own blocks in raster order, one per MCU.
        // Interleaved: the frame's MCUs, each component's h x v blocks in turn.
        let (units_x, units_y) = if scan.comps.len() == 1 {
            geo.comp_blocks(&self.comps[scan.comps[0].0])
        } else {
            (geo.mcux, geo.mcuy)
        };
        let mut pred = vec![0i32; scan.comps.len()];
        let mut eobrun = 0u32;
        let mut block = [0i32; 64];
        for unit in 0..units_x * units_y {
            if restart > 0 && unit > 0 && unit % restart == 0 {
                bits.restart()?;
                pred.iter_mut().for_each(|p| *p = 0);
                eobrun = 0;
            }
            let (ux, uy) = (unit % units_x, unit / units_x);
            for (si, &(ci, td, ta)) in scan.comps.iter().enumerate() {
                let (h, v) = if scan.comps.len() == 1 {
                    (1, 1)
                } else {
                    geo.samp(&self.comps[ci])
                };
                let buf = &mut self.bufs[ci];
                for by in 0..v {
                    for bx in 0..h {
                        let (x, y) = (ux * h + bx, uy * v + by);
                        let at = (y * buf.bw + x) * 64;
                        let coef: &mut [i16; 64] = (&mut buf.data[at..at + 64])
                            .try_into()
                            .expect("64 coefficients");
                        if !self.progressive {
                            let (dc, ac) = (dc_tabs[td].as_ref(), ac_tabs[ta].as_ref());
                            let (Some(dc), Some(ac)) = (dc, ac) else {
                                unreachable!("tables checked above")
                            };
                            block.fill(0);
                            decode_block(&mut bits, dc, ac, &mut pred[si], &mut block)?;
                            for (c, &b) in coef.iter_mut().zip(&block) {
                                *c = b as i16;
                            }
                        } else if dc_scan && ah == 0 {
                            let dc = dc_tabs[td].as_ref().expect("checked above");
                            let s = bits.decode(dc)? as u32;
                            pred[si] = pred[si].wrapping_add(bits.receive_extend(s)?);
                            coef[0] = pred[si].wrapping_shl(al) as i16;
                        } else if dc_scan {
                            if bits.bits(1)? != 0 {
                                coef[0] |= 1 << al;
                            }
                        } else {
                            let ac = ac_tabs[ta].as_ref().expect("checked above");
                            let band = Band { ss, se, al };
                            if ah == 0 {
                                ac_first(&mut bits, ac, coef, band, &mut eobrun)?;
                            } else {
                                ac_refine(&mut bits, ac, coef, band, &mut eobrun)?;
                            }
                        }
                    }
                }
            }
        }
        bits.complete()?;
        Ok(next_marker(data, bits.pos))
    }

    /// The image, after its last scan. `Ok(None)`: libjpeg would smooth its blocks.
    pub fn finish(self, colour: super::Colour) -> Result<Option<(usize, usize, Vec<u8>)>, String> {
        if self.progressive && self.smoothing() {
            return Ok(None);
        }
        let geo = self.geo;
        let mut planes = geo.planes(&self.comps);
        let mut block = [0i32; 64];
        for ((c, buf), p) in self.comps.iter().zip(&self.bufs).zip(planes.iter_mut()) {
            // A component no scan named has no table: libjpeg's IDCT multipliers stay
            // zero, giving mid-grey.
            let q = buf.q.unwrap_or([0; 64]);
            let (bw, bh) = geo.comp_blocks(c);
            let stride = p.stride;
            for y in 0..bh.min(buf.bh) {
                for x in 0..bw.min(buf.bw) {
                    let at = (y * buf.bw + x) * 64;
                    for (b, &c) in block.iter_mut().zip(&buf.data[at..at + 64]) {
                        *b = c as i32;
                    }
                    idct_islow(&block, &q, &mut p.data[(y * 8) * stride + x * 8..], stride);
                }
            }
        }
        drop(self.bufs);
        planes_to_rgb(planes, &self.comps, &geo, colour).map(Some)
    }

    /// The frame's components.
    pub fn comps(&self) -> &[Comp] {
        &self.comps
    }

    /// The image after its last scan as ffmpeg's MJPEG decoder outputs it (`ffmpeg.rs`): the
    /// planes of the blocks as mjpegdec.c leaves them, dequantised into 16 bits (progressive
    /// scans add `q << Al` per refinement, which is the same sum), the DC on the predictor
    /// that starts at 1024 in every scan, and each block through ffmpeg's simple IDCT once
    /// the scans are done (`mjpeg_idct_scan_progressive_ac` at EOI; a non-interleaved
    /// sequential scan puts its blocks as it goes, the same values). A component no DC scan
    /// reached keeps ffmpeg's zeroed blocks. No smoothing: ffmpeg has none. `None` for what
    /// the ffmpeg path does not take ([`super::ffmpeg::output`]).
    pub fn finish_ffmpeg(self) -> Option<super::FfmpegPlanes> {
        let geo = self.geo;
        let mut planes = geo.planes(&self.comps);
        let mut block = [0i16; 64];
        for ((c, buf), p) in self.comps.iter().zip(&self.bufs).zip(planes.iter_mut()) {
            let q = buf.q.unwrap_or([0; 64]);
            let dc0: i32 = if buf.bits[0] >= 0 { 1024 } else { 0 };
            let (bw, bh) = geo.comp_blocks(c);
            let stride = p.stride;
            for y in 0..bh.min(buf.bh) {
                for x in 0..bw.min(buf.bw) {
                    let at = (y * buf.bw + x) * 64;
                    let coef = &buf.data[at..at + 64];
                    let dc = dc0.wrapping_add(i32::from(coef[0]).wrapping_mul(q[0]));
                    // Sequential scans saturate the DC (`av_clip_int16`); progressive ones
                    // keep the low 16 bits of the sum.
                    block[0] = if self.progressive {
                        dc as i16
                    } else {
                        dc.clamp(i32::from(i16::MIN), i32::from(i16::MAX)) as i16
                    };
                    for k in 1..64 {
                        block[k] = i32::from(coef[k]).wrapping_mul(q[k]) as i16;
                    }
                    super::ffmpeg::idct_put(
                        &mut block,
                        &mut p.data[(y * 8) * stride + x * 8..],
                        stride,
                    );
                }
            }
        }
        drop(self.bufs);
        super::ffmpeg::output(&geo, &self.comps, planes)
    }

    /// jdcoefct.c `smoothing_ok`: every component latched with nonzero first quantisers,
    /// every DC at least partly known, and some of the first AC coefficients approximate.
    fn smoothing(&self) -> bool {
        const POS: [usize; SMOOTH_COEFS] = [0, 1, 8, 16, 9, 2, 3, 10, 17, 24];
        let mut useful = false;
        for b in &self.bufs {
            let Some(q) = b.q else { return false };
            if POS.iter().any(|&p| q[p] == 0) || b.bits[0] < 0 {
                return false;
            }
            // `bits` is indexed in zigzag order, like libjpeg's coef_bits.
            useful |= b.bits[1..SMOOTH_COEFS].iter().any(|&v| v != 0);
        }
        useful
    }
}

/// jdphuff.c `decode_mcu_AC_first`: coefficients `ss..=se` of one block, scaled by `al`,
/// with end-of-band runs over blocks.
fn ac_first(
    bits: &mut Bits,
    ac: &Huffman,
    coef: &mut [i16; 64],
    Band { ss, se, al }: Band,
    eobrun: &mut u32,
) -> Result<(), String> {
    if *eobrun > 0 {
        *eobrun -= 1;
        return Ok(());
    }
    let mut k = ss;
    while k <= se {
        let rs = bits.decode(ac)?;
        let (r, s) = ((rs >> 4) as usize, (rs & 15) as u32);
        if s != 0 {
            k += r;
            if k > 63 {
                return Err("corrupt JPEG: coefficient index out of range".into());
            }
            coef[ZIGZAG[k]] = bits.receive_extend(s)?.wrapping_shl(al) as i16;
        } else if r == 15 {
            k += 15;
        } else {
            *eobrun = 1 << r;
            if r > 0 {
                *eobrun += bits.bits(r as u32)? as u32;
            }
            *eobrun -= 1;
            break;
        }
        k += 1;
    }
    Ok(())
}

/// jdphuff.c `decode_mcu_AC_refine`: one more bit of precision for the block's nonzero
/// coefficients in `ss..=se`, and the coefficients that become nonzero (+-1 << al).
fn ac_refine(
    bits: &mut Bits,
    ac: &Huffman,
    coef: &mut [i16; 64],
    Band { ss, se, al }: Band,
    eobrun: &mut u32,
) -> Result<(), String> {
    let p1 = 1i16 << al;
    let m1 = (-1i16).wrapping_shl(al);
    // A correction bit for an already nonzero coefficient.
    let refine = |bits: &mut Bits, c: &mut i16| -> Result<(), String> {
        if bits.bits(1)? != 0 && (*c & p1) == 0 {
            *c = if *c >= 0 {
                c.wrapping_add(p1)
            } else {
                c.wrapping_add(m1)
            };
        }
        Ok(())
    };
    let mut k = ss;
    if *eobrun == 0 {
        while k <= se {
            let rs = bits.decode(ac)?;
            let (mut r, s) = ((rs >> 4) as i32, rs & 15);
            let mut value = 0i16;
            if s != 0 {
                // The size of a newly nonzero coefficient is always 1 (libjpeg warns and
                // goes on otherwise).
                value = if bits.bits(1)? != 0 { p1 } else { m1 };
            } else if r != 15 {
                *eobrun = 1 << r;
                if r > 0 {
                    *eobrun += bits.bits(r as u32)? as u32;
                }
                break;
            }
            // Past the nonzero coefficients (refining them) and `r` zero ones.
            while k <= se {
                let c = &mut coef[ZIGZAG[k]];
                if *c != 0 {
                    refine(bits, c)?;
                } else {
                    r -= 1;
                    if r < 0 {
                        break;
                    }
                }
                k += 1;
            }
            if value != 0 {
                if k > 63 {
                    return Err("corrupt JPEG: coefficient index out of range".into());
                }
                coef[ZIGZAG[k]] = value;
            }
            k += 1;
        }
    }
    if *eobrun > 0 {
        // The rest of the band is in an end-of-band run: only correction bits.
        while k <= se {
            let c = &mut coef[ZIGZAG[k]];
            if *c != 0 {
                refine(bits, c)?;
            }
            k += 1;
        }
        *eobrun -= 1;
    }
    Ok(())
}

/// Offset of the marker after entropy-coded data whose decoding stopped at `pos`: the
/// first 0xFF followed by neither a stuffed zero, a restart marker nor another 0xFF.
fn next_marker(data: &[u8], pos: usize) -> usize {
    let mut i = pos;
    while i + 1 < data.len() {
        if data[i] == 0xFF {
            match data[i + 1] {
                0x00 | 0xD0..=0xD7 => i += 2,
                0xFF => i += 1,
                _ => return i,
            }
        } else {
            i += 1;
        }
    }
    data.len()
}
