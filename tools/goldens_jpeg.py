"""JPEG decoder goldens (tests/golden/jpeg/): small progressive and multi-scan files, and what
cv2.imread (libjpeg-turbo, what ultralytics reads images with) decodes them to.

    JPEGTRAN=/path/to/jpegtran .venv/bin/python tools/make_goldens.py jpeg

Needs `jpegtran` from libjpeg-turbo (Debian: libjpeg-turbo-progs; without root:
`apt-get download libjpeg-turbo-progs && dpkg -x libjpeg-turbo-progs_*.deb jt`, then
JPEGTRAN=jt/usr/bin/jpegtran), found on PATH or through $JPEGTRAN.

The source is a synthetic 117x83 image (gradients, discs, stripes and seeded noise: no shared
data is copied), saved by Pillow as baseline JPEGs at 4:2:0, 4:2:2, 4:4:4 and gray. jpegtran
re-codes those losslessly (the same DCT coefficients, so the same pixels) as:
progressive (standard script, optimised tables), progressive with restarts every 2 blocks,
scripts of its `-scans` option (deep successive approximation with split bands, spectral
selection only, non-interleaved DC scans), sequential with components in separate scans (with
and without restarts), and one progressive file that leaves the luma AC one bit short (libjpeg
block-smooths that one, which twinchange hands to its fallback decoder). Pillow's own
progressive encoder (different tables) adds one not made by transcoding.

Four-component files: Pillow's CMYK baseline (Adobe marker, transform 0) at 4:4:4 and 4:2:0,
the 4:4:4 one with its Adobe transform byte set to 2 (the same samples read as YCCK, which
libjpeg converts to CMYK), with the Adobe marker removed, and re-coded progressive by jpegtran.

cv2.json, per file: width, height, FNV-1a 64 of cv2's pixels as RGB bytes, `pil_fnv1a64` (the
same of PIL's `Image.open(f).convert("RGB")`: equal to cv2's except for CMYK, which the two
convert differently), `lossless_of` (the baseline file it was transcoded from, or null) and
`exact` (false: libjpeg smooths it).
"""
import json
import os
import shutil
import subprocess

import numpy as np

SCRIPTS = {
    "deep_sa": "0,1,2: 0-0, 0, 2;\n0,1,2: 0-0, 2, 1;\n0: 1-63, 0, 3;\n1: 1-63, 0, 1;\n"
               "2: 1-63, 0, 1;\n0: 1-63, 3, 2;\n0,1,2: 0-0, 1, 0;\n0: 1-10, 2, 1;\n"
               "0: 11-63, 2, 1;\n0: 1-63, 1, 0;\n1: 1-63, 1, 0;\n2: 1-63, 1, 0;\n",
    "spectral": "0,1,2: 0-0, 0, 0;\n0: 1-5, 0, 0;\n2: 1-63, 0, 0;\n1: 1-63, 0, 0;\n"
                "0: 6-63, 0, 0;\n",
    "dc_separate": "0: 0-0, 0, 0;\n1: 0-0, 0, 0;\n2: 0-0, 0, 0;\n0: 1-63, 0, 0;\n"
                   "1: 1-63, 0, 0;\n2: 1-63, 0, 0;\n",
    "seq3": "0;\n1;\n2;\n",
    "seq12": "0;\n1,2;\n",
    "incomplete": "0,1,2: 0-0, 0, 0;\n0: 1-63, 0, 1;\n1: 1-63, 0, 0;\n2: 1-63, 0, 0;\n",
}


def fnv1a64(b):
    h = 0xCBF29CE484222325
    for x in b:
        h = ((h ^ x) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"{h:016x}"


def source():
    h, w = 83, 117
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    r = 128 + 100 * np.sin(x / 9.0) * np.cos(y / 13.0)
    g = 2.0 * x + y
    b = 255 - 2.5 * y
    for cx, cy, rad, col in [(30, 25, 14, (250, 40, 30)), (80, 55, 20, (20, 200, 90))]:
        m = (x - cx) ** 2 + (y - cy) ** 2 < rad ** 2
        r[m], g[m], b[m] = col
    stripes = (x > 95) & ((y // 3) % 2 == 0)
    r[stripes], g[stripes], b[stripes] = 0, 0, 0
    img = np.stack([r, g, b], -1)
    img += np.random.default_rng(7).normal(0, 6, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def make(outdir):
    import cv2
    from PIL import Image

    jt = os.environ.get("JPEGTRAN") or shutil.which("jpegtran")
    if not jt:
        raise SystemExit("goldens_jpeg: jpegtran not found (install libjpeg-turbo-progs or set "
                         "JPEGTRAN; see this file's docstring)")
    d = os.path.join(outdir, "jpeg")
    os.makedirs(d, exist_ok=True)
    src = Image.fromarray(source())
    made = {}  # file -> baseline it was transcoded from (None: encoded directly)

    def path(name):
        return os.path.join(d, name)

    for name, kw in [("base420.jpg", dict(subsampling=2)), ("base422.jpg", dict(subsampling=1)),
                     ("base444.jpg", dict(subsampling=0))]:
        src.save(path(name), quality=85, **kw)
        made[name] = None
    src.convert("L").save(path("base_gray.jpg"), quality=85)
    made["base_gray.jpg"] = None
    src.save(path("pil_prog420.jpg"), quality=70, progressive=True, subsampling=2)
    made["pil_prog420.jpg"] = None

    cmyk = src.convert("CMYK")
    cmyk.save(path("cmyk444.jpg"), quality=85, subsampling=0)
    cmyk.save(path("cmyk420.jpg"), quality=85, subsampling=2)
    made["cmyk444.jpg"] = made["cmyk420.jpg"] = None
    with open(path("cmyk444.jpg"), "rb") as f:
        b = f.read()
    at = b.find(b"\xff\xee")
    assert at > 0 and b[at + 4:at + 9] == b"Adobe", "Pillow wrote no Adobe marker"
    ycck = bytearray(b)
    ycck[at + 15] = 2  # APP14: FF EE, length (2), "Adobe", version (2), flags0 (2), flags1 (2), transform
    with open(path("ycck444.jpg"), "wb") as f:
        f.write(ycck)
    seglen = int.from_bytes(b[at + 2:at + 4], "big")
    with open(path("cmyk_noadobe.jpg"), "wb") as f:
        f.write(b[:at] + b[at + 2 + seglen:])
    made["ycck444.jpg"] = made["cmyk_noadobe.jpg"] = None

    def tran(out, base, *args):
        with open(path(out), "wb") as f:
            subprocess.run([jt, "-copy", "none", *args, path(base)], stdout=f, check=True)
        made[out] = base

    tran("prog420.jpg", "base420.jpg", "-progressive", "-optimize")
    tran("prog420_rst2b.jpg", "base420.jpg", "-progressive", "-restart", "2B")
    tran("prog422.jpg", "base422.jpg", "-progressive")
    tran("prog444.jpg", "base444.jpg", "-progressive")
    tran("prog_gray.jpg", "base_gray.jpg", "-progressive")
    tran("cmyk_prog.jpg", "cmyk420.jpg", "-progressive")
    scripts = os.path.join(d, "scans.tmp")
    for name, text in SCRIPTS.items():
        with open(scripts, "w") as f:
            f.write(text)
        tran(f"{name}.jpg", "base420.jpg", "-scans", scripts)
    with open(scripts, "w") as f:
        f.write(SCRIPTS["seq3"])
    tran("seq3_rst5b.jpg", "base420.jpg", "-restart", "5B", "-scans", scripts)
    os.remove(scripts)

    gold = {}
    for name in sorted(made):
        bgr = cv2.imread(path(name), cv2.IMREAD_COLOR)
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        pil = np.ascontiguousarray(np.asarray(Image.open(path(name)).convert("RGB")))
        gold[name] = {
            "pil_fnv1a64": fnv1a64(pil.tobytes()),
            "width": int(rgb.shape[1]),
            "height": int(rgb.shape[0]),
            "fnv1a64": fnv1a64(rgb.tobytes()),
            "lossless_of": made[name],
            "exact": name != "incomplete.jpg",
        }
    with open(path("cv2.json"), "w") as f:
        json.dump(gold, f, indent=1, sort_keys=True)
        f.write("\n")
    print(f"goldens_jpeg: {len(gold)} files in {d}")
