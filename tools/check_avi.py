#!/usr/bin/env python3
"""Check AVI files (e.g. `twinchange detect`'s video copies) the way players read them,
through OpenCV's `cv2.VideoCapture` (ffmpeg inside):

    .venv/bin/python tools/check_avi.py runs/clip.avi [more.avi ...]

For each file: the frame count, rate and size OpenCV reports, every frame read in order, and
frames read again after seeking (first, middle, last, and 7 more spread over the file) equal to
the same frames read in order. Exit status 1 if any file fails a check.
"""
import sys

import cv2
import numpy as np


def check(path):
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        return ["OpenCV cannot open it"]
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    fps = cap.get(cv2.CAP_PROP_FPS)
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    print(f"{path}: {count} frames reported, {len(frames)} read, {fps:.6g} fps, "
          f"{size[0]}x{size[1]}")
    problems = []
    if count != len(frames):
        problems.append(f"{count} frames reported, {len(frames)} read")
    if any(f.shape[1::-1] != size for f in frames):
        problems.append("a frame of another size than the header's")
    if frames:
        n = len(frames)
        for k in sorted({0, n // 2, n - 1, *np.linspace(0, n - 1, 7).astype(int).tolist()}):
            cap.set(cv2.CAP_PROP_POS_FRAMES, k)
            ok, f = cap.read()
            if not ok or not np.array_equal(f, frames[k]):
                problems.append(f"frame {k} read after a seek differs from frame {k} in order")
    return problems


def main():
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    bad = 0
    for path in sys.argv[1:]:
        for p in check(path):
            print(f"  {p}")
            bad += 1
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
