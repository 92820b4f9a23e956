"""The road plane of a frame, fitted robustly to its LIDAR points.

A plane is ``n . X + d = 0`` in the rectified camera frame with the unit normal ``n``
pointing **up** (``n_y < 0``, since +y is down), so ``n . X + d`` is the height of ``X``
above the road in metres and ``d`` is the camera's height (about 1.65 m for KITTI).
The fit is :func:`augkit.geometry.planes.fit_road_plane` with the render preset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from augkit.errors import AugkitError
from augkit.geometry.planes import RENDER_GROUND, PlaneFitError, RoadPlaneSettings, fit_road_plane


class GroundPlaneError(AugkitError, ValueError):
    """No road plane can be fitted (too few or no plausible ground points)."""


#: How the road plane is found: the settings of the one road-plane fitter, whose defaults are
#: the render preset (:data:`augkit.geometry.planes.RENDER_GROUND`).
GroundConfig = RoadPlaneSettings


@dataclass(frozen=True)
class GroundPlane:
    """``normal . X + offset = 0``; ``normal`` (3,) unit, pointing up (``normal[1] < 0``)."""

    normal: tuple[float, float, float]
    offset: float
    source: str
    """``"lidar"`` (fitted) or ``"height"`` (given with ``--ground-height``)."""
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
        return {
            "normal": [round(float(v), 6) for v in self.normal],
            "offset": round(float(self.offset), 6),
            "source": self.source,
            "n_inliers": int(self.n_inliers),
            "rms_m": round(float(self.rms_m), 6),
        }


def fit_ground_plane(
    points_rect, *, rng: np.random.Generator, exclude_boxes=None, cfg: GroundConfig = RENDER_GROUND
) -> GroundPlane:
    """RANSAC + least-squares road plane of a LIDAR scan
    (:func:`augkit.geometry.planes.fit_road_plane`).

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
    try:
        fit = fit_road_plane(points_rect, cfg, rng=rng, exclude_boxes=exclude_boxes)
    except PlaneFitError as e:
        raise GroundPlaneError(str(e)) from None
    return GroundPlane(tuple(float(v) for v in fit.normal), fit.offset, "lidar", fit.n_inliers, fit.rms_m)
