"""Motion JPEG goldens (tests/golden/mjpeg/): JPEG frames as cv2.VideoCapture reads them from
a Motion JPEG stream (ffmpeg's MJPEG decoder and libswscale: what detect.py detects on in an
.avi / .mjpeg video), which differs from cv2.imread's libjpeg pixels by up to tens of levels.

    .venv/bin/python tools/make_goldens.py mjpeg

goldens_jpeg's synthetic picture (no shared data is copied), cropped to 116x82 (even sizes,
which take libswscale's unscaled converter) and saved by Pillow as baseline JPEGs at 4:2:0
and 4:2:2 (qualities 30 and 95), 4:4:4 and gray; `rst.jpg` is cv2.imwrite's 4:2:0 with a
restart interval of 3 MCUs; `p420_q95`, `p422_rst` (a restart interval of 2 MCUs,
jpegtran's `-restart 2B`), `p_gray` and `seq3_q95` are jpegtran's lossless
re-codings of those as progressive files (libjpeg's default progression, with successive
approximation) and as three sequential single-component scans (needs jpegtran, as
tools/goldens_jpeg.py). Each is also written as a one-frame `.mjpeg` stream, which is
what cv2.VideoCapture reads. `writer.avi`: three shifted copies of the picture recorded by
cv2.VideoWriter (fourcc MJPG), as a camera script records them; `frames` lists each frame's
hash.

cv2.json, per file: width, height, the FNV-1a 64 of VideoCapture's RGB bytes, and
`max_diff_imread` (how far cv2.imread's pixels are from them). For 4:4:4 (which ffmpeg's
scaler converts, within a level of twinchange's) VideoCapture's pixels are also stored, as
`s444_q90.cv2.png`.
"""
import json
import os
import shutil
import subprocess

import numpy as np

from goldens_jpeg import fnv1a64, source


def make(outdir):
    import cv2
    from PIL import Image

    d = os.path.join(outdir, "mjpeg")
    os.makedirs(d, exist_ok=True)
    src = np.ascontiguousarray(source()[:82, :116])
    img = Image.fromarray(src)
    files = []
    for sub, tag in [(2, "420"), (1, "422")]:
        for q in (30, 95):
            name = f"s{tag}_q{q}.jpg"
            img.save(os.path.join(d, name), quality=q, subsampling=sub)
            files.append(name)
    img.save(os.path.join(d, "s444_q90.jpg"), quality=90, subsampling=0)
    img.convert("L").save(os.path.join(d, "gray.jpg"), quality=80)
    cv2.imwrite(os.path.join(d, "rst.jpg"), src[:, :, ::-1],
                [cv2.IMWRITE_JPEG_QUALITY, 90, cv2.IMWRITE_JPEG_RST_INTERVAL, 3])
    files += ["s444_q90.jpg", "gray.jpg", "rst.jpg"]
    # Progressive and multi-scan frames, re-coded losslessly by jpegtran from the baseline
    # ones: libjpeg's default progression (spectral selection and successive approximation),
    # with restart intervals, gray, and the three components in three sequential scans.
    jt = os.environ.get("JPEGTRAN") or shutil.which("jpegtran")
    if not jt:
        raise SystemExit("goldens_mjpeg: jpegtran not found (see tools/goldens_jpeg.py)")
    seq3 = os.path.join(d, "seq3.scans")
    with open(seq3, "w") as f:
        f.write("0;\n1;\n2;\n")
    for out, base, args in [("p420_q95.jpg", "s420_q95.jpg", ["-progressive"]),
                            ("p422_rst.jpg", "s422_q30.jpg", ["-progressive", "-restart", "2B"]),
                            ("p_gray.jpg", "gray.jpg", ["-progressive"]),
                            ("seq3_q95.jpg", "s420_q95.jpg", ["-scans", seq3])]:
        with open(os.path.join(d, out), "wb") as f:
            subprocess.run([jt, "-copy", "none", *args, os.path.join(d, base)], stdout=f,
                           check=True)
        files.append(out)
    os.remove(seq3)
    gold = {}
    for name in files:
        path = os.path.join(d, name)
        stream = path[:-4] + ".mjpeg"
        with open(path, "rb") as f, open(stream, "wb") as g:
            g.write(f.read())
        os.remove(path)
        cap = cv2.VideoCapture(stream, cv2.CAP_FFMPEG)
        ok, bgr = cap.read()
        assert ok, name
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        imread = cv2.imdecode(np.fromfile(stream, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
        if name == "s444_q90.jpg":
            Image.fromarray(rgb).save(os.path.join(d, "s444_q90.cv2.png"))
        gold[os.path.basename(stream)] = {
            "width": rgb.shape[1], "height": rgb.shape[0], "fnv1a64": fnv1a64(rgb.tobytes()),
            "max_diff_imread": int(np.abs(rgb.astype(int) - imread.astype(int)).max()),
        }
    avi = os.path.join(d, "writer.avi")
    vw = cv2.VideoWriter(avi, cv2.VideoWriter_fourcc(*"MJPG"), 10, (116, 82))
    for k in range(3):
        vw.write(np.ascontiguousarray(np.roll(src, 9 * k, axis=1)[:, :, ::-1]))
    vw.release()
    cap = cv2.VideoCapture(avi, cv2.CAP_FFMPEG)
    hashes = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        hashes.append(fnv1a64(np.ascontiguousarray(bgr[:, :, ::-1]).tobytes()))
    assert len(hashes) == 3
    gold["writer.avi"] = {"width": 116, "height": 82, "frames": hashes}
    with open(os.path.join(d, "cv2.json"), "w") as f:
        json.dump(gold, f, indent=1, sort_keys=True)
        f.write("\n")
