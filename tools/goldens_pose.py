"""Goldens for the pose area (ResNet-18, PoseFromShape), written into tests/golden/pose_*.

    .venv/bin/python tools/make_goldens.py pose

The full-size networks (~25M parameters) are never stored: their weights are seeded random
values from `tools/prng.py` (one SplitMix64 stream per tensor, seeded by the tensor's name),
which the Rust tests regenerate bit-for-bit (`twinchange::pose::seeded`). Inputs are seeded the
same way. Only the outputs, decoded angles and small inputs are stored.

This module also holds a faithful port of the reference PoseFromShape model
(YoungXIAO13/PoseFromShape auxiliary/model.py + auxiliary/resnet.py), of its test-time
preprocessing (auxiliary/dataset.py `resize_pad`), decoding (evaluation.py `val`) and rotation
metrics (auxiliary/utils.py `angles_to_matrix`, `rotation_err`), used here and by
`tools/bench_pose.py`.
"""
import math
import os
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import prng  # noqa: E402
import stio  # noqa: E402

SEED = 0x5E_ED0F_9053  # base seed of every seeded tensor of this area (== Rust pose::seeded::SEED)
MASK = (1 << 64) - 1


# --------------------------------------------------------------------------------------------
# Seeded tensors (== src/pose/seeded.rs)
# --------------------------------------------------------------------------------------------
def fnv1a64(s: str) -> int:
    h = 0xCBF29CE484222325
    for b in s.encode():
        h ^= b
        h = (h * 0x100000001B3) & MASK
    return h


def seeded_uniform(name, shape, lo, hi):
    n = int(np.prod(shape)) if len(shape) else 1
    r = prng.SplitMix64(SEED ^ fnv1a64(name))
    return r.uniform_range(n, lo, hi).reshape(shape)


def role_range(role, shape):
    """Value range for a tensor role: w (conv/linear weight), b (bias), bn_w/bn_b/bn_m/bn_v."""
    if role == "w":
        fan_in = int(np.prod(shape[1:]))
        a = float(np.float32(math.sqrt(3.0 / fan_in)))
        return -a, a
    return {"b": (-0.1, 0.1), "bn_w": (0.8, 1.2), "bn_b": (-0.1, 0.1),
            "bn_m": (-0.1, 0.1), "bn_v": (0.8, 1.2)}[role]


def seed_module(model, prefix=""):
    """Fill every parameter/buffer of `model` with the seeded values of its (prefixed) name."""
    import torch
    roles = {}
    for mname, m in model.named_modules():
        p = (mname + ".") if mname else ""
        if isinstance(m, (torch.nn.Conv1d, torch.nn.Conv2d, torch.nn.Linear)):
            roles[p + "weight"] = "w"
            if m.bias is not None:
                roles[p + "bias"] = "b"
        elif isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
            roles.update({p + "weight": "bn_w", p + "bias": "bn_b", p + "running_mean": "bn_m",
                          p + "running_var": "bn_v"})
    sd = model.state_dict()
    new = {}
    for k, v in sd.items():
        if k.endswith("num_batches_tracked"):
            new[k] = torch.zeros_like(v)
            continue
        lo, hi = role_range(roles[k], list(v.shape))
        new[k] = torch.from_numpy(seeded_uniform(prefix + k, list(v.shape), lo, hi).copy())
    model.load_state_dict(new)
    return {k: v.numpy() for k, v in new.items() if not k.endswith("num_batches_tracked")}


# --------------------------------------------------------------------------------------------
# The reference model (port of auxiliary/resnet.py and auxiliary/model.py)
# --------------------------------------------------------------------------------------------
def build_models():
    import torch
    import torch.nn as nn
    import torch.nn.functional as F

    def conv3x3(i, o, stride=1):
        return nn.Conv2d(i, o, kernel_size=3, stride=stride, padding=1, bias=False)

    class BasicBlock(nn.Module):
        expansion = 1

        def __init__(self, inplanes, planes, stride=1, downsample=None):
            super().__init__()
            self.conv1 = conv3x3(inplanes, planes, stride)
            self.bn1 = nn.BatchNorm2d(planes)
            self.relu = nn.ReLU(inplace=True)
            self.conv2 = conv3x3(planes, planes)
            self.bn2 = nn.BatchNorm2d(planes)
            self.downsample = downsample

        def forward(self, x):
            residual = x
            out = self.relu(self.bn1(self.conv1(x)))
            out = self.bn2(self.conv2(out))
            if self.downsample is not None:
                residual = self.downsample(x)
            return self.relu(out + residual)

    class ResNet(nn.Module):
        def __init__(self, layers=(2, 2, 2, 2), input_channel=3, num_classes=1000, features=64):
            super().__init__()
            self.inplanes = features
            self.conv1 = nn.Conv2d(input_channel, features, kernel_size=7, stride=2, padding=3, bias=False)
            self.bn1 = nn.BatchNorm2d(features)
            self.relu = nn.ReLU(inplace=True)
            self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
            self.layer1 = self._make_layer(features, layers[0])
            self.layer2 = self._make_layer(features * 2, layers[1], stride=2)
            self.layer3 = self._make_layer(features * 4, layers[2], stride=2)
            self.layer4 = self._make_layer(features * 8, layers[3], stride=2)
            self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
            self.fc = nn.Linear(features * 8, num_classes)

        def _make_layer(self, planes, blocks, stride=1):
            downsample = None
            if stride != 1 or self.inplanes != planes:
                downsample = nn.Sequential(nn.Conv2d(self.inplanes, planes, kernel_size=1, stride=stride, bias=False),
                                           nn.BatchNorm2d(planes))
            layers = [BasicBlock(self.inplanes, planes, stride, downsample)]
            self.inplanes = planes
            for _ in range(1, blocks):
                layers.append(BasicBlock(self.inplanes, planes))
            return nn.Sequential(*layers)

        def forward(self, x):
            x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
            x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
            x = self.avgpool(x).view(x.size(0), -1)
            return self.fc(x)

    def resnet18(**kw):
        return ResNet((2, 2, 2, 2), **kw)

    class ShapeEncoderMV(nn.Module):
        def __init__(self, feature_dim=256, channels=3):
            super().__init__()
            self.render_encoder = resnet18(input_channel=channels, num_classes=feature_dim)

        def forward(self, renders):
            N, K, C, H, W = renders.size()
            f = self.render_encoder(renders.view(N * K, C, H, W))
            return f.view(N, -1)

    class ShapeEncoderPC(nn.Module):
        def __init__(self, feature_dim=1024):
            super().__init__()
            self.conv1 = nn.Conv1d(3, 64, 1)
            self.conv2 = nn.Conv1d(64, 128, 1)
            self.conv3 = nn.Conv1d(128, feature_dim, 1)
            self.bn1 = nn.BatchNorm1d(64)
            self.bn2 = nn.BatchNorm1d(128)
            self.bn3 = nn.BatchNorm1d(feature_dim)
            self.feature_dim = feature_dim

        def forward(self, shapes):
            x = F.relu(self.bn1(self.conv1(shapes)))
            x = F.relu(self.bn2(self.conv2(x)))
            x = self.bn3(self.conv3(x))
            x, _ = torch.max(x, 2)
            return x.view(-1, self.feature_dim)

    class PoseEstimator(nn.Module):
        def __init__(self, view_num=12, img_feature_dim=1024, shape_feature_dim=256,
                     azi_classes=24, ele_classes=12, inp_classes=24, shape="MultiView"):
            super().__init__()
            if shape == "PointCloud":
                self.shape_encoder = ShapeEncoderPC(feature_dim=shape_feature_dim)
            else:
                self.shape_encoder = ShapeEncoderMV(feature_dim=shape_feature_dim)
            sdim = shape_feature_dim * view_num if shape != "PointCloud" else shape_feature_dim
            self.img_encoder = resnet18(num_classes=img_feature_dim)
            self.compress = nn.Sequential(nn.Linear(sdim + img_feature_dim, 800), nn.BatchNorm1d(800), nn.ReLU(inplace=True),
                                          nn.Linear(800, 400), nn.BatchNorm1d(400), nn.ReLU(inplace=True),
                                          nn.Linear(400, 200), nn.BatchNorm1d(200), nn.ReLU(inplace=True))
            self.fc_cls_azi = nn.Linear(200, azi_classes)
            self.fc_cls_ele = nn.Linear(200, ele_classes)
            self.fc_cls_inp = nn.Linear(200, inp_classes)
            self.fc_reg_azi = nn.Linear(200, azi_classes)
            self.fc_reg_ele = nn.Linear(200, ele_classes)
            self.fc_reg_inp = nn.Linear(200, inp_classes)

        def forward(self, im, shape):
            img_feature = self.img_encoder(im)
            shape_feature = self.shape_encoder(shape)
            x = self.compress(torch.cat((shape_feature, img_feature), 1))
            return [self.fc_cls_azi(x), self.fc_cls_ele(x), self.fc_cls_inp(x),
                    self.fc_reg_azi(x), self.fc_reg_ele(x), self.fc_reg_inp(x)]

    return resnet18, PoseEstimator


# --------------------------------------------------------------------------------------------
# Reference decoding / rotation metrics (evaluation.py val, auxiliary/utils.py)
# --------------------------------------------------------------------------------------------
def decode(out, bin_size=15):
    import torch
    preds = [o.topk(1, 1, True, True)[1].view(-1) for o in out[:3]]
    res = []
    for n in range(3):
        d = out[n + 3]
        delta = d[torch.arange(d.size(0)), preds[n].long()].tanh() / 2
        res.append((preds[n].float() + delta + 0.5) * bin_size)
    return torch.stack(res, 1)


def angles_to_matrix(angles):
    import torch
    azi, ele, rol = angles[:, 0], angles[:, 1], angles[:, 2]
    e = [torch.cos(rol) * torch.cos(azi) - torch.sin(rol) * torch.cos(ele) * torch.sin(azi),
         torch.sin(rol) * torch.cos(azi) + torch.cos(rol) * torch.cos(ele) * torch.sin(azi),
         torch.sin(ele) * torch.sin(azi),
         -torch.cos(rol) * torch.sin(azi) - torch.sin(rol) * torch.cos(ele) * torch.cos(azi),
         -torch.sin(rol) * torch.sin(azi) + torch.cos(rol) * torch.cos(ele) * torch.cos(azi),
         torch.sin(ele) * torch.cos(azi),
         torch.sin(rol) * torch.sin(ele),
         -torch.cos(rol) * torch.sin(ele),
         torch.cos(ele)]
    return torch.stack(e, 1)


def rotation_err(preds, targets):
    import torch
    preds, targets = preds.double().clone(), targets.double().clone()
    preds[:, 1] -= 180.
    preds[:, 2] -= 180.
    targets[:, 1] -= 180.
    targets[:, 2] -= 180.
    rp = angles_to_matrix(preds * np.pi / 180.)
    rt = angles_to_matrix(targets * np.pi / 180.)
    return torch.acos(((rp * rt).sum(1).clamp(-1., 3.) - 1.) / 2) * 180. / np.pi


def resize_pad(im, dim=224):
    """auxiliary/dataset.py resize_pad, as the reference test path runs it."""
    import torchvision.transforms as transforms
    w, h = im.size
    im = transforms.functional.resize(im, int(dim * min(w, h) / max(w, h)))
    left = int(np.ceil((dim - im.size[0]) / 2))
    right = int(np.floor((dim - im.size[0]) / 2))
    top = int(np.ceil((dim - im.size[1]) / 2))
    bottom = int(np.floor((dim - im.size[1]) / 2))
    return transforms.functional.pad(im, (left, top, right, bottom))


# --------------------------------------------------------------------------------------------
# Goldens
# --------------------------------------------------------------------------------------------
def _convert(kind, pth, out):
    subprocess.run([sys.executable, os.path.join(HERE, "export_weights.py"), kind, pth, out], check=True)
    return stio.load(out)


def _assert_same(converted, generated, what):
    if set(converted) != set(generated):
        raise AssertionError(f"{what}: converter names differ: {sorted(set(converted) ^ set(generated))[:10]}")
    for k, v in generated.items():
        if converted[k].shape != v.shape or not np.array_equal(converted[k], v):
            raise AssertionError(f"{what}: tensor {k} differs after conversion")


def _pose_case(outdir, tmp, name, shape, shape_dim, view_hw, points):
    import torch
    _, PoseEstimator = build_models()
    model = PoseEstimator(shape=shape, shape_feature_dim=shape_dim).eval()
    gen = seed_module(model)
    # the reference checkpoint format: DataParallel names inside a training-state dict
    ckpt = {"epoch": 7, "state_dict": {"module." + k: v for k, v in model.state_dict().items()},
            "best_acc": 12.5, "losses": np.zeros((3, 2)), "accuracies": np.zeros((3, 2))}
    pth = os.path.join(tmp, f"{name}.pth")
    torch.save(ckpt, pth)
    conv, meta = _convert("posefromshape", pth, os.path.join(tmp, f"{name}.safetensors"))
    _assert_same(conv, gen, name)
    # a checkpoint that does not fit is refused, naming the tensors
    bad = dict(ckpt["state_dict"])
    bad["module.extra.weight"] = bad.pop("module.fc_reg_inp.weight")
    torch.save({"state_dict": bad}, pth + ".bad")
    r = subprocess.run([sys.executable, os.path.join(HERE, "export_weights.py"), "posefromshape", pth + ".bad",
                        os.path.join(tmp, "bad.safetensors")], capture_output=True, text=True)
    assert r.returncode != 0 and "fc_reg_inp.weight" in r.stderr and "extra.weight" in r.stderr, r.stderr
    assert meta["shape_encoder"] == shape and int(meta["shape_feature_dim"]) == shape_dim, meta

    im = torch.from_numpy(seeded_uniform("input.image", [1, 3, 224, 224], -2.0, 2.0).copy())
    if shape == "PointCloud":
        sh = torch.from_numpy(seeded_uniform("input.points", [1, 3, points], 0.0, 1.0).copy())
    else:
        sh = torch.from_numpy(seeded_uniform("input.views", [1, 12, 3, view_hw, view_hw], 0.0, 1.0).copy())
    with torch.no_grad():
        out = model(im, sh)
        if shape == "PointCloud":
            feat = model.shape_encoder(sh)
        else:
            feat = model.shape_encoder(sh)
    angles = decode(out)
    names = ["cls_azi", "cls_ele", "cls_inp", "reg_azi", "reg_ele", "reg_inp"]
    t = {n: o.numpy().astype(np.float32) for n, o in zip(names, out)}
    t["angles"] = angles.numpy().astype(np.float32)
    t["shape_feature"] = feat.numpy().astype(np.float32)
    stio.save(os.path.join(outdir, f"pose_{name}.safetensors"), t,
              {"shape": shape, "shape_feature_dim": shape_dim, "view_hw": view_hw, "points": points,
               "seed": SEED, "torch": torch.__version__})
    print(f"pose_{name}: angles {angles.numpy().tolist()}", file=sys.stderr)


def _resnet_case(outdir, tmp):
    import torch
    import torchvision
    model = torchvision.models.resnet18(weights=None).eval()
    gen = seed_module(model)
    pth = os.path.join(tmp, "resnet18.pth")
    torch.save(model.state_dict(), pth)
    conv, _ = _convert("resnet18", pth, os.path.join(tmp, "resnet18.safetensors"))
    _assert_same(conv, gen, "resnet18")
    x = torch.from_numpy(seeded_uniform("input.image", [1, 3, 224, 224], -2.0, 2.0).copy())
    # a second, odd-sized batch element exercises N=2 and non-224 sizes in the feature mode
    x2 = torch.from_numpy(seeded_uniform("input.small", [2, 3, 97, 61], -2.0, 2.0).copy())
    x3 = torch.from_numpy(seeded_uniform("input.even", [2, 3, 96, 64], -2.0, 2.0).copy())
    with torch.no_grad():
        logits = model(x)
        trunk = torch.nn.Sequential(*list(model.children())[:-1])
        feats = trunk(x2).flatten(1)
        feats_even = trunk(x3).flatten(1)
    stio.save(os.path.join(outdir, "pose_resnet18.safetensors"),
              {"logits": logits.numpy(), "features_small": feats.numpy(), "features_even": feats_even.numpy()},
              {"seed": SEED, "torchvision": torchvision.__version__})


def _rotation_case(outdir):
    import torch
    rs = np.random.RandomState(3)
    n = 64
    # network-range angles (azimuth 0..360, elevation 0..180, in-plane 0..360), degrees
    a = np.stack([rs.uniform(0, 360, n), rs.uniform(0, 180, n), rs.uniform(0, 360, n)], 1)
    b = a + rs.normal(0, 25, (n, 3))
    b[:, 0] %= 360
    b[:, 1] = np.clip(b[:, 1], 0, 180)
    b[:, 2] %= 360
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    ra = ta.clone()
    ra[:, 1] -= 180
    ra[:, 2] -= 180
    mats = angles_to_matrix(ra * np.pi / 180)
    errs = rotation_err(ta, tb).numpy()
    stio.save(os.path.join(outdir, "pose_rotation.safetensors"),
              {"a": a.astype(np.float64), "b": b.astype(np.float64), "matrix_a": mats.numpy(),
               "err": errs, "acc30": np.array([100.0 * np.mean(errs <= 30)]),
               "median": np.array([np.median(errs)])})


def _preprocess_case(outdir):
    import torch  # noqa: F401  (torchvision needs it)
    import torchvision.transforms as transforms
    from PIL import Image
    rs = np.random.RandomState(5)
    h, w = 97, 161
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([(xx * 255 // (w - 1)), (yy * 255 // (h - 1)), ((xx + yy) * 7) % 256], 2).astype(np.int32)
    img = np.clip(img + rs.randint(-40, 41, img.shape), 0, 255).astype(np.uint8)
    png = os.path.join(outdir, "pose_preprocess_input.png")
    Image.fromarray(img, "RGB").save(png)
    im = Image.open(png).convert("RGB")
    boxes = {"inside": (10, 5, 150, 90), "float_outside": (3.6, -7.5, 120.5, 60.2), "thin": (40, 0, 60, 97),
             "upscale": (100, 50, 130, 70)}
    t = {}
    for name, box in boxes.items():
        out = resize_pad(im.crop(box), 224)
        t[name] = np.asarray(out, dtype=np.uint8).copy()
        if name == "float_outside":
            norm = transforms.Compose([transforms.ToTensor(),
                                       transforms.Normalize(mean=[0.485, 0.456, 0.406], std=[0.229, 0.224, 0.225])])
            t["float_outside_normalized_sub7"] = norm(out).numpy()[:, ::7, ::7].astype(np.float32).copy()
    stio.save(os.path.join(outdir, "pose_preprocess.safetensors"), t,
              {n: ",".join(str(v) for v in b) for n, b in boxes.items()})

    # a real photo (shared fixture): the first detection box of the YOLO reference, PIL decode
    bus = os.path.join(HERE, "..", "..", "shared", "data", "images", "bus.jpg")
    ref = os.path.join(HERE, "..", "..", "shared", "data", "reference", "bus_ultralytics.json")
    if os.path.exists(bus) and os.path.exists(ref):
        import json
        det = json.load(open(ref))["detections"]
        box = tuple(float(v) for v in det[0]["xyxy"])
        out = resize_pad(Image.open(bus).convert("RGB").crop(box), 224)
        stio.save(os.path.join(outdir, "pose_preprocess_bus.safetensors"),
                  {"bus": np.asarray(out, dtype=np.uint8).copy()}, {"bbox": ",".join(str(v) for v in box)})
    else:
        print("skip pose_preprocess_bus: ../shared/data absent", file=sys.stderr)


# (source, width, height) resized with PIL BILINEAR: both pass orders of Pillow 13's
# ImagingResample (vertical first when the height shrinks by more than twice as many pixels as
# the width: python-pillow/Pillow#9549), its boundary (62 vs 61 columns at 10 rows), width
# upscaled with height reduced, both upscaled, one-axis resizes. "wide" is the 81x49 crop at
# (40, 20) of pose_preprocess_input.png, "tall" its transpose.
RESIZES = [("wide", 75, 15), ("wide", 50, 15), ("wide", 62, 10), ("wide", 61, 10),
           ("wide", 100, 25), ("wide", 30, 45), ("wide", 90, 60), ("wide", 81, 20),
           ("wide", 40, 49), ("tall", 45, 30), ("tall", 20, 50), ("tall", 35, 12)]


def _resize_case(outdir):
    from PIL import Image
    wide = Image.open(os.path.join(outdir, "pose_preprocess_input.png")).convert("RGB")
    wide = wide.crop((40, 20, 121, 69))
    src = {"wide": wide, "tall": wide.transpose(Image.Transpose.TRANSPOSE)}
    t, meta = {}, {}
    for i, (name, w, h) in enumerate(RESIZES):
        t[f"r{i}"] = np.asarray(src[name].resize((w, h), Image.BILINEAR), dtype=np.uint8).copy()
        meta[f"r{i}"] = f"{name},{w},{h}"
    stio.save(os.path.join(outdir, "pose_resize.safetensors"), t, meta)


def make(outdir):
    import torch
    torch.set_num_threads(max(1, torch.get_num_threads()))
    _rotation_case(outdir)
    _preprocess_case(outdir)
    _resize_case(outdir)
    with tempfile.TemporaryDirectory() as tmp:
        _resnet_case(outdir, tmp)
        _pose_case(outdir, tmp, "mv256", "MultiView", 256, 112, 0)
        _pose_case(outdir, tmp, "pc1024", "PointCloud", 1024, 0, 500)


if __name__ == "__main__":
    make(os.path.join(HERE, "..", "tests", "golden"))
