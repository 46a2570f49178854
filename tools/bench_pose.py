"""Pose rows side by side: `twinchange bench pose` vs torch and onnxruntime on the same
networks (the reference PoseFromShape port of tools/goldens_pose.py with the same seeded
weights, MultiView, 1024 image / 256 x 12 shape features), same thread count, float32:

  resnet18_224        torchvision ResNet-18, one 224x224 image
  shape_12_views      the shape encoder on the 12 views as one N=12 batch
  pose_query_cached   image encoder + MLP + heads with the shape features precomputed

The engines take turns over ROUNDS rounds (see `run`). Run via `tools/bench_compare.py pose`
(build `cargo build --release` first)."""
import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)


def _models():
    import torch
    import torchvision
    from goldens_pose import build_models, seed_module, seeded_uniform

    _, PoseEstimator = build_models()
    r18 = torchvision.models.resnet18(weights=None).eval()
    seed_module(r18)
    pose = PoseEstimator(shape="MultiView", shape_feature_dim=256).eval()
    seed_module(pose)
    x = torch.from_numpy(seeded_uniform("input.image", [1, 3, 224, 224], -2.0, 2.0).copy())
    views = torch.from_numpy(seeded_uniform("input.views", [12, 3, 224, 224], 0.0, 1.0).copy())

    class Query(torch.nn.Module):
        """A pose query with cached shape features: image encoder + MLP + the six heads."""

        def __init__(self, m):
            super().__init__()
            self.m = m

        def forward(self, im, shape_feature):
            m = self.m
            h = m.compress(torch.cat((shape_feature, m.img_encoder(im)), 1))
            return (m.fc_cls_azi(h), m.fc_cls_ele(h), m.fc_cls_inp(h),
                    m.fc_reg_azi(h), m.fc_reg_ele(h), m.fc_reg_inp(h))

    with torch.no_grad():
        feat = pose.shape_encoder(views.view(1, 12, 3, 224, 224))
    return {
        "resnet18_224": (r18, (x,)),
        "shape_12_views": (pose.shape_encoder.render_encoder, (views,)),
        "pose_query_cached": (Query(pose).eval(), (x, feat)),
    }


def _ort_session(model, args, path, threads):
    import onnxruntime as ort
    import torch
    names = [f"in{i}" for i in range(len(args))]
    try:
        torch.onnx.export(model, args, path, input_names=names, dynamo=False, opset_version=17)
    except TypeError:
        torch.onnx.export(model, args, path, input_names=names, opset_version=17)
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    feeds = {n: a.numpy() for n, a in zip(names, args)}
    return lambda: sess.run(None, feeds)


# Rounds of (ours, torch, onnxruntime); `--quick`: one.
ROUNDS = 3


def run(ctx, threads):
    """The engines take turns over ROUNDS rounds, in reversed order on odd rounds (as
    tools/bench_yolo.py does: this machine's speed drifts by 20-40% over tens of seconds, so
    one block per engine would compare different minutes). Ours runs every case in one
    `bench pose` process per round; each figure is the median of that engine's round medians,
    the note has the per-round ours/onnxruntime ratios, their median (the paired comparison),
    and the derived targets, taken within each of our runs and then their median."""
    import numpy as np
    import torch

    min_s = "0.5" if ctx.quick else "2.0"
    rounds = ctx.rounds(ROUNDS)
    models = _models()
    tmp = tempfile.TemporaryDirectory()
    sessions, notes = {}, {}
    for case, (model, args) in models.items():
        try:
            sessions[case] = _ort_session(model, args, os.path.join(tmp.name, f"{case}.onnx"),
                                          threads)
        except Exception as e:  # exporter unavailable: keep the torch column
            notes[case] = f"onnx export failed: {type(e).__name__}"
    times = {case: {"ours": [], "torch": [], "onnxruntime": []} for case in models}
    gflops, base_ms = {}, []

    def run_ours():
        res = ctx.ours(["pose", "--min-seconds", min_s, "--iters", "5"], threads)
        for case in models:
            r = res.get(case)
            times[case]["ours"].append(r["median_ms"] if r else float("nan"))
            if r and r.get("gflops"):
                gflops.setdefault(case, []).append(r["gflops"])
        # The derived targets compare our own cases within one run.
        base_ms.append(res["resnet18_224"]["median_ms"] if "resnet18_224" in res
                       else float("nan"))

    def run_torch():
        for case, (model, args) in models.items():
            with torch.no_grad():
                times[case]["torch"].append(ctx.median_ms(
                    lambda: model(*args), warmup=2,
                    iters=5 if case == "shape_12_views" else None))

    def run_ort():
        for case, f in sessions.items():
            times[case]["onnxruntime"].append(ctx.median_ms(
                f, warmup=2, iters=5 if case == "shape_12_views" else None))

    order = [run_ours, run_torch, run_ort]
    for rnd in range(rounds):
        for f in order if rnd % 2 == 0 else order[::-1]:
            f()
    tmp.cleanup()
    limits = {"pose_query_cached": 1.1, "shape_12_views": 12.0}
    rows = []
    for case in models:
        t = times[case]
        row = {"case": case, "ours": float(np.median(t["ours"])),
               "torch": float(np.median(t["torch"]))}
        parts = []
        if t["onnxruntime"]:
            row["onnxruntime"] = float(np.median(t["onnxruntime"]))
            per = [a / b for a, b in zip(t["ours"], t["onnxruntime"])]
            parts.append(f"ours/onnxruntime per round {'/'.join(f'{q:.2f}' for q in per)} "
                         f"(median {np.median(per):.2f})")
        vs_torch = [a / b for a, b in zip(t["ours"], t["torch"])]
        parts.append(f"ours/torch per round {'/'.join(f'{q:.2f}' for q in vs_torch)}")
        if case in notes:
            parts.append(notes[case])
        if case in gflops:
            parts.append(f"ours {np.median(gflops[case]):.1f} GFLOP/s")
        if case in limits:
            per = [a / b for a, b in zip(t["ours"], base_ms)]
            parts.append(f"{np.median(per):.2f}x our resnet18_224 "
                         f"(per round {'/'.join(f'{q:.2f}' for q in per)}; "
                         f"target <= {limits[case]})")
        row["note"] = "; ".join(parts)
        rows.append(row)
    return rows
