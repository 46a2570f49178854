"""Check `twinchange detect` against ultralytics' own detect.py on your images and checkpoint.

    .venv/bin/python tools/check_detect.py IMAGE_OR_FOLDER ... [--weights W.pt]
        [--imgsz 640 | --imgsz H W] [--conf 0.25] [--iou 0.45] [--max-det 1000]
        [--classes C ...] [--agnostic]

For each source (an image, or a folder of images as detect.py takes one):
1. the `yolov5` package's `detect.run` (7.0.14, offline: see
   `goldens_yolo_labels.offline_detect`) with `save_txt` and `save_conf`, on the .pt;
2. `tools/export_weights.py yolov5` converts the .pt once, and `twinchange detect
   --save-txt --save-conf` runs with the same options (rect letterbox, as detect.py for .pt
   weights);
3. each image's label file is compared: the same boxes in the same order, the same
   classes, box centre and size within 1 px and confidence within 0.005 (issue 3's
   tolerance), with the largest differences and the number of byte-identical files.

Exit status 0 when every image agrees, 1 when some differ, 2 on a usage error or when no
source holds an image cv2 reads. The default
weights are ../shared/data/weights/yolov5n.pt; `--bin` picks the twinchange binary
(default target/release/twinchange: `cargo build --release` first).
"""
import argparse
import logging
import os
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
DATA = os.path.join(HERE, "..", "..", "shared", "data")
PX_TOL = 1.0
CONF_TOL = 0.005


def read_labels(folder):
    """{stem: [(cls, x, y, w, h, conf), ...]} and {stem: text} of a labels folder."""
    rows, texts = {}, {}
    if not os.path.isdir(folder):
        return rows, texts
    for name in sorted(os.listdir(folder)):
        if not name.endswith(".txt"):
            continue
        with open(os.path.join(folder, name)) as f:
            text = f.read()
        stem = name[:-4]
        texts[stem] = text
        rows[stem] = [tuple([int(v[0])] + [float(x) for x in v[1:]])
                      for v in (line.split() for line in text.splitlines() if line.strip())]
    return rows, texts


def images_of(source):
    """(stem, path) of the images detect.py would read from `source` (a file or a folder)."""
    from yolov5.utils.dataloaders import IMG_FORMATS

    paths = ([os.path.join(source, n) for n in sorted(os.listdir(source))]
             if os.path.isdir(source) else [source])
    return [(os.path.splitext(os.path.basename(p))[0], p) for p in paths
            if os.path.isfile(p) and p.rsplit(".", 1)[-1].lower() in IMG_FORMATS]


def image_size(path):
    import cv2

    im = cv2.imread(path)
    return None if im is None else (im.shape[1], im.shape[0])


def run_detect_py(weights, source, out, opts):
    """detect.py's label files for `source` under `out`/exp/labels."""
    from goldens_yolo_labels import offline_detect

    with offline_detect() as detect:
        from yolov5.utils.general import LOGGER

        LOGGER.setLevel(logging.WARNING)  # its line per image
        detect.run(weights=weights, source=source, imgsz=opts.imgsz, conf_thres=opts.conf,
                   iou_thres=opts.iou, max_det=opts.max_det, classes=opts.classes,
                   agnostic_nms=opts.agnostic, save_txt=True, save_conf=True, nosave=True,
                   project=out, name="exp", exist_ok=True, device="cpu")
    return os.path.join(out, "exp", "labels")


def run_ours(binary, weights, source, out, opts):
    """Our label files for `source` under `out`/labels."""
    cmd = [binary, "detect", "--weights", weights, source, "--save-dir", out, "--save-txt",
           "--save-conf", "--imgsz", *map(str, opts.imgsz), "--conf", repr(opts.conf),
           "--iou", repr(opts.iou), "--max-det", str(opts.max_det)]
    if opts.classes is not None:
        cmd += ["--classes", *map(str, opts.classes)]
    if opts.agnostic:
        cmd.append("--agnostic")
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"twinchange detect failed on {source}:\n{r.stderr.strip()}")
    return os.path.join(out, "labels")


def compare(ref, ours, size):
    """(problem or None, largest centre/size error in px, largest conf error)."""
    if len(ref) != len(ours):
        return f"{len(ref)} boxes in detect.py's, {len(ours)} in ours", 0.0, 0.0
    w, h = size
    e_px = e_conf = 0.0
    for i, (r, o) in enumerate(zip(ref, ours)):
        if r[0] != o[0]:
            return f"box {i}: class {r[0]} in detect.py's, {o[0]} in ours", e_px, e_conf
        e_px = max(e_px, abs(r[1] - o[1]) * w, abs(r[2] - o[2]) * h,
                   abs(r[3] - o[3]) * w, abs(r[4] - o[4]) * h)
        e_conf = max(e_conf, abs(r[5] - o[5]))
    if e_px > PX_TOL or e_conf > CONF_TOL:
        return f"box error {e_px:.3f} px, conf error {e_conf:.2g}", e_px, e_conf
    return None, e_px, e_conf


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sources", nargs="+", metavar="IMAGE_OR_FOLDER")
    p.add_argument("--weights", default=os.path.join(DATA, "weights", "yolov5n.pt"))
    p.add_argument("--imgsz", type=int, nargs="+", default=[640])
    p.add_argument("--conf", type=float, default=0.25)
    p.add_argument("--iou", type=float, default=0.45)
    p.add_argument("--max-det", type=int, default=1000)
    p.add_argument("--classes", type=int, nargs="+")
    p.add_argument("--agnostic", action="store_true")
    p.add_argument("--bin", default=os.path.join(HERE, "..", "target", "release", "twinchange"))
    opts = p.parse_args(argv)
    if len(opts.imgsz) not in (1, 2):
        p.error("--imgsz takes one value (square) or two (h w)")
    opts.imgsz = opts.imgsz * 2 if len(opts.imgsz) == 1 else opts.imgsz
    for s in opts.sources:
        if not os.path.exists(s):
            p.error(f"{s}: no such file or folder")
    if not os.path.isfile(opts.bin):
        p.error(f"{opts.bin}: no twinchange binary (cargo build --release)")

    tmp = tempfile.mkdtemp(prefix="check_detect_")
    try:
        converted = os.path.join(tmp, "weights.safetensors")
        r = subprocess.run([sys.executable, os.path.join(HERE, "export_weights.py"), "yolov5",
                            opts.weights, converted], capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(r.stderr.strip() or f"converting {opts.weights} failed")
        checked = differ = identical = 0
        worst_px = worst_conf = 0.0
        for k, source in enumerate(opts.sources):
            images = images_of(source)
            stems = [s for s, _ in images]
            dup = sorted({s for s in stems if stems.count(s) > 1})
            if dup:
                print(f"{source}: skipped, images sharing a name ({', '.join(dup)}): detect.py "
                      "appends their boxes to one label file")
                continue
            # Both engines read one folder of links to the images cv2 can read (detect.py
            # stops at the first image it cannot read).
            readable, folder = [], os.path.join(tmp, f"src{k}")
            os.mkdir(folder)
            for stem, path in images:
                size = image_size(path)
                if size is None:
                    print(f"skip  {path}: cv2 cannot read it, so detect.py does not either")
                    continue
                os.symlink(os.path.abspath(path), os.path.join(folder, os.path.basename(path)))
                readable.append((stem, path, size))
            if not readable:
                continue
            ref_rows, ref_text = read_labels(run_detect_py(opts.weights, folder,
                                                           os.path.join(tmp, f"ref{k}"), opts))
            our_rows, our_text = read_labels(run_ours(opts.bin, converted, folder,
                                                      os.path.join(tmp, f"ours{k}"), opts))
            for stem, path, size in readable:
                ref, ours = ref_rows.get(stem, []), our_rows.get(stem, [])
                problem, e_px, e_conf = compare(ref, ours, size)
                checked += 1
                worst_px, worst_conf = max(worst_px, e_px), max(worst_conf, e_conf)
                same = ref_text.get(stem, "") == our_text.get(stem, "")
                identical += same
                if problem:
                    differ += 1
                    print(f"DIFF  {path}: {problem}")
                else:
                    print(f"ok    {path}: {len(ref)} boxes, box error {e_px:.3f} px, conf error "
                          f"{e_conf:.2g}{', label file identical' if same else ''}")
        if checked == 0:
            print("no image to compare (none that cv2 reads in the sources given)")
            return 2
        print(f"{checked} images, {differ} differ; largest box error {worst_px:.3f} px, largest "
              f"conf error {worst_conf:.2g}; {identical} label files byte-identical "
              f"(tolerance {PX_TOL} px, conf {CONF_TOL})")
        return 1 if differ else 0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
