//! The YOLOv5 graph's rewrites against their definitions, without torch: a C3 block (run
//! with cv1 and cv2 as one GEMM into a shared buffer, cv3 reading it in place with permuted
//! input channels) gives the same head output as the same weights laid out as separate
//! Conv, Bottleneck and Concat layers; a pointwise conv over a concat with an upsampled
//! part, run as the low-resolution product upsampled and added in the store, gives the
//! same output as the network written out.

use serde_json::{Value, json};
use twinchange::nn::{Tensor, Weights};
use twinchange::yolo::YoloModel;
use twinchange::yolo::random::random_weights;

/// Three stride-2 convs (stride 8 for the Detect head), then `body`, then Detect on `head_from`.
fn yaml(body: Vec<Value>, head_from: usize) -> Value {
    let mut backbone = vec![
        json!([-1, 1, "Conv", [16, 3, 2]]),
        json!([-1, 1, "Conv", [16, 3, 2]]),
        json!([-1, 1, "Conv", [16, 3, 2]]),
    ];
    backbone.extend(body);
    json!({
        "nc": 2, "depth_multiple": 1.0, "width_multiple": 1.0, "ch": 3,
        "anchors": [[10, 13, 16, 30, 33, 23]],
        "backbone": backbone,
        "head": [[[head_from], 1, "Detect", ["nc", "anchors"]]],
    })
}

/// `w`'s tensors renamed by `rename` (None: dropped), with `like`'s metadata.
fn renamed(w: &Weights, like: &Weights, rename: impl Fn(&str) -> String) -> Weights {
    let mut tensors = Vec::new();
    for n in w.names() {
        let (shape, data) = w.get_any(n).unwrap();
        tensors.push((rename(n), shape, data));
    }
    Weights::from_tensors("renamed.safetensors", tensors, like.metadata().clone()).unwrap()
}

fn head_output(w: &Weights, x: &Tensor) -> Vec<f32> {
    let mut m = YoloModel::from_weights(w).unwrap();
    m.forward(x).unwrap().to_vec()
}

#[test]
fn fused_c3_matches_its_definition() {
    let (h, w) = (96, 128);
    let x = test_input(h, w, 0x9e37_79b9);
    for (n, shortcut) in [(1, true), (2, true), (1, false), (3, false)] {
        // A: the C3 module (c1 16, c2 32, hidden 16: yaml widths are rounded up to multiples of 8).
        let ya = yaml(vec![json!([-1, n, "C3", [32, shortcut]])], 3);
        let wa = random_weights(&ya, 7 + n as u64).unwrap();
        // B: its definition, layer by layer: cv1, m (n Bottlenecks 16->16, e = 1), cv2 on
        // the C3's input, Concat [m, cv2], cv3.
        let yb = yaml(
            vec![
                json!([-1, 1, "Conv", [16, 1, 1]]),
                json!([-1, n, "Bottleneck", [16, shortcut, 1, 1.0]]),
                json!([2, 1, "Conv", [16, 1, 1]]),
                json!([[4, 5], 1, "Concat", [1]]),
                json!([-1, 1, "Conv", [32, 1, 1]]),
            ],
            7,
        );
        let wb_like = random_weights(&yb, 1).unwrap();
        let wb = renamed(&wa, &wb_like, |name| {
            let rest = |p: &str| name.strip_prefix(p).map(str::to_string);
            if let Some(r) = rest("model.3.cv1.") {
                format!("model.3.{r}")
            } else if let Some(r) = rest("model.3.m.") {
                // "j.cv1.conv.weight": a lone Bottleneck is not a Sequential.
                if n == 1 {
                    format!("model.4.{}", r.split_once('.').unwrap().1)
                } else {
                    format!("model.4.{r}")
                }
            } else if let Some(r) = rest("model.3.cv2.") {
                format!("model.5.{r}")
            } else if let Some(r) = rest("model.3.cv3.") {
                format!("model.7.{r}")
            } else if let Some(r) = rest("model.4.") {
                format!("model.8.{r}")
            } else {
                name.to_string()
            }
        });
        assert_eq!(
            wb.names().len(),
            wb_like.names().len(),
            "n={n}: every tensor of B comes from A"
        );
        for name in wb_like.names() {
            let (sa, _) = wb.get_any(name).unwrap();
            let (sb, _) = wb_like.get_any(name).unwrap();
            assert_eq!(sa, sb, "n={n}: {name}");
        }
        let (ya_out, yb_out) = (head_output(&wa, &x), head_output(&wb, &x));
        assert_eq!(ya_out.len(), yb_out.len());
        let scale = yb_out.iter().fold(0f32, |m, v| m.max(v.abs()));
        let err = ya_out
            .iter()
            .zip(&yb_out)
            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            err <= 1e-5 * scale.max(1.0),
            "n={n} shortcut={shortcut}: max |fused - definition| {err} (scale {scale})"
        );
    }
}

/// A `[1, 3, h, w]` image of xorshift values in [0, 1).
fn test_input(h: usize, w: usize, seed: u32) -> Tensor {
    let mut s = seed;
    let v: Vec<f32> = (0..3 * h * w)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s >> 8) as f32 / (1u32 << 24) as f32
        })
        .collect();
    Tensor::from_vec(&[1, 3, h, w], v).unwrap()
}

fn max_rel_err(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1.0);
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// The rewrites (upsampled parts folded to low resolution, the stem chained into the next
/// conv) against the network as written: at 128x96 the stem chains; at 32x32 the next
/// conv's 8x8 output picks another algorithm, so the chain runs its fallback.
#[test]
fn folded_upsamples_match_the_network_as_written() {
    use twinchange::yolo::random::named_yaml;
    // YOLOv5's head: layers 13 and 17 read cat(up(..), skip) with their first GEMM.
    for (name, seed) in [("yolov5n", 3), ("yolov5s", 4)] {
        let wts = random_weights(&named_yaml(name, 5).unwrap(), seed).unwrap();
        let mut folded = YoloModel::from_weights(&wts).unwrap();
        let mut plain = YoloModel::from_weights_as_written(&wts).unwrap();
        assert_eq!(folded.folded_upsamples(), 2, "{name}");
        assert_eq!(plain.folded_upsamples(), 0, "{name}");
        for (h, w) in [(128, 96), (32, 32)] {
            let x = test_input(h, w, 0x2545_f491);
            assert_eq!(
                folded.flops(h, w),
                plain.flops(h, w),
                "{name}: FLOPs are the network's either way"
            );
            let a = folded.forward(&x).unwrap().to_vec();
            let err = max_rel_err(&a, plain.forward(&x).unwrap());
            assert!(
                err <= 1e-5,
                "{name} {h}x{w}: max |rewritten - plain| / scale {err}"
            );
        }
    }
    let x = test_input(128, 96, 0x2545_f491);
    // An upsampled value that a second concat also reads is left as it is (and the
    // output is still right).
    let y = yaml(
        vec![
            json!([-1, 1, "Conv", [16, 1, 1]]),
            json!([-1, 1, "nn.Upsample", [null, 2, "nearest"]]),
            json!([[-1, 1], 1, "Concat", [1]]),
            json!([-1, 1, "Conv", [16, 1, 1]]),
            json!([[4, -1], 1, "Concat", [1]]),
            json!([-1, 1, "Conv", [16, 3, 2]]),
        ],
        8,
    );
    let wts = random_weights(&y, 11).unwrap();
    let mut m = YoloModel::from_weights(&wts).unwrap();
    assert_eq!(m.folded_upsamples(), 0);
    let a = m.forward(&x).unwrap().to_vec();
    let mut plain = YoloModel::from_weights_as_written(&wts).unwrap();
    assert!(max_rel_err(&a, plain.forward(&x).unwrap()) == 0.0);
}

/// The named configurations are ultralytics' models: their BN-folded parameter counts are
/// those of `DetectionModel(yolov5?.yaml).fuse()` with 80 classes (counted with the `yolov5`
/// package: n 1,867,405, s 7,225,885, m 21,172,173, l 46,533,693, x 86,705,005). Counted from
/// the state-dict shapes (conv weights plus one bias per output channel, the Detect convs as
/// stored); for n and s also by the built model.
#[test]
fn named_configurations_have_ultralytics_parameter_counts() {
    use twinchange::yolo::random::{named_yaml, state_dict_shapes};
    use twinchange::yolo::spec::ModelSpec;
    for (name, want) in [
        ("n", 1_867_405usize),
        ("s", 7_225_885),
        ("m", 21_172_173),
        ("l", 46_533_693),
        ("x", 86_705_005),
    ] {
        let yaml = named_yaml(name, 80).unwrap();
        let spec = ModelSpec::parse(&yaml).unwrap();
        let fused: usize = state_dict_shapes(&spec)
            .iter()
            .map(|(k, s)| {
                let n: usize = s.iter().product();
                if k.ends_with(".conv.weight") {
                    n + s[0]
                } else if k.ends_with(".anchors") || k.contains(".bn.") {
                    0
                } else {
                    n
                }
            })
            .sum();
        assert_eq!(fused, want, "yolov5{name}");
        if matches!(name, "n" | "s") {
            let m = YoloModel::from_weights(&random_weights(&yaml, 1).unwrap()).unwrap();
            assert_eq!(m.num_params(), want, "yolov5{name} as built");
        }
    }
    assert!(named_yaml("y", 80).is_err());
}

/// Every layer's output, as `forward_layers` shows it (detect.py's `--visualize`): once per
/// layer but Detect, in layer order, of the layer's shape; a concat is its inputs one after
/// the other, an upsample its input doubled, and the pass returns the head output of
/// `forward` (the values themselves are checked against torch's by
/// `tools/check_visualize.py`). A model with its graph rewrites does not
/// materialise the folded upsamples: an error naming the layer. An error from the visitor
/// ends the pass.
#[test]
fn layer_outputs_are_the_layers_outputs() {
    use twinchange::yolo::model::LayerOutput;
    use twinchange::yolo::random::named_yaml;
    let yaml = named_yaml("yolov5n", 5).unwrap();
    let wts = random_weights(&yaml, 3).unwrap();
    let mut m = YoloModel::from_weights_as_written(&wts).unwrap();
    let (h, w) = (96, 64);
    let x = test_input(h, w, 0x2545_f491);
    let want = m.forward(&x).unwrap().to_vec();
    let mut seen: Vec<(usize, String, [usize; 3], Vec<f32>)> = Vec::new();
    let got = m
        .forward_layers(&x, &mut |l: LayerOutput<'_>| {
            seen.push((l.index, l.module.to_string(), l.shape, l.data.to_vec()));
            Ok(())
        })
        .unwrap()
        .to_vec();
    assert_eq!(got, want);
    let spec = m.spec().clone();
    let layers = &spec.layers;
    assert_eq!(seen.len(), layers.len() - 1);
    let modules: Vec<&str> = seen.iter().map(|s| s.1.as_str()).collect();
    assert_eq!(modules[..4], ["Conv", "Conv", "C3", "Conv"]);
    assert_eq!(
        (modules[9], modules[11], modules[12]),
        ("SPPF", "Upsample", "Concat")
    );
    let mut hw = std::collections::BTreeMap::new();
    for (k, (index, _, shape, data)) in seen.iter().enumerate() {
        assert_eq!(*index, k);
        assert_eq!(shape[0], layers[k].c2, "layer {k}");
        assert_eq!(data.len(), shape.iter().product::<usize>());
        assert!(data.iter().all(|v| v.is_finite()));
        hw.insert(k, (shape[1], shape[2]));
    }
    assert_eq!(hw[&0], (h / 2, w / 2));
    let out = |i: usize| &seen[i].3;
    for (k, l) in layers.iter().enumerate().take(seen.len()) {
        let from: Vec<usize> = l.from.iter().map(|f| f.unwrap_or(usize::MAX)).collect();
        match seen[k].1.as_str() {
            "Concat" => {
                let parts: Vec<f32> = from.iter().flat_map(|&f| out(f).clone()).collect();
                assert_eq!(out(k), &parts, "layer {k}");
            }
            "Upsample" => {
                let [c, hh, ww] = seen[k].2;
                let src = out(from[0]);
                for ch in 0..c {
                    for y in 0..hh {
                        for xx in 0..ww {
                            let s = src[(ch * (hh / 2) + y / 2) * (ww / 2) + xx / 2];
                            assert_eq!(out(k)[(ch * hh + y) * ww + xx], s, "layer {k}");
                        }
                    }
                }
            }
            _ => {}
        }
    }
    // The rewritten model chains the stem into layer 1 and folds the upsamples away.
    let mut rewritten = YoloModel::from_weights(&wts).unwrap();
    let e = rewritten
        .forward_layers(&x, &mut |_| Ok(()))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("layer 0 (Conv): its output is not materialised")
            && e.contains("from_weights_as_written"),
        "{e}"
    );
    // The visitor's error ends the pass.
    let e = m
        .forward_layers(&x, &mut |l| {
            if l.index == 5 {
                Err(twinchange::Error::invalid("stop at 5"))
            } else {
                Ok(())
            }
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("stop at 5"), "{e}");
}
