"""The larger YOLOv5 models at 640x640: twinchange vs torch vs onnxruntime, same weights, same
threads (not in bench_compare.py's default areas: about 5 minutes at 2 threads).

    .venv/bin/python tools/bench_compare.py --threads 2 yolo_large

yolov5m, yolov5l and yolov5x (the size the PoseFromShape paper's users retrained) with seeded
random weights from ultralytics' yaml multiples (`bench yolo --config m|l|x`, seed 0, and
tools/goldens_yolo.random_state for torch), three interleaved rounds of at least three runs
each (ours at least 3 s a round): tools/bench_yolo.py's comparison otherwise.
"""
import bench_yolo

ROUNDS = 3


def run(ctx, threads):
    return bench_yolo.compare(ctx, threads, ["yolov5m", "yolov5l", "yolov5x"], [(640, 640)],
                              ROUNDS, min_seconds=3.0, iters=3)
