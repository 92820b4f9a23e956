"""Speed of augkit.depth.complete_depth (IP-Basic on the CPU) on the bundled frames.

Prints ms per frame for the sparse projection alone and the full completion, and the
held-out agreement (10 % of the returns withheld) so speed and quality are read together.
"""

from __future__ import annotations

import time

import numpy as np


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    from augkit.depth import complete_depth, project_points_to_pixels, sparse_depth
    from augkit.kitti import list_frames, load_frame
    from augkit.resources import bundled_kitti_root

    root = bundled_kitti_root()
    rows = []
    for fid in list_frames(root):
        f = load_frame(root, fid)
        pts = f.calib.velo_to_rect(f.points_velo)
        held = np.random.default_rng(0).random(len(pts)) < 0.1
        ts, tc = [], []
        for _ in range(5):
            t = time.perf_counter()
            sparse_depth(pts[~held], f.calib.P2, f.image_size)
            ts.append(time.perf_counter() - t)
            t = time.perf_counter()
            d = complete_depth(pts[~held], f.calib.P2, f.image_size)
            tc.append(time.perf_counter() - t)
        r, c, z = project_points_to_pixels(pts[held], f.calib.P2, f.image_size)
        known = d[r, c] > 0
        rel = np.abs(d[r, c][known] - z[known]) / z[known]
        rows.append((fid, len(pts), min(ts) * 1e3, min(tc) * 1e3, known.mean(), np.median(rel), (d > 0).mean()))
    print("frame    points  sparse_ms  complete_ms  heldout_known  heldout_med_rel  coverage")
    for r in rows:
        print(f"{r[0]}  {r[1]:7d}  {r[2]:9.1f}  {r[3]:11.1f}  {r[4]:13.3f}  {r[5]:15.4f}  {r[6]:8.3f}")
    print(f"complete_depth: {np.mean([r[3] for r in rows]):.1f} ms/frame (1 OpenCV thread, best of 5)")


if __name__ == "__main__":
    main()
