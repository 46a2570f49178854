//! The model description carried in the weights' metadata (written by
//! `tools/export_yolov5.py`): the ultralytics yaml (backbone + head layer list, depth and width
//! multiples, class count), class names, strides and anchors. [`ModelSpec::parse`] expands the
//! layer list exactly as ultralytics' `parse_model` does (depth `max(round(n * gd), 1)` with
//! Python's round-half-even, widths `ceil(c * gw / 8) * 8`), so any size (n/s/m/l/x or custom)
//! and any class count is described without per-size code.

use crate::{Error, Result};
use serde_json::Value;
use std::collections::BTreeMap;

/// Metadata `format` marker written by the converter.
pub const FORMAT: &str = "twinchange.yolov5";

/// One layer of the expanded layer list (`model.{index}` in the weights).
#[derive(Clone, Debug, PartialEq)]
pub struct LayerSpec {
    pub index: usize,
    /// Absolute indices of the input layers; `None` is the network input.
    pub from: Vec<Option<usize>>,
    pub kind: LayerKind,
    /// Output channels.
    pub c2: usize,
    /// The module's class name as ultralytics' `m.type` ends (`Conv`, `C3`, `Upsample`,
    /// ...): the yaml's module with its package path dropped.
    pub module: String,
}

/// Conv geometry of a `Conv` module (conv + BN + activation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConvSpec {
    pub c1: usize,
    pub c2: usize,
    pub k: usize,
    pub s: usize,
    pub p: usize,
    /// `act=False` in the yaml: no activation.
    pub act: bool,
}

#[derive(Clone, Debug, PartialEq)]
pub enum LayerKind {
    /// `Conv`, repeated `n` times in an `nn.Sequential` when `n > 1`.
    Conv { conv: ConvSpec, n: usize },
    /// v5.0-era `Focus`: space-to-depth then a conv on `4 * c1` channels.
    Focus { conv: ConvSpec },
    /// `C3(c1, c2, n, shortcut, g=1, e)`; hidden width `c_ = int(c2 * e)`.
    C3 {
        c1: usize,
        c2: usize,
        n: usize,
        shortcut: bool,
        c_: usize,
    },
    /// A standalone `Bottleneck(c1, c2, shortcut, g=1, e)`, repeated `n` times.
    Bottleneck {
        c1: usize,
        c2: usize,
        shortcut: bool,
        c_: usize,
        n: usize,
    },
    /// `GhostConv(c1, c2, k, s)`: `cv1` (k x k, stride s) to `c2 / 2` channels, then `cv2`
    /// (5 x 5 depthwise) on those, concatenated `[cv1, cv2]`; repeated `n` times when `n > 1`.
    GhostConv { conv: ConvSpec, n: usize },
    /// `DWConv(c, c, k, s)`: a depthwise conv (in = out channels), repeated `n` times.
    DwConv { conv: ConvSpec, n: usize },
    /// `GhostBottleneck(c1, c2, k, s)`: GhostConv to `c2 / 2`, a k x k depthwise stride-2
    /// conv when `s == 2`, GhostConv to `c2` without activation, plus the shortcut (the input,
    /// or for `s == 2` a depthwise k x k stride-2 conv and a 1x1 conv, both linear).
    GhostBottleneck {
        c1: usize,
        c2: usize,
        k: usize,
        s: usize,
        n: usize,
    },
    /// `C3Ghost(c1, c2, n, shortcut, g, e)`: a C3 whose `m` is `n` GhostBottleneck(c_, c_)
    /// (residual whatever `shortcut` says, as ultralytics builds it).
    C3Ghost {
        c1: usize,
        c2: usize,
        n: usize,
        c_: usize,
    },
    /// v1-v3's `BottleneckCSP(c1, c2, n, shortcut, g, e)`: `cv4(act(bn(cat(cv3(m(cv1(x))),
    /// cv2(x)))))`, `cv2` / `cv3` plain 1x1 convs, `m` n Bottleneck(c_, c_, e=1).
    BottleneckCsp {
        c1: usize,
        c2: usize,
        n: usize,
        shortcut: bool,
        c_: usize,
    },
    /// `C3TR(c1, c2, n, shortcut, g, e)`: a C3 whose `m` is `TransformerBlock(c_, c_, 4, n)`.
    C3Tr {
        c1: usize,
        c2: usize,
        n: usize,
        c_: usize,
    },
    /// `SPPF(c1, c2, k)`: three chained k x k max pools.
    Sppf { c1: usize, c2: usize, k: usize },
    /// `SPP(c1, c2, ks)`: parallel max pools of sizes `ks`.
    Spp {
        c1: usize,
        c2: usize,
        ks: Vec<usize>,
    },
    /// `nn.Upsample(None, scale, 'nearest')`.
    Upsample { scale: usize },
    /// `nn.MaxPool2d(k, s, p)` (implicit `-inf` padding, floor rounding; YOLOv3-tiny).
    MaxPool { k: usize, s: usize, p: usize },
    /// `nn.ZeroPad2d((left, right, top, bottom))`.
    ZeroPad { pad: [usize; 4] },
    /// `Concat(1)`.
    Concat,
    /// `Detect(nc, anchors, ch)`.
    Detect {
        nc: usize,
        na: usize,
        chs: Vec<usize>,
    },
}

/// The activation every `Conv` uses (metadata `act`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ConvAct {
    Silu,
    Relu,
    LeakyRelu(f32),
    Identity,
    /// v2.0-v3.1 checkpoints' `nn.Hardswish`.
    Hardswish,
}

/// Everything the model needs from the metadata.
#[derive(Clone, Debug)]
pub struct ModelSpec {
    pub layers: Vec<LayerSpec>,
    pub nc: usize,
    pub names: Vec<String>,
    /// Input channels (`ch`, 3).
    pub ch: usize,
    pub act: ConvAct,
    /// The activation a `BottleneckCSP` applies after its BatchNorm (its own `act`:
    /// LeakyReLU(0.1) in v1-v3 checkpoints, SiLU in the v6+ code; metadata `csp_act`).
    pub csp_act: ConvAct,
    /// Strides stored by the converter (cross-checked against the graph), if any.
    pub strides: Option<Vec<f32>>,
}

fn bad(label: &str, msg: impl std::fmt::Display) -> Error {
    Error::Weights {
        file: label.to_string(),
        msg: msg.to_string(),
    }
}

/// Python's `round()` for floats: round half to even.
pub fn round_half_even(x: f64) -> f64 {
    let r = x.round();
    if (x - x.trunc()).abs() == 0.5 {
        2.0 * (x / 2.0).round()
    } else {
        r
    }
}

/// ultralytics `make_divisible(x, 8)`: `ceil(x / 8) * 8`.
fn make_divisible(x: f64, d: usize) -> usize {
    ((x / d as f64).ceil() as usize) * d
}

/// A yaml argument after ultralytics' `eval` of strings: `'nc'`, `'anchors'`, `'None'`,
/// `'True'`/`'False'`, numbers as strings; anything else stays a string.
#[derive(Clone, Debug, PartialEq)]
enum Arg {
    None,
    Bool(bool),
    Num(f64),
    Str(String),
    List(Vec<Arg>),
}

fn to_arg(v: &Value, nc: usize, anchors: &Value) -> Arg {
    match v {
        Value::Null => Arg::None,
        Value::Bool(b) => Arg::Bool(*b),
        Value::Number(n) => Arg::Num(n.as_f64().unwrap_or(f64::NAN)),
        Value::Array(a) => Arg::List(a.iter().map(|x| to_arg(x, nc, anchors)).collect()),
        Value::String(s) => match s.as_str() {
            "nc" => Arg::Num(nc as f64),
            "anchors" => to_arg(anchors, nc, anchors),
            "None" => Arg::None,
            "True" => Arg::Bool(true),
            "False" => Arg::Bool(false),
            _ => match s.parse::<f64>() {
                Ok(x) => Arg::Num(x),
                Err(_) => Arg::Str(s.clone()),
            },
        },
        Value::Object(_) => Arg::Str(v.to_string()),
    }
}

impl Arg {
    fn uint(&self, what: &str) -> std::result::Result<usize, String> {
        match self {
            Arg::Num(x) if *x >= 0.0 && x.fract() == 0.0 && *x < 1e9 => Ok(*x as usize),
            other => Err(format!(
                "{what} must be a non-negative integer, got {other:?}"
            )),
        }
    }
    fn truthy(&self) -> bool {
        match self {
            Arg::None => false,
            Arg::Bool(b) => *b,
            Arg::Num(x) => *x != 0.0,
            Arg::Str(s) => !s.is_empty(),
            Arg::List(l) => !l.is_empty(),
        }
    }
}

fn get_f64(yaml: &Value, key: &str, default: Option<f64>) -> std::result::Result<f64, String> {
    match yaml.get(key) {
        Some(Value::Number(n)) => n
            .as_f64()
            .ok_or_else(|| format!("yaml '{key}' is not a number")),
        Some(Value::String(s)) => s
            .parse::<f64>()
            .map_err(|_| format!("yaml '{key}' = {s:?} is not a number")),
        None => default.ok_or_else(|| format!("yaml has no '{key}'")),
        Some(v) => Err(format!("yaml '{key}' = {v} is not a number")),
    }
}

/// The state-dict prefix of block `j` of a layer at `p` repeated `n` times: ultralytics
/// wraps `n > 1` copies in an `nn.Sequential` (`p.j`), a single one stays `p`.
pub fn repeat_prefix(p: &str, n: usize, j: usize) -> String {
    if n == 1 {
        p.to_string()
    } else {
        format!("{p}.{j}")
    }
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

fn parse_act(s: &str) -> Option<ConvAct> {
    let s = s.trim();
    Some(match s {
        "SiLU" | "nn.SiLU()" | "SiLU()" => ConvAct::Silu,
        "ReLU" | "nn.ReLU()" | "ReLU()" => ConvAct::Relu,
        "Identity" | "nn.Identity()" => ConvAct::Identity,
        "Hardswish" | "nn.Hardswish()" | "Hardswish()" => ConvAct::Hardswish,
        _ => {
            let inner = s
                .strip_prefix("nn.LeakyReLU(")
                .or_else(|| s.strip_prefix("LeakyReLU("))?
                .strip_suffix(')')?;
            let slope = if inner.trim().is_empty() {
                0.01
            } else {
                inner
                    .trim()
                    .trim_start_matches("negative_slope=")
                    .parse::<f32>()
                    .ok()?
            };
            ConvAct::LeakyRelu(slope)
        }
    })
}

impl ModelSpec {
    /// Parse the converter's metadata. `label` names the weights file in errors.
    pub fn from_metadata(label: &str, meta: &BTreeMap<String, String>) -> Result<ModelSpec> {
        match meta.get("format").map(String::as_str) {
            Some(FORMAT) => {}
            Some(other) => {
                return Err(bad(
                    label,
                    format!(
                        "metadata format is {other:?}, not {FORMAT:?} (convert YOLOv5 checkpoints with `tools/export_weights.py yolov5`)"
                    ),
                ));
            }
            None => {
                return Err(bad(
                    label,
                    format!(
                        "no YOLOv5 model description in the metadata (expected format {FORMAT:?}; convert the checkpoint with `tools/export_weights.py yolov5 IN.pt OUT.safetensors`)"
                    ),
                ));
            }
        }
        if let Some(v) = meta.get("format_version")
            && v != "1"
        {
            return Err(bad(
                label,
                format!("metadata format_version {v} is not supported (this build reads 1)"),
            ));
        }
        let yaml_s = meta
            .get("yaml")
            .ok_or_else(|| bad(label, "metadata has no 'yaml' (the layer list)"))?;
        let yaml: Value = serde_json::from_str(yaml_s)
            .map_err(|e| bad(label, format!("metadata 'yaml' is not valid JSON: {e}")))?;
        let mut spec = Self::parse(&yaml).map_err(|m| bad(label, m))?;
        if let Some(nc_s) = meta.get("nc") {
            let nc: usize = nc_s
                .trim()
                .parse()
                .map_err(|_| bad(label, format!("metadata nc = {nc_s:?} is not an integer")))?;
            if nc != spec.nc {
                return Err(bad(
                    label,
                    format!(
                        "metadata nc = {nc} disagrees with the yaml's nc = {}",
                        spec.nc
                    ),
                ));
            }
        }
        if let Some(names_s) = meta.get("names") {
            let names: Vec<String> = serde_json::from_str(names_s).map_err(|e| {
                bad(
                    label,
                    format!("metadata 'names' is not a JSON list of strings: {e}"),
                )
            })?;
            if names.len() != spec.nc {
                return Err(bad(
                    label,
                    format!(
                        "metadata has {} class names but the model has nc = {}",
                        names.len(),
                        spec.nc
                    ),
                ));
            }
            spec.names = names;
        }
        if let Some(a) = meta.get("act") {
            spec.act = parse_act(a).ok_or_else(|| {
                bad(
                    label,
                    format!(
                        "Conv activation {a:?} is not supported (SiLU, ReLU, LeakyReLU, Identity)"
                    ),
                )
            })?;
        }
        if let Some(a) = meta.get("csp_act") {
            spec.csp_act = parse_act(a).ok_or_else(|| {
                bad(
                    label,
                    format!("BottleneckCSP activation {a:?} is not supported"),
                )
            })?;
        }
        if let Some(s) = meta.get("strides") {
            let v: Vec<f32> = serde_json::from_str(s)
                .map_err(|e| bad(label, format!("metadata 'strides' is not a JSON list: {e}")))?;
            spec.strides = Some(v);
        }
        Ok(spec)
    }

    /// Expand the yaml layer list (ultralytics `parse_model`).
    pub fn parse(yaml: &Value) -> std::result::Result<ModelSpec, String> {
        let nc_f = get_f64(yaml, "nc", None)?;
        if !(nc_f >= 1.0 && nc_f.fract() == 0.0 && nc_f <= 1e6) {
            return Err(format!("yaml nc = {nc_f} is not a positive class count"));
        }
        let nc = nc_f as usize;
        let gd = get_f64(yaml, "depth_multiple", Some(1.0))?;
        let gw = get_f64(yaml, "width_multiple", Some(1.0))?;
        if !(gd > 0.0 && gd.is_finite() && gw > 0.0 && gw.is_finite()) {
            return Err(format!(
                "yaml depth_multiple {gd} / width_multiple {gw} must be positive"
            ));
        }
        let ch_in = get_f64(yaml, "ch", Some(3.0))?;
        if !(ch_in >= 1.0 && ch_in.fract() == 0.0 && ch_in <= 64.0) {
            return Err(format!(
                "yaml ch = {ch_in} is not a valid input channel count"
            ));
        }
        let ch_in = ch_in as usize;
        let act = match yaml.get("activation") {
            Some(Value::String(s)) => {
                parse_act(s).ok_or_else(|| format!("yaml activation {s:?} is not supported"))?
            }
            _ => ConvAct::Silu,
        };
        let anchors = yaml.get("anchors").cloned().unwrap_or(Value::Null);
        let na = match &anchors {
            Value::Array(a) => match a.first() {
                Some(Value::Array(l)) => l.len() / 2,
                _ => return Err("yaml anchors must be a list of lists".into()),
            },
            Value::Number(n) => n.as_u64().unwrap_or(0) as usize,
            _ => return Err("yaml has no anchors".into()),
        };
        if na == 0 {
            return Err("yaml anchors describe zero anchors per level".into());
        }
        let no = na * (nc + 5);
        let mut entries = Vec::new();
        for part in ["backbone", "head"] {
            match yaml.get(part) {
                Some(Value::Array(a)) => entries.extend(a.iter()),
                _ => return Err(format!("yaml has no '{part}' layer list")),
            }
        }
        let mut layers: Vec<LayerSpec> = Vec::with_capacity(entries.len());
        let mut ch: Vec<usize> = Vec::new(); // output channels per layer
        for (i, e) in entries.iter().enumerate() {
            let err = |m: String| format!("layer {i} ({e}): {m}");
            let arr = e
                .as_array()
                .filter(|a| a.len() == 4)
                .ok_or_else(|| err("expected [from, number, module, args]".into()))?;
            // from: int or list of ints; -1 (or negative) is relative.
            let resolve = |f: i64| -> std::result::Result<Option<usize>, String> {
                if i == 0 && f == -1 {
                    return Ok(None);
                }
                let j = if f < 0 { i as i64 + f } else { f };
                if j < 0 || j >= i as i64 {
                    return Err(err(format!(
                        "input index {f} does not name an earlier layer"
                    )));
                }
                Ok(Some(j as usize))
            };
            let from_list: Vec<i64> = match &arr[0] {
                Value::Number(n) => vec![n.as_i64().ok_or_else(|| err("bad 'from'".into()))?],
                Value::Array(a) => a
                    .iter()
                    .map(|x| x.as_i64().ok_or_else(|| err("bad 'from'".into())))
                    .collect::<std::result::Result<_, _>>()?,
                _ => return Err(err("bad 'from'".into())),
            };
            if from_list.is_empty() {
                return Err(err("empty 'from'".into()));
            }
            let from: Vec<Option<usize>> = from_list
                .iter()
                .map(|&f| resolve(f))
                .collect::<std::result::Result<_, _>>()?;
            let ch_of = |f: &Option<usize>| -> usize {
                match f {
                    None => ch_in,
                    Some(j) => ch[*j],
                }
            };
            let n0 = arr[1]
                .as_f64()
                .filter(|x| *x >= 1.0 && x.fract() == 0.0 && *x < 1e6)
                .ok_or_else(|| err("'number' must be a positive integer".into()))?;
            let n = if n0 > 1.0 {
                (round_half_even(n0 * gd).max(1.0)) as usize
            } else {
                n0 as usize
            };
            let module = arr[2]
                .as_str()
                .ok_or_else(|| err("'module' must be a string".into()))?;
            let module = module.strip_prefix("models.common.").unwrap_or(module);
            let args: Vec<Arg> = match &arr[3] {
                Value::Array(a) => a.iter().map(|x| to_arg(x, nc, &anchors)).collect(),
                _ => return Err(err("'args' must be a list".into())),
            };
            let arg = |j: usize| args.get(j);
            let single_from = || -> std::result::Result<Option<usize>, String> {
                if from.len() != 1 {
                    return Err(err(format!("{module} takes one input, got {}", from.len())));
                }
                Ok(from[0])
            };
            let width = |j: usize| -> std::result::Result<usize, String> {
                let c = arg(j)
                    .ok_or_else(|| err("missing output channels".into()))?
                    .uint("output channels")
                    .map_err(err)?;
                Ok(if c != no {
                    make_divisible(c as f64 * gw, 8)
                } else {
                    c
                })
            };
            let opt_uint =
                |j: usize, default: usize, what: &str| -> std::result::Result<usize, String> {
                    match arg(j) {
                        None | Some(Arg::None) => Ok(default),
                        Some(a) => a.uint(what).map_err(err),
                    }
                };
            let check_groups = |j: usize| -> std::result::Result<(), String> {
                let g = opt_uint(j, 1, "groups")?;
                if g != 1 {
                    return Err(err(format!("grouped convolution (g={g}) is not supported")));
                }
                Ok(())
            };
            let (kind, c2) = match module {
                "Conv" | "Focus" => {
                    let f = single_from()?;
                    let c1 = ch_of(&f);
                    let c2 = width(0)?;
                    let k = opt_uint(1, 1, "kernel size")?;
                    let s = opt_uint(2, 1, "stride")?;
                    let p = opt_uint(3, k / 2, "padding")?;
                    check_groups(4)?;
                    // v6.x: Conv(c1, c2, k, s, p, g, act); v7.0 adds a dilation before act.
                    // Focus(c1, c2, k, s, p, g, act).
                    let act_idx = if module == "Conv" && !matches!(arg(5), Some(Arg::Bool(_))) {
                        let d = opt_uint(5, 1, "dilation")?;
                        if d != 1 {
                            return Err(err(format!(
                                "dilated convolution (d={d}) is not supported"
                            )));
                        }
                        6
                    } else {
                        5
                    };
                    let act = match arg(act_idx) {
                        None => true,
                        Some(a @ (Arg::Bool(_) | Arg::None | Arg::Num(_))) => a.truthy(),
                        Some(other) => {
                            return Err(err(format!(
                                "per-layer activation {other:?} is not supported"
                            )));
                        }
                    };
                    if k == 0 || s == 0 {
                        return Err(err("kernel size and stride must be positive".into()));
                    }
                    let conv = ConvSpec {
                        c1,
                        c2,
                        k,
                        s,
                        p,
                        act,
                    };
                    if module == "Focus" {
                        if n != 1 {
                            return Err(err("repeated Focus is not supported".into()));
                        }
                        (LayerKind::Focus { conv }, c2)
                    } else {
                        if n > 1 && c1 != c2 {
                            return Err(err(format!(
                                "a repeated Conv (n={n}) needs c1 == c2, got {c1} -> {c2}"
                            )));
                        }
                        (LayerKind::Conv { conv, n }, c2)
                    }
                }
                "C3" | "Bottleneck" | "C3Ghost" | "C3TR" | "BottleneckCSP" => {
                    let f = single_from()?;
                    let c1 = ch_of(&f);
                    let c2 = width(0)?;
                    let shortcut = arg(1).map(Arg::truthy).unwrap_or(true);
                    check_groups(2)?;
                    let e = match arg(3) {
                        None => 0.5,
                        Some(Arg::Num(x)) if *x > 0.0 => *x,
                        Some(o) => return Err(err(format!("bad expansion e = {o:?}"))),
                    };
                    let c_ = (c2 as f64 * e) as usize;
                    if c_ == 0 {
                        return Err(err("hidden width int(c2 * e) is 0".into()));
                    }
                    // Ghost bottlenecks halve c_ twice; the transformer has 4 heads.
                    if matches!(module, "C3Ghost" | "C3TR") && !c_.is_multiple_of(4) {
                        return Err(err(format!(
                            "{module} hidden width int(c2 * e) = {c_} must be a multiple of 4"
                        )));
                    }
                    if module == "BottleneckCSP" {
                        (
                            LayerKind::BottleneckCsp {
                                c1,
                                c2,
                                n,
                                shortcut,
                                c_,
                            },
                            c2,
                        )
                    } else if module == "C3Ghost" {
                        (LayerKind::C3Ghost { c1, c2, n, c_ }, c2)
                    } else if module == "C3TR" {
                        (LayerKind::C3Tr { c1, c2, n, c_ }, c2)
                    } else if module == "C3" {
                        (
                            LayerKind::C3 {
                                c1,
                                c2,
                                n,
                                shortcut,
                                c_,
                            },
                            c2,
                        )
                    } else {
                        if n > 1 && c1 != c2 {
                            return Err(err("a repeated Bottleneck needs c1 == c2".into()));
                        }
                        (
                            LayerKind::Bottleneck {
                                c1,
                                c2,
                                shortcut,
                                c_,
                                n,
                            },
                            c2,
                        )
                    }
                }
                "GhostConv" | "DWConv" => {
                    let f = single_from()?;
                    let c1 = ch_of(&f);
                    let c2 = width(0)?;
                    let k = opt_uint(1, 1, "kernel size")?;
                    let s = opt_uint(2, 1, "stride")?;
                    if k == 0 || s == 0 {
                        return Err(err("kernel size and stride must be positive".into()));
                    }
                    // GhostConv(c1, c2, k, s, g, act); DWConv(c1, c2, k, s, d, act).
                    if module == "GhostConv" {
                        check_groups(3)?;
                    } else {
                        let d = opt_uint(3, 1, "dilation")?;
                        if d != 1 {
                            return Err(err(format!(
                                "dilated convolution (d={d}) is not supported"
                            )));
                        }
                        if c1 != c2 {
                            return Err(err(format!(
                                "DWConv {c1} -> {c2} is a grouped convolution (g={}), which is not supported (only c1 == c2, depthwise)",
                                gcd(c1, c2)
                            )));
                        }
                    }
                    let act = match arg(4) {
                        None => true,
                        Some(a @ (Arg::Bool(_) | Arg::None | Arg::Num(_))) => a.truthy(),
                        Some(other) => {
                            return Err(err(format!(
                                "per-layer activation {other:?} is not supported"
                            )));
                        }
                    };
                    let conv = ConvSpec {
                        c1,
                        c2,
                        k,
                        s,
                        p: k / 2,
                        act,
                    };
                    if module == "GhostConv" {
                        let out = 2 * (c2 / 2);
                        if out == 0 || (n > 1 && c1 != out) {
                            return Err(err(format!(
                                "GhostConv {c1} -> {c2} (x{n}) does not chain: its output has {out} channels"
                            )));
                        }
                        (LayerKind::GhostConv { conv, n }, out)
                    } else {
                        (LayerKind::DwConv { conv, n }, c2)
                    }
                }
                "GhostBottleneck" => {
                    let f = single_from()?;
                    let c1 = ch_of(&f);
                    let c2 = width(0)?;
                    let k = opt_uint(1, 3, "kernel size")?;
                    let s = opt_uint(2, 1, "stride")?;
                    if k == 0 || !(s == 1 || s == 2) {
                        return Err(err(format!(
                            "GhostBottleneck kernel {k} / stride {s}: the stride must be 1 or 2"
                        )));
                    }
                    if (s == 1 || n > 1) && c1 != c2 || !c2.is_multiple_of(4) {
                        return Err(err(format!(
                            "GhostBottleneck {c1} -> {c2} (stride {s}, x{n}): the residual needs c1 == c2 and c2 a multiple of 4"
                        )));
                    }
                    (LayerKind::GhostBottleneck { c1, c2, k, s, n }, c2)
                }
                "SPPF" | "SPP" => {
                    let f = single_from()?;
                    let c1 = ch_of(&f);
                    let c2 = width(0)?;
                    if n != 1 {
                        return Err(err(format!("repeated {module} is not supported")));
                    }
                    if module == "SPPF" {
                        let k = opt_uint(1, 5, "pool size")?;
                        if k % 2 == 0 {
                            return Err(err(format!("SPPF pool size {k} must be odd")));
                        }
                        (LayerKind::Sppf { c1, c2, k }, c2)
                    } else {
                        let ks = match arg(1) {
                            None => vec![5, 9, 13],
                            Some(Arg::List(l)) => l
                                .iter()
                                .map(|a| a.uint("pool size").map_err(err))
                                .collect::<std::result::Result<Vec<_>, _>>()?,
                            Some(o) => return Err(err(format!("bad SPP pool sizes {o:?}"))),
                        };
                        if ks.is_empty() || ks.iter().any(|k| k % 2 == 0) {
                            return Err(err(format!("SPP pool sizes {ks:?} must be odd")));
                        }
                        (LayerKind::Spp { c1, c2, ks }, c2)
                    }
                }
                "nn.Upsample" | "Upsample" | "torch.nn.Upsample" => {
                    let f = single_from()?;
                    if !matches!(arg(0), None | Some(Arg::None)) {
                        return Err(err("nn.Upsample with a fixed size is not supported".into()));
                    }
                    let scale = match arg(1) {
                        Some(Arg::Num(x)) if *x >= 1.0 && x.fract() == 0.0 => *x as usize,
                        o => {
                            return Err(err(format!(
                                "nn.Upsample scale {o:?} is not a positive integer"
                            )));
                        }
                    };
                    match arg(2) {
                        None => {}
                        Some(Arg::Str(m)) if m == "nearest" => {}
                        Some(o) => {
                            return Err(err(format!(
                                "nn.Upsample mode {o:?} is not supported (nearest only)"
                            )));
                        }
                    }
                    if scale != 2 {
                        return Err(err(format!(
                            "nn.Upsample scale {scale} is not supported (2 only)"
                        )));
                    }
                    (LayerKind::Upsample { scale }, ch_of(&f))
                }
                "nn.MaxPool2d" | "MaxPool2d" | "torch.nn.MaxPool2d" => {
                    let f = single_from()?;
                    let k = arg(0)
                        .ok_or_else(|| err("nn.MaxPool2d without a kernel size".into()))?
                        .uint("pool size")
                        .map_err(err)?;
                    let st = opt_uint(1, k, "pool stride")?;
                    let pd = opt_uint(2, 0, "pool padding")?;
                    if k == 0 || st == 0 || 2 * pd > k {
                        return Err(err(format!(
                            "nn.MaxPool2d({k}, {st}, {pd}): kernel and stride must be positive and padding at most half the kernel"
                        )));
                    }
                    if opt_uint(3, 1, "pool dilation")? != 1 || arg(5).is_some_and(Arg::truthy) {
                        return Err(err(
                            "nn.MaxPool2d with dilation or ceil_mode is not supported".into(),
                        ));
                    }
                    (LayerKind::MaxPool { k, s: st, p: pd }, ch_of(&f))
                }
                "nn.ZeroPad2d" | "ZeroPad2d" | "torch.nn.ZeroPad2d" => {
                    let f = single_from()?;
                    let v = |a: &Arg| a.uint("padding").map_err(err);
                    let pad = match arg(0) {
                        Some(Arg::List(l)) if l.len() == 4 => {
                            [v(&l[0])?, v(&l[1])?, v(&l[2])?, v(&l[3])?]
                        }
                        Some(a @ Arg::Num(_)) => [v(a)?; 4],
                        o => {
                            return Err(err(format!(
                                "nn.ZeroPad2d padding {o:?} is not an integer or (left, right, top, bottom)"
                            )));
                        }
                    };
                    if pad.iter().any(|&q| q > 4096) {
                        return Err(err(format!("nn.ZeroPad2d padding {pad:?} is too large")));
                    }
                    (LayerKind::ZeroPad { pad }, ch_of(&f))
                }
                "Concat" => {
                    match arg(0) {
                        None | Some(Arg::Num(1.0)) => {}
                        Some(o) => {
                            return Err(err(format!(
                                "Concat along dimension {o:?} is not supported (1 only)"
                            )));
                        }
                    }
                    (LayerKind::Concat, from.iter().map(ch_of).sum())
                }
                "Detect" => {
                    if i + 1 != entries.len() {
                        return Err(err("Detect must be the last layer".into()));
                    }
                    let dnc = arg(0)
                        .ok_or_else(|| err("Detect without nc".into()))?
                        .uint("Detect nc")
                        .map_err(err)?;
                    if dnc != nc {
                        return Err(err(format!(
                            "Detect nc {dnc} differs from the model's nc {nc}"
                        )));
                    }
                    let nl = from.len();
                    let dna = match arg(1) {
                        Some(Arg::List(l)) => {
                            if l.len() != nl {
                                return Err(err(format!(
                                    "{} anchor levels for {nl} inputs",
                                    l.len()
                                )));
                            }
                            match &l[0] {
                                Arg::List(a) => a.len() / 2,
                                _ => return Err(err("bad Detect anchors".into())),
                            }
                        }
                        Some(Arg::Num(x)) => *x as usize,
                        _ => return Err(err("Detect without anchors".into())),
                    };
                    if dna != na || from.iter().any(|f| f.is_none()) {
                        return Err(err("Detect anchors/inputs do not fit the yaml".into()));
                    }
                    let chs = from.iter().map(ch_of).collect();
                    (LayerKind::Detect { nc, na, chs }, no)
                }
                other => {
                    return Err(err(format!(
                        "module type '{other}' is not supported (supported: Conv, Focus, C3, Bottleneck, GhostConv, DWConv, GhostBottleneck, C3Ghost, C3TR, BottleneckCSP, SPPF, SPP, nn.MaxPool2d, nn.ZeroPad2d, nn.Upsample, Concat, Detect)"
                    )));
                }
            };
            ch.push(c2);
            layers.push(LayerSpec {
                index: i,
                from,
                kind,
                c2,
                module: module.rsplit('.').next().unwrap_or(module).to_string(),
            });
        }
        match layers.last() {
            Some(LayerSpec {
                kind: LayerKind::Detect { .. },
                ..
            }) => {}
            _ => return Err("the layer list does not end in a Detect head".into()),
        }
        Ok(ModelSpec {
            layers,
            nc,
            names: (0..nc).map(|i| format!("class{i}")).collect(),
            ch: ch_in,
            act,
            csp_act: ConvAct::Silu,
            strides: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_round_is_half_even() {
        assert_eq!(round_half_even(0.5), 0.0);
        assert_eq!(round_half_even(1.5), 2.0);
        assert_eq!(round_half_even(2.5), 2.0);
        assert_eq!(round_half_even(2.97), 3.0);
        assert_eq!(round_half_even(0.99), 1.0);
        assert_eq!(make_divisible(64.0 * 0.25, 8), 16);
        assert_eq!(make_divisible(1024.0 * 0.75, 8), 768);
    }

    fn v5s_yaml(gd: f64, gw: f64) -> Value {
        serde_json::json!({
            "nc": 80, "depth_multiple": gd, "width_multiple": gw,
            "anchors": [[10, 13, 16, 30, 33, 23], [30, 61, 62, 45, 59, 119], [116, 90, 156, 198, 373, 326]],
            "backbone": [[-1, 1, "Conv", [64, 6, 2, 2]], [-1, 1, "Conv", [128, 3, 2]], [-1, 3, "C3", [128]],
                [-1, 1, "Conv", [256, 3, 2]], [-1, 6, "C3", [256]], [-1, 1, "Conv", [512, 3, 2]], [-1, 9, "C3", [512]],
                [-1, 1, "Conv", [1024, 3, 2]], [-1, 3, "C3", [1024]], [-1, 1, "SPPF", [1024, 5]]],
            "head": [[-1, 1, "Conv", [512, 1, 1]], [-1, 1, "nn.Upsample", ["None", 2, "nearest"]], [[-1, 6], 1, "Concat", [1]],
                [-1, 3, "C3", [512, false]], [-1, 1, "Conv", [256, 1, 1]], [-1, 1, "nn.Upsample", ["None", 2, "nearest"]],
                [[-1, 4], 1, "Concat", [1]], [-1, 3, "C3", [256, false]], [-1, 1, "Conv", [256, 3, 2]], [[-1, 14], 1, "Concat", [1]],
                [-1, 3, "C3", [512, false]], [-1, 1, "Conv", [512, 3, 2]], [[-1, 10], 1, "Concat", [1]], [-1, 3, "C3", [1024, false]],
                [[17, 20, 23], 1, "Detect", ["nc", "anchors"]]],
            "ch": 3
        })
    }

    #[test]
    fn expands_yolov5n_like_parse_model() {
        let s = ModelSpec::parse(&v5s_yaml(0.33, 0.25)).unwrap();
        assert_eq!(s.layers.len(), 25);
        assert_eq!(s.layers[0].c2, 16);
        match &s.layers[6].kind {
            LayerKind::C3 {
                c1,
                c2,
                n,
                shortcut,
                c_,
            } => {
                assert_eq!((*c1, *c2, *n, *shortcut, *c_), (128, 128, 3, true, 64));
            }
            k => panic!("{k:?}"),
        }
        match &s.layers[13].kind {
            LayerKind::C3 { n, shortcut, .. } => assert_eq!((*n, *shortcut), (1, false)),
            k => panic!("{k:?}"),
        }
        assert_eq!(s.layers[12].from, vec![Some(11), Some(6)]);
        match &s.layers[24].kind {
            LayerKind::Detect { nc, na, chs } => {
                assert_eq!((*nc, *na), (80, 3));
                assert_eq!(chs, &vec![64, 128, 256]);
            }
            k => panic!("{k:?}"),
        }
        assert_eq!(s.layers[24].c2, 255);
    }

    #[test]
    fn refuses_unknown_modules_by_name() {
        let mut y = v5s_yaml(0.33, 0.5);
        // YOLOR's and YOLOv7's modules are not built here.
        y["backbone"][2][2] = Value::String("RepConv".into());
        let e = ModelSpec::parse(&y).unwrap_err();
        assert!(e.contains("RepConv") && e.contains("layer 2"), "{e}");
    }
}
