"""One convolution layer (conv + bias + SiLU, NCHW, batch 1) through onnxruntime beside
`twinchange bench conv --act silu` on the same shape, in alternating rounds:

    .venv/bin/python tools/ort_conv.py CASES [--threads 2] [--rounds 3] [--bin PATH]

CASES: comma-separated `twinchange bench conv --list` names, e.g.
yolov5s_conv3x3s2_128to256,yolov5s_c3_1x1_64to64. Each round times onnxruntime for at least a
second (intra_op_num_threads = threads, all graph optimisations) and then ours
(`--min-seconds 1`), and prints onnxruntime's median and fastest run with its GFLOP/s beside
ours. Alone, onnxruntime converts the NCHW input to its blocked NCHWc layout and back inside
the layer, which it does not do between the layers of a network: its per-node times inside a
network come from tools/ort_profile.py. Session 13 (Zen 3 VM, 2 threads) put its 3x3 s2 layers
at 163-178 GFLOP/s here, ours at 133-161.
"""
import argparse
import json
import os
import re
import subprocess
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def _shapes(binary):
    out = subprocess.run([binary, "bench", "conv", "--list"], check=True,
                         capture_output=True, text=True).stdout
    shapes = {}
    for line in out.splitlines():
        m = re.match(r"(\S+)\s+(\d+)->(\d+) (\d+)x\d+ s(\d+) p(\d+) @ (\d+)x(\d+)", line)
        if m:
            shapes[m.group(1)] = tuple(map(int, m.groups()[1:]))
    return shapes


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

    shapes = _shapes(a.bin)
    tmp = tempfile.mkdtemp(prefix="twinchange-ort-conv-")

    class ConvSilu(torch.nn.Module):
        def __init__(self, ci, co, k, s, pad):
            super().__init__()
            self.c = torch.nn.Conv2d(ci, co, k, s, pad)

        def forward(self, x):
            return torch.nn.functional.silu(self.c(x))

    for case in a.cases.split(","):
        if case not in shapes:
            raise SystemExit(f"ort_conv: no bench conv case named '{case}'")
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
            for _ in range(3):
                sess.run(None, {"x": xn})
            ts, t0 = [], time.perf_counter()
            while len(ts) < 20 or time.perf_counter() - t0 < 1.0:
                t = time.perf_counter()
                sess.run(None, {"x": xn})
                ts.append((time.perf_counter() - t) * 1e3)
            ts.sort()
            out = subprocess.run([a.bin, "--threads", str(a.threads), "bench", "conv", "--case",
                                  case, "--act", "silu", "--json", "--min-seconds", "1"],
                                 check=True, capture_output=True, text=True).stdout
            ours = next(json.loads(l) for l in out.splitlines() if l.startswith("{"))
            print(f"{case:34s} onnxruntime med {ts[len(ts) // 2]:7.3f} min {ts[0]:7.3f} ms "
                  f"({flops / ts[0] / 1e6:5.1f} GFLOP/s) | ours med {ours['median_ms']:7.3f} "
                  f"min {ours['min_ms']:7.3f} ms ({flops / ours['min_ms'] / 1e6:5.1f} GFLOP/s)",
                  flush=True)


if __name__ == "__main__":
    main()
