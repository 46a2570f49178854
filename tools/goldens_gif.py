"""Animated GIF goldens (tests/golden/gif/): small GIFs written by PIL and the frames that
cv2.VideoCapture (ffmpeg's GIF decoder, what detect.py reads a .gif with) gives for them.

    .venv/bin/python tools/make_goldens.py gif

- `opaque.gif`: four full frames, no transparency, delays 100/50/0/200 ms (0 counts as 100).
- `optimized.gif`: the same frames saved with PIL's optimize (sub-rectangles, unchanged
  pixels transparent over the frame before).
- `background.gif`: disposal 2 (restore to background) between frames.
- `photo.gif`: goldens_jpeg's synthetic picture and a shifted copy, quantized (big palettes).
- `transparent.gif`: one frame with a transparent colour (ffmpeg shows it white).
- `rules.gif`, `noglobal.gif`, `badbg.gif`: assembled here from frames PIL codes, for the
  places where ffmpeg's rules are its own (PIL and browsers composite these otherwise): a
  first frame not covering the canvas (background colour, or white), disposal 2 with and
  without a transparent colour, disposal 3, interlaced frames reaching past the canvas'
  right and bottom edges, a frame wider than the canvas, colour indices past the palette,
  a background index past the palette, no global palette.

cv2.json, per file: width, height, the frames' FNV-1a 64 of cv2's RGB bytes, and the
timestamps (s) twinchange gives.
"""
import io
import json
import os
import struct

import numpy as np

from goldens_jpeg import fnv1a64, source


def coded(img, interlace, indices):
    """The min-code-size byte and LZW sub-blocks PIL writes for `img` (mode P, colour
    `indices`, which PIL must not renumber), and its palette."""
    from PIL import Image

    buf = io.BytesIO()
    img.save(buf, "GIF", interlace=interlace, optimize=False)
    data = buf.getvalue()
    assert (np.asarray(Image.open(io.BytesIO(data))) == indices).all()
    pos, gct = 13, b""
    if data[10] & 0x80:
        n = 3 << ((data[10] & 7) + 1)
        gct, pos = data[pos:pos + n], pos + n
    while data[pos] != 0x2C:
        assert data[pos] == 0x21
        pos += 2
        while data[pos]:
            pos += data[pos] + 1
        pos += 1
    flags = data[pos + 9]
    assert bool(flags & 0x40) == interlace and not flags & 0x80
    start = pos = pos + 10
    pos += 1
    while data[pos]:
        pos += data[pos] + 1
    return data[start:pos + 1], gct


def frame(indices, palette, left, top, disposal=0, transparent=None, interlace=False,
          delay=10, table_bits=None, width=None):
    """One GCE + image descriptor (local colour table `palette`, a list of RGB) + data, of
    the index array `indices` (h x w); the descriptor may claim another `width`."""
    from PIL import Image

    h, w = indices.shape
    img = Image.fromarray(indices.astype(np.uint8), "P")
    img.putpalette([c for rgb in palette for c in rgb] + [0] * (768 - 3 * len(palette)))
    lzw, _ = coded(img, interlace, indices)
    bits = table_bits or max(1, (len(palette) - 1).bit_length())
    table = bytes(c for rgb in palette for c in rgb)[:3 << bits].ljust(3 << bits, b"\0")
    gce = bytes([0x21, 0xF9, 4, (disposal << 2) | (transparent is not None)])
    gce += struct.pack("<H", delay) + bytes([transparent or 0, 0])
    desc = b"\x2c" + struct.pack("<HHHH", left, top, width or w, h)
    desc += bytes([0x80 | (0x40 if interlace else 0) | (bits - 1)])
    return gce + desc + table + lzw


def assemble(width, height, frames, palette=None, bg=0):
    """A GIF89a of `frames` (from frame()) on a width x height canvas, with a global palette
    (list of RGB, a power of two long) and background index `bg` when `palette` is given."""
    flags = 0
    gct = b""
    if palette:
        bits = (len(palette) - 1).bit_length()
        flags = 0x80 | 0x70 | (bits - 1)
        gct = bytes(c for rgb in palette for c in rgb)
    head = b"GIF89a" + struct.pack("<HH", width, height) + bytes([flags, bg, 0]) + gct
    return head + b"".join(frames) + b"\x3b"


def pattern(h, w, colours, seed):
    rng = np.random.default_rng(seed)
    return rng.integers(0, colours, (h, w))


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
    pal = [(200, 30, 30), (30, 200, 30), (30, 30, 200), (220, 220, 40)]
    rules = [
        # Not covering the canvas, no transparency: the rest is the background (blue).
        frame(pattern(10, 20, 4, 1), pal, 5, 5, disposal=2),
        # Transparent index 0; restored afterwards; interlaced.
        frame(pattern(20, 20, 4, 2), pal, 10, 8, disposal=3, transparent=0, interlace=True),
        # Past the right and bottom edges, interlaced, disposed to white (it is transparent).
        frame(pattern(16, 16, 4, 3), pal, 30, 20, disposal=2, transparent=1, interlace=True),
        # Wider than the canvas: ffmpeg reads it as 40-pixel lines.
        frame(pattern(8, 48, 4, 4), pal, 0, 0, transparent=3),
        frame(pattern(6, 6, 4, 5), pal, 2, 22, delay=1),
    ]
    with open(p("rules.gif"), "wb") as f:
        f.write(assemble(40, 30, rules, palette=[(128, 128, 128), (0, 0, 0), (10, 20, 250),
                                                  (255, 255, 255)], bg=2))
    noglobal = [
        # Indices 2 and 3 are past this 2-colour table; no global palette: white around.
        frame(pattern(6, 10, 4, 6), pal[:2], 3, 2, disposal=2, table_bits=1),
        frame(pattern(4, 4, 2, 7), pal[2:], 0, 0),
    ]
    with open(p("noglobal.gif"), "wb") as f:
        f.write(assemble(16, 12, noglobal))
    badbg = [frame(pattern(4, 5, 2, 8), pal[:2], 1, 1, disposal=2),
             frame(pattern(3, 3, 2, 9), pal[2:], 6, 4)]
    with open(p("badbg.gif"), "wb") as f:
        f.write(assemble(10, 8, badbg, palette=[(90, 90, 90), (160, 160, 160)], bg=5))
    times = {"opaque.gif": [0.0, 0.1, 0.15, 0.25], "optimized.gif": [0.0, 0.08, 0.16, 0.24],
             "background.gif": [0.0, 0.08, 0.16, 0.24], "photo.gif": [0.0, 0.04],
             "transparent.gif": [0.0], "rules.gif": [0.0, 0.1, 0.2, 0.3, 0.4],
             "noglobal.gif": [0.0, 0.1], "badbg.gif": [0.0, 0.1]}
    own = {"transparent.gif", "rules.gif", "noglobal.gif", "badbg.gif"}
    gold = {}
    for name in sorted(times):
        cap = cv2.VideoCapture(p(name))
        hashes = []
        while True:
            ok, fr = cap.read()
            if not ok:
                break
            hashes.append(fnv1a64(np.ascontiguousarray(fr[:, :, ::-1]).tobytes()))
        # PIL's composite agrees with ffmpeg's on every one of these but those of ffmpeg's
        # own rules (PIL shows a transparent colour over nothing as its palette entry).
        im = Image.open(p(name))
        for i in range(im.n_frames if name not in own else 0):
            im.seek(i)
            assert fnv1a64(np.ascontiguousarray(np.asarray(im.convert("RGB"))).tobytes()) == hashes[i]
        assert len(hashes) == len(times[name]), name
        gold[name] = {"width": im.width, "height": im.height, "frames": hashes,
                      "timestamps": times[name]}
    with open(os.path.join(d, "cv2.json"), "w") as f:
        json.dump(gold, f, indent=1, sort_keys=True)
        f.write("\n")
