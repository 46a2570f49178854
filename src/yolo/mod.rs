//! YOLOv5 object detection, giving the same detections as ultralytics' `detect.py`.
//!
//! - [`spec`]: the model description carried in the weights' metadata (the ultralytics yaml),
//!   expanded like `parse_model` for any depth/width multiple and class count.
//! - [`model`]: the network (v6.x/v7.0 Conv/C3/SPPF and v5.0 Focus/SPP, Detect head with
//!   the v6+ decode) on a liveness-planned set of reused buffers.
//! - [`letterbox`], [`nms`], [`image_io`]: pre/post-processing identical to ultralytics with
//!   OpenCV (bit-exact INTER_LINEAR resize, round-half-even padding, class-offset NMS).
//! - [`augment`]: detect.py's `--augment` (test-time augmentation).
//! - [`draw`]: labelled boxes with a built-in bitmap font.
//! - [`random`]: seeded random weights (shared with `tools/prng.py`) for tests and benches.
//!
//! Weights come from `tools/export_weights.py yolov5 IN.pt OUT.safetensors`.

pub mod augment;
pub mod draw;
pub mod features;
pub mod image_io;
pub mod jpeg;
pub mod layers;
pub mod letterbox;
pub mod model;
pub mod nms;
pub mod random;
pub mod spec;
pub mod tiff;
pub mod transformer;

pub use image_io::RgbImage;
pub use letterbox::LetterboxInfo;
pub use model::YoloModel;
pub use nms::NmsOptions;

use crate::Result;
use crate::nn::{Tensor, Weights};
use std::path::Path;

/// Options of one detection run (detect.py's defaults).
#[derive(Clone, Debug)]
pub struct DetectOptions {
    /// Inference size `[h, w]` (rounded up to a multiple of the model stride).
    pub imgsz: [usize; 2],
    /// Minimum-rectangle letterbox (`auto=True`, detect.py's default for PyTorch weights);
    /// `false` pads to the full `imgsz`.
    pub rect: bool,
    pub nms: NmsOptions,
    /// Test-time augmentation, detect.py's `--augment` ([`augment`]: three passes, the full
    /// head each time).
    pub augment: bool,
}

impl Default for DetectOptions {
    fn default() -> Self {
        DetectOptions {
            imgsz: [640, 640],
            rect: true,
            nms: NmsOptions::default(),
            augment: false,
        }
    }
}

/// One detected object, in original image pixels.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Detection {
    pub class_id: usize,
    pub class: String,
    pub conf: f32,
    /// `[x1, y1, x2, y2]`, rounded to whole pixels as detect.py does.
    pub xyxy: [f32; 4],
}

/// The pixels detect.py's `--save-crop` cuts out for a box (`save_one_box`, gain 1.02, pad
/// 10, not square): centre and size of `xyxy` in f32, the size times 1.02 plus 10, corners
/// truncated to integers and clipped to the `w x h` image; `[x0, y0, x1, y1)`, or `None`
/// where that leaves no pixel.
pub fn crop_rect(xyxy: [f32; 4], w: usize, h: usize) -> Option<[usize; 4]> {
    let [x1, y1, x2, y2] = xyxy;
    let (cx, cy) = ((x1 + x2) / 2.0, (y1 + y2) / 2.0);
    let (bw, bh) = ((x2 - x1) * 1.02 + 10.0, (y2 - y1) * 1.02 + 10.0);
    // `.long()` truncates toward zero; `clip_boxes` clamps to [0, side].
    let clip = |v: f32, side: usize| (v as i64).clamp(0, side as i64) as usize;
    let r = [
        clip(cx - bw / 2.0, w),
        clip(cy - bh / 2.0, h),
        clip(cx + bw / 2.0, w),
        clip(cy + bh / 2.0, h),
    ];
    (r[0] < r[2] && r[1] < r[3]).then_some(r)
}

/// Which forward pass a detection runs.
enum Pass<'v> {
    Candidates,
    FullHead,
    Layers(model::LayerVisit<'v>),
}

/// A loaded detector: model, class names and reusable input buffer.
pub struct Detector {
    model: YoloModel,
    input: Tensor,
}

impl Detector {
    /// Load converted weights.
    pub fn open(path: impl AsRef<Path>) -> Result<Detector> {
        let w = Weights::open(path)?;
        Self::from_weights(&w)
    }

    /// Build from loaded weights (the weights can be dropped afterwards).
    pub fn from_weights(w: &Weights) -> Result<Detector> {
        Ok(Self::from_model(YoloModel::from_weights(w)?))
    }

    /// A detector running `model`.
    pub fn from_model(model: YoloModel) -> Detector {
        Detector {
            model,
            input: Tensor::new(),
        }
    }

    pub fn model(&mut self) -> &mut YoloModel {
        &mut self.model
    }

    pub fn names(&self) -> &[String] {
        &self.model.spec().names
    }

    /// Letterbox `img` as detect.py does; returns the network input and the geometry.
    pub fn preprocess(&mut self, img: &RgbImage, opt: &DetectOptions) -> Result<LetterboxInfo> {
        let stride = self.model.max_stride();
        let shape = letterbox::check_img_size(opt.imgsz, stride)?;
        letterbox::letterbox_tensor(img, shape, opt.rect, stride, &mut self.input)
    }

    /// The network input of the last [`Detector::preprocess`] (or detection).
    pub fn input(&self) -> &Tensor {
        &self.input
    }

    /// Detect objects in `img` (the Detect head on the candidate cells only:
    /// [`YoloModel::forward_candidates`]).
    pub fn detect(&mut self, img: &RgbImage, opt: &DetectOptions) -> Result<Vec<Detection>> {
        self.detect_with(img, opt, Pass::Candidates)
    }

    /// [`Detector::detect`] through the full head output ([`YoloModel::forward`], as
    /// ultralytics computes it): the same detections, slower; the reference that tests and
    /// `bench yolo --image` set beside it.
    pub fn detect_full_head(
        &mut self,
        img: &RgbImage,
        opt: &DetectOptions,
    ) -> Result<Vec<Detection>> {
        self.detect_with(img, opt, Pass::FullHead)
    }

    /// [`Detector::detect_full_head`], showing `visit` each layer's output but Detect's
    /// ([`YoloModel::forward_layers`]: the detector's model must be built by
    /// [`YoloModel::from_weights_as_written`], [`Detector::from_model`]). With
    /// `opt.augment` nothing is shown, as ultralytics' augmented pass shows nothing.
    pub fn detect_layers(
        &mut self,
        img: &RgbImage,
        opt: &DetectOptions,
        visit: model::LayerVisit<'_>,
    ) -> Result<Vec<Detection>> {
        self.detect_with(img, opt, Pass::Layers(visit))
    }

    fn detect_with(
        &mut self,
        img: &RgbImage,
        opt: &DetectOptions,
        pass: Pass<'_>,
    ) -> Result<Vec<Detection>> {
        let info = self.preprocess(img, opt)?;
        let no = self.model.no();
        let augmented;
        let pred = if opt.augment {
            augmented = augment::augmented_output(&mut self.model, &self.input)?;
            &augmented[..]
        } else {
            match pass {
                Pass::FullHead => self.model.forward(&self.input)?,
                Pass::Candidates => self.model.forward_candidates(&self.input, opt.nms.conf)?,
                Pass::Layers(visit) => self.model.forward_layers(&self.input, visit)?,
            }
        };
        let mut raw = nms::non_max_suppression(pred, no, &opt.nms);
        nms::scale_boxes(&mut raw, &info, img.width, img.height);
        let names = &self.model.spec().names;
        Ok(raw
            .into_iter()
            .map(|d| Detection {
                class_id: d.class_id,
                class: names
                    .get(d.class_id)
                    .cloned()
                    .unwrap_or_else(|| format!("class{}", d.class_id)),
                conf: d.conf,
                xyxy: d.xyxy.map(f32::round_ties_even),
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::crop_rect;

    #[test]
    fn crop_rect_is_save_one_box() {
        // bus.jpg's person at [0, 573, 72, 893]: 83.44 x 336.4 around (36, 733): x from
        // -5.72, truncated to -5, clipped to 0 (detect.py's crop: 77 x 337).
        assert_eq!(
            crop_rect([0.0, 573.0, 72.0, 893.0], 810, 1080),
            Some([0, 564, 77, 901])
        );
        assert_eq!(
            crop_rect([55.0, 398.0, 211.0, 889.0], 810, 1080),
            Some([48, 388, 217, 898])
        );
        // Clipped to the image on every side.
        assert_eq!(
            crop_rect([0.0, 0.0, 810.0, 1080.0], 810, 1080),
            Some([0, 0, 810, 1080])
        );
        // Nothing left inside the image: no crop.
        assert_eq!(crop_rect([900.0, 10.0, 950.0, 20.0], 810, 1080), None);
    }
}
