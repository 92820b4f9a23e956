"""The road plane of a LIDAR scan: one RANSAC fitter, its settings in one frozen dataclass.

A plane is ``n . X + d = 0`` in the rectified camera frame with the unit normal ``n``
pointing **up** (``n_y < 0``, since +y is down), so ``n . X + d`` is the height of ``X``
above the road in metres and ``d`` is the camera's height (about 1.65 m for KITTI).

Two stages fit one, with settings of their own, named here once each:

* :data:`RENDER_GROUND` (the defaults of :class:`RoadPlaneSettings`): the plane render
  places cars on (``augkit.placement.ground``): hypotheses and the refit must be near level
  at a plausible camera height, total least squares refit twice.
* :data:`ANNOTATE_GROUND`: the plane annotate removes ground points with
  (``augkit.annotate.instances``): any camera height, one vertical least-squares refit.

The fitter draws only from the generator it is given, in a fixed order (the scoring subset,
when there is one, then the ``(iterations, 3)`` hypothesis triples), so a seed fixes the plane.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from augkit.geometry.boxes import points_in_boxes

__all__ = [
    "ANNOTATE_GROUND",
    "RENDER_GROUND",
    "LooseRoadPlaneSettings",
    "PlaneFitError",
    "RoadPlaneFit",
    "RoadPlaneSettings",
    "fit_road_plane",
    "fit_plane_lstsq",
]


class PlaneFitError(ValueError):
    """No road plane can be fitted (too few or no plausible ground points)."""


@dataclass(frozen=True)
class RoadPlaneSettings:
    """How the road plane is found in a scan (the defaults are :data:`RENDER_GROUND`).

    Two properties of the method are class attributes (not fields, so not in a run's recorded
    settings): ``plausible_height`` — a hypothesis must put the camera within ``y_range``
    above its plane, and the refit plane is checked again (tilt within ``max_tilt_deg``,
    camera height within ``y_range``); ``refit`` — ``"total"``: least squares of the distances
    to the plane (SVD) on the inliers, twice; ``"vertical"``: least squares of ``y`` as a
    function of ``(x, z)`` on the inliers, once. :class:`LooseRoadPlaneSettings` has the
    other pair.
    """

    plausible_height: ClassVar[bool] = True
    refit: ClassVar[str] = "total"

    z_range: tuple[float, float] = (3.0, 40.0)
    """Candidate points: depth range z (m, inclusive) ..."""
    max_abs_x: float = 20.0
    """... lateral range ``|x|`` (m) ..."""
    y_range: tuple[float, float] = (0.8, 3.0)
    """... and height range below the camera, y (m, +y is down)."""
    inlier_m: float = 0.08
    """A point is on the plane when its distance is below this (m)."""
    max_tilt_deg: float = 12.0
    """The normal may tilt at most this far from straight up (deg)."""
    iterations: int = 128
    """RANSAC hypotheses (vectorised: all are scored at once)."""
    max_score_points: int | None = 2000
    """Points used for scoring the hypotheses (a random subset when there are more; None: all)."""
    min_points: int = 100
    """Fewer candidate points than this: no fit."""


@dataclass(frozen=True)
class LooseRoadPlaneSettings(RoadPlaneSettings):
    """Settings of a plane that only tells ground points apart (:data:`ANNOTATE_GROUND`): no
    camera-height check, one vertical least-squares refit."""

    plausible_height: ClassVar[bool] = False
    refit: ClassVar[str] = "vertical"


#: The plane render places cars on.
RENDER_GROUND = RoadPlaneSettings()
#: The plane annotate removes ground points with: every height below 0.8 m, 200 hypotheses
#: scored on every candidate, within 15 deg of level, one vertical refit.
ANNOTATE_GROUND = LooseRoadPlaneSettings(
    z_range=(2.0, 40.0), y_range=(0.8, np.inf), max_tilt_deg=15.0, iterations=200, max_score_points=None, min_points=50
)


@dataclass(frozen=True)
class RoadPlaneFit:
    """``normal . X + offset = 0``; ``normal`` (3,) unit, pointing up (``normal[1] < 0``)."""

    normal: np.ndarray
    """(3,) float64 unit normal, pointing up."""
    offset: float
    """The camera's height above the plane (m)."""
    n_inliers: int
    """Candidate points within ``inlier_m`` of the fitted plane."""
    rms_m: float
    """RMS distance (m) of those inliers to the plane (0 when there are none)."""


def fit_plane_lstsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total least-squares plane of (N, 3) points: ``(n, d)``, unit ``n`` pointing up (n_y <= 0)."""
    c = points.mean(0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[-1]
    if n[1] > 0:
        n = -n
    return n, float(-n @ c)


def _candidates(p: np.ndarray, s: RoadPlaneSettings, exclude_boxes) -> np.ndarray:
    keep = (
        (p[:, 2] >= s.z_range[0])
        & (p[:, 2] <= s.z_range[1])
        & (np.abs(p[:, 0]) <= s.max_abs_x)
        & (p[:, 1] >= s.y_range[0])
        & (p[:, 1] <= s.y_range[1])
    )
    cand = p[keep]
    if exclude_boxes is None or not len(exclude_boxes) or not len(cand):
        return cand
    b = np.atleast_2d(np.asarray(exclude_boxes, dtype=np.float64))
    # The in-box test only for points within a box's bird's-eye circumcircle (grown by the
    # margin): the same points, a fraction of the work.
    r = 0.5 * np.hypot(b[:, 4] + 0.6, b[:, 5] + 0.6) + 1e-6
    # The circle test only for the points in each circle's x band (a superset: |dx| <= r
    # whenever dx^2 + dz^2 <= r^2, with slack for rounding): the same points.
    cx, cz = cand[:, 0], cand[:, 2]
    near = np.zeros(len(cand), bool)
    for j in range(len(b)):
        band = np.flatnonzero(np.abs(cx - b[j, 0]) <= r[j] * (1 + 1e-9) + 1e-9)
        if len(band):
            near[band[(cx[band] - b[j, 0]) ** 2 + (cz[band] - b[j, 2]) ** 2 <= r[j] ** 2]] = True
    if near.any():
        idx = np.nonzero(near)[0]
        inside = np.atleast_2d(points_in_boxes(cand[idx], b, margin=0.3)).any(0)
        drop = np.zeros(len(cand), bool)
        drop[idx[inside]] = True
        cand = cand[~drop]
    return cand


def _refit_vertical(inl: np.ndarray) -> tuple[np.ndarray, float]:
    # y = c0 x + c1 z + c2  <=>  c0 x - y + c1 z + c2 = 0
    A = np.c_[inl[:, 0], inl[:, 2], np.ones(len(inl))]
    coef, *_ = np.linalg.lstsq(A, inl[:, 1], rcond=None)
    nn = np.array([coef[0], -1.0, coef[1]])
    s = np.linalg.norm(nn)
    return nn / s, float(coef[2] / s)


def fit_road_plane(
    points_rect, settings: RoadPlaneSettings = RENDER_GROUND, *, rng: np.random.Generator, exclude_boxes=None
) -> RoadPlaneFit:
    """RANSAC + least-squares road plane of a LIDAR scan.

    Parameters
    ----------
    points_rect : (N, 3) float — LIDAR points in the rectified camera frame, metres.
    settings : ranges, thresholds and the refit (:data:`RENDER_GROUND`, :data:`ANNOTATE_GROUND`).
    rng : draws the scoring subset (when the candidates outnumber ``max_score_points``), then
        the hypothesis triples.
    exclude_boxes : (B, 7) or None — labelled boxes whose points (cars, people) are not road
        (their points, with a 0.3 m margin, are not candidates).

    Returns
    -------
    RoadPlaneFit — the refit on the inliers of the hypothesis with most inliers among the
    scored points (the first of equals).

    Raises
    ------
    PlaneFitError : too few candidate points, no hypothesis within ``max_tilt_deg`` of level
        (at a camera height within ``y_range`` when ``plausible_height``), or (with
        ``plausible_height``) a refit plane out of those bounds.
    """
    s = settings
    p = np.asarray(points_rect, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_rect must be (N, 3), got {p.shape}")
    cand = _candidates(p, s, exclude_boxes)
    if len(cand) < s.min_points:
        raise PlaneFitError(f"{len(cand)} LIDAR points in the road region (need {s.min_points})")
    many = s.max_score_points is not None and len(cand) > s.max_score_points
    score = cand[rng.choice(len(cand), s.max_score_points, replace=False)] if many else cand
    tri = cand[rng.integers(0, len(cand), size=(s.iterations, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n = np.where(ok[:, None], n / np.where(ok, norm, 1.0)[:, None], 0.0)
    n = np.where((n[:, 1] > 0)[:, None], -n, n)
    d = -np.einsum("ij,ij->i", n, tri[:, 0])
    ok &= -n[:, 1] >= np.cos(np.radians(s.max_tilt_deg))
    if s.plausible_height:
        ok &= (d >= s.y_range[0]) & (d <= s.y_range[1])
    if not ok.any():
        raise PlaneFitError(f"no near-level plane through the {len(cand)} road-region points")
    counts = (np.abs(score @ n.T + d) < s.inlier_m).sum(0)
    counts[~ok] = -1
    best = int(np.argmax(counts))
    nb, db = n[best], float(d[best])
    if s.refit == "vertical":
        nb, db = _refit_vertical(cand[np.abs(cand @ nb + db) < s.inlier_m])
    else:
        for _ in range(2):
            inl = cand[np.abs(cand @ nb + db) < s.inlier_m]
            if len(inl) < 3:
                break
            nb, db = fit_plane_lstsq(inl)
    res = cand @ nb + db
    inl = np.abs(res) < s.inlier_m
    if s.plausible_height:
        tilt = np.degrees(np.arccos(min(1.0, -nb[1])))
        if tilt > s.max_tilt_deg or not s.y_range[0] <= db <= s.y_range[1]:
            raise PlaneFitError(f"fitted road plane is implausible (tilt {tilt:.1f} deg, camera height {db:.2f} m)")
    return RoadPlaneFit(nb, db, int(inl.sum()), float(np.sqrt(np.mean(res[inl] ** 2))) if inl.any() else 0.0)
