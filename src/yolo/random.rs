//! Seeded random YOLOv5 weights, bit-for-bit the same as `tools/goldens_yolo.py` makes with
//! `tools/prng.py`, so tests and `bench yolo` need no stored checkpoint.
//!
//! Tensors are filled in sorted-name order from one [`SplitMix64`] stream: conv weights
//! `U(-b, b)` with `b = sqrt(3 / fan_in)`, Detect biases `U(-3, 0)`, BatchNorm weight
//! `U(0.5, 1.5)`, bias and running mean `U(-0.1, 0.1)`, running var `U(0.5, 1.5)`; anchors are
//! the yaml's anchors divided by the strides (not random; `anchors: N` as ultralytics starts
//! them, `0, 1, ..., 2N - 1` pixels per level).

use super::spec::{ConvAct, FORMAT, LayerKind, ModelSpec, repeat_prefix};
use crate::nn::Weights;
use crate::nn::rng::SplitMix64;
use crate::{Error, Result};
use serde_json::{Value, json};
use std::collections::BTreeMap;

const ANCHORS: [[u32; 6]; 3] = [
    [10, 13, 16, 30, 33, 23],
    [30, 61, 62, 45, 59, 119],
    [116, 90, 156, 198, 373, 326],
];

/// The ultralytics v6.0+ yolov5 yaml at a given depth/width multiple and class count.
pub fn yaml_v6(depth: f64, width: f64, nc: usize) -> Value {
    json!({
        "nc": nc, "depth_multiple": depth, "width_multiple": width, "anchors": ANCHORS,
        "backbone": [[-1, 1, "Conv", [64, 6, 2, 2]], [-1, 1, "Conv", [128, 3, 2]], [-1, 3, "C3", [128]],
            [-1, 1, "Conv", [256, 3, 2]], [-1, 6, "C3", [256]], [-1, 1, "Conv", [512, 3, 2]],
            [-1, 9, "C3", [512]], [-1, 1, "Conv", [1024, 3, 2]], [-1, 3, "C3", [1024]],
            [-1, 1, "SPPF", [1024, 5]]],
        "head": head(),
        "ch": 3
    })
}

/// The v5.0-era yaml (Focus stem, SPP 5/9/13, C3 with shortcut off after SPP).
pub fn yaml_v5(depth: f64, width: f64, nc: usize) -> Value {
    json!({
        "nc": nc, "depth_multiple": depth, "width_multiple": width, "anchors": ANCHORS,
        "backbone": [[-1, 1, "Focus", [64, 3]], [-1, 1, "Conv", [128, 3, 2]], [-1, 3, "C3", [128]],
            [-1, 1, "Conv", [256, 3, 2]], [-1, 9, "C3", [256]], [-1, 1, "Conv", [512, 3, 2]],
            [-1, 9, "C3", [512]], [-1, 1, "Conv", [1024, 3, 2]], [-1, 1, "SPP", [1024, [5, 9, 13]]],
            [-1, 3, "C3", [1024, false]]],
        "head": head(),
        "ch": 3
    })
}

fn head() -> Value {
    json!([
        [-1, 1, "Conv", [512, 1, 1]],
        [-1, 1, "nn.Upsample", ["None", 2, "nearest"]],
        [[-1, 6], 1, "Concat", [1]],
        [-1, 3, "C3", [512, false]],
        [-1, 1, "Conv", [256, 1, 1]],
        [-1, 1, "nn.Upsample", ["None", 2, "nearest"]],
        [[-1, 4], 1, "Concat", [1]],
        [-1, 3, "C3", [256, false]],
        [-1, 1, "Conv", [256, 3, 2]],
        [[-1, 14], 1, "Concat", [1]],
        [-1, 3, "C3", [512, false]],
        [-1, 1, "Conv", [512, 3, 2]],
        [[-1, 10], 1, "Concat", [1]],
        [-1, 3, "C3", [1024, false]],
        [[17, 20, 23], 1, "Detect", ["nc", "anchors"]]
    ])
}

/// Named configurations: `n`, `s`, `m`, `l`, `x` (v6+: ultralytics' `yolov5?.yaml` depth and
/// width multiples), `v5n` / `v5s` (v5.0 Focus/SPP).
pub fn named_yaml(name: &str, nc: usize) -> Result<Value> {
    Ok(match name {
        "n" | "yolov5n" => yaml_v6(0.33, 0.25, nc),
        "s" | "yolov5s" => yaml_v6(0.33, 0.50, nc),
        "m" | "yolov5m" => yaml_v6(0.67, 0.75, nc),
        "l" | "yolov5l" => yaml_v6(1.0, 1.0, nc),
        "x" | "yolov5x" => yaml_v6(1.33, 1.25, nc),
        "v5n" => yaml_v5(0.33, 0.25, nc),
        "v5s" => yaml_v5(0.33, 0.50, nc),
        _ => {
            return Err(Error::invalid(format!(
                "unknown YOLOv5 configuration {name:?} (n, s, m, l, x, v5n, v5s)"
            )));
        }
    })
}

/// A `GhostConv(c1, c2, k)` at `p`: `cv1` k x k to `c2 / 2`, `cv2` 5 x 5 depthwise.
fn ghost(
    conv: &mut impl FnMut(&str, usize, usize, usize),
    p: &str,
    c1: usize,
    c2: usize,
    k: usize,
) {
    conv(&format!("{p}.cv1"), c1, c2 / 2, k);
    conv(&format!("{p}.cv2"), 1, c2 / 2, 5);
}

/// A `GhostBottleneck(c1, c2, k, s)` at `p` (`conv.1` and `shortcut` only for stride 2).
fn ghost_bottleneck(
    conv: &mut impl FnMut(&str, usize, usize, usize),
    p: &str,
    c1: usize,
    c2: usize,
    k: usize,
    s: usize,
) {
    let c_ = c2 / 2;
    ghost(conv, &format!("{p}.conv.0"), c1, c_, 1);
    if s == 2 {
        conv(&format!("{p}.conv.1"), 1, c_, k);
        conv(&format!("{p}.shortcut.0"), 1, c1, k);
        conv(&format!("{p}.shortcut.1"), c1, c2, 1);
    }
    ghost(conv, &format!("{p}.conv.2"), c_, c2, 1);
}

/// Names and shapes of the state dict (what the converter stores), sorted by name.
pub fn state_dict_shapes(spec: &ModelSpec) -> BTreeMap<String, Vec<usize>> {
    let mut out = BTreeMap::new();
    let mut conv = |p: &str, c1: usize, c2: usize, k: usize| {
        out.insert(format!("{p}.conv.weight"), vec![c2, c1, k, k]);
        for s in ["weight", "bias", "running_mean", "running_var"] {
            out.insert(format!("{p}.bn.{s}"), vec![c2]);
        }
    };
    let mut detect = Vec::new();
    // Tensors outside the `conv` + `bn` pattern (a transformer's linear layers, a
    // BottleneckCSP's plain convs and its BatchNorm on the concat).
    let mut extra: Vec<(String, Vec<usize>)> = Vec::new();
    for l in &spec.layers {
        let p = format!("model.{}", l.index);
        match &l.kind {
            LayerKind::Conv { conv: c, n } => {
                if *n == 1 {
                    conv(&p, c.c1, c.c2, c.k);
                } else {
                    for j in 0..*n {
                        conv(&format!("{p}.{j}"), c.c1, c.c2, c.k);
                    }
                }
            }
            LayerKind::Focus { conv: c } => conv(&format!("{p}.conv"), 4 * c.c1, c.c2, c.k),
            LayerKind::C3 { c1, c2, n, c_, .. } => {
                conv(&format!("{p}.cv1"), *c1, *c_, 1);
                conv(&format!("{p}.cv2"), *c1, *c_, 1);
                conv(&format!("{p}.cv3"), 2 * c_, *c2, 1);
                for j in 0..*n {
                    conv(&format!("{p}.m.{j}.cv1"), *c_, *c_, 1);
                    conv(&format!("{p}.m.{j}.cv2"), *c_, *c_, 3);
                }
            }
            LayerKind::Bottleneck { c1, c2, c_, n, .. } => {
                for j in 0..*n {
                    let q = repeat_prefix(&p, *n, j);
                    let cin = if j == 0 { *c1 } else { *c2 };
                    conv(&format!("{q}.cv1"), cin, *c_, 1);
                    conv(&format!("{q}.cv2"), *c_, *c2, 3);
                }
            }
            LayerKind::GhostConv { conv: c, n } => {
                for j in 0..*n {
                    let q = repeat_prefix(&p, *n, j);
                    ghost(&mut conv, &q, c.c1, c.c2, c.k);
                }
            }
            LayerKind::DwConv { conv: c, n } => {
                for j in 0..*n {
                    let q = repeat_prefix(&p, *n, j);
                    conv(&q, 1, c.c2, c.k);
                }
            }
            LayerKind::GhostBottleneck { c1, c2, k, s, n } => {
                for j in 0..*n {
                    let q = repeat_prefix(&p, *n, j);
                    ghost_bottleneck(&mut conv, &q, *c1, *c2, *k, *s);
                }
            }
            LayerKind::C3Ghost { c1, c2, n, c_ } => {
                conv(&format!("{p}.cv1"), *c1, *c_, 1);
                conv(&format!("{p}.cv2"), *c1, *c_, 1);
                conv(&format!("{p}.cv3"), 2 * c_, *c2, 1);
                for j in 0..*n {
                    ghost_bottleneck(&mut conv, &format!("{p}.m.{j}"), *c_, *c_, 3, 1);
                }
            }
            LayerKind::BottleneckCsp { c1, c2, n, c_, .. } => {
                conv(&format!("{p}.cv1"), *c1, *c_, 1);
                conv(&format!("{p}.cv4"), 2 * c_, *c2, 1);
                for j in 0..*n {
                    conv(&format!("{p}.m.{j}.cv1"), *c_, *c_, 1);
                    conv(&format!("{p}.m.{j}.cv2"), *c_, *c_, 3);
                }
                extra.push((format!("{p}.cv2.weight"), vec![*c_, *c1, 1, 1]));
                extra.push((format!("{p}.cv3.weight"), vec![*c_, *c_, 1, 1]));
                for t in ["weight", "bias", "running_mean", "running_var"] {
                    extra.push((format!("{p}.bn.{t}"), vec![2 * c_]));
                }
            }
            LayerKind::C3Tr { c1, c2, n, c_ } => {
                conv(&format!("{p}.cv1"), *c1, *c_, 1);
                conv(&format!("{p}.cv2"), *c1, *c_, 1);
                conv(&format!("{p}.cv3"), 2 * c_, *c2, 1);
                let c = *c_;
                extra.push((format!("{p}.m.linear.weight"), vec![c, c]));
                extra.push((format!("{p}.m.linear.bias"), vec![c]));
                for j in 0..*n {
                    let q = format!("{p}.m.tr.{j}");
                    for t in ["q", "k", "v", "fc1", "fc2", "ma.out_proj"] {
                        extra.push((format!("{q}.{t}.weight"), vec![c, c]));
                    }
                    extra.push((format!("{q}.ma.out_proj.bias"), vec![c]));
                    extra.push((format!("{q}.ma.in_proj_weight"), vec![3 * c, c]));
                    extra.push((format!("{q}.ma.in_proj_bias"), vec![3 * c]));
                }
            }
            LayerKind::Sppf { c1, c2, .. } => {
                conv(&format!("{p}.cv1"), *c1, c1 / 2, 1);
                conv(&format!("{p}.cv2"), 4 * (c1 / 2), *c2, 1);
            }
            LayerKind::Spp { c1, c2, ks } => {
                conv(&format!("{p}.cv1"), *c1, c1 / 2, 1);
                conv(&format!("{p}.cv2"), (ks.len() + 1) * (c1 / 2), *c2, 1);
            }
            LayerKind::Detect { nc, na, chs } => detect.push((p, *nc, *na, chs.clone())),
            LayerKind::Upsample { .. }
            | LayerKind::Concat
            | LayerKind::MaxPool { .. }
            | LayerKind::ZeroPad { .. } => {}
        }
    }
    out.extend(extra);
    for (p, nc, na, chs) in detect {
        for (l, c) in chs.iter().enumerate() {
            out.insert(format!("{p}.m.{l}.weight"), vec![na * (nc + 5), *c, 1, 1]);
            out.insert(format!("{p}.m.{l}.bias"), vec![na * (nc + 5)]);
        }
        out.insert(format!("{p}.anchors"), vec![chs.len(), na, 2]);
    }
    out
}

/// The strides of the Detect levels of `spec` (input pixels per grid cell), from its layer
/// list: what ultralytics measures with a probe pass and stores beside the anchors (8/16/32
/// for the P3-P5 heads, 8-64 for P6 models, 4-32 with a P2 level).
fn detect_strides(spec: &ModelSpec) -> Result<Vec<f32>> {
    let mut st: Vec<f64> = Vec::with_capacity(spec.layers.len());
    for layer in &spec.layers {
        let s_of = |f: &Option<usize>| f.map_or(Some(1.0), |j| st.get(j).copied());
        let s_in = layer
            .from
            .first()
            .and_then(s_of)
            .ok_or_else(|| Error::invalid(format!("layer {}: bad 'from'", layer.index)))?;
        let s = match &layer.kind {
            LayerKind::Conv { conv, n }
            | LayerKind::GhostConv { conv, n }
            | LayerKind::DwConv { conv, n } => s_in * (conv.s as f64).powi(*n as i32),
            LayerKind::GhostBottleneck { s, n, .. } => s_in * (*s as f64).powi(*n as i32),
            LayerKind::Focus { conv } => s_in * 2.0 * conv.s as f64,
            LayerKind::Upsample { scale } => s_in / (*scale).max(1) as f64,
            LayerKind::MaxPool { s, .. } => s_in * *s as f64,
            LayerKind::Detect { .. } => {
                return layer
                    .from
                    .iter()
                    .map(|f| s_of(f).map(|s| s as f32))
                    .collect::<Option<Vec<f32>>>()
                    .ok_or_else(|| Error::invalid("Detect: bad 'from'"));
            }
            _ => s_in,
        };
        st.push(s);
    }
    Err(Error::invalid("the layer list has no Detect head"))
}

/// Seeded random weights (with metadata) for the model `yaml`; the anchors are the yaml's
/// pixel sizes over each level's stride, as ultralytics stores them.
pub fn random_weights(yaml: &Value, seed: u64) -> Result<Weights> {
    let spec = ModelSpec::parse(yaml).map_err(Error::invalid)?;
    let shapes = state_dict_shapes(&spec);
    let mut rng = SplitMix64::new(seed);
    let strides = detect_strides(&spec)?;
    let mut tensors = Vec::with_capacity(shapes.len());
    for (name, shape) in &shapes {
        let n: usize = shape.iter().product();
        let data = if name.ends_with(".anchors") {
            // `anchors: N` (AutoAnchor computes them in training): ultralytics' Detect
            // starts from `[list(range(2 N))] * nl` pixels.
            let counted: Vec<Value>;
            let a = match yaml.get("anchors") {
                Some(Value::Array(a)) => a,
                Some(Value::Number(k)) => {
                    let per: Vec<Value> =
                        (0..2 * k.as_u64().unwrap_or(0)).map(Value::from).collect();
                    counted = vec![Value::Array(per); shape[0]];
                    &counted
                }
                _ => {
                    return Err(Error::invalid(
                        "yaml anchors must be a list of lists or a count",
                    ));
                }
            };
            let mut v = Vec::with_capacity(n);
            for (l, lvl) in a.iter().enumerate().take(shape[0]) {
                let s = *strides
                    .get(l)
                    .ok_or_else(|| Error::invalid("more anchor sets than Detect levels"))?;
                for x in lvl.as_array().into_iter().flatten() {
                    v.push(x.as_f64().unwrap_or(0.0) as f32 / s);
                }
            }
            if v.len() != n {
                return Err(Error::invalid("yaml anchors do not fit the Detect head"));
            }
            v
        } else if name.ends_with("bn.weight") || name.ends_with("bn.running_var") {
            rng.fill(n, 0.5, 1.5)
        } else if name.ends_with("bn.bias") || name.ends_with("bn.running_mean") {
            rng.fill(n, -0.1, 0.1)
        } else if name.ends_with(".bias") {
            rng.fill(n, -3.0, 0.0)
        } else {
            let fan_in: usize = shape[1..].iter().product();
            let b = (3.0f64 / fan_in as f64).sqrt() as f32;
            rng.fill(n, -b, b)
        };
        tensors.push((name.clone(), shape.clone(), data));
    }
    let mut meta = BTreeMap::new();
    meta.insert("format".to_string(), FORMAT.to_string());
    meta.insert("format_version".to_string(), "1".to_string());
    meta.insert("yaml".to_string(), yaml.to_string());
    meta.insert("nc".to_string(), spec.nc.to_string());
    let names: Vec<String> = (0..spec.nc).map(|i| format!("class{i}")).collect();
    meta.insert(
        "names".to_string(),
        serde_json::to_string(&names).unwrap_or_default(),
    );
    // The yaml's `activation` (SiLU without one), as the converter names it.
    let act = match spec.act {
        ConvAct::Silu => "SiLU".to_string(),
        ConvAct::Relu => "ReLU".to_string(),
        ConvAct::LeakyRelu(a) => format!("LeakyReLU({a})"),
        ConvAct::Identity => "Identity".to_string(),
        ConvAct::Hardswish => "Hardswish".to_string(),
    };
    meta.insert("act".to_string(), act);
    meta.insert("source".to_string(), format!("random seed {seed}"));
    Weights::from_tensors(&format!("random yolov5 (seed {seed})"), tensors, meta)
}
