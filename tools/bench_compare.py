#!/usr/bin/env python3
"""Side-by-side benchmarks: twinchange vs torch (and onnxruntime, numpy, PyDMD, OpenCV where
they apply), same shapes, same thread count, one run. Prints one table with medians and ratios.

    .venv/bin/python tools/bench_compare.py [--threads 1,2] [--bin target/release/twinchange] [--rounds N] [AREA ...]

AREAS: each lives in `tools/bench_<area>.py` exposing `run(ctx, threads) -> list[dict]`, each
row {"case": str, "ours": median_ms, "<other>": median_ms, ...}. `ctx.ours(args)` runs
`twinchange --threads T bench ... --json` and returns {case: result-dict}; `ctx.median_ms(fn)`
times a Python callable; `ctx.rounds(default)` is how many rounds the engines take turns
for (the area's default, one with `--quick`, or `--rounds`: more on a noisy machine, where a
round's ratio can swing by 30% within seconds).
"""
import argparse
import importlib
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
AREAS = ["gemm", "conv", "yolo", "pose", "dmd"]


class Ctx:
    def __init__(self, binary, quick, rounds=None):
        self.binary = binary
        self.quick = quick
        self._rounds = rounds

    def rounds(self, default):
        """Rounds of turns: `--rounds` if given, else one with `--quick`, else `default`."""
        if self._rounds:
            return self._rounds
        return 1 if self.quick else default

    def ours(self, args, threads):
        cmd = [self.binary, "--threads", str(threads), "bench", *args, "--json"]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        res = {}
        for line in out.splitlines():
            line = line.strip()
            if line.startswith("{"):
                r = json.loads(line)
                res[r["case"]] = r
        return res

    def median_ms(self, fn, warmup=3, iters=None, min_seconds=None):
        return self.stats_ms(fn, warmup, iters, min_seconds)[0]

    def stats_ms(self, fn, warmup=3, iters=None, min_seconds=None):
        """(median, minimum) of the timed runs of `fn`, in ms."""
        iters = iters or (5 if self.quick else 20)
        min_seconds = min_seconds if min_seconds is not None else (0.2 if self.quick else 1.0)
        for _ in range(warmup):
            fn()
        ts, t0 = [], time.perf_counter()
        while len(ts) < iters or (time.perf_counter() - t0 < min_seconds and len(ts) < 1000):
            t = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t) * 1e3)
        ts.sort()
        n = len(ts)
        return (ts[n // 2] if n % 2 else 0.5 * (ts[n // 2 - 1] + ts[n // 2])), ts[0]


def set_threads(threads):
    import torch
    torch.set_num_threads(threads)
    os.environ["OMP_NUM_THREADS"] = str(threads)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", default="1,2")
    p.add_argument("--bin", default=os.path.join(HERE, "..", "target", "release", "twinchange"))
    p.add_argument("--quick", action="store_true", help="fewer iterations")
    p.add_argument("--json", action="store_true", help="rows as JSON lines instead of a table")
    p.add_argument("--rounds", type=int, default=None,
                   help="rounds of turns per case in the areas that take turns (gemm, yolo, "
                        "yolo_large, pose, dmd; default: each area's own, 3 or 5; one with --quick)")
    p.add_argument("areas", nargs="*", default=AREAS)
    a = p.parse_args()
    if a.rounds is not None and a.rounds < 1:
        p.error("--rounds must be at least 1")
    ctx = Ctx(a.bin, a.quick, a.rounds)
    rows = []
    for area in a.areas:
        try:
            m = importlib.import_module(f"bench_{area}")
        except ModuleNotFoundError as e:
            if e.name != f"bench_{area}":
                raise
            print(f"skip {area}: tools/bench_{area}.py not present", file=sys.stderr)
            continue
        for t in [int(x) for x in a.threads.split(",")]:
            set_threads(t)
            for r in m.run(ctx, t):
                r.setdefault("threads", t)
                r["area"] = area
                rows.append(r)
    if a.json:
        for r in rows:
            print(json.dumps(r))
        return
    others = sorted({k for r in rows for k in r if k not in ("case", "threads", "area", "ours", "note")})
    head = f"{'case':<34} {'thr':>3} {'ours ms':>10} " + " ".join(f"{o + ' ms':>12} {'ours/' + o:>11}" for o in others)
    print(head)
    print("-" * len(head))
    for r in rows:
        line = f"{r['case']:<34} {r['threads']:>3} {r['ours']:>10.3f} "
        for o in others:
            v = r.get(o)
            line += f"{v:>12.3f} {r['ours'] / v:>11.2f} " if v else f"{'-':>12} {'-':>11} "
        print(line + (r.get("note") or ""))


if __name__ == "__main__":
    main()
