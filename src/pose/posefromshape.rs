//! PoseFromShape (Xiao et al., BMVC 2019), the reference `PoseEstimator`:
//!
//! ```text
//! image [N,3,224,224] -> ResNet-18 (fc -> img_feature_dim, 1024) ---------------------+
//! shape: MultiView: K views [K,3,H,W] -> one shared ResNet-18 (fc -> F) -> [K*F]      |
//!        PointCloud: [3,P] -> Conv1d 3-64-128-F (BN, ReLU; no ReLU last) -> max -> [F] |
//! concat (shape first, then image) -> Linear-BN-ReLU 800 -> 400 -> 200 -> six heads
//!   cls_azi (24), cls_ele (12), cls_inp (24), reg_azi, reg_ele, reg_inp
//! ```
//!
//! Every size (features, views, bins) is read from the checkpoint's shapes. The shape
//! features depend only on the object and the shape encoder: compute them once per object
//! ([`PoseFromShape::shape_features_from_views`], cached by [`super::cache::ShapeCache`]); a
//! pose query is then one image-encoder pass plus the MLP ([`PoseFromShape::estimate`]).

use super::decode::{BinLayout, HeadOutputs, Pose, decode};
use super::pointcloud::{PointCloudBuffers, PointCloudEncoder};
use super::preprocess::image_tensor_into;
use super::resnet::{BN_EPS, ResNet18, ResNetBuffers};
use super::views::views_tensor_into;
use crate::nn::kernels::Act;
use crate::nn::{Linear, Tensor, Weights};
use crate::{Error, Result};
use image::RgbImage;

/// Views per pass of the shared view encoder (see [`PoseFromShape::shape_features_from_tensor`]).
pub const VIEW_BATCH: usize = 6;

/// Shape representation the checkpoint was trained with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum ShapeEncoderKind {
    MultiView,
    PointCloud,
}

#[allow(clippy::large_enum_variant)]
enum ShapeEncoder {
    MultiView(Box<ResNet18>),
    PointCloud(PointCloudEncoder),
}

/// Sizes of a loaded network.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PoseConfig {
    pub encoder: ShapeEncoderKind,
    pub img_feature_dim: usize,
    /// Features per view (MultiView) or of the point cloud.
    pub shape_feature_dim: usize,
    /// Views per object (MultiView; 1 for PointCloud).
    pub view_num: usize,
    pub azi_classes: usize,
    pub ele_classes: usize,
    pub inp_classes: usize,
    pub bin_size: f32,
}

impl PoseConfig {
    /// Length of the shape feature vector the MLP takes.
    pub fn shape_len(&self) -> usize {
        self.shape_feature_dim * self.view_num
    }
}

/// Shape features of one object, tagged with the shape encoder that made them.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapeFeatures {
    /// `view_num * feature_dim` values, view-major (view 0's features first).
    pub data: Vec<f32>,
    pub view_num: usize,
    pub feature_dim: usize,
    /// [`PoseFromShape::encoder_id`] of the network that computed them; 0: unknown (raw).
    pub encoder_id: u64,
}

impl ShapeFeatures {
    /// Features computed elsewhere (checked only for size when used).
    pub fn from_raw(data: Vec<f32>, view_num: usize, feature_dim: usize) -> Result<ShapeFeatures> {
        if view_num.checked_mul(feature_dim) != Some(data.len()) || data.is_empty() {
            return Err(Error::shape(
                "shape features",
                format!("{view_num} x {feature_dim}"),
                data.len(),
            ));
        }
        Ok(ShapeFeatures {
            data,
            view_num,
            feature_dim,
            encoder_id: 0,
        })
    }
}

/// Reusable buffers of all PoseFromShape passes.
#[derive(Default)]
pub struct PoseWorkspace {
    res: ResNetBuffers,
    pc: PointCloudBuffers,
    views: Tensor,
    chunk: Tensor,
    image: Tensor,
    img_feat: Tensor,
    shape_out: Tensor,
    cat: Tensor,
    h1: Tensor,
    h2: Tensor,
    heads: Tensor,
}

impl PoseWorkspace {
    pub fn new() -> Self {
        Self::default()
    }
}

/// A loaded PoseFromShape network.
pub struct PoseFromShape {
    cfg: PoseConfig,
    img: ResNet18,
    shape: ShapeEncoder,
    mlp: [Linear; 3],
    /// The six heads fused into one Linear (outputs in the reference order).
    heads: Linear,
    layout: BinLayout,
    encoder_id: u64,
}

fn werr(w: &Weights, msg: impl std::fmt::Display) -> Error {
    Error::Weights {
        file: w.label().to_string(),
        msg: msg.to_string(),
    }
}

fn shape2(w: &Weights, name: &str) -> Result<(usize, usize)> {
    match w.info(name) {
        Some((_, s)) if s.len() == 2 => Ok((s[0], s[1])),
        Some((_, s)) => Err(werr(
            w,
            format!("tensor '{name}' has shape {s:?}, expected 2 dimensions"),
        )),
        None => Err(werr(
            w,
            format!("tensor '{name}' is missing: not a PoseFromShape checkpoint"),
        )),
    }
}

/// 64-bit FNV-1a over the names, shapes and values of the tensors under `prefix`.
fn content_id(w: &Weights, prefix: &str) -> Result<u64> {
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    let mut eat = |x: u64| {
        h ^= x;
        h = h.wrapping_mul(0x0100_0000_01B3);
    };
    let mut names: Vec<&str> = w
        .names()
        .into_iter()
        .filter(|n| n.starts_with(prefix))
        .collect();
    names.sort_unstable();
    for n in names {
        for b in n.bytes() {
            eat(b as u64);
        }
        let (shape, data) = w.get_any(n)?;
        for d in shape {
            eat(d as u64);
        }
        for v in data {
            eat(v.to_bits() as u64);
        }
    }
    Ok(h.max(1))
}

impl PoseFromShape {
    /// Load from converted weights (`tools/export_weights.py posefromshape`); a `module.`
    /// prefix left in the names is accepted.
    pub fn load(w: &Weights) -> Result<PoseFromShape> {
        let p = if w.contains("img_encoder.conv1.weight") {
            ""
        } else if w.contains("module.img_encoder.conv1.weight") {
            "module."
        } else {
            return Err(werr(
                w,
                "no 'img_encoder.conv1.weight': not a PoseFromShape checkpoint (convert it with \
                 tools/export_weights.py posefromshape)",
            ));
        };
        let img = ResNet18::load(&w.scope(&format!("{p}img_encoder")))?;
        let img_dim = img
            .config()
            .fc_out
            .ok_or_else(|| werr(w, format!("tensor '{p}img_encoder.fc.weight' is missing")))?;
        let (shape, encoder, shape_dim, sprefix) =
            if w.contains(&format!("{p}shape_encoder.render_encoder.conv1.weight")) {
                let sp = format!("{p}shape_encoder.render_encoder");
                let net = ResNet18::load(&w.scope(&sp))?;
                let d = net
                    .config()
                    .fc_out
                    .ok_or_else(|| werr(w, format!("tensor '{sp}.fc.weight' is missing")))?;
                (
                    ShapeEncoder::MultiView(Box::new(net)),
                    ShapeEncoderKind::MultiView,
                    d,
                    sp,
                )
            } else if w.contains(&format!("{p}shape_encoder.conv1.weight")) {
                let sp = format!("{p}shape_encoder");
                let enc = PointCloudEncoder::load(&w.scope(&sp))?;
                let d = enc.feature_dim();
                (
                    ShapeEncoder::PointCloud(enc),
                    ShapeEncoderKind::PointCloud,
                    d,
                    sp,
                )
            } else {
                return Err(werr(
                    w,
                    format!(
                        "no shape encoder ('{p}shape_encoder.render_encoder.*' for MultiView or \
                     '{p}shape_encoder.conv1.*' for PointCloud)"
                    ),
                ));
            };
        let (h1, fin) = shape2(w, &format!("{p}compress.0.weight"))?;
        let view_num = match encoder {
            ShapeEncoderKind::MultiView => {
                if fin <= img_dim || (fin - img_dim) % shape_dim != 0 {
                    return Err(werr(
                        w,
                        format!(
                            "compress.0 takes {fin} features: not {img_dim} image features plus a whole number \
                             of {shape_dim}-feature views"
                        ),
                    ));
                }
                (fin - img_dim) / shape_dim
            }
            ShapeEncoderKind::PointCloud => {
                if fin != img_dim + shape_dim {
                    return Err(werr(
                        w,
                        format!(
                            "compress.0 takes {fin} features, expected {img_dim} + {shape_dim}"
                        ),
                    ));
                }
                1
            }
        };
        let (h2, _) = shape2(w, &format!("{p}compress.3.weight"))?;
        let (h3, _) = shape2(w, &format!("{p}compress.6.weight"))?;
        let lb = |i: usize, fi: usize, fo: usize| {
            Linear::load_bn(
                &w.scope(&format!("{p}compress.{i}")),
                &w.scope(&format!("{p}compress.{}", i + 1)),
                BN_EPS,
                fi,
                fo,
            )
        };
        let mlp = [lb(0, fin, h1)?, lb(3, h1, h2)?, lb(6, h2, h3)?];
        let mut classes = [0usize; 3];
        for (i, a) in ["azi", "ele", "inp"].iter().enumerate() {
            classes[i] = shape2(w, &format!("{p}fc_cls_{a}.weight"))?.0;
        }
        let layout = BinLayout::new(classes[0], classes[1], classes[2]).map_err(|e| werr(w, e))?;
        let mut hw = Vec::new();
        let mut hb = Vec::new();
        for kind in ["cls", "reg"] {
            for (i, a) in ["azi", "ele", "inp"].iter().enumerate() {
                let s = w.scope(&format!("{p}fc_{kind}_{a}"));
                hw.extend(s.get("weight", &[classes[i], h3])?);
                hb.extend(s.get("bias", &[classes[i]])?);
            }
        }
        let nh = hb.len();
        let heads = Linear::new(hw, Some(hb), h3, nh)?;
        let cfg = PoseConfig {
            encoder,
            img_feature_dim: img_dim,
            shape_feature_dim: shape_dim,
            view_num,
            azi_classes: classes[0],
            ele_classes: classes[1],
            inp_classes: classes[2],
            bin_size: layout.bin_size,
        };
        let encoder_id = content_id(w, &sprefix)?;
        Ok(PoseFromShape {
            cfg,
            img,
            shape,
            mlp,
            heads,
            layout,
            encoder_id,
        })
    }

    /// Open and load a `.safetensors` file.
    pub fn open(path: impl AsRef<std::path::Path>) -> Result<PoseFromShape> {
        Self::load(&Weights::open(path)?)
    }

    pub fn config(&self) -> &PoseConfig {
        &self.cfg
    }

    pub fn layout(&self) -> &BinLayout {
        &self.layout
    }

    /// Identity of the shape encoder's weights (a hash of their contents): shape features
    /// are only valid for the encoder that computed them.
    pub fn encoder_id(&self) -> u64 {
        self.encoder_id
    }

    /// The image encoder (a ResNet-18 with `img_feature_dim` outputs).
    pub fn image_encoder(&self) -> &ResNet18 {
        &self.img
    }

    /// The MultiView shape encoder's ResNet-18, if this is a MultiView network.
    pub fn view_encoder(&self) -> Option<&ResNet18> {
        match &self.shape {
            ShapeEncoder::MultiView(n) => Some(n),
            ShapeEncoder::PointCloud(_) => None,
        }
    }

    fn tag(&self, data: Vec<f32>) -> ShapeFeatures {
        ShapeFeatures {
            data,
            view_num: self.cfg.view_num,
            feature_dim: self.cfg.shape_feature_dim,
            encoder_id: self.encoder_id,
        }
    }

    /// Shape features from a `[K, 3, H, W]` tensor of views (already /255), run through the
    /// shared ResNet-18 in batches of [`VIEW_BATCH`].
    pub fn shape_features_from_tensor(
        &self,
        views: &Tensor,
        ws: &mut PoseWorkspace,
    ) -> Result<ShapeFeatures> {
        let net = match &self.shape {
            ShapeEncoder::MultiView(n) => n,
            ShapeEncoder::PointCloud(_) => {
                return Err(Error::invalid(
                    "this checkpoint has a PointCloud shape encoder: give it points, not rendered views",
                ));
            }
        };
        let (k, _, _, _) = views.dims4()?;
        if k != self.cfg.view_num {
            return Err(Error::invalid(format!(
                "the shape encoder takes {} views, got {k}",
                self.cfg.view_num
            )));
        }
        let (_, c, h, w) = views.dims4()?;
        let per = c * h * w;
        let f = net.out_features();
        let mut data = Vec::with_capacity(k * f);
        // The views go through the shared encoder VIEW_BATCH at a time: the small maps of
        // layer4 (7x7) then run as one product over all views' pixels (`Im2colT`), while
        // the large early activations of a batch of 6 still mostly stay in cache
        // (measured, 12 views, 2 threads: 129 ms one by one, 125 ms in pairs, 112 ms in
        // sixes, 110 ms all 12 at once at twice the activation memory of 6).
        for start in (0..k).step_by(VIEW_BATCH) {
            let n = VIEW_BATCH.min(k - start);
            ws.chunk.resize(&[n, c, h, w]);
            ws.chunk
                .data_mut()
                .copy_from_slice(&views.data()[start * per..(start + n) * per]);
            net.forward(&ws.chunk, &mut ws.res, &mut ws.shape_out)?;
            data.extend_from_slice(ws.shape_out.data());
        }
        Ok(self.tag(data))
    }

    /// Shape features from the rendered views (e.g. [`super::views::load_views_dir`] or the
    /// renderer's output picked with [`super::views::pick_reference_views`]).
    pub fn shape_features_from_views(
        &self,
        views: &[RgbImage],
        ws: &mut PoseWorkspace,
    ) -> Result<ShapeFeatures> {
        if matches!(self.shape, ShapeEncoder::PointCloud(_)) {
            return Err(Error::invalid(
                "this checkpoint has a PointCloud shape encoder: give it points, not rendered views",
            ));
        }
        let mut t = std::mem::take(&mut ws.views);
        let r = views_tensor_into(views, self.cfg.view_num, &mut t)
            .and_then(|_| self.shape_features_from_tensor(&t, ws));
        ws.views = t;
        r
    }

    /// Shape features from a point cloud `[1, 3, P]` (see [`super::pointcloud::prepare_points`]).
    pub fn shape_features_from_points(
        &self,
        points: &Tensor,
        ws: &mut PoseWorkspace,
    ) -> Result<ShapeFeatures> {
        match &self.shape {
            ShapeEncoder::PointCloud(enc) => {
                if points.shape().len() == 3 && points.shape()[0] != 1 {
                    return Err(Error::invalid("one point cloud per object ([1, 3, P])"));
                }
                enc.forward(points, &mut ws.pc, &mut ws.shape_out)?;
                Ok(self.tag(ws.shape_out.data().to_vec()))
            }
            ShapeEncoder::MultiView(_) => Err(Error::invalid(
                "this checkpoint has a MultiView shape encoder: give it rendered views, not points",
            )),
        }
    }

    fn check_shape(&self, s: &ShapeFeatures) -> Result<()> {
        if s.data.len() != self.cfg.shape_len() || s.view_num * s.feature_dim != s.data.len() {
            return Err(Error::invalid(format!(
                "shape features of {} x {} = {} values do not fit this network, whose MLP takes {} x {} = {} \
                 (were they computed with a checkpoint of another feature size?)",
                s.view_num,
                s.feature_dim,
                s.data.len(),
                self.cfg.view_num,
                self.cfg.shape_feature_dim,
                self.cfg.shape_len()
            )));
        }
        if s.encoder_id != 0 && s.encoder_id != self.encoder_id {
            return Err(Error::invalid(format!(
                "shape features were computed by another shape encoder (weights id {:016x}, this network's is {:016x})",
                s.encoder_id, self.encoder_id
            )));
        }
        Ok(())
    }

    /// The six raw heads for a batch of preprocessed images `[N, 3, H, W]` sharing one shape.
    pub fn heads(
        &self,
        image: &Tensor,
        shape: &ShapeFeatures,
        ws: &mut PoseWorkspace,
    ) -> Result<Vec<HeadOutputs>> {
        self.check_shape(shape)?;
        let (n, c, _, _) = image.dims4()?;
        if c != 3 {
            return Err(Error::shape("PoseFromShape image channels", 3, c));
        }
        self.img.forward(image, &mut ws.res, &mut ws.img_feat)?;
        let sl = shape.data.len();
        let il = self.cfg.img_feature_dim;
        ws.cat.resize(&[n, sl + il]);
        {
            let cat = ws.cat.data_mut();
            let f = ws.img_feat.data();
            for i in 0..n {
                let row = &mut cat[i * (sl + il)..(i + 1) * (sl + il)];
                row[..sl].copy_from_slice(&shape.data);
                row[sl..].copy_from_slice(&f[i * il..(i + 1) * il]);
            }
        }
        self.mlp[0].forward(&ws.cat, &mut ws.h1, Act::Relu)?;
        self.mlp[1].forward(&ws.h1, &mut ws.h2, Act::Relu)?;
        self.mlp[2].forward(&ws.h2, &mut ws.h1, Act::Relu)?;
        self.heads.forward(&ws.h1, &mut ws.heads, Act::None)?;
        let (a, e, p) = (
            self.cfg.azi_classes,
            self.cfg.ele_classes,
            self.cfg.inp_classes,
        );
        let per = 2 * (a + e + p);
        let d = ws.heads.data();
        Ok((0..n)
            .map(|i| {
                let r = &d[i * per..(i + 1) * per];
                let mut o = 0;
                let mut take = |k: usize| {
                    let v = r[o..o + k].to_vec();
                    o += k;
                    v
                };
                HeadOutputs {
                    cls_azi: take(a),
                    cls_ele: take(e),
                    cls_inp: take(p),
                    reg_azi: take(a),
                    reg_ele: take(e),
                    reg_inp: take(p),
                }
            })
            .collect())
    }

    /// Decoded pose of one preprocessed image `[1, 3, 224, 224]`.
    pub fn predict(
        &self,
        image: &Tensor,
        shape: &ShapeFeatures,
        ws: &mut PoseWorkspace,
        top_k: usize,
    ) -> Result<Pose> {
        let (n, _, _, _) = image.dims4()?;
        if n != 1 {
            return Err(Error::invalid(format!(
                "predict takes one image, got a batch of {n}"
            )));
        }
        let h = self.heads(image, shape, ws)?;
        decode(&h[0], &self.layout, top_k)
    }

    /// The pose query: crop `bbox` of `img` (the whole image when `None`), preprocess as the
    /// reference, one image-encoder pass + the MLP, decode.
    pub fn estimate(
        &self,
        img: &RgbImage,
        bbox: Option<[f64; 4]>,
        shape: &ShapeFeatures,
        ws: &mut PoseWorkspace,
        top_k: usize,
    ) -> Result<Pose> {
        self.check_shape(shape)?;
        let mut t = std::mem::take(&mut ws.image);
        let r =
            image_tensor_into(img, bbox, &mut t).and_then(|_| self.predict(&t, shape, ws, top_k));
        ws.image = t;
        r
    }
}
