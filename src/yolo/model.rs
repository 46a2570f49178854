//! The YOLOv5 network built from the layer list in the weights' metadata ([`ModelSpec`]).
//!
//! The layers are lowered once to a flat list of ops on values (conv, max pool, upsample,
//! copy; for the `models/hub/` and v3 architectures also depthwise conv, zero padding, add and
//! C3TR's transformer); a `Concat` is not an op: each of its inputs is written by its
//! producer straight into its channel slice of the concat buffer. For each input size a
//! memory plan assigns buffers to a few reusable slots by liveness (a buffer's slot is free
//! again after its last reader), so peak memory is the weights plus the live activations,
//! and after the first run of a size nothing is allocated. The Detect head decodes (sigmoid, v6+ `xy = (2s + grid -
//! 0.5) * stride`, `wh = (2s)^2 * anchor`) in parallel straight into the output rows.

use super::layers::{PConv, max_pool, max_pool_s1, upsample2x, zero_pad};
use super::spec::{ConvAct, ConvSpec, LayerKind, ModelSpec, repeat_prefix};
use super::transformer::TransformerBlock;
use crate::nn::conv::depthwise_nchw::{DwGeom, depthwise_conv};
use crate::nn::kernels::Act;
use crate::nn::{Tensor, Weights};
use crate::{Error, Result};
use rayon::prelude::*;
use std::collections::BTreeMap;

type Vid = usize;

#[derive(Clone, Debug)]
enum Op {
    Conv {
        conv: usize,
        src: Vid,
        dst: Vid,
        res: Option<Vid>,
        act: Act,
        /// The residual is added after the activation (YOLOv5's Bottleneck), else before
        /// it (an upsampled partial product, see [`YoloModel::fold_upsamples`]).
        res_after_act: bool,
    },
    /// Conv `first` on `src` into `mid`, then conv `second` on `mid` into `dst`, with
    /// `mid` never materialised: `second`'s direct convolution makes `first`'s output rows
    /// band by band in each task's L2 ([`YoloModel::chain_convs`]).
    Chain {
        first: usize,
        second: usize,
        src: Vid,
        mid: Vid,
        dst: Vid,
        act_first: Act,
        act: Act,
    },
    Pool {
        src: Vid,
        dst: Vid,
        k: usize,
    },
    Up {
        src: Vid,
        dst: Vid,
    },
    /// `nn.MaxPool2d(k, s, p)`: `-inf` padding, floor rounding.
    MaxPool {
        src: Vid,
        dst: Vid,
        k: usize,
        s: usize,
        p: usize,
    },
    /// A depthwise conv (`YoloModel::dws[dw]`) with its activation.
    DwConv {
        dw: usize,
        src: Vid,
        dst: Vid,
        act: Act,
    },
    /// A C3TR's transformer (`YoloModel::trs[tr]`).
    Transformer {
        tr: usize,
        src: Vid,
        dst: Vid,
    },
    /// `dst = src + other` (a GhostBottleneck's residual).
    Add {
        src: Vid,
        other: Vid,
        dst: Vid,
    },
    /// `nn.ZeroPad2d`: `pad` = (left, right, top, bottom).
    Pad {
        src: Vid,
        dst: Vid,
        pad: [usize; 4],
    },
    Copy {
        src: Vid,
        dst: Vid,
    },
}

impl Op {
    fn reads(&self) -> impl Iterator<Item = Vid> {
        let (src, res) = match self {
            Op::Conv { src, res, .. } => (*src, *res),
            Op::Add { src, other, .. } => (*src, Some(*other)),
            Op::DwConv { src, .. } | Op::Transformer { src, .. } => (*src, None),
            Op::Chain { src, .. }
            | Op::Pool { src, .. }
            | Op::Up { src, .. }
            | Op::MaxPool { src, .. }
            | Op::Pad { src, .. }
            | Op::Copy { src, .. } => (*src, None),
        };
        std::iter::once(src).chain(res)
    }
    fn src(&self) -> Vid {
        match self {
            Op::Conv { src, .. }
            | Op::DwConv { src, .. }
            | Op::Transformer { src, .. }
            | Op::Add { src, .. }
            | Op::Chain { src, .. }
            | Op::Pool { src, .. }
            | Op::Up { src, .. }
            | Op::MaxPool { src, .. }
            | Op::Pad { src, .. }
            | Op::Copy { src, .. } => *src,
        }
    }
    fn writes(&self) -> Vid {
        match self {
            Op::Conv { dst, .. }
            | Op::DwConv { dst, .. }
            | Op::Transformer { dst, .. }
            | Op::Add { dst, .. }
            | Op::Chain { dst, .. }
            | Op::Pool { dst, .. }
            | Op::Up { dst, .. }
            | Op::MaxPool { dst, .. }
            | Op::Pad { dst, .. }
            | Op::Copy { dst, .. } => *dst,
        }
    }
}

/// How a value is produced, for shape inference.
#[derive(Clone, Debug)]
enum Def {
    Input,
    Op,
    /// A concat of these values along channels (its parts live inside its buffer).
    Concat(Vec<Vid>),
    /// A range of channels of another value's buffer (`Value::alias` says which), with the
    /// spatial size of value `.0`.
    View(Vid),
}

#[derive(Clone, Debug)]
struct Value {
    c: usize,
    def: Def,
    /// Placed inside concat `.0` at channel offset `.1`.
    alias: Option<(Vid, usize)>,
}

struct DetectHead {
    inputs: Vec<Vid>,
    /// Input channels per level.
    chs: Vec<usize>,
    /// Per level and anchor, the 1x1 conv's weights for that anchor's `no` outputs,
    /// transposed and packed as a B operand (`[c][no]`): the head computes
    /// `out[cell][k] = sigmoid(X^T W^T + b)` straight in ultralytics' `[anchor][cell][no]`
    /// output layout, with no transpose pass.
    heads: Vec<Vec<crate::nn::kernels::PackedB>>,
    /// Per level, the conv's bias `[na * no]`.
    bias: Vec<Vec<f32>>,
    /// Per level, the objectness rows of the conv (`[na][c]`, row `a` the weights of output
    /// `a * no + 4`) packed as an A operand: [`YoloModel::forward_candidates`] computes
    /// every cell's objectness logits with them, in place on the NCHW map.
    obj: Vec<crate::nn::kernels::PackedA>,
    /// Per level and anchor, the objectness bias and the largest `|w|` of its weights (the
    /// rounding bound of the candidate test).
    obj_bias: Vec<Vec<f32>>,
    obj_wmax: Vec<Vec<f32>>,
    na: usize,
    no: usize,
    /// Anchors in grid units `[nl][na][2]` as stored in the checkpoint.
    anchors: Vec<Vec<[f32; 2]>>,
}

/// Memory plan for one input size.
struct Plan {
    h: usize,
    w: usize,
    /// (c, h, w) per value.
    shapes: Vec<(usize, usize, usize)>,
    /// Per value: (slot, float offset); the input value has no slot.
    loc: Vec<Option<(usize, usize)>>,
    slot_len: Vec<usize>,
    rows: usize,
    strides: Vec<usize>,
    /// Where the decoded output `[rows, no]` goes: arena space that is dead once the last
    /// op has run (only the Detect outputs, which the decode reads, are live then).
    out_loc: (usize, usize),
}

/// A YOLOv5 network (any depth/width multiple and class count).
pub struct YoloModel {
    spec: ModelSpec,
    convs: Vec<PConv>,
    dws: Vec<DwLayer>,
    trs: Vec<TransformerBlock>,
    values: Vec<Value>,
    ops: Vec<Op>,
    detect: DetectHead,
    plan: Option<Plan>,
    slots: Vec<Vec<f32>>,
    slot_ptrs: Vec<SlotPtr>,
    scratch: Vec<f32>,
    /// Its gather tables (cells, channel offsets), reused between passes.
    head_offs: (Vec<usize>, Vec<usize>),
    /// Convs that run the low-resolution part of a product over an upsampled value
    /// ([`YoloModel::fold_upsamples`]); [`YoloModel::flops`] counts them at full size.
    folded: Vec<usize>,
    /// Each layer's output value (`model.{i}`, in layer order; Detect's is the input).
    layer_outs: Vec<Vid>,
}

/// One layer's output during a forward pass ([`YoloModel::forward_layers`]).
pub struct LayerOutput<'a> {
    /// The layer's index (`model.{index}`).
    pub index: usize,
    /// Its module's class name, as ultralytics' `m.type` ends (`Conv`, `C3`, ...).
    pub module: &'a str,
    /// `[c, h, w]`.
    pub shape: [usize; 3],
    /// The output, NCHW of batch 1: `c * h * w` values.
    pub data: &'a [f32],
}

/// A visitor of layer outputs.
pub type LayerVisit<'v> = &'v mut (dyn FnMut(LayerOutput<'_>) -> Result<()> + Send);

/// Base pointer and length of one activation slot, valid during one forward pass.
#[derive(Clone, Copy)]
struct SlotPtr(*mut f32, usize);
// SAFETY: only dereferenced inside `forward`, which holds `&mut self` (exclusive access to
// the slots they point into).
unsafe impl Send for SlotPtr {}
unsafe impl Sync for SlotPtr {}

fn to_act(a: ConvAct) -> Act {
    match a {
        ConvAct::Silu => Act::Silu,
        ConvAct::Relu => Act::Relu,
        ConvAct::LeakyRelu(s) => Act::LeakyRelu(s),
        ConvAct::Identity => Act::None,
        ConvAct::Hardswish => Act::Hardswish,
    }
}

fn werr(w: &Weights, msg: impl std::fmt::Display) -> Error {
    Error::Weights {
        file: w.label().to_string(),
        msg: msg.to_string(),
    }
}

/// The blocks of a C3's `m`.
#[derive(Clone, Copy)]
enum C3Block {
    Bottleneck {
        shortcut: bool,
    },
    Ghost,
    /// One `TransformerBlock(c_, c_, 4, n)` for all `n`.
    Transformer,
}

/// A depthwise conv layer, BatchNorm folded.
struct DwLayer {
    geom: DwGeom,
    /// `[c, k, k]`.
    weight: Vec<f32>,
    bias: Vec<f32>,
}

struct Builder<'a> {
    w: &'a Weights,
    act: Act,
    /// A BottleneckCSP's own activation ([`ModelSpec::csp_act`]).
    csp_act: Act,
    eps: f32,
    convs: Vec<PConv>,
    dws: Vec<DwLayer>,
    trs: Vec<TransformerBlock>,
    values: Vec<Value>,
    ops: Vec<Op>,
}

impl Builder<'_> {
    fn value(&mut self, c: usize, def: Def) -> Vid {
        self.values.push(Value {
            c,
            def,
            alias: None,
        });
        self.values.len() - 1
    }

    /// Load an ultralytics `Conv` at `prefix` (`conv.weight` + `bn.*`, or a fused `conv.bias`).
    fn load_conv(&mut self, prefix: &str, cs: &ConvSpec) -> Result<usize> {
        let c = self.load_conv_raw(prefix, cs.c1, cs.c2, cs.k, cs.s, cs.p)?;
        Ok(c)
    }

    fn read_conv_bn(
        &self,
        prefix: &str,
        c1: usize,
        c2: usize,
        k: usize,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let s = self.w.scope(prefix);
        let mut wt = s.get("conv.weight", &[c2, c1, k, k])?;
        let mut b = if s.contains("conv.bias") {
            s.get("conv.bias", &[c2])?
        } else {
            vec![0.0; c2]
        };
        if s.contains("bn.weight") {
            let g = s.get("bn.weight", &[c2])?;
            let be = s.get("bn.bias", &[c2])?;
            let m = s.get("bn.running_mean", &[c2])?;
            let v = s.get("bn.running_var", &[c2])?;
            let per = c1 * k * k;
            for o in 0..c2 {
                let d = v[o] + self.eps;
                if !(d > 0.0 && d.is_finite()) {
                    return Err(werr(
                        self.w,
                        format!(
                            "tensor '{prefix}.bn.running_var'[{o}] = {} is not a valid variance",
                            v[o]
                        ),
                    ));
                }
                let sc = g[o] / d.sqrt();
                for x in &mut wt[o * per..(o + 1) * per] {
                    *x *= sc;
                }
                b[o] = (b[o] - m[o]) * sc + be[o];
            }
        } else if !s.contains("conv.bias") {
            return Err(werr(
                self.w,
                format!("'{prefix}' has neither BatchNorm ('{prefix}.bn.weight') nor a conv bias"),
            ));
        }
        Ok((wt, b))
    }

    fn load_conv_raw(
        &mut self,
        prefix: &str,
        c1: usize,
        c2: usize,
        k: usize,
        s: usize,
        p: usize,
    ) -> Result<usize> {
        let (wt, b) = self.read_conv_bn(prefix, c1, c2, k)?;
        self.convs
            .push(PConv::new(wt, b, c1, c2, (k, k), (s, s), (p, p))?);
        Ok(self.convs.len() - 1)
    }

    /// Focus (space-to-depth, then a k x k stride s conv on 4*c1 channels) is the same as a
    /// 2k x 2k conv with stride 2s and padding 2p on the full-resolution input.
    fn load_focus(&mut self, prefix: &str, cs: &ConvSpec) -> Result<usize> {
        let (c1, c2, k) = (cs.c1, cs.c2, cs.k);
        let (wt, b) = self.read_conv_bn(prefix, 4 * c1, c2, k)?;
        let k2 = 2 * k;
        let mut w2 = vec![0f32; c2 * c1 * k2 * k2];
        // torch.cat order: x[::2, ::2], x[1::2, ::2], x[::2, 1::2], x[1::2, 1::2] -> g = dy + 2 dx.
        for o in 0..c2 {
            for g in 0..4 {
                let (dy, dx) = (g % 2, g / 2);
                for c in 0..c1 {
                    for ky in 0..k {
                        for kx in 0..k {
                            w2[((o * c1 + c) * k2 + 2 * ky + dy) * k2 + 2 * kx + dx] =
                                wt[((o * 4 * c1 + g * c1 + c) * k + ky) * k + kx];
                        }
                    }
                }
            }
        }
        self.convs.push(PConv::new(
            w2,
            b,
            c1,
            c2,
            (k2, k2),
            (2 * cs.s, 2 * cs.s),
            (2 * cs.p, 2 * cs.p),
        )?);
        Ok(self.convs.len() - 1)
    }

    fn conv_op(&mut self, conv: usize, src: Vid, res: Option<Vid>, act: Act) -> Vid {
        let dst = self.value(self.convs[conv].c2, Def::Op);
        self.ops.push(Op::Conv {
            conv,
            src,
            dst,
            res,
            act,
            res_after_act: true,
        });
        dst
    }

    fn bottleneck(
        &mut self,
        prefix: &str,
        x: Vid,
        c1: usize,
        c2: usize,
        c_: usize,
        shortcut: bool,
    ) -> Result<Vid> {
        let a = self.act;
        let cv1 = self.load_conv_raw(&format!("{prefix}.cv1"), c1, c_, 1, 1, 0)?;
        let cv2 = self.load_conv_raw(&format!("{prefix}.cv2"), c_, c2, 3, 1, 1)?;
        let t = self.conv_op(cv1, x, None, a);
        let add = shortcut && c1 == c2;
        Ok(self.conv_op(cv2, t, if add { Some(x) } else { None }, a))
    }

    /// A depthwise `k x k` stride `s` conv on `c` channels at `prefix` (`conv.weight`
    /// `[c, 1, k, k]` + `bn.*`), applied to `x`.
    fn dw_op(
        &mut self,
        prefix: &str,
        x: Vid,
        c: usize,
        k: usize,
        s: usize,
        act: Act,
    ) -> Result<Vid> {
        let (weight, bias) = self.read_conv_bn(prefix, 1, c, k)?;
        self.dws.push(DwLayer {
            geom: DwGeom { c, k, s, p: k / 2 },
            weight,
            bias,
        });
        let dst = self.value(c, Def::Op);
        self.ops.push(Op::DwConv {
            dw: self.dws.len() - 1,
            src: x,
            dst,
            act,
        });
        Ok(dst)
    }

    /// `GhostConv(c1, c2, k, s)` at `prefix`: `[y, dw5x5(y)]` with `y = cv1(x)`.
    #[allow(clippy::too_many_arguments)]
    fn ghost_conv(
        &mut self,
        prefix: &str,
        x: Vid,
        c1: usize,
        c2: usize,
        k: usize,
        s: usize,
        act: Act,
    ) -> Result<Vid> {
        let c_ = c2 / 2;
        let cv1 = self.load_conv_raw(&format!("{prefix}.cv1"), c1, c_, k, s, k / 2)?;
        let y = self.conv_op(cv1, x, None, act);
        let z = self.dw_op(&format!("{prefix}.cv2"), y, c_, 5, 1, act)?;
        Ok(self.concat(vec![y, z]))
    }

    /// `GhostBottleneck(c1, c2, k, s)` at `prefix`.
    fn ghost_bottleneck(
        &mut self,
        prefix: &str,
        x: Vid,
        c1: usize,
        c2: usize,
        k: usize,
        s: usize,
    ) -> Result<Vid> {
        let c_ = c2 / 2;
        let act = self.act;
        let mut y = self.ghost_conv(&format!("{prefix}.conv.0"), x, c1, c_, 1, 1, act)?;
        if s == 2 {
            y = self.dw_op(&format!("{prefix}.conv.1"), y, c_, k, 2, Act::None)?;
        }
        let y = self.ghost_conv(&format!("{prefix}.conv.2"), y, c_, c2, 1, 1, Act::None)?;
        let shortcut = if s == 2 {
            let t = self.dw_op(&format!("{prefix}.shortcut.0"), x, c1, k, 2, Act::None)?;
            let cv = self.load_conv_raw(&format!("{prefix}.shortcut.1"), c1, c2, 1, 1, 0)?;
            self.conv_op(cv, t, None, Act::None)
        } else {
            x
        };
        let dst = self.value(c2, Def::Op);
        self.ops.push(Op::Add {
            src: y,
            other: shortcut,
            dst,
        });
        Ok(dst)
    }

    /// v1-v3's `BottleneckCSP` at `p`: `cv4(act(bn(cat(cv3(m(cv1(x))), cv2(x)))))`. The
    /// BatchNorm on the concat is folded into the two plain convs that make its halves
    /// (`cv3` its first `c_` channels, `cv2` the rest), each with the block's activation.
    #[allow(clippy::too_many_arguments)]
    fn bottleneck_csp(
        &mut self,
        p: &str,
        x: Vid,
        c1: usize,
        c2: usize,
        c_: usize,
        n: usize,
        shortcut: bool,
    ) -> Result<Vid> {
        let (act, csp_act) = (self.act, self.csp_act);
        let cv1 = self.load_conv_raw(&format!("{p}.cv1"), c1, c_, 1, 1, 0)?;
        let mut t = self.conv_op(cv1, x, None, act);
        for j in 0..n {
            t = self.bottleneck(&format!("{p}.m.{j}"), t, c_, c_, c_, shortcut)?;
        }
        let s = self.w.scope(p);
        let g = s.get("bn.weight", &[2 * c_])?;
        let be = s.get("bn.bias", &[2 * c_])?;
        let m = s.get("bn.running_mean", &[2 * c_])?;
        let v = s.get("bn.running_var", &[2 * c_])?;
        let mut half = |name: &str, cin: usize, off: usize| -> Result<usize> {
            let mut wt = s.get(&format!("{name}.weight"), &[c_, cin, 1, 1])?;
            let mut b = vec![0f32; c_];
            for o in 0..c_ {
                let d = v[off + o] + self.eps;
                if !(d > 0.0 && d.is_finite()) {
                    return Err(werr(
                        self.w,
                        format!(
                            "tensor '{p}.bn.running_var'[{}] = {} is not a valid variance",
                            off + o,
                            v[off + o]
                        ),
                    ));
                }
                let sc = g[off + o] / d.sqrt();
                wt[o * cin..(o + 1) * cin].iter_mut().for_each(|x| *x *= sc);
                b[o] = be[off + o] - m[off + o] * sc;
            }
            self.convs
                .push(PConv::new(wt, b, cin, c_, (1, 1), (1, 1), (0, 0))?);
            Ok(self.convs.len() - 1)
        };
        let cv3 = half("cv3", c_, 0)?;
        let cv2 = half("cv2", c1, c_)?;
        let y1 = self.conv_op(cv3, t, None, csp_act);
        let y2 = self.conv_op(cv2, x, None, csp_act);
        let cat = self.concat(vec![y1, y2]);
        let cv4 = self.load_conv_raw(&format!("{p}.cv4"), 2 * c_, c2, 1, 1, 0)?;
        Ok(self.conv_op(cv4, cat, None, act))
    }

    /// Channels `off .. off + c` of `of` (whose buffer holds them) as a value of their own.
    fn view(&mut self, of: Vid, off: usize, c: usize) -> Vid {
        self.values.push(Value {
            c,
            def: Def::View(of),
            alias: Some((of, off)),
        });
        self.values.len() - 1
    }

    /// A C3 block: `cv3(cat(m(cv1(x)), cv2(x)))`. The two 1x1 convs on `x` run as one GEMM
    /// (their weights stacked: the input is read once, and the product has twice the rows),
    /// writing `[cv1(x), cv2(x)]` into a buffer that also takes the bottlenecks' output:
    /// `[cv1(x) | cv2(x) | m(..)]`. `cv3` then reads the last two thirds in place, its input
    /// channels permuted at load to that order. Same arithmetic as ultralytics' module.
    #[allow(clippy::too_many_arguments)]
    fn c3(
        &mut self,
        p: &str,
        x: Vid,
        c1: usize,
        c2: usize,
        c_: usize,
        n: usize,
        block: C3Block,
    ) -> Result<Vid> {
        let act = self.act;
        let mut w = Vec::with_capacity(2 * c_ * c1);
        let mut b = Vec::with_capacity(2 * c_);
        for cv in ["cv1", "cv2"] {
            let (wi, bi) = self.read_conv_bn(&format!("{p}.{cv}"), c1, c_, 1)?;
            w.extend_from_slice(&wi);
            b.extend_from_slice(&bi);
        }
        self.convs
            .push(PConv::new(w, b, c1, 2 * c_, (1, 1), (1, 1), (0, 0))?);
        let both = self.conv_op(self.convs.len() - 1, x, None, act);
        if n == 0 {
            // No bottlenecks (the spec parser requires n >= 1; kept total): the concat is
            // `[cv1(x), cv2(x)]`, which `both` already is.
            let cv3 = self.load_conv_raw(&format!("{p}.cv3"), 2 * c_, c2, 1, 1, 0)?;
            return Ok(self.conv_op(cv3, both, None, act));
        }
        // The last bottleneck's output is an op value, which the concat places in its
        // slice in place (no copy).
        let mut y = self.view(both, 0, c_);
        if let C3Block::Transformer = block {
            let tr = TransformerBlock::load(&self.w.scope(&format!("{p}.m")), c_, 4, n)?;
            self.trs.push(tr);
            let dst = self.value(c_, Def::Op);
            self.ops.push(Op::Transformer {
                tr: self.trs.len() - 1,
                src: y,
                dst,
            });
            y = dst;
        }
        for j in 0..n {
            let q = format!("{p}.m.{j}");
            y = match block {
                C3Block::Bottleneck { shortcut } => self.bottleneck(&q, y, c_, c_, c_, shortcut)?,
                C3Block::Ghost => self.ghost_bottleneck(&q, y, c_, c_, 3, 1)?,
                C3Block::Transformer => break,
            };
        }
        let (mut w3, b3) = self.read_conv_bn(&format!("{p}.cv3"), 2 * c_, c2, 1)?;
        // cv3's input channels: ultralytics' [m(..), cv2(x)] -> ours [cv2(x), m(..)].
        for row in w3.chunks_exact_mut(2 * c_) {
            row.rotate_left(c_);
        }
        self.convs
            .push(PConv::new(w3, b3, 2 * c_, c2, (1, 1), (1, 1), (0, 0))?);
        let cv3 = self.convs.len() - 1;
        let all = self.concat(vec![both, y]);
        let tail = self.view(all, c_, 2 * c_);
        Ok(self.conv_op(cv3, tail, None, act))
    }

    fn concat(&mut self, parts: Vec<Vid>) -> Vid {
        let c = parts.iter().map(|&p| self.values[p].c).sum();
        self.value(c, Def::Concat(parts))
    }
}

impl YoloModel {
    /// Build from converted weights (`tools/export_weights.py yolov5`).
    pub fn from_weights(w: &Weights) -> Result<YoloModel> {
        Self::build(w, true)
    }

    /// As [`YoloModel::from_weights`] without the graph rewrites (upsampled parts folded to
    /// low resolution, convs chained): every op runs as the network is written and every
    /// layer's output is materialised ([`YoloModel::forward_layers`]; and tests of the
    /// rewrites). Slower by what the rewrites save.
    pub fn from_weights_as_written(w: &Weights) -> Result<YoloModel> {
        Self::build(w, false)
    }

    /// How many products over an upsampled value run at the low resolution.
    pub fn folded_upsamples(&self) -> usize {
        self.folded.len()
    }

    fn build(w: &Weights, rewrite: bool) -> Result<YoloModel> {
        let spec = ModelSpec::from_metadata(w.label(), w.metadata())?;
        let eps = match w.metadata().get("bn_eps") {
            Some(s) => s
                .trim()
                .parse::<f32>()
                .ok()
                .filter(|e| *e >= 0.0)
                .ok_or_else(|| werr(w, format!("metadata bn_eps = {s:?} is not a number")))?,
            None => 1e-3,
        };
        let mut b = Builder {
            w,
            act: to_act(spec.act),
            csp_act: to_act(spec.csp_act),
            eps,
            convs: Vec::new(),
            dws: Vec::new(),
            trs: Vec::new(),
            values: Vec::new(),
            ops: Vec::new(),
        };
        let input = b.value(spec.ch, Def::Input);
        let mut outs: Vec<Vid> = Vec::with_capacity(spec.layers.len());
        let mut detect = None;
        let act = b.act;
        for l in &spec.layers {
            let i = l.index;
            let src_of = |f: &Option<usize>| match f {
                None => input,
                Some(j) => outs[*j],
            };
            let x = src_of(&l.from[0]);
            let p = format!("model.{i}");
            let out = match &l.kind {
                LayerKind::Conv { conv, n } => {
                    let a = if conv.act { act } else { Act::None };
                    if *n == 1 {
                        let c = b.load_conv(&p, conv)?;
                        b.conv_op(c, x, None, a)
                    } else {
                        let mut y = x;
                        for j in 0..*n {
                            let c = b.load_conv(&format!("{p}.{j}"), conv)?;
                            y = b.conv_op(c, y, None, a);
                        }
                        y
                    }
                }
                LayerKind::Focus { conv } => {
                    let a = if conv.act { act } else { Act::None };
                    let c = b.load_focus(&format!("{p}.conv"), conv)?;
                    b.conv_op(c, x, None, a)
                }
                LayerKind::C3 {
                    c1,
                    c2,
                    n,
                    shortcut,
                    c_,
                } => b.c3(
                    &p,
                    x,
                    *c1,
                    *c2,
                    *c_,
                    *n,
                    C3Block::Bottleneck {
                        shortcut: *shortcut,
                    },
                )?,
                LayerKind::BottleneckCsp {
                    c1,
                    c2,
                    n,
                    shortcut,
                    c_,
                } => b.bottleneck_csp(&p, x, *c1, *c2, *c_, *n, *shortcut)?,
                LayerKind::C3Ghost { c1, c2, n, c_ } => {
                    b.c3(&p, x, *c1, *c2, *c_, *n, C3Block::Ghost)?
                }
                LayerKind::C3Tr { c1, c2, n, c_ } => {
                    b.c3(&p, x, *c1, *c2, *c_, *n, C3Block::Transformer)?
                }
                LayerKind::GhostConv { conv, n } => {
                    let a = if conv.act { act } else { Act::None };
                    let mut y = x;
                    for j in 0..*n {
                        let q = repeat_prefix(&p, *n, j);
                        y = b.ghost_conv(&q, y, conv.c1, conv.c2, conv.k, conv.s, a)?;
                    }
                    y
                }
                LayerKind::DwConv { conv, n } => {
                    let a = if conv.act { act } else { Act::None };
                    let mut y = x;
                    for j in 0..*n {
                        let q = repeat_prefix(&p, *n, j);
                        y = b.dw_op(&q, y, conv.c2, conv.k, conv.s, a)?;
                    }
                    y
                }
                LayerKind::GhostBottleneck { c1, c2, k, s, n } => {
                    let mut y = x;
                    for j in 0..*n {
                        let q = repeat_prefix(&p, *n, j);
                        let cin = if j == 0 { *c1 } else { *c2 };
                        y = b.ghost_bottleneck(&q, y, cin, *c2, *k, *s)?;
                    }
                    y
                }
                LayerKind::Bottleneck {
                    c1,
                    c2,
                    shortcut,
                    c_,
                    n,
                } => {
                    if *n == 1 {
                        b.bottleneck(&p, x, *c1, *c2, *c_, *shortcut)?
                    } else {
                        let mut y = x;
                        for j in 0..*n {
                            y = b.bottleneck(&format!("{p}.{j}"), y, *c1, *c2, *c_, *shortcut)?;
                        }
                        y
                    }
                }
                LayerKind::Sppf { c1, c2, k } => {
                    let c_ = c1 / 2;
                    let cv1 = b.load_conv_raw(&format!("{p}.cv1"), *c1, c_, 1, 1, 0)?;
                    let cv2 = b.load_conv_raw(&format!("{p}.cv2"), 4 * c_, *c2, 1, 1, 0)?;
                    let y0 = b.conv_op(cv1, x, None, act);
                    let mut parts = vec![y0];
                    for _ in 0..3 {
                        let src = *parts.last().unwrap_or(&y0);
                        let dst = b.value(c_, Def::Op);
                        b.ops.push(Op::Pool { src, dst, k: *k });
                        parts.push(dst);
                    }
                    let cat = b.concat(parts);
                    b.conv_op(cv2, cat, None, act)
                }
                LayerKind::Spp { c1, c2, ks } => {
                    let c_ = c1 / 2;
                    let cv1 = b.load_conv_raw(&format!("{p}.cv1"), *c1, c_, 1, 1, 0)?;
                    let cv2 =
                        b.load_conv_raw(&format!("{p}.cv2"), c_ * (ks.len() + 1), *c2, 1, 1, 0)?;
                    let y0 = b.conv_op(cv1, x, None, act);
                    let mut parts = vec![y0];
                    for &k in ks {
                        let dst = b.value(c_, Def::Op);
                        b.ops.push(Op::Pool { src: y0, dst, k });
                        parts.push(dst);
                    }
                    let cat = b.concat(parts);
                    b.conv_op(cv2, cat, None, act)
                }
                LayerKind::Upsample { .. } => {
                    let dst = b.value(b.values[x].c, Def::Op);
                    b.ops.push(Op::Up { src: x, dst });
                    dst
                }
                LayerKind::Concat => {
                    let parts = l.from.iter().map(src_of).collect();
                    b.concat(parts)
                }
                LayerKind::MaxPool { k, s, p } => {
                    let dst = b.value(b.values[x].c, Def::Op);
                    b.ops.push(Op::MaxPool {
                        src: x,
                        dst,
                        k: *k,
                        s: *s,
                        p: *p,
                    });
                    dst
                }
                LayerKind::ZeroPad { pad } => {
                    let dst = b.value(b.values[x].c, Def::Op);
                    b.ops.push(Op::Pad {
                        src: x,
                        dst,
                        pad: *pad,
                    });
                    dst
                }
                LayerKind::Detect { nc, na, chs } => {
                    let no = nc + 5;
                    let nl = chs.len();
                    let s = w.scope(&p);
                    let anchors = s.get("anchors", &[nl, *na, 2])?;
                    let mut inputs = Vec::new();
                    let (mut heads, mut biases, mut chans) = (Vec::new(), Vec::new(), Vec::new());
                    let (mut obj, mut obj_bias, mut obj_wmax) =
                        (Vec::new(), Vec::new(), Vec::new());
                    for (lvl, (&c, f)) in chs.iter().zip(&l.from).enumerate() {
                        let ls = s.scope(&format!("m.{lvl}"));
                        if let Some((_, shape)) = ls.info("weight")
                            && shape.len() == 4
                            && shape[0] != na * no
                            && shape[0] % na == 0
                        {
                            return Err(werr(
                                w,
                                format!(
                                    "Detect conv '{p}.m.{lvl}.weight' has {} outputs = {na} anchors x {} (nc = {}), but the metadata says nc = {nc}",
                                    shape[0],
                                    shape[0] / na,
                                    (shape[0] / na).saturating_sub(5)
                                ),
                            ));
                        }
                        let wt = ls.get("weight", &[na * no, c, 1, 1])?;
                        let bias = ls.get("bias", &[na * no])?;
                        heads.push(
                            (0..*na)
                                .map(|a| {
                                    crate::nn::kernels::PackedB::from_transposed(
                                        no,
                                        c,
                                        &wt[a * no * c..(a + 1) * no * c],
                                        c,
                                    )
                                })
                                .collect(),
                        );
                        let ow: Vec<f32> = (0..*na)
                            .flat_map(|a| &wt[(a * no + 4) * c..(a * no + 5) * c])
                            .copied()
                            .collect();
                        obj.push(crate::nn::kernels::PackedA::new(*na, c, &ow, c));
                        obj_wmax.push(
                            (0..*na)
                                .map(|a| {
                                    let r = &ow[a * c..(a + 1) * c];
                                    r.iter().fold(0.0f32, |m, v| m.max(v.abs()))
                                })
                                .collect(),
                        );
                        obj_bias.push((0..*na).map(|a| bias[a * no + 4]).collect());
                        biases.push(bias);
                        chans.push(c);
                        inputs.push(src_of(f));
                    }
                    let anchors = (0..nl)
                        .map(|l| {
                            (0..*na)
                                .map(|a| [anchors[(l * na + a) * 2], anchors[(l * na + a) * 2 + 1]])
                                .collect()
                        })
                        .collect();
                    detect = Some(DetectHead {
                        inputs,
                        chs: chans,
                        heads,
                        bias: biases,
                        obj,
                        obj_bias,
                        obj_wmax,
                        na: *na,
                        no,
                        anchors,
                    });
                    input
                }
            };
            if b.values[out].c != l.c2 && !matches!(l.kind, LayerKind::Detect { .. }) {
                return Err(werr(
                    w,
                    format!(
                        "layer {i}: built {} channels, the layer list says {}",
                        b.values[out].c, l.c2
                    ),
                ));
            }
            outs.push(out);
        }
        let detect = detect.ok_or_else(|| werr(w, "the model has no Detect head"))?;
        let layer_outs = outs;
        let mut m = YoloModel {
            spec,
            convs: b.convs,
            dws: b.dws,
            trs: b.trs,
            values: b.values,
            ops: b.ops,
            detect,
            plan: None,
            slots: Vec::new(),
            slot_ptrs: Vec::new(),
            scratch: Vec::new(),
            head_offs: (Vec::new(), Vec::new()),
            folded: Vec::new(),
            layer_outs,
        };
        if rewrite {
            m.fold_upsamples()?;
            m.chain_convs();
        }
        m.place_concats();
        Ok(m)
    }

    /// `conv1x1(cat(up(a), s..))` -> `act(conv_s(s..) + up(conv_a(a)))`: a pointwise conv
    /// commutes with nearest upsampling, so the part of the product that reads the
    /// upsampled value runs at its low resolution (4x fewer multiply-adds for those input
    /// channels) and is upsampled afterwards, added before the activation in the store of
    /// the product over the other parts. In YOLOv5's head that is the first GEMM of each
    /// top-down C3 (layers 13 and 17 of yolov5s: 158 M of its 8.2 G multiply-adds). Same
    /// sums in another order (float rounding only). Applied where the upsampled value and
    /// the concat have no other reader; the concat keeps its other parts.
    fn fold_upsamples(&mut self) -> Result<()> {
        let mut t = 0;
        while t < self.ops.len() {
            let Op::Conv {
                conv,
                src: x,
                res: None,
                ..
            } = self.ops[t]
            else {
                t += 1;
                continue;
            };
            let Def::Concat(parts) = self.values[x].def.clone() else {
                t += 1;
                continue;
            };
            // The one upsampled part, produced by an Up op, read by nothing but this concat.
            let up = parts.iter().enumerate().find_map(|(i, &p)| {
                let at = self
                    .ops
                    .iter()
                    .position(|o| matches!(o, Op::Up { dst, .. } if *dst == p))?;
                (self.readers(p) == 1).then_some((i, p, at))
            });
            let Some((pi, u, at)) = up else {
                t += 1;
                continue;
            };
            if parts.len() < 2 || !self.convs[conv].is_pointwise() || self.readers(x) != 1 || at > t
            {
                t += 1;
                continue;
            }
            let Op::Up { src: a, .. } = self.ops[at] else {
                unreachable!("found as an Up op above")
            };
            let c0: usize = parts[..pi].iter().map(|&p| self.values[p].c).sum();
            let cu = self.values[u].c;
            let (lo, rest) = self.convs[conv].split_inputs(c0..c0 + cu)?;
            let c2 = lo.c2;
            self.convs.push(lo);
            let conv_lo = self.convs.len() - 1;
            self.folded.push(conv_lo);
            self.convs[conv] = rest;
            // a -> t_lo (no bias, no activation), then up(t_lo) into `u`, now c2 channels.
            self.values.push(Value {
                c: c2,
                def: Def::Op,
                alias: None,
            });
            let t_lo = self.values.len() - 1;
            self.values[u].c = c2;
            self.ops[at] = Op::Up { src: t_lo, dst: u };
            self.ops.insert(
                at,
                Op::Conv {
                    conv: conv_lo,
                    src: a,
                    dst: t_lo,
                    res: None,
                    act: Act::None,
                    res_after_act: true,
                },
            );
            // The conv moved one place down with the insert.
            t += 1;
            // The concat keeps its other parts; the conv adds up(t_lo) before its activation.
            let mut rest_parts = parts;
            rest_parts.remove(pi);
            self.values[x].c -= cu;
            self.values[x].def = Def::Concat(rest_parts);
            if let Op::Conv {
                res, res_after_act, ..
            } = &mut self.ops[t]
            {
                *res = Some(u);
                *res_after_act = false;
            }
            t += 1;
        }
        Ok(())
    }

    /// How many times `v` is read: as an op's input or residual, as a concat part, as the
    /// source of a view, as a Detect input.
    fn readers(&self, v: Vid) -> usize {
        self.ops
            .iter()
            .flat_map(|o| o.reads())
            .filter(|&r| r == v)
            .count()
            + self
                .values
                .iter()
                .filter(|val| match &val.def {
                    Def::Concat(p) => p.contains(&v),
                    Def::View(o) => *o == v,
                    _ => false,
                })
                .count()
            + self.detect.inputs.iter().filter(|&&d| d == v).count()
    }

    /// A conv whose only reader is the next op, a conv with a padded direct geometry
    /// (YOLOv5's 6x6 s2 stem and its first 3x3 s2 conv; the first C3's cv3 and the 3x3 s2
    /// conv after it), runs as [`Op::Chain`]: the stem's 13 MB output at 640 is never
    /// written to memory and read back, and needs no arena space. At run time the pair
    /// falls back to one after the other where the sizes make either layer pick another
    /// algorithm.
    fn chain_convs(&mut self) {
        let mut t = 0;
        while t + 1 < self.ops.len() {
            let (
                &Op::Conv {
                    conv: first,
                    src,
                    dst: mid,
                    res: None,
                    act: act_first,
                    ..
                },
                &Op::Conv {
                    conv: second,
                    src: s2,
                    dst,
                    res: None,
                    act,
                    ..
                },
            ) = (&self.ops[t], &self.ops[t + 1])
            else {
                t += 1;
                continue;
            };
            let ok = s2 == mid
                && matches!(self.values[mid].def, Def::Op)
                && self.values[mid].alias.is_none()
                && self.readers(mid) == 1
                && self.convs[first].chains_first()
                && self.convs[second].chains();
            if !ok {
                t += 1;
                continue;
            }
            self.ops[t] = Op::Chain {
                first,
                second,
                src,
                mid,
                dst,
                act_first,
                act,
            };
            self.ops.remove(t + 1);
            t += 1;
        }
    }

    /// Let each concat input be written in place into its channel slice of the concat buffer
    /// where possible; otherwise insert a copy right before the concat's first reader.
    fn place_concats(&mut self) {
        let mut first_reader: BTreeMap<Vid, usize> = BTreeMap::new();
        for (t, op) in self.ops.iter().enumerate() {
            for r in op.reads() {
                first_reader.entry(r).or_insert(t);
            }
        }
        let mut copies: Vec<(usize, Op)> = Vec::new();
        for cv in 0..self.values.len() {
            let parts = match &self.values[cv].def {
                Def::Concat(p) => p.clone(),
                _ => continue,
            };
            let mut off = 0;
            let mut new_parts = Vec::with_capacity(parts.len());
            for p in parts {
                let c = self.values[p].c;
                let can_alias =
                    matches!(self.values[p].def, Def::Op) && self.values[p].alias.is_none();
                if can_alias {
                    self.values[p].alias = Some((cv, off));
                    new_parts.push(p);
                } else {
                    let dst = self.values.len();
                    self.values.push(Value {
                        c,
                        def: Def::Op,
                        alias: Some((cv, off)),
                    });
                    let at = first_reader.get(&cv).copied().unwrap_or(self.ops.len());
                    copies.push((at, Op::Copy { src: p, dst }));
                    new_parts.push(dst);
                }
                off += c;
            }
            self.values[cv].def = Def::Concat(new_parts);
        }
        // Insert copies (stable order) before their concat's first reader.
        copies.sort_by_key(|c| c.0);
        for (k, (at, op)) in copies.into_iter().enumerate() {
            self.ops.insert(at + k, op);
        }
    }

    /// The model description.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// Values per output row: `5 + nc`.
    pub fn no(&self) -> usize {
        self.detect.no
    }

    /// Number of weights (after BN folding): the network's, as ultralytics counts a fused
    /// model (a product split by `YoloModel::fold_upsamples` keeps one bias, in the part
    /// that is not upsampled).
    pub fn num_params(&self) -> usize {
        let head: usize = self
            .detect
            .chs
            .iter()
            .map(|&c| (c + 1) * self.detect.na * self.detect.no)
            .sum();
        let convs: usize = self
            .convs
            .iter()
            .enumerate()
            .map(|(i, c)| c.c2 * (c.c1 * c.kh * c.kw + usize::from(!self.folded.contains(&i))))
            .sum();
        head + convs
    }

    /// Bytes of weights the engine holds (packed and transformed forms).
    pub fn weight_bytes(&self) -> usize {
        let head: usize = self.detect.heads.iter().flatten().map(|b| b.bytes()).sum();
        head + self.convs.iter().map(PConv::weight_bytes).sum::<usize>()
    }

    /// The largest stride of the model (input sides must be multiples of it).
    pub fn max_stride(&mut self) -> usize {
        // Strides do not depend on the size; plan a small input to read them.
        let probe = 64 * 32;
        match self.strides_for(probe, probe) {
            Ok(s) => s.into_iter().max().unwrap_or(32),
            Err(_) => 32,
        }
    }

    /// Strides of the Detect levels.
    pub fn strides(&mut self) -> Result<Vec<usize>> {
        let probe = 64 * 32;
        self.strides_for(probe, probe)
    }

    fn strides_for(&self, h: usize, w: usize) -> Result<Vec<usize>> {
        let shapes = self.infer_shapes(h, w)?;
        Ok(self
            .detect
            .inputs
            .iter()
            .map(|&v| h / shapes[v].1.max(1))
            .collect())
    }

    /// FLOPs of one forward pass at `h x w` (2 per multiply-add), as the network defines
    /// them (a part folded below an upsample counts at the upsampled size).
    pub fn flops(&self, h: usize, w: usize) -> f64 {
        let Ok(shapes) = self.infer_shapes(h, w) else {
            return 0.0;
        };
        let head: f64 = self
            .detect
            .inputs
            .iter()
            .zip(&self.detect.chs)
            .map(|(&v, &c)| {
                2.0 * (shapes[v].1 * shapes[v].2 * c * self.detect.na * self.detect.no) as f64
            })
            .sum();
        head + self
            .ops
            .iter()
            .map(|op| match op {
                Op::Conv { conv, src, .. } => {
                    let f = self.convs[*conv].flops(shapes[*src].1, shapes[*src].2);
                    // The network's count: the folded part at the upsampled size.
                    if self.folded.contains(conv) {
                        4.0 * f
                    } else {
                        f
                    }
                }
                Op::Chain {
                    first,
                    second,
                    src,
                    mid,
                    ..
                } => {
                    self.convs[*first].flops(shapes[*src].1, shapes[*src].2)
                        + self.convs[*second].flops(shapes[*mid].1, shapes[*mid].2)
                }
                Op::DwConv { dw, dst, .. } => {
                    let g = &self.dws[*dw].geom;
                    let (c, oh, ow) = shapes[*dst];
                    2.0 * (c * oh * ow * g.k * g.k) as f64
                }
                Op::Transformer { tr, src, .. } => {
                    2.0 * self.trs[*tr].products(shapes[*src].1 * shapes[*src].2) as f64
                }
                _ => 0.0,
            })
            .sum::<f64>()
    }

    fn infer_shapes(&self, h: usize, w: usize) -> Result<Vec<(usize, usize, usize)>> {
        let mut shapes = vec![(0usize, 0usize, 0usize); self.values.len()];
        let mut known = vec![false; self.values.len()];
        shapes[0] = (self.values[0].c, h, w);
        known[0] = true;
        // Ops are in topological order; concats are resolved when first needed.
        fn resolve(
            v: Vid,
            values: &[Value],
            shapes: &mut [(usize, usize, usize)],
            known: &mut [bool],
        ) -> Result<(usize, usize, usize)> {
            if known[v] {
                return Ok(shapes[v]);
            }
            if let Def::Concat(parts) = &values[v].def {
                let mut hw = None;
                let mut c = 0;
                for &p in parts {
                    let s = resolve(p, values, shapes, known)?;
                    match hw {
                        None => hw = Some((s.1, s.2)),
                        Some(x) if x != (s.1, s.2) => {
                            return Err(Error::shape(
                                "Concat inputs (spatial size; input sides must be multiples of the model stride)",
                                x,
                                (s.1, s.2),
                            ));
                        }
                        _ => {}
                    }
                    c += s.0;
                }
                let (hh, ww) = hw.unwrap_or((0, 0));
                shapes[v] = (c, hh, ww);
                known[v] = true;
                return Ok(shapes[v]);
            }
            if let Def::View(of) = values[v].def {
                let (_, hh, ww) = resolve(of, values, shapes, known)?;
                shapes[v] = (values[v].c, hh, ww);
                known[v] = true;
                return Ok(shapes[v]);
            }
            Err(Error::invalid(format!(
                "internal: value {v} used before it is produced"
            )))
        }
        for op in &self.ops {
            let (src_c, sh, sw) = resolve(op.src(), &self.values, &mut shapes, &mut known)?;
            let dst = op.writes();
            let s = match op {
                Op::Conv { conv, res, .. } => {
                    let cv = &self.convs[*conv];
                    if cv.c1 != src_c {
                        return Err(Error::shape("conv input channels", cv.c1, src_c));
                    }
                    let (oh, ow) = cv.out_hw(sh, sw)?;
                    if let Some(r) = res {
                        let rs = resolve(*r, &self.values, &mut shapes, &mut known)?;
                        if rs != (cv.c2, oh, ow) {
                            return Err(Error::shape("residual", (cv.c2, oh, ow), rs));
                        }
                    }
                    (cv.c2, oh, ow)
                }
                Op::Chain {
                    first, second, mid, ..
                } => {
                    let (c1, c2) = (&self.convs[*first], &self.convs[*second]);
                    if c1.c1 != src_c {
                        return Err(Error::shape("conv input channels", c1.c1, src_c));
                    }
                    if c2.c1 != c1.c2 {
                        return Err(Error::shape("chained conv channels", c2.c1, c1.c2));
                    }
                    let (mh, mw) = c1.out_hw(sh, sw)?;
                    shapes[*mid] = (c1.c2, mh, mw);
                    known[*mid] = true;
                    let (oh, ow) = c2.out_hw(mh, mw)?;
                    (c2.c2, oh, ow)
                }
                Op::DwConv { dw, .. } => {
                    let g = &self.dws[*dw].geom;
                    if g.c != src_c {
                        return Err(Error::shape("depthwise conv channels", g.c, src_c));
                    }
                    let (oh, ow) = g.out_hw(sh, sw).ok_or_else(|| {
                        Error::invalid(format!(
                            "a {k}x{k} depthwise conv does not fit its {sh}x{sw} input: the input size is too small for this model",
                            k = g.k
                        ))
                    })?;
                    (src_c, oh, ow)
                }
                Op::Transformer { tr, .. } => {
                    let c = self.trs[*tr].channels();
                    if c != src_c {
                        return Err(Error::shape("transformer channels", c, src_c));
                    }
                    (src_c, sh, sw)
                }
                Op::Add { other, .. } => {
                    let o = resolve(*other, &self.values, &mut shapes, &mut known)?;
                    if o != (src_c, sh, sw) {
                        return Err(Error::shape("residual", (src_c, sh, sw), o));
                    }
                    (src_c, sh, sw)
                }
                Op::Pool { .. } | Op::Copy { .. } => (src_c, sh, sw),
                Op::Up { .. } => (src_c, 2 * sh, 2 * sw),
                Op::MaxPool { k, s, p, .. } => {
                    if sh + 2 * p < *k || sw + 2 * p < *k {
                        return Err(Error::invalid(format!(
                            "a {k}x{k} max pool does not fit its {sh}x{sw} input: the input size is too small for this model"
                        )));
                    }
                    (src_c, (sh + 2 * p - k) / s + 1, (sw + 2 * p - k) / s + 1)
                }
                Op::Pad {
                    pad: [l, r, t, b], ..
                } => (src_c, sh + t + b, sw + l + r),
            };
            shapes[dst] = s;
            known[dst] = true;
        }
        for v in 0..self.values.len() {
            if !known[v] {
                resolve(v, &self.values, &mut shapes, &mut known)?;
            }
        }
        Ok(shapes)
    }

    /// The root buffer of every value (the concat it is placed in, through any nesting, or
    /// itself) and its float offset inside it, for the value shapes `shapes`.
    fn roots(&self, shapes: &[(usize, usize, usize)]) -> (Vec<usize>, Vec<usize>) {
        let nv = self.values.len();
        let mut root = vec![0usize; nv];
        let mut off = vec![0usize; nv];
        for v in 0..nv {
            let (mut r, mut o) = (v, 0usize);
            while let Some((cv, coff)) = self.values[r].alias {
                let (_, ch, cw) = shapes[cv];
                o += coff * ch * cw;
                r = cv;
            }
            root[v] = r;
            off[v] = o;
        }
        (root, off)
    }

    /// For each layer but Detect, the op after which its output is complete: the last op
    /// writing any part of the output's memory (a concat's is its last part's). The output
    /// of a layer that no op materialises (a folded upsample, the middle of a chain) is an
    /// error: the model must be built by [`YoloModel::from_weights_as_written`].
    fn layer_completions(&self, plan: &Plan) -> Result<Vec<(usize, usize)>> {
        let (root, off) = self.roots(&plan.shapes);
        let size = |v: usize| plan.shapes[v].0 * plan.shapes[v].1 * plan.shapes[v].2;
        let mut done = Vec::new();
        for (l, &v) in self.spec.layers.iter().zip(&self.layer_outs) {
            if matches!(l.kind, LayerKind::Detect { .. }) {
                continue;
            }
            let (a, b) = (off[v], off[v] + size(v));
            let last = self.ops.iter().rposition(|op| {
                let w = op.writes();
                root[w] == root[v] && off[w] < b && a < off[w] + size(w)
            });
            match last {
                Some(t) if plan.loc[v].is_some() => done.push((t, l.index)),
                _ => {
                    return Err(Error::invalid(format!(
                        "layer {} ({}): its output is not materialised in this build of the model (build it with YoloModel::from_weights_as_written)",
                        l.index, l.module
                    )));
                }
            }
        }
        done.sort_unstable();
        Ok(done)
    }

    fn make_plan(&self, h: usize, w: usize) -> Result<Plan> {
        let shapes = self.infer_shapes(h, w)?;
        let nv = self.values.len();
        let (root, off) = self.roots(&shapes);
        // Live interval per root buffer (op indices; the decode reads after the last op).
        let end = self.ops.len();
        let mut first = vec![usize::MAX; nv];
        let mut last = vec![0usize; nv];
        for (t, op) in self.ops.iter().enumerate() {
            for v in op.reads().chain(std::iter::once(op.writes())) {
                let r = root[v];
                first[r] = first[r].min(t);
                last[r] = last[r].max(t);
            }
        }
        for &v in &self.detect.inputs {
            last[root[v]] = end;
        }
        let size = |r: usize| shapes[r].0 * shapes[r].1 * shapes[r].2;
        // One arena: buffers in decreasing size, each at the lowest (64-byte aligned) offset
        // that overlaps no placed buffer whose live interval meets its own ("greedy by
        // size" offset planning). Buffers read and written by one op are live together,
        // so they never share memory.
        let mut order: Vec<usize> = (1..nv)
            .filter(|&r| root[r] == r && first[r] != usize::MAX)
            .collect();
        order.sort_by_key(|&r| (std::cmp::Reverse(size(r)), first[r]));
        let mut slot_of = vec![usize::MAX; nv];
        let mut base = vec![0usize; nv];
        let mut placed: Vec<usize> = Vec::with_capacity(order.len());
        let mut arena = 0usize;
        for &r in &order {
            let need = size(r);
            let o = lowest_free(
                placed
                    .iter()
                    .filter(|&&p| first[p] <= last[r] && first[r] <= last[p])
                    .map(|&p| (base[p], base[p] + size(p))),
                need,
            );
            base[r] = o;
            slot_of[r] = 0;
            arena = arena.max(o + need);
            placed.push(r);
        }
        // The decoded output: live after the last op, beside the Detect outputs.
        let out_len = self.detect.no
            * self
                .detect
                .inputs
                .iter()
                .map(|&v| self.detect.na * shapes[v].1 * shapes[v].2)
                .sum::<usize>();
        let out_off = lowest_free(
            placed
                .iter()
                .filter(|&&p| last[p] >= end)
                .map(|&p| (base[p], base[p] + size(p))),
            out_len,
        );
        arena = arena.max(out_off + out_len);
        let slot_len = vec![arena];
        let mut loc = vec![None; nv];
        for v in 1..nv {
            let r = root[v];
            if r != 0 && slot_of[r] != usize::MAX {
                loc[v] = Some((slot_of[r], base[r] + off[v]));
            }
        }
        let strides = self
            .detect
            .inputs
            .iter()
            .map(|&v| h / shapes[v].1.max(1))
            .collect();
        let rows = self
            .detect
            .inputs
            .iter()
            .map(|&v| self.detect.na * shapes[v].1 * shapes[v].2)
            .sum();
        Ok(Plan {
            h,
            w,
            shapes,
            loc,
            slot_len,
            rows,
            strides,
            out_loc: (0, out_off),
        })
    }

    /// Number of output rows for an `h x w` input.
    pub fn rows(&self) -> usize {
        self.plan.as_ref().map(|p| p.rows).unwrap_or(0)
    }

    /// Forward one letterboxed image `[1, ch, h, w]` (h, w multiples of the max stride).
    /// Returns the decoded head output `[rows, 5 + nc]` (xywh in input pixels, obj, classes),
    /// the tensor ultralytics' Detect returns in eval mode.
    pub fn forward(&mut self, x: &Tensor) -> Result<&[f32]> {
        crate::runtime::hot(|| self.forward_pass(x, None, None))
    }

    /// [`YoloModel::forward`], showing `visit` each layer's output but Detect's (what
    /// ultralytics' `visualize` sees), in layer order, each as soon as it is complete (a
    /// concat's as soon as its last part is). The model must materialise every layer's
    /// output, as [`YoloModel::from_weights_as_written`] builds it; on another build this
    /// is an error naming the first layer it does not. An error from `visit` ends the pass.
    pub fn forward_layers(&mut self, x: &Tensor, visit: LayerVisit<'_>) -> Result<&[f32]> {
        crate::runtime::hot(|| self.forward_pass(x, None, Some(visit)))
    }

    /// [`YoloModel::forward`] for detection at confidence threshold `conf`: only the rows of
    /// the decoded head output whose objectness can exceed `conf`, in their order in the
    /// full output, with the values the full output has in those rows. Every row that
    /// ultralytics' `non_max_suppression(conf_thres=conf)` keeps past its `obj > conf`
    /// pre-filter is among them, so NMS on these rows gives the detections of NMS on the
    /// full output. The head's products run for the candidate cells only: each cell's
    /// objectness logits come first, from one small product in place on the NCHW map (`na`
    /// of the `na * no` outputs), and a cell is a candidate where any anchor's logit, widened
    /// by the rounding bound of its dot product, reaches the logit of `conf` less the
    /// sigmoid's error. On real weights and images that is a few hundred of the 25200 rows
    /// at 640, and the head (7% of yolov5s's multiply-adds, 11% of yolov5n's) nearly
    /// vanishes; with `conf <= 0` every row is a candidate.
    pub fn forward_candidates(&mut self, x: &Tensor, conf: f32) -> Result<&[f32]> {
        crate::runtime::hot(|| self.forward_pass(x, Some(conf), None))
    }

    fn forward_pass(
        &mut self,
        x: &Tensor,
        conf: Option<f32>,
        mut visit: Option<LayerVisit<'_>>,
    ) -> Result<&[f32]> {
        let (n, c, h, w) = x.dims4()?;
        if n != 1 {
            return Err(Error::shape("YOLOv5 input batch", 1, n));
        }
        if c != self.spec.ch {
            return Err(Error::shape("YOLOv5 input channels", self.spec.ch, c));
        }
        if self.plan.as_ref().is_none_or(|p| (p.h, p.w) != (h, w)) {
            let plan = self.make_plan(h, w)?;
            if let Some(ms) = &self.spec.strides {
                let got: Vec<f32> = plan.strides.iter().map(|&s| s as f32).collect();
                if *ms != got {
                    return Err(Error::invalid(format!(
                        "the layer list gives Detect strides {got:?}, the weights' metadata says {ms:?}"
                    )));
                }
            }
            for s in &plan.strides {
                if h % s != 0 || w % s != 0 {
                    return Err(Error::invalid(format!(
                        "input {h}x{w} is not a multiple of the model stride {s}"
                    )));
                }
            }
            if self.slots.len() < plan.slot_len.len() {
                self.slots.resize_with(plan.slot_len.len(), Vec::new);
            }
            for (s, &len) in self.slots.iter_mut().zip(&plan.slot_len) {
                if s.len() < len {
                    // The old slot goes first, so the two are never resident at once.
                    *s = Vec::new();
                    *s = crate::runtime::zeroed_vec(len);
                }
            }
            self.plan = Some(plan);
        }
        let plan = self.plan.as_ref().expect("plan set above");
        let completions = match visit {
            Some(_) => self.layer_completions(plan)?,
            None => Vec::new(),
        };
        let mut pending = completions.iter().peekable();
        self.slot_ptrs.clear();
        self.slot_ptrs.extend(
            self.slots
                .iter_mut()
                .map(|s| SlotPtr(s.as_mut_ptr(), s.len())),
        );
        for (t, op) in self.ops.iter().enumerate() {
            // SAFETY: `slot_ptrs` point into `self.slots`, which is not touched while ops run.
            unsafe {
                run_op(
                    op,
                    plan,
                    &self.slot_ptrs,
                    x.data(),
                    (&self.convs, &self.dws, &self.trs),
                    &mut self.scratch,
                )?
            };
            while let Some(&(_, index)) = pending.next_if(|&&(at, _)| at == t) {
                let v = self.layer_outs[index];
                let (c, h, w) = plan.shapes[v];
                let (slot, o) = plan.loc[v].expect("checked by layer_completions");
                let len = c * h * w;
                if o + len > self.slot_ptrs[slot].1 {
                    return Err(Error::invalid("internal: a layer output outside its slot"));
                }
                // SAFETY: inside the slot (checked); no op runs while `visit` reads it.
                let data =
                    unsafe { std::slice::from_raw_parts(self.slot_ptrs[slot].0.add(o), len) };
                if let Some(visit) = visit.as_mut() {
                    visit(LayerOutput {
                        index,
                        module: &self.spec.layers[index].module,
                        shape: [c, h, w],
                        data,
                    })?;
                }
            }
        }
        // Decode.
        let no = self.detect.no;
        let na = self.detect.na;
        let (oslot, ooff) = plan.out_loc;
        let olen = plan.rows * no;
        let inside =
            |s: usize, o: usize, len: usize| s < self.slots.len() && o + len <= self.slots[s].len();
        if !inside(oslot, ooff, olen) {
            return Err(Error::invalid(
                "internal: buffer plan too small for the output",
            ));
        }
        for &v in &self.detect.inputs {
            let (c, ny, nx) = plan.shapes[v];
            let (slot, o) = plan.loc[v].expect("Detect inputs are planned");
            let len = c * ny * nx;
            if !inside(slot, o, len) || (slot == oslot && o < ooff + olen && ooff < o + len) {
                return Err(Error::invalid(
                    "internal: output overlaps the Detect inputs",
                ));
            }
        }
        let _s = crate::nn::profile::span(|| "detect head + decode".to_string());
        // SAFETY: checked above: the output region and the Detect input regions lie inside
        // their slots (`slot_ptrs`, set for this pass) and do not overlap; nothing else
        // touches the slots meanwhile.
        let out_all: &mut [f32] =
            unsafe { std::slice::from_raw_parts_mut(self.slot_ptrs[oslot].0.add(ooff), olen) };
        let out = crate::nn::SendPtr(out_all.as_mut_ptr());
        let threads = rayon::current_num_threads();
        let mut base = 0;
        for (l, &v) in self.detect.inputs.iter().enumerate() {
            let (c, ny, nx) = plan.shapes[v];
            let (slot, o) = plan.loc[v].expect("Detect inputs are planned");
            let cells = ny * nx;
            if cells == 0 {
                continue;
            }
            // SAFETY: as above (read-only, disjoint from the output).
            let x: &[f32] =
                unsafe { std::slice::from_raw_parts(self.slot_ptrs[slot].0.add(o), c * cells) };
            // A = X^T (cells x c), gathered from the NCHW map block by block: each block of
            // cells is packed once and multiplied by the three anchors' weights while it is
            // in cache, then decoded (the offset tables are kept between passes). The rows
            // are every cell, or with `conf` the candidate cells, in order.
            let (rows_off, tap_off) = &mut self.head_offs;
            tap_off.clear();
            tap_off.extend((0..c).map(|ch| ch * cells));
            rows_off.clear();
            match conf {
                None => rows_off.extend(0..cells),
                Some(conf) => {
                    crate::nn::profile::products("detect head", || (cells * c * na) as u64);
                    let d = &self.detect;
                    let test = ObjTest {
                        a: &d.obj[l],
                        bias: &d.obj_bias[l],
                        wmax: &d.obj_wmax[l],
                        floor: logit_floor(conf),
                    };
                    test.candidates(x, cells, tap_off, threads, rows_off);
                }
            }
            let (rows_off, tap_off) = (&*rows_off, &*tap_off);
            let cells = rows_off.len();
            if cells == 0 {
                continue;
            }
            crate::nn::profile::products("detect head", || (cells * c * na * no) as u64);
            let blocks = (cells * c * 4)
                .div_ceil(crate::tuning::YOLO_HEAD_BLOCK_BYTES.get().max(1))
                .max(if threads > 1 { 2 * threads } else { 1 })
                .min(cells.div_ceil(8))
                .max(1);
            let rows = cells.div_ceil(blocks).div_ceil(8) * 8;
            let blocks = cells.div_ceil(rows);
            let s = plan.strides[l] as f32;
            let heads = &self.detect.heads[l];
            let bias = &self.detect.bias[l];
            let anchors = &self.detect.anchors[l];
            let eps: Vec<crate::nn::Epilogue> = (0..na)
                .map(|a| crate::nn::Epilogue {
                    col_bias: Some(&bias[a * no..(a + 1) * no]),
                    act: Act::Sigmoid,
                    ..Default::default()
                })
                .collect();
            let block = |bi: usize| {
                let (c0, c1) = (bi * rows, ((bi + 1) * rows).min(cells));
                let ga = crate::nn::kernels::GatherA {
                    data: x,
                    row_offs: &rows_off[c0..c1],
                    col_offs: tap_off,
                };
                // SAFETY: anchor a's rows c0..c1 of level l; blocks and anchors write
                // disjoint row ranges of the output, which lies inside its slot (checked).
                let chunk = |a: usize| unsafe {
                    std::slice::from_raw_parts_mut(
                        out.ptr().add((base + a * cells + c0) * no),
                        (c1 - c0) * no,
                    )
                };
                let mut products: Vec<crate::nn::kernels::GatherProduct> = (0..na)
                    .map(|a| crate::nn::kernels::GatherProduct {
                        b: &heads[a],
                        c: chunk(a),
                        ldc: no,
                        ep: &eps[a],
                    })
                    .collect();
                crate::nn::kernels::sgemm_gather_a_packed_bs_serial(&ga, &mut products);
                for (a, p) in products.into_iter().enumerate() {
                    let aw = anchors[a][0] * s;
                    let ah = anchors[a][1] * s;
                    for (row, &cell) in p.c.chunks_exact_mut(no).zip(&rows_off[c0..c1]) {
                        let (y, xg) = (cell / nx, cell % nx);
                        row[0] = (row[0] * 2.0 + (xg as f32 - 0.5)) * s;
                        row[1] = (row[1] * 2.0 + (y as f32 - 0.5)) * s;
                        let (tw, th) = (row[2] * 2.0, row[3] * 2.0);
                        row[2] = tw * tw * aw;
                        row[3] = th * th * ah;
                    }
                }
            };
            if blocks > 1 && threads > 1 {
                (0..blocks).into_par_iter().for_each(block);
            } else {
                (0..blocks).for_each(block);
            }
            base += na * cells;
        }
        Ok(&self.slots[oslot][ooff..ooff + base * no])
    }

    /// Bytes held by activation slots, im2col scratch and the output (for memory reports).
    pub fn activation_bytes(&self) -> usize {
        4 * (self.slots.iter().map(Vec::len).sum::<usize>() + self.scratch.len())
    }
}

/// Cells per task of [`ObjTest::candidates`]: their `na` logit rows and sums stay in L1.
const OBJ_BLOCK_CELLS: usize = 512;

/// Largest error of the Detect head's sigmoid (the SIMD families' `exp`, then `1 / (1 + e)`,
/// all well under 1e-6) with margin: the candidate test widens `conf` by it.
const SIGMOID_ERR: f64 = 4e-6;

/// The lowest logit whose sigmoid, as the head computes it, can exceed `conf`: NaN for a
/// NaN `conf` (no row passes `obj > NaN`), minus infinity where `conf` is within the
/// sigmoid's error of 0 or below, plus infinity where it exceeds 1 by more than that error
/// (no sigmoid exceeds 1; `conf` 1 keeps a finite floor, a few rows to no effect); rounded
/// down to f32.
fn logit_floor(conf: f32) -> f32 {
    if conf.is_nan() {
        return f32::NAN;
    }
    let p = conf as f64 - SIGMOID_ERR;
    if p <= 0.0 {
        return f32::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f32::INFINITY;
    }
    let l = (p / (1.0 - p)).ln();
    let f = l as f32;
    if f as f64 > l { f.next_down() } else { f }
}

/// The candidate test of [`YoloModel::forward_candidates`] for one level.
struct ObjTest<'a> {
    /// The `na` objectness rows of the level's weights.
    a: &'a crate::nn::kernels::PackedA,
    bias: &'a [f32],
    wmax: &'a [f32],
    floor: f32,
}

impl ObjTest<'_> {
    /// The cells of the level's NCHW map `x` (`c = taps.len()` channels of `cells`, channel
    /// `ch` at `taps[ch]`) where some anchor's objectness logit can reach `floor`, in order,
    /// into `out`. The logit `v` is computed by a dot product of `c` terms, as the head's
    /// own product computes it, each with a rounding error below `(c + 1) u` times the sum of
    /// the terms' magnitudes plus `u |v|` (u = 2^-24, recursive or fused summation, Higham
    /// 3.1); the two computations differ by at most twice that, which the test widens by
    /// twice again: `v + tol >= floor` with `tol = (c + 2) 2^-22 (wmax S + |b| + |v|)`, `S`
    /// the cell's sum of `|x|` over the channels and `wmax` the anchor's largest `|w|`.
    fn candidates(
        &self,
        x: &[f32],
        cells: usize,
        taps: &[usize],
        threads: usize,
        out: &mut Vec<usize>,
    ) {
        let (na, c) = (self.bias.len(), taps.len());
        if self.floor.is_nan() || na == 0 {
            return;
        }
        if self.floor == f32::NEG_INFINITY {
            // Every finite logit passes; a NaN one fails as it fails `obj > conf`.
            out.extend(0..cells);
            return;
        }
        let k = (c + 2) as f32 * (0.25 / (1u64 << 20) as f32);
        // Block `b`'s candidates onto `out`; its logits and sums in the thread's scratch.
        let block = |b: usize, out: &mut Vec<usize>| {
            let (c0, c1) = (b * OBJ_BLOCK_CELLS, ((b + 1) * OBJ_BLOCK_CELLS).min(cells));
            let n = c1 - c0;
            crate::nn::layers::with_small_scratch(na * n + n, |buf| {
                let (v, s) = buf.split_at_mut(na * n);
                let rows = crate::nn::kernels::RowsB {
                    data: &x[c0..],
                    offs: taps,
                    rows: 1,
                    cols: n,
                    row_stride: n,
                };
                let ep = crate::nn::Epilogue {
                    bias: Some(self.bias),
                    ..Default::default()
                };
                // SAFETY: `v` holds the na x n logits, this task's own.
                unsafe {
                    crate::nn::kernels::sgemm_packed_rows_serial(
                        self.a,
                        &rows,
                        v.as_mut_ptr(),
                        n,
                        &ep,
                    )
                };
                s.fill(0.0);
                for &t in taps {
                    for (s, xv) in s.iter_mut().zip(&x[t + c0..t + c1]) {
                        *s += xv.abs();
                    }
                }
                out.extend(
                    (0..n)
                        .filter(|&j| {
                            (0..na).any(|a| {
                                let va = v[a * n + j];
                                let tol = k * (self.wmax[a] * s[j] + self.bias[a].abs() + va.abs());
                                va + tol >= self.floor
                            })
                        })
                        .map(|j| c0 + j),
                );
            })
        };
        let blocks = cells.div_ceil(OBJ_BLOCK_CELLS);
        if blocks > 1 && threads > 1 {
            // One contiguous run of blocks per thread, its candidates in order.
            let tasks = threads.min(blocks);
            let lists: Vec<Vec<usize>> = (0..tasks)
                .into_par_iter()
                .map(|t| {
                    let mut l = Vec::new();
                    (blocks * t / tasks..blocks * (t + 1) / tasks).for_each(|b| block(b, &mut l));
                    l
                })
                .collect();
            out.extend(lists.into_iter().flatten());
        } else {
            (0..blocks).for_each(|b| block(b, out));
        }
    }
}

/// Bytes of one block of the Detect head's transposed map (cells x channels): packed once
/// per block and multiplied by every anchor's weights while it is in L2.
/// Session 38 on the Zen 5 VM (1 MB L2 per core), in the network, paired at 640x640 / 640x480
/// (`twinchange --threads 2 bench yolo --config s --imgsz 640 --imgsz 640x480 --alternate
/// YOLO_HEAD_BLOCK_BYTES=262144,524288,131072 --min-seconds 3`): 512 KB 0.985 / 0.999, 128 KB
/// 0.991 / 0.991 (controls 0.975 / 0.994): level. [`crate::tuning::YOLO_HEAD_BLOCK_BYTES`]
/// overrides it.
pub(crate) const HEAD_BLOCK_BYTES: usize = 256 * 1024;

/// The lowest 64-byte aligned float offset where `need` floats overlap none of the `busy`
/// ranges `[start, end)`.
fn lowest_free(busy: impl Iterator<Item = (usize, usize)>, need: usize) -> usize {
    let mut busy: Vec<(usize, usize)> = busy.collect();
    busy.sort_unstable();
    let mut o = 0usize;
    for (s, e) in busy {
        if o + need <= s {
            break;
        }
        o = o.max(e.div_ceil(16) * 16);
    }
    o
}

/// Run one op on the planned buffers. Source and destination regions never overlap (a
/// concat's parts are disjoint channel ranges); this is checked before taking the slices.
///
/// # Safety
/// `slots` must point to live, distinct allocations of the given lengths that nothing else
/// accesses during the call.
unsafe fn run_op(
    op: &Op,
    plan: &Plan,
    slots: &[SlotPtr],
    input: &[f32],
    (convs, dws, trs): (&[PConv], &[DwLayer], &[TransformerBlock]),
    scratch: &mut Vec<f32>,
) -> Result<()> {
    let region = |v: Vid| -> (Option<usize>, usize, usize) {
        let (c, h, w) = plan.shapes[v];
        match plan.loc[v] {
            None => (None, 0, c * h * w),
            Some((s, o)) => (Some(s), o, c * h * w),
        }
    };
    let dst = op.writes();
    let (ds, doff, dlen) = region(dst);
    let ds = ds.ok_or_else(|| Error::invalid("internal: op writes the network input"))?;
    for r in op.reads() {
        let (rs, roff, rlen) = region(r);
        if rs == Some(ds) && roff < doff + dlen && doff < roff + rlen {
            return Err(Error::invalid(
                "internal: overlapping source and destination buffers",
            ));
        }
    }
    let inside = |s: usize, o: usize, len: usize| s < slots.len() && o + len <= slots[s].1;
    if !inside(ds, doff, dlen) {
        return Err(Error::invalid("internal: buffer plan too small"));
    }
    // SAFETY: the region lies inside slot `ds` (checked) and no source region overlaps it.
    let dslice: &mut [f32] = unsafe { std::slice::from_raw_parts_mut(slots[ds].0.add(doff), dlen) };
    let src_slice = |v: Vid| -> Result<&[f32]> {
        let (s, o, len) = region(v);
        match s {
            None => input
                .get(..len)
                .ok_or_else(|| Error::invalid("internal: input smaller than planned")),
            Some(s) if inside(s, o, len) => {
                // SAFETY: inside slot `s`, read-only, disjoint from `dslice`.
                Ok(unsafe { std::slice::from_raw_parts(slots[s].0.add(o), len) })
            }
            Some(_) => Err(Error::invalid("internal: buffer plan too small")),
        }
    };
    match op {
        Op::Conv {
            conv,
            src,
            res,
            act,
            res_after_act,
            ..
        } => {
            let (_, h, w) = plan.shapes[*src];
            let x = src_slice(*src)?;
            let r = res.map(src_slice).transpose()?;
            convs[*conv].forward_with(x, h, w, dslice, r, *act, *res_after_act)?;
        }
        Op::Chain {
            first,
            second,
            src,
            mid,
            act_first,
            act,
            ..
        } => {
            let (_, h, w) = plan.shapes[*src];
            let x = src_slice(*src)?;
            let (c1, c2) = (&convs[*first], &convs[*second]);
            if !c2.forward_chained(c1, x, h, w, *act_first, dslice, *act)? {
                // Not both direct at these sizes: one after the other, `mid` in scratch.
                let (mc, mh, mw) = plan.shapes[*mid];
                scratch.resize(mc * mh * mw, 0.0);
                c1.forward(x, h, w, scratch, None, *act_first)?;
                c2.forward(scratch, mh, mw, dslice, None, *act)?;
            }
        }
        Op::Pool { src, k, .. } => {
            let (c, h, w) = plan.shapes[*src];
            let _s = crate::nn::profile::span(|| format!("maxpool {k}x{k} {c} @{h}x{w}"));
            max_pool_s1(src_slice(*src)?, dslice, c, h, w, *k);
        }
        Op::Up { src, .. } => {
            let (c, h, w) = plan.shapes[*src];
            let _s = crate::nn::profile::span(|| format!("upsample2x {c} @{h}x{w}"));
            upsample2x(src_slice(*src)?, dslice, c, h, w);
        }
        Op::DwConv { dw, src, act, .. } => {
            let (c, h, w) = plan.shapes[*src];
            let l = &dws[*dw];
            let _s = crate::nn::profile::span(|| {
                format!(
                    "dwconv {k}x{k}s{s} {c} @{h}x{w}",
                    k = l.geom.k,
                    s = l.geom.s
                )
            });
            depthwise_conv(
                &l.geom,
                src_slice(*src)?,
                h,
                w,
                &l.weight,
                &l.bias,
                *act,
                dslice,
            );
        }
        Op::Transformer { tr, src, .. } => {
            let (c, h, w) = plan.shapes[*src];
            let _s = crate::nn::profile::span(|| format!("transformer {c} @{h}x{w}"));
            let t = &trs[*tr];
            crate::nn::profile::products("transformer", || t.products(h * w));
            t.forward(src_slice(*src)?, h * w, dslice, scratch)?;
        }
        Op::Add { src, other, .. } => {
            let _s = crate::nn::profile::span(|| "add".to_string());
            let (a, b) = (src_slice(*src)?, src_slice(*other)?);
            dslice
                .par_chunks_mut(1 << 14)
                .zip(a.par_chunks(1 << 14).zip(b.par_chunks(1 << 14)))
                .for_each(|(d, (a, b))| {
                    for ((d, &a), &b) in d.iter_mut().zip(a).zip(b) {
                        *d = a + b;
                    }
                });
        }
        Op::MaxPool { src, dst, k, s, p } => {
            let (c, h, w) = plan.shapes[*src];
            let (_, oh, ow) = plan.shapes[*dst];
            let _s = crate::nn::profile::span(|| format!("maxpool {k}x{k}s{s}p{p} {c} @{h}x{w}"));
            max_pool(src_slice(*src)?, dslice, c, (h, w), (oh, ow), (*k, *s, *p));
        }
        Op::Pad { src, pad, .. } => {
            let (c, h, w) = plan.shapes[*src];
            let _s = crate::nn::profile::span(|| format!("zeropad {c} @{h}x{w}"));
            zero_pad(src_slice(*src)?, dslice, c, h, w, *pad);
        }
        Op::Copy { src, .. } => {
            let _s = crate::nn::profile::span(|| "copy".to_string());
            dslice.copy_from_slice(src_slice(*src)?)
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The candidate threshold: no logit below it has a sigmoid above `conf` (allowing for
    /// the head's sigmoid error), it is as tight as f32 allows, and the ends behave as
    /// `obj > conf` does.
    #[test]
    fn logit_floor_bounds_the_sigmoid() {
        let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
        for conf in [
            1e-5f32, 1e-4, 0.001, 0.01, 0.1, 0.25, 0.45, 0.5, 0.9, 0.99, 0.9999,
        ] {
            let f = logit_floor(conf);
            assert!(f.is_finite(), "conf {conf}");
            // Just below the floor no sigmoid (even with its error) exceeds conf ...
            assert!(
                sig(f as f64) <= conf as f64 - SIGMOID_ERR + 1e-12,
                "conf {conf}: {f}"
            );
            // ... and the floor is the f32 just below the exact logit.
            assert!(
                sig(f.next_up() as f64) > conf as f64 - SIGMOID_ERR,
                "conf {conf}: {f}"
            );
        }
        assert!(logit_floor(f32::NAN).is_nan());
        for conf in [0.0f32, -1.0, 1e-7, f32::NEG_INFINITY] {
            assert_eq!(logit_floor(conf), f32::NEG_INFINITY, "conf {conf}");
        }
        assert!(logit_floor(1.0).is_finite());
        for conf in [1.001f32, 1.5, f32::INFINITY] {
            assert_eq!(logit_floor(conf), f32::INFINITY, "conf {conf}");
        }
    }
}
