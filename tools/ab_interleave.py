#!/usr/bin/env python3
"""Interleaved A/B runs of `twinchange bench ... --json` commands, for noisy machines.

    python3 tools/ab_interleave.py ROUNDS 'LABEL=COMMAND' 'LABEL=COMMAND' ...

Runs every command once per round, in forward order on even rounds and reversed on odd
ones (so that neither variant always runs first after a pause), collects the JSON lines each
prints (`case`, `min_ms`, `median_ms`), and prints per case, for each variant, the minimum
of its `min_ms` and the median of its `median_ms` over the rounds, each with its ratio to
the first variant's. Example (the loop-order switch of `src/nn/kernels/gemm.rs`):

    B=target/release/twinchange; C="bench yolo --iters 10 --min-seconds 0 --json"
    python3 tools/ab_interleave.py 8 "jr=TWINCHANGE_IR_OUTER=0 $B --threads 2 $C" \\
        "auto=$B --threads 2 $C"

Commands run through the shell; a command that fails stops the run with its stderr.
"""
import collections
import json
import statistics
import subprocess
import sys


def main():
    if len(sys.argv) < 3 or not sys.argv[1].isdigit():
        sys.exit(__doc__)
    rounds = int(sys.argv[1])
    variants = []
    for a in sys.argv[2:]:
        if "=" not in a:
            sys.exit(f"ab_interleave: {a!r} is not LABEL=COMMAND")
        variants.append(a.split("=", 1))
    mins = collections.defaultdict(lambda: collections.defaultdict(list))
    meds = collections.defaultdict(lambda: collections.defaultdict(list))
    for r in range(rounds):
        order = variants if r % 2 == 0 else variants[::-1]
        for label, cmd in order:
            p = subprocess.run(cmd, shell=True, capture_output=True, text=True)
            if p.returncode != 0:
                sys.exit(f"ab_interleave: {label} failed (exit {p.returncode}):\n{p.stderr}")
            for line in p.stdout.splitlines():
                if not line.startswith("{"):
                    continue
                j = json.loads(line)
                case = j.get("case") or j.get("name")
                mins[case][label].append(j["min_ms"])
                meds[case][label].append(j["median_ms"])
    for case in mins:
        base = bmed = None
        row = []
        for label, _ in variants:
            if not mins[case][label]:
                row.append(f"{label}: -")
                continue
            m = min(mins[case][label])
            md = statistics.median(meds[case][label])
            if base is None:
                base, bmed = m, md
            row.append(f"{label}: min {m:8.3f} ({m / base:5.3f}) med {md:8.3f} ({md / bmed:5.3f})")
        print(f"{case:36s} " + " | ".join(row))


if __name__ == "__main__":
    main()
