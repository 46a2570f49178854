"""Per-node times of onnxruntime on the models `bench_compare.py` compares, to set beside
`twinchange --threads T bench yolo|pose --profile` (layer by layer).

    .venv/bin/python tools/ort_profile.py yolov5s [--threads 2] [--runs 40] [--imgsz 640x640] [--top 40]

MODEL: yolov5n (the shared checkpoint), yolov5s, yolov5m, yolov5l, yolov5x (the seeded random
weights of bench_yolo.py), resnet18 (torchvision, 224x224). The model is exported to ONNX as in
the benchmarks (opset 17, all graph optimisations, the same thread settings) and run `--runs`
times with onnxruntime's profiler; the table gives each node's median kernel time over the runs
(ms), its op and output shape, then the totals per op type. Medians, because shared machines
are noisy.
"""

import argparse
import json
import os
import statistics
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


# The random-weight YOLOv5 models of bench_yolo.py.
MULTIPLES = ("yolov5s", "yolov5m", "yolov5l", "yolov5x")


def _model(name, imgsz):
    import torch

    if name == "yolov5n" or name in MULTIPLES:
        import bench_yolo

        models = bench_yolo._torch_models([name])
        if name not in models:
            raise SystemExit(f"{name}: not available (yolov5n needs ../shared/data/weights/yolov5n.pt)")
        h, w = imgsz
        return models[name], torch.rand(1, 3, h, w)
    if name == "resnet18":
        import torchvision

        return torchvision.models.resnet18(weights=None).eval(), torch.rand(1, 3, 224, 224)
    raise SystemExit(f"unknown model {name!r} (yolov5n, yolov5s/m/l/x, resnet18)")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--imgsz", default="640x640", help="HxW for the YOLOv5 models")
    ap.add_argument("--top", type=int, default=40)
    a = ap.parse_args()
    try:
        h, w = (int(v) for v in a.imgsz.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--imgsz must be HxW, got {a.imgsz!r}")
    import onnxruntime as ort
    import torch

    model, x = _model(a.model, (h, w))
    tmp = tempfile.mkdtemp(prefix="twinchange-ort-profile-")
    path = os.path.join(tmp, f"{a.model}.onnx")
    with torch.no_grad():
        torch.onnx.export(model, (x,), path, opset_version=17, dynamo=False,
                          input_names=["input"], output_names=["output"])
    so = ort.SessionOptions()
    so.intra_op_num_threads = a.threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.enable_profiling = True
    so.profile_file_prefix = os.path.join(tmp, "ort")
    sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    xn = x.numpy()
    for _ in range(a.runs):
        sess.run(["output"], {"input": xn})
    with open(sess.end_profiling()) as f:
        events = json.load(f)
    per = {}
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            args = e.get("args", {})
            shape = args.get("output_type_shape", "")
            key = (e["name"][: -len("_kernel_time")], args.get("op_name", "?"), json.dumps(shape)[:70])
            per.setdefault(key, []).append(e["dur"] / 1000.0)
    rows = sorted(((statistics.median(v), k) for k, v in per.items()), reverse=True)
    print(f"{a.model}: onnxruntime {ort.__version__}, {a.threads} threads, {a.runs} runs; "
          f"sum of per-node medians {sum(t for t, _ in rows):.2f} ms")
    for t, (node, op, shape) in rows[: a.top]:
        print(f"{t:8.3f} ms  {op:12s} {node[:44]:44s} {shape}")
    by_op = {}
    for t, (_, op, _) in rows:
        by_op[op] = by_op.get(op, 0.0) + t
    print("per op type: " + ", ".join(f"{op} {t:.2f}" for op, t in sorted(by_op.items(), key=lambda kv: -kv[1])))


if __name__ == "__main__":
    main()
