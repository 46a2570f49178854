//! Post-processing exactly as ultralytics `utils/general.py` (v7.0): `non_max_suppression`
//! (obj > conf pre-filter, score = cls * obj, best class, conf filter, class filter, sort,
//! class-aware offset `class * 7680`, torchvision NMS, `max_det`), then `scale_boxes` and
//! `clip_boxes` back to the original image. All arithmetic in f32 like the torch tensors.

use super::letterbox::LetterboxInfo;

/// `max_wh` of ultralytics: the per-class box offset.
pub const MAX_WH: f32 = 7680.0;
/// `max_nms`: boxes kept for NMS after sorting by score.
pub const MAX_NMS: usize = 30000;

/// Options of `non_max_suppression` (detect.py's defaults).
#[derive(Clone, Debug)]
pub struct NmsOptions {
    pub conf: f32,
    pub iou: f32,
    pub max_det: usize,
    /// Keep only these class ids.
    pub classes: Option<Vec<usize>>,
    /// Class-agnostic NMS.
    pub agnostic: bool,
}

impl Default for NmsOptions {
    fn default() -> Self {
        NmsOptions {
            conf: 0.25,
            iou: 0.45,
            max_det: 1000,
            classes: None,
            agnostic: false,
        }
    }
}

/// One kept box: `[x1, y1, x2, y2]`, score and class id.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawDet {
    pub xyxy: [f32; 4],
    pub conf: f32,
    pub class_id: usize,
}

/// NMS on the decoded head output `pred` (`rows x no`, `no = 5 + nc`: xywh, obj, classes).
pub fn non_max_suppression(pred: &[f32], no: usize, opt: &NmsOptions) -> Vec<RawDet> {
    if no < 6 {
        return Vec::new();
    }
    let nc = no - 5;
    let mut cand: Vec<RawDet> = pred
        .chunks_exact(no)
        .filter(|r| r[4] > opt.conf)
        .filter_map(|r| {
            let obj = r[4];
            // best class of cls * obj; first maximum wins (torch.max).
            let mut best = 0usize;
            let mut bs = r[5] * obj;
            for (j, &c) in r[6..5 + nc].iter().enumerate() {
                let s = c * obj;
                if s > bs {
                    bs = s;
                    best = j + 1;
                }
            }
            // Not above the threshold, or NaN on either side: dropped.
            if bs.partial_cmp(&opt.conf) != Some(std::cmp::Ordering::Greater) {
                return None;
            }
            if let Some(cl) = &opt.classes
                && !cl.contains(&best)
            {
                return None;
            }
            let (x, y, w, h) = (r[0], r[1], r[2], r[3]);
            Some(RawDet {
                xyxy: [x - w / 2.0, y - h / 2.0, x + w / 2.0, y + h / 2.0],
                conf: bs,
                class_id: best,
            })
        })
        .collect();
    if cand.is_empty() {
        return cand;
    }
    // Descending by score; stable so ties keep their row order.
    cand.sort_by(|a, b| b.conf.total_cmp(&a.conf));
    cand.truncate(MAX_NMS);
    let keep = nms(&cand, opt.iou, opt.agnostic, opt.max_det);
    keep.into_iter().map(|i| cand[i]).collect()
}

/// torchvision `ops.nms` on boxes offset by `class * MAX_WH` (unless agnostic): greedy
/// in score order (the input is already sorted), suppressing IoU > `iou`.
fn nms(c: &[RawDet], iou: f32, agnostic: bool, max_det: usize) -> Vec<usize> {
    if max_det == 0 {
        // ultralytics keeps `i[:max_det]`: none (the loop below stops after a push).
        return Vec::new();
    }
    let boxes: Vec<[f32; 4]> = c
        .iter()
        .map(|d| {
            let off = if agnostic {
                0.0
            } else {
                d.class_id as f32 * MAX_WH
            };
            [
                d.xyxy[0] + off,
                d.xyxy[1] + off,
                d.xyxy[2] + off,
                d.xyxy[3] + off,
            ]
        })
        .collect();
    let areas: Vec<f32> = boxes
        .iter()
        .map(|b| (b[2] - b[0]) * (b[3] - b[1]))
        .collect();
    let mut suppressed = vec![false; c.len()];
    let mut keep = Vec::new();
    for i in 0..c.len() {
        if suppressed[i] {
            continue;
        }
        keep.push(i);
        if keep.len() >= max_det {
            break;
        }
        let bi = boxes[i];
        for j in i + 1..c.len() {
            if suppressed[j] {
                continue;
            }
            let bj = boxes[j];
            let w = (bi[2].min(bj[2]) - bi[0].max(bj[0])).max(0.0);
            let h = (bi[3].min(bj[3]) - bi[1].max(bj[1])).max(0.0);
            let inter = w * h;
            let ovr = inter / (areas[i] + areas[j] - inter);
            if ovr > iou {
                suppressed[j] = true;
            }
        }
    }
    keep
}

/// `scale_boxes(img1_shape, boxes, img0_shape)` + `clip_boxes`: from the letterboxed input
/// back to the original `w0 x h0` image (gain and padding recomputed as ultralytics does).
pub fn scale_boxes(dets: &mut [RawDet], lb: &LetterboxInfo, w0: usize, h0: usize) {
    let (h1, w1) = (lb.out_h as f64, lb.out_w as f64);
    let gain = (h1 / h0 as f64).min(w1 / w0 as f64);
    let padx = ((w1 - w0 as f64 * gain) / 2.0) as f32;
    let pady = ((h1 - h0 as f64 * gain) / 2.0) as f32;
    let gain = gain as f32;
    for d in dets {
        let b = &mut d.xyxy;
        b[0] = ((b[0] - padx) / gain).clamp(0.0, w0 as f32);
        b[2] = ((b[2] - padx) / gain).clamp(0.0, w0 as f32);
        b[1] = ((b[1] - pady) / gain).clamp(0.0, h0 as f32);
        b[3] = ((b[3] - pady) / gain).clamp(0.0, h0 as f32);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(x: f32, y: f32, w: f32, h: f32, obj: f32, cls: &[f32]) -> Vec<f32> {
        let mut r = vec![x, y, w, h, obj];
        r.extend_from_slice(cls);
        r
    }

    #[test]
    fn suppresses_overlaps_per_class_only() {
        let mut p = Vec::new();
        p.extend(row(50.0, 50.0, 20.0, 20.0, 0.9, &[0.9, 0.1]));
        p.extend(row(51.0, 51.0, 20.0, 20.0, 0.8, &[0.9, 0.1])); // same class, overlaps: gone
        p.extend(row(51.0, 51.0, 20.0, 20.0, 0.8, &[0.1, 0.9])); // other class: kept
        p.extend(row(10.0, 10.0, 4.0, 4.0, 0.2, &[1.0, 0.0])); // obj below conf
        let o = NmsOptions::default();
        let d = non_max_suppression(&p, 7, &o);
        assert_eq!(d.len(), 2);
        assert_eq!(d[0].class_id, 0);
        assert!((d[0].conf - 0.81).abs() < 1e-6);
        assert_eq!(d[0].xyxy, [40.0, 40.0, 60.0, 60.0]);
        assert_eq!(d[1].class_id, 1);
        let a = non_max_suppression(
            &p,
            7,
            &NmsOptions {
                agnostic: true,
                ..o.clone()
            },
        );
        assert_eq!(a.len(), 1);
        let c = non_max_suppression(
            &p,
            7,
            &NmsOptions {
                classes: Some(vec![1]),
                ..o.clone()
            },
        );
        assert_eq!((c.len(), c[0].class_id), (1, 1));
        let m = non_max_suppression(
            &p,
            7,
            &NmsOptions {
                max_det: 1,
                ..o.clone()
            },
        );
        assert_eq!(m.len(), 1);
        let none = non_max_suppression(&p, 7, &NmsOptions { max_det: 0, ..o });
        assert!(
            none.is_empty(),
            "max_det 0 keeps nothing, as ultralytics' i[:0]"
        );
    }
}
