"""Rotations: yaw about +y, quaternions (w, x, y, z), egocentric <-> allocentric.

See :mod:`augkit.geometry.conventions` for the frames.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap angles (radians) to ``[-pi, pi)``."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def yaw_to_matrix(ry) -> np.ndarray:
    """Rotation about +y (KITTI ``rotation_y``).

    Parameters
    ----------
    ry : float or (N,) array — radians.

    Returns
    -------
    (3, 3) or (N, 3, 3) float64.
    """
    ry = np.asarray(ry, dtype=np.float64)
    c, s = np.cos(ry), np.sin(ry)
    # Filled in place (one allocation, no stacks: placement calls this thousands of times a
    # frame); the same values as stacking the rows.
    R = np.zeros(ry.shape + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 2] = s
    R[..., 1, 1] = 1.0
    R[..., 2, 0] = -s
    R[..., 2, 2] = c
    return R


def matrix_to_yaw(R: np.ndarray) -> np.ndarray:
    """Yaw about +y of rotation(s) ``R`` (the y-rotation part), in ``[-pi, pi]``."""
    R = np.asarray(R, dtype=np.float64)
    return np.arctan2(R[..., 0, 2], R[..., 0, 0])


def _normalise_q(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternions must have shape (..., 4), got {q.shape}")
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    return R


def matrix_to_quat(R) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w, x, y, z), ``w >= 0``.

    Shepperd's method: picks the largest of the four squared components for stability.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {R.shape}")
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], 1)
    k = np.argmax(cand, 1)
    q = np.empty((len(m), 4))
    for case in range(4):
        s = k == case
        if not s.any():
            continue
        a = m[s]
        if case == 0:
            t = np.sqrt(1.0 + tr[s]) * 2
            q[s] = np.stack(
                [0.25 * t, (a[:, 2, 1] - a[:, 1, 2]) / t, (a[:, 0, 2] - a[:, 2, 0]) / t, (a[:, 1, 0] - a[:, 0, 1]) / t],
                1,
            )
        elif case == 1:
            t = np.sqrt(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2]) * 2
            q[s] = np.stack(
                [(a[:, 2, 1] - a[:, 1, 2]) / t, 0.25 * t, (a[:, 0, 1] + a[:, 1, 0]) / t, (a[:, 0, 2] + a[:, 2, 0]) / t],
                1,
            )
        elif case == 2:
            t = np.sqrt(1.0 + a[:, 1, 1] - a[:, 0, 0] - a[:, 2, 2]) * 2
            q[s] = np.stack(
                [(a[:, 0, 2] - a[:, 2, 0]) / t, (a[:, 0, 1] + a[:, 1, 0]) / t, 0.25 * t, (a[:, 1, 2] + a[:, 2, 1]) / t],
                1,
            )
        else:
            t = np.sqrt(1.0 + a[:, 2, 2] - a[:, 0, 0] - a[:, 1, 1]) * 2
            q[s] = np.stack(
                [(a[:, 1, 0] - a[:, 0, 1]) / t, (a[:, 0, 2] + a[:, 2, 0]) / t, (a[:, 1, 2] + a[:, 2, 1]) / t, 0.25 * t],
                1,
            )
    return _normalise_q(q).reshape(R.shape[:-2] + (4,))


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` of (..., 4) quaternions (rotate by b, then a)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_conjugate(q) -> np.ndarray:
    """Conjugate (= inverse for unit quaternions) of (..., 4) quaternions."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_rotate(q, v) -> np.ndarray:
    """``q v q^-1`` for (..., 4) quaternions and (..., 3) vectors (broadcasting)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    vq = np.concatenate([np.zeros(v.shape[:-1] + (1,)), v], -1)
    return quat_multiply(quat_multiply(q, vq), quat_conjugate(q))[..., 1:]


def yaw_to_quat(ry) -> np.ndarray:
    """Rotation about +y by ``ry`` as (..., 4) quaternions (w, x, y, z)."""
    ry = np.asarray(ry, dtype=np.float64)
    q = np.stack([np.cos(ry / 2), np.zeros_like(ry), np.sin(ry / 2), np.zeros_like(ry)], -1)
    return _normalise_q(q)


def ray_yaw(x, z) -> np.ndarray:
    """Yaw of the viewing ray to a point: ``atan2(x, z)``."""
    return np.arctan2(np.asarray(x, dtype=np.float64), np.asarray(z, dtype=np.float64))


def yaw_ego_to_allo(ry, x, z) -> np.ndarray:
    """KITTI ``alpha`` from ``rotation_y`` and the object position: ``ry - atan2(x, z)``, wrapped."""
    return wrap_angle(np.asarray(ry, dtype=np.float64) - ray_yaw(x, z))


def yaw_allo_to_ego(alpha, x, z) -> np.ndarray:
    """``rotation_y`` from ``alpha`` and the object position: ``alpha + atan2(x, z)``, wrapped."""
    return wrap_angle(np.asarray(alpha, dtype=np.float64) + ray_yaw(x, z))


def ray_rotation(t) -> np.ndarray:
    """Smallest rotation taking the optical axis (0, 0, 1) onto the ray ``t / |t|``.

    Parameters
    ----------
    t : (..., 3) — object centres in the camera frame (``|t| > 0``).

    Returns
    -------
    (..., 3, 3) float64.
    """
    t = np.asarray(t, dtype=np.float64)
    n = np.linalg.norm(t, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("ray_rotation: translation of zero length has no ray")
    d = t / n
    # Axis-angle from z to d; cross((0,0,1), d) = (-d_y, d_x, 0).
    axis = np.stack([-d[..., 1], d[..., 0], np.zeros_like(d[..., 0])], -1)
    s = np.linalg.norm(axis, axis=-1)
    c = d[..., 2]
    angle = np.arctan2(s, c)
    safe = np.where(s > 0, s, 1.0)[..., None]
    axis = np.where((s > 0)[..., None], axis / safe, np.array([1.0, 0.0, 0.0]))
    half = angle[..., None] / 2
    q = np.concatenate([np.cos(half), np.sin(half) * axis], -1)
    return quat_to_matrix(q)


def ego_to_allo(R_ego, t) -> np.ndarray:
    """Allocentric rotation ``R_allo = R_ray(t)^T @ R_ego`` (full 6-DoF form)."""
    R_ray = ray_rotation(t)
    return np.swapaxes(R_ray, -1, -2) @ np.asarray(R_ego, dtype=np.float64)


def allo_to_ego(R_allo, t) -> np.ndarray:
    """Egocentric rotation ``R_ego = R_ray(t) @ R_allo`` (full 6-DoF form)."""
    return ray_rotation(t) @ np.asarray(R_allo, dtype=np.float64)
