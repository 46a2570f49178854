"""DMD side-by-side: twinchange's window fit vs a straightforward numpy exact DMD and
PyDMD's `DMD(svd_rank=r).fit` (same snapshots, same rank), and streaming motion detection
vs OpenCV MOG2 (default parameters): per-frame time and CDnet F-measure on the same
synthetic video (the built-in clip, written by `twinchange motion --export-synthetic`).

Rows: dmd_fit_WxH_mM  {ours, numpy, pydmd}     (ms per fit)
      dmd_stream_320x240 {ours, mog2}          (ms per frame; note: fps and F of both)
"""
import contextlib
import glob
import json
import os
import subprocess
import tempfile
import warnings

import numpy as np

RANK = 10
SIZES = [(80, 60), (160, 120)]
WINDOWS = [30, 60, 120]


def threads_limit(threads):
    try:
        from threadpoolctl import threadpool_limits
        return threadpool_limits(threads)
    except ImportError:
        return contextlib.nullcontext()


def export(ctx, out, w, h, frames):
    subprocess.run([ctx.binary, "motion", "--export-synthetic", out, "--synthetic-size", f"{w}x{h}",
                    "--synthetic-frames", str(frames), "-q"], check=True)


def load_frames(d):
    import cv2
    files = sorted(glob.glob(os.path.join(d, "input", "*.png")))
    return files, [cv2.imread(f, cv2.IMREAD_GRAYSCALE) for f in files]


def downscale4(f):
    h, w = f.shape
    return f.reshape(h // 4, 4, w // 4, 4).astype(np.float64).mean(axis=(1, 3))


def numpy_dmd(D, r):
    X, Xp = D[:, :-1], D[:, 1:]
    U, s, Vh = np.linalg.svd(X, full_matrices=False)
    U, s, V = U[:, :r], s[:r], Vh[:r].conj().T
    At = U.conj().T @ Xp @ V / s
    lam, W = np.linalg.eig(At)
    Psi = Xp @ (V / s) @ W
    b = np.linalg.lstsq(Psi, D[:, 0].astype(complex), rcond=None)[0]
    return lam, Psi, b


# Rounds of (ours, numpy + PyDMD) for the window fits, in reversed order on odd rounds;
# `--quick`: one.
ROUNDS = 3


def run(ctx, threads):
    """The window fits: ours (every case in one `bench dmd` process) and numpy + PyDMD take
    turns over ROUNDS rounds, as tools/bench_yolo.py does (this machine's speed drifts by
    20-40% over tens of seconds); each figure is the median of the round medians and the note
    lists the per-round ours/PyDMD ratios."""
    from pydmd import DMD
    import cv2
    cv2.setNumThreads(threads)
    rows = []
    rounds = ctx.rounds(ROUNDS)
    ours_runs = []
    with tempfile.TemporaryDirectory() as tmp, threads_limit(threads):
        windows = []
        for (w, h) in SIZES:
            d = os.path.join(tmp, f"{w}x{h}")
            export(ctx, d, 4 * w, 4 * h, max(WINDOWS))
            _, frames = load_frames(d)
            lo = np.stack([downscale4(f).ravel() for f in frames], axis=1)  # n x m, float64
            for m in WINDOWS:
                windows.append((f"dmd_fit_{w}x{h}_m{m}", np.ascontiguousarray(lo[:, :m])))
        theirs = {case: {"numpy": [], "pydmd": []} for case, _ in windows}

        def run_ours():
            ours_runs.append(ctx.ours(["dmd", "--rank", str(RANK)] + (["--quick"] if ctx.quick else []),
                                      threads))

        def run_theirs():
            for case, D in windows:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    theirs[case]["numpy"].append(ctx.median_ms(lambda: numpy_dmd(D, RANK)))
                    theirs[case]["pydmd"].append(ctx.median_ms(lambda: DMD(svd_rank=RANK).fit(D)))

        for rnd in range(rounds):
            for f in (run_ours, run_theirs) if rnd % 2 == 0 else (run_theirs, run_ours):
                f()
        med = lambda xs: float(np.median(xs))
        ours = {case: {"median_ms": med([r[case]["median_ms"] for r in ours_runs])}
                for case in ours_runs[0]}
        for case, _ in windows:
            t = theirs[case]
            mine = [r[case]["median_ms"] for r in ours_runs]
            per = "/".join(f"{a / b:.2f}" for a, b in zip(mine, t["pydmd"]))
            row = {"case": case, "ours": ours[case]["median_ms"], "numpy": med(t["numpy"]),
                   "pydmd": med(t["pydmd"]), "note": f"ours/PyDMD per round {per}"}
            if case + "_svd" in ours:
                row["note"] += f"; ours thin-SVD route {ours[case + '_svd']['median_ms']:.3f} ms"
            rows.append(row)
        # Streaming + quality on the default clip (320x240, 300 frames).
        d = os.path.join(tmp, "clip")
        export(ctx, d, 320, 240, 300)
        files, frames = load_frames(d)
        roi = os.path.join(d, "temporalROI.txt")

        def mog2_all():
            mog = cv2.createBackgroundSubtractorMOG2()
            return [mog.apply(f) for f in frames]

        t_mog = ctx.median_ms(mog2_all, warmup=1, iters=3) / len(frames)
        mdir = os.path.join(d, "mog2")
        os.makedirs(mdir)
        for f, m in zip(files, mog2_all()):
            cv2.imwrite(os.path.join(mdir, os.path.basename(f)), np.where(m == 255, 255, 0).astype(np.uint8))
        odir = os.path.join(d, "ours")
        subprocess.run([ctx.binary, "--threads", str(threads), "motion", os.path.join(d, "input"),
                        "--save-masks", odir, "-q", "--json"], check=True, capture_output=True)

        def score(mask_dir):
            out = subprocess.run([ctx.binary, "motion-eval", "--masks", mask_dir, "--gt", os.path.join(d, "groundtruth"),
                                  "--roi", roi, "--json"], check=True, capture_output=True, text=True).stdout
            return json.loads(out)["at_threshold"]["f_measure"]

        f_ours, f_mog = score(odir), score(mdir)
        t_ours = ours["dmd_stream_320x240"]["median_ms"]
        rows.append({"case": "dmd_stream_320x240", "ours": t_ours, "mog2": t_mog,
                     "note": f"fps ours {1000 / t_ours:.0f} mog2 {1000 / t_mog:.0f}; F ours {f_ours:.3f} mog2 {f_mog:.3f}"})
    return rows
