"""The road plane of a frame, fitted robustly to its LIDAR points.

A plane is ``n . X + d = 0`` in the rectified camera frame with the unit normal ``n``
pointing **up** (``n_y < 0``, since +y is down), so ``n . X + d`` is the height of ``X``
above the road in metres and ``d`` is the camera's height (about 1.65 m for KITTI).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from augkit.errors import AugkitError


class GroundPlaneError(AugkitError, ValueError):
    """No road plane can be fitted (too few or no plausible ground points)."""


@dataclass(frozen=True)
class GroundConfig:
    """How the road plane is found."""

    #: Candidate points: depth range (m) ...
    z_range: tuple[float, float] = (3.0, 40.0)
    #: ... lateral range |x| (m) ...
    max_abs_x: float = 20.0
    #: ... and height range below the camera, y (m, +y is down).
    y_range: tuple[float, float] = (0.8, 3.0)
    #: A point is on the plane when its distance is below this (m).
    inlier_m: float = 0.08
    #: The normal may tilt at most this far from straight up (deg).
    max_tilt_deg: float = 12.0
    #: RANSAC hypotheses (vectorised: all are scored at once).
    iterations: int = 128
    #: Points used for scoring the hypotheses (a random subset when there are more).
    max_score_points: int = 2000
    #: Fewer candidate points than this: no fit.
    min_points: int = 100


@dataclass(frozen=True)
class GroundPlane:
    """``normal . X + offset = 0``; ``normal`` (3,) unit, pointing up (``normal[1] < 0``)."""

    normal: tuple[float, float, float]
    offset: float
    #: ``"lidar"`` (fitted) or ``"height"`` (given with ``--ground-height``).
    source: str
    n_inliers: int = 0
    rms_m: float = 0.0

    @staticmethod
    def from_height(height_m: float) -> "GroundPlane":
        """The level plane ``y = height_m`` (the camera ``height_m`` above the road)."""
        if not np.isfinite(height_m) or height_m <= 0:
            raise GroundPlaneError(f"ground height must be a positive number of metres, got {height_m}")
        return GroundPlane((0.0, -1.0, 0.0), float(height_m), "height")

    def y_at(self, x, z) -> np.ndarray:
        """y (m) of the road below / above the points ``(x, z)``."""
        n = self.normal
        return -(n[0] * np.asarray(x, dtype=np.float64) + n[2] * np.asarray(z, dtype=np.float64) + self.offset) / n[1]

    def height_of(self, points) -> np.ndarray:
        """(N,) height (m) of (N, 3) points above the road (negative below)."""
        p = np.asarray(points, dtype=np.float64)
        return p @ np.asarray(self.normal) + self.offset

    def to_json(self) -> dict:
        return {"normal": [round(float(v), 6) for v in self.normal], "offset": round(float(self.offset), 6),
                "source": self.source, "n_inliers": int(self.n_inliers), "rms_m": round(float(self.rms_m), 6)}


def _fit_lstsq(p: np.ndarray) -> tuple[np.ndarray, float]:
    c = p.mean(0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[-1]
    if n[1] > 0:
        n = -n
    return n, float(-n @ c)


def fit_ground_plane(points_rect, *, rng: np.random.Generator, exclude_boxes=None,
                     cfg: GroundConfig = GroundConfig()) -> GroundPlane:
    """RANSAC + least-squares road plane of a LIDAR scan.

    Parameters
    ----------
    points_rect : (N, 3) float — LIDAR points in the rectified camera frame, metres.
    rng : draws the RANSAC samples (seeded per frame by the caller).
    exclude_boxes : (B, 7) or None — labelled boxes whose points (cars, people) are not road.
    cfg : ranges and thresholds.

    Returns
    -------
    GroundPlane — refit by least squares on the inliers of the best hypothesis (twice).

    Raises
    ------
    GroundPlaneError : too few candidate points, or no hypothesis within ``max_tilt_deg``
        of level at a plausible camera height (0.8 - 3 m).
    """
    from augkit.geometry import points_in_boxes

    p = np.asarray(points_rect, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_rect must be (N, 3), got {p.shape}")
    keep = ((p[:, 2] >= cfg.z_range[0]) & (p[:, 2] <= cfg.z_range[1]) & (np.abs(p[:, 0]) <= cfg.max_abs_x)
            & (p[:, 1] >= cfg.y_range[0]) & (p[:, 1] <= cfg.y_range[1]))
    cand = p[keep]
    if exclude_boxes is not None and len(exclude_boxes) and len(cand):
        b = np.atleast_2d(np.asarray(exclude_boxes, dtype=np.float64))
        # The in-box test only for points within a box's bird's-eye circumcircle (grown by
        # the margin): the same points, a fraction of the work.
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
    if len(cand) < cfg.min_points:
        raise GroundPlaneError(f"{len(cand)} LIDAR points in the road region (need {cfg.min_points})")
    score = cand if len(cand) <= cfg.max_score_points else cand[rng.choice(len(cand), cfg.max_score_points, replace=False)]
    tri = cand[rng.integers(0, len(cand), size=(cfg.iterations, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n = np.where(ok[:, None], n / np.where(ok, norm, 1.0)[:, None], 0.0)
    n = np.where((n[:, 1] > 0)[:, None], -n, n)
    d = -np.einsum("ij,ij->i", n, tri[:, 0])
    ok &= -n[:, 1] >= np.cos(np.radians(cfg.max_tilt_deg))
    ok &= (d >= cfg.y_range[0]) & (d <= cfg.y_range[1])
    if not ok.any():
        raise GroundPlaneError(f"no near-level plane through the {len(cand)} road-region points")
    counts = (np.abs(score @ n.T + d) < cfg.inlier_m).sum(0)
    counts[~ok] = -1
    best = int(np.argmax(counts))
    nb, db = n[best], float(d[best])
    for _ in range(2):
        inl = cand[np.abs(cand @ nb + db) < cfg.inlier_m]
        if len(inl) < 3:
            break
        nb, db = _fit_lstsq(inl)
    res = cand @ nb + db
    inl = np.abs(res) < cfg.inlier_m
    tilt = np.degrees(np.arccos(min(1.0, -nb[1])))
    if tilt > cfg.max_tilt_deg or not cfg.y_range[0] <= db <= cfg.y_range[1]:
        raise GroundPlaneError(f"fitted road plane is implausible (tilt {tilt:.1f} deg, camera height {db:.2f} m)")
    return GroundPlane(tuple(float(v) for v in nb), db, "lidar", int(inl.sum()),
                       float(np.sqrt(np.mean(res[inl] ** 2))) if inl.any() else 0.0)
