"""Geometry and KITTI I/O speed: exact vectorised BEV / 3D IoU vs a per-pair shapely
reference (run side by side on the same boxes), and parsing of the bundled frames."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from augkit.geometry import bev_iou, box3d_iou
from augkit.geometry.iou import bev_polygons
from augkit.kitti import list_frames, load_frame

ROOT = Path(__file__).resolve().parents[1] / "data" / "kitti"


def boxes(n, rng):
    return np.column_stack([rng.uniform(-15, 15, n), rng.uniform(1, 2, n), rng.uniform(5, 60, n), rng.uniform(1.3, 1.8, n),
                            rng.uniform(1.5, 1.9, n), rng.uniform(3.5, 4.8, n), rng.uniform(-np.pi, np.pi, n)])


def timeit(fn, reps=3):
    best = np.inf
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main():
    rng = np.random.default_rng(0)
    a, b = boxes(200, rng), boxes(200, rng)
    b[:100] = a[:100] + rng.normal(0, 0.4, (100, 7))
    t_vec = timeit(lambda: bev_iou(a, b))
    t_3d = timeit(lambda: box3d_iou(a, b))
    m = bev_iou(a, b)
    n_pairs = int((m > 0).sum())
    try:
        from shapely.geometry import Polygon

        pa, pb = [Polygon(p) for p in bev_polygons(a)], [Polygon(p) for p in bev_polygons(b)]

        def naive():
            out = np.zeros((len(a), len(b)))
            for i in range(len(a)):
                for j in range(len(b)):
                    inter = pa[i].intersection(pb[j]).area
                    out[i, j] = inter / (pa[i].area + pb[j].area - inter)
            return out

        t_naive = timeit(naive, 1)
        ref = naive()
        print(f"BEV IoU 200x200 (with {n_pairs} overlapping pairs): augkit {t_vec * 1e3:.1f} ms, "
              f"shapely per pair {t_naive * 1e3:.0f} ms -> {t_naive / t_vec:.0f}x faster; max |diff| {np.abs(ref - m).max():.1e}")
    except ImportError:
        print(f"BEV IoU 200x200: augkit {t_vec * 1e3:.1f} ms (shapely not installed: no reference)")
    print(f"3D IoU 200x200: augkit {t_3d * 1e3:.1f} ms")
    big_a, big_b = boxes(5000, rng), boxes(5000, rng)
    from augkit.geometry import bev_iou_pairs

    t_pairs = timeit(lambda: bev_iou_pairs(big_a, big_b))
    print(f"BEV IoU of 5000 box pairs: {t_pairs * 1e3:.1f} ms ({t_pairs / 5000 * 1e6:.2f} us/pair)")
    ids = list_frames(ROOT)
    t_load = timeit(lambda: [load_frame(ROOT, f) for f in ids])
    print(f"load_frame (image + calib + labels + velodyne, strict checks): {t_load / len(ids) * 1e3:.1f} ms/frame over {len(ids)} frames")


if __name__ == "__main__":
    main()
