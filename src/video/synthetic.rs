//! The built-in synthetic clip: a textured static background, textured elliptical objects
//! that enter, move and stop, sensor noise, and optional global illumination changes, with
//! CDnet-2014-style ground truth. Fully deterministic (a hash of the seed, pixel and frame).
//!
//! Ground truth per pixel (CDnet 2014 values): 255 on an object while it moves; 85 on a
//! one-pixel band around a moving object's outline (ignored, as CDnet marks boundaries);
//! 170 on an object after it has stopped (ignored: a stopped object is neither clearly
//! "moving" nor background until the model absorbs it); 0 elsewhere.

use super::{Frame, FrameSource};
use crate::Result;

/// A textured ellipse that sits at `from` until `move_start`, moves linearly to `to` by
/// `move_end`, then stays.
#[derive(Clone, Debug)]
pub struct SynthObject {
    pub rx: f32,
    pub ry: f32,
    pub from: (f32, f32),
    pub to: (f32, f32),
    pub move_start: usize,
    pub move_end: usize,
    /// Mean brightness of the object's texture (0..255).
    pub brightness: f32,
}

impl SynthObject {
    /// Centre at frame `t`.
    pub fn position(&self, t: usize) -> (f32, f32) {
        if t <= self.move_start {
            self.from
        } else if t >= self.move_end {
            self.to
        } else {
            let a = (t - self.move_start) as f32 / (self.move_end - self.move_start) as f32;
            (
                self.from.0 + a * (self.to.0 - self.from.0),
                self.from.1 + a * (self.to.1 - self.from.1),
            )
        }
    }

    /// Moving at frame `t` (its position differs from frame `t - 1`).
    pub fn moving(&self, t: usize) -> bool {
        t > self.move_start && t <= self.move_end
    }
}

/// Global brightness changes (multiplicative gain per frame).
#[derive(Clone, Debug, PartialEq)]
pub enum Illumination {
    Constant,
    /// Gain 1 before `at`, `gain` from `at` on (a light switched on).
    Step {
        at: usize,
        gain: f32,
    },
    /// Gain ramps linearly from `from` at `start` to `to` at `end` (auto-exposure), then stays.
    Ramp {
        start: usize,
        end: usize,
        from: f32,
        to: f32,
    },
}

/// A synthetic clip description; frames are rendered on demand.
#[derive(Clone, Debug)]
pub struct SyntheticClip {
    pub width: usize,
    pub height: usize,
    pub frames: usize,
    pub fps: f64,
    pub objects: Vec<SynthObject>,
    pub illumination: Illumination,
    /// Standard deviation of the sensor noise (gray levels).
    pub noise: f32,
    pub seed: u64,
    background: Vec<f32>,
}

#[inline]
fn hash(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

#[inline]
fn unit(h: u64) -> f32 {
    (h >> 40) as f32 * (1.0 / 16_777_216.0)
}

/// Smooth value noise on a `cell`-pixel lattice, in [0, 1).
fn value_noise(seed: u64, x: f32, y: f32, cell: f32) -> f32 {
    let (fx, fy) = (x / cell, y / cell);
    let (ix, iy) = (fx.floor(), fy.floor());
    let (tx, ty) = (fx - ix, fy - iy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let at = |dx: i64, dy: i64| {
        let k = ((ix as i64 + dx) as u64).wrapping_mul(0x1000_0000_01B3)
            ^ ((iy as i64 + dy) as u64).wrapping_mul(0x9E37_79B9);
        unit(hash(seed ^ k))
    };
    let a = at(0, 0) + sx * (at(1, 0) - at(0, 0));
    let b = at(0, 1) + sx * (at(1, 1) - at(0, 1));
    a + sy * (b - a)
}

impl SyntheticClip {
    /// Build a clip; the background texture is rendered once here.
    pub fn new(
        width: usize,
        height: usize,
        frames: usize,
        objects: Vec<SynthObject>,
        illumination: Illumination,
        noise: f32,
        seed: u64,
    ) -> Self {
        let mut background = vec![0f32; width * height];
        let s = (width.max(height) as f32) / 320.0;
        for y in 0..height {
            for x in 0..width {
                let (xf, yf) = (x as f32, y as f32);
                let v = 0.45 * value_noise(seed, xf, yf, 48.0 * s)
                    + 0.3 * value_noise(seed ^ 1, xf, yf, 12.0 * s)
                    + 0.25 * value_noise(seed ^ 2, xf, yf, 4.0 * s);
                // Some man-made structure: a floor band and a few stripes.
                let band = if yf > 0.7 * height as f32 { 20.0 } else { 0.0 };
                let stripe = if ((xf / (24.0 * s)) as i64) % 5 == 0 {
                    -15.0
                } else {
                    0.0
                };
                background[y * width + x] = (50.0 + 130.0 * v + band + stripe).clamp(10.0, 215.0);
            }
        }
        Self {
            width,
            height,
            frames,
            fps: 30.0,
            objects,
            illumination,
            noise,
            seed,
            background,
        }
    }

    /// The default clip (`twinchange motion` with no input): 320x240, 300 frames at 30 fps,
    /// camera start-up auto-exposure over the first 15 frames, one object that enters from
    /// the left and stops (frames 60..=120), a second that enters from the right and stops
    /// (frames 180..=230).
    pub fn default_clip() -> Self {
        Self::scaled(
            320,
            240,
            300,
            Illumination::Ramp {
                start: 0,
                end: 15,
                from: 0.75,
                to: 1.0,
            },
        )
    }

    /// The default clip's scene at another size / length / illumination (objects scale).
    pub fn scaled(width: usize, height: usize, frames: usize, illumination: Illumination) -> Self {
        let (sx, sy) = (width as f32 / 320.0, height as f32 / 240.0);
        let objects = vec![
            SynthObject {
                rx: 28.0 * sx,
                ry: 20.0 * sy,
                from: (-40.0 * sx, 150.0 * sy),
                to: (150.0 * sx, 150.0 * sy),
                move_start: 60,
                move_end: 120,
                brightness: 200.0,
            },
            SynthObject {
                rx: 18.0 * sx,
                ry: 22.0 * sy,
                from: (360.0 * sx, 60.0 * sy),
                to: (235.0 * sx, 85.0 * sy),
                move_start: 180,
                move_end: 230,
                brightness: 45.0,
            },
        ];
        Self::new(width, height, frames, objects, illumination, 3.0, 2014)
    }

    /// Global gain at frame `t`.
    pub fn gain(&self, t: usize) -> f32 {
        match self.illumination {
            Illumination::Constant => 1.0,
            Illumination::Step { at, gain } => {
                if t >= at {
                    gain
                } else {
                    1.0
                }
            }
            Illumination::Ramp {
                start,
                end,
                from,
                to,
            } => {
                if t <= start {
                    from
                } else if t >= end {
                    to
                } else {
                    from + (to - from) * (t - start) as f32 / (end - start) as f32
                }
            }
        }
    }

    fn object_texture(&self, k: usize, o: &SynthObject, u: f32, v: f32) -> f32 {
        let n = value_noise(self.seed ^ (100 + k as u64), u + 1000.0, v + 1000.0, 5.0);
        let pattern = ((u * 0.35).sin() * (v * 0.3).cos()) * 25.0;
        o.brightness + pattern + 30.0 * (n - 0.5)
    }

    /// Render frame `t` (8-bit gray).
    pub fn frame(&self, t: usize) -> Vec<u8> {
        let (w, h) = (self.width, self.height);
        let mut out = vec![0u8; w * h];
        let gain = self.gain(t);
        let pos: Vec<(f32, f32)> = self.objects.iter().map(|o| o.position(t)).collect();
        let fseed = hash(self.seed ^ (t as u64).wrapping_mul(0xA24B_AED4_963E_E407));
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let mut v = self.background[i];
                for (k, (o, &(cx, cy))) in self.objects.iter().zip(&pos).enumerate() {
                    let (dx, dy) = (x as f32 - cx, y as f32 - cy);
                    if (dx / o.rx).powi(2) + (dy / o.ry).powi(2) < 1.0 {
                        v = self.object_texture(k, o, dx, dy);
                    }
                }
                let hh = hash(fseed ^ (i as u64));
                // Sum of two uniforms: triangular noise with the requested sigma.
                let nz = (unit(hh) + unit(hh << 24) - 1.0) * self.noise * 2.449_49;
                out[i] = (v * gain + nz).round().clamp(0.0, 255.0) as u8;
            }
        }
        out
    }

    /// CDnet-style ground truth of frame `t` (see the module docs).
    pub fn ground_truth(&self, t: usize) -> Vec<u8> {
        let (w, h) = (self.width, self.height);
        let mut out = vec![0u8; w * h];
        for o in &self.objects {
            let (cx, cy) = o.position(t);
            let label = if o.moving(t) {
                255
            } else if t > o.move_end {
                170
            } else {
                continue;
            };
            let rmin = o.rx.min(o.ry);
            let x0 = (cx - o.rx - 2.0).floor().max(0.0) as usize;
            let x1 = ((cx + o.rx + 2.0).ceil().max(0.0) as usize).min(w);
            let y0 = (cy - o.ry - 2.0).floor().max(0.0) as usize;
            let y1 = ((cy + o.ry + 2.0).ceil().max(0.0) as usize).min(h);
            for y in y0..y1 {
                for x in x0..x1 {
                    let (dx, dy) = (x as f32 - cx, y as f32 - cy);
                    let q = ((dx / o.rx).powi(2) + (dy / o.ry).powi(2)).sqrt();
                    let px = &mut out[y * w + x];
                    if ((q - 1.0) * rmin).abs() <= 1.0 {
                        if *px != 255 {
                            *px = 85;
                        }
                    } else if q < 1.0 {
                        *px = label;
                    }
                }
            }
        }
        out
    }

    /// Frames at which any object moves, as half-open `[start, end)` intervals of frame
    /// indices (an object with `move_start = s, move_end = e` moves in frames `s+1 ..= e`).
    pub fn motion_intervals(&self) -> Vec<(usize, usize)> {
        let mut iv: Vec<(usize, usize)> = self
            .objects
            .iter()
            .map(|o| (o.move_start + 1, o.move_end + 1))
            .collect();
        iv.sort();
        let mut merged: Vec<(usize, usize)> = Vec::new();
        for (s, e) in iv {
            match merged.last_mut() {
                Some(last) if s <= last.1 => last.1 = last.1.max(e),
                _ => merged.push((s, e)),
            }
        }
        merged
    }

    /// The CDnet file stem of frame `t` (1-based, as CDnet numbers frames): `in000001`.
    pub fn frame_name(t: usize) -> String {
        format!("in{:06}", t + 1)
    }
}

/// A [`FrameSource`] over a [`SyntheticClip`]; frames are named `in000001`, ... (CDnet style).
pub struct SyntheticSource {
    pub clip: SyntheticClip,
    next: usize,
}

impl SyntheticSource {
    pub fn new(clip: SyntheticClip) -> Self {
        Self { clip, next: 0 }
    }
    pub fn default_clip() -> Self {
        Self::new(SyntheticClip::default_clip())
    }
}

impl FrameSource for SyntheticSource {
    fn next_frame(&mut self) -> Result<Option<Frame>> {
        if self.next >= self.clip.frames {
            return Ok(None);
        }
        let t = self.next;
        self.next += 1;
        let data = self.clip.frame(t);
        Ok(Some(Frame {
            index: t,
            name: SyntheticClip::frame_name(t),
            timestamp: t as f64 / self.clip.fps,
            width: self.clip.width,
            height: self.clip.height,
            input_bytes: data.len(),
            data,
            original: None,
        }))
    }

    fn describe(&self) -> String {
        format!(
            "built-in synthetic clip {}x{}, {} frames",
            self.clip.width, self.clip.height, self.clip.frames
        )
    }

    fn len_hint(&self) -> Option<usize> {
        Some(self.clip.frames)
    }
}
