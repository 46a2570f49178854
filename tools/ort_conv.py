"""One convolution layer (conv + bias + SiLU, NCHW, batch 1) through onnxruntime beside
`twinchange bench conv --act silu` on the same shape, in alternating rounds:

    .venv/bin/python tools/ort_conv.py CASES [--threads 2] [--rounds 3] [--bin PATH]

CASES: comma-separated `twinchange bench conv --list` names, e.g.
yolov5s_conv3x3s2_128to256,yolov5s_c3_1x1_64to64. Each round times onnxruntime for at least a
second (`bench_compare.Ctx.stats_ms`: 20 runs at least; intra_op_num_threads = threads,
all graph optimisations) and then ours
(`--min-seconds 1`), and prints onnxruntime's median and fastest run with its GFLOP/s beside
ours. Alone, onnxruntime converts the NCHW input to its blocked NCHWc layout and back inside
the layer, which it does not do between the layers of a network: its per-node times inside a
network come from tools/ort_profile.py. Session 13 (Zen 3 VM, 2 threads) put its 3x3 s2 layers
at 163-178 GFLOP/s here, ours at 133-161.
"""
import argparse
import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bench_compare  # noqa: E402  (Ctx: runs `bench ... --json`, times Python callables)
import bench_conv  # noqa: E402  (_cases: the shapes `bench conv --list` names)


def main():
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cases")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--bin", default=os.path.join(HERE, "..", "target", "release", "twinchange"))
    a = p.parse_args()

    import onnxruntime as ort
    import torch

    ctx = bench_compare.Ctx(a.bin, quick=False)
    shapes = {c[0]: c[1:] for c in bench_conv._cases(ctx)}
    tmp = tempfile.mkdtemp(prefix="twinchange-ort-conv-")

    class ConvSilu(torch.nn.Module):
        def __init__(self, ci, co, k, s, pad):
            super().__init__()
            self.c = torch.nn.Conv2d(ci, co, k, s, pad)

        def forward(self, x):
            return torch.nn.functional.silu(self.c(x))

    cases = a.cases.split(",")
    unknown = [c for c in cases if c not in shapes]
    if unknown:
        raise SystemExit(f"ort_conv: no bench conv case named {', '.join(map(repr, unknown))} "
                         f"(see `twinchange bench conv --list`)")
    for case in cases:
        ci, co, k, s, pad, h, w = shapes[case]
        x = torch.rand(1, ci, h, w)
        path = os.path.join(tmp, f"{case}.onnx")
        with torch.no_grad():
            torch.onnx.export(ConvSilu(ci, co, k, s, pad).eval(), (x,), path, opset_version=17,
                              dynamo=False, input_names=["x"])
        so = ort.SessionOptions()
        so.intra_op_num_threads = a.threads
        so.inter_op_num_threads = 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        xn = x.numpy()
        oh, ow = (h + 2 * pad - k) // s + 1, (w + 2 * pad - k) // s + 1
        flops = 2 * ci * co * k * k * oh * ow
        for _ in range(a.rounds):
            med, lo = ctx.stats_ms(lambda: sess.run(None, {"x": xn}))
            ours = ctx.ours(["conv", "--case", case, "--act", "silu", "--min-seconds", "1"],
                            a.threads)[case]
            print(f"{case:34s} onnxruntime med {med:7.3f} min {lo:7.3f} ms "
                  f"({flops / lo / 1e6:5.1f} GFLOP/s) | ours med {ours['median_ms']:7.3f} "
                  f"min {ours['min_ms']:7.3f} ms ({flops / ours['min_ms'] / 1e6:5.1f} GFLOP/s)",
                  flush=True)


if __name__ == "__main__":
    main()
