"""Camera geometry: velodyne -> rectified camera, projection with ``P2``, back-projection,
and the projected 2D box of a 3D box with truncation at the image border.
"""

from __future__ import annotations

import numpy as np

from augkit.geometry.conventions import BOX_EDGES


def _points(p, name="points") -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got {p.shape}")
    return p


def split_P(P) -> tuple[np.ndarray, np.ndarray]:
    """``K`` (3, 3) and ``t`` (3,) of a rectified projection ``P = K [I | t]``: ``K = P[:, :3]``
    (a view of the float64 ``P``), ``t = K^-1 P[:, 3]``; the camera's centre is ``-t``."""
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4):
        raise ValueError(f"P must be a (3, 4) projection K [I | t], got shape {P.shape}")
    K = P[:, :3]
    return K, np.linalg.solve(K, P[:, 3])


def velo_to_rect(points_velo, Tr_velo_to_cam, R0_rect) -> np.ndarray:
    """(N, 3) velodyne points -> (N, 3) rectified camera-0 frame: ``R0 (Tr [X, 1])``."""
    p = np.asarray(points_velo)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_velo must be (N, 3), got {p.shape}")
    # Column-major float64 copy: the same BLAS products, bit for bit, faster for a full
    # scan (the float32 -> float64 cast happens in the copy).
    p = np.array(p, dtype=np.float64, order="F")
    Tr = np.asarray(Tr_velo_to_cam, dtype=np.float64).reshape(3, 4)
    R0 = np.asarray(R0_rect, dtype=np.float64).reshape(3, 3)
    q = p @ Tr[:, :3].T
    q += Tr[:, 3]
    return q @ R0.T


def rect_to_velo(points_rect, Tr_velo_to_cam, R0_rect) -> np.ndarray:
    """Inverse of :func:`velo_to_rect`."""
    p = _points(points_rect, "points_rect")
    Tr = np.asarray(Tr_velo_to_cam, dtype=np.float64).reshape(3, 4)
    R0 = np.asarray(R0_rect, dtype=np.float64).reshape(3, 3)
    ref = p @ np.linalg.inv(R0).T
    return (ref - Tr[:, 3]) @ np.linalg.inv(Tr[:, :3]).T


def project(points_rect, P) -> tuple[np.ndarray, np.ndarray]:
    """Project points with a 3 x 4 matrix.

    Parameters
    ----------
    points_rect : (N, 3) — rectified camera frame, metres.
    P : (3, 4) — e.g. KITTI ``P2``.

    Returns
    -------
    uv : (N, 2) float64 pixels (centre of pixel (0, 0) at (0, 0)); meaningless where depth <= 0.
    depth : (N,) float64 — third row of ``P [X, 1]``, metres.
    """
    p = _points(points_rect, "points_rect")
    P = np.asarray(P, dtype=np.float64).reshape(3, 4)
    h = p @ P[:, :3].T + P[:, 3]
    depth = h[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[:, :2] / depth[:, None]
    return uv, depth


def backproject(uv, depth, P) -> np.ndarray:
    """Inverse of :func:`project`: pixels and depths -> (N, 3) points in the frame ``P`` maps from."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(depth, dtype=np.float64).reshape(-1)
    P = np.asarray(P, dtype=np.float64).reshape(3, 4)
    h = np.concatenate([uv * d[:, None], d[:, None]], 1) - P[:, 3]
    return np.linalg.solve(P[:, :3], h.T).T


def corners_to_box2d(corners, P, image_size=None, *, near: float = 0.1):
    """Projected 2D box of a 3D box, exact for the visible part in front of the camera.

    Each of the 12 edges is clipped to ``depth >= near`` before projection, so boxes that
    reach behind the camera are handled; then the box is clipped to the image.

    Parameters
    ----------
    corners : (8, 3) or (N, 8, 3) — rectified camera frame.
    P : (3, 4).
    image_size : (width, height) or None — clip to ``[0, W-1] x [0, H-1]`` (KITTI's convention).
    near : metres.

    Returns
    -------
    box2d : (4,) or (N, 4) float64 ``(x1, y1, x2, y2)``; NaN where nothing is in front of the camera
        or the box lies outside the image.
    truncation : (,) or (N,) float64 — ``1 - clipped area / unclipped area`` of the 2D box (0 when
        it is fully inside the image, 1 when outside; an estimate of KITTI's ``truncated``).
    """
    c = np.asarray(corners, dtype=np.float64)
    single = c.ndim == 2
    c = c.reshape(-1, 8, 3)
    P = np.asarray(P, dtype=np.float64).reshape(3, 4)
    n = len(c)
    flat = c.reshape(-1, 3)
    if not (flat @ P[2, :3] + P[2, 3] < near).any():
        # Every corner in front (every placement try): no edge is clipped and the box is the
        # corners' projections' extent; the same values as the general path (its 24 edge
        # endpoints are these corners, projected row by row alike).
        uv, _ = project(flat, P)
        uv = uv.reshape(n, 8, 2)
        box = np.concatenate([uv.min(1), uv.max(1)], 1)
        none = np.zeros(n, bool)
    else:
        a = c[:, BOX_EDGES[:, 0]]  # (N, 12, 3)
        b = c[:, BOX_EDGES[:, 1]]
        da = a @ P[2, :3] + P[2, 3]
        db = b @ P[2, :3] + P[2, 3]
        behind_a, behind_b = da < near, db < near
        # Move the endpoint behind the near plane onto it; drop edges fully behind.
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.clip((near - da) / (db - da), 0.0, 1.0)
        a2 = np.where(behind_a[..., None], a + s[..., None] * (b - a), a)
        b2 = np.where(behind_b[..., None], a + s[..., None] * (b - a), b)
        keep = ~(behind_a & behind_b)
        pts = np.concatenate([a2, b2], 1).reshape(-1, 3)
        uv, _ = project(pts, P)
        uv = uv.reshape(n, 24, 2)
        k2 = np.concatenate([keep, keep], 1)
        # Kept endpoints lie at depth >= near, so their projections are finite.
        lo = np.where(k2[..., None], uv, np.inf).min(1)
        hi = np.where(k2[..., None], uv, -np.inf).max(1)
        box = np.concatenate([lo, hi], 1)
        none = ~keep.any(1)
    box[none] = np.nan
    trunc = np.zeros(n)
    trunc[none] = 1.0
    if image_size is not None:
        W, H = image_size
        clipped = box.copy()
        clipped[:, [0, 2]] = np.clip(box[:, [0, 2]], 0, W - 1)
        clipped[:, [1, 3]] = np.clip(box[:, [1, 3]], 0, H - 1)
        area = (box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1])
        carea = (clipped[:, 2] - clipped[:, 0]) * (clipped[:, 3] - clipped[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(area > 0, 1.0 - carea / area, 1.0)
        outside = (carea <= 0) | none
        clipped[outside] = np.nan
        trunc = np.where(outside, 1.0, t)
        box = clipped
    return (box[0], trunc[0]) if single else (box, trunc)
