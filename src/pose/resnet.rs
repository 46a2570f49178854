//! ResNet-18 in the torchvision layout (`conv1`, `bn1`, `layer{1..4}.{0,1}.{conv1,bn1,conv2,bn2,
//! downsample.{0,1}}`, `fc`), also the layout of the PoseFromShape encoders
//! (`auxiliary/resnet.py`: configurable input channels, base width and fc size).
//!
//! BatchNorm is folded into the convolutions at load time; the residual add and the ReLU after
//! it are fused into the second convolution's store. Any batch size runs as one pass (the 12
//! views of an object are one N=12 batch); activation buffers live in [`ResNetBuffers`] and are
//! reused across calls.

use crate::nn::kernels::Act;
use crate::nn::{Conv2d, Linear, Scope, Tensor, ops};
use crate::{Error, Result};

/// BatchNorm epsilon of torch's default `BatchNorm2d`/`BatchNorm1d`.
pub const BN_EPS: f32 = 1e-5;

/// Shape of a ResNet-18.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ResNetConfig {
    pub in_channels: usize,
    /// Channels of the stem and layer1 (64 in torchvision); layer k has `width << (k-1)`.
    pub width: usize,
    /// Outputs of the final `fc`; `None`: no fc, the pooled `8 * width` features are the output.
    pub fc_out: Option<usize>,
}

impl ResNetConfig {
    /// torchvision's ImageNet classifier.
    pub const IMAGENET: ResNetConfig = ResNetConfig {
        in_channels: 3,
        width: 64,
        fc_out: Some(1000),
    };

    /// Size of the output vector.
    pub fn out_features(&self) -> usize {
        self.fc_out.unwrap_or(8 * self.width)
    }

    /// Read the configuration from the tensor shapes under `s` (`conv1.weight`, `fc.weight`).
    pub fn from_scope(s: &Scope) -> Result<ResNetConfig> {
        let conv1 = s
            .info("conv1.weight")
            .map(|(_, sh)| sh.to_vec())
            .ok_or_else(|| Error::Weights {
                file: s.weights().label().to_string(),
                msg: format!(
                    "tensor '{}conv1.weight' is missing: not a ResNet",
                    prefix_dot(s)
                ),
            })?;
        if conv1.len() != 4 || conv1[2] != 7 || conv1[3] != 7 || conv1[0] == 0 || conv1[1] == 0 {
            return Err(Error::Weights {
                file: s.weights().label().to_string(),
                msg: format!(
                    "tensor '{}conv1.weight' has shape {conv1:?}, expected [width, in_channels, 7, 7]",
                    prefix_dot(s)
                ),
            });
        }
        let fc_out = match s.info("fc.weight") {
            Some((_, sh)) if sh.len() == 2 => Some(sh[0]),
            Some((_, sh)) => {
                return Err(Error::Weights {
                    file: s.weights().label().to_string(),
                    msg: format!(
                        "tensor '{}fc.weight' has shape {sh:?}, expected [out, in]",
                        prefix_dot(s)
                    ),
                });
            }
            None => None,
        };
        Ok(ResNetConfig {
            in_channels: conv1[1],
            width: conv1[0],
            fc_out,
        })
    }
}

fn prefix_dot(s: &Scope) -> String {
    let p = s.prefix();
    if p.is_empty() || p.ends_with('.') {
        p.to_string()
    } else {
        format!("{p}.")
    }
}

struct BasicBlock {
    conv1: Conv2d,
    conv2: Conv2d,
    downsample: Option<Conv2d>,
}

/// A ResNet-18 with folded BatchNorm.
pub struct ResNet18 {
    cfg: ResNetConfig,
    stem: Conv2d,
    blocks: Vec<BasicBlock>,
    fc: Option<Linear>,
}

/// Reusable activation buffers of one ResNet-18 pass.
#[derive(Default)]
pub struct ResNetBuffers {
    a: Tensor,
    b: Tensor,
    t: Tensor,
    d: Tensor,
    pooled: Tensor,
}

impl ResNetBuffers {
    pub fn new() -> Self {
        Self::default()
    }
}

impl ResNet18 {
    /// Load with the configuration read from the shapes under `s`.
    pub fn load(s: &Scope) -> Result<ResNet18> {
        let cfg = ResNetConfig::from_scope(s)?;
        Self::load_config(s, cfg)
    }

    /// Load, checking every tensor against `cfg`.
    pub fn load_config(s: &Scope, cfg: ResNetConfig) -> Result<ResNet18> {
        let w = cfg.width;
        if w == 0 || cfg.in_channels == 0 || cfg.fc_out == Some(0) {
            return Err(Error::invalid(format!(
                "invalid ResNet-18 configuration {cfg:?}"
            )));
        }
        let stem = Conv2d::load_bn(
            &s.scope("conv1"),
            &s.scope("bn1"),
            BN_EPS,
            cfg.in_channels,
            w,
            (7, 7),
            (2, 2),
            (3, 3),
        )?;
        let mut blocks = Vec::with_capacity(8);
        let mut cin = w;
        for li in 0..4 {
            let c = w << li;
            for bi in 0..2 {
                let b = s.scope(&format!("layer{}.{bi}", li + 1));
                let ci = if bi == 0 { cin } else { c };
                let stride = if bi == 0 && li > 0 { 2 } else { 1 };
                let conv1 = Conv2d::load_bn(
                    &b.scope("conv1"),
                    &b.scope("bn1"),
                    BN_EPS,
                    ci,
                    c,
                    (3, 3),
                    (stride, stride),
                    (1, 1),
                )?;
                let conv2 = Conv2d::load_bn(
                    &b.scope("conv2"),
                    &b.scope("bn2"),
                    BN_EPS,
                    c,
                    c,
                    (3, 3),
                    (1, 1),
                    (1, 1),
                )?;
                let downsample = if stride != 1 || ci != c {
                    Some(Conv2d::load_bn(
                        &b.scope("downsample.0"),
                        &b.scope("downsample.1"),
                        BN_EPS,
                        ci,
                        c,
                        (1, 1),
                        (stride, stride),
                        (0, 0),
                    )?)
                } else {
                    None
                };
                blocks.push(BasicBlock {
                    conv1,
                    conv2,
                    downsample,
                });
            }
            cin = c;
        }
        let fc = match cfg.fc_out {
            Some(n) => Some(Linear::load(&s.scope("fc"), 8 * w, n)?),
            None => None,
        };
        Ok(ResNet18 {
            cfg,
            stem,
            blocks,
            fc,
        })
    }

    pub fn config(&self) -> ResNetConfig {
        self.cfg
    }

    /// Length of the output vector per sample.
    pub fn out_features(&self) -> usize {
        self.cfg.out_features()
    }

    /// Multiply-adds x 2 of one pass over an `h x w` input (per sample), for GFLOP/s reports.
    pub fn flops(&self, h: usize, w: usize) -> Result<f64> {
        let mut f = 0.0;
        let conv_flops = |c: &Conv2d, h: usize, w: usize| -> Result<(f64, usize, usize)> {
            let (oh, ow) = c.out_hw(h, w)?;
            let g = c.geom();
            Ok((
                2.0 * (g.out_c * g.in_c * g.kh * g.kw * oh * ow) as f64,
                oh,
                ow,
            ))
        };
        let (s, oh, ow) = conv_flops(&self.stem, h, w)?;
        f += s;
        let (mut h, mut w) = ((oh + 2 - 3) / 2 + 1, (ow + 2 - 3) / 2 + 1);
        for b in &self.blocks {
            let (f1, oh, ow) = conv_flops(&b.conv1, h, w)?;
            let (f2, _, _) = conv_flops(&b.conv2, oh, ow)?;
            f += f1 + f2;
            if let Some(d) = &b.downsample {
                f += conv_flops(d, h, w)?.0;
            }
            h = oh;
            w = ow;
        }
        if let Some(fc) = &self.fc {
            f += 2.0 * (fc.in_features() * fc.out_features()) as f64;
        }
        Ok(f)
    }

    /// `x` `[N, in_channels, H, W]` -> `out` `[N, out_features]`.
    pub fn forward(&self, x: &Tensor, bufs: &mut ResNetBuffers, out: &mut Tensor) -> Result<()> {
        crate::runtime::hot(|| self.forward_pass(x, bufs, out))
    }

    fn forward_pass(&self, x: &Tensor, bufs: &mut ResNetBuffers, out: &mut Tensor) -> Result<()> {
        let (n, c, h, w) = x.dims4()?;
        if c != self.cfg.in_channels {
            return Err(Error::shape(
                "ResNet-18 input channels",
                self.cfg.in_channels,
                c,
            ));
        }
        if n == 0 || h < 2 || w < 2 {
            return Err(Error::invalid(format!(
                "ResNet-18 input {:?} is empty or too small",
                x.shape()
            )));
        }
        let ResNetBuffers { a, b, t, d, pooled } = bufs;
        self.stem.forward(x, t, Act::Relu)?;
        {
            let _s = crate::nn::profile::span(|| "maxpool 3x3s2".into());
            ops::max_pool2d(t, a, 3, 2, 1)?;
        }
        let (mut cur, mut next) = (a, b);
        for blk in &self.blocks {
            blk.conv1.forward(cur, t, Act::Relu)?;
            match &blk.downsample {
                Some(ds) => {
                    ds.forward(cur, d, Act::None)?;
                    blk.conv2.forward_residual(t, d, next, Act::Relu, false)?;
                }
                None => blk.conv2.forward_residual(t, cur, next, Act::Relu, false)?,
            }
            std::mem::swap(&mut cur, &mut next);
        }
        let _s = crate::nn::profile::span(|| "avgpool + fc".into());
        match &self.fc {
            Some(fc) => {
                ops::adaptive_avg_pool_1x1(cur, pooled)?;
                fc.forward(pooled, out, Act::None)?;
            }
            None => {
                ops::adaptive_avg_pool_1x1(cur, out)?;
                let f = 8 * self.cfg.width;
                out.reshape(&[n, f])?;
            }
        }
        Ok(())
    }
}
