"""How detect.py expands its --source (tests/golden/yolo_sources.txt): the `yolov5`
package's own `LoadImages` (7.0.14) on a folder, glob patterns and a `.txt` list over a
small tree of empty files, the files it would read in its order.

    .venv/bin/python tools/make_goldens.py yolo_sources

The golden lists the tree (`file P` / `dir P`, relative), the list file's text (`list`
followed by its entries, `{root}` standing for the tree's absolute path) and, per source
(`source S`, relative to the tree), the files in order, `none` where LoadImages finds
no image or video, or `missing` where it takes the source as a path that does not exist
(only a `*` makes a pattern). The Rust test (`cli::sources`) rebuilds the tree and expands the same
sources.
"""
import os
import shutil
import tempfile

TREE_DIRS = ["sub/deep", ".hid", "dir.jpg", "hollow", "a.b"]
TREE_FILES = [
    "b.jpg", "a.avi", "c.PNG", "img1.png", "img2.png", "imgx.png", "notes.md", "noext",
    ".h.jpg", "sub/d.jpg", "sub/z.gif", "sub/deep/e.bmp", ".hid/f.jpg", "clip.mp4",
    "hollow/readme", "hollow/.x.jpg", "a.b/g.tif", "a-b.webp", "Z.JPEG",
]
LIST = ["{root}/sub/d.jpg", "{root}/a.avi", "{root}/sub/deep", "{root}/*.png",
        "{root}/hollow", "{root}/notes.md"]
SOURCES = [".", "*.jpg", "**/*", "sub/**", "s*/*/*.bmp", "img[0-9].png", "img?.png",
           "[!ab]*", "*/", ".hid", "hollow", "*.gif", "list.txt"]


def make(outdir):
    from yolov5.utils.dataloaders import LoadImages

    root = os.path.realpath(tempfile.mkdtemp(prefix="yolo_sources_"))
    try:
        for d in TREE_DIRS:
            os.makedirs(os.path.join(root, d), exist_ok=True)
        for f in TREE_FILES:
            open(os.path.join(root, f), "wb").close()
        with open(os.path.join(root, "list.txt"), "w") as fh:
            fh.write("\n".join(e.replace("{root}", root) for e in LIST) + "\n")
        lines = ["# detect.py's LoadImages (yolov5 7.0.14) on this tree; tools/goldens_yolo_sources.py"]
        lines += [f"dir {d}" for d in TREE_DIRS] + [f"file {f}" for f in TREE_FILES]
        lines.append("list " + " ".join(LIST))
        for s in SOURCES:
            lines.append(f"source {s}")
            path = os.path.join(root, s) if s != "." else root
            try:
                files = LoadImages(path).files
            except AssertionError:
                lines.append("none")
                continue
            except FileNotFoundError:
                lines.append("missing")  # no `*`: a literal path, and there is none
                continue
            lines += [os.path.relpath(f, root) for f in files]
        out = os.path.join(outdir, "yolo_sources.txt")
        with open(out, "w") as fh:
            fh.write("\n".join(lines) + "\n")
        print(f"wrote {out}")
    finally:
        shutil.rmtree(root, ignore_errors=True)
