//! SGEMM benchmarks on the shapes of real layers, for every kernel family this CPU has
//! (scalar only on the smaller shapes). Throughput is in FLOP/s (criterion's "elem/s" with
//! one element per floating-point operation).
//!
//!     cargo bench --bench gemm [-- FILTER]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;
use twinchange::nn::kernels::{self, Act, BSource, Epilogue, Family, MatSource, PackedA};
use twinchange::nn::rng::SplitMix64;

/// (name, m, n, k, weights pre-packed like the nn layers, scalar too)
const CASES: &[(&str, usize, usize, usize, bool, bool)] = &[
    // conv as GEMM: m = out channels, k = in * kh * kw, n = H_out * W_out
    ("resnet18_layer1_conv3x3", 64, 3136, 576, true, true),
    ("resnet18_layer3_conv3x3", 256, 196, 2304, true, true),
    ("resnet18_layer4_conv3x3", 512, 49, 4608, true, false),
    ("yolov5n_c3_cv1_1x1", 16, 25600, 32, true, true),
    ("yolov5n_conv3x3_s2", 64, 1600, 288, true, true),
    // linear at batch 1 (pose MLP first layer) and for the 12 views
    ("mlp_fc800", 800, 1, 3328, true, true),
    ("mlp_fc800_x12", 800, 12, 3328, true, true),
    ("sgemm_1024", 1024, 1024, 1024, false, false),
    ("sgemm_2048", 2048, 2048, 2048, false, false),
];

fn rand(len: usize, seed: u64) -> Vec<f32> {
    let mut r = SplitMix64::new(seed);
    (0..len).map(|_| r.uniform_range(-1.0, 1.0)).collect()
}

fn bench(c: &mut Criterion) {
    // The native families (the emulated ones are for tests, not speed).
    let fams: Vec<_> = kernels::available_families()
        .into_iter()
        .filter(|f| !f.is_emulated())
        .collect();
    eprintln!(
        "gemm bench: families {fams:?}, {} threads",
        rayon::current_num_threads()
    );
    for &(name, m, n, k, packed, scalar) in CASES {
        let a = rand(m * k, 1);
        let b = rand(k * n, 2);
        let bias = rand(m, 3);
        let mut out = vec![0.0f32; m * n];
        let mut g = c.benchmark_group(name);
        g.throughput(Throughput::Elements((2 * m * n * k) as u64));
        g.sample_size(10);
        g.warm_up_time(Duration::from_millis(300));
        g.measurement_time(Duration::from_secs(2));
        for &f in &fams {
            if f == Family::Scalar && !scalar {
                continue;
            }
            if packed {
                // As a conv layer: packed weights, bias + SiLU fused into the store.
                let pa = PackedA::new_for(f, m, k, &a, k).unwrap();
                let ep = Epilogue {
                    bias: Some(&bias),
                    act: Act::Silu,
                    ..Default::default()
                };
                g.bench_function(format!("{f}"), |bch| {
                    bch.iter(|| kernels::sgemm_packed(&pa, n, black_box(&b), n, &mut out, n, &ep))
                });
                if n > 12 {
                    let src = MatSource {
                        b: &b,
                        k,
                        n,
                        ldb: n,
                    };
                    let src: &dyn BSource = &src;
                    g.bench_function(format!("{f}/bsource"), |bch| {
                        bch.iter(|| {
                            kernels::sgemm_packed_src(&pa, black_box(src), &mut out, n, &ep)
                        })
                    });
                }
            } else {
                let ep = Epilogue::default();
                g.bench_function(format!("{f}"), |bch| {
                    bch.iter(|| {
                        kernels::sgemm_with(f, m, n, k, black_box(&a), k, &b, n, &mut out, n, &ep)
                            .unwrap()
                    })
                });
            }
        }
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
