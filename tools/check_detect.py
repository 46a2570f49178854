"""Check `twinchange detect` against ultralytics' own detect.py on your images and checkpoint.

    .venv/bin/python tools/check_detect.py SOURCE ... [--weights W.pt]
        [--imgsz 640 | --imgsz H W] [--conf 0.25] [--iou 0.45] [--max-det 1000]
        [--classes C ...] [--agnostic] [--augment] [--vid-stride N]

For each source (an image, a video, a folder of them, a quoted glob pattern or a `.txt`
list, as detect.py's LoadImages expands one; the videos both engines read: Motion JPEG
`.avi` and animated `.gif`):
1. the `yolov5` package's `detect.run` (7.0.14, offline: see
   `goldens_yolo_labels.offline_detect`) with `save_txt` and `save_conf`, on the .pt;
2. `tools/export_weights.py yolov5` converts the .pt once, and `twinchange detect
   --save-txt --save-conf` runs with the same options (rect letterbox, as detect.py for .pt
   weights);
3. each image's label file (each video frame's) is compared: the same boxes with the same
   classes, centre and size within 1 px and confidence within 0.005 (issue 3's tolerance),
   in the same order except where near-equal confidences trade places (noted); with the
   largest differences and the number of byte-identical files.

Exit status 0 when every image agrees, 1 when some differ, 2 on a usage error or when no
source holds an image or video cv2 reads. The default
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
# Label files give normalised numbers to six digits (up to 5e-5 px at 1000 px): a box edge
# one whole pixel off, as detect.py's rounding of the scaled boxes can make it, is 1 px
# within that.
PX_SLACK = 1e-3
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


# The videos both read: detect.py takes every VID_FORMATS file through cv2.VideoCapture,
# twinchange reads Motion JPEG AVIs and animated GIFs itself (other formats through `ffmpeg
# ... -f yuv4mpegpipe -`, which detect.py does not take).
VIDEOS = ("avi", "gif")


def media_of(source):
    """(stem, path, is_video) of the files detect.py would read from `source` (a file, a
    folder, a glob pattern or a `.txt` list, expanded by its own `LoadImages`), and the
    paths of videos only detect.py reads."""
    from yolov5.utils.dataloaders import IMG_FORMATS, VID_FORMATS, LoadImages

    try:
        paths = LoadImages(source).files
    except AssertionError:
        paths = []  # nothing it reads
    media, others = [], []
    for p in paths:
        ext = p.rsplit(".", 1)[-1].lower()
        if not os.path.isfile(p) or ext not in IMG_FORMATS + VID_FORMATS:
            continue
        if ext in VID_FORMATS and ext not in VIDEOS:
            others.append(p)
            continue
        media.append((os.path.splitext(os.path.basename(p))[0], p, ext in VIDEOS))
    return media, others


def media_size(path, is_video):
    """(width, height) as cv2 reads `path` (a video's first frame), None if it cannot."""
    import cv2

    if not is_video:
        im = cv2.imread(path)
        return None if im is None else (im.shape[1], im.shape[0])
    cap = cv2.VideoCapture(path)
    ok, im = cap.read() if cap.isOpened() else (False, None)
    cap.release()
    return (im.shape[1], im.shape[0]) if ok else None


def run_detect_py(weights, source, out, opts):
    """detect.py's label files for `source` under `out`/exp/labels."""
    from goldens_yolo_labels import offline_detect

    with offline_detect() as detect:
        from yolov5.utils.general import LOGGER

        LOGGER.setLevel(logging.WARNING)  # its line per image
        try:
            detect.run(weights=weights, source=source, imgsz=opts.imgsz, conf_thres=opts.conf,
                       iou_thres=opts.iou, max_det=opts.max_det, classes=opts.classes,
                       agnostic_nms=opts.agnostic, augment=opts.augment,
                       vid_stride=opts.vid_stride, save_txt=True, save_conf=True, nosave=True,
                       project=out, name="exp", exist_ok=True, device="cpu")
        except ZeroDivisionError:
            pass  # its speed summary after no frame at all (a video shorter than the stride)
    return os.path.join(out, "exp", "labels")


def run_ours(binary, weights, source, out, opts):
    """Our label files for `source` under `out`/labels, and {file name: error} of the inputs
    it refused."""
    cmd = [binary, "detect", "--weights", weights, source, "--save-dir", out, "--save-txt",
           "--save-conf", "--nosave", "--imgsz", *map(str, opts.imgsz), "--conf", repr(opts.conf),
           "--iou", repr(opts.iou), "--max-det", str(opts.max_det)]
    if opts.classes is not None:
        cmd += ["--classes", *map(str, opts.classes)]
    if opts.agnostic:
        cmd.append("--agnostic")
    if opts.augment:
        cmd.append("--augment")
    if opts.vid_stride != 1:
        cmd += ["--vid-stride", str(opts.vid_stride)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    failed = {}
    for line in r.stderr.splitlines():
        # "error: PATH: why" per input it could not process, then a summary line.
        if line.startswith("error: ") and ": " in line[7:]:
            path, why = line[7:].split(": ", 1)
            failed[os.path.basename(path)] = why
    if r.returncode != 0 and not failed:
        raise SystemExit(f"twinchange detect failed on {source}:\n{r.stderr.strip()}")
    return os.path.join(out, "labels"), failed


def box_errors(r, o, size):
    """Largest centre / size error in px and the confidence error of two label rows."""
    w, h = size
    return (max(abs(r[1] - o[1]) * w, abs(r[2] - o[2]) * h, abs(r[3] - o[3]) * w,
                abs(r[4] - o[4]) * h), abs(r[5] - o[5]))


def compare(ref, ours, size):
    """(problem or None, note, largest centre/size error in px, largest conf error) of one
    image's label rows. Rows are in confidence order, so two boxes whose confidences differ
    by rounding (1e-8 apart at conf 0.0015) can trade places: the same boxes in another
    order are a match, noted."""
    if len(ref) != len(ours):
        return f"{len(ref)} boxes in detect.py's, {len(ours)} in ours", None, 0.0, 0.0
    errs = [box_errors(r, o, size) if r[0] == o[0] else None for r, o in zip(ref, ours)]
    if all(e is not None and e[0] <= PX_TOL + PX_SLACK and e[1] <= CONF_TOL for e in errs):
        return (None, None, max((e[0] for e in errs), default=0.0),
                max((e[1] for e in errs), default=0.0))
    # Match each box of detect.py's to its nearest free one of ours of the same class.
    free, e_px, e_conf, moved = set(range(len(ours))), 0.0, 0.0, 0
    for i, r in enumerate(ref):
        best = None
        for j in free:
            if ours[j][0] != r[0]:
                continue
            px, cf = box_errors(r, ours[j], size)
            if px <= PX_TOL + PX_SLACK and cf <= CONF_TOL:
                score = max(px / PX_TOL, cf / CONF_TOL)
                if best is None or score < best[0]:
                    best = (score, j, px, cf)
        if best is None:
            return (f"box {i} (class {r[0]}, conf {r[5]:g}) has no counterpart in ours", None,
                    e_px, e_conf)
        _, j, px, cf = best
        free.discard(j)
        moved += j != i
        e_px, e_conf = max(e_px, px), max(e_conf, cf)
    return None, f"{moved} boxes in another order (near-equal confidences)", e_px, e_conf


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sources", nargs="+", metavar="SOURCE")
    p.add_argument("--weights", default=os.path.join(DATA, "weights", "yolov5n.pt"))
    p.add_argument("--imgsz", type=int, nargs="+", default=[640])
    p.add_argument("--conf", type=float, default=0.25)
    p.add_argument("--iou", type=float, default=0.45)
    p.add_argument("--max-det", type=int, default=1000)
    p.add_argument("--classes", type=int, nargs="+")
    p.add_argument("--agnostic", action="store_true")
    p.add_argument("--augment", action="store_true", help="test-time augmentation on both sides")
    p.add_argument("--vid-stride", type=int, default=1, help="videos: every N-th frame")
    p.add_argument("--bin", default=os.path.join(HERE, "..", "target", "release", "twinchange"))
    opts = p.parse_args(argv)
    if len(opts.imgsz) not in (1, 2):
        p.error("--imgsz takes one value (square) or two (h w)")
    opts.imgsz = opts.imgsz * 2 if len(opts.imgsz) == 1 else opts.imgsz
    for s in opts.sources:
        if not os.path.exists(s) and "*" not in s:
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
            media, others = media_of(source)
            for path in others:
                print(f"skip  {path}: twinchange reads this kind of video through `ffmpeg -i "
                      f"{os.path.basename(path)} -f yuv4mpegpipe -`, which detect.py does not take")
            stems = [m[0] for m in media]
            for stem, path, _ in media:
                if stems.count(stem) > 1:
                    print(f"skip  {path}: another file here is named {stem} too, and detect.py "
                          "appends the boxes of both to one label file")
            media = [m for m in media if stems.count(m[0]) == 1]
            readable = []
            for stem, path, is_video in media:
                size = media_size(path, is_video)
                if size is None:
                    print(f"skip  {path}: cv2 cannot read it, so detect.py does not either")
                    continue
                readable.append((stem, path, is_video, size))
            # Both engines read a folder of links to the files cv2 can read (detect.py stops
            # at the first image it cannot read). With a frame stride, each video in a folder
            # of its own: detect.py's LoadImages reads the first frame of every video after
            # the first without the stride.
            groups = [readable] if opts.vid_stride == 1 else (
                [[m for m in readable if not m[2]]] + [[m] for m in readable if m[2]])
            results = []
            for j, group in enumerate(g for g in groups if g):
                folder = os.path.join(tmp, f"src{k}_{j}")
                os.mkdir(folder)
                for _, path, _, _ in group:
                    os.symlink(os.path.abspath(path), os.path.join(folder, os.path.basename(path)))
                ref = read_labels(run_detect_py(opts.weights, folder,
                                                os.path.join(tmp, f"ref{k}_{j}"), opts))
                labels, failed = run_ours(opts.bin, converted, folder,
                                          os.path.join(tmp, f"ours{k}_{j}"), opts)
                results += [(m, ref, read_labels(labels), failed) for m in group]
            for (stem, path, is_video, size), (ref_rows, ref_text), (our_rows, our_text), failed \
                    in results:
                why = failed.get(os.path.basename(path))
                if why is not None and is_video and "yuv4mpegpipe" in why:
                    # A codec twinchange reads only through ffmpeg's y4m pipe (its AVIs are
                    # Motion JPEG), which detect.py does not take: not comparable here.
                    print(f"skip  {path}: {why}")
                    continue
                if why is not None:
                    differ += 1
                    checked += 1
                    print(f"DIFF  {path}: detect.py reads it, twinchange refused it: {why}")
                    continue
                # A video's labels are STEM_FRAME.txt, frames with boxes only.
                keys = ([stem] if not is_video else sorted(
                    {t for t in list(ref_rows) + list(our_rows)
                     if t.startswith(stem + "_") and t[len(stem) + 1:].isdigit()},
                    key=lambda t: int(t[len(stem) + 1:])))
                problems, notes, boxes, same = [], [], 0, 0
                for key in keys:
                    ref, ours = ref_rows.get(key, []), our_rows.get(key, [])
                    problem, note, e_px, e_conf = compare(ref, ours, size)
                    where = f"frame {key[len(stem) + 1:]}: " if is_video else ""
                    if note:
                        notes.append(where + note)
                    worst_px, worst_conf = max(worst_px, e_px), max(worst_conf, e_conf)
                    boxes += len(ref)
                    same += ref_text.get(key, "") == our_text.get(key, "")
                    if problem:
                        problems.append(where + problem)
                checked += 1
                identical += same == len(keys)
                what = (f"{len(keys)} frames with boxes, {boxes} boxes" if is_video
                        else f"{boxes} boxes")
                if problems:
                    differ += 1
                    print(f"DIFF  {path}: {'; '.join(problems[:5])}")
                else:
                    print(f"ok    {path}: {what}"
                          f"{', label files identical' if same == len(keys) else ''}"
                          f"{''.join('; ' + n for n in notes[:5])}")
        if checked == 0:
            print("nothing to compare (no image or video that cv2 reads in the sources given)")
            return 2
        print(f"{checked} images and videos, {differ} differ; largest box error {worst_px:.3f} px, largest "
              f"conf error {worst_conf:.2g}; {identical} label files byte-identical "
              f"(tolerance {PX_TOL} px, conf {CONF_TOL})")
        return 1 if differ else 0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
