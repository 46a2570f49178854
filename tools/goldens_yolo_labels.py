"""detect.py's --save-txt label files for bus.jpg and grace_hopper.jpg, plain and with
--augment (tests/golden/yolo_{bus,grace_hopper}{,_augment}_labels.txt), and its --save-crop
files for bus.jpg (tests/golden/yolo_bus_crops.txt: names, sizes, mean colours): the
`yolov5` package's own `detect.run` (7.0.14) with `save_txt=True, save_conf=True` on
../shared/data/weights/yolov5n.pt, run offline.

    .venv/bin/python tools/make_goldens.py yolo_labels

Offline: the package's download helpers (GitHub and Hugging Face hub lookups) are replaced
by "the file is here", and `torch.load` gets `weights_only=False`, which the pickled
checkpoint needs under torch >= 2.6. Nothing else of detect.py is touched.
"""
import contextlib
import functools
import os
import shutil
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "..", "..", "shared", "data")


@contextlib.contextmanager
def offline_detect():
    """The `yolov5` package's `detect` module, offline (also used by check_detect.py): its
    download helpers are told the file is here, `torch.load` gets `weights_only=False`, and
    `sys.argv` is detect.py's own while it runs."""
    import torch

    if not getattr(torch.load, "offline", False):
        load = functools.partial(torch.load, weights_only=False)
        load.offline = True
        torch.load = load
    import yolov5.models.common as common
    import yolov5.models.experimental as experimental
    import yolov5.utils.downloads as downloads

    downloads.attempt_download = lambda f, *a, **k: str(f)
    experimental.attempt_download = downloads.attempt_download
    common.attempt_download_from_hub = lambda *a, **k: None
    argv, sys.argv = sys.argv, ["detect"]
    try:
        from yolov5 import detect

        yield detect
    finally:
        sys.argv = argv


def detect_labels(weights, source, save_conf=True, **options):
    """The text of detect.py's label file for one image (`options`: more of detect.run's)."""
    out = tempfile.mkdtemp()
    try:
        with offline_detect() as detect:
            detect.run(weights=weights, source=source, save_txt=True, save_conf=save_conf,
                       project=out, name="exp", device="cpu", nosave=True, **options)
        stem = os.path.splitext(os.path.basename(source))[0]
        with open(os.path.join(out, "exp", "labels", stem + ".txt")) as f:
            return f.read()
    finally:
        shutil.rmtree(out)


def detect_crops(weights, source):
    """detect.py --save-crop's files for one image: a line `crops/CLASS/NAME.jpg width height
    mean_r mean_g mean_b` each (means of the decoded JPEG, to two decimals), in name order."""
    import numpy as np
    from PIL import Image

    out = tempfile.mkdtemp()
    try:
        with offline_detect() as detect:
            detect.run(weights=weights, source=source, save_crop=True, project=out, name="exp",
                       device="cpu", nosave=True)
        root = os.path.join(out, "exp")
        lines = []
        for d, _, files in sorted(os.walk(os.path.join(root, "crops"))):
            for f in sorted(files):
                im = np.asarray(Image.open(os.path.join(d, f)).convert("RGB"), dtype=np.float64)
                rel = os.path.relpath(os.path.join(d, f), root)
                m = im.reshape(-1, 3).mean(0)
                lines.append(f"{rel} {im.shape[1]} {im.shape[0]} {m[0]:.2f} {m[1]:.2f} {m[2]:.2f}\n")
        return "".join(lines)
    finally:
        shutil.rmtree(out)


def make(outdir):
    weights = os.path.join(DATA, "weights", "yolov5n.pt")
    # bus.jpg (landscape 810x1080, letterboxed to 480x640) and grace_hopper.jpg (portrait
    # 512x600 to 640x576; the US Navy's public-domain photograph, as matplotlib ships it in
    # mpl-data/sample_data, kept in tests/golden beside its labels).
    for image, name in [(os.path.join(DATA, "images", "bus.jpg"), "yolo_bus_labels.txt"),
                        (os.path.join(outdir, "yolo_grace_hopper.jpg"),
                         "yolo_grace_hopper_labels.txt")]:
        # And with test-time augmentation (detect.py --augment): *_augment_labels.txt.
        for suffix, options in [("", {}), ("_augment", {"augment": True})]:
            text = detect_labels(weights, image, **options)
            with open(os.path.join(outdir, name.replace("_labels", suffix + "_labels")), "w") as f:
                f.write(text)
            print(text, end="")
    # detect.py --save-crop on bus.jpg: yolo_bus_crops.txt.
    text = detect_crops(weights, os.path.join(DATA, "images", "bus.jpg"))
    with open(os.path.join(outdir, "yolo_bus_crops.txt"), "w") as f:
        f.write(text)
    print(text, end="")
