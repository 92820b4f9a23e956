"""Geometry and KITTI I/O speed: exact vectorised BEV / 3D IoU beside shapely 2's vectorised
calls (``shapely.polygons`` / ``intersection`` / ``area`` on arrays) with the same
circumcircle prefilter, run side by side on the same boxes; a per-pair shapely loop for
information; rotation conversions beside scipy's ``Rotation``; parsing of the bundled frames."""

from __future__ import annotations

import time

import numpy as np

from augkit.geometry import bev_iou, box3d_iou
from augkit.geometry.iou import bev_polygons
from augkit.kitti import list_frames, load_frame
from augkit.resources import bundled_kitti_root

ROOT = bundled_kitti_root()


def boxes(n, rng):
    return np.column_stack(
        [
            rng.uniform(-15, 15, n),
            rng.uniform(1, 2, n),
            rng.uniform(5, 60, n),
            rng.uniform(1.3, 1.8, n),
            rng.uniform(1.5, 1.9, n),
            rng.uniform(3.5, 4.8, n),
            rng.uniform(-np.pi, np.pi, n),
        ]
    )


def timeit(fn, reps=3):
    best = np.inf
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def shapely_iou(a, b, mode="bev"):
    """The same matrix with shapely 2's vectorised calls and augkit's prefilter (circumcircles)."""

    out = np.zeros((len(a), len(b)))
    ra, rb = 0.5 * np.hypot(a[:, 4], a[:, 5]), 0.5 * np.hypot(b[:, 4], b[:, 5])
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 2] - b[None, :, 2])
    i, j = np.nonzero(d <= ra[:, None] + rb[None, :])
    out[i, j] = shapely_iou_pairs(a[i], b[j], mode)
    return out


def shapely_iou_pairs(a, b, mode="bev"):
    import shapely

    pa, pb = shapely.polygons(bev_polygons(a)), shapely.polygons(bev_polygons(b))
    inter = shapely.area(shapely.intersection(pa, pb))
    aa, ab = shapely.area(pa), shapely.area(pb)
    if mode == "3d":
        dh = np.clip(np.minimum(a[:, 1], b[:, 1]) - np.maximum(a[:, 1] - a[:, 3], b[:, 1] - b[:, 3]), 0.0, None)
        inter, aa, ab = inter * dh, aa * a[:, 3], ab * b[:, 3]
    return inter / (aa + ab - inter)


def main():
    import os

    print(f"cpus: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f} (times scale with it on a shared machine)")
    rng = np.random.default_rng(0)
    a, b = boxes(200, rng), boxes(200, rng)
    b[:100] = a[:100] + rng.normal(0, 0.4, (100, 7))
    t_vec = timeit(lambda: bev_iou(a, b))
    t_3d = timeit(lambda: box3d_iou(a, b))
    m = bev_iou(a, b)
    n_pairs = int((m > 0).sum())
    table = []
    try:
        from shapely.geometry import Polygon

        t_shp = timeit(lambda: shapely_iou(a, b))
        t_shp3 = timeit(lambda: shapely_iou(a, b, "3d"))
        dev = max(np.abs(shapely_iou(a, b) - m).max(), np.abs(shapely_iou(a, b, "3d") - box3d_iou(a, b)).max())
        pa, pb = [Polygon(p) for p in bev_polygons(a)], [Polygon(p) for p in bev_polygons(b)]

        def naive():
            out = np.zeros((len(a), len(b)))
            for i in range(len(a)):
                for j in range(len(b)):
                    inter = pa[i].intersection(pb[j]).area
                    out[i, j] = inter / (pa[i].area + pb[j].area - inter)
            return out

        t_naive = timeit(naive, 1)
        print(
            f"BEV IoU 200x200 ({n_pairs} overlapping pairs): augkit {t_vec * 1e3:.1f} ms, shapely 2 vectorised "
            f"(same prefilter) {t_shp * 1e3:.1f} ms -> augkit {t_shp / t_vec:.1f}x faster; max |diff| {dev:.1e}"
        )
        print(
            f"3D IoU 200x200: augkit {t_3d * 1e3:.1f} ms, shapely 2 vectorised (same prefilter) {t_shp3 * 1e3:.1f} ms "
            f"-> augkit {t_shp3 / t_3d:.1f}x faster"
        )
        print(f"  (for information: a per-pair shapely loop without prefilter takes {t_naive * 1e3:.0f} ms)")
        table.append(
            (
                "BEV IoU, 200 × 200 boxes (bench_geometry)",
                f"{t_vec * 1e3:.1f} ms; shapely 2 vectorised, same prefilter: {t_shp * 1e3:.1f} ms "
                f"({t_shp / t_vec:.1f}×); max deviation {dev:.0e}",
            )
        )
        table.append(
            (
                "3D IoU, 200 × 200 boxes (bench_geometry)",
                f"{t_3d * 1e3:.1f} ms; shapely 2: {t_shp3 * 1e3:.1f} ms ({t_shp3 / t_3d:.1f}×)",
            )
        )
    except ImportError:
        print(f"BEV IoU 200x200: augkit {t_vec * 1e3:.1f} ms (shapely not installed: no reference)")
    # Pairs as the evaluator hands them over (after its prefilter): every pair overlaps.
    big_a = boxes(5000, rng)
    big_b = big_a + rng.normal(0, [0.3, 0.05, 0.5, 0.05, 0.05, 0.1, 0.2], (5000, 7))
    from augkit.geometry import bev_iou_pairs

    t_pairs = timeit(lambda: bev_iou_pairs(big_a, big_b))
    try:
        t_pairs_shp = timeit(lambda: shapely_iou_pairs(big_a, big_b))
        shp = f"; shapely 2 vectorised {t_pairs_shp * 1e3:.1f} ms (augkit {t_pairs_shp / t_pairs:.1f}x faster)"
    except ImportError:
        t_pairs_shp, shp = None, ""
    print(f"BEV IoU of 5000 overlapping box pairs: {t_pairs * 1e3:.1f} ms ({t_pairs / 5000 * 1e6:.2f} us/pair){shp}")
    table.append(
        (
            "BEV IoU per overlapping box pair (5000 pairs batched)",
            f"{t_pairs / 5000 * 1e6:.1f} µs"
            + (f"; shapely 2: {t_pairs_shp / 5000 * 1e6:.1f} µs" if t_pairs_shp else ""),
        )
    )

    from scipy.spatial.transform import Rotation

    from augkit.geometry import matrix_to_quat, quat_to_matrix

    R = Rotation.random(100_000, random_state=1).as_matrix()
    q = matrix_to_quat(R)
    t_m2q, t_m2q_sp = timeit(lambda: matrix_to_quat(R)), timeit(lambda: Rotation.from_matrix(R).as_quat(canonical=True))
    t_q2m, t_q2m_sp = (
        timeit(lambda: quat_to_matrix(q)),
        timeit(lambda: Rotation.from_quat(np.roll(q, -1, 1)).as_matrix()),
    )
    print(
        f"matrix_to_quat 100k: augkit {t_m2q * 1e3:.1f} ms, scipy {t_m2q_sp * 1e3:.1f} ms; "
        f"quat_to_matrix 100k: augkit {t_q2m * 1e3:.1f} ms, scipy {t_q2m_sp * 1e3:.1f} ms"
    )
    table.append(
        (
            "matrix_to_quat / quat_to_matrix, 100k rotations",
            f"{t_m2q * 1e3:.0f} / {t_q2m * 1e3:.0f} ms; scipy Rotation {t_m2q_sp * 1e3:.0f} / {t_q2m_sp * 1e3:.0f} ms",
        )
    )
    ids = list_frames(ROOT)
    t_load = timeit(lambda: [load_frame(ROOT, f) for f in ids])
    print(
        f"load_frame (image + calib + labels + velodyne, strict checks): {t_load / len(ids) * 1e3:.1f} ms/frame "
        f"over {len(ids)} frames"
    )
    table.append(("`load_frame` with all strict checks", f"{t_load / len(ids) * 1e3:.0f} ms / frame"))
    print("README rows:")
    for what, fig in table:
        print(f"| {what} | {fig} |")


if __name__ == "__main__":
    main()
