"""Depth maps from LIDAR: sparse projection and the ONE dense completion of augkit.

Both the render stage (depth of the real background under the pasted cars) and the trainer
(supervision of the depth stream on real frames) call :func:`complete_depth`, so a real and a
rendered depth map mean the same thing (``docs/pipeline_formats.md``, "Depth").

The completion is the CPU morphology recipe of Ku, Harakeh and Waslander, "In Defense of
Classical Image Processing: Fast Depth Completion on the CPU" (CRV 2018, "IP-Basic"): invert
the depths (so that a *maximum* filter lets the nearest point win), dilate with a 5 x 5
diamond, close small holes with a 5 x 5 box, fill the remaining empty pixels from a 7 x 7
dilation, then a 5 x 5 median blur (removes outliers that the dilation spread) and a 5 x 5
bilateral blur (smooths, keeps edges), and invert back. Unlike IP-Basic's "extrapolate"
variant, nothing is invented above the highest LIDAR return or far from any return: those
pixels stay 0 ("unknown"), so the sky and the image corners carry no supervision.

Pixel convention (``augkit.geometry.conventions``): pixel centres at integer coordinates, so
a point projecting to ``(u, v)`` lands in pixel ``(round(v), round(u))``.
"""

from __future__ import annotations

import numpy as np

#: 5 x 5 diamond structuring element of IP-Basic (its best-scoring dilation kernel).
DIAMOND_KERNEL_5 = np.array(
    [[0, 0, 1, 0, 0], [0, 1, 1, 1, 0], [1, 1, 1, 1, 1], [0, 1, 1, 1, 0], [0, 0, 1, 0, 0]], dtype=np.uint8
)

#: Points nearer than this (metres of depth) are dropped: behind or at the camera.
MIN_DEPTH_M = 0.1

#: Rows kept above the highest LIDAR return in complete_depth (> 13, the filters' reach).
_ROW_PAD = 24


def _check_inputs(points_rect, P2, image_size) -> tuple[np.ndarray, np.ndarray, int, int]:
    p = np.asarray(points_rect)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"points_rect must be (N, 3), got {p.shape}")
    p = p[:, :3].astype(np.float64, copy=False)
    if not np.isfinite(p).all():
        bad = int(np.argmax(~np.isfinite(p).all(1)))
        raise ValueError(f"points_rect has a non-finite value (first at row {bad}: {p[bad].tolist()})")
    P = np.asarray(P2, dtype=np.float64)
    if P.shape != (3, 4) or not np.isfinite(P).all():
        raise ValueError(f"P2 must be a finite (3, 4) matrix, got shape {P.shape}")
    try:
        W, H = (int(s) for s in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (width, height), got {image_size!r}") from None
    if W <= 0 or H <= 0:
        raise ValueError(f"image_size must be positive (width, height), got {image_size!r}")
    return p, P, W, H


def project_points_to_pixels(points_rect, P2, image_size) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels hit by points in front of the camera and inside the image.

    Parameters
    ----------
    points_rect : (N, 3) float — rectified camera-0 frame, metres.
    P2 : (3, 4) float — projection into ``image_2``.
    image_size : (width, height) — pixels.

    Returns
    -------
    rows, cols : (M,) int64 — pixel indices ``round(v)``, ``round(u)``.
    depth_m : (M,) float64 — third row of ``P2 @ [X, 1]``; ``M <= N`` points kept (those with
        depth >= :data:`MIN_DEPTH_M` whose rounded pixel lies inside the image).
    """
    p, P, W, H = _check_inputs(points_rect, P2, image_size)
    # augkit.geometry.project's arithmetic, with the division done only for the points in
    # front (about half of a scan): the same values.
    h = p @ P[:, :3].T + P[:, 3]
    hf = h[h[:, 2] >= MIN_DEPTH_M]
    z = hf[:, 2]
    cols = np.rint(hf[:, 0] / z).astype(np.int64)
    rows = np.rint(hf[:, 1] / z).astype(np.int64)
    inside = (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H)
    return rows[inside], cols[inside], z[inside]


def sparse_depth(points_rect, P2, image_size) -> np.ndarray:
    """Sparse depth image of a point cloud: the *nearest* point per pixel.

    Parameters
    ----------
    points_rect : (N, 3) float — rectified camera-0 frame, metres (e.g. ``calib.velo_to_rect``).
    P2 : (3, 4) float — projection into ``image_2``.
    image_size : (width, height) — pixels.

    Returns
    -------
    (H, W) float32 — metres (third row of ``P2 @ [X, 1]``), 0 where no point projects.
    """
    rows, cols, z = project_points_to_pixels(points_rect, P2, image_size)
    W, H = (int(s) for s in image_size)
    depth = np.full(H * W, np.inf, dtype=np.float32)
    # Minimum per pixel: np.minimum.at is unbuffered, so repeated pixels keep the nearest point.
    # In float32 from the start: rounding to float32 is monotonic, so the float32 of the
    # minimum is the minimum of the float32s (the same map as a float64 minimum then a cast).
    np.minimum.at(depth, rows * W + cols, z.astype(np.float32))
    depth[depth == np.inf] = 0.0
    return depth.reshape(H, W)


def complete_depth(points_rect, P2, image_size, *, max_depth_m: float = 100.0) -> np.ndarray:
    """Dense depth map of a frame from its LIDAR points (IP-Basic morphology, CPU).

    Parameters
    ----------
    points_rect : (N, 3) float — LIDAR points in the rectified camera-0 frame, metres.
        Points behind the camera, outside the image or farther than ``max_depth_m`` are dropped.
    P2 : (3, 4) float — projection into ``image_2`` (depth = third row of ``P2 @ [X, 1]``).
    image_size : (width, height) — pixels of ``image_2``.
    max_depth_m : float — inversion constant of the recipe: depths are turned into
        ``max_depth_m - d`` so that a maximum filter keeps the nearest surface.

    Returns
    -------
    (H, W) float32 — metres, 0 where unknown (above the highest return, far from any return).
    An empty point set gives all zeros.
    """
    import cv2

    sparse = sparse_depth(points_rect, P2, image_size)
    sparse[sparse > max_depth_m] = 0.0
    # The filters run on the rows from _ROW_PAD above the highest return down: the rows
    # above hold zeros before and after every filter (their reach is 13 rows in all), so
    # cropping them changes no value; the row band is the half of the image with LIDAR.
    rows_with = np.flatnonzero((sparse > 0).any(1))
    r0 = 0 if not len(rows_with) else max(0, int(rows_with[0]) - _ROW_PAD)
    out = np.zeros_like(sparse)
    if not len(rows_with):
        return out
    band = sparse[r0:]
    inv = np.float32(max_depth_m) - band  # float32 arithmetic, as max_depth_m - d was
    d = np.where(band > MIN_DEPTH_M, inv, band)
    d = cv2.dilate(d, DIAMOND_KERNEL_5)
    d = cv2.morphologyEx(d, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    empty = d < MIN_DEPTH_M
    dilated = cv2.dilate(d, np.ones((7, 7), np.uint8))
    np.copyto(d, dilated, where=empty)
    d = cv2.medianBlur(d, 5)
    d = cv2.bilateralFilter(d, 5, 1.5, 2.0)
    back = np.float32(max_depth_m) - d
    # The blurs mix inverted depths with the 0 of unknown pixels at the border of the filled
    # area; such mixtures are neither surface: keep only values inside the range of the data.
    ok = (d > MIN_DEPTH_M) & (back >= MIN_DEPTH_M) & (back <= max_depth_m)
    np.copyto(out[r0:], back, where=ok)
    return out
