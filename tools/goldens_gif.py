"""Animated GIF goldens (tests/golden/gif/): small GIFs written by PIL and the frames that
cv2.VideoCapture (ffmpeg's GIF decoder, what detect.py reads a .gif with) gives for them.

    .venv/bin/python tools/make_goldens.py gif

- `opaque.gif`: four full frames, no transparency, delays 100/50/0/200 ms (0 counts as 100).
- `optimized.gif`: the same frames saved with PIL's optimize (sub-rectangles, unchanged
  pixels transparent over the frame before).
- `background.gif`: disposal 2 (restore to background) between frames.
- `photo.gif`: goldens_jpeg's synthetic picture and a shifted copy, quantized (big palettes).
- `transparent.gif`: one frame with a transparent colour (ffmpeg shows it white).

cv2.json, per file: width, height, the frames' FNV-1a 64 of cv2's RGB bytes, and the
timestamps (s) twinchange gives.
"""
import json
import os

import numpy as np

from goldens_jpeg import fnv1a64, source


def make(outdir):
    import cv2
    from PIL import Image

    d = os.path.join(outdir, "gif")
    os.makedirs(d, exist_ok=True)
    frames = []
    h, w = 48, 64
    for t in range(4):
        a = np.zeros((h, w, 3), np.uint8)
        a[:] = (30, 120, 200)
        a[10:30, 5 + 10 * t:25 + 10 * t] = (250, 40, 30)
        a[40:, :t * 10] = (20, 200, 90)
        frames.append(Image.fromarray(a))
    p = lambda name: os.path.join(d, name)
    frames[0].save(p("opaque.gif"), save_all=True, append_images=frames[1:],
                   duration=[100, 50, 0, 200], loop=0, optimize=False, disposal=1)
    frames[0].save(p("optimized.gif"), save_all=True, append_images=frames[1:], duration=80,
                   loop=0, optimize=True)
    frames[0].save(p("background.gif"), save_all=True, append_images=frames[1:], duration=80,
                   loop=0, disposal=2)
    src = source()
    photo = [Image.fromarray(src), Image.fromarray(np.roll(src, 7, axis=1))]
    photo[0].save(p("photo.gif"), save_all=True, append_images=photo[1:], duration=40, loop=0)
    im = Image.new("P", (8, 6))
    im.putpalette([255, 0, 0, 0, 255, 0, 0, 0, 255] + [0] * 759)
    im.putdata([(x + y) % 3 for y in range(6) for x in range(8)])
    im.save(p("transparent.gif"), transparency=1)
    times = {"opaque.gif": [0.0, 0.1, 0.15, 0.25], "optimized.gif": [0.0, 0.08, 0.16, 0.24],
             "background.gif": [0.0, 0.08, 0.16, 0.24], "photo.gif": [0.0, 0.04],
             "transparent.gif": [0.0]}
    gold = {}
    for name in sorted(times):
        cap = cv2.VideoCapture(p(name))
        hashes = []
        while True:
            ok, fr = cap.read()
            if not ok:
                break
            hashes.append(fnv1a64(np.ascontiguousarray(fr[:, :, ::-1]).tobytes()))
        # PIL's composite agrees with ffmpeg's on every one of these but the transparent one
        # (PIL shows the transparent colour's palette entry).
        im = Image.open(p(name))
        for i in range(im.n_frames if name != "transparent.gif" else 0):
            im.seek(i)
            assert fnv1a64(np.ascontiguousarray(np.asarray(im.convert("RGB"))).tobytes()) == hashes[i]
        assert len(hashes) == len(times[name]), name
        gold[name] = {"width": im.width, "height": im.height, "frames": hashes,
                      "timestamps": times[name]}
    with open(os.path.join(d, "cv2.json"), "w") as f:
        json.dump(gold, f, indent=1, sort_keys=True)
        f.write("\n")
