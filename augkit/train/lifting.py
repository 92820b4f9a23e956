"""ROI-10D lifting in torch (differentiable twins of :mod:`augkit.geometry`'s numpy functions).

The paper's lifting (eq. 1) builds the 8 corners of a box from an *allocentric* quaternion,
the projected 3D centre, its depth and the metric extents:

    B_i = q_ego (+-w/2, +-h/2, +-l/2) q_ego^-1 + K^-1 (u z, v z, z) - t,
    q_ego = q_ray(c) * q_allo,

where ``P = K [I | t]`` and ``q_ray(c)`` is the smallest rotation taking the optical axis onto
the ray through the box centre ``c`` in the frame ``P`` projects from (``augkit.geometry``'s
``allo_to_ego`` in quaternion form). The object frame is the paper's: x width, y height
(down), z length, origin at the box centre; ``q = quat(R_y(ry + pi/2))`` for a KITTI box.
Corner order: :mod:`augkit.geometry.conventions`. ``tests/train/test_lifting.py`` checks
every function against its numpy twin.
"""

from __future__ import annotations

import numpy as np
import torch

from augkit.geometry import (
    box_center,
    box_to_corners,
    box_to_lift_params,
    ego_to_allo,
    matrix_to_quat,
    quat_to_matrix,
)
from augkit.geometry.conventions import CORNER_SIGNS

# Same table as augkit.geometry.boxes: paper_x = -kitti_z, paper_y = kitti_y + h/2, paper_z = kitti_x.
_LIFT_SIGNS = np.stack([-CORNER_SIGNS[:, 2], 2 * CORNER_SIGNS[:, 1] + 1, CORNER_SIGNS[:, 0]], 1).astype(np.float64)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a * b`` of (..., 4) quaternions (w, x, y, z): rotate by b, then a."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``q v q^-1`` for unit (..., 4) quaternions and (..., 3) vectors (broadcasting)."""
    w, u = q[..., :1], q[..., 1:]
    u, v = torch.broadcast_tensors(u, v)
    w = w.expand(u.shape[:-1] + (1,))
    uv = torch.cross(u, v, dim=-1)
    return v + 2 * (w * uv + torch.cross(u, uv, dim=-1))


def ray_quat(centre: torch.Tensor) -> torch.Tensor:
    """(..., 4) smallest rotation taking (0, 0, 1) onto ``centre / |centre|`` (centre (..., 3)).

    Half-angle form ``q ~ (1 + d_z, -d_y, d_x, 0)``, well defined for every ray in front of
    the camera (``d_z > -1``).
    """
    d = centre / centre.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    q = torch.stack([1 + d[..., 2], -d[..., 1], d[..., 0], torch.zeros_like(d[..., 0])], -1)
    return q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def allo_to_ego(q_allo: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """Egocentric (..., 4) quaternion ``q_ray(centre) * q_allo`` (``augkit.geometry.allo_to_ego``)."""
    return quat_multiply(ray_quat(centre), q_allo)


def split_P(P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., 3, 4) ``P = K [I | t]`` -> ``K^-1`` (..., 3, 3) and ``t`` (..., 3)."""
    K_inv = torch.linalg.inv(P[..., :3])
    return K_inv, (K_inv @ P[..., 3:]).squeeze(-1)


def lift_centre(uv: torch.Tensor, depth: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
    """(..., 3) box centre ``K^-1 (u z, v z, z) - t`` from uv (..., 2) px, depth (...,) m, P (..., 3, 4)."""
    K_inv, t = split_P(P)
    ray = torch.cat([uv * depth[..., None], depth[..., None]], -1)
    return (K_inv @ ray[..., None]).squeeze(-1) - t


def lift_box_corners(
    q_ego: torch.Tensor, uv: torch.Tensor, depth: torch.Tensor, dims_whl: torch.Tensor, P: torch.Tensor
) -> torch.Tensor:
    """Eq. 1 with an egocentric rotation; twin of :func:`augkit.geometry.lift_box_corners`.

    Parameters
    ----------
    q_ego : (..., 4) unit quaternion of the paper's object frame in the camera frame.
    uv : (..., 2) projected 3D centre, pixels. depth : (...,) metres (third row of ``P X``).
    dims_whl : (..., 3) metres. P : (..., 3, 4) projection (e.g. KITTI ``P2``).

    Returns
    -------
    (..., 8, 3) corners in the frame ``P`` projects from, documented order.
    """
    centre = lift_centre(uv, depth, P)
    signs = torch.as_tensor(_LIFT_SIGNS, dtype=dims_whl.dtype, device=dims_whl.device)
    offsets = signs * dims_whl[..., None, :] / 2
    return quat_rotate(q_ego[..., None, :], offsets) + centre[..., None, :]


def lift_allocentric(
    q_allo: torch.Tensor, uv: torch.Tensor, depth: torch.Tensor, dims_whl: torch.Tensor, P: torch.Tensor
) -> torch.Tensor:
    """ROI-10D lifting from an allocentric quaternion: turned egocentric with the inferred centre.

    Same shapes as :func:`lift_box_corners`; ``q_allo`` need not be normalised (it is here).
    """
    q = q_allo / q_allo.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    centre = lift_centre(uv, depth, P)
    return lift_box_corners(allo_to_ego(q, centre), uv, depth, dims_whl, P)


def lifting_loss(corners: torch.Tensor, corners_gt: torch.Tensor) -> torch.Tensor:
    """Eq. 2: mean over the 8 corners of the Euclidean distance, (..., 8, 3) x2 -> (...,) metres."""
    return (corners - corners_gt).norm(dim=-1).mean(-1)


def shape_loss(s: torch.Tensor, s_gt: torch.Tensor) -> torch.Tensor:
    """Eq. 4: angle on the hypersphere ``arccos(2 <s, s*>^2 - 1)`` for (..., d) latents -> (...,).

    ``s`` is normalised here; the argument is clamped inside ``(-1, 1)`` so the gradient stays
    finite at the optimum.
    """
    s = s / s.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    g = s_gt / s_gt.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    c = 2 * (s * g).sum(-1) ** 2 - 1
    return torch.arccos(c.clamp(-1 + 1e-6, 1 - 1e-6))


def quat_distance(q: torch.Tensor, q_gt: torch.Tensor) -> torch.Tensor:
    """Sign-invariant L1 distance ``min(|q - q*|_1, |q + q*|_1)`` of (..., 4) quaternions (q normalised)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    return torch.minimum((q - q_gt).abs().sum(-1), (q + q_gt).abs().sum(-1))


def box_to_allo_targets(boxes: np.ndarray, P2: np.ndarray) -> dict[str, np.ndarray]:
    """Lifting targets of KITTI boxes (numpy, via :mod:`augkit.geometry`).

    Parameters
    ----------
    boxes : (N, 7) ``x, y, z, h, w, l, ry`` (camera frame, bottom centre). P2 : (3, 4).

    Returns
    -------
    dict with ``q_allo`` (N, 4) w >= 0, ``uv`` (N, 2) px, ``depth`` (N,) m, ``dims_whl`` (N, 3),
    ``corners`` (N, 8, 3) (exactly :func:`augkit.geometry.box_to_corners`), all float64.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    q_ego, uv, depth, whl = box_to_lift_params(boxes, P2)
    q_allo = matrix_to_quat(ego_to_allo(quat_to_matrix(q_ego), box_center(boxes)))
    return {"q_allo": q_allo, "uv": uv, "depth": depth, "dims_whl": whl, "corners": box_to_corners(boxes)}


def corners_to_kitti_box(corners: np.ndarray) -> np.ndarray:
    """(N, 8, 3) lifted corners -> (N, 7) KITTI boxes, yaw from the heading in the x-z plane.

    A lifted box may carry pitch and roll (the heads regress full 6-D rotations); KITTI boxes
    keep the y-rotation part: heading = mean of the front face minus mean of the rear face,
    ``ry = atan2(-heading_z, heading_x)``; bottom centre = mean of corners 0-3; ``h`` = mean
    edge 0-4 etc.
    """
    c = np.asarray(corners, dtype=np.float64)
    front = c[:, [0, 1, 4, 5]].mean(1)
    rear = c[:, [2, 3, 6, 7]].mean(1)
    head = front - rear
    ry = np.arctan2(-head[:, 2], head[:, 0])
    l = np.linalg.norm(head, axis=1)
    w = np.linalg.norm(c[:, [0, 3, 4, 7]].mean(1) - c[:, [1, 2, 5, 6]].mean(1), axis=1)
    h = np.linalg.norm(c[:, :4].mean(1) - c[:, 4:].mean(1), axis=1)
    centre = c.mean(1)
    bottom = centre + np.array([0.0, 1.0, 0.0]) * (h / 2)[:, None]
    return np.concatenate([bottom, h[:, None], w[:, None], l[:, None], ry[:, None]], 1)
