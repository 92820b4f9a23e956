"""Where a synthetic car goes: a ray from the camera, the road, the source viewpoint kept.

Section 3.4 / implementation details of ROI-10D: "we augmented each input sample with up to 3
different cars by shooting rays in random directions and sampling a 3D translation along the
ray. Additionally, we employed the original allocentric rotation to avoid textural artifacts,
however, perturbed the rotations up to 10 degrees".

One try (:func:`sample_placement`):

1. A ray from camera 2 in a random direction: a column ``u`` drawn uniformly over the image
   (the ray's azimuth) and a depth ``z`` drawn uniformly in ``depth_range`` — no nearer than
   the mesh's source depth / ``max_magnification``, since its texture is the source image's
   pixels and would look blurred when magnified more (an addition to the paper); the ray through
   column ``u`` that meets the road plane at depth ``z`` gives the car's bottom centre
   ``(x, y_road(x, z), z)`` (the translation along the ray is where it meets the road).
2. Rotation: the mesh's allocentric yaw ``alpha`` (its viewpoint when it was textured) plus a
   perturbation drawn uniformly in ``[-max_perturb_deg, max_perturb_deg]``; the egocentric
   ``rotation_y = alpha' + atan2(x, z)`` follows from the new ray (KITTI's yaw form, so the
   label box and the rendered car are the same rigid pose; the car stands upright, as KITTI
   labels do).
3. The label box is the mesh's **tight** box (its bounds in the object frame, which can be
   smaller than the source label box the mesh was fitted in; its width that of the body
   without side mirrors, KITTI's convention), so the label describes the rendered car. The
   pose is rounded to what a KITTI label stores (``%.2f``: cm and 0.01 rad, dimensions to
   cm) **before** rendering, and the mesh is scaled by ``rounded / true``
   dimensions (< 0.3 %) so that the written label describes the rendered pixels exactly.

Rejection tests (:func:`check_placement`, cheap, before rendering, cheapest first; the exact
visibility tests run after rendering in :mod:`augkit.augment`): depth range, texture
magnified more than ``max_magnification`` (a mesh whose nearest depth lies beyond the range
fits nowhere), outside the image / truncated, projected box too small, overlap in bird's-eye
view with labelled boxes or cars placed before, nearer scene depth over the projected box
(``avoid``: also any overlap with a labelled object's or another new car's 2D box), and last,
for the survivors only, scene LIDAR points inside the box (on the points :func:`sort_points`
kept once per frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from augkit.geometry import (
    bev_iou,
    box_to_corners,
    corners_to_box2d,
    iou_2d,
    points_in_boxes,
    project,
    wrap_angle,
    yaw_allo_to_ego,
    yaw_ego_to_allo,
    yaw_to_matrix,
)
from augkit.placement.ground import GroundPlane
from augkit.placement.support import SupportConfig, footprint_points


@dataclass(frozen=True)
class PlacementConfig:
    """Sampling ranges and rejection thresholds of synthetic cars."""

    depth_range: tuple[float, float] = (5.0, 45.0)
    """Depth range of the car's bottom centre, m (``z`` in the rectified frame)."""
    max_magnification: float | None = 2.0
    """A car is placed no nearer than its source depth / this: its texture is the source
    image's pixels, so a car seen at 40 m and put at 10 m is drawn with each texel 4 px wide
    (blurred, Bayer noise magnified). None: anywhere in ``depth_range`` (the paper)."""
    max_perturb_deg: float = 10.0
    """Largest perturbation of the source allocentric yaw, degrees (the paper: 10)."""
    max_truncation: float = 0.3
    """Largest truncation (part of the projected 3D box outside the image)."""
    min_height_px: float = 25.0
    """Smallest height of the projected 2D box, px (KITTI's "hard" minimum is 25)."""
    bev_margin_m: float = 0.3
    """Boxes (labelled and new) are grown by this on every side in the BEV overlap test, m."""
    max_points_inside: int = 5
    """Scene LIDAR points allowed inside the car's box (lifted ``ground_clearance_m`` off the road)."""
    ground_clearance_m: float = 0.25
    """Points this close above the road are road, not an obstacle, m."""
    occlusion: Literal["allow", "avoid"] = "allow"
    """``allow``: occlusion is rendered exactly; ``avoid``: the paper's occlusion-free placement."""
    max_cover_labelled: float = 0.7
    """``allow``: reject a car whose projected box covers more than this of a nearer-or-farther
    labelled object's 2D box while being in front of it (it would hide it almost entirely)."""
    max_scene_occluded: float = 0.6
    """``allow``: reject when more than this of the projected box has nearer scene depth
    (standing above the road) — the car would be mostly hidden (exact test after rendering)."""
    min_visible_px: int = 300
    """Exact test after rendering: fewest visible pixels of a new car."""
    avoid_max_occluded: float = 0.02
    """Exact test after rendering (``avoid``): largest occluded fraction of a new car."""
    max_tries: int = 200
    """Tries per frame before giving up on the remaining cars. Tries are cheap (most end at the
    first tests), and in a walled street most random rays meet a nearer surface: on the
    bundled frames 60 tries gave 8-12 cars in 5 frames over seeds 0-3, 200 gave 12-14."""
    heading_prior: str = "labels"
    """Heading prior (:mod:`augkit.placement.heading`): ``labels`` (the frame's vehicles, the
    dataset's where it has none), ``dataset`` or ``none`` (the paper's uniform rays)."""
    heading_spread_deg: float = 5.0
    """Half-width of the uniform spread around a prior heading, degrees."""
    placement_prior: str = "uniform"
    """Where along the ray (:mod:`augkit.placement.prior`): ``uniform`` (the paper's depth)
    or ``labels`` (the labelled vehicles' bird's-eye density over ROOT)."""
    support: SupportConfig = SupportConfig()
    """The scan's support of the footprint (:mod:`augkit.placement.support`)."""
    min_on_road: float = 0.9
    """``--road-masks``: the smallest share of the footprint's projection on the road mask."""

    def __post_init__(self):
        lo, hi = self.depth_range
        if not 0 < lo < hi:
            raise ValueError(f"depth_range must be 0 < near < far, got {self.depth_range}")
        if self.max_magnification is not None and not self.max_magnification > 0:
            raise ValueError(f"max_magnification must be > 0 or None, got {self.max_magnification}")
        if not 0 <= self.max_perturb_deg <= 180:
            raise ValueError(f"max_perturb_deg must lie in [0, 180], got {self.max_perturb_deg}")
        if self.occlusion not in ("allow", "avoid"):
            raise ValueError(f"occlusion must be 'allow' or 'avoid', got {self.occlusion!r}")
        if self.max_tries < 1:
            raise ValueError(f"max_tries must be >= 1, got {self.max_tries}")
        if self.heading_prior not in ("labels", "dataset", "none"):
            raise ValueError(f"heading_prior must be 'labels', 'dataset' or 'none', got {self.heading_prior!r}")
        if not 0 <= self.heading_spread_deg <= 90:
            raise ValueError(f"heading_spread_deg must lie in [0, 90], got {self.heading_spread_deg}")
        if self.placement_prior not in ("uniform", "labels"):
            raise ValueError(f"placement_prior must be 'uniform' or 'labels', got {self.placement_prior!r}")
        if not 0 <= self.min_on_road <= 1:
            raise ValueError(f"min_on_road must lie in [0, 1], got {self.min_on_road}")


@dataclass(frozen=True, eq=False)
class MeshChoice:
    """What placement needs to know of a library mesh."""

    index: int
    file: str
    dims_lhw: np.ndarray
    """(3,) l, h, w (m) of the library record (the source label's box)."""
    alpha: float
    """Allocentric yaw of the source view (KITTI alpha), rad."""
    bounds: np.ndarray | None = None
    """(2, 3) tight bounds of the mesh in its object frame (min, max), or None for the box of
    ``dims_lhw``. The new label is the tight box, so it describes the rendered pixels."""
    body_z: tuple[float, float] | None = None
    """(z_min, z_max) of the body without side mirrors (KITTI's width convention), or None
    for the tight bounds' z range."""
    source_depth: float | None = None
    """Depth ``z`` (m) of the source label box the texture was taken at, or None if unknown."""
    record: int | None = None
    """0-based position of the mesh's record in ``index.jsonl`` (the manifest's ``mesh_index``;
    ``index`` is its position in the library the gate left), or None: ``index``."""

    def nearest_depth(self, cfg: "PlacementConfig") -> float:
        """Nearest depth this mesh may be placed at: ``depth_range``'s near end, or the source
        depth / ``max_magnification`` if that is farther."""
        lo = float(cfg.depth_range[0])
        if cfg.max_magnification is None or self.source_depth is None:
            return lo
        return max(lo, float(self.source_depth) / float(cfg.max_magnification))

    def tight_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(l, h, w) of the tight bounds and their bottom-face centre in the object frame; the
        width (and z centre) is the body's without mirrors when ``body_z`` is known."""
        if self.bounds is None:
            l, h, w = (float(v) for v in self.dims_lhw)
            return np.array([l, h, w]), np.zeros(3)
        lo, hi = np.asarray(self.bounds, dtype=np.float64)
        zlo, zhi = (lo[2], hi[2]) if self.body_z is None else self.body_z
        return (
            np.array([hi[0] - lo[0], hi[1] - lo[1], zhi - zlo]),
            np.array([(lo[0] + hi[0]) / 2, hi[1], (zlo + zhi) / 2]),
        )


@dataclass(frozen=True, eq=False)
class Placement:
    """One synthetic car in the frame.

    ``box`` (7,) ``x, y, z, h, w, l, ry`` as the label will store it (2 decimals);
    ``alpha`` the label's allocentric yaw; ``T_cam_from_obj`` (4, 4) object frame -> rectified
    frame including the per-axis scale ``scale`` (3,) that maps the mesh's extents onto the
    rounded label dimensions.
    """

    mesh: MeshChoice
    box: np.ndarray
    alpha: float
    perturb_deg: float
    column_px: float
    T_cam_from_obj: np.ndarray
    scale: np.ndarray
    box2d: np.ndarray = field(repr=False)
    truncation: float = 0.0
    heading_target: float | None = None
    """The heading the prior asked for (rad, the branch the car takes), or None (no prior)."""
    heading_source: str | None = None
    """``labels`` / ``dataset`` (the prior it came from), or None."""

    def to_json(self) -> dict:
        return {
            "heading_target": None if self.heading_target is None else round(float(self.heading_target), 4),
            "heading_source": self.heading_source,
            "mesh": self.mesh.file,
            "mesh_index": self.mesh.index if self.mesh.record is None else self.mesh.record,
            "box": [round(float(v), 2) for v in self.box],
            "alpha": round(float(self.alpha), 2),
            "alpha_source": round(float(self.mesh.alpha), 6),
            "perturb_deg": round(float(self.perturb_deg), 4),
            "column_px": round(float(self.column_px), 3),
            "scale_lhw": [round(float(v), 6) for v in self.scale],
            "T_cam_from_obj": [[round(float(v), 6) for v in row] for row in self.T_cam_from_obj[:3]],
        }


def _r2(v) -> np.ndarray:
    # Round half away from zero at 2 decimals exactly as '%.2f' prints (values are re-parsed
    # from their text so that the label file and the render agree to the last bit).
    return np.array([float(f"{x:.2f}") for x in np.atleast_1d(v)])


def make_placement(
    mesh: MeshChoice,
    x: float,
    z: float,
    alpha: float,
    ground: GroundPlane,
    P2,
    image_size,
    *,
    perturb_deg: float = 0.0,
    column_px: float = float("nan"),
) -> Placement:
    """The placement of ``mesh`` with its bottom centre on the road at ``(x, z)`` and allocentric yaw ``alpha``.

    Everything is rounded to label precision first (see the module docstring).
    """
    y = float(ground.y_at(x, z))
    ry = float(yaw_allo_to_ego(alpha, x, z))
    (l, h, w), c_obj = mesh.tight_box()
    x_r, y_r, z_r, h_r, w_r, l_r, ry_r = _r2([x, y, z, h, w, l, ry])
    if ry_r >= np.pi:  # '%.2f' of a yaw just below pi prints 3.14 (< pi); keep [-pi, pi)
        ry_r -= 0.01
    box = np.array([x_r, y_r, z_r, max(h_r, 0.01), max(w_r, 0.01), max(l_r, 0.01), ry_r])
    alpha_r = float(_r2(wrap_angle(yaw_ego_to_allo(ry_r, x_r, z_r)))[0])
    scale = np.array([box[5] / l, box[3] / h, box[4] / w])
    T = np.eye(4)
    T[:3, :3] = yaw_to_matrix(ry_r) @ np.diag(scale)
    T[:3, 3] = box[:3] - T[:3, :3] @ c_obj  # the tight box's bottom centre goes to the label's
    b2d, trunc = corners_to_box2d(box_to_corners(box), P2, image_size)
    return Placement(mesh, box, alpha_r, float(perturb_deg), float(column_px), T, scale, b2d, float(trunc))


def sample_placement(
    mesh: MeshChoice, ground: GroundPlane, P2, image_size, cfg: PlacementConfig, *, rng: np.random.Generator
) -> Placement:
    """One random try (see the module docstring). Draws exactly three numbers from ``rng``."""
    W, _ = image_size
    near, far = mesh.nearest_depth(cfg), cfg.depth_range[1]
    if near >= far:  # this mesh fits nowhere in the range: the try is rejected by check_placement
        near = cfg.depth_range[0]
    u, z, d = rng.uniform(0.0, W - 1.0), rng.uniform(near, far), rng.uniform(-1.0, 1.0)
    # The ray through column u: every pixel (u, v) at depth z back-projects to the same x
    # (P2 = K [I | t2] has no skew): depth_2 = z + t2_z, x = (u - cx) depth_2 / fx - t2_x.
    P2 = np.asarray(P2, dtype=np.float64)
    fx, cx = P2[0, 0], P2[0, 2]
    t2z = P2[2, 3]
    t2x = (P2[0, 3] - cx * t2z) / fx
    x = float((u - cx) * (z + t2z) / fx - t2x)
    perturb = d * cfg.max_perturb_deg
    return make_placement(
        mesh, x, z, mesh.alpha + np.radians(perturb), ground, P2, image_size, perturb_deg=perturb, column_px=u
    )


def _grow(boxes, m):
    b = np.atleast_2d(np.asarray(boxes, dtype=np.float64)).copy()
    b[:, 4:6] += 2 * m
    return b


def check_placement(
    p: Placement,
    *,
    labelled_boxes,
    labelled_box2d,
    placed: list[Placement],
    points_rect,
    occluders,
    P2,
    image_size,
    cfg: PlacementConfig,
    support=None,
    road_mask=None,
) -> str:
    """Why ``p`` is rejected (a short reason for the manifest), or ``""`` when it passes.

    Parameters
    ----------
    labelled_boxes : (B, 7) boxes of the frame's labelled objects (DontCare excluded).
    labelled_box2d : (B, 4) their 2D boxes ``x1 y1 x2 y2``.
    placed : cars accepted before in this frame.
    points_rect : (N, 3) scene LIDAR points (rectified frame), sorted by x (:func:`sort_points`), or None.
    occluders : (H, W) float32 — depth of scene surfaces standing above the road, ``inf``
        elsewhere (``augkit.augment.composite.occluder_map``), or None (no scene depth).
    support : :class:`augkit.placement.support.SupportMap` of the frame, or None (no test).
    road_mask : (H, W) bool — ``--road-masks``: True on the road, or None (no test).
    """
    lo, hi = cfg.depth_range
    if not lo <= p.box[2] <= hi:
        return f"depth {p.box[2]:.2f} m outside [{lo:g}, {hi:g}]"
    if p.box[2] < p.mesh.nearest_depth(cfg) - 0.005 - 1e-9:  # (the box stores z to 0.01 m)
        return (
            f"texture magnified {p.mesh.source_depth / p.box[2]:.1f}x > {cfg.max_magnification:g}x "
            f"(source depth {p.mesh.source_depth:.1f} m)"
        )
    if np.isnan(p.box2d).any() or p.truncation > cfg.max_truncation:
        return f"truncated {p.truncation:.2f} > {cfg.max_truncation:g}"
    if p.box2d[3] - p.box2d[1] < cfg.min_height_px:
        return f"projected height {p.box2d[3] - p.box2d[1]:.1f} px < {cfg.min_height_px:g}"
    mine = _grow(p.box, cfg.bev_margin_m)
    if len(labelled_boxes):
        k = _bev_overlap(mine[0], _grow(labelled_boxes, cfg.bev_margin_m))
        if k >= 0:
            return f"overlaps labelled object {k} in BEV"
    if placed:
        k = _bev_overlap(mine[0], _grow(np.stack([q.box for q in placed]), cfg.bev_margin_m))
        if k >= 0:
            return f"overlaps new car {k} in BEV"
    _, corner_depth = project(box_to_corners(p.box), P2)
    near = float(corner_depth.min())
    if cfg.occlusion == "avoid":
        others = [(f"labelled object {k}", b) for k, b in enumerate(np.atleast_2d(labelled_box2d))] + [
            (f"new car {k}", q.box2d) for k, q in enumerate(placed)
        ]
        for name, b in others:
            if len(b) == 4 and np.isfinite(b).all() and iou_2d(p.box2d[None], np.asarray(b)[None])[0, 0] > 0:
                return f"avoid: 2D box meets {name}"
        if occluders is not None:
            occ = _scene_occluded_fraction(p, near, occluders)
            if occ > cfg.avoid_max_occluded:
                return f"avoid: {occ:.0%} of the 2D box has nearer scene depth"
    else:
        if occluders is not None:
            occ = _scene_occluded_fraction(p, near, occluders)
            if occ > cfg.max_scene_occluded:
                return f"{occ:.0%} of the 2D box has nearer scene depth"
        for k, b in enumerate(np.atleast_2d(labelled_box2d)):
            if len(b) != 4 or not np.isfinite(b).all():
                continue
            ix = max(0.0, min(p.box2d[2], b[2]) - max(p.box2d[0], b[0]))
            iy = max(0.0, min(p.box2d[3], b[3]) - max(p.box2d[1], b[1]))
            area = max((b[2] - b[0]) * (b[3] - b[1]), 1e-9)
            if ix * iy / area > cfg.max_cover_labelled and near < float(labelled_boxes[k][2]):
                return f"would hide {ix * iy / area:.0%} of labelled object {k}'s 2D box"
    if road_mask is not None:
        on = _on_road(p, road_mask, P2)
        if on < cfg.min_on_road:
            return f"off the road mask: {on:.0%} of the footprint's projection on road < {cfg.min_on_road:.0%}"
    # Last: the costliest tests run only for tries that passed every other one.
    if points_rect is not None and len(points_rect):
        lifted = p.box.copy()
        lifted[1] -= cfg.ground_clearance_m
        lifted[3] = max(lifted[3] - cfg.ground_clearance_m, 0.01)
        # Only points within the box's BEV circumcircle can be inside: a slice of the points
        # sorted by x (see sort_points), then a test on z.
        r = 0.5 * np.hypot(lifted[4], lifted[5]) + 0.2
        cand = _x_slice(points_rect, lifted[0] - r, lifted[0] + r)
        near_pts = cand[np.abs(cand[:, 2] - lifted[2]) < r]
        n = int(points_in_boxes(near_pts, lifted, margin=0.1).sum()) if len(near_pts) else 0
        if n > cfg.max_points_inside:
            return f"{n} scene LIDAR points inside the box"
    if support is not None:
        why = support.reason(support.evaluate(p.box))
        if why:
            return why
    return ""


def _on_road(p: Placement, road_mask, P2) -> float:
    """Share of the footprint's sample points (on the road at the box's bottom) that project
    onto True pixels of ``road_mask``, over those that project into the image (0 when none does)."""
    xz = footprint_points(p.box, (5, 3))
    pts = np.stack([xz[:, 0], np.full(len(xz), p.box[1]), xz[:, 1]], 1)
    uv, d = project(pts, P2)
    H, W = road_mask.shape
    c, r = np.floor(uv[:, 0] + 0.5).astype(np.int64), np.floor(uv[:, 1] + 0.5).astype(np.int64)
    inside = (d > 0) & (c >= 0) & (c < W) & (r >= 0) & (r < H)
    if not inside.any():
        return 0.0
    return float(road_mask[r[inside], c[inside]].mean())


#: Separating-axis decisions closer than this (m) are left to the polygon IoU.
_SAT_EPS_M = 1e-6


def _sat_gap(a, b) -> float:
    """Largest separating-axis gap (m) of two BEV rectangles of boxes ``(x, y, z, h, w, l, ry)``:
    > 0 they are apart by that much, < 0 they overlap (by at least ``-gap`` on every axis)."""
    ca, sa, cb, sb = math.cos(a[6]), math.sin(a[6]), math.cos(b[6]), math.sin(b[6])
    # length axis (cos ry, -sin ry), width axis (sin ry, cos ry) in (x, z) (box_to_corners)
    axes = ((ca, -sa), (sa, ca), (cb, -sb), (sb, cb))
    dx, dz = b[0] - a[0], b[2] - a[2]
    gap = -math.inf
    for ax, az in axes:
        ra = 0.5 * a[5] * abs(ca * ax - sa * az) + 0.5 * a[4] * abs(sa * ax + ca * az)
        rb = 0.5 * b[5] * abs(cb * ax - sb * az) + 0.5 * b[4] * abs(sb * ax + cb * az)
        gap = max(gap, abs(dx * ax + dz * az) - ra - rb)
    return gap


def _bev_overlap(mine, others) -> int:
    """``argmax`` of the BEV IoUs of box ``mine`` (7,) with ``others`` (B, 7) when one is > 0,
    else -1: what ``bev_iou(mine[None], others)[0]`` decides, without its polygon clipping
    where a separating-axis test settles it (pairs apart, or exactly one overlapping, by more
    than ``_SAT_EPS_M``); pairs whose circumcircles do not meet are 0, as in ``bev_iou``."""
    ra = 0.5 * np.hypot(mine[4], mine[5])
    rb = 0.5 * np.hypot(others[:, 4], others[:, 5])
    d = np.hypot(mine[0] - others[:, 0], mine[2] - others[:, 2])
    cand = np.nonzero(d <= ra + rb)[0]
    if not len(cand):
        return -1
    hits, unsure = [], False
    m = [float(v) for v in mine]
    for j in cand:
        gap = _sat_gap(m, [float(v) for v in others[j]])
        if gap < -_SAT_EPS_M:
            hits.append(int(j))
        elif gap <= _SAT_EPS_M:
            unsure = True
    if not unsure and len(hits) <= 1:
        return hits[0] if hits else -1
    ov = bev_iou(mine[None], others)[0]
    return int(np.argmax(ov)) if (ov > 0).any() else -1


def sort_points(
    points_rect,
    cfg: "PlacementConfig | None" = None,
    *,
    ground: GroundPlane | None = None,
    max_radius_m: float | None = None,
) -> np.ndarray:
    """The points a placed car could contain, sorted by x: the form :func:`check_placement`
    reads fastest (computed once per frame).

    Kept: points in front of the camera within the depth range grown by 5 m and, given the
    ``ground`` the cars stand on and ``max_radius_m`` (the largest bird's-eye circumradius of
    a car's box, m), only points that can lie in a box lifted ``cfg.ground_clearance_m`` off
    the road: their height above the plane (vertical, at their own ``x, z``) is at least
    ``clearance - 0.1 (test margin) - slope * (radius + 0.15) - 0.01 (label rounding)``; a
    conservative bound, so :func:`check_placement` counts exactly the same points (the road's
    own returns, about half of a scan, are dropped before the sort).
    """
    p = np.asarray(points_rect, dtype=np.float64)
    if cfg is not None:
        lo, hi = cfg.depth_range
        keep = (p[:, 2] > lo - 5.0) & (p[:, 2] < hi + 5.0)
        if ground is not None and max_radius_m is not None:
            n = np.asarray(ground.normal, dtype=np.float64)
            slope = float(np.hypot(n[0], n[2]) / -n[1])
            v = (p @ n + ground.offset) / -n[1]  # vertical height above the road, m
            keep &= v >= cfg.ground_clearance_m - 0.1 - slope * (max_radius_m + 0.15) - 0.01
        p = p[keep]
    x = p[:, 0]
    # The default (SIMD quick) sort is faster than the stable one; without ties in x its
    # order is the one sorting order, the stable sort's; with ties, the stable sort.
    order = np.argsort(x)
    xs = x[order]
    if len(xs) > 1 and (xs[1:] == xs[:-1]).any():
        order = np.argsort(x, kind="stable")
    return p[order]


def _x_slice(points_sorted, lo, hi) -> np.ndarray:
    x = points_sorted[:, 0]
    if len(x) > 1 and x[0] > x[-1]:
        raise ValueError("points must be sorted by x (sort_points)")
    i, j = np.searchsorted(x, [lo, hi])
    return points_sorted[i:j]


def _scene_occluded_fraction(p: Placement, near: float, occluders) -> float:
    """Fraction of the pixels of the projected 2D box whose scene surface (standing above the
    road: the road never hides a car on it) is nearer than the car's nearest corner."""
    H, W = occluders.shape
    x1, y1 = int(max(0, np.ceil(p.box2d[0]))), int(max(0, np.ceil(p.box2d[1])))
    x2, y2 = int(min(W - 1, np.floor(p.box2d[2]))), int(min(H - 1, np.floor(p.box2d[3])))
    if x2 < x1 or y2 < y1:
        return 0.0
    return float((occluders[y1 : y2 + 1, x1 : x2 + 1] < near - 0.3).mean())
