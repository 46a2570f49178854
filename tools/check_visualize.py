#!/usr/bin/env python3
"""Check `twinchange detect --visualize` against detect.py's `--visualize` on one image:

    .venv/bin/python tools/check_visualize.py IMAGE [--weights W.pt] [--imgsz 640 | H W]

Both save every layer's feature maps (`STEM/stage{i}_{Module}_features.npy` and `.png`); this
runs the `yolov5` package's `detect.run(visualize=True)` (7.0.14, offline, see
`goldens_yolo_labels.offline_detect`) and ours on the converted weights, then compares the
file names and, layer by layer, the `.npy` arrays: the same shape, and values within 1e-5 of
the layer's largest magnitude (float rounding through up to 24 layers; the PNGs are
matplotlib figures on one side and plain grids on the other, so only their names are
compared). Exit status 1 if anything differs. Default weights ../shared/data/weights/yolov5n.pt;
`cargo build --release` first.
"""
import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
DATA = os.path.join(HERE, "..", "..", "shared", "data")
REL_TOL = 1e-5


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("image")
    p.add_argument("--weights", default=os.path.join(DATA, "weights", "yolov5n.pt"))
    p.add_argument("--imgsz", type=int, nargs="+", default=[640])
    p.add_argument("--bin", default=os.path.join(HERE, "..", "target", "release", "twinchange"))
    opts = p.parse_args(argv)
    if len(opts.imgsz) not in (1, 2):
        p.error("--imgsz takes one value (square) or two (h w)")
    imgsz = opts.imgsz * 2 if len(opts.imgsz) == 1 else opts.imgsz
    stem = os.path.splitext(os.path.basename(opts.image))[0]
    with tempfile.TemporaryDirectory(prefix="check_visualize_") as tmp:
        converted = os.path.join(tmp, "w.safetensors")
        subprocess.run([sys.executable, os.path.join(HERE, "export_weights.py"), "yolov5",
                        opts.weights, converted], check=True, capture_output=True)
        from goldens_yolo_labels import offline_detect

        with offline_detect() as detect:
            detect.run(weights=opts.weights, source=opts.image, imgsz=imgsz, visualize=True,
                       nosave=True, project=tmp, name="ref", exist_ok=True, device="cpu")
        subprocess.run([opts.bin, "detect", "--weights", converted, opts.image, "--imgsz",
                        *map(str, imgsz), "--visualize", "--nosave", "--save-dir",
                        os.path.join(tmp, "ours")], check=True, capture_output=True)
        ref_dir, our_dir = os.path.join(tmp, "ref", stem), os.path.join(tmp, "ours", stem)
        ref, ours = sorted(os.listdir(ref_dir)), sorted(os.listdir(our_dir))
        bad = 0
        if ref != ours:
            bad += 1
            print(f"DIFF  files: only detect.py's {sorted(set(ref) - set(ours))}, "
                  f"only ours {sorted(set(ours) - set(ref))}")
        worst = 0.0
        for name in sorted(set(ref) & set(ours)):
            if not name.endswith(".npy"):
                continue
            a, b = np.load(os.path.join(ref_dir, name)), np.load(os.path.join(our_dir, name))
            if a.shape != b.shape or b.dtype != np.float32:
                bad += 1
                print(f"DIFF  {name}: detect.py {a.shape} {a.dtype}, ours {b.shape} {b.dtype}")
                continue
            rel = float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-30))
            worst = max(worst, rel)
            ok = rel <= REL_TOL
            bad += not ok
            print(f"{'ok  ' if ok else 'DIFF'}  {name} {a.shape}: largest difference "
                  f"{rel:.2g} of the largest value")
        print(f"{len(ref)} files of detect.py's, {len(ours)} of ours; {bad} differ; largest "
              f"relative difference {worst:.2g}")
        return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
