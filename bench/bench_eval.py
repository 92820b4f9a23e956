"""KITTI evaluation speed: ``augkit.eval.evaluate`` on a val-sized split (3769 frames, about
19k cars), parsing included. Its rotated-overlap phase (every ground-truth / detection pair of a
frame: circumcircle prefilter, exact BEV IoU, 3D IoU where BEV overlaps) runs side by side with
shapely 2's vectorised calls on the same pairs with the same prefilter. The numba-based Python
port's 21-28 s is a reference figure measured elsewhere (not run here).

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
from augkit.lab.synthetic_eval import make_detections, make_ground_truth, write_dirs

N_FRAMES = 3769
REFERENCE = "numba python port: 21–28 s on 2 cores (reference measured elsewhere, not run by this script)"
REFERENCE_S = (21.0, 28.0)


def overlap_phase(g, p, cls="Car"):
    """The pairs :func:`augkit.eval.kitti_eval._evaluate_class` builds, and their overlaps two ways."""
    import shapely

    from augkit.eval import kitti_eval as ke
    from augkit.geometry.iou import bev_polygons

    G, D = ke._flatten(g), ke._flatten(p)
    gs = np.flatnonzero((G.type == cls.lower()) | (G.type == ke.NEIGHBOUR[cls].lower()))
    ds = np.flatnonzero(D.type == cls.lower())
    pi, pj = ke._frame_pairs(G.frame[gs], D.frame[ds])
    gb, db = G.boxes[gs][pi], D.boxes[ds][pj]

    def with_shapely():
        bev, iou3d = np.zeros(len(gb)), np.zeros(len(gb))
        rg, rd = 0.5 * np.hypot(gb[:, 4], gb[:, 5]), 0.5 * np.hypot(db[:, 4], db[:, 5])
        near = np.flatnonzero(np.hypot(gb[:, 0] - db[:, 0], gb[:, 2] - db[:, 2]) <= rg + rd)
        a, b = gb[near], db[near]
        pa, pb = shapely.polygons(bev_polygons(a)), shapely.polygons(bev_polygons(b))
        inter = shapely.area(shapely.intersection(pa, pb))
        aa, ab = shapely.area(pa), shapely.area(pb)
        bev[near] = inter / (aa + ab - inter)
        dh = np.clip(np.minimum(a[:, 1], b[:, 1]) - np.maximum(a[:, 1] - a[:, 3], b[:, 1] - b[:, 3]), 0.0, None)
        i3 = inter * dh
        iou3d[near] = i3 / (aa * a[:, 3] + ab * b[:, 3] - i3)
        return bev, iou3d

    def best(fn, reps=3):
        out = []
        for _ in range(reps):
            t = time.perf_counter()
            r = fn()
            out.append(time.perf_counter() - t)
        return min(out), r

    t_ak, (bev_ak, d3_ak) = best(lambda: ke._rotated_overlap_pairs(gb, db))
    t_sh, (bev_sh, d3_sh) = best(with_shapely)
    dev = max(np.abs(bev_ak - bev_sh).max(), np.abs(d3_ak - d3_sh).max())
    return len(gb), t_ak, t_sh, dev


def height_limit_effect(gt, pred, n_boxes=5):
    """R40 easy with the devkit's `height <= 40` vs the older 11-point copy's `<`, when a few
    easy cars are exactly 40.00 px high (the only boxes where the two differ)."""
    import copy

    from augkit.eval import kitti_eval as ke

    gt = copy.deepcopy(gt)
    n = 0
    for g in gt:
        h = g.bbox[:, 3] - g.bbox[:, 1]
        for i in np.flatnonzero((g.type == "Car") & (g.occluded == 0) & (g.truncated <= 0.15) & (h > 40) & (h < 41)):
            if n < n_boxes:
                g.bbox[i, 3] = g.bbox[i, 1] + 40.0
                n += 1
    le = ke.evaluate_labels(gt, pred)["Car"]["strict"]["R40"]
    saved = ke.MIN_HEIGHT
    try:
        ke.MIN_HEIGHT = tuple(m - 1e-9 for m in saved)  # `<=` just below the limit == `<` at it
        lt = ke.evaluate_labels(gt, pred)["Car"]["strict"]["R40"]
    finally:
        ke.MIN_HEIGHT = saved
    return n, {m: abs(le[m][0] - lt[m][0]) for m in ("bbox", "bev", "3d")}


def golden_agreement() -> list[str]:
    """The README's agreement with the KITTI devkit's C++ numbers: every expected number of the
    two bundled golden sets (tests/eval/golden: Car; golden_rich: Car, Pedestrian, Cyclist)."""
    import json

    from augkit.kitti import read_split

    here = Path(__file__).resolve().parents[1] / "tests" / "eval"
    lines = []
    for name, classes in (("golden", ["Car"]), ("golden_rich", ["Car", "Pedestrian", "Cyclist"])):
        d = here / name
        g, p, _ = read_eval_labels(d / "gt", d / "pred", read_split(d / "ids.txt"))
        res = evaluate_labels(g, p, classes)
        exp = json.loads((d / "expected.json").read_text())["results"]
        devs = []
        for c in classes:
            for e in exp[c].values():
                s = e["set"]
                for r in ("R11", "R40"):
                    for m, want in e[r].items():
                        devs += [abs(a - b) for a, b in zip(res[c][s][r][m], want)]
        lines.append(f"{name}: {len(devs)} numbers vs the KITTI devkit (C++), max |diff| {max(devs):.1e} AP")
    return lines


def main() -> None:
    for line in golden_agreement():
        print(line)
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
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "cli.main",
                "evaluate",
                "--gt",
                os.path.join(root, "gt"),
                "--pred",
                os.path.join(root, "pred"),
                "--json",
                os.path.join(root, "ap.json"),
            ],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parents[1],
        )
        t_cli = time.perf_counter() - t0
        if r.returncode != 0:
            raise SystemExit(r.stderr)
    total, parse, ev = min(runs)
    try:
        n_pairs, t_ak, t_sh, dev = overlap_phase(g, p)
    except ImportError:
        n_pairs = None
    print(
        f"{N_FRAMES} frames, {n_cars} cars, {n_det} detections; cpus: {os.cpu_count()}, "
        f"load average {os.getloadavg()[0]:.1f} (times scale with it on a shared machine)"
    )
    print(format_table(res))
    print(
        f"augkit evaluate: {total:.2f} s (parse {parse:.2f} s + evaluate {ev:.2f} s; best of {len(runs)}, "
        f"first run {runs[0][0]:.2f} s)"
    )
    print(f"augkit evaluate (CLI, fresh interpreter, JSON written): {t_cli:.2f} s")
    if n_pairs is not None:
        print(
            f"overlap phase ({n_pairs} same-frame Car pairs, circumcircle prefilter, BEV + 3D IoU): augkit "
            f"{t_ak * 1e3:.0f} ms, shapely 2 vectorised with the same prefilter {t_sh * 1e3:.0f} ms "
            f"-> augkit {t_sh / t_ak:.1f}x faster; max |diff| {dev:.1e}"
        )
    n40, moved = height_limit_effect(gt, pred)
    print(
        f"height limit: {n40} easy cars at exactly 40.00 px move R40 easy (strict) by "
        + ", ".join(f"{m} {v:.3f}" for m, v in moved.items())
        + " AP between `<=` (devkit R40) and `<` (old R11 copy)"
    )
    print(REFERENCE)
    lo, hi = REFERENCE_S
    worst = max(total, t_cli)  # conservative: the slower of library and CLI
    print(f"ratio to the reference (on {worst:.2f} s): {lo / worst:.1f}x - {hi / worst:.1f}x")
    print("README rows:")
    print(
        f"| `augkit evaluate`, {N_FRAMES} frames / {n_cars:,} cars / {n_det:,} detections (bench_eval) | "
        f"{total:.2f} s in-process, {t_cli:.2f} s CLI (fresh interpreter, JSON) |"
    )
    if n_pairs is not None:
        print(
            f"| its BEV + 3D overlaps, {n_pairs:,} pairs (bench_eval) | {t_ak * 1e3:.0f} ms; shapely 2 vectorised, "
            f"same prefilter: {t_sh * 1e3:.0f} ms ({t_sh / t_ak:.1f}×); max deviation {dev:.0e} |"
        )
    print("| numba Python port on the same size (reference measured elsewhere, not by `make bench`) | 21–28 s |")


if __name__ == "__main__":
    main()
