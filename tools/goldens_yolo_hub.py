"""Torch outputs of the architectures in the `yolov5` package's `models/hub/` (7.0.14) with
seeded random weights (tests/golden/yolo_hub.safetensors): YOLOv3, YOLOv3-SPP, YOLOv3-tiny
(nn.MaxPool2d, nn.ZeroPad2d), the BiFPN, FPN and PANet heads, P2 (stride 4), P3-P4, P6 and
P7 (five levels, `anchors: 3` as AutoAnchor leaves them), LeakyReLU, Ghost (GhostConv,
C3Ghost: depthwise 5x5 convs) and transformer (C3TR: nn.MultiheadAttention) YOLOv5s, and a v3.1-style model (Hardswish,
BottleneckCSP: `v3_yaml`); each
with nc = 3 and depth / width multiples capped
at 0.33 / 0.25 to keep the file small, on one 128x256 input. Also pickled checkpoints (as
train.py saves them: fp16 model objects) of YOLOv3-tiny, the Ghost and the transformer
YOLOv5s and the v3.1-style model (its BottleneckCSPs' own act LeakyReLU(0.1), as v3.x has it)
at width 0.0625
(tests/golden/yolo_hub_ckpt/), with torch's outputs after the fp16 round trip, for the
converter.

    .venv/bin/python tools/make_goldens.py yolo_hub

Weights as `twinchange::yolo::random::random_weights` makes them (`goldens_yolo.random_state`).
`Conv.default_act` is reset to SiLU before each model: the package's `parse_model` sets that
class attribute from a yaml's `activation` and never puts it back, so without the reset every
model built after the LeakyReLU one would use LeakyReLU too.
"""
import copy
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

MODELS = ["yolov3", "yolov3-spp", "yolov3-tiny", "yolov5-bifpn", "yolov5-fpn", "yolov5-panet",
          "yolov5-p2", "yolov5-p34", "yolov5-p6", "yolov5-p7", "yolov5s-LeakyReLU",
          "yolov5s-ghost", "yolov5s-transformer"]
CHECKPOINTS = ["yolov3-tiny", "yolov5s-ghost", "yolov5s-transformer"]
SHAPE = [1, 3, 128, 256]  # P7's stride 128 divides it
ROWS = 120  # about this many rows of each output are kept


def load_hub(hub, name):
    import yaml as pyyaml

    with open(os.path.join(hub, name + ".yaml")) as f:
        return pyyaml.safe_load(f)


def v3_yaml():
    """A v3.1-style yolov5s: Hardswish Convs, Focus, SPP and BottleneckCSP (the v5.0 layer
    list of goldens_yolo with C3 replaced), as v2.0-v3.1 checkpoints carry it."""
    from goldens_yolo import yaml_v5

    y = json.loads(json.dumps(yaml_v5(0.33, 0.50, 80)))
    for part in ("backbone", "head"):
        for layer in y[part]:
            if layer[2] == "C3":
                layer[2] = "BottleneckCSP"
    y["activation"] = "nn.Hardswish()"
    return y


def make(outdir):
    import logging

    import numpy as np
    import torch
    import stio
    from goldens_yolo import random_state, subsample, yolov5_modules
    from prng import SplitMix64

    DetectionModel = yolov5_modules()
    import yolov5.models.common as common
    from yolov5.utils.general import LOGGER

    LOGGER.setLevel(logging.WARNING)  # the model summaries
    hub = os.path.join(os.path.dirname(common.__file__), "hub")
    tensors, meta = {}, {}
    x = SplitMix64(5).uniform(int(np.prod(SHAPE))).reshape(SHAPE)
    for name in MODELS + ["v3-csp"]:
        common.Conv.default_act = torch.nn.SiLU()
        y = v3_yaml() if name == "v3-csp" else load_hub(hub, name)
        y["nc"] = 3
        y["depth_multiple"] = min(float(y.get("depth_multiple", 1.0)), 0.33)
        y["width_multiple"] = min(float(y.get("width_multiple", 1.0)), 0.25)
        y = json.loads(json.dumps(y))
        model = DetectionModel(json.loads(json.dumps(y)), ch=3).eval()
        ntens = random_state(model, 31)
        with torch.no_grad():
            out = model(torch.from_numpy(x))[0][0].numpy()
        idx, rows = subsample(out, max(1, out.shape[0] // ROWS))
        key = name.replace("-", "_")
        tensors[f"{key}_idx"] = idx
        tensors[f"{key}_rows"] = rows
        meta[key] = json.dumps({"yaml": y, "seed": 31, "tensors": ntens, "rows": int(out.shape[0]),
                                "input_seed": 5, "shape": SHAPE, "hub": name})
        print(f"{name}: {ntens} tensors, out {out.shape}", file=sys.stderr)
    # Pickled checkpoints as train.py saves them (fp16 model objects), for the converter:
    # small widths, and their torch outputs after the fp16 round trip.
    ckdir = os.path.join(outdir, "yolo_hub_ckpt")
    os.makedirs(ckdir, exist_ok=True)
    for name in CHECKPOINTS + ["v3-csp"]:
        common.Conv.default_act = torch.nn.SiLU()
        y = v3_yaml() if name == "v3-csp" else load_hub(hub, name)
        y.update(nc=3, depth_multiple=0.33, width_multiple=0.0625)
        model = DetectionModel(json.loads(json.dumps(y)), ch=3).eval()
        if name == "v3-csp":
            # As v3.x pickles its BottleneckCSPs: their own act is LeakyReLU(0.1).
            for m in model.modules():
                if isinstance(m, common.BottleneckCSP):
                    m.act = torch.nn.LeakyReLU(0.1)
        random_state(model, 37)
        model.names = ["red", "green", "blue"]
        pt = os.path.join(ckdir, name + ".pt")
        torch.save({"model": copy.deepcopy(model).half(), "epoch": -1}, pt)
        with torch.no_grad():
            out = model.half().float().fuse().eval()(torch.from_numpy(x))[0][0].numpy()
        idx, rows = subsample(out, max(1, out.shape[0] // ROWS))
        key = "ckpt_" + name.replace("-", "_")
        tensors[f"{key}_idx"] = idx
        tensors[f"{key}_rows"] = rows
        meta[key] = json.dumps({"checkpoint": f"yolo_hub_ckpt/{name}.pt", "rows": int(out.shape[0]),
                                "input_seed": 5, "shape": SHAPE})
        print(f"{pt}: {os.path.getsize(pt)} bytes, out {out.shape}", file=sys.stderr)
    common.Conv.default_act = torch.nn.SiLU()
    path = os.path.join(outdir, "yolo_hub.safetensors")
    stio.save(path, tensors, meta)
    print(f"wrote {path} ({os.path.getsize(path)} bytes)", file=sys.stderr)
