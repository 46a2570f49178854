"""WebP goldens (tests/golden/webp/): small lossy and lossless files, and what cv2.imread
(libwebp, what ultralytics reads images with) and PIL decode them to.

    .venv/bin/python tools/make_goldens.py webp

The source is goldens_jpeg's synthetic 117x83 image (no shared data is copied), written by
cv2 as lossy WebP at quality 80 and 30 and as lossless WebP, by PIL as lossy WebP with an
alpha channel (odd size, alpha dropped on reading, as cv2.IMREAD_COLOR drops it), and a
cropped 1x1 and 2x3 lossy file (the smallest 4:2:0 cases).

cv2.json, per file: width, height, FNV-1a 64 of cv2's pixels as RGB bytes and `pil_fnv1a64`
of PIL's `Image.open(f).convert("RGB")` (the same bytes: both use libwebp's default, "fancy"
chroma upsampling).
"""
import json
import os

import numpy as np

from goldens_jpeg import fnv1a64, source


def make(outdir):
    import cv2
    from PIL import Image

    d = os.path.join(outdir, "webp")
    os.makedirs(d, exist_ok=True)
    rgb = source()
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])

    def path(name):
        return os.path.join(d, name)

    cv2.imwrite(path("lossy_q80.webp"), bgr, [cv2.IMWRITE_WEBP_QUALITY, 80])
    cv2.imwrite(path("lossy_q30.webp"), bgr, [cv2.IMWRITE_WEBP_QUALITY, 30])
    cv2.imwrite(path("lossless.webp"), bgr, [cv2.IMWRITE_WEBP_QUALITY, 101])
    alpha = np.linspace(0, 255, rgb.shape[0] * rgb.shape[1]).reshape(rgb.shape[:2])
    rgba = np.dstack([rgb, alpha.astype(np.uint8)])
    Image.fromarray(rgba, "RGBA").save(path("alpha.webp"), quality=70)
    cv2.imwrite(path("tiny_1x1.webp"), bgr[:1, :1], [cv2.IMWRITE_WEBP_QUALITY, 80])
    cv2.imwrite(path("tiny_2x3.webp"), bgr[10:12, 20:23], [cv2.IMWRITE_WEBP_QUALITY, 80])
    gold = {}
    for name in sorted(os.listdir(d)):
        if not name.endswith(".webp"):
            continue
        got = cv2.imread(path(name), cv2.IMREAD_COLOR)
        got = np.ascontiguousarray(got[:, :, ::-1])
        pil = np.ascontiguousarray(np.asarray(Image.open(path(name)).convert("RGB")))
        gold[name] = {
            "width": int(got.shape[1]),
            "height": int(got.shape[0]),
            "fnv1a64": fnv1a64(got.tobytes()),
            "pil_fnv1a64": fnv1a64(pil.tobytes()),
        }
    with open(path("cv2.json"), "w") as f:
        json.dump(gold, f, indent=1, sort_keys=True)
        f.write("\n")
    print(f"goldens_webp: {len(gold)} files in {d}")
