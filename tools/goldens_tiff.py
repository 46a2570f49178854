"""TIFF goldens (tests/golden/tiff/): small files of the kinds cameras, scanners and image
tools write, and what cv2.imread(IMREAD_COLOR) makes of them (what ultralytics reads with;
OpenCV goes through libtiff's RGBA interface for 8-bit output).

    .venv/bin/python tools/make_goldens.py tiff

Sources (no shared data is copied): random pixels made here. Writers: Pillow (its usual
compressions and modes), cv2 (16-bit, RGBA), and `write_tiff` below, a plain uncompressed
TIFF writer for the tags the others cannot set (WhiteIsZero, planar RGB, 4-bit gray,
unassociated 16-bit alpha, an 8-bit-range colour map, an orientation tag, WhiteIsZero
bilevel as fax files are).

cv2.json, per file: width, height and the FNV-1a 64 of cv2's pixels as RGB bytes (and
`pil_fnv1a64`, Pillow's `Image.open(f).convert("RGB")`, null where Pillow fails), or
`"refused": why` for the files the engine refuses on purpose (JPEG-compressed, float,
colour-mapped TIFFs, 2- and 4-bit gray, transposed orientations), with `cv2` saying whether cv2 reads it. (What cv2
does with palettes was checked all the same: 16-bit map entries `>> 8`, a map whose entries
are all below 256 used as it is.)
"""
import json
import os
import struct

import numpy as np

from goldens_jpeg import fnv1a64

H, W = 17, 23


def write_tiff(path, samples, bits, photometric, extra=(), planar=1, colormap=None,
               orientation=None, sample_format=None):
    """An uncompressed little-endian TIFF of `samples` ([h, w, spp] unsigned ints, packed
    to `bits` per sample; rows padded to whole bytes for bits < 8)."""
    h, w, spp = samples.shape
    if planar == 2:
        planes = [samples[:, :, k:k + 1] for k in range(spp)]
    else:
        planes = [samples]

    def pack(a):
        if bits == 16:
            return a.astype("<u2").tobytes()
        if bits == 8:
            return a.astype(np.uint8).tobytes()
        out = bytearray()
        for row in a.reshape(a.shape[0], -1):
            acc, n = 0, 0
            for v in row:
                acc = (acc << bits) | int(v)
                n += bits
                if n == 8:
                    out.append(acc)
                    acc, n = 0, 0
            if n:
                out.append(acc << (8 - n))
        return bytes(out)

    strips = [pack(p) for p in planes]
    tags = []
    add = lambda tag, typ, vals: tags.append((tag, typ, list(vals)))
    add(256, 4, [w])
    add(257, 4, [h])
    add(258, 3, [bits] * spp)
    add(259, 3, [1])
    add(262, 3, [photometric])
    add(273, 4, [0] * len(strips))  # offsets, patched below
    if orientation is not None:
        add(274, 3, [orientation])
    add(277, 3, [spp])
    add(278, 4, [h])
    add(279, 4, [len(s) for s in strips])
    add(284, 3, [planar])
    if colormap is not None:
        add(320, 3, colormap)
    if extra:
        add(338, 3, extra)
    if sample_format is not None:
        add(339, 3, [sample_format] * spp)
    tags.sort()
    size = {3: 2, 4: 4}
    # Layout: header, IFD, out-of-line values, strips.
    ifd_off = 8
    ifd_len = 2 + 12 * len(tags) + 4
    data_off = ifd_off + ifd_len
    blobs = bytearray()
    entries = []
    for tag, typ, vals in tags:
        raw = b"".join(struct.pack("<H" if typ == 3 else "<I", v) for v in vals)
        entries.append([tag, typ, len(vals), raw])
    for e in entries:
        if len(e[3]) > 4:
            e.append(data_off + len(blobs))
            blobs += e[3]
            if len(blobs) % 2:
                blobs += b"\0"
        else:
            e.append(None)
    strip_off = data_off + len(blobs)
    offs = []
    for s in strips:
        offs.append(strip_off)
        strip_off += len(s)
    for e in entries:
        if e[0] == 273:
            e[3] = b"".join(struct.pack("<I", o) for o in offs)
            if e[4] is not None:
                blobs[e[4] - data_off:e[4] - data_off + len(e[3])] = e[3]
    out = bytearray(b"II*\0" + struct.pack("<I", ifd_off))
    out += struct.pack("<H", len(entries))
    for tag, typ, n, raw, off in entries:
        val = raw.ljust(4, b"\0") if off is None else struct.pack("<I", off)
        out += struct.pack("<HHI", tag, typ, n) + val
    out += struct.pack("<I", 0)
    out += blobs
    for s in strips:
        out += s
    with open(path, "wb") as f:
        f.write(out)


def make(outdir):
    import cv2
    from PIL import Image

    d = os.path.join(outdir, "tiff")
    os.makedirs(d, exist_ok=True)
    for f in os.listdir(d):
        os.remove(os.path.join(d, f))
    p = lambda name: os.path.join(d, name)
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    gray = rng.integers(0, 256, (H, W), dtype=np.uint8)
    alpha = rng.integers(0, 256, (H, W), dtype=np.uint8)
    rgb16 = rng.integers(0, 65536, (H, W, 3), dtype=np.uint16)
    gray16 = rng.integers(0, 65536, (H, W), dtype=np.uint16)
    a16 = rng.integers(0, 65536, (H, W), dtype=np.uint16)
    refused = {}

    # Pillow
    for comp in ["raw", "tiff_lzw", "tiff_deflate", "packbits"]:
        Image.fromarray(rgb).save(p(f"pil_rgb_{comp}.tif"), compression=None if comp == "raw" else comp)
    Image.fromarray(gray).save(p("pil_gray_lzw.tif"), compression="tiff_lzw")
    Image.fromarray(np.dstack([rgb, alpha])).save(p("pil_rgba_unassoc.tif"), compression="tiff_lzw")
    Image.merge("LA", [Image.fromarray(gray), Image.fromarray(alpha)]).save(p("pil_gray_alpha.tif"))
    Image.fromarray(gray16).save(p("pil_gray16.tif"))
    # Colour-mapped files are refused (the `tiff` crate does not decode them); cv2 reads them.
    Image.fromarray(rgb).quantize(colors=37).save(p("pil_palette8.tif"))
    refused["pil_palette8.tif"] = "palette"
    Image.fromarray(gray).convert("1").save(p("pil_bilevel.tif"))
    cmyk = rng.integers(0, 256, (H, W, 4), dtype=np.uint8)
    Image.frombytes("CMYK", (W, H), cmyk.tobytes()).save(p("pil_cmyk.tif"))
    pages = [Image.fromarray(rgb), Image.fromarray(255 - rgb)]
    pages[0].save(p("pil_two_pages.tif"), save_all=True, append_images=pages[1:])
    Image.fromarray(rgb).save(p("pil_jpeg.tif"), compression="jpeg")
    refused["pil_jpeg.tif"] = "JPEG-compressed"
    Image.fromarray(gray.astype(np.float32)).save(p("pil_float.tif"))
    refused["pil_float.tif"] = "floating-point"

    # cv2
    cv2.imwrite(p("cv_rgb16.tif"), rgb16[:, :, ::-1])
    cv2.imwrite(p("cv_gray16.tif"), gray16)
    cv2.imwrite(p("cv_rgba.tif"), np.dstack([rgb[:, :, ::-1], alpha]))

    # write_tiff
    write_tiff(p("own_miniswhite.tif"), gray[:, :, None], 8, 0)
    write_tiff(p("own_miniswhite16.tif"), gray16[:, :, None], 16, 0)
    write_tiff(p("own_planar_rgb.tif"), rgb, 8, 2, planar=2)
    write_tiff(p("own_bilevel_miniswhite.tif"), (gray[:, :, None] > 127).astype(np.uint8), 1, 0)
    # OpenCV refuses 2- and 4-bit gray ("should be palette"); so does the engine.
    write_tiff(p("own_gray4.tif"), (gray >> 4)[:, :, None], 4, 1)
    refused["own_gray4.tif"] = "4 bits"
    write_tiff(p("own_gray2_odd.tif"), (gray[:, :21] >> 6)[:, :, None], 2, 1)
    refused["own_gray2_odd.tif"] = "2 bits"
    write_tiff(p("own_rgba16_unassoc.tif"), np.dstack([rgb16, a16]), 16, 2, extra=[2])
    write_tiff(p("own_rgba16_assoc.tif"), np.dstack([rgb16, a16]), 16, 2, extra=[1])
    write_tiff(p("own_rgba_unspecified.tif"), np.dstack([rgb, alpha]), 8, 2, extra=[0])
    idx = rng.integers(0, 16, (H, W), dtype=np.uint8)
    cmap16 = rng.integers(0, 65536, 3 * 16).tolist()
    write_tiff(p("own_palette4.tif"), idx[:, :, None], 4, 3, colormap=cmap16)
    refused["own_palette4.tif"] = "palette"
    cmap8 = rng.integers(0, 256, 3 * 256).tolist()
    write_tiff(p("own_palette8_8bitmap.tif"), gray[:, :, None], 8, 3, colormap=cmap8)
    refused["own_palette8_8bitmap.tif"] = "palette"
    # cv2 flips by orientations 2-4 and fails on the transposed 5-8.
    for o in (2, 3, 4):
        write_tiff(p(f"own_orient{o}.tif"), rgb, 8, 2, orientation=o)
    write_tiff(p("own_orient6.tif"), rgb, 8, 2, orientation=6)
    refused["own_orient6.tif"] = "orientation 6"
    write_tiff(p("own_orient1.tif"), rgb, 8, 2, orientation=1)
    write_tiff(p("own_int8.tif"), gray[:, :, None], 8, 1, sample_format=2)

    gold = {}
    for name in sorted(os.listdir(d)):
        if not name.endswith(".tif"):
            continue
        got = cv2.imread(p(name), cv2.IMREAD_COLOR)
        if name in refused:
            gold[name] = {"refused": refused[name], "cv2": got is not None}
            continue
        assert got is not None, name
        got = np.ascontiguousarray(got[:, :, ::-1])
        gold[name] = {"width": got.shape[1], "height": got.shape[0], "fnv1a64": fnv1a64(got.tobytes())}
        try:
            pil = np.ascontiguousarray(np.asarray(Image.open(p(name)).convert("RGB")))
            gold[name]["pil_fnv1a64"] = fnv1a64(pil.tobytes())
        except Exception:  # noqa: BLE001 - Pillow cannot open some kinds; cv2 can
            gold[name]["pil_fnv1a64"] = None
    with open(p("cv2.json"), "w") as f:
        json.dump(gold, f, indent=1, sort_keys=True)
        f.write("\n")
    print(f"wrote {len(gold)} TIFF goldens to {d}")
