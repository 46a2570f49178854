//! The CDnet 2014 evaluation protocol for foreground masks.
//!
//! Ground truth values: 255 = motion (positive), 0 = static and 50 = hard shadow
//! (negative), 85 = outside the region of interest and 170 = unknown motion (ignored); any
//! other value is ignored and counted. Frames outside the temporal ROI
//! (`temporalROI.txt`: "first last", 1-based frame numbers as in `gt000123.png`) are skipped.
//! A mask pixel is foreground when its value is above the threshold (default 127, so 0/255
//! masks mean what they say); the best-threshold F sweeps all thresholds of soft masks.

use crate::{Error, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Per-value histograms of mask pixels over positive and negative ground truth.
#[derive(Clone, Debug)]
pub struct Histograms {
    pub positive: [u64; 256],
    pub negative: [u64; 256],
    pub ignored: u64,
    /// Ground-truth pixels with a value not in {0, 50, 85, 170, 255}.
    pub unexpected: u64,
    pub frames: usize,
}

impl Default for Histograms {
    fn default() -> Self {
        Self {
            positive: [0; 256],
            negative: [0; 256],
            ignored: 0,
            unexpected: 0,
            frames: 0,
        }
    }
}

/// Scores at one threshold.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Scores {
    pub threshold: u8,
    pub tp: u64,
    pub fp: u64,
    pub tn: u64,
    #[serde(rename = "fn")]
    pub fn_: u64,
    pub precision: f64,
    pub recall: f64,
    pub f_measure: f64,
    pub specificity: f64,
    /// Percentage of wrong classifications.
    pub pwc: f64,
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

impl Histograms {
    /// Add one frame.
    pub fn add(&mut self, mask: &[u8], gt: &[u8]) {
        for (&m, &g) in mask.iter().zip(gt) {
            match g {
                255 => self.positive[m as usize] += 1,
                0 | 50 => self.negative[m as usize] += 1,
                85 | 170 => self.ignored += 1,
                _ => {
                    self.ignored += 1;
                    self.unexpected += 1;
                }
            }
        }
        self.frames += 1;
    }

    /// Scores with foreground = mask value > `thr`.
    pub fn scores(&self, thr: u8) -> Scores {
        let k = thr as usize + 1;
        let tp: u64 = self.positive[k.min(256)..].iter().sum();
        let fn_: u64 = self.positive[..k.min(256)].iter().sum();
        let fp: u64 = self.negative[k.min(256)..].iter().sum();
        let tn: u64 = self.negative[..k.min(256)].iter().sum();
        let precision = ratio(tp, tp + fp);
        let recall = ratio(tp, tp + fn_);
        let f_measure = if precision + recall > 0.0 {
            2.0 * precision * recall / (precision + recall)
        } else {
            0.0
        };
        Scores {
            threshold: thr,
            tp,
            fp,
            tn,
            fn_,
            precision,
            recall,
            f_measure,
            specificity: ratio(tn, tn + fp),
            pwc: 100.0 * ratio(fn_ + fp, tp + fn_ + fp + tn),
        }
    }

    /// The threshold (0..=254) with the highest F-measure.
    pub fn best(&self) -> Scores {
        (0..=254u8)
            .map(|t| self.scores(t))
            .max_by(|a, b| {
                a.f_measure
                    .total_cmp(&b.f_measure)
                    .then(b.threshold.cmp(&a.threshold))
            })
            .expect("thresholds")
    }
}

/// Parse `temporalROI.txt`.
pub fn read_roi(path: &Path) -> Result<(usize, usize)> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let nums: Vec<usize> = text
        .split_whitespace()
        .filter_map(|t| t.parse().ok())
        .collect();
    match nums[..] {
        [a, b, ..] if a <= b => Ok((a, b)),
        _ => Err(Error::format(
            path.display(),
            "temporal ROI must be two frame numbers 'first last'",
        )),
    }
}

/// Frame number of a CDnet-style name: digits at the end of the stem (`gt000123` -> 123).
pub fn frame_number(stem: &str) -> Option<usize> {
    let digits: String = stem
        .chars()
        .rev()
        .take_while(|c| c.is_ascii_digit())
        .collect();
    if digits.is_empty() {
        return None;
    }
    digits.chars().rev().collect::<String>().parse().ok()
}

fn load_gray(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let img = crate::yolo::jpeg::decode_image(&bytes, false)
        .map_err(|e| Error::format(path.display(), format!("cannot read image: {e}")))?;
    let g = img.to_luma8();
    Ok((g.width(), g.height(), g.into_raw()))
}

/// Result of [`evaluate_dirs`].
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub frames: usize,
    pub ignored_pixels: u64,
    pub unexpected_gt_pixels: u64,
    pub at_threshold: Scores,
    pub best: Scores,
}

/// Score the masks of `masks` (`in000123.png` or `bin000123.png`) against the ground truth
/// of `gt` (`gt000123.png`), inside the temporal ROI if given. A ground-truth frame in the
/// ROI without a mask is an error.
pub fn evaluate_dirs(
    masks: &Path,
    gt: &Path,
    roi: Option<(usize, usize)>,
    threshold: u8,
) -> Result<EvalReport> {
    let rd = std::fs::read_dir(gt).map_err(|e| Error::io(gt, e))?;
    let mut gts: Vec<(usize, PathBuf)> = Vec::new();
    for e in rd {
        let p = e.map_err(|e| Error::io(gt, e))?.path();
        let Some(stem) = p.file_stem().and_then(|s| s.to_str()) else {
            continue;
        };
        if !stem.starts_with("gt") || !p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png"))
        {
            continue;
        }
        if let Some(k) = frame_number(stem)
            && roi.is_none_or(|(a, b)| k >= a && k <= b)
        {
            gts.push((k, p));
        }
    }
    gts.sort();
    if gts.is_empty() {
        return Err(Error::format(
            gt.display(),
            "no ground-truth files gtNNNNNN.png (inside the temporal ROI)",
        ));
    }
    let mut h = Histograms::default();
    for (k, gp) in &gts {
        let cands = [format!("in{k:06}.png"), format!("bin{k:06}.png")];
        let mp = cands
            .iter()
            .map(|c| masks.join(c))
            .find(|p| p.is_file())
            .ok_or_else(|| {
                Error::format(
                    masks.display(),
                    format!(
                        "no mask for {} (looked for {} and {})",
                        gp.display(),
                        cands[0],
                        cands[1]
                    ),
                )
            })?;
        let (gw, gh, g) = load_gray(gp)?;
        let (mw, mh, m) = load_gray(&mp)?;
        if (gw, gh) != (mw, mh) {
            return Err(Error::shape(
                format!("mask {}", mp.display()),
                (gw, gh),
                (mw, mh),
            ));
        }
        h.add(&m, &g);
    }
    Ok(EvalReport {
        frames: h.frames,
        ignored_pixels: h.ignored,
        unexpected_gt_pixels: h.unexpected,
        at_threshold: h.scores(threshold),
        best: h.best(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdnet_labels_and_best_threshold() {
        let gt = [255, 255, 0, 50, 85, 170, 0, 255];
        let mask = [255, 100, 0, 255, 255, 255, 0, 0];
        let mut h = Histograms::default();
        h.add(&mask, &gt);
        let s = h.scores(127);
        assert_eq!((s.tp, s.fn_, s.fp, s.tn), (1, 2, 1, 2));
        assert_eq!(h.ignored, 2);
        let b = h.best();
        // Threshold 99 takes the soft 100 as positive: tp 2, fn 1, fp 1 -> F = 2/3.
        assert!((b.f_measure - 2.0 / 3.0).abs() < 1e-12, "{b:?}");
        assert_eq!(frame_number("gt000123"), Some(123));
    }
}
