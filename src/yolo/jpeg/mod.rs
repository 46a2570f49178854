//! A JPEG decoder (Huffman-coded, 8-bit: baseline, extended sequential and progressive) that
//! reproduces libjpeg-turbo's output bit for bit, which is what OpenCV's `cv2.imread` (and so
//! ultralytics) sees: the accurate integer IDCT (`jidctint.c`, with its range-limit table),
//! "fancy" triangular chroma upsampling (`jdsample.c`: h2v1, h2v2, h1v2; integral box
//! otherwise) with the edge rows duplicated, and the fixed-point YCbCr -> RGB tables of
//! `jdcolor.c`. A single-scan file is decoded MCU row by MCU row: entropy decoding, then the
//! IDCT into sample planes and the RGB rows those complete (`colour.rs`), on two threads at
//! once where the pool has them (`pipeline.rs`); progressive and multi-scan sequential files
//! go through a coefficient buffer (`multiscan.rs`).
//!
//! Four-component files (CMYK, and YCCK by the Adobe marker) decode to libjpeg's CMYK samples,
//! made RGB as OpenCV or as Pillow does ([`Cmyk`]).
//!
//! [`decode_ffmpeg`] decodes a baseline file as ffmpeg's MJPEG decoder does instead (what
//! `cv2.VideoCapture` reads from a Motion JPEG video; `ffmpeg.rs`).
//!
//! Other JPEG flavours (arithmetic, lossless, hierarchical, 12-bit, non-integral
//! sampling, and progressive files libjpeg would smooth) return `Ok(None)` and the caller
//! decodes them with the `image` crate.

mod colour;
mod ffmpeg;
mod multiscan;
mod pipeline;

pub use ffmpeg::Planes as FfmpegPlanes;

pub(crate) use colour::YccTables;
use colour::planes_to_rgb;

const ZIGZAG: [usize; 64] = [
    0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20,
    13, 6, 7, 14, 21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59,
    52, 45, 38, 31, 39, 46, 53, 60, 61, 54, 47, 55, 62, 63,
];

const TRUNCATED: &str = "truncated JPEG: the entropy-coded data ends before the image is complete";

/// Bits of [`Huffman`]'s lookahead tables: codes up to this long (and AC coefficients whose
/// code and extra bits fit in it) decode with one lookup.
const LOOKAHEAD: u32 = 10;

#[derive(Clone, Default)]
struct Huffman {
    maxcode: [i32; 18],
    valptr: [i32; 17],
    mincode: [i32; 17],
    vals: Vec<u8>,
    /// [`LOOKAHEAD`]-bit lookahead: (length, symbol), length 0 = slow path.
    fast: Vec<(u8, u8)>,
    /// [`LOOKAHEAD`]-bit lookahead of a whole AC coefficient, where its code and extra bits
    /// fit in it: (bits of both, zero run, value), bits 0 = not there (longer, or an EOB /
    /// ZRL symbol).
    fast_ac: Vec<(u8, u8, i16)>,
}

impl Huffman {
    fn new(counts: &[u8; 16], vals: Vec<u8>) -> Result<Huffman, String> {
        let mut h = Huffman {
            vals,
            fast: vec![(0, 0); 1 << LOOKAHEAD],
            ..Default::default()
        };
        let mut code = 0i32;
        let mut k = 0i32;
        for len in 1..=16 {
            let n = counts[len - 1] as i32;
            h.valptr[len] = k;
            h.mincode[len] = code;
            code += n;
            k += n;
            h.maxcode[len] = if n > 0 { code - 1 } else { -1 };
            if code > (1 << len) {
                return Err("bad Huffman table".into());
            }
            code <<= 1;
        }
        h.maxcode[17] = i32::MAX;
        if k as usize > h.vals.len() {
            return Err("Huffman table has fewer symbols than its counts".into());
        }
        // Lookahead table.
        let mut code = 0u32;
        let mut idx = 0usize;
        for len in 1..=LOOKAHEAD {
            for _ in 0..counts[len as usize - 1] {
                let shift = LOOKAHEAD - len;
                for fill in 0..(1u32 << shift) {
                    let e = ((code << shift) | fill) as usize;
                    if e < 1 << LOOKAHEAD {
                        h.fast[e] = (len as u8, h.vals[idx]);
                    }
                }
                code += 1;
                idx += 1;
            }
            code <<= 1;
        }
        h.fast_ac = h
            .fast
            .iter()
            .enumerate()
            .map(|(look, &(len, rs))| {
                let (run, s) = (rs >> 4, (rs & 15) as u32);
                if len == 0 || s == 0 || len as u32 + s > LOOKAHEAD {
                    return (0, 0, 0);
                }
                let v = ((look >> (LOOKAHEAD - len as u32 - s)) & ((1 << s) - 1)) as i32;
                // receive_extend: s <= 8 bits, so the value fits JCOEF's 16 bits.
                let v = if v < (1 << (s - 1)) {
                    v - (1 << s) + 1
                } else {
                    v
                };
                (len + s as u8, run, v as i16)
            })
            .collect();
        Ok(h)
    }
}

struct Bits<'a> {
    data: &'a [u8],
    pos: usize,
    /// The next `n` bits of the stream in its low bits (what lies above them is stale).
    acc: u64,
    n: u32,
    marker: bool,
    /// Zero bits appended after the data ran out: lookahead may read them (a file without
    /// its EOI marker ends right after the last code), decoding may not ([`Bits::complete`]).
    fake: u32,
}

impl<'a> Bits<'a> {
    /// A reader at the start of entropy-coded data.
    fn new(data: &'a [u8]) -> Bits<'a> {
        Bits {
            data,
            pos: 0,
            acc: 0,
            n: 0,
            marker: false,
            fake: 0,
        }
    }

    #[inline(always)]
    fn fill(&mut self, need: u32) -> Result<(), String> {
        while self.n < need {
            let byte = if self.marker {
                0
            } else {
                match (self.data.get(self.pos), self.data.get(self.pos + 1)) {
                    (Some(0xFF), Some(0)) => {
                        self.pos += 2;
                        0xFF
                    }
                    (Some(0xFF), Some(_)) => {
                        self.marker = true;
                        0
                    }
                    (Some(&b), _) if b != 0xFF => {
                        self.pos += 1;
                        b
                    }
                    _ => {
                        // Past the end (or a lone 0xFF there): zeros for the lookahead, as
                        // far as the longest code and its extra bits could reach.
                        if self.fake >= 32 {
                            return Err(TRUNCATED.into());
                        }
                        self.fake += 8;
                        0
                    }
                }
            };
            self.acc = (self.acc << 8) | byte as u64;
            self.n += 8;
        }
        Ok(())
    }

    /// Top the buffer up towards 57 bits from plain data bytes (stopping, without error, at
    /// a 0xFF byte, a marker or the end, which [`Self::fill`] then handles one byte at a
    /// time): one refill serves several codes.
    #[inline(always)]
    fn refill(&mut self) {
        if self.marker {
            return;
        }
        while self.n <= 56 {
            match self.data.get(self.pos) {
                Some(&b) if b != 0xFF => {
                    self.acc = (self.acc << 8) | b as u64;
                    self.n += 8;
                    self.pos += 1;
                }
                _ => break,
            }
        }
    }

    /// Whether every bit decoding consumed came from the data (none of the zeros `fill`
    /// appended past its end): checked when a scan ends.
    fn complete(&self) -> Result<(), String> {
        if self.n < self.fake {
            return Err(TRUNCATED.into());
        }
        Ok(())
    }

    #[inline(always)]
    fn peek(&mut self, k: u32) -> Result<u32, String> {
        self.fill(k)?;
        Ok(((self.acc >> (self.n - k)) & ((1u64 << k) - 1)) as u32)
    }

    /// Drop the next `k` bits (they stay in `acc` above the `n` valid ones, which every read
    /// masks off).
    #[inline(always)]
    fn skip(&mut self, k: u32) {
        self.n -= k;
    }

    #[inline(always)]
    fn bits(&mut self, k: u32) -> Result<i32, String> {
        if k == 0 {
            return Ok(0);
        }
        let v = self.peek(k)?;
        self.skip(k);
        Ok(v as i32)
    }

    #[inline(always)]
    fn decode(&mut self, h: &Huffman) -> Result<u8, String> {
        let look = self.peek(LOOKAHEAD)? as usize;
        let (len, sym) = h.fast[look];
        if len > 0 {
            self.skip(len as u32);
            return Ok(sym);
        }
        // A longer code: the shortest length whose codes it does not exceed (jdhuff.c's
        // `jpeg_huff_decode`, on the next 16 bits at once instead of bit by bit).
        let next16 = self.peek(16)? as i32;
        let mut len = LOOKAHEAD as usize;
        while len <= 16 && next16 >> (16 - len) > h.maxcode[len] {
            len += 1;
        }
        if len > 16 {
            return Err("corrupt JPEG: bad Huffman code".into());
        }
        let code = next16 >> (16 - len);
        self.skip(len as u32);
        let i = h.valptr[len] + code - h.mincode[len];
        h.vals
            .get(i as usize)
            .copied()
            .ok_or_else(|| "corrupt JPEG: bad Huffman code".to_string())
    }

    #[inline(always)]
    fn receive_extend(&mut self, s: u32) -> Result<i32, String> {
        if s == 0 {
            return Ok(0);
        }
        if s > 16 {
            return Err("corrupt JPEG: coefficient size".into());
        }
        let v = self.bits(s)?;
        Ok(if v < (1 << (s - 1)) {
            v - (1 << s) + 1
        } else {
            v
        })
    }

    /// Skip to just past the next RSTn marker (resetting the bit buffer).
    fn restart(&mut self) -> Result<(), String> {
        self.acc = 0;
        self.n = 0;
        self.marker = false;
        while self.pos + 1 < self.data.len() {
            if self.data[self.pos] == 0xFF {
                let m = self.data[self.pos + 1];
                if (0xD0..=0xD7).contains(&m) {
                    self.pos += 2;
                    return Ok(());
                }
                if m != 0 && m != 0xFF {
                    // Another marker: let decoding continue on zero bits as libjpeg does.
                    self.marker = true;
                    return Ok(());
                }
            }
            self.pos += 1;
        }
        Err("truncated JPEG: missing restart marker".into())
    }
}

#[derive(Clone, Copy)]
struct Comp {
    id: u8,
    h: usize,
    v: usize,
    tq: usize,
    td: usize,
    ta: usize,
}

// jidctint.c constants (CONST_BITS = 13).
const CONST_BITS: i64 = 13;
const PASS1_BITS: i64 = 2;
const F_0_298: i64 = 2446;
const F_0_390: i64 = 3196;
const F_0_541: i64 = 4433;
const F_0_765: i64 = 6270;
const F_0_899: i64 = 7373;
const F_1_175: i64 = 9633;
const F_1_501: i64 = 12299;
const F_1_847: i64 = 15137;
const F_1_961: i64 = 16069;
const F_2_053: i64 = 16819;
const F_2_562: i64 = 20995;
const F_3_072: i64 = 25172;

#[inline]
fn descale(x: i64, n: i64) -> i64 {
    (x + (1 << (n - 1))) >> n
}

/// libjpeg's post-IDCT range limit: index masked to 10 bits, then clamp(x + 128).
#[inline]
fn range_limit(x: i64) -> u8 {
    let t = ((x & 1023) ^ 512) - 512;
    (t + 128).clamp(0, 255) as u8
}

/// `jpeg_idct_islow`: dequantise and inverse-DCT one block (natural order) into `out`,
/// bit for bit as jidctint.c. Blocks whose dequantised coefficients and pass-1 workspace stay
/// within [`IDCT_I32_MAX`] (every block of an ordinary photograph) run in 32-bit lanes, eight
/// columns (then rows) at once ([`idct_i32`]); others take [`idct_islow_ref`]'s 64-bit
/// arithmetic.
fn idct_islow(coef: &[i32; 64], q: &[i32; 64], out: &mut [u8], stride: usize) {
    assert!(out.len() >= 7 * stride + 8, "IDCT output block");
    // What the 32-bit dequantisation relies on (JCOEF is 16-bit, DQT entries 8 or 16).
    debug_assert!(coef.iter().all(|&c| c == c as i16 as i32));
    debug_assert!(q.iter().all(|&v| (0..=65535).contains(&v)));
    let mut done = false;
    idct_i32(coef, q, out, stride, &mut done);
    if !done {
        idct_islow_ref(coef, q, out, stride);
    }
}

/// Largest magnitude of an IDCT pass's inputs for which its 32-bit form cannot overflow:
/// with inputs of at most 2^13 - 1 the largest intermediate, the odd part's `tmp2`
/// (`x3 * 3.072 - (x5 + x3) * 2.562 - (x7 + x3) * 1.961 + (x7 + x5 + x3 + x1) * 1.175`, in
/// units of 2^-13), stays under 1.13e9, and an output with its rounding under 1.4e9, both
/// below 2^31. Ordinary 8-bit data is far inside it: a block's dequantised DC is at most
/// 1024 in magnitude, its workspace a few thousand.
const IDCT_I32_MAX: i32 = 8191;

crate::nn::conv::multiversion! {
    /// [`idct_islow`] in 32-bit lanes: `done` is left false, with nothing written, when a
    /// dequantised coefficient or the pass-1 workspace leaves [`IDCT_I32_MAX`] (the caller
    /// then runs [`idct_islow_ref`]).
    fn idct_i32 => idct_i32_body(
        coef: &[i32; 64], q: &[i32; 64], out: &mut [u8], stride: usize, done: &mut bool,
    )
}

/// The largest magnitude in `v`, branch-free (so that it vectorises).
#[inline(always)]
fn max_abs(v: &[i32; 64]) -> u32 {
    v.iter().fold(0u32, |m, x| m.max(x.unsigned_abs()))
}

#[inline(always)]
fn idct_i32_body(coef: &[i32; 64], q: &[i32; 64], out: &mut [u8], stride: usize, done: &mut bool) {
    // Coefficients are 16-bit and quantisers at most 65535: the products fit in 32 bits.
    let d: [i32; 64] = std::array::from_fn(|i| coef[i].wrapping_mul(q[i]));
    if max_abs(&d) > IDCT_I32_MAX as u32 {
        return;
    }
    let mut ws = [0i32; 64];
    idct_pass_i32(&d, &mut ws, (CONST_BITS - PASS1_BITS) as u32);
    if max_abs(&ws) > IDCT_I32_MAX as u32 {
        return;
    }
    // Rows as lanes: wt[i][r] = ws[r][i].
    let mut wt = [0i32; 64];
    for r in 0..8 {
        for i in 0..8 {
            wt[i * 8 + r] = ws[r * 8 + i];
        }
    }
    let mut o = [0i32; 64];
    idct_pass_i32(&wt, &mut o, (CONST_BITS + PASS1_BITS + 3) as u32);
    let mut px = [0u8; 64];
    for (p, &v) in px.iter_mut().zip(&o) {
        // range_limit in 32 bits.
        let t = ((v & 1023) ^ 512) - 512;
        *p = (t + 128).clamp(0, 255) as u8;
    }
    // px[k][r] is row r, column k.
    for r in 0..8 {
        let row = &mut out[r * stride..r * stride + 8];
        for (k, o) in row.iter_mut().enumerate() {
            *o = px[k * 8 + r];
        }
    }
    *done = true;
}

/// One 1-D islow IDCT pass in 32-bit arithmetic over eight lanes: `src[i * 8 + l]` is input
/// `i` of lane `l`, `dst[k * 8 + l]` output `k`, descaled by `n` bits. The same sums as
/// jidctint.c's passes (with its zero-AC shortcuts, which give the same values, left out).
#[inline(always)]
fn idct_pass_i32(src: &[i32; 64], dst: &mut [i32; 64], n: u32) {
    let f = |c: i64| c as i32;
    let round = 1i32 << (n - 1);
    for l in 0..8 {
        let x = |i: usize| src[i * 8 + l];
        let (z2, z3) = (x(2), x(6));
        let z1 = (z2 + z3) * f(F_0_541);
        let tmp2 = z1 + z3 * -f(F_1_847);
        let tmp3 = z1 + z2 * f(F_0_765);
        let tmp0 = (x(0) + x(4)) << CONST_BITS;
        let tmp1 = (x(0) - x(4)) << CONST_BITS;
        let (t10, t13, t11, t12) = (tmp0 + tmp3, tmp0 - tmp3, tmp1 + tmp2, tmp1 - tmp2);
        let (a0, a1, a2, a3) = (x(7), x(5), x(3), x(1));
        let (z1, z2, z3, z4) = (a0 + a3, a1 + a2, a0 + a2, a1 + a3);
        let z5 = (z3 + z4) * f(F_1_175);
        let z1 = z1 * -f(F_0_899);
        let z2 = z2 * -f(F_2_562);
        let z3 = z3 * -f(F_1_961) + z5;
        let z4 = z4 * -f(F_0_390) + z5;
        let o0 = a0 * f(F_0_298) + z1 + z3;
        let o1 = a1 * f(F_2_053) + z2 + z4;
        let o2 = a2 * f(F_3_072) + z2 + z3;
        let o3 = a3 * f(F_1_501) + z1 + z4;
        let out = |v: i32| (v + round) >> n;
        dst[l] = out(t10 + o3);
        dst[7 * 8 + l] = out(t10 - o3);
        dst[8 + l] = out(t11 + o2);
        dst[6 * 8 + l] = out(t11 - o2);
        dst[2 * 8 + l] = out(t12 + o1);
        dst[5 * 8 + l] = out(t12 - o1);
        dst[3 * 8 + l] = out(t13 + o0);
        dst[4 * 8 + l] = out(t13 - o0);
    }
}

/// `jpeg_idct_islow` as jidctint.c computes it: 64-bit intermediates (`JLONG`), a 32-bit
/// workspace (`int`), so a corrupt file's huge coefficients wrap where libjpeg's do instead of
/// overflowing.
fn idct_islow_ref(coef: &[i32; 64], q: &[i32; 64], out: &mut [u8], stride: usize) {
    let mut ws = [0i32; 64];
    for c in 0..8 {
        let d = |r: usize| coef[r * 8 + c] as i64 * q[r * 8 + c] as i64;
        if (1..8).all(|r| coef[r * 8 + c] == 0) {
            let dc = (d(0) << PASS1_BITS) as i32;
            for r in 0..8 {
                ws[r * 8 + c] = dc;
            }
            continue;
        }
        let (z2, z3) = (d(2), d(6));
        let z1 = (z2 + z3) * F_0_541;
        let tmp2 = z1 + z3 * -F_1_847;
        let tmp3 = z1 + z2 * F_0_765;
        let (z2, z3) = (d(0), d(4));
        let tmp0 = (z2 + z3) << CONST_BITS;
        let tmp1 = (z2 - z3) << CONST_BITS;
        let (t10, t13, t11, t12) = (tmp0 + tmp3, tmp0 - tmp3, tmp1 + tmp2, tmp1 - tmp2);
        let (o0, o1, o2, o3) = odd(d(7), d(5), d(3), d(1));
        let n = CONST_BITS - PASS1_BITS;
        ws[c] = descale(t10 + o3, n) as i32;
        ws[7 * 8 + c] = descale(t10 - o3, n) as i32;
        ws[8 + c] = descale(t11 + o2, n) as i32;
        ws[6 * 8 + c] = descale(t11 - o2, n) as i32;
        ws[2 * 8 + c] = descale(t12 + o1, n) as i32;
        ws[5 * 8 + c] = descale(t12 - o1, n) as i32;
        ws[3 * 8 + c] = descale(t13 + o0, n) as i32;
        ws[4 * 8 + c] = descale(t13 - o0, n) as i32;
    }
    for r in 0..8 {
        let w: [i64; 8] = std::array::from_fn(|i| ws[r * 8 + i] as i64);
        let o = &mut out[r * stride..r * stride + 8];
        if w[1..].iter().all(|&x| x == 0) {
            let v = range_limit(descale(w[0], PASS1_BITS + 3));
            o.fill(v);
            continue;
        }
        let (z2, z3) = (w[2], w[6]);
        let z1 = (z2 + z3) * F_0_541;
        let tmp2 = z1 + z3 * -F_1_847;
        let tmp3 = z1 + z2 * F_0_765;
        let tmp0 = (w[0] + w[4]) << CONST_BITS;
        let tmp1 = (w[0] - w[4]) << CONST_BITS;
        let (t10, t13, t11, t12) = (tmp0 + tmp3, tmp0 - tmp3, tmp1 + tmp2, tmp1 - tmp2);
        let (o0, o1, o2, o3) = odd(w[7], w[5], w[3], w[1]);
        let n = CONST_BITS + PASS1_BITS + 3;
        o[0] = range_limit(descale(t10 + o3, n));
        o[7] = range_limit(descale(t10 - o3, n));
        o[1] = range_limit(descale(t11 + o2, n));
        o[6] = range_limit(descale(t11 - o2, n));
        o[2] = range_limit(descale(t12 + o1, n));
        o[5] = range_limit(descale(t12 - o1, n));
        o[3] = range_limit(descale(t13 + o0, n));
        o[4] = range_limit(descale(t13 - o0, n));
    }
}

/// Odd part of the islow IDCT for inputs (x7, x5, x3, x1); returns (tmp0..tmp3).
#[inline]
fn odd(t0: i64, t1: i64, t2: i64, t3: i64) -> (i64, i64, i64, i64) {
    let z1 = t0 + t3;
    let z2 = t1 + t2;
    let z3 = t0 + t2;
    let z4 = t1 + t3;
    let z5 = (z3 + z4) * F_1_175;
    let t0 = t0 * F_0_298;
    let t1 = t1 * F_2_053;
    let t2 = t2 * F_3_072;
    let t3 = t3 * F_1_501;
    let z1 = z1 * -F_0_899;
    let z2 = z2 * -F_2_562;
    let z3 = z3 * -F_1_961 + z5;
    let z4 = z4 * -F_0_390 + z5;
    (t0 + z1 + z3, t1 + z2 + z4, t2 + z2 + z3, t3 + z1 + z4)
}

/// One decoded component plane (padded to whole blocks) and its real size.
struct Plane {
    data: Vec<u8>,
    stride: usize,
    w: usize,
    h: usize,
}

fn be16(d: &[u8], i: usize) -> Result<usize, String> {
    match (d.get(i), d.get(i + 1)) {
        (Some(&a), Some(&b)) => Ok(((a as usize) << 8) | b as usize),
        _ => Err("truncated JPEG header".into()),
    }
}

/// How a four-component (CMYK or YCCK) JPEG becomes RGB. libjpeg hands both readers the same
/// CMYK samples (YCCK converted by its `ycck_cmyk_convert`), stored inverted as Adobe writes
/// them; the readers then differ.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cmyk {
    /// OpenCV's `icvCvt_CMYK2BGR_8u_C4C3R` (what `cv2.imread` and so ultralytics see):
    /// `R = k - ((255 - c) * k >> 8)` on the stored samples, whatever the markers say.
    Cv2,
    /// Pillow's `Image.open(..).convert("RGB")`: the samples un-inverted (its "CMYK;I" raw
    /// mode, Adobe marker or not), then `cmyk2rgb`: `R = 255 - K - MULDIV255(C, 255 - K)`
    /// (what PoseFromShape's PIL loader sees).
    Pil,
}

/// What the colour conversion needs to know besides the samples.
#[derive(Clone, Copy, Debug)]
struct Colour {
    /// The Adobe APP14 marker's transform flag, if the file has one.
    adobe_transform: Option<u8>,
    cmyk: Cmyk,
}

/// Decode `data` into (width, height, RGB), four-component files as cv2 converts them
/// ([`decode_as`]). `Ok(None)`: a JPEG flavour this decoder leaves to the `image` crate.
/// `Err`: a corrupt or truncated file.
pub fn decode(data: &[u8]) -> Result<Option<(usize, usize, Vec<u8>)>, String> {
    decode_as(data, Cmyk::Cv2)
}

/// As [`decode`], CMYK / YCCK files converted to RGB as `cmyk` says.
pub fn decode_as(data: &[u8], cmyk: Cmyk) -> Result<Option<(usize, usize, Vec<u8>)>, String> {
    match decode_to(data, Some(cmyk))? {
        Some(Decoded::Rgb(w, h, rgb)) => Ok(Some((w, h, rgb))),
        _ => Ok(None),
    }
}

/// A YCbCr or gray JPEG (sequential or progressive) as ffmpeg's MJPEG decoder outputs it
/// (what `cv2.VideoCapture` reads from a Motion JPEG video; see `ffmpeg.rs`): its planes
/// before upsampling and colour conversion. `Ok(None)` for the files this path does not take
/// (four components, RGB-coded, non-integral sampling, and what [`decode`] does not take),
/// which the caller decodes as an image.
pub fn decode_ffmpeg(data: &[u8]) -> Result<Option<FfmpegPlanes>, String> {
    match decode_to(data, None)? {
        Some(Decoded::Planes(p)) => Ok(Some(p)),
        _ => Ok(None),
    }
}

enum Decoded {
    Rgb(usize, usize, Vec<u8>),
    Planes(FfmpegPlanes),
}

/// The marker parser behind [`decode_as`] (`cmyk` given: RGB as libjpeg makes it) and
/// [`decode_ffmpeg`] (`None`: ffmpeg's planes).
fn decode_to(data: &[u8], cmyk: Option<Cmyk>) -> Result<Option<Decoded>, String> {
    let ffmpeg = cmyk.is_none();
    let cmyk = cmyk.unwrap_or(Cmyk::Cv2);
    if data.len() < 4 || data[0] != 0xFF || data[1] != 0xD8 {
        return Err("not a JPEG file".into());
    }
    let mut pos = 2;
    let mut qt = [[0i32; 64]; 4];
    let mut dc_tabs: [Option<Huffman>; 4] = Default::default();
    let mut ac_tabs: [Option<Huffman>; 4] = Default::default();
    let mut comps: Vec<Comp> = Vec::new();
    let (mut width, mut height) = (0usize, 0usize);
    let mut restart = 0usize;
    let mut adobe_transform: Option<u8> = None;
    let mut progressive = false;
    // The coefficient buffer of a progressive or multi-scan sequential file.
    let mut multi: Option<multiscan::Coefs> = None;
    loop {
        // Find the next marker.
        while pos < data.len() && data[pos] != 0xFF {
            pos += 1;
        }
        while pos < data.len() && data[pos] == 0xFF {
            pos += 1;
        }
        let Some(&m) = data.get(pos) else {
            // The data ends after a complete scan, without an EOI marker: libjpeg warns
            // ("Premature end of JPEG file") and outputs what the scans coded, and so do we
            // (a cut that leaves coefficients approximate meets the smoothing check).
            return match multi {
                Some(c) => finish_multi(c, ffmpeg, adobe_transform, cmyk),
                None => Err("truncated JPEG: no image data".into()),
            };
        };
        pos += 1;
        match m {
            0xD8 | 0x01 | 0xD0..=0xD7 => continue,
            0xD9 => {
                return match multi {
                    Some(c) => finish_multi(c, ffmpeg, adobe_transform, cmyk),
                    None => Err("JPEG without image data".into()),
                };
            }
            _ => {}
        }
        let len = be16(data, pos)?;
        if len < 2 || pos + len > data.len() {
            return Err("truncated JPEG header".into());
        }
        let seg = &data[pos + 2..pos + len];
        pos += len;
        match m {
            0xC0..=0xC2 => {
                if !comps.is_empty() {
                    return Err("corrupt JPEG: two frame headers".into());
                }
                if seg.len() < 6 || seg[0] != 8 {
                    return Ok(None);
                }
                progressive = m == 0xC2;
                height = be16(seg, 1)?;
                width = be16(seg, 3)?;
                let nf = seg[5] as usize;
                if height == 0 || width == 0 {
                    return Ok(None);
                }
                // Every 8x8 block costs at least one bit in the first scan that codes it, so
                // a file holds at most 512 pixels per byte: a header claiming far more is
                // corrupt or cut short, and is refused before anything is allocated for it.
                let pixels = width * height;
                if pixels > super::image_io::MAX_PIXELS {
                    return Err(format!(
                        "JPEG is {width}x{height}, more than {} pixels",
                        super::image_io::MAX_PIXELS
                    ));
                }
                if pixels / 1024 > data.len() {
                    return Err(format!(
                        "corrupt or truncated JPEG: the header claims {width}x{height} pixels, \
                         more than its {} bytes can hold",
                        data.len()
                    ));
                }
                if nf != 1 && nf != 3 && nf != 4 {
                    return Ok(None);
                }
                if seg.len() < 6 + 3 * nf {
                    return Err("truncated JPEG frame header".into());
                }
                for i in 0..nf {
                    let b = &seg[6 + 3 * i..9 + 3 * i];
                    let (h, v) = ((b[1] >> 4) as usize, (b[1] & 15) as usize);
                    if !(1..=4).contains(&h) || !(1..=4).contains(&v) || b[2] > 3 {
                        return Err("corrupt JPEG frame header".into());
                    }
                    comps.push(Comp {
                        id: b[0],
                        h,
                        v,
                        tq: b[2] as usize,
                        td: 0,
                        ta: 0,
                    });
                }
            }
            0xC3 | 0xC5..=0xC7 | 0xC9..=0xCB | 0xCD..=0xCF => return Ok(None),
            0xC4 => {
                let mut i = 0;
                while i < seg.len() {
                    if i + 17 > seg.len() {
                        return Err("truncated JPEG Huffman table".into());
                    }
                    let (tc, th) = (seg[i] >> 4, (seg[i] & 15) as usize);
                    let mut counts = [0u8; 16];
                    counts.copy_from_slice(&seg[i + 1..i + 17]);
                    let total: usize = counts.iter().map(|&c| c as usize).sum();
                    if i + 17 + total > seg.len() || th > 3 || tc > 1 {
                        return Err("corrupt JPEG Huffman table".into());
                    }
                    let t = Huffman::new(&counts, seg[i + 17..i + 17 + total].to_vec())?;
                    if tc == 0 {
                        dc_tabs[th] = Some(t);
                    } else {
                        ac_tabs[th] = Some(t);
                    }
                    i += 17 + total;
                }
            }
            0xDB => {
                let mut i = 0;
                while i < seg.len() {
                    let (pq, tq) = (seg[i] >> 4, (seg[i] & 15) as usize);
                    if tq > 3 || pq > 1 {
                        return Err("corrupt JPEG quantisation table".into());
                    }
                    let n = if pq == 0 { 64 } else { 128 };
                    if i + 1 + n > seg.len() {
                        return Err("truncated JPEG quantisation table".into());
                    }
                    for k in 0..64 {
                        let v = if pq == 0 {
                            seg[i + 1 + k] as i32
                        } else {
                            ((seg[i + 1 + 2 * k] as i32) << 8) | seg[i + 2 + 2 * k] as i32
                        };
                        qt[tq][ZIGZAG[k]] = v;
                    }
                    i += 1 + n;
                }
            }
            0xDD => restart = be16(seg, 0)?,
            0xEE if seg.len() >= 12 && seg.starts_with(b"Adobe") => {
                adobe_transform = Some(seg[11]);
            }
            0xDA => {
                if comps.is_empty() {
                    return Err("JPEG scan before its frame header".into());
                }
                let ns = *seg.first().ok_or("truncated JPEG scan header")? as usize;
                if ns == 0 || ns > 4 {
                    return Err("corrupt JPEG scan header".into());
                }
                if seg.len() < 1 + 2 * ns + 3 {
                    return Err("truncated JPEG scan header".into());
                }
                let mut named = Vec::with_capacity(ns);
                for i in 0..ns {
                    let id = seg[1 + 2 * i];
                    let t = seg[2 + 2 * i];
                    let ci = comps
                        .iter()
                        .position(|c| c.id == id)
                        .ok_or("JPEG scan names an unknown component")?;
                    let (td, ta) = ((t >> 4) as usize, (t & 15) as usize);
                    if td > 3 || ta > 3 || named.iter().any(|&(c, _, _)| c == ci) {
                        return Err("corrupt JPEG scan header".into());
                    }
                    comps[ci].td = td;
                    comps[ci].ta = ta;
                    named.push((ci, td, ta));
                }
                if progressive || ns != comps.len() || multi.is_some() {
                    let coefs = match &mut multi {
                        Some(c) => c,
                        None => {
                            let geo = Geometry::new(width, height, &comps);
                            multi.insert(multiscan::Coefs::new(geo, &comps, progressive)?)
                        }
                    };
                    let p = &seg[1 + 2 * ns..];
                    let scan = multiscan::Scan {
                        comps: named,
                        ss: p[0] as usize,
                        se: p[1] as usize,
                        ah: (p[2] >> 4) as u32,
                        al: (p[2] & 15) as u32,
                    };
                    pos += coefs.scan(&data[pos..], &scan, &qt, &dc_tabs, &ac_tabs, restart)?;
                    continue;
                }
                let scan = SeqScan {
                    data: &data[pos..],
                    geo: Geometry::new(width, height, &comps),
                    comps: &comps,
                    qt: &qt,
                    dc_tabs: &dc_tabs,
                    ac_tabs: &ac_tabs,
                    restart,
                };
                if ffmpeg {
                    if rgb_coded(adobe_transform, &comps) {
                        return Ok(None);
                    }
                    return ffmpeg::decode(&scan).map(|o| o.map(Decoded::Planes));
                }
                let colour = Colour {
                    adobe_transform,
                    cmyk,
                };
                return scan
                    .decode(colour)
                    .map(|(w, h, rgb)| Some(Decoded::Rgb(w, h, rgb)));
            }
            _ => {}
        }
    }
}

/// Whether a three-component frame codes RGB, not YCbCr (Adobe transform 0, or no Adobe
/// marker and components named 'R', 'G', 'B'): ffmpeg outputs those as GBR planes, which the
/// ffmpeg path does not take.
fn rgb_coded(adobe_transform: Option<u8>, comps: &[Comp]) -> bool {
    adobe_transform == Some(0)
        || (adobe_transform.is_none() && comps.len() == 3 && comps.iter().map(|c| c.id).eq(*b"RGB"))
}

/// The image of a progressive or multi-scan file after its last scan: RGB as libjpeg makes
/// it, or (`ffmpeg`) ffmpeg's planes.
fn finish_multi(
    c: multiscan::Coefs,
    ffmpeg: bool,
    adobe_transform: Option<u8>,
    cmyk: Cmyk,
) -> Result<Option<Decoded>, String> {
    if ffmpeg {
        if rgb_coded(adobe_transform, c.comps()) {
            return Ok(None);
        }
        return Ok(c.finish_ffmpeg().map(Decoded::Planes));
    }
    c.finish(Colour {
        adobe_transform,
        cmyk,
    })
    .map(|o| o.map(|(w, h, rgb)| Decoded::Rgb(w, h, rgb)))
}

/// One sequential-mode block: the DC difference (added to the component's predictor) and
/// the AC run/size codes, into `coef` in natural order; `coef` must be all zeros (only the
/// coded coefficients are written).
fn decode_block(
    bits: &mut Bits,
    dc: &Huffman,
    ac: &Huffman,
    pred: &mut i32,
    coef: &mut [i32; 64],
) -> Result<(), String> {
    debug_assert!(coef.iter().all(|&c| c == 0));
    if bits.n < 32 {
        bits.refill();
    }
    let s = bits.decode(dc)? as u32;
    *pred = pred.wrapping_add(bits.receive_extend(s)?);
    // Coefficients are libjpeg's 16-bit JCOEF (the predictor is an int).
    coef[0] = *pred as i16 as i32;
    let mut k = 1;
    while k < 64 {
        if bits.n < 26 {
            // Room for a lookahead and the longest extra bits.
            bits.refill();
        }
        // A coefficient whose code and extra bits lie in the lookahead: one lookup (the same
        // bits consumed, the same value, as the steps below).
        let (t, run, v) = ac.fast_ac[bits.peek(LOOKAHEAD)? as usize];
        if t != 0 {
            bits.skip(t as u32);
            k += run as usize;
            if k > 63 {
                return Err("corrupt JPEG: coefficient index out of range".into());
            }
            coef[ZIGZAG[k]] = v as i32;
            k += 1;
            continue;
        }
        let rs = bits.decode(ac)?;
        let (r, s) = ((rs >> 4) as usize, (rs & 15) as u32);
        if s == 0 {
            if r == 15 {
                k += 16;
                continue;
            }
            break;
        }
        k += r;
        if k > 63 {
            return Err("corrupt JPEG: coefficient index out of range".into());
        }
        coef[ZIGZAG[k]] = bits.receive_extend(s)? as i16 as i32;
        k += 1;
    }
    Ok(())
}

/// Frame geometry: the sampling maxima, MCUs per row and column, and how each component's
/// samples are laid out (a one-component frame is one block per MCU whatever its factors).
#[derive(Clone, Copy)]
struct Geometry {
    width: usize,
    height: usize,
    single: bool,
    hmax: usize,
    vmax: usize,
    mcux: usize,
    mcuy: usize,
}

impl Geometry {
    fn new(width: usize, height: usize, comps: &[Comp]) -> Geometry {
        let single = comps.len() == 1;
        let (hmax, vmax) = if single {
            (1, 1)
        } else {
            (
                comps.iter().map(|c| c.h).max().unwrap_or(1),
                comps.iter().map(|c| c.v).max().unwrap_or(1),
            )
        };
        Geometry {
            width,
            height,
            single,
            hmax,
            vmax,
            mcux: width.div_ceil(8 * hmax),
            mcuy: height.div_ceil(8 * vmax),
        }
    }

    /// Component `c`'s sampling factors in this frame.
    fn samp(&self, c: &Comp) -> (usize, usize) {
        if self.single { (1, 1) } else { (c.h, c.v) }
    }

    /// Blocks per row and column covering component `c`'s own samples (a non-interleaved
    /// scan's blocks; an interleaved scan also codes the MCUs' padding blocks).
    fn comp_blocks(&self, c: &Comp) -> (usize, usize) {
        let (h, v) = self.samp(c);
        (
            (self.width * h).div_ceil(8 * self.hmax),
            (self.height * v).div_ceil(8 * self.vmax),
        )
    }

    /// Zeroed sample planes, whole MCUs of each component.
    fn planes(&self, comps: &[Comp]) -> Vec<Plane> {
        comps
            .iter()
            .map(|c| {
                let (h, v) = self.samp(c);
                let stride = self.mcux * h * 8;
                let rows = self.mcuy * v * 8;
                Plane {
                    data: vec![0u8; stride * rows],
                    stride,
                    w: (self.width * h).div_ceil(self.hmax),
                    h: (self.height * v).div_ceil(self.vmax),
                }
            })
            .collect()
    }
}

/// A single-scan sequential frame: its entropy-coded data and what decoding it needs.
struct SeqScan<'a> {
    data: &'a [u8],
    geo: Geometry,
    comps: &'a [Comp],
    qt: &'a [[i32; 64]; 4],
    dc_tabs: &'a [Option<Huffman>; 4],
    ac_tabs: &'a [Option<Huffman>; 4],
    restart: usize,
}

/// Entropy-decoding state of a [`SeqScan`]: the bit reader, the DC predictors and each
/// component's (DC, AC) tables.
struct Entropy<'a> {
    bits: Bits<'a>,
    pred: Vec<i32>,
    tables: Vec<(&'a Huffman, &'a Huffman)>,
}

impl<'a> SeqScan<'a> {
    /// MCUs per row and MCU rows (a single component's blocks, in non-interleaved order,
    /// cover its real size only).
    fn grid(&self) -> (usize, usize) {
        if self.geo.single {
            self.geo.comp_blocks(&self.comps[0])
        } else {
            (self.geo.mcux, self.geo.mcuy)
        }
    }

    /// Coefficients of one MCU row (64 per block, blocks in coding order).
    fn row_len(&self) -> usize {
        let per_mcu: usize = self
            .comps
            .iter()
            .map(|c| {
                let (h, v) = self.geo.samp(c);
                h * v
            })
            .sum();
        self.grid().0 * per_mcu * 64
    }

    /// A decoder at the start of the scan's data (checks that its tables exist).
    fn entropy(&self) -> Result<Entropy<'a>, String> {
        let mut tables = Vec::with_capacity(self.comps.len());
        for c in self.comps {
            match (&self.dc_tabs[c.td], &self.ac_tabs[c.ta]) {
                (Some(dc), Some(ac)) => tables.push((dc, ac)),
                _ => return Err("JPEG scan uses an undefined Huffman table".into()),
            }
        }
        Ok(Entropy {
            bits: Bits::new(self.data),
            pred: vec![0; self.comps.len()],
            tables,
        })
    }

    /// Entropy-decode MCU row `my` into `out` ([`Self::row_len`] coefficients, all zero on
    /// entry: natural order, not dequantised; the DC is the predictor as a 16-bit JCOEF),
    /// handling the restart markers inside it.
    fn decode_row(&self, e: &mut Entropy, my: usize, out: &mut [i32]) -> Result<(), String> {
        let (bx_n, _) = self.grid();
        let mut blocks = out.chunks_exact_mut(64);
        for mx in 0..bx_n {
            let mcu = my * bx_n + mx;
            if self.restart > 0 && mcu > 0 && mcu.is_multiple_of(self.restart) {
                e.bits.restart()?;
                e.pred.iter_mut().for_each(|p| *p = 0);
            }
            for (ci, c) in self.comps.iter().enumerate() {
                let (h, v) = self.geo.samp(c);
                let (dc, ac) = e.tables[ci];
                for _ in 0..h * v {
                    let coef: &mut [i32; 64] = blocks
                        .next()
                        .and_then(|b| b.try_into().ok())
                        .ok_or("JPEG MCU row buffer")?;
                    decode_block(&mut e.bits, dc, ac, &mut e.pred[ci], coef)?;
                }
            }
        }
        Ok(())
    }

    /// Hand each block of MCU row `my` (`coefs` as [`Self::decode_row`] left them) to `put`
    /// with its component's index and its top-left sample in that component's plane.
    fn place(
        &self,
        my: usize,
        coefs: &[i32],
        mut put: impl FnMut(usize, usize, usize, &[i32; 64]),
    ) {
        let (bx_n, _) = self.grid();
        let mut blocks = coefs.chunks_exact(64);
        for mx in 0..bx_n {
            for (ci, c) in self.comps.iter().enumerate() {
                let (h, v) = self.geo.samp(c);
                for by in 0..v {
                    for bx in 0..h {
                        let Some(b) = blocks.next().and_then(|b| b.try_into().ok()) else {
                            return;
                        };
                        put(ci, (mx * h + bx) * 8, (my * v + by) * 8, b);
                    }
                }
            }
        }
    }

    /// Entropy-decode every MCU row, in order, into `sink`: with more than one worker thread
    /// and a large frame, on two at once (entropy decoding on one, `sink` on the other:
    /// [`pipeline`]).
    fn run(&self, sink: &mut impl McuRows) -> Result<(), String> {
        let mut e = self.entropy()?;
        let n = self.grid().1;
        let (width, height) = (self.geo.width, self.geo.height);
        if rayon::current_num_threads() > 1 && n >= 4 && width * height >= pipeline_min_pixels() {
            pipeline::run(self, &mut e, sink)?;
        } else {
            let mut row = vec![0i32; self.row_len()];
            for my in 0..n {
                self.decode_row(&mut e, my, &mut row)?;
                sink.take(&row);
                row.fill(0);
            }
        }
        e.bits.complete()
    }

    /// Decode to RGB as libjpeg-turbo does.
    fn decode(&self, colour: Colour) -> Result<(usize, usize, Vec<u8>), String> {
        let (width, height) = (self.geo.width, self.geo.height);
        let rows = colour::Rows::new(self.comps, &self.geo, colour)?;
        let mut rgb = vec![0u8; width * height * 3];
        let mut out = Emitter {
            scan: self,
            planes: self.geo.planes(self.comps),
            rows,
            rgb: &mut rgb,
            next: 0,
            emitted: 0,
        };
        self.run(&mut out)?;
        debug_assert_eq!(out.emitted, height);
        Ok((width, height, rgb))
    }
}

/// What takes a scan's decoded MCU rows, in order ([`SeqScan::run`]).
trait McuRows: Send {
    /// MCU rows taken so far.
    fn taken(&self) -> usize;
    /// Take MCU row [`Self::taken`]: its coefficients, as [`SeqScan::decode_row`] left them.
    fn take(&mut self, coefs: &[i32]);
}

/// Frames smaller than this (pixels) decode on one thread: the second would save less than
/// it costs to start.
const PIPELINE_MIN_PIXELS: usize = 1 << 16;

#[cfg(not(test))]
fn pipeline_min_pixels() -> usize {
    PIPELINE_MIN_PIXELS
}

#[cfg(test)]
thread_local! {
    /// [`PIPELINE_MIN_PIXELS`], lowered by tests on their own thread to send the small
    /// fixture files through the two-thread path.
    static MIN_PIXELS: std::cell::Cell<usize> = const { std::cell::Cell::new(PIPELINE_MIN_PIXELS) };
}

#[cfg(test)]
fn pipeline_min_pixels() -> usize {
    MIN_PIXELS.with(|m| m.get())
}

/// The second half of decoding a [`SeqScan`]: inverse-transforms decoded MCU rows, in
/// order, into the sample planes and writes each RGB row once the sample rows it reads
/// (its own and one beyond) are there.
struct Emitter<'s, 'o> {
    scan: &'s SeqScan<'s>,
    planes: Vec<Plane>,
    rows: colour::Rows,
    rgb: &'o mut [u8],
    /// MCU rows consumed.
    next: usize,
    /// RGB rows written.
    emitted: usize,
}

impl McuRows for Emitter<'_, '_> {
    fn taken(&self) -> usize {
        self.next
    }

    fn take(&mut self, coefs: &[i32]) {
        let (scan, planes) = (self.scan, &mut self.planes);
        let my = self.next;
        scan.place(my, coefs, |ci, x0, y0, coef| {
            let p = &mut planes[ci];
            let stride = p.stride;
            let q = &scan.qt[scan.comps[ci].tq];
            idct_islow(coef, q, &mut p.data[y0 * stride + x0..], stride);
        });
        self.next += 1;
        let geo = &scan.geo;
        let (width, height) = (geo.width, geo.height);
        let last = self.next == scan.grid().1;
        // A single component is not upsampled: its rows are final as they are decoded.
        // Otherwise an output row may read the first sample row of the MCU row below.
        let mcu_rows = if geo.single { 8 } else { 8 * geo.vmax };
        let ready = if last {
            height
        } else if geo.single {
            (self.next * mcu_rows).min(height)
        } else {
            (my * mcu_rows).min(height)
        };
        while self.emitted < ready {
            let y = self.emitted;
            self.rows.row(
                &self.planes,
                y,
                &mut self.rgb[3 * width * y..3 * width * (y + 1)],
            );
            self.emitted += 1;
        }
    }
}

/// (class and id, code counts per length, symbols) of the four tables of ITU-T T.81 Annex
/// K.3: DC and AC, luminance and chrominance.
const STD_HUFFMAN: [(u8, [u8; 16], &[u8]); 4] = [
    (
        0x00,
        [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0],
        &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
    ),
    (
        0x01,
        [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0],
        &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
    ),
    (
        0x10,
        [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 0x7d],
        &[
            0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51,
            0x61, 0x07, 0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42, 0xb1, 0xc1,
            0x15, 0x52, 0xd1, 0xf0, 0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0a, 0x16, 0x17, 0x18,
            0x19, 0x1a, 0x25, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39,
            0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57,
            0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75,
            0x76, 0x77, 0x78, 0x79, 0x7a, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92,
            0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7,
            0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3,
            0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8,
            0xd9, 0xda, 0xe1, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf1, 0xf2,
            0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa,
        ],
    ),
    (
        0x11,
        [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 0x77],
        &[
            0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07,
            0x61, 0x71, 0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xa1, 0xb1, 0xc1, 0x09,
            0x23, 0x33, 0x52, 0xf0, 0x15, 0x62, 0x72, 0xd1, 0x0a, 0x16, 0x24, 0x34, 0xe1, 0x25,
            0xf1, 0x17, 0x18, 0x19, 0x1a, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x35, 0x36, 0x37, 0x38,
            0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56,
            0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74,
            0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89,
            0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5,
            0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba,
            0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6,
            0xd7, 0xd8, 0xd9, 0xda, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf2,
            0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa,
        ],
    ),
];

/// Whether `jpeg` is progressive or codes its components in more than one scan: the files
/// the `image` crate's decoder gets wrong (zune-jpeg 0.5 turns a sequential file with one
/// scan per component into stripes) or only approximately (progressive), which the fast
/// paths of the video sources therefore hand to [`decode`]. Reads the markers up to the
/// first scan header; `false` for anything it cannot walk (the decoder reports that).
pub fn is_multiscan(jpeg: &[u8]) -> bool {
    if !jpeg.starts_with(&[0xFF, 0xD8]) {
        return false;
    }
    let (mut i, mut nf) = (2usize, None);
    while i + 4 <= jpeg.len() {
        if jpeg[i] != 0xFF {
            return false;
        }
        let m = jpeg[i + 1];
        if m == 0xFF {
            i += 1;
            continue;
        }
        let len = ((jpeg[i + 2] as usize) << 8) | jpeg[i + 3] as usize;
        let seg = jpeg.get(i + 4..i + 2 + len.max(2));
        match (m, seg) {
            (0xC2, _) => return true,
            (0xC0 | 0xC1, Some(seg)) if seg.len() >= 6 => nf = Some(seg[5]),
            (0xDA, Some(seg)) if !seg.is_empty() => return nf.is_some_and(|nf| seg[0] != nf),
            (0xD9 | 0xDA, _) => return false,
            _ => {}
        }
        i += 2 + len;
    }
    false
}

/// Decode any image file the `image` crate reads. JPEGs go through [`decode`]
/// (libjpeg-turbo's pixels, as cv2 and PIL give them) when `exact` or when they are
/// [`is_multiscan`] (which the crate's decoder gets wrong); baseline JPEGs otherwise through
/// the crate's faster decoder, as do the flavours [`decode`] leaves to it. CMYK / YCCK files
/// become RGB as PIL makes them when `exact` (its callers follow PIL), as cv2 does otherwise
/// ([`Cmyk`]). A JPEG without Huffman tables gets the standard ones first
/// (`with_default_huffman`); a WebP shorter than its RIFF header is refused, as libwebp
/// refuses it. TIFFs as cv2 reads them ([`super::tiff`]); when `exact` only the kinds PIL
/// reads the same. No EXIF orientation is applied (PIL's `Image.open` applies none either).
pub fn decode_image(bytes: &[u8], exact: bool) -> Result<image::DynamicImage, String> {
    let fixed = with_default_huffman(bytes);
    let bytes = fixed.as_deref().unwrap_or(bytes);
    if bytes.starts_with(&[0xFF, 0xD8])
        && (exact || is_multiscan(bytes))
        && let Some((w, h, rgb)) = decode_as(bytes, if exact { Cmyk::Pil } else { Cmyk::Cv2 })?
    {
        return image::RgbImage::from_raw(w as u32, h as u32, rgb)
            .map(image::DynamicImage::ImageRgb8)
            .ok_or_else(|| "JPEG size mismatch".to_string());
    }
    if let Some(e) = super::image_io::webp_truncation(bytes) {
        return Err(e);
    }
    if super::tiff::is_tiff(bytes) {
        // With `exact`, only the kinds Pillow converts as libtiff does.
        let img = super::tiff::decode_as(bytes, exact)?;
        return image::RgbImage::from_raw(img.width as u32, img.height as u32, img.data)
            .map(image::DynamicImage::ImageRgb8)
            .ok_or_else(|| "TIFF size mismatch".to_string());
    }
    image::load_from_memory(bytes).map_err(|e| e.to_string())
}

/// `jpeg` with the standard Huffman tables inserted before its scan, if it defines none:
/// Motion JPEG frames from many webcams and capture cards (the "AVI1" convention) leave them
/// out and rely on the decoder knowing them, as ffmpeg's `mjpeg2jpeg` does. `None` when the
/// frame has tables of its own (or its markers cannot be walked: the decoder reports that).
pub(crate) fn with_default_huffman(jpeg: &[u8]) -> Option<Vec<u8>> {
    if !jpeg.starts_with(&[0xFF, 0xD8]) {
        return None;
    }
    let mut i = 2;
    let sos = loop {
        while jpeg.get(i) == Some(&0xFF) && jpeg.get(i + 1) == Some(&0xFF) {
            i += 1;
        }
        if jpeg.get(i) != Some(&0xFF) {
            return None;
        }
        match *jpeg.get(i + 1)? {
            0xC4 => return None,
            0xDA => break i,
            0x01 | 0xD0..=0xD7 => i += 2,
            _ => {
                let len = u16::from_be_bytes([*jpeg.get(i + 2)?, *jpeg.get(i + 3)?]) as usize;
                if len < 2 {
                    return None;
                }
                i += 2 + len;
            }
        }
    };
    // The DHT segment of the four tables, made once.
    static DHT: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    let dht = DHT.get_or_init(|| {
        let mut body = Vec::new();
        for (class_id, counts, symbols) in &STD_HUFFMAN {
            body.push(*class_id);
            body.extend_from_slice(counts);
            body.extend_from_slice(symbols);
        }
        let mut seg = vec![0xFF, 0xC4];
        seg.extend_from_slice(&((body.len() + 2) as u16).to_be_bytes());
        seg.extend_from_slice(&body);
        seg
    });
    let mut out = Vec::with_capacity(jpeg.len() + dht.len());
    out.extend_from_slice(&jpeg[..sos]);
    out.extend_from_slice(dht);
    out.extend_from_slice(&jpeg[sos..]);
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::rng::SplitMix64;

    /// The 32-bit IDCT gives jidctint.c's samples (the 64-bit reference) on blocks of every
    /// kind: sparse and dense, magnitudes up to the 32-bit bound and past it (where it hands
    /// over to the reference), 8- and 16-bit quantisers, corrupt-file extremes.
    #[test]
    fn idct_i32_matches_the_reference() {
        let mut r = SplitMix64::new(99);
        let mut fast = 0;
        for case in 0..20_000 {
            let (qmax, cmax, density) = match case % 5 {
                0 => (16, 64, 0.1),
                1 => (99, 1024, 0.3),
                2 => (255, 2047, 0.05),
                3 => (255, 200, 1.0),
                _ => (65535, 32767, 0.02),
            };
            let q: [i32; 64] = std::array::from_fn(|_| 1 + (r.next_u64() % qmax) as i32);
            let coef: [i32; 64] = std::array::from_fn(|i| {
                let on = i == 0 || (r.next_u64() % 1000) as f64 / 1000.0 < density;
                if on {
                    let m = (r.next_u64() % (2 * cmax + 1)) as i32 - cmax as i32;
                    m / (1 + (i as i32) / 4)
                } else {
                    0
                }
            });
            let stride = 11;
            let mut want = vec![7u8; 8 * stride];
            let mut got = want.clone();
            idct_islow_ref(&coef, &q, &mut want, stride);
            idct_islow(&coef, &q, &mut got, stride);
            assert_eq!(got, want, "case {case}: coef {coef:?} q {q:?}");
            // How many took the 32-bit path.
            let mut done = false;
            idct_i32(&coef, &q, &mut got, stride, &mut done);
            fast += usize::from(done);
        }
        assert!(fast > 3_000, "{fast} blocks on the 32-bit path");
    }

    /// The two-thread decoding of a sequential scan gives the one-thread bytes, libjpeg's and
    /// ffmpeg's, and the same error for a damaged file (without hanging): every sequential
    /// fixture (all sampling kinds, restart markers, gray, CMYK), cut at many points and with
    /// bytes flipped.
    #[test]
    fn two_threads_decode_what_one_does() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/jpeg");
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let mut r = SplitMix64::new(7);
        let mut files = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let bytes = std::fs::read(&path).unwrap();
            if path.extension().is_none_or(|e| e != "jpg") || is_multiscan(&bytes) {
                continue;
            }
            files += 1;
            let mut variants = vec![bytes.clone()];
            for k in 1..12 {
                variants.push(bytes[..bytes.len() * k / 12].to_vec());
            }
            for _ in 0..8 {
                let mut b = bytes.clone();
                let at = bytes.len() / 4 + (r.next_u64() as usize) % (bytes.len() * 3 / 4);
                b[at] ^= 1 << (r.next_u64() % 8);
                variants.push(b);
            }
            for (i, v) in variants.iter().enumerate() {
                let a = one.install(|| (decode(v), decode_ffmpeg(v)));
                let b = two.install(|| {
                    MIN_PIXELS.with(|m| m.set(0));
                    (decode(v), decode_ffmpeg(v))
                });
                assert_eq!(a, b, "{} variant {i}", path.display());
            }
        }
        assert!(files >= 8, "{files} sequential fixtures");
    }
}
