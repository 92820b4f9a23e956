"""One placement try with priors: heading first (:mod:`augkit.placement.heading`), then where.

:func:`draw_placement` is :func:`augkit.placement.sample_placement` (the paper's uniform ray:
column and depth uniform, exactly its three draws) when neither prior is on. Otherwise a try
draws, in this order and always the same count for a given pair of settings:

1. with a heading prior: the prior heading (1 uniform) and its spread (1 uniform);
2. the viewpoint perturbation (1 uniform in ``[-1, 1]`` times ``max_perturb_deg``);
3. where along / which ray:

   * ``--placement-prior uniform`` (default): the depth uniform in the allowed range (1); the
     ray's azimuth is the heading's (``atan2(x, z) = rotation_y - alpha``), or without a
     heading prior a column uniform over the image (the paper; the old draw order);
   * ``--placement-prior labels``: a bird's-eye density of where the labelled vehicles of ROOT
     stand (every label file), as a kernel density over ``(azimuth, depth)`` with box kernels
     of half-width ``sigma_az_deg`` and ``sigma_z_m``. Without a heading prior: a vehicle
     (1 uniform), then azimuth and depth inside its kernel (2). With one, the azimuth is the
     heading's and the depth is drawn from the vehicles whose azimuth lies within
     ``sigma_az_deg`` of it (the nearest one in azimuth when none does): a vehicle (1) and a
     depth inside its kernel (1). Depths outside the allowed range are rejected by
     :func:`check_placement` with their reason, like every other try.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from augkit.geometry import wrap_angle
from augkit.placement.ground import GroundPlane
from augkit.placement.heading import DatasetVehicles, MeshHeadings, wrap_half_pi
from augkit.placement.sampling import MeshChoice, Placement, PlacementConfig, make_placement, sample_placement


@dataclass(frozen=True, eq=False)
class PositionPrior:
    """Box-kernel density of the labelled vehicles' ``(azimuth, depth)`` (sorted by azimuth)."""

    azimuth: np.ndarray
    depth: np.ndarray
    sigma_az: float = math.radians(2.0)
    sigma_z: float = 2.0

    @staticmethod
    def from_vehicles(
        v: DatasetVehicles, *, sigma_az_deg: float = 2.0, sigma_z_m: float = 2.0
    ) -> "PositionPrior | None":
        if not len(v):
            return None
        o = np.argsort(v.azimuth, kind="stable")
        return PositionPrior(v.azimuth[o], v.depth[o], math.radians(sigma_az_deg), float(sigma_z_m))


def _ray_x(theta: float, z: float) -> float:
    return float(z * math.tan(theta))


def _column(P2, x: float, z: float) -> float:
    fx, cx, t2z = P2[0, 0], P2[0, 2], P2[2, 3]
    t2x = (P2[0, 3] - cx * t2z) / fx
    return float(fx * (x + t2x) / (z + t2z) + cx)


def draw_placement(
    mesh: MeshChoice,
    ground: GroundPlane,
    P2,
    image_size,
    cfg: PlacementConfig,
    *,
    rng: np.random.Generator,
    heading: MeshHeadings | None = None,
    heading_source: str | None = None,
    position: PositionPrior | None = None,
) -> Placement:
    """One try (see the module docstring). ``heading``: the mesh's prior headings in this
    frame (``HeadingPrior.for_mesh``) or None; ``position``: the labels placement prior or None."""
    if heading is None and position is None:
        return sample_placement(mesh, ground, P2, image_size, cfg, rng=rng)
    P2 = np.asarray(P2, dtype=np.float64)
    W, _ = image_size
    near, far = mesh.nearest_depth(cfg), cfg.depth_range[1]
    if near >= far:  # fits nowhere: rejected by check_placement
        near = cfg.depth_range[0]
    h = None
    if heading is not None:
        k = min(int(np.searchsorted(heading.cum_weight, rng.uniform(0.0, 1.0), side="right")), len(heading.heading) - 1)
        h = float(heading.heading[k]) + (2.0 * rng.uniform(0.0, 1.0) - 1.0) * heading.spread
    perturb = rng.uniform(-1.0, 1.0) * cfg.max_perturb_deg
    alpha = mesh.alpha + math.radians(perturb)
    if h is not None:
        theta = float(wrap_half_pi(h - alpha))
        if position is None:
            z = rng.uniform(near, far)
        else:
            a = position.azimuth
            i, j = np.searchsorted(a, [theta - position.sigma_az, theta + position.sigma_az])
            u = rng.uniform(0.0, 1.0)
            if j > i:
                pick = i + min(int(u * (j - i)), j - i - 1)
            else:  # none within the kernel: the nearest in azimuth
                pick = int(np.argmin(np.abs(a - theta)))
            z = float(position.depth[pick]) + (2.0 * rng.uniform(0.0, 1.0) - 1.0) * position.sigma_z
    else:
        n = len(position.azimuth)
        pick = min(int(rng.uniform(0.0, 1.0) * n), n - 1)
        theta = float(position.azimuth[pick]) + (2.0 * rng.uniform(0.0, 1.0) - 1.0) * position.sigma_az
        z = float(position.depth[pick]) + (2.0 * rng.uniform(0.0, 1.0) - 1.0) * position.sigma_z
    z = max(float(z), 0.1)
    x = _ray_x(theta, z)
    p = make_placement(mesh, x, z, alpha, ground, P2, image_size, perturb_deg=perturb, column_px=_column(P2, x, z))
    if h is None:
        return p
    target = float(wrap_angle(alpha + theta))  # = h modulo pi: the branch the car takes
    return dataclasses.replace(p, heading_target=target, heading_source=heading_source)
