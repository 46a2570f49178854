"""YUV goldens (tests/golden/yuv/): raw camera-format frames and the RGB that OpenCV's
cv2.cvtColor makes of them (COLOR_YUV2RGB_I420 / _NV12 / _YUYV: BT.601, limited range,
chroma replicated), and y4m streams with the RGB cv2.VideoCapture (ffmpeg: libswscale)
reads from them, which is what twinchange stores for a kept frame of each.

    .venv/bin/python tools/make_goldens.py yuv

- `source_116x82.i420`: goldens_jpeg's synthetic image (no shared data is copied), cropped to
  an even size and converted by cv2 (COLOR_RGB2YUV_I420): the planes a camera pipeline gives.
- `random_64x32.i420`: uniform random planes (seed 7), which reach the clamps at both ends.
- `source_116x82.y4m`: the first frame again as a one-frame C420jpeg YUV4MPEG2 stream;
  `random_64x32.y4m` the random planes, `random_64x32_full.y4m` them with
  XCOLORRANGE=FULL, `random_64x32_422.y4m` random 4:2:2 planes (seed 8): what
  cv2.VideoCapture gives (libswscale's converter, not cvtColor's: up to 20 levels apart on
  the random planes).
- `source_116x82.nv12`: its planes as NV12 (COLOR_YUV2RGB_NV12), and `source_116x82.yuyv`
  as packed YUYV 4:2:2, each chroma row serving two rows (COLOR_YUV2RGB_YUYV).

cv2.json, per file: width, height and the FNV-1a 64 of cv2's RGB bytes.
"""
import json
import os

import numpy as np

from goldens_jpeg import fnv1a64, source


def make(outdir):
    import cv2

    d = os.path.join(outdir, "yuv")
    os.makedirs(d, exist_ok=True)
    rgb = np.ascontiguousarray(source()[:82, :116])
    frames = {"source_116x82.i420": cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)}
    rng = np.random.default_rng(7)
    frames["random_64x32.i420"] = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    gold = {}
    for name, yuv in frames.items():
        h, w = yuv.shape[0] * 2 // 3, yuv.shape[1]
        with open(os.path.join(d, name), "wb") as f:
            f.write(yuv.tobytes())
        out = np.ascontiguousarray(cv2.cvtColor(yuv, cv2.COLOR_YUV2RGB_I420))
        gold[name] = {"width": w, "height": h, "fnv1a64": fnv1a64(out.tobytes())}
    yuv = frames["source_116x82.i420"]
    h, w = 82, 116
    y = yuv[:h]
    u = yuv[h:].reshape(-1)[: (h // 2) * (w // 2)].reshape(h // 2, w // 2)
    v = yuv[h:].reshape(-1)[(h // 2) * (w // 2):].reshape(h // 2, w // 2)
    nv12 = np.concatenate([y, np.stack([u, v], -1).reshape(h // 2, w)], 0)
    yuyv = np.zeros((h, w, 2), np.uint8)
    yuyv[:, :, 0] = y
    yuyv[:, 0::2, 1] = np.repeat(u, 2, 0)
    yuyv[:, 1::2, 1] = np.repeat(v, 2, 0)
    for name, data, code in [("source_116x82.nv12", nv12, cv2.COLOR_YUV2RGB_NV12),
                             ("source_116x82.yuyv", yuyv, cv2.COLOR_YUV2RGB_YUYV)]:
        with open(os.path.join(d, name), "wb") as f:
            f.write(data.tobytes())
        out = np.ascontiguousarray(cv2.cvtColor(data, code))
        gold[name] = {"width": w, "height": h, "fnv1a64": fnv1a64(out.tobytes())}
    rng = np.random.default_rng(8)
    p422 = rng.integers(0, 256, (64 * 32 * 2,), dtype=np.uint8)
    streams = {
        "source_116x82.y4m": (b"W116 H82 F30:1 Ip A1:1 C420jpeg", yuv),
        "random_64x32.y4m": (b"W64 H32 F30:1 C420jpeg", frames["random_64x32.i420"]),
        "random_64x32_full.y4m": (b"W64 H32 F30:1 C420jpeg XCOLORRANGE=FULL",
                                  frames["random_64x32.i420"]),
        "random_64x32_422.y4m": (b"W64 H32 F30:1 C422", p422),
    }
    for name, (params, planes) in streams.items():
        path = os.path.join(d, name)
        with open(path, "wb") as f:
            f.write(b"YUV4MPEG2 " + params + b"\nFRAME\n" + planes.tobytes())
        cap = cv2.VideoCapture(path)
        ok, bgr = cap.read()
        assert ok and cap.getBackendName() == "FFMPEG", name
        out = np.ascontiguousarray(bgr[:, :, ::-1])
        h, w = out.shape[:2]
        gold[name] = {"width": w, "height": h, "fnv1a64": fnv1a64(out.tobytes())}
    with open(os.path.join(d, "cv2.json"), "w") as f:
        json.dump(gold, f, indent=1, sort_keys=True)
        f.write("\n")
