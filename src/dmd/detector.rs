//! The per-frame motion pipeline: downscale -> sliding-window DMD background -> gain
//! normalisation -> residual -> threshold -> opening + blob filter -> moving fraction ->
//! hysteresis events.
//!
//! Robustness (the failure modes Grosek & Kutz report):
//! - **Global illumination / auto-exposure**: every frame's gain against the background is
//!   estimated robustly (median of `x / background` over pixels brighter than 8) and the
//!   background is scaled by it before the residual is taken, so a uniform brightness
//!   change leaves no residual.
//! - **Spatially uniform changes that gain cannot explain** (e.g. a light with another
//!   colour temperature): when more than `global_fraction` of the frame is foreground the
//!   frame is declared a global change: no mask, no event, and the window restarts.
//! - **Start-up**: the first `events.warmup` frames never count, and frames before the
//!   first fit (`stream.min_frames`) get an empty mask.
//! - **Stopped objects**: a pixel counts as *moving* only if it is foreground and also
//!   changed since the previous frame (gain-normalised difference above the threshold), so
//!   an object that stopped ends the motion at once, although it stays foreground until the
//!   window absorbs it.

use super::downscale::{Downscaler, upsample_bilinear};
use super::events::{EventConfig, EventMachine, FrameKind, MotionEvent};
use super::mask::{
    Polarity, Threshold, dilate3x3, median_in_place, open3x3, remove_small_blobs, robust_sigma,
};
use super::stream::{FitInfo, StreamConfig, StreamingDmd};
use crate::{Error, Result};
use serde::Serialize;

/// All parameters of [`MotionDetector`]; `Default` gives the documented defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct MotionConfig {
    /// Downscale factor before DMD (area averaging). Default 0.25.
    pub downscale: f64,
    pub stream: StreamConfig,
    /// Default: adaptive, `max(16, 4 * robust sigma)` gray levels (16 measured best on the
    /// synthetic clip: lower lets more noise in, higher misses low-contrast object parts, which
    /// then leak into the window and leave ghosts).
    pub threshold: Threshold,
    /// Default: both signs.
    pub polarity: Polarity,
    /// Normalise each frame's gain against the background. Default true.
    pub normalise_gain: bool,
    /// 3x3 morphological opening of the low-resolution mask. Default true.
    pub open: bool,
    /// Minimum blob area in low-resolution pixels (8-connected). Default 4.
    pub min_area: usize,
    /// Foreground fraction above which a frame is a global change. Default 0.5.
    pub global_fraction: f32,
    /// Selective update: foreground pixels enter the DMD window as the background
    /// prediction instead of their value, until they have been still foreground for
    /// `absorb_frames` frames (so moving objects do not leave ghosts in the background
    /// mode, while stopped objects are still absorbed). Default true.
    pub selective_update: bool,
    /// See `selective_update`. Default 10.
    pub absorb_frames: usize,
    pub events: EventConfig,
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            downscale: 0.25,
            stream: StreamConfig::default(),
            threshold: Threshold::default(),
            polarity: Polarity::Both,
            normalise_gain: true,
            open: true,
            min_area: 4,
            global_fraction: 0.5,
            selective_update: true,
            absorb_frames: 10,
            events: EventConfig::default(),
        }
    }
}

/// What one frame gave.
#[derive(Clone, Debug, Default, Serialize)]
pub struct FrameReport {
    pub index: usize,
    /// A background model existed for this frame (false before the first fit).
    pub modelled: bool,
    /// The DMD was refit on this frame.
    pub refit: bool,
    pub gain: f32,
    pub threshold: f32,
    /// Foreground pixels / all pixels (after cleaning).
    pub foreground_fraction: f32,
    /// Foreground pixels that also changed since the previous frame / all pixels.
    pub moving_fraction: f32,
    pub global_change: bool,
    pub event: Option<MotionEvent>,
}

/// Streaming motion detector for frames of one size.
pub struct MotionDetector {
    cfg: MotionConfig,
    pub width: usize,
    pub height: usize,
    pub low_width: usize,
    pub low_height: usize,
    down: Downscaler,
    dmd: StreamingDmd,
    x: Vec<f32>,
    ins: Vec<f32>,
    still_age: Vec<u16>,
    prev: Vec<f32>,
    prev_gain: f32,
    have_prev: bool,
    bg: Vec<f32>,
    resid: Vec<f32>,
    mask: Vec<u8>,
    tmp: Vec<u8>,
    scratch: Vec<f32>,
    stack: Vec<usize>,
    comp: Vec<usize>,
    events: EventMachine,
    last: FrameReport,
}

impl MotionDetector {
    pub fn new(width: usize, height: usize, cfg: MotionConfig) -> Result<Self> {
        let down = Downscaler::new(width, height, cfg.downscale)?;
        let (lw, lh) = (down.out_w, down.out_h);
        let n = lw * lh;
        if cfg.global_fraction.is_nan() || cfg.global_fraction <= 0.0 {
            return Err(Error::invalid("global change fraction must be > 0"));
        }
        let dmd = StreamingDmd::new(n, cfg.stream.clone())?;
        Ok(Self {
            events: EventMachine::new(cfg.events.clone()),
            cfg,
            width,
            height,
            low_width: lw,
            low_height: lh,
            down,
            dmd,
            x: vec![0.0; n],
            ins: vec![0.0; n],
            still_age: vec![0; n],
            prev: vec![0.0; n],
            prev_gain: 1.0,
            have_prev: false,
            bg: vec![0.0; n],
            resid: vec![0.0; n],
            mask: vec![0; n],
            tmp: Vec::new(),
            scratch: Vec::with_capacity(n),
            stack: Vec::new(),
            comp: Vec::new(),
            last: FrameReport::default(),
        })
    }

    pub fn config(&self) -> &MotionConfig {
        &self.cfg
    }

    /// The latest DMD fit.
    pub fn fit_info(&self) -> Option<&FitInfo> {
        self.dmd.info()
    }

    /// The sliding-window model.
    pub fn dmd(&self) -> &StreamingDmd {
        &self.dmd
    }

    /// Process frame `index` (8-bit gray, `width * height`).
    pub fn process(&mut self, frame: &[u8], index: usize, time_s: f64) -> Result<&FrameReport> {
        if frame.len() != self.width * self.height {
            return Err(Error::shape(
                format!("frame {index}"),
                format!(
                    "{}x{} = {} pixels",
                    self.width,
                    self.height,
                    self.width * self.height
                ),
                frame.len(),
            ));
        }
        self.down.run(frame, &mut self.x);
        let mut rep = FrameReport {
            index,
            gain: 1.0,
            ..Default::default()
        };
        let n = self.x.len();
        let mut reset = false;
        if self.dmd.background_at(index, &mut self.bg) {
            rep.modelled = true;
            let gain = if self.cfg.normalise_gain {
                self.gain()
            } else {
                1.0
            };
            rep.gain = gain;
            for ((r, &x), &b) in self.resid.iter_mut().zip(&self.x).zip(&self.bg) {
                *r = x - gain * b;
            }
            let thr = match self.cfg.threshold {
                Threshold::Fixed(t) => t,
                Threshold::Adaptive { k, min } => {
                    let (_, sigma) = robust_sigma(&self.resid, &mut self.scratch);
                    (k * sigma).max(min)
                }
            };
            rep.threshold = thr;
            let pol = self.cfg.polarity;
            let mut count = 0usize;
            for (m, &r) in self.mask.iter_mut().zip(&self.resid) {
                let on = match pol {
                    Polarity::Both => r.abs() > thr,
                    Polarity::Brighter => r > thr,
                };
                *m = on as u8;
                count += on as usize;
            }
            if count as f32 > self.cfg.global_fraction * n as f32 {
                rep.global_change = true;
                self.mask.fill(0);
                self.resid.fill(0.0);
                reset = true;
            } else {
                let (w, h) = (self.low_width, self.low_height);
                if self.cfg.open {
                    open3x3(&mut self.mask, w, h, &mut self.tmp);
                }
                let left = remove_small_blobs(
                    &mut self.mask,
                    w,
                    h,
                    self.cfg.min_area.max(1),
                    &mut self.stack,
                    &mut self.comp,
                );
                rep.foreground_fraction = left as f32 / n as f32;
                let ratio = if self.have_prev {
                    gain / self.prev_gain
                } else {
                    1.0
                };
                let mut moving = 0usize;
                for i in 0..n {
                    let changed = self.have_prev && (self.x[i] - ratio * self.prev[i]).abs() > thr;
                    if self.mask[i] != 0 && changed {
                        moving += 1;
                    }
                    // Still-foreground age for the selective update.
                    self.still_age[i] = if self.mask[i] == 0 || changed {
                        0
                    } else {
                        self.still_age[i].saturating_add(1)
                    };
                }
                rep.moving_fraction = if self.have_prev {
                    moving as f32 / n as f32
                } else {
                    0.0
                };
            }
        } else {
            self.mask.fill(0);
            self.resid.fill(0.0);
            self.still_age.fill(0);
        }
        if reset {
            self.dmd.reset();
            self.still_age.fill(0);
        }
        // Into the window: the frame, with young foreground replaced by the prediction.
        let selective = self.cfg.selective_update && rep.modelled && !reset;
        if selective {
            let (w, h) = (self.low_width, self.low_height);
            self.tmp.clear();
            self.tmp.resize(n, 0);
            dilate3x3(&self.mask, &mut self.tmp, w, h);
            let absorb = self.cfg.absorb_frames.min(u16::MAX as usize) as u16;
            for i in 0..n {
                self.ins[i] = if self.tmp[i] != 0 && self.still_age[i] < absorb {
                    rep.gain * self.bg[i]
                } else {
                    self.x[i]
                };
            }
            rep.refit = self.dmd.push(&self.ins, index)?;
        } else {
            rep.refit = self.dmd.push(&self.x, index)?;
        }
        let kind = if !rep.modelled || rep.global_change {
            FrameKind::Neutral
        } else {
            self.events.classify(index, rep.moving_fraction)
        };
        rep.event = self.events.update(index, time_s, kind);
        self.prev.copy_from_slice(&self.x);
        self.prev_gain = rep.gain;
        self.have_prev = true;
        self.last = rep;
        Ok(&self.last)
    }

    /// End of stream: closes an open motion (see [`EventMachine::finish`]).
    pub fn finish(&mut self) -> Option<MotionEvent> {
        self.events.finish()
    }

    fn gain(&mut self) -> f32 {
        self.scratch.clear();
        self.scratch.extend(
            self.x
                .iter()
                .zip(&self.bg)
                .filter(|&(_, &b)| b > 8.0)
                .map(|(&x, &b)| x / b),
        );
        if self.scratch.len() < self.x.len() / 4 {
            return 1.0;
        }
        let g = median_in_place(&mut self.scratch);
        if g.is_finite() && g > 0.0 { g } else { 1.0 }
    }

    /// Low-resolution mask of the last frame (0/1, `low_width * low_height`).
    pub fn mask(&self) -> &[u8] {
        &self.mask
    }

    /// Low-resolution residual `x - gain * background` of the last frame.
    pub fn residual(&self) -> &[f32] {
        &self.resid
    }

    /// Low-resolution DMD background of the last frame (before gain).
    pub fn background(&self) -> &[f32] {
        &self.bg
    }

    /// The last frame's mask at input resolution (0/255): the bilinearly upsampled residual
    /// above the threshold, inside the (3x3-dilated) cleaned low-resolution mask.
    pub fn mask_full(&mut self, out: &mut Vec<u8>) {
        let (w, h, lw, lh) = (self.width, self.height, self.low_width, self.low_height);
        out.clear();
        out.resize(w * h, 0);
        if !self.last.modelled || self.mask.iter().all(|&m| m == 0) {
            return;
        }
        let mut dil = vec![0u8; lw * lh];
        dilate3x3(&self.mask, &mut dil, lw, lh);
        let thr = self.last.threshold;
        let pol = self.cfg.polarity;
        let lx: Vec<usize> = (0..w).map(|x| (x * lw / w).min(lw - 1)).collect();
        upsample_bilinear(&self.resid, lw, lh, w, h, |i, r| {
            let (x, y) = (i % w, i / w);
            let ly = (y * lh / h).min(lh - 1);
            let on = match pol {
                Polarity::Both => r.abs() > thr,
                Polarity::Brighter => r > thr,
            };
            if on && dil[ly * lw + lx[x]] != 0 {
                out[i] = 255;
            }
        });
    }

    /// The last frame's residual magnitude `|x - gain * background|` at input resolution,
    /// clamped to 0..=255 (a soft mask for best-threshold evaluation).
    pub fn soft_mask_full(&self, out: &mut Vec<u8>) {
        let (w, h) = (self.width, self.height);
        out.clear();
        out.resize(w * h, 0);
        if !self.last.modelled {
            return;
        }
        let pol = self.cfg.polarity;
        upsample_bilinear(
            &self.resid,
            self.low_width,
            self.low_height,
            w,
            h,
            |i, r| {
                let v = match pol {
                    Polarity::Both => r.abs(),
                    Polarity::Brighter => r.max(0.0),
                };
                out[i] = v.round().clamp(0.0, 255.0) as u8;
            },
        );
    }

    /// The last frame's background `gain * |b psi e^(omega t)|` at input resolution.
    pub fn background_full(&self, out: &mut Vec<u8>) {
        let (w, h) = (self.width, self.height);
        out.clear();
        out.resize(w * h, 0);
        if !self.last.modelled {
            return;
        }
        let g = self.last.gain;
        upsample_bilinear(&self.bg, self.low_width, self.low_height, w, h, |i, b| {
            out[i] = (g * b).round().clamp(0.0, 255.0) as u8;
        });
    }
}
