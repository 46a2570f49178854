"""YOLOv5 goldens (tests/golden/yolo_parity.safetensors) from the real ultralytics code.

    .venv/bin/python tools/make_goldens.py yolo

The torch reference is the `yolov5` PyPI package 7.0.14 (ultralytics YOLOv5 v7.0 packaged;
pinned in tools/requirements.txt, installed with --no-deps plus the few modules it imports):
its `DetectionModel` built from a yaml dict, and `torch.load` of the real checkpoint.

Stored (small: subsampled rows, not whole outputs):
- `real_*`: ../shared/data/weights/yolov5n.pt (fuse()d, fp32, eval) on a SplitMix64 input
  [1, 3, 256, 320] (seed 11, uniform [0, 1)): every 7th output row plus the 64 rows of highest
  objectness, and the sum of every column.
- `bus_*`: the letterboxed bus.jpg (cv2.imread + ultralytics letterbox) for auto=True
  (640x480) and auto=False (640x640): every 61st byte of the HWC image and the byte sum.
- `rand_{n,s,v5,n6}_*`: seeded random weights (the same stream as twinchange::yolo::random) for
  yolov5n, yolov5s (v6+ yaml), a v5.0 Focus/SPP model with nc=3 and width 0.25, on a
  SplitMix64 input [1, 3, 64, 96] (seed 5), and a P6 model (yolov5n6's layout: four levels,
  strides 8-64) with nc=4 on [1, 3, 128, 192] (seed 5): every 3rd output row.
"""
import json
import math
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, "..")
DATA = os.path.join(ROOT, "..", "shared", "data")
sys.path.insert(0, HERE)

from prng import SplitMix64  # noqa: E402
import stio  # noqa: E402

ANCHORS = [[10, 13, 16, 30, 33, 23], [30, 61, 62, 45, 59, 119], [116, 90, 156, 198, 373, 326]]
HEAD = [[-1, 1, "Conv", [512, 1, 1]], [-1, 1, "nn.Upsample", ["None", 2, "nearest"]],
        [[-1, 6], 1, "Concat", [1]], [-1, 3, "C3", [512, False]], [-1, 1, "Conv", [256, 1, 1]],
        [-1, 1, "nn.Upsample", ["None", 2, "nearest"]], [[-1, 4], 1, "Concat", [1]],
        [-1, 3, "C3", [256, False]], [-1, 1, "Conv", [256, 3, 2]], [[-1, 14], 1, "Concat", [1]],
        [-1, 3, "C3", [512, False]], [-1, 1, "Conv", [512, 3, 2]], [[-1, 10], 1, "Concat", [1]],
        [-1, 3, "C3", [1024, False]], [[17, 20, 23], 1, "Detect", ["nc", "anchors"]]]


def yaml_v6(gd, gw, nc=80):
    return {"nc": nc, "depth_multiple": gd, "width_multiple": gw, "anchors": ANCHORS,
            "backbone": [[-1, 1, "Conv", [64, 6, 2, 2]], [-1, 1, "Conv", [128, 3, 2]], [-1, 3, "C3", [128]],
                         [-1, 1, "Conv", [256, 3, 2]], [-1, 6, "C3", [256]], [-1, 1, "Conv", [512, 3, 2]],
                         [-1, 9, "C3", [512]], [-1, 1, "Conv", [1024, 3, 2]], [-1, 3, "C3", [1024]],
                         [-1, 1, "SPPF", [1024, 5]]],
            "head": HEAD, "ch": 3}


def yaml_v5(gd, gw, nc):
    return {"nc": nc, "depth_multiple": gd, "width_multiple": gw, "anchors": ANCHORS,
            "backbone": [[-1, 1, "Focus", [64, 3]], [-1, 1, "Conv", [128, 3, 2]], [-1, 3, "C3", [128]],
                         [-1, 1, "Conv", [256, 3, 2]], [-1, 9, "C3", [256]], [-1, 1, "Conv", [512, 3, 2]],
                         [-1, 9, "C3", [512]], [-1, 1, "Conv", [1024, 3, 2]], [-1, 1, "SPP", [1024, [5, 9, 13]]],
                         [-1, 3, "C3", [1024, False]]],
            "head": HEAD, "ch": 3}


def yaml_p6(gd, gw, nc):
    """yolov5n6.yaml's layout (P3-P6 outputs, strides 8-64, four anchor sets)."""
    return {"nc": nc, "depth_multiple": gd, "width_multiple": gw,
            "anchors": [[19, 27, 44, 40, 38, 94], [96, 68, 86, 152, 180, 137],
                        [140, 301, 303, 264, 238, 542], [436, 615, 739, 380, 925, 792]],
            "backbone": [[-1, 1, "Conv", [64, 6, 2, 2]], [-1, 1, "Conv", [128, 3, 2]], [-1, 3, "C3", [128]],
                         [-1, 1, "Conv", [256, 3, 2]], [-1, 6, "C3", [256]], [-1, 1, "Conv", [512, 3, 2]],
                         [-1, 9, "C3", [512]], [-1, 1, "Conv", [768, 3, 2]], [-1, 3, "C3", [768]],
                         [-1, 1, "Conv", [1024, 3, 2]], [-1, 3, "C3", [1024]], [-1, 1, "SPPF", [1024, 5]]],
            "head": [[-1, 1, "Conv", [768, 1, 1]], [-1, 1, "nn.Upsample", ["None", 2, "nearest"]],
                     [[-1, 8], 1, "Concat", [1]], [-1, 3, "C3", [768, False]],
                     [-1, 1, "Conv", [512, 1, 1]], [-1, 1, "nn.Upsample", ["None", 2, "nearest"]],
                     [[-1, 6], 1, "Concat", [1]], [-1, 3, "C3", [512, False]],
                     [-1, 1, "Conv", [256, 1, 1]], [-1, 1, "nn.Upsample", ["None", 2, "nearest"]],
                     [[-1, 4], 1, "Concat", [1]], [-1, 3, "C3", [256, False]],
                     [-1, 1, "Conv", [256, 3, 2]], [[-1, 20], 1, "Concat", [1]], [-1, 3, "C3", [512, False]],
                     [-1, 1, "Conv", [512, 3, 2]], [[-1, 16], 1, "Concat", [1]], [-1, 3, "C3", [768, False]],
                     [-1, 1, "Conv", [768, 3, 2]], [[-1, 12], 1, "Concat", [1]], [-1, 3, "C3", [1024, False]],
                     [[23, 26, 29, 32], 1, "Detect", ["nc", "anchors"]]],
            "ch": 3}


def yolov5_modules():
    """Import the packaged ultralytics code (and make `models.*` resolvable for torch.load)."""
    import importlib.util
    spec = importlib.util.find_spec("yolov5")
    if spec is None:
        raise SystemExit("pip install --no-deps yolov5==7.0.14 (see tools/requirements.txt)")
    pkg = os.path.dirname(spec.origin)
    if pkg not in sys.path:
        sys.path.insert(0, pkg)
    from yolov5.models.yolo import DetectionModel
    return DetectionModel


def random_state(model, seed):
    """Fill the state dict like twinchange::yolo::random (sorted names, one SplitMix64 stream)."""
    import torch
    sd = model.state_dict()
    rng = SplitMix64(seed)
    new = {}
    for name in sorted(sd):
        t = sd[name]
        if name.endswith("num_batches_tracked") or name.endswith(".anchors"):
            continue
        n = t.numel()
        if name.endswith("bn.weight") or name.endswith("bn.running_var"):
            v = rng.uniform_range(n, 0.5, 1.5)
        elif name.endswith("bn.bias") or name.endswith("bn.running_mean"):
            v = rng.uniform_range(n, -0.1, 0.1)
        elif name.endswith(".bias"):
            v = rng.uniform_range(n, -3.0, 0.0)
        else:
            fan_in = int(np.prod(t.shape[1:]))
            b = np.float32(math.sqrt(3.0 / fan_in))
            v = rng.uniform_range(n, -b, b)
        new[name] = torch.from_numpy(v.reshape(tuple(t.shape)))
    missing = [k for k in sd if k not in new and not k.endswith("num_batches_tracked") and not k.endswith(".anchors")]
    assert not missing, missing
    model.load_state_dict(new, strict=False)
    return len(new)


def subsample(out, step):
    idx = np.arange(0, out.shape[0], step, dtype=np.int32)
    return idx, out[idx]


def make(outdir):
    import torch
    DetectionModel = yolov5_modules()
    torch.set_num_threads(1)
    tensors, meta = {}, {}

    # --- real checkpoint
    ck = torch.load(os.path.join(DATA, "weights", "yolov5n.pt"), map_location="cpu", weights_only=False)
    m = (ck.get("ema") or ck["model"]).float().fuse().eval()
    x = SplitMix64(11).uniform(3 * 256 * 320).reshape(1, 3, 256, 320)
    with torch.no_grad():
        y = m(torch.from_numpy(x))[0][0].numpy()
    idx, rows = subsample(y, 7)
    top = np.argsort(-y[:, 4], kind="stable")[:64].astype(np.int32)
    tensors.update({"real_idx": idx, "real_rows": rows, "real_top_idx": top, "real_top_rows": y[top],
                    "real_colsum": y.astype(np.float64).sum(0).astype(np.float32)})
    meta["real"] = json.dumps({"seed": 11, "shape": [1, 3, 256, 320], "rows": int(y.shape[0])})

    # --- letterboxed bus.jpg
    import cv2
    from yolov5.utils.augmentations import letterbox
    im0 = cv2.imread(os.path.join(DATA, "images", "bus.jpg"))
    for name, auto in (("rect", True), ("square", False)):
        im = letterbox(im0, 640, stride=32, auto=auto)[0][:, :, ::-1]  # RGB, HWC
        flat = np.ascontiguousarray(im).reshape(-1)
        tensors[f"bus_{name}_sub"] = flat[::61].copy()
        tensors[f"bus_{name}_sum"] = np.array([int(flat.astype(np.int64).sum())], dtype=np.int64)
        meta[f"bus_{name}"] = json.dumps({"hw": list(im.shape[:2])})

    # --- seeded random models
    for name, yaml, seed, shape in (("n", yaml_v6(0.33, 0.25), 21, [1, 3, 64, 96]),
                                    ("s", yaml_v6(0.33, 0.50), 22, [1, 3, 64, 96]),
                                    ("v5", yaml_v5(0.33, 0.25, 3), 23, [1, 3, 64, 96]),
                                    ("n6", yaml_p6(0.33, 0.25, 4), 24, [1, 3, 128, 192])):
        xr = SplitMix64(5).uniform(int(np.prod(shape))).reshape(shape)
        model = DetectionModel(json.loads(json.dumps(yaml)), ch=3).eval()
        ntens = random_state(model, seed)
        with torch.no_grad():
            yr = model(torch.from_numpy(xr))[0][0].numpy()
        idx, rows = subsample(yr, 3)
        tensors[f"rand_{name}_idx"] = idx
        tensors[f"rand_{name}_rows"] = rows
        extra = {}
        if name in ("n", "n6"):
            # Test-time augmentation (detect.py --augment), P3-P5 and P3-P6.
            with torch.no_grad():
                ya = model(torch.from_numpy(xr), augment=True)[0][0].numpy()
            idx, rows = subsample(ya, 3)
            tensors[f"rand_{name}_aug_idx"] = idx
            tensors[f"rand_{name}_aug_rows"] = rows
            extra["rows_aug"] = int(ya.shape[0])
        meta[f"rand_{name}"] = json.dumps({"yaml": yaml, "seed": seed, "tensors": ntens,
                                           "rows": int(yr.shape[0]), "input_seed": 5, "shape": shape,
                                           **extra})
        print(f"rand_{name}: {ntens} tensors, out {yr.shape}, obj max {yr[:, 4].max():.3f}", file=sys.stderr)

    path = os.path.join(outdir, "yolo_parity.safetensors")
    stio.save(path, tensors, meta)
    print(f"wrote {path} ({os.path.getsize(path)} bytes)", file=sys.stderr)


if __name__ == "__main__":
    make(os.path.join(ROOT, "tests", "golden"))
