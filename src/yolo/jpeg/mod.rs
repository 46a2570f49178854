//! A JPEG decoder (Huffman-coded, 8-bit: baseline, extended sequential and progressive) that
//! reproduces libjpeg-turbo's output bit for bit, which is what OpenCV's `cv2.imread` (and so
//! ultralytics) sees: the accurate integer IDCT (`jidctint.c`, with its range-limit table),
//! "fancy" triangular chroma upsampling (`jdsample.c`: h2v1, h2v2, h1v2; integral box
//! otherwise) with the edge rows duplicated, and the fixed-point YCbCr -> RGB tables of
//! `jdcolor.c`. A single-scan file is decoded block by block straight into sample planes;
//! progressive and multi-scan sequential files go through a coefficient buffer
//! (`multiscan.rs`).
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

mod ffmpeg;
mod multiscan;

pub use ffmpeg::Planes as FfmpegPlanes;

const ZIGZAG: [usize; 64] = [
    0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20,
    13, 6, 7, 14, 21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59,
    52, 45, 38, 31, 39, 46, 53, 60, 61, 54, 47, 55, 62, 63,
];

const TRUNCATED: &str = "truncated JPEG: the entropy-coded data ends before the image is complete";

#[derive(Clone, Default)]
struct Huffman {
    maxcode: [i32; 18],
    valptr: [i32; 17],
    mincode: [i32; 17],
    vals: Vec<u8>,
    /// 9-bit lookahead: (length, symbol), length 0 = slow path.
    fast: Vec<(u8, u8)>,
    /// 9-bit lookahead of a whole AC coefficient, where its code and extra bits fit in
    /// nine: (bits of both, zero run, value), bits 0 = not there (longer, or an EOB / ZRL
    /// symbol).
    fast_ac: Vec<(u8, u8, i16)>,
}

impl Huffman {
    fn new(counts: &[u8; 16], vals: Vec<u8>) -> Result<Huffman, String> {
        let mut h = Huffman {
            vals,
            fast: vec![(0, 0); 512],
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
        for len in 1..=9u32 {
            for _ in 0..counts[len as usize - 1] {
                let shift = 9 - len;
                for fill in 0..(1u32 << shift) {
                    let e = ((code << shift) | fill) as usize;
                    if e < 512 {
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
                if len == 0 || s == 0 || len as u32 + s > 9 {
                    return (0, 0, 0);
                }
                let v = ((look >> (9 - len as u32 - s)) & ((1 << s) - 1)) as i32;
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

    #[inline]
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

    /// Whether every bit decoding consumed came from the data (none of the zeros `fill`
    /// appended past its end): checked when a scan ends.
    fn complete(&self) -> Result<(), String> {
        if self.n < self.fake {
            return Err(TRUNCATED.into());
        }
        Ok(())
    }

    #[inline]
    fn peek(&mut self, k: u32) -> Result<u32, String> {
        self.fill(k)?;
        Ok(((self.acc >> (self.n - k)) & ((1u64 << k) - 1)) as u32)
    }

    #[inline]
    fn skip(&mut self, k: u32) {
        self.n -= k;
        self.acc &= (1u64 << self.n) - 1;
    }

    #[inline]
    fn bits(&mut self, k: u32) -> Result<i32, String> {
        if k == 0 {
            return Ok(0);
        }
        let v = self.peek(k)?;
        self.skip(k);
        Ok(v as i32)
    }

    #[inline]
    fn decode(&mut self, h: &Huffman) -> Result<u8, String> {
        let look = self.peek(9)? as usize;
        let (len, sym) = h.fast[look];
        if len > 0 {
            self.skip(len as u32);
            return Ok(sym);
        }
        let mut code = self.bits(9)?;
        let mut len = 9usize;
        while len < 17 && code > h.maxcode[len] {
            code = (code << 1) | self.bits(1)?;
            len += 1;
        }
        if len > 16 {
            return Err("corrupt JPEG: bad Huffman code".into());
        }
        let i = h.valptr[len] + code - h.mincode[len];
        h.vals
            .get(i as usize)
            .copied()
            .ok_or_else(|| "corrupt JPEG: bad Huffman code".to_string())
    }

    #[inline]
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

impl Plane {
    #[inline]
    fn at(&self, x: usize, y: usize) -> i32 {
        self.data[y * self.stride + x] as i32
    }
}

/// Upsample one plane to `out_w x out_h` like libjpeg-turbo's jdsample.c.
fn upsample(
    p: &Plane,
    hr: usize,
    vr: usize,
    out_w: usize,
    out_h: usize,
) -> Result<Vec<u8>, String> {
    let mut out = vec![0u8; out_w * out_h];
    let dw = p.w;
    let row_clamped = |y: isize| -> usize { y.clamp(0, p.h as isize - 1) as usize };
    match (hr, vr) {
        (1, 1) => {
            for y in 0..out_h {
                out[y * out_w..(y + 1) * out_w]
                    .copy_from_slice(&p.data[y * p.stride..y * p.stride + out_w]);
            }
        }
        (2, 1) if dw > 2 => {
            let mut row = vec![0u8; 2 * dw];
            for y in 0..out_h {
                let r = &p.data[y * p.stride..y * p.stride + dw];
                row[0] = r[0];
                row[1] = ((r[0] as i32 * 3 + r[1] as i32 + 2) >> 2) as u8;
                for c in 1..dw - 1 {
                    let v = r[c] as i32 * 3;
                    row[2 * c] = ((v + r[c - 1] as i32 + 1) >> 2) as u8;
                    row[2 * c + 1] = ((v + r[c + 1] as i32 + 2) >> 2) as u8;
                }
                let l = dw - 1;
                row[2 * l] = ((r[l] as i32 * 3 + r[l - 1] as i32 + 1) >> 2) as u8;
                row[2 * l + 1] = r[l];
                out[y * out_w..(y + 1) * out_w].copy_from_slice(&row[..out_w]);
            }
        }
        (2, 2) if dw > 2 => {
            let mut row = vec![0u8; 2 * dw];
            // Column sums of this row (x3) and its nearer neighbour row, then the
            // horizontal triangle over them.
            let mut cs = vec![0i32; dw];
            for oy in 0..out_h {
                let y = oy / 2;
                let other = if oy % 2 == 0 {
                    row_clamped(y as isize - 1)
                } else {
                    row_clamped(y as isize + 1)
                };
                let cur = &p.data[y * p.stride..y * p.stride + dw];
                let oth = &p.data[other * p.stride..other * p.stride + dw];
                for ((d, &a), &b) in cs.iter_mut().zip(cur).zip(oth) {
                    *d = a as i32 * 3 + b as i32;
                }
                row[0] = ((cs[0] * 4 + 8) >> 4) as u8;
                row[1] = ((cs[0] * 3 + cs[1] + 7) >> 4) as u8;
                for (w, o) in cs.windows(3).zip(row[2..].chunks_exact_mut(2)) {
                    let t = w[1] * 3;
                    o[0] = ((t + w[0] + 8) >> 4) as u8;
                    o[1] = ((t + w[2] + 7) >> 4) as u8;
                }
                let (l, this, last) = (dw - 1, cs[dw - 1], cs[dw - 2]);
                row[2 * l] = ((this * 3 + last + 8) >> 4) as u8;
                row[2 * l + 1] = ((this * 4 + 7) >> 4) as u8;
                out[oy * out_w..(oy + 1) * out_w].copy_from_slice(&row[..out_w]);
            }
        }
        (1, 2) => {
            for oy in 0..out_h {
                let y = oy / 2;
                let (other, bias) = if oy % 2 == 0 {
                    (row_clamped(y as isize - 1), 1)
                } else {
                    (row_clamped(y as isize + 1), 2)
                };
                for x in 0..out_w {
                    out[oy * out_w + x] = ((p.at(x, y) * 3 + p.at(x, other) + bias) >> 2) as u8;
                }
            }
        }
        (hr, vr) if hr >= 1 && vr >= 1 => {
            for oy in 0..out_h {
                let y = oy / vr;
                for x in 0..out_w {
                    out[oy * out_w + x] = p.data[y * p.stride + x / hr];
                }
            }
        }
        _ => return Err("unsupported sampling".into()),
    }
    Ok(out)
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
/// the AC run/size codes, into `coef` in natural order.
fn decode_block(
    bits: &mut Bits,
    dc: &Huffman,
    ac: &Huffman,
    pred: &mut i32,
    coef: &mut [i32; 64],
) -> Result<(), String> {
    coef.fill(0);
    let s = bits.decode(dc)? as u32;
    *pred = pred.wrapping_add(bits.receive_extend(s)?);
    // Coefficients are libjpeg's 16-bit JCOEF (the predictor is an int).
    coef[0] = *pred as i16 as i32;
    let mut k = 1;
    while k < 64 {
        // A coefficient whose code and extra bits lie in the next nine: one lookup (the same
        // bits consumed, the same value, as the steps below).
        let (t, run, v) = ac.fast_ac[bits.peek(9)? as usize];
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

impl SeqScan<'_> {
    /// Entropy-decode every block, handing each to `put` with its component's index, its
    /// top-left sample in that component's plane and its coefficients (natural order, not
    /// dequantised; the DC is the predictor as a 16-bit JCOEF).
    fn blocks(&self, mut put: impl FnMut(usize, usize, usize, &[i32; 64])) -> Result<(), String> {
        let (geo, comps) = (&self.geo, self.comps);
        for c in comps {
            if self.dc_tabs[c.td].is_none() || self.ac_tabs[c.ta].is_none() {
                return Err("JPEG scan uses an undefined Huffman table".into());
            }
        }
        let mut bits = Bits::new(self.data);
        let mut pred = vec![0i32; comps.len()];
        let mut coef = [0i32; 64];
        // Single component: blocks cover its real size only (non-interleaved order).
        let (bx_n, by_n) = if geo.single {
            geo.comp_blocks(&comps[0])
        } else {
            (geo.mcux, geo.mcuy)
        };
        let restart = self.restart;
        for mcu in 0..bx_n * by_n {
            if restart > 0 && mcu > 0 && mcu % restart == 0 {
                bits.restart()?;
                pred.iter_mut().for_each(|p| *p = 0);
            }
            let (mx, my) = (mcu % bx_n, mcu / bx_n);
            for (ci, c) in comps.iter().enumerate() {
                let (h, v) = geo.samp(c);
                let dc = self.dc_tabs[c.td].as_ref().ok_or("missing DC table")?;
                let ac = self.ac_tabs[c.ta].as_ref().ok_or("missing AC table")?;
                for by in 0..v {
                    for bx in 0..h {
                        decode_block(&mut bits, dc, ac, &mut pred[ci], &mut coef)?;
                        put(ci, (mx * h + bx) * 8, (my * v + by) * 8, &coef);
                    }
                }
            }
        }
        bits.complete()
    }

    /// Decode to RGB as libjpeg-turbo does.
    fn decode(&self, colour: Colour) -> Result<(usize, usize, Vec<u8>), String> {
        let mut planes = self.geo.planes(self.comps);
        self.blocks(|ci, x0, y0, coef| {
            let p = &mut planes[ci];
            let stride = p.stride;
            let q = &self.qt[self.comps[ci].tq];
            idct_islow(coef, q, &mut p.data[y0 * stride + x0..], stride);
        })?;
        planes_to_rgb(planes, self.comps, &self.geo, colour)
    }
}

/// Upsample the decoded sample planes and convert them to RGB as libjpeg-turbo does.
fn planes_to_rgb(
    planes: Vec<Plane>,
    comps: &[Comp],
    geo: &Geometry,
    colour: Colour,
) -> Result<(usize, usize, Vec<u8>), String> {
    let adobe_transform = colour.adobe_transform;
    let (width, height, hmax, vmax) = (geo.width, geo.height, geo.hmax, geo.vmax);
    let mut rgb = vec![0u8; width * height * 3];
    if geo.single {
        let p = &planes[0];
        for y in 0..height {
            for x in 0..width {
                let v = p.data[y * p.stride + x];
                rgb[(y * width + x) * 3..(y * width + x) * 3 + 3].copy_from_slice(&[v, v, v]);
            }
        }
        return Ok((width, height, rgb));
    }
    let mut full = Vec::with_capacity(3);
    for (ci, c) in comps.iter().enumerate() {
        if hmax % c.h != 0 || vmax % c.v != 0 {
            return Err("unsupported JPEG sampling factors".into());
        }
        full.push(upsample(
            &planes[ci],
            hmax / c.h,
            vmax / c.v,
            width,
            height,
        )?);
    }
    drop(planes);
    if comps.len() == 4 {
        return Ok((width, height, cmyk_to_rgb(&full, width * height, colour)));
    }
    let is_rgb = adobe_transform == Some(0)
        || (adobe_transform.is_none()
            && comps[0].id == b'R'
            && comps[1].id == b'G'
            && comps[2].id == b'B');
    if is_rgb {
        for i in 0..width * height {
            rgb[3 * i] = full[0][i];
            rgb[3 * i + 1] = full[1][i];
            rgb[3 * i + 2] = full[2][i];
        }
        return Ok((width, height, rgb));
    }
    let t = YccTables::new();
    let n = width * height;
    let px = rgb.chunks_exact_mut(3).zip(&full[0][..n]);
    for ((o, &y), (&cb, &cr)) in px.zip(full[1][..n].iter().zip(&full[2][..n])) {
        o.copy_from_slice(&t.rgb(y, cb, cr));
    }
    Ok((width, height, rgb))
}

/// jdcolor.c `build_ycc_rgb_table` (SCALEBITS 16): R = Y + cr_r[Cr], B = Y + cb_b[Cb],
/// G = Y + ((cb_g[Cb] + cr_g[Cr]) >> 16) (`cb_g` carries the rounding half).
pub(crate) struct YccTables {
    cr_r: [i32; 256],
    cb_b: [i32; 256],
    cr_g: [i32; 256],
    cb_g: [i32; 256],
}

impl YccTables {
    pub(crate) fn new() -> YccTables {
        const ONE_HALF: i32 = 1 << 15;
        let fix = |x: f64| (x * 65536.0 + 0.5) as i32;
        let mut t = YccTables {
            cr_r: [0; 256],
            cb_b: [0; 256],
            cr_g: [0; 256],
            cb_g: [0; 256],
        };
        for i in 0..256 {
            let x = i as i32 - 128;
            t.cr_r[i] = (fix(1.40200) * x + ONE_HALF) >> 16;
            t.cb_b[i] = (fix(1.77200) * x + ONE_HALF) >> 16;
            t.cr_g[i] = -fix(0.71414) * x;
            t.cb_g[i] = -fix(0.34414) * x + ONE_HALF;
        }
        t
    }

    /// One pixel, clamped as libjpeg's range limit does.
    #[inline(always)]
    pub(crate) fn rgb(&self, y: u8, cb: u8, cr: u8) -> [u8; 3] {
        let (y, cb, cr) = (y as i32, cb as usize, cr as usize);
        let clamp = |v: i32| v.clamp(0, 255) as u8;
        [
            clamp(y + self.cr_r[cr]),
            clamp(y + ((self.cb_g[cb] + self.cr_g[cr]) >> 16)),
            clamp(y + self.cb_b[cb]),
        ]
    }
}

/// The four upsampled planes of a CMYK or YCCK file as RGB. The colour space is libjpeg's
/// (`jdapimin.c` `default_decompress_parms`): YCCK where an Adobe marker's transform is not
/// 0, CMYK otherwise; YCCK becomes CMYK by `ycck_cmyk_convert` (255 - the YCbCr -> RGB
/// result, K passed through), and CMYK becomes RGB as `colour.cmyk` says.
fn cmyk_to_rgb(full: &[Vec<u8>], n: usize, colour: Colour) -> Vec<u8> {
    let ycck = colour.adobe_transform.is_some_and(|t| t != 0);
    let t = ycck.then(YccTables::new);
    let mut rgb = vec![0u8; n * 3];
    for (i, o) in rgb.chunks_exact_mut(3).enumerate() {
        let (a, b, c, k) = (full[0][i], full[1][i], full[2][i], full[3][i] as i32);
        let cmy = match &t {
            Some(t) => t.rgb(a, b, c).map(|v| 255 - v),
            None => [a, b, c],
        };
        for (d, &v) in o.iter_mut().zip(&cmy) {
            let v = v as i32;
            *d = match colour.cmyk {
                Cmyk::Cv2 => (k - (((255 - v) * k) >> 8)) as u8,
                Cmyk::Pil => {
                    // Un-inverted ("CMYK;I") with or without an Adobe marker: nk = 255 - K.
                    let (v, nk) = (255 - v, k);
                    let t = v * nk + 128;
                    (nk - (((t >> 8) + t) >> 8)).clamp(0, 255) as u8
                }
            };
        }
    }
    rgb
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
}
