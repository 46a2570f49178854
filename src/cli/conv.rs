//! `twinchange bench conv`: convolution layers of ResNet-18 and YOLOv5n at their real shapes
//! (seeded random weights and inputs), median time and GFLOP/s counted as direct-convolution
//! FLOPs (2 * out_c * oh * ow * in_c * kh * kw per image) whatever the algorithm.

use twinchange::bench::measure;
use twinchange::nn::conv::ConvGeom;
use twinchange::nn::rng::SplitMix64;
use twinchange::nn::{Act, Conv2d, ConvAlgo, Tensor};
use twinchange::{Error, Result};

#[derive(clap::Args)]
pub struct BenchConvArgs {
    /// Run only cases whose name contains one of these (comma-separated); default all.
    #[arg(long)]
    pub case: Option<String>,
    /// Force an algorithm: direct_1x1, im2col, direct, im2col_t, im2col_explicit,
    /// winograd_f43, winograd_f23_t, winograd_f43_t, winograd_s2 (default: the automatic
    /// choice; cases it cannot compute are skipped).
    #[arg(long)]
    pub algo: Option<String>,
    /// Batch size N.
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Activation fused into the layer: relu (ResNet's), silu (YOLOv5's: an exp and a
    /// division per output, which small-K layers feel), none.
    #[arg(long, default_value = "relu")]
    pub act: String,
    /// Minimum seconds of timed runs per case.
    #[arg(long, default_value_t = 1.0)]
    pub min_seconds: f64,
    /// Cycle the timed runs through this many input/output pairs (at least 2), so that each
    /// run starts with its data out of cache, as a layer does inside a network (default: one
    /// pair, warm from the previous run).
    #[arg(long)]
    pub rotate: Option<usize>,
    /// List the cases and exit.
    #[arg(long)]
    pub list: bool,
    /// One JSON line per case.
    #[arg(long)]
    pub json: bool,
    /// After the timed runs, print the time of each stage of the algorithm (to stderr).
    #[arg(long)]
    pub profile: bool,
}

/// (name, in_c, out_c, k, stride, pad, h, w).
pub type Case = (
    &'static str,
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
);

/// Layers of the models twinchange runs.
pub const CASES: &[Case] = &[
    ("resnet18_conv1_7x7s2", 3, 64, 7, 2, 3, 224, 224),
    ("resnet18_layer1_conv3x3", 64, 64, 3, 1, 1, 56, 56),
    ("resnet18_layer2_conv3x3s2", 64, 128, 3, 2, 1, 56, 56),
    ("resnet18_layer2_conv3x3", 128, 128, 3, 1, 1, 28, 28),
    ("resnet18_layer2_downsample_1x1s2", 64, 128, 1, 2, 0, 56, 56),
    ("resnet18_layer3_conv3x3s2", 128, 256, 3, 2, 1, 28, 28),
    (
        "resnet18_layer3_downsample_1x1s2",
        128,
        256,
        1,
        2,
        0,
        28,
        28,
    ),
    ("resnet18_layer3_conv3x3", 256, 256, 3, 1, 1, 14, 14),
    ("resnet18_layer4_conv3x3s2", 256, 512, 3, 2, 1, 14, 14),
    (
        "resnet18_layer4_downsample_1x1s2",
        256,
        512,
        1,
        2,
        0,
        14,
        14,
    ),
    ("resnet18_layer4_conv3x3", 512, 512, 3, 1, 1, 7, 7),
    ("yolov5n_stem_6x6s2", 3, 16, 6, 2, 2, 640, 640),
    ("yolov5n_conv3x3s2_16to32", 16, 32, 3, 2, 1, 320, 320),
    ("yolov5n_conv3x3s2_32to64", 32, 64, 3, 2, 1, 160, 160),
    ("yolov5n_conv3x3s2_64to128", 64, 128, 3, 2, 1, 80, 80),
    ("yolov5n_conv3x3s2_128to256", 128, 256, 3, 2, 1, 40, 40),
    ("yolov5n_c3_1x1_32to16", 32, 16, 1, 1, 0, 160, 160),
    ("yolov5n_c3_bottleneck_3x3", 16, 16, 3, 1, 1, 160, 160),
    ("yolov5n_c3_bottleneck_3x3_32", 32, 32, 3, 1, 1, 80, 80),
    ("yolov5n_c3_bottleneck_3x3_64", 64, 64, 3, 1, 1, 40, 40),
    ("yolov5n_c3_bottleneck_3x3_128", 128, 128, 3, 1, 1, 20, 20),
    ("yolov5n_c3_1x1_128to128", 128, 128, 1, 1, 0, 40, 40),
    ("yolov5s_c3_bottleneck_3x3_64", 64, 64, 3, 1, 1, 80, 80),
    ("yolov5s_c3_bottleneck_3x3_128", 128, 128, 3, 1, 1, 40, 40),
    ("yolov5s_c3_bottleneck_3x3_256", 256, 256, 3, 1, 1, 20, 20),
    ("yolov5s_c3_bottleneck_3x3_32", 32, 32, 3, 1, 1, 160, 160),
    (
        "yolov5s_1280_c3_bottleneck_3x3_32",
        32,
        32,
        3,
        1,
        1,
        320,
        320,
    ),
    ("yolov5s_stem_6x6s2", 3, 32, 6, 2, 2, 640, 640),
    ("yolov5s_conv3x3s2_32to64", 32, 64, 3, 2, 1, 320, 320),
    ("yolov5s_conv3x3s2_64to128", 64, 128, 3, 2, 1, 160, 160),
    ("yolov5s_conv3x3s2_128to256", 128, 256, 3, 2, 1, 80, 80),
    ("yolov5s_conv3x3s2_128to128", 128, 128, 3, 2, 1, 80, 80),
    ("yolov5s_conv3x3s2_256to512", 256, 512, 3, 2, 1, 40, 40),
    ("yolov5s_conv3x3s2_256to256", 256, 256, 3, 2, 1, 40, 40),
    // The same layers at 640x480 (bus.jpg's rect letterbox: 640 high, 480 wide).
    ("yolov5s_480_conv3x3s2_32to64", 32, 64, 3, 2, 1, 320, 240),
    ("yolov5s_480_conv3x3s2_64to128", 64, 128, 3, 2, 1, 160, 120),
    ("yolov5s_480_conv3x3s2_128to256", 128, 256, 3, 2, 1, 80, 60),
    ("yolov5s_480_conv3x3s2_128to128", 128, 128, 3, 2, 1, 80, 60),
    ("yolov5s_480_conv3x3s2_256to512", 256, 512, 3, 2, 1, 40, 30),
    ("yolov5s_480_conv3x3s2_256to256", 256, 256, 3, 2, 1, 40, 30),
    (
        "yolov5s_480_c3_bottleneck_3x3_256",
        256,
        256,
        3,
        1,
        1,
        20,
        15,
    ),
    ("yolov5s_c3_1x1_512to256", 512, 256, 1, 1, 0, 20, 20),
    ("yolov5s_c3_1x1_64to32", 64, 32, 1, 1, 0, 160, 160),
    ("yolov5s_c3_1x1_64to64", 64, 64, 1, 1, 0, 160, 160),
    ("yolov5s_c3_1x1_256to64", 256, 64, 1, 1, 0, 80, 80),
    ("yolov5s_c3_1x1_512to128", 512, 128, 1, 1, 0, 40, 40),
    // YOLOv5s's heaviest 1x1 shapes (C3's cv1 and cv2 fused into one product, cv3, the
    // bottlenecks' cv1): 5, 4 and 3 calls per 640x640 pass.
    ("yolov5s_c3_1x1_256to256", 256, 256, 1, 1, 0, 40, 40),
    ("yolov5s_c3_1x1_512to512", 512, 512, 1, 1, 0, 20, 20),
    ("yolov5s_c3_1x1_128to128", 128, 128, 1, 1, 0, 80, 80),
    // YOLOv5n's low-channel 1x1 layers, where onnxruntime's NCHWc kernels lead most
    // (session 14): C3's joined cv1 + cv2 on 160x160, and the 64-channel ones on 80x80.
    ("yolov5n_c3_1x1_32to32", 32, 32, 1, 1, 0, 160, 160),
    ("yolov5n_c3_1x1_64to64", 64, 64, 1, 1, 0, 80, 80),
    ("yolov5n_detect_1x1_64to255", 64, 255, 1, 1, 0, 80, 80),
    ("yolov5n_sppf_1x1_256to128", 256, 128, 1, 1, 0, 20, 20),
];

pub fn bench_conv(args: BenchConvArgs, threads: usize) -> Result<()> {
    if args.batch == 0 {
        return Err(Error::invalid("--batch must be at least 1"));
    }
    if args.rotate.is_some_and(|r| r < 2) {
        return Err(Error::invalid(
            "--rotate needs at least 2 input/output pairs (without it, one warm pair)",
        ));
    }
    let algo = args.algo.as_deref().map(ConvAlgo::parse).transpose()?;
    let act = match args.act.as_str() {
        "relu" => Act::Relu,
        "silu" => Act::Silu,
        "none" => Act::None,
        a => {
            return Err(Error::invalid(format!(
                "--act: unknown activation '{a}' (relu, silu, none)"
            )));
        }
    };
    let filters: Vec<&str> = args
        .case
        .as_deref()
        .map(|s| {
            s.split(',')
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .collect()
        })
        .unwrap_or_default();
    let mut ran = 0;
    for &(name, ci, co, k, s, p, h, w) in CASES {
        if !filters.is_empty() && !filters.iter().any(|f| name.contains(f)) {
            continue;
        }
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
        if args.list {
            println!(
                "{name:<34} {ci}->{co} {k}x{k} s{s} p{p} @ {h}x{w}  auto={}",
                ConvAlgo::auto(&g).name()
            );
            continue;
        }
        let mut rng = SplitMix64::new(0x5eed ^ ran as u64);
        let bound = 1.0 / ((ci * k * k) as f32).sqrt();
        let weight = rng.fill(co * ci * k * k, -bound, bound);
        let bias = rng.fill(co, -0.1, 0.1);
        let mut conv = Conv2d::new(weight, Some(bias), ci, co, (k, k), (s, s), (p, p))?;
        if let Some(a) = algo {
            if !a.supports(&g) {
                eprintln!("skip {name}: {} cannot compute it", a.name());
                continue;
            }
            conv = conv.with_algo(a)?;
        }
        let n = args.batch;
        let x = Tensor::from_vec(&[n, ci, h, w], rng.fill(n * ci * h * w, -1.0, 1.0))?;
        let mut out = Tensor::new();
        // Extra (input, output) pairs for --rotate; the first pair is `x` / `out`.
        let pairs = args.rotate.unwrap_or(1);
        let xs: Vec<Tensor> = (1..pairs).map(|_| x.clone()).collect();
        let mut outs: Vec<Tensor> = (1..pairs).map(|_| Tensor::new()).collect();
        let mut turn = 0usize;
        let flops = g.flops(h, w) * n as f64;
        let mut err = None;
        let case = if n == 1 {
            name.to_string()
        } else {
            format!("{name}_n{n}")
        };
        // Inside a hot section, as the models run their layers (see `runtime::hot`).
        let r = twinchange::runtime::hot(|| {
            measure(&case, threads, flops, 2, 5, args.min_seconds, || {
                turn = (turn + 1) % pairs;
                let r = match turn {
                    0 => conv.forward(&x, &mut out, act),
                    t => conv.forward(&xs[t - 1], &mut outs[t - 1], act),
                };
                if let Err(e) = r {
                    err = Some(e);
                }
            })
        });
        if let Some(e) = err {
            return Err(e);
        }
        r.print(args.json);
        if !args.json {
            eprintln!("  ({})", conv.algo().name());
        }
        if args.profile {
            twinchange::nn::profile::set_enabled(true);
            twinchange::runtime::hot(|| {
                for _ in 0..20 {
                    conv.forward(&x, &mut out, act)?;
                    twinchange::nn::profile::end_pass();
                }
                Ok::<_, Error>(())
            })?;
            twinchange::nn::profile::print();
            twinchange::nn::profile::set_enabled(false);
        }
        ran += 1;
    }
    if ran == 0 && !args.list {
        return Err(Error::invalid(format!(
            "no conv case matches {:?} (see --list)",
            args.case.unwrap_or_default()
        )));
    }
    Ok(())
}
