#!/usr/bin/env python3
"""YOLOv5 checkpoint (ultralytics .pt, pickled model object) -> safetensors with the layer list.

    python3 tools/export_weights.py yolov5 yolov5n.pt yolov5n.safetensors
    python3 tools/export_yolov5.py yolov5n.pt yolov5n.safetensors      # same, standalone

Python standard library only: no torch and no ultralytics source tree is needed. The
checkpoint's pickle is read by a restricted unpickler that maps every class it names to an
inert stand-in (nothing from the file is ever executed); tensors are read from the zip's
`data/` entries. Tensors are stored as they are (F16 stays F16; integer buffers such as
`num_batches_tracked` are left out). `__metadata__` carries what twinchange needs:

    format        "twinchange.yolov5"      format_version "1"
    yaml          the model's yaml dict as JSON (backbone, head, nc, depth/width multiple, ...)
    nc, names     class count and the class names (JSON list, index = class id)
    strides       JSON list, e.g. [8, 16, 32]
    anchors       JSON list per level of [w0, h0, w1, h1, ...] in input pixels
    modules       JSON list of the top-level module types, e.g. ["Conv", "Conv", "C3", ...]
    act           the activation of every Conv ("SiLU", "LeakyReLU(0.1)", "ReLU", "Hardswish",
                  "Identity")
    csp_act       only with BottleneckCSP layers (v1-v3): their own activation after the
                  BatchNorm on the concat ("LeakyReLU(0.1)" there)
    bn_eps        the BatchNorm eps (0.001 in ultralytics models)
    source        the checkpoint's file name

Checkpoints that are not YOLOv5 detection models (YOLOv8+ `ultralytics.nn.tasks`, segmentation
or classification models, plain state dicts, legacy non-zip pickles) are refused with an error.
"""
import json
import math
import os
import pickle
import struct
import sys
import zipfile

FORMAT = "twinchange.yolov5"
FORMAT_VERSION = "1"

# storage class name -> (safetensors dtype, item size, struct code or None)
_STORAGES = {
    "HalfStorage": ("F16", 2, "e"),
    "FloatStorage": ("F32", 4, "f"),
    "DoubleStorage": ("F64", 8, "d"),
    "BFloat16Storage": ("BF16", 2, None),
    "LongStorage": ("I64", 8, "q"),
    "IntStorage": ("I32", 4, "i"),
    "ShortStorage": ("I16", 2, "h"),
    "CharStorage": ("I8", 1, "b"),
    "ByteStorage": ("U8", 1, "B"),
    "BoolStorage": ("BOOL", 1, "?"),
}
_FLOAT_DTYPES = {"F16", "F32", "F64", "BF16"}


def add_arguments(p):
    p.add_argument("--fp32", action="store_true", help="store float tensors as F32 instead of as they are")


# ----------------------------------------------------------------------------- unpickling


class Stub:
    """Inert stand-in for any class a checkpoint names (modules, numpy scalars, paths...)."""

    _qualname = "?"

    def __new__(cls, *args, **kwargs):
        return object.__new__(cls)

    def __init__(self, *args, **kwargs):
        self._args = args

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2 and (state[0] is None or isinstance(state[0], dict)):
            state, slots = state
            if slots:
                self.__dict__.update(slots)
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            self.__dict__["_state"] = state

    def __call__(self, *args, **kwargs):  # a stub used as a callable in REDUCE
        return _stub_class(self._qualname + "()")(*args)

    def __repr__(self):
        return f"<{self._qualname}>"


_STUB_CLASSES = {}


def _stub_class(qualname):
    c = _STUB_CLASSES.get(qualname)
    if c is None:
        c = type("Stub_" + qualname.replace(".", "_"), (Stub,), {"_qualname": qualname})
        _STUB_CLASSES[qualname] = c
    return c


class StorageType:
    def __init__(self, name):
        self.name = name


class Storage:
    def __init__(self, dtype, itemsize, code, raw):
        self.dtype, self.itemsize, self.code, self.raw = dtype, itemsize, code, raw


class Tensor:
    """A tensor read from the checkpoint: dtype, shape and contiguous little-endian bytes."""

    def __init__(self, storage, offset, size, stride):
        self.dtype = storage.dtype
        self.shape = [int(s) for s in size]
        self.itemsize = storage.itemsize
        self.code = storage.code
        numel = 1
        for s in self.shape:
            numel *= s
        self.numel = numel
        isz = storage.itemsize
        contiguous, expect = True, 1
        for s, st in zip(reversed(self.shape), reversed(list(stride))):
            if s != 1 and st != expect:
                contiguous = False
            expect *= s
        if numel == 0:
            self.raw = b""
        elif contiguous:
            a, b = offset * isz, (offset + numel) * isz
            if b > len(storage.raw):
                raise ValueError(f"tensor of shape {self.shape} reaches past its storage")
            self.raw = bytes(storage.raw[a:b])
        else:  # strided view (rare: small buffers); gather element by element
            out = bytearray(numel * isz)
            idx = [0] * len(self.shape)
            for n in range(numel):
                src = offset + sum(i * st for i, st in zip(idx, stride))
                if (src + 1) * isz > len(storage.raw):
                    raise ValueError(f"tensor of shape {self.shape} reaches past its storage")
                out[n * isz:(n + 1) * isz] = storage.raw[src * isz:(src + 1) * isz]
                for d in range(len(idx) - 1, -1, -1):
                    idx[d] += 1
                    if idx[d] < self.shape[d]:
                        break
                    idx[d] = 0
            self.raw = bytes(out)

    def values(self):
        """As a flat list of Python numbers."""
        if self.dtype == "BF16":
            return [struct.unpack("<f", struct.pack("<I", h << 16))[0]
                    for (h,) in struct.iter_unpack("<H", self.raw)]
        return list(struct.unpack(f"<{self.numel}{self.code}", self.raw))


def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False, backward_hooks=None, metadata=None):
    return Tensor(storage, storage_offset, size, stride)


def _rebuild_tensor(storage, storage_offset, size, stride):
    return Tensor(storage, storage_offset, size, stride)


def _rebuild_parameter(data, requires_grad=False, backward_hooks=None, *state):
    return data


class _Unpickler(pickle.Unpickler):
    def __init__(self, f, zf, prefix):
        super().__init__(f)
        self.zf, self.prefix, self.cache = zf, prefix, {}

    def find_class(self, module, name):
        q = f"{module}.{name}"
        if q in ("collections.OrderedDict",):
            import collections
            return collections.OrderedDict
        if q in ("builtins.set", "__builtin__.set"):
            return set
        if q in ("builtins.frozenset", "__builtin__.frozenset"):
            return frozenset
        if q == "torch._utils._rebuild_tensor_v2":
            return _rebuild_tensor_v2
        if q == "torch._utils._rebuild_tensor":
            return _rebuild_tensor
        if q in ("torch._utils._rebuild_parameter", "torch._utils._rebuild_parameter_with_state"):
            return _rebuild_parameter
        if module == "torch" and name.endswith("Storage"):
            return StorageType(name)
        return _stub_class(q)

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) >= 5 and pid[0] == "storage"):
            raise pickle.UnpicklingError(f"unexpected persistent id {pid!r}")
        st, key = pid[1], str(pid[2])
        if not isinstance(st, StorageType) or st.name not in _STORAGES:
            name = getattr(st, "name", None) or getattr(st, "_qualname", repr(st))
            raise ValueError(f"unsupported tensor storage type {name}")
        if key not in self.cache:
            dt, isz, code = _STORAGES[st.name]
            try:
                raw = self.zf.read(f"{self.prefix}data/{key}")
            except KeyError:
                raise ValueError(f"tensor storage data/{key} is missing from the archive") from None
            self.cache[key] = Storage(dt, isz, code, raw)
        return self.cache[key]


def load_checkpoint(path):
    """Unpickle a torch zip checkpoint with stand-ins; returns the top-level object."""
    if not zipfile.is_zipfile(path):
        with open(path, "rb") as f:
            head = f.read(8)
        if head[:1] == b"\x80":
            raise ValueError("legacy (pre torch 1.6, non-zip) checkpoint format is not supported; "
                             "re-save it with torch.save(..., _use_new_zipfile_serialization=True)")
        if len(head) == 8 and int.from_bytes(head, "little") < 100_000_000:
            with open(path, "rb") as f:
                f.seek(8)
                if f.read(1) == b"{":
                    raise ValueError("this is already a safetensors file (converted weights): "
                                     "give it to twinchange as it is")
        raise ValueError("not a PyTorch checkpoint (expected a zip archive with data.pkl)")
    zf = zipfile.ZipFile(path)
    pkls = [n for n in zf.namelist() if n.endswith("data.pkl") and n.count("/") == 1]
    if not pkls:
        raise ValueError("not a PyTorch checkpoint: no <archive>/data.pkl in the zip")
    prefix = pkls[0][: -len("data.pkl")]
    with zf.open(pkls[0]) as f:
        try:
            return _Unpickler(f, zf, prefix).load()
        except (pickle.UnpicklingError, EOFError, struct.error) as e:
            raise ValueError(f"corrupt checkpoint pickle: {e}") from None


# ----------------------------------------------------------------------------- model walk


def _qual(obj):
    return getattr(obj, "_qualname", type(obj).__name__)


def _short(obj):
    return _qual(obj).rsplit(".", 1)[-1]


def _state_dict(module, prefix, out):
    d = getattr(module, "__dict__", {})
    nonpersistent = d.get("_non_persistent_buffers_set") or set()
    for k, v in (d.get("_parameters") or {}).items():
        if isinstance(v, Tensor):
            out[prefix + k] = v
    for k, v in (d.get("_buffers") or {}).items():
        if isinstance(v, Tensor) and k not in nonpersistent:
            out[prefix + k] = v
    for k, v in (d.get("_modules") or {}).items():
        if v is not None:
            _state_dict(v, prefix + k + ".", out)
    return out


def _walk(module):
    yield module
    for v in (getattr(module, "__dict__", {}).get("_modules") or {}).values():
        if v is not None:
            yield from _walk(v)


def _act_name(act):
    n = _short(act)
    if n == "LeakyReLU":
        slope = act.__dict__.get("negative_slope", 0.01)
        return f"LeakyReLU({float(slope)!r})"
    return n


def _jsonable(x):
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, Tensor):
        return x.values()
    return str(x)


def extract(ckpt, source="checkpoint"):
    """From an unpickled checkpoint: (state dict {name: Tensor}, metadata {str: str})."""
    if isinstance(ckpt, dict) and ckpt and all(isinstance(v, Tensor) for v in ckpt.values()):
        raise ValueError("this is a plain state dict (tensors only), not an ultralytics YOLOv5 "
                         "checkpoint: it carries no layer list; export the full model object")
    model = None
    if isinstance(ckpt, dict):
        model = ckpt.get("ema") or ckpt.get("model")
    elif isinstance(ckpt, Stub):
        model = ckpt
    if model is None or not isinstance(model, Stub):
        keys = sorted(map(str, ckpt.keys())) if isinstance(ckpt, dict) else type(ckpt).__name__
        raise ValueError(f"not a YOLOv5 checkpoint: no 'model' object found (top level: {keys})")
    q = _qual(model)
    if q.startswith("ultralytics."):
        raise ValueError(f"model class {q} is an ultralytics YOLOv8+ model (anchor-free head), not YOLOv5")
    # ultralytics' repository pickles `models.yolo.Model` (v6.x) or `...DetectionModel`
    # (v7.0); checkpoints trained with the `yolov5` PyPI package carry its package prefix
    # (`yolov5.models.yolo.DetectionModel`).
    base = q.split(".", 1)[1] if q.startswith("yolov5.") else q
    if base not in ("models.yolo.Model", "models.yolo.DetectionModel"):
        raise ValueError(f"model class {q} is not a YOLOv5 detection model "
                         "(expected models.yolo.Model or models.yolo.DetectionModel)")
    md = model.__dict__
    yaml = md.get("yaml")
    if not isinstance(yaml, dict) or "backbone" not in yaml or "head" not in yaml:
        raise ValueError("YOLOv5 model without a yaml dict (backbone/head layer list)")
    seq = (md.get("_modules") or {}).get("model")
    layers = list(((seq.__dict__.get("_modules") or {}) if isinstance(seq, Stub) else {}).values())
    if not layers:
        raise ValueError("YOLOv5 model without its layer sequence (model.model)")
    detect = layers[-1]
    if _short(detect) != "Detect":
        raise ValueError(f"the last layer is {_qual(detect)}, not a YOLOv5 Detect head "
                         "(segmentation and classification models are not supported)")
    dd = detect.__dict__
    stride_t = dd.get("stride")
    if stride_t is None or not isinstance(stride_t, Tensor):
        stride_t = md.get("stride")
    if not isinstance(stride_t, Tensor):
        raise ValueError("YOLOv5 Detect head without strides")
    strides = [float(s) for s in stride_t.values()]
    anchors_t = (dd.get("_buffers") or {}).get("anchors")
    if not isinstance(anchors_t, Tensor):
        raise ValueError("YOLOv5 Detect head without an 'anchors' buffer")
    nl = len(strides)
    if len(anchors_t.shape) != 3 or anchors_t.shape[0] != nl or anchors_t.shape[2] != 2:
        raise ValueError(f"Detect anchors have shape {anchors_t.shape}, expected [{nl}, na, 2]")
    av = anchors_t.values()
    per = anchors_t.shape[1] * 2
    anchors_px = [[round(av[l * per + j] * strides[l], 4) for j in range(per)] for l in range(nl)]
    nc = int(dd.get("nc", yaml.get("nc", 0)))
    names = md.get("names")
    if isinstance(names, dict):
        names = [str(names[k]) for k in sorted(names, key=lambda k: int(k))]
    elif isinstance(names, (list, tuple)):
        names = [str(n) for n in names]
    else:
        names = [f"class{i}" for i in range(nc)]
    if len(names) != nc:
        raise ValueError(f"the checkpoint has {len(names)} class names but its Detect head has nc={nc}")

    acts = set()
    for m in _walk(model):
        if _short(m) in ("Conv", "Focus") and "act" in (m.__dict__.get("_modules") or {}):
            a = m.__dict__["_modules"]["act"]
            acts.add(_act_name(a) if a is not None else "Identity")
    # Convs built with act=False (a yaml Conv's `act` argument, which the layer list carries to
    # the Rust side; GhostConv's second half) have Identity: the model's activation is the one
    # the others share.
    shared = acts - {"Identity"}
    if len(shared) > 1:
        raise ValueError(f"mixed Conv activations {sorted(shared)} are not supported")
    act = shared.pop() if shared else ("Identity" if acts else "SiLU")
    # v1-v3's BottleneckCSP applies its own activation after the BatchNorm on its concat
    # (LeakyReLU(0.1) there; SiLU in later code).
    csp_acts = {_act_name(m.__dict__["_modules"]["act"]) for m in _walk(model)
                if _short(m) == "BottleneckCSP" and (m.__dict__.get("_modules") or {}).get("act")}
    if len(csp_acts) > 1:
        raise ValueError(f"mixed BottleneckCSP activations {sorted(csp_acts)} are not supported")
    eps = {float(m.__dict__.get("eps", 1e-5)) for m in _walk(model) if _short(m) == "BatchNorm2d"}
    if len(eps) > 1:
        raise ValueError(f"mixed BatchNorm eps {sorted(eps)} are not supported")

    sd = _state_dict(model, "", {})
    tensors = {k: v for k, v in sd.items() if v.dtype in _FLOAT_DTYPES}
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "yaml": json.dumps(_jsonable(yaml)),
        "nc": str(nc),
        "names": json.dumps(names),
        "strides": json.dumps([int(s) if s == int(s) else s for s in strides]),
        "anchors": json.dumps(anchors_px),
        "modules": json.dumps([_short(m) for m in layers]),
        "act": act,
        "bn_eps": repr(eps.pop()) if eps else "0.001",
        **({"csp_act": csp_acts.pop()} if csp_acts else {}),
        "source": source,
    }
    return tensors, meta


# ----------------------------------------------------------------------------- safetensors


def _to_f32(t):
    if t.dtype == "F32":
        return t.raw
    return struct.pack(f"<{t.numel}f", *t.values())


def save_safetensors(path, tensors, metadata, fp32=False):
    """Write {name: Tensor} + metadata as safetensors (stdlib only)."""
    header, blobs, off = {}, [], 0
    for name in sorted(tensors):
        t = tensors[name]
        dt, raw = t.dtype, t.raw
        if dt == "F64" or (fp32 and dt != "F32"):
            dt, raw = "F32", _to_f32(t)
        header[name] = {"dtype": dt, "shape": t.shape, "data_offsets": [off, off + len(raw)]}
        blobs.append(raw)
        off += len(raw)
    header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)
    os.replace(tmp, path)


def convert(args):
    ckpt = load_checkpoint(args.input)
    tensors, meta = extract(ckpt, os.path.basename(args.input))
    save_safetensors(args.output, tensors, meta, fp32=getattr(args, "fp32", False))
    n = sum(t.numel for t in tensors.values())
    print(f"{args.output}: {len(tensors)} tensors, {n} values, nc={meta['nc']}, "
          f"layers={len(json.loads(meta['modules']))}, strides={meta['strides']}", file=sys.stderr)


def main(argv=None):
    import argparse
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input")
    p.add_argument("output")
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        convert(args)
    except (ValueError, KeyError, OSError, zipfile.BadZipFile) as e:
        print(f"error: {args.input}: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
