//! torch parity of every nn op against the goldens of `tools/goldens_nn.py`
//! (regenerate: `.venv/bin/python tools/make_goldens.py nn`).
//!
//! Tolerance, unless a test says otherwise: max abs error <= 1e-4 * max|torch output|
//! (f32 GEMM summation order differs from torch's; 1e-4 relative is ~100 ulp of headroom
//! for the depths here, up to 576).

use serde_json::Value;
use twinchange::nn::{Act, Conv2d, ConvAlgo, Linear, Tensor, Weights, ops};

fn golden(name: &str) -> Weights {
    let p = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/");
    Weights::open(format!("{p}{name}")).expect("golden file (run tools/make_goldens.py nn)")
}

fn tensor(w: &Weights, name: &str) -> Tensor {
    let (s, d) = w.get_any(name).unwrap();
    Tensor::from_vec(&s, d).unwrap()
}

fn params(w: &Weights, case: &str) -> Value {
    serde_json::from_str(&w.metadata()[case]).unwrap()
}

fn u(p: &Value, k: &str) -> usize {
    p[k].as_u64().unwrap_or_else(|| panic!("param {k}")) as usize
}

/// Assert max |got - want| <= rel * max|want| (+ abs floor), with shapes equal.
fn check(case: &str, got: &Tensor, want: &Tensor, rel: f32, abs: f32) {
    assert_eq!(got.shape(), want.shape(), "{case}: shape");
    let scale = want.max_abs();
    let err = got
        .data()
        .iter()
        .zip(want.data())
        .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(
        err <= rel * scale + abs,
        "{case}: max abs err {err} > {rel} * {scale} + {abs}"
    );
}

/// Every conv class: 1x1 s1/s2, 3x3 s1/s2 (pad 1 and 0), 5x5, 6x6 s2 p2, 7x7 s2 p3, with odd
/// sizes and channel counts 3, 17, 35. Tolerance 1e-4 * max|y|.
#[test]
fn conv2d_matches_torch() {
    let w = golden("nn_conv.safetensors");
    let mut out = Tensor::new();
    let mut n_cases = 0;
    for case in w
        .metadata()
        .keys()
        .filter(|k| k.starts_with("conv") && !k.starts_with("convbn"))
    {
        let p = params(&w, case);
        let (k, s, pd) = (u(&p, "k"), u(&p, "stride"), u(&p, "pad"));
        let conv = Conv2d::load(
            &w.scope(case).scope("conv"),
            u(&p, "c_in"),
            u(&p, "c_out"),
            (k, k),
            (s, s),
            (pd, pd),
        )
        .unwrap();
        assert_eq!(
            conv.bias().is_some(),
            p["bias"].as_bool().unwrap(),
            "{case}"
        );
        let x = tensor(&w, &format!("{case}.x"));
        // The automatic choice, then every algorithm that can compute this shape.
        conv.forward(&x, &mut out, Act::None).unwrap();
        check(case, &out, &tensor(&w, &format!("{case}.y")), 1e-4, 0.0);
        for algo in ConvAlgo::ALL {
            if let Ok(c) = conv.clone().with_algo(algo) {
                c.forward(&x, &mut out, Act::None).unwrap();
                check(
                    &format!("{case} {algo:?}"),
                    &out,
                    &tensor(&w, &format!("{case}.y")),
                    1e-4,
                    0.0,
                );
            }
        }
        n_cases += 1;
    }
    assert!(n_cases >= 11, "only {n_cases} conv cases");
}

/// Conv + BatchNorm2d folded at load, then ReLU/SiLU fused: 1e-4 * max|y|.
#[test]
fn conv_bn_folding_matches_torch() {
    let w = golden("nn_conv.safetensors");
    let mut out = Tensor::new();
    for case in w.metadata().keys().filter(|k| k.starts_with("convbn")) {
        let p = params(&w, case);
        let (k, s, pd) = (u(&p, "k"), u(&p, "stride"), u(&p, "pad"));
        let sc = w.scope(case);
        let conv = Conv2d::load_bn(
            &sc.scope("conv"),
            &sc.scope("bn"),
            p["eps"].as_f64().unwrap() as f32,
            u(&p, "c_in"),
            u(&p, "c_out"),
            (k, k),
            (s, s),
            (pd, pd),
        )
        .unwrap();
        let act = if p["act"] == "relu" {
            Act::Relu
        } else {
            Act::Silu
        };
        conv.forward(&tensor(&w, &format!("{case}.x")), &mut out, act)
            .unwrap();
        check(case, &out, &tensor(&w, &format!("{case}.y")), 1e-4, 0.0);
    }
}

/// Linear for N = 1 (GEMV), 5 and 9 (GEMM), and Linear + BatchNorm1d + ReLU: 1e-4 * max|y|.
#[test]
fn linear_and_bn1d_match_torch() {
    let w = golden("nn_linear.safetensors");
    let mut out = Tensor::new();
    for case in w.metadata().keys() {
        let p = params(&w, case);
        let sc = w.scope(case);
        let (fi, fo) = (u(&p, "in_f"), u(&p, "out_f"));
        let (lin, act) = if case.starts_with("linearbn") {
            let eps = p["eps"].as_f64().unwrap() as f32;
            (
                Linear::load_bn(&sc.scope("lin"), &sc.scope("bn"), eps, fi, fo).unwrap(),
                Act::Relu,
            )
        } else {
            (Linear::load(&sc.scope("lin"), fi, fo).unwrap(), Act::None)
        };
        lin.forward(&tensor(&w, &format!("{case}.x")), &mut out, act)
            .unwrap();
        check(case, &out, &tensor(&w, &format!("{case}.y")), 1e-4, 0.0);
    }
}

/// Max pools 3/2/1, 5/1/2, 2/2/0 are exact (a max of the same floats).
#[test]
fn max_pool_matches_torch_exactly() {
    let w = golden("nn_pointwise.safetensors");
    let mut out = Tensor::new();
    for case in w.metadata().keys().filter(|k| k.starts_with("maxpool")) {
        let p = params(&w, case);
        ops::max_pool2d(
            &tensor(&w, &format!("{case}.x")),
            &mut out,
            u(&p, "k"),
            u(&p, "stride"),
            u(&p, "pad"),
        )
        .unwrap();
        check(case, &out, &tensor(&w, &format!("{case}.y")), 0.0, 0.0);
    }
}

/// Average pool: 1e-6 * max|y| + 1e-7; upsample and concat exact.
#[test]
fn avgpool_upsample_concat_match_torch() {
    let w = golden("nn_pointwise.safetensors");
    let mut out = Tensor::new();
    ops::adaptive_avg_pool_1x1(&tensor(&w, "avgpool.x"), &mut out).unwrap();
    check("avgpool", &out, &tensor(&w, "avgpool.y"), 1e-6, 1e-7);
    ops::upsample_nearest2x(&tensor(&w, "upsample.x"), &mut out).unwrap();
    check("upsample", &out, &tensor(&w, "upsample.y"), 0.0, 0.0);
    let (a, b, c) = (
        tensor(&w, "concat.a"),
        tensor(&w, "concat.b"),
        tensor(&w, "concat.c"),
    );
    ops::concat_channels(&[&a, &b, &c], &mut out).unwrap();
    check("concat", &out, &tensor(&w, "concat.y"), 0.0, 0.0);
}

/// Activations (in place) and softmax: max abs err <= 1e-6 (|x| <= 8, f32 exp/tanh).
#[test]
fn activations_and_softmax_match_torch() {
    let w = golden("nn_pointwise.safetensors");
    let x = tensor(&w, "act.x");
    for (name, act) in [
        ("relu", Act::Relu),
        ("silu", Act::Silu),
        ("leaky_relu_0.1", Act::LeakyRelu(0.1)),
        ("sigmoid", Act::Sigmoid),
        ("tanh", Act::Tanh),
    ] {
        let mut t = x.clone();
        ops::act_inplace(&mut t, act);
        check(name, &t, &tensor(&w, &format!("act.{name}")), 0.0, 1e-6);
    }
    let v = tensor(&w, "softmax.x");
    let s = Tensor::from_vec(&[v.len()], ops::softmax(v.data())).unwrap();
    check("softmax", &s, &tensor(&w, "softmax.y"), 0.0, 1e-6);
    let sig: Vec<f32> = x.data().iter().map(|&v| ops::sigmoid(v)).collect();
    check(
        "sigmoid fn",
        &Tensor::from_vec(x.shape(), sig).unwrap(),
        &tensor(&w, "act.sigmoid"),
        0.0,
        1e-6,
    );
}

/// A torchvision ResNet BasicBlock (eval), with and without a downsample branch, built from
/// its state dict as twinchange's ResNet-18 does it: conv1+bn1+ReLU, then conv2+bn2 with the
/// identity (or downsample(x)) added before the final ReLU in the GEMM store.
/// Tolerance 1e-4 * max|y|.
#[test]
fn resnet_basic_block_matches_torch() {
    let w = golden("nn_basicblock.safetensors");
    for case in w.metadata().keys() {
        let p = params(&w, case);
        let (ci, co, s) = (u(&p, "c_in"), u(&p, "c_out"), u(&p, "stride"));
        let b = w.scope(case).scope("block");
        let c1 = Conv2d::load_bn(
            &b.scope("conv1"),
            &b.scope("bn1"),
            1e-5,
            ci,
            co,
            (3, 3),
            (s, s),
            (1, 1),
        )
        .unwrap();
        let c2 = Conv2d::load_bn(
            &b.scope("conv2"),
            &b.scope("bn2"),
            1e-5,
            co,
            co,
            (3, 3),
            (1, 1),
            (1, 1),
        )
        .unwrap();
        let down = if b.contains("downsample.0.weight") {
            let d = b.scope("downsample");
            Some(
                Conv2d::load_bn(
                    &d.scope("0"),
                    &d.scope("1"),
                    1e-5,
                    ci,
                    co,
                    (1, 1),
                    (s, s),
                    (0, 0),
                )
                .unwrap(),
            )
        } else {
            None
        };
        let x = tensor(&w, &format!("{case}.x"));
        let (mut h, mut idn, mut y) = (Tensor::new(), Tensor::new(), Tensor::new());
        // Twice: the second run reuses every buffer and must give the same result.
        for _ in 0..2 {
            c1.forward(&x, &mut h, Act::Relu).unwrap();
            let res = match &down {
                Some(d) => {
                    d.forward(&x, &mut idn, Act::None).unwrap();
                    &idn
                }
                None => &x,
            };
            c2.forward_residual(&h, res, &mut y, Act::Relu, false)
                .unwrap();
            check(case, &y, &tensor(&w, &format!("{case}.y")), 1e-4, 0.0);
        }
        assert_eq!(down.is_some(), case == "block_downsample");
    }
}
