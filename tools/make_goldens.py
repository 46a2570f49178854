#!/usr/bin/env python3
"""Regenerate the torch CPU float32 goldens under tests/golden/ (one command):

    .venv/bin/python tools/make_goldens.py            # every area
    .venv/bin/python tools/make_goldens.py nn yolo    # some

Each area lives in `tools/goldens_<area>.py` exposing `make(outdir)`. Goldens are small
safetensors files (inputs, outputs, metadata) that the Rust tests read.
"""
import importlib
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
AREAS = ["nn", "yolo", "pose", "jpeg", "webp", "ply", "yolo_labels", "tiff", "yuv", "gif", "mjpeg", "yolo_sources", "yolo_hub"]


def main(argv):
    import torch
    torch.manual_seed(0)
    torch.set_num_threads(1)
    outdir = os.path.join(HERE, "..", "tests", "golden")
    os.makedirs(outdir, exist_ok=True)
    for area in argv or AREAS:
        try:
            m = importlib.import_module(f"goldens_{area}")
        except ModuleNotFoundError as e:
            if e.name != f"goldens_{area}" or argv:
                raise
            print(f"skip {area}: tools/goldens_{area}.py not present", file=sys.stderr)
            continue
        print(f"== {area}", file=sys.stderr)
        m.make(outdir)


if __name__ == "__main__":
    main(sys.argv[1:])
