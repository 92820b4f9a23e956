r"""The TSDF grid: how voxel indices map to the canonical car frame.

Canonical car frame (every asset is brought to it): the KITTI *object frame* of
:mod:`augkit.geometry.conventions` — x forward (the car's heading, along its length),
y down, z to the car's left; origin at the centre of the bottom face of the car's
box; metres. The box is KITTI's: length and height of the whole car, width of the body
*without* side mirrors (:func:`augkit.shape.assets.body_box`); mirrors stick out of it in z,
into the grid's margin. A car whose canonical mesh is moved by
``X_cam = R_y(ry) @ X + (x, y, z)`` sits exactly in the KITTI label box
``(x, y, z, h, w, l, ry)`` with ``(l, h, w)`` its box extents.

Normalised frame (what the TSDF sees): the box is mapped *anisotropically* onto
the unit cube centred at the origin, ``n = (X - c) / (l, h, w)`` with ``c = (0, -h/2, 0)``,
so every car fills the same cube and the shape space models shape, not size; metric size
comes back at decode time from the label (or predicted) dimensions.

Grid: ``tsdf[i, j, k]`` samples the normalised point
``n = lo + (i, j, k) * spacing`` with ``lo = -0.5 - pad`` on each axis and
``spacing = (1 + 2 pad) / (shape - 1)``; axis 0 is x (length), axis 1 is y (height),
axis 2 is z (width). Values are signed distances in normalised units, negative inside,
clipped to ``[-truncation, truncation]`` and divided by ``truncation`` so they lie in
``[-1, 1]``. The surface is the zero level set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GridSpec:
    """Resolution and extent of a TSDF grid in the normalised car frame."""

    shape: tuple[int, int, int] = (64, 32, 32)
    """Samples along (x = length, y = height, z = width). The paper used (256, 128, 128)."""
    pad: float = 0.1
    """Margin around the unit cube on each side, in normalised units."""
    truncation: float = 0.1
    """Distances are clipped at +-truncation (normalised units) and scaled to [-1, 1]."""

    def __post_init__(self):
        if len(self.shape) != 3 or min(self.shape) < 4:
            raise ValueError(f"GridSpec.shape must be 3 sizes >= 4, got {self.shape}")
        if not (self.pad >= 0 and self.truncation > 0):
            raise ValueError(f"GridSpec needs pad >= 0 and truncation > 0, got {self.pad}, {self.truncation}")

    @property
    def lo(self) -> np.ndarray:
        """(3,) normalised coordinate of voxel (0, 0, 0)."""
        return np.full(3, -0.5 - self.pad)

    @property
    def spacing(self) -> np.ndarray:
        """(3,) normalised distance between neighbouring samples along x, y, z."""
        return (1.0 + 2.0 * self.pad) / (np.asarray(self.shape, dtype=np.float64) - 1.0)

    def points(self) -> np.ndarray:
        """(X*Y*Z, 3) float64 normalised coordinates of all samples, C order (x slowest)."""
        axes = [self.lo[a] + np.arange(self.shape[a]) * self.spacing[a] for a in range(3)]
        g = np.meshgrid(*axes, indexing="ij")
        return np.stack([c.ravel() for c in g], axis=1)

    def index_to_normalised(self, ijk: np.ndarray) -> np.ndarray:
        """(N, 3) voxel indices (may be fractional) -> (N, 3) normalised coordinates."""
        return self.lo + np.asarray(ijk, dtype=np.float64) * self.spacing


def metric_to_normalised(points: np.ndarray, dims_lhw: np.ndarray) -> np.ndarray:
    """(N, 3) canonical-frame metres -> normalised frame, for a box of extents (l, h, w)."""
    l, h, w = np.asarray(dims_lhw, dtype=np.float64)
    return (np.asarray(points, dtype=np.float64) - np.array([0.0, -h / 2.0, 0.0])) / np.array([l, h, w])


def normalised_to_metric(points: np.ndarray, dims_lhw: np.ndarray) -> np.ndarray:
    """(N, 3) normalised frame -> canonical-frame metres, for a box of extents (l, h, w)."""
    l, h, w = np.asarray(dims_lhw, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) * np.array([l, h, w]) + np.array([0.0, -h / 2.0, 0.0])
