r"""Per-instance LIDAR evidence of a KITTI frame: the car's points, its free space, its visibility.

For every labelled object of a frame this module gathers, from the scan alone:

* the object's **points**: scan points inside the label box (grown by
  :attr:`ExtractConfig.box_margin`), with the **ground removed** — points within
  :attr:`ExtractConfig.ground_clearance` of the box's bottom face, or of the frame's ground
  plane (:func:`augkit.geometry.planes.fit_road_plane`, a RANSAC plane fitted to the low
  points of the scan) where that plane passes within
  :attr:`ExtractConfig.plane_agreement_m` of the box bottom;
* the **rays** that pass through the box: scan points beyond the box whose ray from the
  sensor crosses it (the space before their hit is free, so the car cannot be there);
* which of the object's points the camera **sees**: a point is hidden when another scan
  point that is not the object's (and not ground) projects within
  :attr:`ExtractConfig.occlusion_radius_px` pixels and lies more than
  :attr:`ExtractConfig.occlusion_depth_m` nearer. LIDAR and camera sit ~27 cm apart, so the
  scanner sees points the camera does not; only seen points may seed an image mask.

Frames: points are kept in the rectified camera frame (``points_cam``) and in the
canonical object frame of the label (``points_obj``: x forward, y down, z left, origin at
the bottom centre, metres; ``X_cam = R_y(ry) X_obj + t``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from augkit.geometry import box_dims_lhw, box_extents, points_in_boxes, project, ray_box_slabs, yaw_to_matrix
from augkit.geometry.planes import ANNOTATE_GROUND, PlaneFitError, fit_road_plane


@dataclass(frozen=True)
class ExtractConfig:
    """How an instance's points are cut out of the scan."""

    box_margin: float = 0.1
    """Metres added to the label box on every side (labels are not exact to the centimetre)."""
    ground_clearance: float = 0.12
    """Points closer than this (m) to the ground plane or above the box bottom are ground."""
    plane_agreement_m: float = 0.25
    """The ground plane is used for a box only if the box bottom lies within this of it."""
    occlusion_radius_px: int = 3
    """Half size (px) of the window in which a nearer foreign point hides a point."""
    occlusion_depth_m: float = 0.6
    """A foreign point at least this much nearer (m) hides the point."""
    max_free_rays: int = 4000
    """At most this many through-box rays are kept per instance (evenly subsampled)."""


@dataclass(frozen=True, eq=False)
class InstanceEvidence:
    """What the scan says about one labelled object."""

    label_index: int
    """0-based line in ``label_2``."""
    box: np.ndarray
    """(7,) float64 ``x, y, z, h, w, l, ry`` as read."""
    points_cam: np.ndarray
    """(N, 3) float64 object points (ground removed), rectified camera frame, metres."""
    points_obj: np.ndarray
    """(N, 3) float64 the same points in the canonical object frame, metres."""
    visible: np.ndarray
    """(N,) bool — the camera sees the point (not hidden behind a nearer foreign point)."""
    origin_obj: np.ndarray
    """(3,) float64 the LIDAR origin in the object frame, metres."""
    through_obj: np.ndarray = field(repr=False)
    """(R, 3) float64 hits of scan points beyond the box whose ray crosses it, object frame."""


def ground_plane(points_cam: np.ndarray) -> np.ndarray | None:
    """The frame's ground plane ``(nx, ny, nz, d)`` (``n . X + d = 0``, ``n`` up, unit) or None.

    :func:`augkit.geometry.planes.fit_road_plane` with :data:`~augkit.geometry.planes.ANNOTATE_GROUND`
    over the scan points in front of the camera and below the camera's height, from a fixed
    seed (ground fitting is part of the data extraction and must be reproducible); None when
    it finds no plane.
    """
    try:
        fit = fit_road_plane(points_cam, ANNOTATE_GROUND, rng=np.random.default_rng(0))
    except PlaneFitError:
        return None
    return np.array([*fit.normal, fit.offset])


def height_above(plane: np.ndarray | None, points_cam: np.ndarray) -> np.ndarray:
    """(N,) signed height (m) of points above a plane from :func:`ground_plane` (inf when None)."""
    if plane is None:
        return np.full(len(points_cam), np.inf)
    return points_cam @ plane[:3] + plane[3]


def extract_instances(
    points_velo: np.ndarray | None, calib, labels, image_size, indices, cfg: ExtractConfig = ExtractConfig()
) -> dict[int, InstanceEvidence]:
    """Cut each selected label's evidence out of one scan.

    Parameters
    ----------
    points_velo : (P, 4) float32 scan (velodyne frame) or None (no scan: empty evidence).
    calib : :class:`augkit.kitti.Calib`.
    labels : :class:`augkit.kitti.Labels` of the frame (all lines).
    image_size : (width, height) of ``image_2``.
    indices : label lines to extract (0-based).

    Returns
    -------
    {label_index: InstanceEvidence}
    """
    boxes = labels.boxes
    out: dict[int, InstanceEvidence] = {}
    empty3 = np.zeros((0, 3))
    if points_velo is None or len(points_velo) == 0:
        for k in indices:
            out[k] = InstanceEvidence(k, boxes[k].copy(), empty3, empty3, np.zeros(0, bool), np.zeros(3), empty3)
        return out
    pts = calib.velo_to_rect(points_velo)
    origin = calib.velo_to_rect(np.zeros((1, 3)))[0]
    plane = ground_plane(pts)
    ground = height_above(plane, pts) < cfg.ground_clearance
    real = np.array([t != "DontCare" for t in labels.type])
    inside_any = (
        points_in_boxes(pts, boxes[real], margin=cfg.box_margin) if real.any() else np.zeros((0, len(pts)), bool)
    )
    owner = np.full(len(pts), -1)
    real_idx = np.flatnonzero(real)
    for j in range(len(real_idx))[::-1]:
        owner[inside_any[j]] = real_idx[j]
    uv, depth = project(pts, calib.P2)
    W, H = image_size
    in_img = (depth > 0.5) & (uv[:, 0] > -0.5) & (uv[:, 0] < W - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < H - 0.5)
    pix = np.zeros((len(pts), 2), dtype=np.int64)
    pix[in_img] = np.rint(uv[in_img]).astype(np.int64)
    for k in indices:
        b = boxes[k]
        R = yaw_to_matrix(b[6])
        mine = points_in_boxes(pts, b, margin=cfg.box_margin)
        obj = (pts[mine] - b[:3]) @ R  # R^T (X - t), row form
        keep = obj[:, 1] < -cfg.ground_clearance
        # The frame's plane is trusted only where it agrees with the label's bottom (roads are
        # not planar over 60 m; a far car on a dip would lose its points).
        if plane is not None and abs(float(height_above(plane, b[None, :3])[0])) < cfg.plane_agreement_m:
            keep &= ~ground[mine]
        pc, po = pts[mine][keep], obj[keep]
        # Visibility: the nearest foreign, non-ground point around each of the object's pixels.
        sel_idx = np.flatnonzero(mine)[keep]
        vis = np.ones(len(pc), bool)
        cand = sel_idx[in_img[sel_idx]]
        if len(cand):
            r = cfg.occlusion_radius_px
            x1, y1 = pix[cand].min(0) - r
            x2, y2 = pix[cand].max(0) + r
            foreign = (
                in_img & ~mine & ~ground & (pix[:, 0] >= x1) & (pix[:, 0] <= x2) & (pix[:, 1] >= y1) & (pix[:, 1] <= y2)
            )
            if foreign.any():
                zb = np.full((y2 - y1 + 1, x2 - x1 + 1), np.inf, np.float32)
                np.minimum.at(zb, (pix[foreign, 1] - y1, pix[foreign, 0] - x1), depth[foreign].astype(np.float32))
                zb = cv2.erode(
                    zb, np.ones((2 * r + 1, 2 * r + 1), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=np.inf
                )
                near = zb[pix[cand, 1] - y1, pix[cand, 0] - x1] < depth[cand] - cfg.occlusion_depth_m
                pos = np.searchsorted(sel_idx, cand)
                vis[pos[near]] = False
        vis[~in_img[sel_idx]] = False
        # Rays through the box that hit beyond it: free space inside the box before the hit.
        o_obj = (origin - b[:3]) @ R
        lo, hi = box_extents(box_dims_lhw(b))
        far = (~mine) & (~ground)
        # Cheap pre-filter: only points whose distance exceeds the box's nearest distance.
        p_obj = (pts[far] - b[:3]) @ R
        d = p_obj - o_obj
        rng_ = np.linalg.norm(d, axis=1)
        dirs = d / np.maximum(rng_, 1e-9)[:, None]
        t_in, t_out = ray_box_slabs(o_obj, dirs, lo, hi)
        hit = (t_in < t_out) & (t_in > 0) & (rng_ > t_in + 0.05)
        thr = p_obj[hit]
        if len(thr) > cfg.max_free_rays:
            thr = thr[np.linspace(0, len(thr) - 1, cfg.max_free_rays).astype(np.int64)]
        out[k] = InstanceEvidence(k, b.copy(), pc, po, vis, o_obj, thr)
    return out
