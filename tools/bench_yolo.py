"""YOLOv5 network latency: twinchange vs torch vs onnxruntime, same weights, same threads.

    .venv/bin/python tools/bench_compare.py --threads 2 yolo

Rows (input sizes h x w 640x640 and 640x480):
- yolov5n: the real checkpoint ../shared/data/weights/yolov5n.pt (converted for ours with
  tools/export_yolov5.py; loaded with the `yolov5` package for torch, fused, fp32, eval).
- yolov5s: there is no yolov5s checkpoint here, so all three run seeded random weights built
  from the v6+ yaml (depth 0.33, width 0.50): ours with `bench yolo --config s` (seed 0), torch
  and onnxruntime with the same SplitMix64 stream (tools/goldens_yolo.random_state, seed 0).
- yolov5n_detect_bus_640x480: the whole detection of bus.jpg as detect.py runs it, decoded
  image in, scaled boxes out: letterbox (rect: 640x480), forward, NMS at conf 0.25 / IoU 0.45,
  scale_boxes. Ours is `bench yolo --image` (`Detector::detect`: the Detect head runs on the
  candidate cells only, see `YoloModel::forward_candidates`); torch and onnxruntime run the
  `yolov5` package's letterbox (cv2), then the network, then its non_max_suppression and
  scale_boxes on torch tensors (what detect.py does with DetectMultiBackend for a .pt and an
  .onnx). Every engine's detections are counted as a check.
ONNX is exported from the same (fused) torch model per input size; onnxruntime runs with
intra_op_num_threads = threads, inter_op 1, all graph optimisations. The engines take turns
per case over ROUNDS rounds, in reversed order on odd rounds (so no engine always runs right
after another's warm-up or first in a quiet spell); each figure is the median of that engine's
round medians, and the note lists the per-round ours/onnxruntime ratios, their median (the
paired comparison: both engines of a round ran within seconds of each other) and the ratios
of the engines' fastest runs (on a shared machine whose noise only ever slows a run down,
the steadiest comparison).
"""
import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "..", "..", "shared", "data")
SIZES = [(640, 640), (640, 480)]
# Rounds of (ours, torch, onnxruntime) per case; `--quick`: one.
ROUNDS = 5


# Depth and width multiples of the random-weight models (ultralytics' yolov5?.yaml).
MULTIPLES = {"yolov5s": (0.33, 0.50), "yolov5m": (0.67, 0.75), "yolov5l": (1.0, 1.0),
             "yolov5x": (1.33, 1.25)}


def _torch_models(names):
    import torch
    import goldens_yolo as g
    DetectionModel = g.yolov5_modules()
    models = {}
    for name in names:
        if name == "yolov5n":
            pt = os.path.join(DATA, "weights", "yolov5n.pt")
            if os.path.exists(pt):
                ck = torch.load(pt, map_location="cpu", weights_only=False)
                models[name] = (ck.get("ema") or ck["model"]).float().fuse().eval()
            continue
        m = DetectionModel(g.yaml_v6(*MULTIPLES[name]), ch=3).eval()
        g.random_state(m, 0)
        models[name] = m.fuse().eval()
    return models


def _detect_fn(image):
    """detect.py's path for one image, given the network as a function of the input tensor
    (the torch model, or onnxruntime's session wrapped to return a tensor): letterbox, the
    network, non_max_suppression, scale_boxes. Returns the detections tensor."""
    import cv2
    import numpy as np
    import torch
    import goldens_yolo as g
    g.yolov5_modules()
    from yolov5.utils.augmentations import letterbox
    from yolov5.utils.general import non_max_suppression, scale_boxes
    im0 = cv2.imread(image)

    def detect(net):
        im = letterbox(im0, 640, stride=32, auto=True)[0]
        im = np.ascontiguousarray(im.transpose((2, 0, 1))[::-1])
        t = torch.from_numpy(im).float() / 255
        pred = net(t[None])
        det = non_max_suppression(pred, 0.25, 0.45, None, False, max_det=1000)[0]
        det[:, :4] = scale_boxes(t.shape[1:], det[:, :4], im0.shape).round()
        return det
    return detect


def _ort_net(sess):
    """onnxruntime's session as a function of a torch tensor returning one (what
    DetectMultiBackend does for an .onnx)."""
    import torch
    return lambda t: torch.from_numpy(sess.run(["output0"], {"images": t.numpy()})[0])


def run(ctx, threads):
    return compare(ctx, threads, ["yolov5n", "yolov5s"], SIZES, ROUNDS)


def compare(ctx, threads, names, sizes, rounds, min_seconds=1.0, iters=None):
    """Rows for the models `names` at the input sizes `sizes`, the engines taking turns over
    `rounds` rounds (as `ctx.rounds(rounds)` gives them: one with `--quick`, N with `--rounds
    N`); ours runs at least `min_seconds` per round, torch and onnxruntime `iters` timed runs
    (default: `Ctx.stats_ms`'), after as many warm-ups."""
    import numpy as np
    import torch
    import onnxruntime as ort
    import export_yolov5

    tmp = tempfile.mkdtemp(prefix="twinchange-bench-yolo-")
    src = {}
    pt = os.path.join(DATA, "weights", "yolov5n.pt")
    if "yolov5n" in names and os.path.exists(pt):
        st = os.path.join(tmp, "yolov5n.safetensors")
        ck = export_yolov5.load_checkpoint(pt)
        tensors, meta = export_yolov5.extract(ck, "yolov5n.pt")
        export_yolov5.save_safetensors(st, tensors, meta)
        src["yolov5n"] = ["--weights", st]
    for name in names:
        if name in MULTIPLES:
            src[name] = ["--config", name[len("yolov5"):]]
    # The memory target (yolov5s at 640): --low-memory (one packed weight copy, no Winograd)
    # in a process of its own; the default policy's peak RSS comes from the timed rounds
    # below (each case runs in its own process).
    lowmem = {}
    if "yolov5s" in names:
        lowmem = ctx.ours(["yolo", "--config", "s", "--imgsz", "640x640", "--low-memory"],
                          threads)

    models = _torch_models(names)
    bus = os.path.join(DATA, "images", "bus.jpg")
    detect = None
    if "yolov5n" in src and (640, 480) in sizes and os.path.exists(bus):
        detect = _detect_fn(bus)
    cases = []
    for name, model in models.items():
        for h, w in sizes:
            case = f"{name}_{h}x{w}"
            x = torch.rand(1, 3, h, w)
            onnx_path = os.path.join(tmp, f"{case}.onnx")
            with torch.no_grad():
                torch.onnx.export(model, (x,), onnx_path, opset_version=17, dynamo=False,
                                  input_names=["images"], output_names=["output0"])
            so = ort.SessionOptions()
            so.intra_op_num_threads = threads
            so.inter_op_num_threads = 1
            so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])
            cases.append((name, h, w, case, model, x, sess))
    sessions = {(name, h, w): sess for name, h, w, _, _, _, sess in cases}
    # The three engines take turns on each case, ROUNDS times over (this machine's speed
    # drifts by 20-40% over tens of seconds: one block per engine would compare different
    # minutes). Each engine's figure is the median of its per-round medians.
    rounds = ctx.rounds(rounds)
    # (median, fastest) per round, per case and engine; our peak RSS per case.
    times = {c[3]: {"ours": [], "torch": [], "onnxruntime": []} for c in cases}
    if detect is not None:
        times["yolov5n_detect_bus_640x480"] = {"ours": [], "torch": [], "onnxruntime": []}
    rss = {}
    fullhead = []  # ours through the full head output, per round (`bench yolo --image`)
    min_s = "0.5" if ctx.quick else str(min_seconds)
    timing = {"warmup": iters, "iters": iters, "min_seconds": 0.0} if iters else {}
    for rnd in range(rounds):
        for name, h, w, case, model, x, sess in cases:
            with_detect = detect is not None and name == "yolov5n" and (h, w) == (640, 480)
            dcase = f"{name}_detect_bus_{h}x{w}"

            def run_ours():
                args = ["yolo", *src[name], "--imgsz", f"{h}x{w}", "--min-seconds", min_s]
                if iters:
                    args += ["--iters", str(iters)]
                if with_detect:
                    args += ["--image", bus]
                res = ctx.ours(args, threads)
                r = res.get(case)
                times[case]["ours"].append(
                    (r["median_ms"], r["min_ms"]) if r else (float("nan"),) * 2)
                if r and r.get("peak_rss_mb"):
                    rss[case] = max(rss.get(case, 0.0), r["peak_rss_mb"])
                if with_detect:
                    d = res.get(dcase)
                    times[dcase]["ours"].append(
                        (d["median_ms"], d["min_ms"]) if d else (float("nan"),) * 2)
                    fh = res.get(f"{name}_detect_fullhead_bus_{h}x{w}")
                    fullhead.append(fh["median_ms"] if fh else float("nan"))

            def run_torch():
                with torch.no_grad():
                    times[case]["torch"].append(ctx.stats_ms(lambda: model(x), **timing))
                    if with_detect:
                        times[dcase]["torch"].append(
                            ctx.stats_ms(lambda: detect(model), **timing))

            def run_ort():
                xn = x.numpy()
                times[case]["onnxruntime"].append(
                    ctx.stats_ms(lambda: sess.run(["output0"], {"images": xn}), **timing))
                if with_detect:
                    net = _ort_net(sess)
                    times[dcase]["onnxruntime"].append(
                        ctx.stats_ms(lambda: detect(net), **timing))

            order = [run_ours, run_torch, run_ort]
            for f in order if rnd % 2 == 0 else order[::-1]:
                f()
    rows = []
    # Each detection row after its forward row.
    row_cases = []
    for name, h, w, case, *_ in cases:
        row_cases.append((name, h, w, case))
        if f"{name}_detect_bus_{h}x{w}" in times:
            row_cases.append((name, h, w, f"{name}_detect_bus_{h}x{w}"))
    for name, h, w, case in row_cases:
        t = times[case]
        row = {"case": case, **{k: float(np.median([m for m, _ in v])) for k, v in t.items()}}
        ratios = [a[0] / b[0] for a, b in zip(t["ours"], t["onnxruntime"])]
        per = "/".join(f"{q:.2f}" for q in ratios)
        lo = {k: min(f for _, f in v) for k, v in t.items()}
        vs_torch = np.median([a[0] / b[0] for a, b in zip(t["ours"], t["torch"])])
        row["note"] = (f"ours/onnxruntime per round {per} (median {np.median(ratios):.2f}; "
                       f"ours/torch {vs_torch:.2f}); "
                       f"of the minima "
                       f"{lo['ours'] / lo['onnxruntime']:.2f}x onnxruntime, "
                       f"{lo['ours'] / lo['torch']:.2f}x torch")
        if "_detect_" in case:
            with torch.no_grad():
                found = {"torch": len(detect(models[name])),
                         "onnxruntime": len(detect(_ort_net(sessions[(name, h, w)])))}
            row["note"] += (f"; detections: torch {found['torch']}, onnxruntime "
                            f"{found['onnxruntime']}; ours through the full head "
                            f"{np.median(fullhead):.1f} ms")
        if name in MULTIPLES:
            row["note"] += "; random weights (no checkpoint)"
        if name == "yolov5s":
            if (h, w) == (640, 640):
                lm = lowmem.get(case, {})
                if rss.get(case) and lm.get("peak_rss_mb"):
                    row["note"] += (f"; peak RSS {rss[case]:.1f} MB, with --low-memory "
                                    f"{lm['median_ms']:.1f} ms and {lm['peak_rss_mb']:.1f} MB")
        rows.append(row)
    return rows
