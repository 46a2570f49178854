"""SGEMM side by side: `twinchange bench gemm` vs torch.matmul (MKL) at the same thread count.

Rows: square 1024^3 and 2048^3, and GEMMs of real layers (conv as GEMM with m = out
channels, k = in*kh*kw, n = H*W; linear at batch 1). Run through tools/bench_compare.py:

    .venv/bin/python tools/bench_compare.py --threads 1,2 gemm
"""

# (case, m, n, k, packed): packed = weights pre-packed as the nn layers do.
CASES = [
    ("sgemm_1024", 1024, 1024, 1024, False),
    ("sgemm_2048", 2048, 2048, 2048, False),
    ("resnet18_layer1_conv3x3", 64, 3136, 576, True),
    ("resnet18_layer2_conv3x3", 128, 784, 1152, True),
    ("resnet18_layer3_conv3x3", 256, 196, 2304, True),
    ("resnet18_layer4_conv3x3", 512, 49, 4608, True),
    ("yolov5n_c3_cv1_1x1", 16, 25600, 32, True),
    ("yolov5n_conv3x3_s2", 64, 1600, 288, True),
    ("mlp_fc800", 800, 1, 3328, True),
    ("mlp_fc800_x12", 800, 12, 3328, True),
]


def run(ctx, threads):
    import torch

    rows = []
    for case, m, n, k, packed in CASES:
        args = ["gemm", "--m", str(m), "--n", str(n), "--k", str(k), "--name", case]
        if packed:
            args.append("--packed")
        if ctx.quick:
            args += ["--seconds", "0.3"]
        ours = ctx.ours(args, threads)[case]
        a = torch.rand(m, k) * 2 - 1
        b = torch.rand(k, n) * 2 - 1
        c = torch.empty(m, n)
        t = ctx.median_ms(lambda: torch.matmul(a, b, out=c))
        gf = 2.0 * m * n * k / (t * 1e-3) / 1e9
        rows.append({
            "case": case,
            "ours": ours["median_ms"],
            "torch": t,
            "note": f"ours {ours['gflops']:.1f} GF/s (min {ours['min_ms']:.3f} ms), torch {gf:.1f} GF/s",
        })
    return rows
