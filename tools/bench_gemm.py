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


# Rounds of (ours, torch) per case, in reversed order on odd rounds; `--quick`: one.
ROUNDS = 3


def run(ctx, threads):
    """Each case's figures are the medians of ROUNDS round medians, the engines taking turns
    (as tools/bench_yolo.py does; this machine's speed drifts over tens of seconds)."""
    import numpy as np
    import torch

    rounds = ctx.rounds(ROUNDS)
    rows = []
    for case, m, n, k, packed in CASES:
        args = ["gemm", "--m", str(m), "--n", str(n), "--k", str(k), "--name", case]
        if packed:
            args.append("--packed")
        if ctx.quick:
            args += ["--seconds", "0.3"]
        a = torch.rand(m, k) * 2 - 1
        b = torch.rand(k, n) * 2 - 1
        c = torch.empty(m, n)
        ours, mins, theirs = [], [], []

        def run_ours():
            r = ctx.ours(args, threads)[case]
            ours.append(r["median_ms"])
            mins.append(r["min_ms"])

        def run_torch():
            theirs.append(ctx.median_ms(lambda: torch.matmul(a, b, out=c)))

        for rnd in range(rounds):
            for f in (run_ours, run_torch) if rnd % 2 == 0 else (run_torch, run_ours):
                f()
        t, o = float(np.median(theirs)), float(np.median(ours))
        gf = lambda ms: 2.0 * m * n * k / (ms * 1e-3) / 1e9
        per = "/".join(f"{x / y:.2f}" for x, y in zip(ours, theirs))
        rows.append({
            "case": case,
            "ours": o,
            "torch": t,
            "note": f"ours {gf(o):.1f} GF/s (min {min(mins):.3f} ms), torch {gf(t):.1f} GF/s; "
                    f"ours/torch per round {per}",
        })
    return rows
