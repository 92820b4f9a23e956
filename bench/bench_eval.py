"""KITTI evaluation speed: ``augkit.eval.evaluate`` on a val-sized split (3769 frames, about
19k cars), parsing included, beside the figure of the numba-based Python port.

The split is synthetic and deterministic (seed 0): KITTI-like ground truth (Car, Van,
Pedestrian, DontCare; all difficulties populated) and noisy monocular-style detections with
misses, duplicates and false positives, written as KITTI text files to a temporary directory.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from augkit.eval import evaluate_labels, format_table, read_eval_labels
from augkit.eval.synthetic import make_detections, make_ground_truth, write_dirs

N_FRAMES = 3769
REFERENCE = "numba python port: 21–28 s on 2 cores (reference figure from the brief)"
REFERENCE_S = (21.0, 28.0)


def main() -> None:
    rng = np.random.default_rng(0)
    gt = make_ground_truth(N_FRAMES, rng)
    pred = make_detections(gt, rng)
    n_cars = sum(int((g.type == "Car").sum()) for g in gt)
    n_det = sum(len(p) for p in pred)
    with tempfile.TemporaryDirectory() as root:
        write_dirs(root, gt, pred)
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            g, p, _ = read_eval_labels(os.path.join(root, "gt"), os.path.join(root, "pred"))
            t1 = time.perf_counter()
            res = evaluate_labels(g, p, ["Car"])
            t2 = time.perf_counter()
            runs.append((t2 - t0, t1 - t0, t2 - t1))
        # The command a user runs: interpreter start, imports, parsing, evaluation, JSON.
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "cli.main", "evaluate", "--gt", os.path.join(root, "gt"),
                            "--pred", os.path.join(root, "pred"), "--json", os.path.join(root, "ap.json")],
                           capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1])
        t_cli = time.perf_counter() - t0
        if r.returncode != 0:
            raise SystemExit(r.stderr)
    total, parse, ev = min(runs)
    print(f"{N_FRAMES} frames, {n_cars} cars, {n_det} detections; cpus: {os.cpu_count()}")
    print(format_table(res))
    print(f"augkit evaluate: {total:.2f} s (parse {parse:.2f} s + evaluate {ev:.2f} s; best of {len(runs)}, "
          f"first run {runs[0][0]:.2f} s)")
    print(f"augkit evaluate (CLI, fresh interpreter, JSON written): {t_cli:.2f} s")
    print(REFERENCE)
    lo, hi = REFERENCE_S
    worst = max(total, t_cli)  # conservative: the slower of library and CLI
    print(f"ratio (on {worst:.2f} s): {lo / worst:.1f}x - {hi / worst:.1f}x faster "
          f"(goal: under a third of the reference, i.e. < {lo / 3:.1f} s)")


if __name__ == "__main__":
    main()
