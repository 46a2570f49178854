//! Layers with weights: [`Conv2d`] and [`Linear`], with eval-mode BatchNorm folded in at
//! load time. Weights are packed once for the GEMM; `forward` reuses the output buffer and
//! pooled scratch buffers, so after the first run a call allocates only small index tables.

use super::conv::{self, ConvGeom};
use super::kernels::{self, Act, Epilogue, PackedA};
use super::tensor::Tensor;
use super::weights::Scope;
use crate::{Error, Result, tuning};
use rayon::prelude::*;
use std::cell::RefCell;

thread_local! {
    static SMALL_SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Run `f` with a scratch buffer of `len` floats (reused across calls, contents
/// unspecified, 64-byte aligned), taken from the process-wide pool the GEMMs' packing
/// buffers share (`kernels::pack`). Concurrent and nested calls (rayon work stealing) get
/// separate buffers. (Per thread, every worker that once ran a forward pass kept the
/// largest layer's buffer: 2 x 7.7 MB for YOLOv5s at 640 on 2 threads.)
pub(crate) fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    kernels::with_pooled(len, f)
}

#[inline(always)]
fn with_slot<R>(
    slot: &'static std::thread::LocalKey<RefCell<Vec<f32>>>,
    len: usize,
    f: impl FnOnce(&mut [f32]) -> R,
) -> R {
    let mut buf = slot.with(|s| std::mem::take(&mut *s.borrow_mut()));
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    let r = f(&mut buf[..len]);
    slot.with(|s| {
        let mut s = s.borrow_mut();
        if s.capacity() < buf.capacity() {
            *s = buf;
        }
    });
    r
}

/// A second, separate per-thread scratch for the small buffers of per-channel tasks that run
/// inside a [`with_scratch`] section.
#[inline(always)]
pub(crate) fn with_small_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    with_slot(&SMALL_SCRATCH, len, f)
}

/// How a [`Conv2d`] computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvAlgo {
    /// 1x1 stride 1 pad 0: GEMM on the NCHW plane.
    Direct1x1,
    /// Implicit im2col: one GEMM whose B rows are produced while packing (any shape).
    Im2col,
    /// Direct: one GEMM reading the zero-padded, phase-split input in place (any shape).
    Direct,
    /// Small images: im2col, then pixels as the GEMM's rows against the transposed
    /// weights (any shape).
    Im2colT,
    /// im2col materialised in a scratch buffer, then one GEMM (any shape).
    Im2colExplicit,
    /// Winograd F(4x4, 3x3) (3x3 stride 1 only).
    WinogradF43,
    /// Winograd F(2x2, 3x3) with the tiles as the GEMMs' rows (3x3 stride 1; small maps).
    WinogradF23T,
    /// Winograd F(4x4, 3x3) with the tiles as the GEMMs' rows (3x3 stride 1; small maps).
    WinogradF43T,
    /// Winograd F(4x4, 3x3) for 3x3 stride 2 pad 1 by polyphase decomposition (36 GEMMs,
    /// 1.78x fewer multiplies).
    WinogradS2,
}

impl ConvAlgo {
    pub const ALL: [ConvAlgo; 9] = [
        ConvAlgo::Direct1x1,
        ConvAlgo::Im2col,
        ConvAlgo::Direct,
        ConvAlgo::Im2colT,
        ConvAlgo::Im2colExplicit,
        ConvAlgo::WinogradF43,
        ConvAlgo::WinogradF23T,
        ConvAlgo::WinogradF43T,
        ConvAlgo::WinogradS2,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ConvAlgo::Direct1x1 => "direct_1x1",
            ConvAlgo::Im2col => "im2col",
            ConvAlgo::Direct => "direct",
            ConvAlgo::Im2colT => "im2col_t",
            ConvAlgo::Im2colExplicit => "im2col_explicit",
            ConvAlgo::WinogradF43 => "winograd_f43",
            ConvAlgo::WinogradF23T => "winograd_f23_t",
            ConvAlgo::WinogradF43T => "winograd_f43_t",
            ConvAlgo::WinogradS2 => "winograd_s2",
        }
    }

    /// Parse a name as printed by [`ConvAlgo::name`].
    pub fn parse(s: &str) -> Result<ConvAlgo> {
        Ok(match s {
            "direct_1x1" => ConvAlgo::Direct1x1,
            "im2col" => ConvAlgo::Im2col,
            "direct" => ConvAlgo::Direct,
            "im2col_t" => ConvAlgo::Im2colT,
            "im2col_explicit" => ConvAlgo::Im2colExplicit,
            "winograd_f43" => ConvAlgo::WinogradF43,
            "winograd_f23_t" => ConvAlgo::WinogradF23T,
            "winograd_f43_t" => ConvAlgo::WinogradF43T,
            "winograd_s2" => ConvAlgo::WinogradS2,
            _ => {
                return Err(Error::invalid(format!(
                    "unknown conv algorithm '{s}' (direct_1x1, im2col, direct, im2col_t, im2col_explicit, winograd_f43, winograd_f23_t, winograd_f43_t, winograd_s2)"
                )));
            }
        })
    }

    /// Whether this algorithm can compute `g`.
    pub fn supports(self, g: &ConvGeom) -> bool {
        match self {
            ConvAlgo::Direct1x1 => g.is_pointwise(),
            ConvAlgo::Im2col | ConvAlgo::Im2colExplicit | ConvAlgo::Direct | ConvAlgo::Im2colT => {
                true
            }
            ConvAlgo::WinogradF43 | ConvAlgo::WinogradF23T | ConvAlgo::WinogradF43T => {
                g.kh == 3 && g.kw == 3 && g.sh == 1 && g.sw == 1
            }
            ConvAlgo::WinogradS2 => conv::winograd_s2::WinogradS2::supports(g),
        }
    }

    /// The default choice for `g` at load time: Winograd for 3x3 stride-1 layers with at
    /// least [`WINOGRAD_MIN_CHANNELS`] channels each side, where its transforms pay off (its
    /// transformed weights never kept, see [`WINOGRAD_WHOLE_MAX_BYTES`]); the direct
    /// implicit GEMM otherwise. Per call, [`ConvAlgo::pick`] refines it with the image size.
    pub fn auto(g: &ConvGeom) -> ConvAlgo {
        let wmin = tuning::WINOGRAD_MIN_CHANNELS.get();
        if g.is_pointwise() {
            ConvAlgo::Direct1x1
        } else if ConvAlgo::WinogradF43.supports(g) && g.in_c >= wmin && g.out_c >= wmin {
            ConvAlgo::WinogradF43
        } else if ConvAlgo::WinogradS2.supports(g)
            && g.in_c >= tuning::WINOGRAD_S2_MIN_CHANNELS.get()
        {
            ConvAlgo::WinogradS2
        } else {
            ConvAlgo::Direct
        }
    }

    /// The algorithm an automatically configured layer (load-time choice `chosen`) runs for
    /// an `oh x ow` output: a Winograd layer runs with the tiles as the GEMMs'
    /// rows on maps of at most [`WINOGRAD_T_MAX_TILES`] 4x4 tiles (F(2,3) on at most 4);
    /// other layers with outputs of at most [`SMALL_IMAGE_PIXELS`] pixels run
    /// [`ConvAlgo::Im2colT`]; a stride-2 Winograd layer runs `direct` on maps of fewer than
    /// [`WINOGRAD_S2_MIN_TILES`] or more than [`WINOGRAD_S2_MAX_TILES`] tiles. Under the
    /// low-memory policy the tiles-as-rows forms, whose transformed weights are kept, are not
    /// used: F(4,3) with its weights transformed per call instead, or on at most 4 tiles
    /// [`ConvAlgo::Im2colT`] (`W^T`, 1x the weights).
    /// Measured per layer with `twinchange bench conv --algo ...`.
    pub fn pick(chosen: ConvAlgo, oh: usize, ow: usize) -> ConvAlgo {
        if chosen == ConvAlgo::WinogradF43 {
            let tiles = oh.div_ceil(4) * ow.div_ceil(4);
            let t_algo = match tiles {
                t if t <= 4 => ConvAlgo::WinogradF23T,
                t if t <= tuning::WINOGRAD_T_MAX_TILES.get() => ConvAlgo::WinogradF43T,
                _ => return ConvAlgo::WinogradF43,
            };
            if crate::runtime::low_memory() {
                return if tiles <= 4 {
                    ConvAlgo::Im2colT
                } else {
                    ConvAlgo::WinogradF43
                };
            }
            return t_algo;
        }
        if oh * ow <= SMALL_IMAGE_PIXELS {
            return ConvAlgo::Im2colT;
        }
        let tiles = oh.div_ceil(4) * ow.div_ceil(4);
        if chosen == ConvAlgo::WinogradS2
            && !(tuning::WINOGRAD_S2_MIN_TILES.get()..=tuning::WINOGRAD_S2_MAX_TILES.get())
                .contains(&tiles)
        {
            return ConvAlgo::Direct;
        }
        chosen
    }
}

/// Fold eval-mode BatchNorm `y = gamma * (x - mean) / sqrt(var + eps) + beta` into the
/// preceding affine layer with `rows` output channels of `per_row` weights each.
fn fold_bn(
    weight: &mut [f32],
    bias: &mut [f32],
    per_row: usize,
    bn: &Scope,
    eps: f32,
    rows: usize,
) -> Result<()> {
    let gamma = bn.get("weight", &[rows])?;
    let beta = bn.get("bias", &[rows])?;
    let mean = bn.get("running_mean", &[rows])?;
    let var = bn.get("running_var", &[rows])?;
    for o in 0..rows {
        if var[o] + eps < 0.0 || !(var[o] + eps).is_finite() {
            return Err(Error::Weights {
                file: bn.weights().label().to_string(),
                msg: format!(
                    "tensor '{}.running_var'[{o}] = {} (+ eps {eps}) is not a valid variance",
                    bn.prefix(),
                    var[o]
                ),
            });
        }
        let s = gamma[o] / (var[o] + eps).sqrt();
        for v in &mut weight[o * per_row..(o + 1) * per_row] {
            *v *= s;
        }
        bias[o] = (bias[o] - mean[o]) * s + beta[o];
    }
    Ok(())
}

/// 2-D convolution (groups 1, dilation 1, zero padding, any kernel/stride/padding).
#[derive(Clone, Debug)]
pub struct Conv2d {
    geom: ConvGeom,
    /// The weights `[out_c, in_c*kh*kw]` (BN folded), packed for the GEMM: the only copy
    /// kept besides an algorithm's own transformed form.
    packed: PackedA,
    bias: Option<Vec<f32>>,
    algo: ConvAlgo,
    /// `W^T` packed as a B operand, for [`ConvAlgo::Im2colT`]; built at first use.
    wt: std::sync::OnceLock<kernels::PackedB>,
    /// Transformed weights for [`ConvAlgo::WinogradF23T`] / [`ConvAlgo::WinogradF43T`];
    /// built at first use.
    wino_t: [std::sync::OnceLock<conv::winograd_t::WinogradT>; 2],
    /// Implicit-im2col row table.
    taps: Vec<conv::im2col::Tap>,
    /// The algorithm was chosen automatically: per call, [`ConvAlgo::pick`] refines it for
    /// the output size.
    auto: bool,
}

/// F(4,3) layers never keep transformed weights (36 matrices, 4x the layer's own): a layer
/// whose `U` takes at most this many bytes (64->64: 0.59 MB) makes it whole at the start of
/// each call into a pooled scratch buffer (about 0.03 ms for 64->64); larger ones make it per block
/// inside the GEMMs (streamed, see [`conv::winograd_f43::WinogradF43::new`]). YOLOv5s at 640:
/// 61.4 -> 29.0 MB of weights held, at the same speed within the noise of the machine it
/// was measured on. [`tuning::WINOGRAD_WHOLE_MAX`] (`TWINCHANGE_WINOGRAD_WHOLE_MAX`, bytes)
/// overrides it,
/// for measurements.
pub const WINOGRAD_WHOLE_MAX_BYTES: usize = 1 << 20;

/// 3x3 stride-1 layers with at least this many input and output channels run Winograd
/// F(4,3) under the automatic choice. Measured (interleaved minima, `twinchange --threads 2
/// bench conv --case bottleneck_3x3 --algo direct|winograd_f43`, Intel Xeon VM): 32->32 on
/// 80x80 0.35 ms vs 0.67 direct, on 160x160 1.48 vs 1.73; 16->16 on 160x160 0.57 vs 0.44
/// direct. [`tuning::WINOGRAD_MIN_CHANNELS`] (`TWINCHANGE_WINOGRAD_MIN_CHANNELS`) overrides it,
/// for measurements.
pub const WINOGRAD_MIN_CHANNELS: usize = 32;

/// 3x3 stride-2 (pad 1) layers with at least this many input channels run
/// [`ConvAlgo::WinogradS2`] under the automatic choice (on maps of
/// [`WINOGRAD_S2_MIN_TILES`] to [`WINOGRAD_S2_MAX_TILES`] tiles). Measured (interleaved minima, `twinchange --threads 1|2
/// bench conv --case yolov5s_conv3x3s2 --act silu --rotate 4 --algo direct|winograd_s2`, Zen 3
/// VM): 128->256 and 128->128 on 80x80, 256->512 and 256->256 on 40x40 0.71-0.83x of direct;
/// 64->128 on 160x160 1.03x (and its direct form chains to the 1x1 before it), yolov5n's
/// 64->128 on 80x80 0.93-0.97x, 32->64 on 320x320 1.26-1.49x. 64-channel inputs joined in
/// session 23 (the 160x160 one is past [`WINOGRAD_S2_MAX_TILES`] and stays direct anyway):
/// Zen 2 VM, 2 threads, three interleaved rounds, medians (`bench conv --case
/// resnet18_layer2_conv3x3s2 --act relu --rotate 4 --algo direct|winograd_s2`) 0.80-0.98 ms
/// vs 0.92-1.03 direct, (`--case yolov5n_conv3x3s2_64to128 --act silu`) 1.50-1.77 vs
/// 1.73-1.93; inside yolov5n (`bench yolo --weights yolov5n.safetensors --profile` with
/// `TWINCHANGE_WINOGRAD_S2_MIN_CHANNELS=64|128`) 1.62 vs 1.90-2.11 ms, its 64->64 on 80x80
/// 1.00-1.03 vs 1.00-1.06.
/// [`tuning::WINOGRAD_S2_MIN_CHANNELS`] (`TWINCHANGE_WINOGRAD_S2_MIN_CHANNELS`) overrides it,
/// for measurements.
pub const WINOGRAD_S2_MIN_CHANNELS: usize = 64;

/// Fewest 4x4 output tiles on which the automatic choice runs [`ConvAlgo::WinogradS2`];
/// smaller maps run `direct`. Measured (interleaved minima, `bench conv --act relu|silu
/// --rotate 4 --algo direct|winograd_s2`, Zen 3 VM): ResNet-18 layer3 128->256 on 28x28 (16
/// tiles, a quarter of them partial) 1.02-1.10x slower; YOLOv5s 256->512 and 256->256 on
/// 40x30 (20 tiles) 0.65-0.89x. In YOLOv5s on the Zen 5 VM of session 38 (`twinchange
/// --threads 2 bench yolo --config s --imgsz 640 --imgsz 640x480 --alternate
/// WINOGRAD_S2_MIN_TILES=20,21,26 --min-seconds 3`, and a first run of the same alternation),
/// paired against 20: 21 (the 40x30 layers direct) 1.010 and 1.018 at 640x480, level at
/// 640x640; 26 (the 40x40 ones direct too) 1.010 and 1.028 at 640x480, 1.021 and 1.008 at
/// 640x640; the controls 0.999-1.005. [`tuning::WINOGRAD_S2_MIN_TILES`] overrides it.
pub const WINOGRAD_S2_MIN_TILES: usize = 20;

/// Most 4x4 output tiles on which the automatic choice runs [`ConvAlgo::WinogradS2`]; larger
/// maps run `direct` (each block of output channels reads the whole map's `V`, and a block's
/// `M` (81 points of its channels) fits one core's L2 only for a panel or two). Measured
/// (interleaved minima, `bench conv --act silu --rotate 4`, 1 / 2 threads, Zen 3 VM):
/// YOLOv5s at 1280 (128->256 on 160x160, 400 tiles) 1.00-1.54x / 1.02-1.20x of direct,
/// also in bands of 100-250 tiles; 256->512 on 80x80 (100 tiles) 0.53-0.62x.
/// On the Zen 5 VM of session 34, YOLOv5s's 64->128 on 160x160 (400 tiles) alone ran 0.90x
/// of direct (`bench conv --case yolov5s_conv3x3s2_64to128 --act silu --rotate 4`, 8
/// interleaved rounds, 2 threads), but in the network, where its direct form chains to the
/// 1x1 before it, 1.02x (`bench yolo --config s --imgsz 640 --imgsz 640x480` with
/// `TWINCHANGE_WINOGRAD_S2_MAX_TILES=400`, 10 rounds, paired medians 1.026 and 1.021).
/// Alternating pass by pass in one process (session 38, `twinchange --threads 2 bench yolo
/// --config s --imgsz 640 --imgsz 640x480 --alternate WINOGRAD_S2_MAX_TILES=128,400
/// --min-seconds 4`, and a first run of the same alternation with 10000): level, 0.996-0.998
/// at 640x640 and 1.001-1.004 at 640x480 (where the layer has 300 tiles), controls
/// 0.987-1.007. [`tuning::WINOGRAD_S2_MAX_TILES`] (`TWINCHANGE_WINOGRAD_S2_MAX_TILES`)
/// overrides it, for measurements.
pub const WINOGRAD_S2_MAX_TILES: usize = 128;

/// Outputs of at most this many pixels (a 7x7 or 8x8 map) run [`ConvAlgo::Im2colT`]
/// under the automatic choice: pixels as the GEMM's rows (measured: ResNet-18 layer4 3x3
/// 512->512 on 7x7, 0.75 ms vs 0.84 ms with im2col, 2 threads; a 14x14 map is faster
/// direct).
pub const SMALL_IMAGE_PIXELS: usize = 64;

/// Most 4x4 output tiles for which the automatic choice runs Winograd with the tiles as
/// the GEMMs' rows ([`ConvAlgo::WinogradF43T`]; at most 4 tiles, a 7x7 or 8x8 map,
/// [`ConvAlgo::WinogradF23T`]). Measured, 2 threads: ResNet-18 layer3 256->256 on 14x14
/// (16 tiles) 0.41 ms F43T vs 0.52 F43, 0.48 F23T; layer4 512->512 on 7x7 0.47 ms F23T vs
/// 0.52 F43T, 0.75 im2col_t; YOLOv5s 256->256 on 20x20 (25 tiles) 0.59 ms F43 vs 0.69 F43T.
/// On the Zen 5 VM of session 35 that last layer ran faster as F43T (`--threads 2 bench conv
/// --case yolov5s_c3_bottleneck_3x3_256 --act silu --rotate 4`, two rounds: medians 0.83-0.97
/// vs 1.01-1.02 ms), but F43T keeps its 9.4 MB of transformed weights, and yolov5s's two such
/// layers would take its peak RSS from 70 MB past the 72.8 MB target: the bound stays.
/// [`tuning::WINOGRAD_T_MAX_TILES`] overrides it, for measurements.
pub const WINOGRAD_T_MAX_TILES: usize = 16;

impl Conv2d {
    /// `weight` is `[out_c, in_c, kh, kw]` (torch layout), `bias` `[out_c]`.
    pub fn new(
        weight: Vec<f32>,
        bias: Option<Vec<f32>>,
        in_c: usize,
        out_c: usize,
        (kh, kw): (usize, usize),
        (sh, sw): (usize, usize),
        (ph, pw): (usize, usize),
    ) -> Result<Conv2d> {
        let geom = ConvGeom {
            in_c,
            out_c,
            kh,
            kw,
            sh,
            sw,
            ph,
            pw,
        };
        geom.validate()?;
        let k = geom.k();
        if weight.len() != out_c * k {
            return Err(Error::shape(
                "Conv2d weight [out, in, kh, kw]",
                [out_c, in_c, kh, kw],
                format!("{} elements", weight.len()),
            ));
        }
        if let Some(b) = &bias
            && b.len() != out_c
        {
            return Err(Error::shape("Conv2d bias", [out_c], [b.len()]));
        }
        let packed = PackedA::new(out_c, k, &weight, k);
        drop(weight);
        let conv = Conv2d {
            geom,
            packed,
            bias,
            algo: ConvAlgo::Im2col,
            wt: std::sync::OnceLock::new(),
            wino_t: Default::default(),
            taps: conv::im2col::taps(&geom),
            auto: false,
        };
        let mut conv = conv.with_algo(ConvAlgo::auto(&geom))?;
        conv.auto = true;
        Ok(conv)
    }

    /// The same layer computed by `algo` (an error if `algo` cannot compute this shape).
    pub fn with_algo(mut self, algo: ConvAlgo) -> Result<Conv2d> {
        if !algo.supports(&self.geom) {
            return Err(Error::invalid(format!(
                "conv algorithm {} cannot compute {:?}",
                algo.name(),
                self.geom
            )));
        }
        self.algo = algo;
        self.auto = false;
        Ok(self)
    }

    /// The algorithm chosen at load (an automatic choice is refined per call for the
    /// output size, see [`ConvAlgo::pick`]).
    pub fn algo(&self) -> ConvAlgo {
        self.algo
    }

    /// This layer's row in a profile (`nn::profile`) for an `h x w` input.
    fn span_label(&self, h: usize, w: usize, algo: &str) -> String {
        let g = &self.geom;
        format!(
            "conv {}x{}s{} {:>4}->{:<4} @{}x{} {algo}",
            g.kh, g.kw, g.sh, g.in_c, g.out_c, h, w
        )
    }

    /// Count (when profiling) the multiply-adds of the products `algo` runs for `n` outputs
    /// of `oh x ow`: Winograd's one per point, tile, input and output channel (F(4,3) 36
    /// points per 4x4 tile, F(2,3) 16 per 2x2, the stride-2 form 81 per 4x4), the others one
    /// per tap and output value.
    fn count_products(&self, algo: ConvAlgo, n: usize, oh: usize, ow: usize) {
        let g = &self.geom;
        crate::nn::profile::products(algo.name(), || {
            let io = (g.in_c * g.out_c * n) as u64;
            let t4 = (oh.div_ceil(4) * ow.div_ceil(4)) as u64;
            match algo {
                ConvAlgo::WinogradF43 | ConvAlgo::WinogradF43T => 36 * io * t4,
                ConvAlgo::WinogradF23T => 16 * io * (oh.div_ceil(2) * ow.div_ceil(2)) as u64,
                ConvAlgo::WinogradS2 => 81 * io * t4,
                _ => io * (g.kh * g.kw * oh * ow) as u64,
            }
        });
    }

    /// `W^T` packed for [`ConvAlgo::Im2colT`] (built at first use).
    fn small_wt(&self) -> &kernels::PackedB {
        let g = &self.geom;
        self.wt.get_or_init(|| {
            kernels::PackedB::from_transposed(g.out_c, g.k(), &self.packed.unpack(), g.k())
        })
    }

    /// How this layer runs Winograd F(4,3): `U` made whole per call where it is small,
    /// streamed otherwise (nothing is kept, see [`WINOGRAD_WHOLE_MAX_BYTES`]).
    fn winograd_f43(&self) -> conv::winograd_f43::WinogradF43 {
        let g = &self.geom;
        let whole = 36 * g.in_c * g.out_c * 4 <= tuning::WINOGRAD_WHOLE_MAX.get();
        conv::winograd_f43::WinogradF43::new(g.in_c, g.out_c, whole)
    }

    /// Weights transformed for a tiles-as-rows Winograd, `algo` [`ConvAlgo::WinogradF23T`]
    /// or [`ConvAlgo::WinogradF43T`] (built at first use).
    fn wino_t(&self, algo: ConvAlgo) -> &conv::winograd_t::WinogradT {
        let g = &self.geom;
        let (slot, tile) = match algo {
            ConvAlgo::WinogradF23T => (&self.wino_t[0], conv::winograd_t::Tile::F23),
            _ => (&self.wino_t[1], conv::winograd_t::Tile::F43),
        };
        slot.get_or_init(|| {
            conv::winograd_t::WinogradT::new(tile, &self.packed.unpack(), g.in_c, g.out_c)
        })
    }

    /// Read `weight` `[out_c, in_c, k.0, k.1]` and optional `bias` from scope `s`.
    pub fn load(
        s: &Scope,
        in_c: usize,
        out_c: usize,
        k: (usize, usize),
        stride: (usize, usize),
        pad: (usize, usize),
    ) -> Result<Conv2d> {
        let w = s.get("weight", &[out_c, in_c, k.0, k.1])?;
        let b = if s.contains("bias") {
            Some(s.get("bias", &[out_c])?)
        } else {
            None
        };
        Conv2d::new(w, b, in_c, out_c, k, stride, pad)
    }

    /// Conv (scope `conv`, bias optional) followed by eval BatchNorm2d (scope `bn`:
    /// `weight`, `bias`, `running_mean`, `running_var`), folded into one conv.
    #[allow(clippy::too_many_arguments)]
    pub fn load_bn(
        conv: &Scope,
        bn: &Scope,
        eps: f32,
        in_c: usize,
        out_c: usize,
        k: (usize, usize),
        stride: (usize, usize),
        pad: (usize, usize),
    ) -> Result<Conv2d> {
        let mut w = conv.get("weight", &[out_c, in_c, k.0, k.1])?;
        let mut b = if conv.contains("bias") {
            conv.get("bias", &[out_c])?
        } else {
            vec![0.0; out_c]
        };
        fold_bn(&mut w, &mut b, in_c * k.0 * k.1, bn, eps, out_c)?;
        Conv2d::new(w, Some(b), in_c, out_c, k, stride, pad)
    }

    pub fn in_channels(&self) -> usize {
        self.geom.in_c
    }

    pub fn out_channels(&self) -> usize {
        self.geom.out_c
    }

    pub fn geom(&self) -> &ConvGeom {
        &self.geom
    }

    /// Weight `[out_c, in_c*kh*kw]` (BN folded), unpacked into a new vector.
    pub fn weight(&self) -> Vec<f32> {
        self.packed.unpack()
    }

    /// Bytes of weights this layer holds (packed, plus any transformed copy).
    pub fn weight_bytes(&self) -> usize {
        self.packed.bytes()
            + self.wt.get().map_or(0, |w| w.bytes())
            + self
                .wino_t
                .iter()
                .map(|w| w.get().map_or(0, |w| w.bytes()))
                .sum::<usize>()
    }

    pub fn bias(&self) -> Option<&[f32]> {
        self.bias.as_deref()
    }

    /// Output spatial size for an `h x w` input.
    pub fn out_hw(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        self.geom.out_hw(h, w)
    }

    /// `out = act(conv(x) + bias)` for `x` `[n, in_c, h, w]`; `out` is resized.
    pub fn forward(&self, x: &Tensor, out: &mut Tensor, act: Act) -> Result<()> {
        self.run(x, None, out, act, false)
    }

    /// Conv with a fused residual add: `act(conv(x) + bias + r)` or, with
    /// `residual_after_act`, `act(conv(x) + bias) + r`. `residual` has `out`'s shape.
    pub fn forward_residual(
        &self,
        x: &Tensor,
        residual: &Tensor,
        out: &mut Tensor,
        act: Act,
        residual_after_act: bool,
    ) -> Result<()> {
        self.run(x, Some(residual), out, act, residual_after_act)
    }

    fn run(
        &self,
        x: &Tensor,
        residual: Option<&Tensor>,
        out: &mut Tensor,
        act: Act,
        residual_after_act: bool,
    ) -> Result<()> {
        let g = &self.geom;
        let (n, c, h, w) = x.dims4()?;
        if c != g.in_c {
            return Err(Error::shape(
                "Conv2d input channels",
                g.in_c,
                format!("{c} (input {:?})", x.shape()),
            ));
        }
        let (oh, ow) = g.out_hw(h, w)?;
        let oshape = [n, g.out_c, oh, ow];
        if let Some(r) = residual
            && r.shape() != oshape
        {
            return Err(Error::shape("Conv2d residual", oshape, r.shape()));
        }
        out.resize(&oshape);
        let (ihw, ohw) = (h * w, oh * ow);
        let in_sz = g.in_c * ihw;
        let out_sz = g.out_c * ohw;
        // Small maps of a batch run as one product (all images' pixels, or tiles, as its
        // rows).
        let picked = ConvAlgo::pick(self.algo, oh, ow);
        let ep = Epilogue {
            bias: self.bias.as_deref(),
            col_bias: None,
            act,
            residual: residual.map(|r| (r.data(), ohw)),
            residual_after_act,
        };
        if n > 1 && self.auto && matches!(picked, ConvAlgo::WinogradF23T | ConvAlgo::WinogradF43T) {
            let _span = crate::nn::profile::span(|| {
                self.span_label(h, w, &format!("{} (batch)", picked.name()))
            });
            self.count_products(picked, n, oh, ow);
            self.wino_t(picked)
                .forward_batch(g, x.data(), n, h, w, oh, ow, out.data_mut(), &ep);
            return Ok(());
        }
        if n > 1 && self.auto && picked == ConvAlgo::Im2colT {
            let _span = crate::nn::profile::span(|| self.span_label(h, w, "im2col_t (batch)"));
            self.count_products(picked, n, oh, ow);
            conv::im2col_t::forward_batch(
                g,
                self.small_wt(),
                x.data(),
                n,
                h,
                w,
                oh,
                ow,
                out.data_mut(),
                &ep,
            );
            return Ok(());
        }
        // F(4,3) on a batch: one image per task, so that each image's bands run mostly on
        // one core with its V and M in that core's L2 (12 views of 224x224, 2 threads: 85 ->
        // 79 ms; every per-image algorithm so: 78.4, the direct convolutions neutral).
        if n > 1 && picked == ConvAlgo::WinogradF43 && rayon::current_num_threads() > 1 {
            out.data_mut()[..n * out_sz]
                .par_chunks_mut(out_sz)
                .enumerate()
                .for_each(|(b, ob)| {
                    let xb = &x.data()[b * in_sz..(b + 1) * in_sz];
                    let rb = residual.map(|r| &r.data()[b * out_sz..(b + 1) * out_sz]);
                    self.image(xb, h, w, oh, ow, rb, ob, act, residual_after_act);
                });
            return Ok(());
        }
        for b in 0..n {
            let xb = &x.data()[b * in_sz..(b + 1) * in_sz];
            let ob = &mut out.data_mut()[b * out_sz..(b + 1) * out_sz];
            let rb = residual.map(|r| &r.data()[b * out_sz..(b + 1) * out_sz]);
            self.image(xb, h, w, oh, ow, rb, ob, act, residual_after_act);
        }
        Ok(())
    }

    /// One image on plain slices, for models that keep activations in their own buffers
    /// (e.g. writing straight into a channel range of a concat buffer): `x` `[in_c, h, w]`,
    /// `out` `[out_c, oh, ow]`, optional `residual` like `out`.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_image(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        residual: Option<&[f32]>,
        out: &mut [f32],
        act: Act,
        residual_after_act: bool,
    ) -> Result<()> {
        let g = &self.geom;
        let (oh, ow) = g.out_hw(h, w)?;
        if x.len() != g.in_c * h * w {
            return Err(Error::shape("Conv2d input image", [g.in_c, h, w], x.len()));
        }
        let osz = g.out_c * oh * ow;
        if out.len() != osz {
            return Err(Error::shape(
                "Conv2d output image",
                [g.out_c, oh, ow],
                out.len(),
            ));
        }
        if let Some(r) = residual
            && r.len() != osz
        {
            return Err(Error::shape(
                "Conv2d residual image",
                [g.out_c, oh, ow],
                r.len(),
            ));
        }
        self.image(x, h, w, oh, ow, residual, out, act, residual_after_act);
        Ok(())
    }

    /// The algorithm this layer runs for an `oh x ow` output.
    fn algo_for(&self, oh: usize, ow: usize) -> ConvAlgo {
        if self.auto {
            ConvAlgo::pick(self.algo, oh, ow)
        } else {
            self.algo
        }
    }

    /// `out = act(self(act_prev(prev(x) + prev's bias)) + bias)` for one image `x`
    /// `[prev in_c, h, w]`, with `prev`'s output never materialised: its rows are computed
    /// band by band into this layer's direct convolution (`direct_nchw::forward_chained`).
    /// Only where this layer runs the direct algorithm on a padded geometry at these sizes
    /// and `prev` the direct one too, or the 1x1 GEMM; otherwise nothing is computed and the
    /// result is `Ok(false)` (run them one by one).
    #[allow(clippy::too_many_arguments)]
    pub fn forward_chained(
        &self,
        prev: &Conv2d,
        x: &[f32],
        h: usize,
        w: usize,
        act_prev: Act,
        out: &mut [f32],
        act: Act,
    ) -> Result<bool> {
        let (pg, g) = (&prev.geom, &self.geom);
        if pg.out_c != g.in_c {
            return Err(Error::shape("chained conv channels", pg.out_c, g.in_c));
        }
        let (mh, mw) = pg.out_hw(h, w)?;
        let (oh, ow) = g.out_hw(mh, mw)?;
        if x.len() != pg.in_c * h * w {
            return Err(Error::shape("Conv2d input image", [pg.in_c, h, w], x.len()));
        }
        if out.len() != g.out_c * oh * ow {
            return Err(Error::shape(
                "Conv2d output image",
                [g.out_c, oh, ow],
                out.len(),
            ));
        }
        let prev_algo = prev.algo_for(mh, mw);
        let prev_ok = match prev_algo {
            ConvAlgo::Direct => conv::direct_nchw::chains(pg),
            ConvAlgo::Direct1x1 => true,
            _ => false,
        };
        if !prev_ok
            || self.algo_for(oh, ow) != ConvAlgo::Direct
            || !conv::direct_nchw::chains(g)
            || prev.packed.family() != self.packed.family()
        {
            return Ok(false);
        }
        let _span = crate::nn::profile::span(|| {
            format!(
                "{} + {}",
                prev.span_label(h, w, prev_algo.name()),
                self.span_label(mh, mw, "direct (chained)")
            )
        });
        prev.count_products(prev_algo, 1, mh, mw);
        self.count_products(ConvAlgo::Direct, 1, oh, ow);
        let prev_ep = Epilogue {
            bias: prev.bias.as_deref(),
            act: act_prev,
            ..Default::default()
        };
        let ep = Epilogue {
            bias: self.bias.as_deref(),
            act,
            ..Default::default()
        };
        if prev_algo == ConvAlgo::Direct1x1 {
            let src = conv::direct_nchw::PointwiseRows::new(&prev.packed, x, h, w, prev_ep);
            conv::direct_nchw::forward_chained(g, &self.packed, &src, oh, ow, out, &ep);
        } else {
            let src =
                conv::direct_nchw::DirectRows::new(pg, &prev.packed, x, h, w, mh, mw, prev_ep);
            conv::direct_nchw::forward_chained(g, &self.packed, &src, oh, ow, out, &ep);
        }
        Ok(true)
    }

    #[allow(clippy::too_many_arguments)]
    fn image(
        &self,
        xb: &[f32],
        h: usize,
        w: usize,
        oh: usize,
        ow: usize,
        rb: Option<&[f32]>,
        ob: &mut [f32],
        act: Act,
        residual_after_act: bool,
    ) {
        let g = &self.geom;
        let ohw = oh * ow;
        let ep = Epilogue {
            bias: self.bias.as_deref(),
            col_bias: None,
            act,
            residual: rb.map(|r| (r, ohw)),
            residual_after_act,
        };
        let algo = self.algo_for(oh, ow);
        let _span = crate::nn::profile::span(|| self.span_label(h, w, algo.name()));
        self.count_products(algo, 1, oh, ow);
        match algo {
            ConvAlgo::Direct1x1 => conv::direct_1x1::forward(&self.packed, xb, ohw, ob, &ep),
            ConvAlgo::WinogradF43 => {
                self.winograd_f43()
                    .forward(g, &self.packed, xb, h, w, oh, ow, ob, &ep)
            }
            ConvAlgo::Direct => {
                conv::direct_nchw::forward(g, &self.packed, xb, h, w, oh, ow, ob, &ep)
            }
            ConvAlgo::Im2colT => {
                conv::im2col_t::forward(g, self.small_wt(), xb, h, w, oh, ow, ob, &ep)
            }
            ConvAlgo::WinogradF23T | ConvAlgo::WinogradF43T => {
                self.wino_t(algo).forward(g, xb, h, w, oh, ow, ob, &ep)
            }
            ConvAlgo::WinogradS2 => conv::winograd_s2::WinogradS2::new(g.in_c, g.out_c).forward(
                &self.packed,
                xb,
                h,
                w,
                oh,
                ow,
                ob,
                &ep,
            ),
            ConvAlgo::Im2col if g.sh == 1 && g.sw == 1 => {
                let src = conv::im2col::Im2colSource {
                    g,
                    taps: &self.taps,
                    xs: conv::im2col::PhaseView {
                        data: xb,
                        hq: h,
                        wq: w,
                    },
                    oh,
                    ow,
                };
                kernels::sgemm_packed_src(&self.packed, &src, ob, ohw, &ep);
            }
            ConvAlgo::Im2col => {
                let (hq, wq) = (h.div_ceil(g.sh), w.div_ceil(g.sw));
                with_scratch(g.in_c * g.sh * g.sw * hq * wq, |phases| {
                    conv::im2col::split_phases(g, xb, h, w, phases);
                    let src = conv::im2col::Im2colSource {
                        g,
                        taps: &self.taps,
                        xs: conv::im2col::PhaseView {
                            data: phases,
                            hq,
                            wq,
                        },
                        oh,
                        ow,
                    };
                    kernels::sgemm_packed_src(&self.packed, &src, ob, ohw, &ep);
                });
            }
            _ => with_scratch(g.k() * ohw, |cols| {
                conv::im2col::im2col(g, xb, h, w, oh, ow, cols);
                kernels::sgemm_packed(&self.packed, ohw, cols, ohw, ob, ohw, &ep);
            }),
        }
    }
}

/// Fully connected layer `y = act(W x + b)`, `W` `[out_f, in_f]`.
#[derive(Clone, Debug)]
pub struct Linear {
    in_f: usize,
    out_f: usize,
    /// `[out_f, in_f]` row-major: the GEMV operand for small batches.
    weight: Vec<f32>,
    packed: PackedA,
    bias: Option<Vec<f32>>,
}

/// Batches up to this size run as one GEMV per sample (bandwidth-bound, W read per sample).
const GEMV_MAX_BATCH: usize = 4;

impl Linear {
    pub fn new(
        weight: Vec<f32>,
        bias: Option<Vec<f32>>,
        in_f: usize,
        out_f: usize,
    ) -> Result<Linear> {
        if in_f == 0 || out_f == 0 {
            return Err(Error::invalid(format!(
                "Linear: feature counts must be positive, got in {in_f} out {out_f}"
            )));
        }
        if weight.len() != in_f * out_f {
            return Err(Error::shape(
                "Linear weight [out, in]",
                [out_f, in_f],
                format!("{} elements", weight.len()),
            ));
        }
        if let Some(b) = &bias
            && b.len() != out_f
        {
            return Err(Error::shape("Linear bias", [out_f], [b.len()]));
        }
        let packed = PackedA::new(out_f, in_f, &weight, in_f);
        Ok(Linear {
            in_f,
            out_f,
            weight,
            packed,
            bias,
        })
    }

    /// Read `weight` `[out_f, in_f]` and optional `bias` from scope `s`.
    pub fn load(s: &Scope, in_f: usize, out_f: usize) -> Result<Linear> {
        let w = s.get("weight", &[out_f, in_f])?;
        let b = if s.contains("bias") {
            Some(s.get("bias", &[out_f])?)
        } else {
            None
        };
        Linear::new(w, b, in_f, out_f)
    }

    /// Linear (scope `lin`) followed by eval BatchNorm1d (scope `bn`), folded.
    pub fn load_bn(lin: &Scope, bn: &Scope, eps: f32, in_f: usize, out_f: usize) -> Result<Linear> {
        let mut w = lin.get("weight", &[out_f, in_f])?;
        let mut b = if lin.contains("bias") {
            lin.get("bias", &[out_f])?
        } else {
            vec![0.0; out_f]
        };
        fold_bn(&mut w, &mut b, in_f, bn, eps, out_f)?;
        Linear::new(w, Some(b), in_f, out_f)
    }

    pub fn in_features(&self) -> usize {
        self.in_f
    }

    pub fn out_features(&self) -> usize {
        self.out_f
    }

    pub fn weight(&self) -> &[f32] {
        &self.weight
    }

    pub fn bias(&self) -> Option<&[f32]> {
        self.bias.as_deref()
    }

    /// `x` `[N, in_f]` (or any shape whose last dimension... flattened to `N = len / in_f`
    /// rows when it is `[N, in_f]`, `[N, in_f, 1, 1]` etc.) into `out` `[N, out_f]`.
    pub fn forward(&self, x: &Tensor, out: &mut Tensor, act: Act) -> Result<()> {
        let shape = x.shape();
        let n = shape.first().copied().unwrap_or(0);
        let per: usize = shape.iter().skip(1).product();
        if shape.len() < 2 || per != self.in_f {
            return Err(Error::shape(
                "Linear input [N, in_features]",
                format!("[N, {}]", self.in_f),
                shape,
            ));
        }
        out.resize(&[n, self.out_f]);
        crate::nn::profile::products("linear", || (n * self.in_f * self.out_f) as u64);
        let xd = x.data();
        let od = out.data_mut();
        if n <= GEMV_MAX_BATCH {
            for b in 0..n {
                self.gemv(
                    &xd[b * self.in_f..(b + 1) * self.in_f],
                    &mut od[b * self.out_f..(b + 1) * self.out_f],
                    act,
                );
            }
        } else {
            // out^T [out_f, N] = W * x^T: transpose x into scratch, GEMM, transpose back.
            let (inf, outf) = (self.in_f, self.out_f);
            with_scratch(inf * n + outf * n, |s| {
                let (xt, ct) = s.split_at_mut(inf * n);
                for b in 0..n {
                    for i in 0..inf {
                        xt[i * n + b] = xd[b * inf + i];
                    }
                }
                let ep = Epilogue {
                    bias: self.bias.as_deref(),
                    col_bias: None,
                    act,
                    residual: None,
                    residual_after_act: false,
                };
                kernels::sgemm_packed(&self.packed, n, xt, n, ct, n, &ep);
                for b in 0..n {
                    for o in 0..outf {
                        od[b * outf + o] = ct[o * n + b];
                    }
                }
            });
        }
        Ok(())
    }

    fn gemv(&self, x: &[f32], y: &mut [f32], act: Act) {
        let inf = self.in_f;
        let row = |o: usize| -> f32 {
            let wr = &self.weight[o * inf..(o + 1) * inf];
            let mut acc = [0.0f32; 8];
            let mut wc = wr.chunks_exact(8);
            let mut xc = x.chunks_exact(8);
            for (a, b) in (&mut wc).zip(&mut xc) {
                for l in 0..8 {
                    acc[l] += a[l] * b[l];
                }
            }
            let mut s = 0.0f32;
            for (a, b) in wc.remainder().iter().zip(xc.remainder()) {
                s += a * b;
            }
            let v = acc.iter().sum::<f32>() + s + self.bias.as_ref().map_or(0.0, |b| b[o]);
            act.apply(v)
        };
        if self.out_f * inf >= 1 << 16 && rayon::current_num_threads() > 1 {
            y.par_chunks_mut(64).enumerate().for_each(|(ci, ch)| {
                for (i, v) in ch.iter_mut().enumerate() {
                    *v = row(ci * 64 + i);
                }
            });
        } else {
            for (o, v) in y.iter_mut().enumerate() {
                *v = row(o);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::conv::conv2d_reference;
    use crate::nn::rng::SplitMix64;
    use crate::nn::weights::Weights;
    use std::collections::BTreeMap;

    fn max_err(a: &[f32], b: &[f32]) -> (f32, f32) {
        let e = a
            .iter()
            .zip(b)
            .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
        let s = b.iter().fold(0.0f32, |m, y| m.max(y.abs()));
        (e, s)
    }

    /// Every conv class (1x1, 3x3 s1/s2, 6x6 s2 p2, 7x7 s2 p3, odd sizes/channels), batch 2,
    /// with bias, activation and a residual: max abs err <= 1e-5 * max|out|.
    #[test]
    fn conv_matches_reference_on_every_class() {
        let mut r = SplitMix64::new(7);
        for &(ci, co, k, s, p, h, w) in &[
            (3, 5, 1, 1, 0, 7, 5),
            (17, 9, 3, 1, 1, 9, 11),
            (3, 5, 3, 1, 0, 6, 7),
            (24, 20, 3, 1, 1, 13, 14),
            (16, 16, 3, 1, 2, 4, 4),
            (5, 6, 3, 1, 1, 1, 1),
            (5, 7, 3, 2, 1, 9, 8),
            (3, 16, 6, 2, 2, 13, 12),
            (3, 8, 7, 2, 3, 15, 9),
            (4, 3, 1, 2, 0, 7, 7),
            (2, 3, 5, 1, 2, 6, 5),
            // Rows wider than one microkernel tile (several tiles per output row, the last
            // partial), stride 3, pad larger than the stride.
            (4, 9, 3, 2, 1, 5, 67),
            (3, 4, 3, 3, 1, 10, 50),
            (8, 17, 3, 1, 1, 3, 100),
            (2, 5, 5, 2, 3, 9, 61),
            // Rows that fill an odd number of vectors exactly (40 and 24 columns): on
            // families with two-vector tiles they are joined, not tiled 1 + 2 + 2.
            (6, 7, 3, 2, 1, 6, 80),
            (5, 6, 3, 1, 1, 4, 24),
            // Kernels smaller than the stride (phases no tap reads are not copied).
            (3, 4, 2, 3, 1, 11, 10),
            (4, 5, 1, 2, 1, 8, 9),
        ] {
            let g = ConvGeom {
                in_c: ci,
                out_c: co,
                kh: k,
                kw: k,
                sh: s,
                sw: s,
                ph: p,
                pw: p,
            };
            let wt = r.fill(co * ci * k * k, -1.0, 1.0);
            let bias = r.fill(co, -1.0, 1.0);
            let x = Tensor::from_vec(&[2, ci, h, w], r.fill(2 * ci * h * w, -1.0, 1.0)).unwrap();
            let conv0 = Conv2d::new(
                wt.clone(),
                Some(bias.clone()),
                ci,
                co,
                (k, k),
                (s, s),
                (p, p),
            )
            .unwrap();
            // Every algorithm forced, and the automatic choice (which runs small maps of a
            // batch as one product).
            let mut convs: Vec<(String, Conv2d)> = vec![("auto".into(), conv0.clone())];
            for algo in ConvAlgo::ALL {
                if let Ok(c) = conv0.clone().with_algo(algo) {
                    convs.push((algo.name().into(), c));
                }
            }
            for (algo, conv) in convs {
                let (oh, ow) = conv.out_hw(h, w).unwrap();
                let mut want = vec![0.0; 2 * co * oh * ow];
                conv2d_reference(&g, x.data(), 2, h, w, &wt, Some(&bias), &mut want);
                let mut out = Tensor::new();
                conv.forward(&x, &mut out, Act::None).unwrap();
                assert_eq!(out.shape(), &[2, co, oh, ow]);
                let (e, m) = max_err(out.data(), &want);
                assert!(e <= 1e-5 * m, "{algo:?} k{k} s{s} p{p}: err {e} max {m}");
                // Fused residual + ReLU, both orders.
                let res = Tensor::from_vec(out.shape(), r.fill(out.len(), -1.0, 1.0)).unwrap();
                for after in [false, true] {
                    let mut o2 = Tensor::new();
                    conv.forward_residual(&x, &res, &mut o2, Act::Relu, after)
                        .unwrap();
                    let exp: Vec<f32> = want
                        .iter()
                        .zip(res.data())
                        .map(|(&a, &b)| {
                            if after {
                                a.max(0.0) + b
                            } else {
                                (a + b).max(0.0)
                            }
                        })
                        .collect();
                    let (e, m) = max_err(o2.data(), &exp);
                    assert!(
                        e <= 1e-5 * m.max(1.0),
                        "{algo:?} residual after={after}: err {e}"
                    );
                }
            }
        }
    }

    /// The automatic choice for 3x3 stride-2 layers: the polyphase Winograd from
    /// `WINOGRAD_S2_MIN_CHANNELS` inputs on maps of `WINOGRAD_S2_MIN_TILES` to
    /// `WINOGRAD_S2_MAX_TILES` tiles, `direct` otherwise, `im2col_t` on maps of at most 64
    /// pixels; other paddings never take it.
    #[test]
    fn stride2_winograd_is_chosen_where_measured() {
        let g = |ic: usize, p: usize| ConvGeom {
            in_c: ic,
            out_c: 256,
            kh: 3,
            kw: 3,
            sh: 2,
            sw: 2,
            ph: p,
            pw: p,
        };
        let wide = ConvAlgo::auto(&g(WINOGRAD_S2_MIN_CHANNELS, 1));
        assert_eq!(wide, ConvAlgo::WinogradS2);
        assert_eq!(ConvAlgo::auto(&g(32, 1)), ConvAlgo::Direct);
        assert_eq!(ConvAlgo::auto(&g(256, 0)), ConvAlgo::Direct);
        assert_eq!(ConvAlgo::pick(wide, 40, 40), ConvAlgo::WinogradS2);
        assert_eq!(ConvAlgo::pick(wide, 20, 15), ConvAlgo::WinogradS2);
        assert_eq!(ConvAlgo::pick(wide, 14, 14), ConvAlgo::Direct);
        assert_eq!(ConvAlgo::pick(wide, 80, 80), ConvAlgo::Direct);
        assert_eq!(ConvAlgo::pick(wide, 8, 8), ConvAlgo::Im2colT);
    }

    /// Two direct convs chained (the first's rows made band by band inside the second's
    /// tasks, shared rows kept) == the two run one after the other, exactly (the same
    /// products and epilogues), on 1 to 3 threads: YOLOv5's stem and first 3x3 s2 conv,
    /// odd sizes, several tasks per thread, narrow and wide rows, 3x3 s1 after 5x5 s2.
    #[test]
    fn chained_direct_convs_equal_the_two_run_in_turn() {
        let mut r = SplitMix64::new(23);
        let conv = |r: &mut SplitMix64, ci: usize, co: usize, k: usize, s: usize, p: usize| {
            Conv2d::new(
                r.fill(co * ci * k * k, -1.0, 1.0),
                Some(r.fill(co, -1.0, 1.0)),
                ci,
                co,
                (k, k),
                (s, s),
                (p, p),
            )
            .unwrap()
        };
        for &((ci, cm, k1, s1, p1), (co, k2, s2, p2), h, w) in &[
            ((3, 16, 6, 2, 2), (32, 3, 2, 1), 128, 96),
            ((3, 8, 6, 2, 2), (16, 3, 2, 1), 70, 30),
            ((5, 12, 5, 2, 2), (7, 3, 1, 1), 41, 53),
            ((4, 6, 3, 1, 1), (9, 3, 2, 1), 9, 200),
            ((3, 4, 3, 2, 1), (5, 3, 2, 1), 3, 3),
        ] {
            let a = conv(&mut r, ci, cm, k1, s1, p1);
            let b = conv(&mut r, cm, co, k2, s2, p2);
            let x = r.fill(ci * h * w, -1.0, 1.0);
            let (mh, mw) = a.geom().out_hw(h, w).unwrap();
            let (oh, ow) = b.geom().out_hw(mh, mw).unwrap();
            let mut mid = vec![0.0; cm * mh * mw];
            a.forward_image(&x, h, w, None, &mut mid, Act::Silu, true)
                .unwrap();
            let mut want = vec![0.0; co * oh * ow];
            b.forward_image(&mid, mh, mw, None, &mut want, Act::Relu, true)
                .unwrap();
            for threads in [1, 2, 3] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let mut got = vec![f32::NAN; co * oh * ow];
                let ran = pool.install(|| {
                    b.forward_chained(&a, &x, h, w, Act::Silu, &mut got, Act::Relu)
                        .unwrap()
                });
                // Maps of at most 64 pixels run `im2col_t`, which does not chain.
                let small = mh * mw <= 64 || oh * ow <= 64;
                assert_eq!(ran, !small, "{ci}->{cm}->{co} on {h}x{w}: chained");
                if small {
                    assert!(got.iter().all(|v| v.is_nan()), "nothing computed");
                    continue;
                }
                assert!(
                    got == want,
                    "{ci}->{cm}->{co} on {h}x{w}, {threads} threads: chained differs"
                );
            }
        }
        // A 1x1 first layer (YOLOv5's C3 cv3 before a 3x3 s2 conv) chains too.
        for (h, w) in [(40, 24), (33, 71)] {
            let a = conv(&mut r, 6, 10, 1, 1, 0);
            let b = conv(&mut r, 10, 12, 3, 2, 1);
            let x = r.fill(6 * h * w, -1.0, 1.0);
            let (oh, ow) = b.geom().out_hw(h, w).unwrap();
            let mut mid = vec![0.0; 10 * h * w];
            a.forward_image(&x, h, w, None, &mut mid, Act::Silu, true)
                .unwrap();
            let mut want = vec![0.0; 12 * oh * ow];
            b.forward_image(&mid, h, w, None, &mut want, Act::Silu, true)
                .unwrap();
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let mut got = vec![f32::NAN; 12 * oh * ow];
                let ran = pool.install(|| {
                    b.forward_chained(&a, &x, h, w, Act::Silu, &mut got, Act::Silu)
                        .unwrap()
                });
                assert!(
                    ran && got == want,
                    "1x1 then 3x3 s2 on {h}x{w}, {threads} threads"
                );
            }
        }
        // A layer that reads its input in place (1x1 s1) does not chain.
        let a = conv(&mut r, 3, 4, 3, 1, 1);
        let b = conv(&mut r, 4, 5, 1, 1, 0);
        let x = r.fill(3 * 8 * 8, -1.0, 1.0);
        let mut out = vec![0.0; 5 * 8 * 8];
        assert!(
            !b.forward_chained(&a, &x, 8, 8, Act::None, &mut out, Act::None)
                .unwrap()
        );
    }

    /// forward_image into a channel range of a bigger (concat) buffer == forward (exact).
    #[test]
    fn forward_image_writes_a_channel_slice() {
        let mut r = SplitMix64::new(5);
        for (k, s, p) in [(1, 1, 0), (3, 1, 1), (3, 2, 1)] {
            let conv = Conv2d::new(
                r.fill(6 * 4 * k * k, -1.0, 1.0),
                None,
                4,
                6,
                (k, k),
                (s, s),
                (p, p),
            )
            .unwrap();
            let x = Tensor::from_vec(&[1, 4, 9, 9], r.fill(4 * 81, -1.0, 1.0)).unwrap();
            let mut want = Tensor::new();
            conv.forward(&x, &mut want, Act::Silu).unwrap();
            let ohw = want.len() / 6;
            let mut cat = vec![7.0f32; 10 * ohw];
            conv.forward_image(
                x.data(),
                9,
                9,
                None,
                &mut cat[2 * ohw..8 * ohw],
                Act::Silu,
                false,
            )
            .unwrap();
            assert_eq!(&cat[2 * ohw..8 * ohw], want.data());
            assert!(
                cat[..2 * ohw]
                    .iter()
                    .chain(&cat[8 * ohw..])
                    .all(|&v| v == 7.0)
            );
            assert!(
                conv.forward_image(x.data(), 9, 8, None, &mut cat[..6 * ohw], Act::None, false)
                    .is_err()
            );
        }
    }

    #[test]
    fn conv_rejects_bad_shapes() {
        let conv = Conv2d::new(vec![0.0; 2 * 3 * 9], None, 3, 2, (3, 3), (1, 1), (0, 0)).unwrap();
        let mut out = Tensor::new();
        assert!(
            conv.forward(&Tensor::zeros(&[1, 4, 5, 5]), &mut out, Act::None)
                .is_err()
        );
        assert!(
            conv.forward(&Tensor::zeros(&[1, 3, 2, 5]), &mut out, Act::None)
                .is_err()
        );
        assert!(
            conv.forward(&Tensor::zeros(&[3, 5, 5]), &mut out, Act::None)
                .is_err()
        );
        assert!(Conv2d::new(vec![0.0; 5], None, 3, 2, (3, 3), (1, 1), (0, 0)).is_err());
        let bad_res = Tensor::zeros(&[1, 2, 4, 4]);
        assert!(
            conv.forward_residual(
                &Tensor::zeros(&[1, 3, 5, 5]),
                &bad_res,
                &mut out,
                Act::None,
                false
            )
            .is_err()
        );
    }

    /// conv + BN folded == BN(conv(x)) computed directly: err <= 1e-5 * max|out|.
    #[test]
    fn bn_folding_matches_unfolded() {
        let mut r = SplitMix64::new(3);
        let (ci, co) = (3, 4);
        let wt = r.fill(co * ci * 9, -1.0, 1.0);
        let gamma = r.fill(co, 0.5, 1.5);
        let beta = r.fill(co, -0.5, 0.5);
        let mean = r.fill(co, -0.5, 0.5);
        let var = r.fill(co, 0.1, 2.0);
        let t = |n: &str, s: Vec<usize>, d: &Vec<f32>| (n.to_string(), s, d.clone());
        let w = Weights::from_tensors(
            "mem",
            vec![
                t("c.weight", vec![co, ci, 3, 3], &wt),
                t("bn.weight", vec![co], &gamma),
                t("bn.bias", vec![co], &beta),
                t("bn.running_mean", vec![co], &mean),
                t("bn.running_var", vec![co], &var),
            ],
            BTreeMap::new(),
        )
        .unwrap();
        let conv = Conv2d::load_bn(
            &w.scope("c"),
            &w.scope("bn"),
            1e-5,
            ci,
            co,
            (3, 3),
            (1, 1),
            (1, 1),
        )
        .unwrap();
        let x = Tensor::from_vec(&[1, ci, 5, 6], r.fill(ci * 30, -1.0, 1.0)).unwrap();
        let g = *conv.geom();
        let mut raw = vec![0.0; co * 30];
        conv2d_reference(&g, x.data(), 1, 5, 6, &wt, None, &mut raw);
        for o in 0..co {
            for v in &mut raw[o * 30..(o + 1) * 30] {
                *v = gamma[o] * (*v - mean[o]) / (var[o] + 1e-5).sqrt() + beta[o];
            }
        }
        let mut out = Tensor::new();
        conv.forward(&x, &mut out, Act::None).unwrap();
        let (e, m) = max_err(out.data(), &raw);
        assert!(e <= 1e-5 * m, "err {e} max {m}");
    }

    /// Linear for N = 1 (GEMV) and N = 7 (GEMM): err <= 1e-5 * max|out|.
    #[test]
    fn linear_matches_reference() {
        let mut r = SplitMix64::new(11);
        let (inf, outf) = (37, 19);
        let wt = r.fill(inf * outf, -1.0, 1.0);
        let b = r.fill(outf, -1.0, 1.0);
        let lin = Linear::new(wt.clone(), Some(b.clone()), inf, outf).unwrap();
        for n in [1, 7] {
            let x = Tensor::from_vec(&[n, inf], r.fill(n * inf, -1.0, 1.0)).unwrap();
            let mut out = Tensor::new();
            lin.forward(&x, &mut out, Act::Tanh).unwrap();
            let mut want = vec![0.0; n * outf];
            for s in 0..n {
                for o in 0..outf {
                    let mut acc = b[o] as f64;
                    for i in 0..inf {
                        acc += wt[o * inf + i] as f64 * x.data()[s * inf + i] as f64;
                    }
                    want[s * outf + o] = (acc as f32).tanh();
                }
            }
            let (e, m) = max_err(out.data(), &want);
            assert!(e <= 1e-5 * m, "n={n} err {e}");
        }
        assert!(
            lin.forward(&Tensor::zeros(&[2, 36]), &mut Tensor::new(), Act::None)
                .is_err()
        );
    }
}
