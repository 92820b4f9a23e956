"""Which way an inserted car points: a heading prior from the labelled vehicles.

Moving a mesh along a new ray with its allocentric yaw ``alpha`` kept (so its texture matches
the view) sets its heading: ``rotation_y = alpha + atan2(x, z)``. The paper's uniform rays
therefore give random headings -- cars parked across the lanes. Here the heading comes first
and the ray follows from it: ``atan2(x, z) = rotation_y - alpha``.

The prior of a frame (:func:`frame_heading_prior`):

* ``labels`` (default): the headings of the frame's labelled vehicles (``Car``, ``Van``,
  ``Truck``, truncated and occluded ones included), modulo 180 deg (both directions of
  travel), each equally likely. A frame without a labelled vehicle falls back to ``dataset``.
* ``dataset``: the headings of every labelled vehicle of ROOT (all its label files, read once
  per run: :class:`DatasetVehicles`) as a function of position: vehicle ``i`` (heading
  ``h_i``, azimuth ``a_i``) proposes the ray azimuth ``theta_i = h_i - alpha`` for a mesh of
  viewpoint ``alpha``, weighted by a Gaussian of ``theta_i - a_i`` (``dataset_sigma_deg``):
  headings the dataset shows near where the car would stand are the likely ones (a uniform
  choice among the feasible ones when none is near). Chosen over the road direction from the
  LIDAR (the plane's edges): a frame without vehicles is typically a narrow street or an open
  square, where edges are ambiguous, and the labels are what the detector is scored against.
* ``none``: the paper's uniform rays (the draws of before, byte for byte).

One try draws a prior heading (a uniform number), a spread uniform in ``+-heading_spread_deg``
(a second), then the depth (:mod:`augkit.placement.prior`) and the viewpoint perturbation in
``+-max_perturb_deg`` as before: a fixed count of draws per try. The perturbation moves the
ray, not the heading: the viewpoints of the inserted cars stay the library's (+- the
perturbation), as the paper wants. A mesh whose viewpoint cannot meet any prior heading
inside the image's field of view (``theta`` out of the image for every prior heading, spread
and perturbation included) is not drawn in that frame; the manifest lists it.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from augkit.kitti import read_label, resolve_root

#: Label types whose headings make the prior (and whose positions make the labels placement prior).
VEHICLE_TYPES = ("Car", "Van", "Truck")


def heading_mod_pi(ry) -> np.ndarray:
    """Heading modulo 180 deg, in [0, pi)."""
    return np.mod(np.asarray(ry, dtype=np.float64), np.pi)


def wrap_half_pi(a) -> np.ndarray:
    """``a`` modulo pi, in [-pi/2, pi/2)."""
    return np.mod(np.asarray(a, dtype=np.float64) + np.pi / 2, np.pi) - np.pi / 2


def heading_difference_deg(a, b) -> np.ndarray:
    """|a - b| modulo 180 deg, in [0, 90] (degrees; ``a``, ``b`` in radians, broadcast)."""
    return np.degrees(np.abs(wrap_half_pi(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))))


@dataclass(frozen=True, eq=False)
class DatasetVehicles:
    """The labelled vehicles of every label file of a KITTI root (bottom centres, headings)."""

    azimuth: np.ndarray
    """(N,) ``atan2(x, z)`` of each vehicle, rad."""
    depth: np.ndarray
    """(N,) depth ``z``, m."""
    heading: np.ndarray
    """(N,) ``rotation_y`` modulo pi, rad."""
    n_files: int
    sha256: str
    """16 hex digits over the vehicles read (for render_config.json)."""

    @staticmethod
    def from_root(root) -> "DatasetVehicles":
        """Read ``label_2/*.txt`` of ``root`` (every file: the prior does not depend on which
        frames a run or shard does). A bad file raises ``KittiFormatError`` naming it."""
        lab_dir = Path(resolve_root(root)) / "label_2"
        az, z, h = [], [], []
        files = sorted(lab_dir.glob("*.txt"))
        for f in files:
            lab = read_label(f)
            k = np.isin(lab.type, VEHICLE_TYPES) & (lab.location[:, 2] > 0)
            if k.any():
                loc = lab.location[k]
                az.append(np.arctan2(loc[:, 0], loc[:, 2]))
                z.append(loc[:, 2])
                h.append(heading_mod_pi(lab.rotation_y[k]))
        cat = lambda a: np.concatenate(a) if a else np.zeros(0)
        A, Z, Hd = cat(az), cat(z), cat(h)
        digest = hashlib.sha256(np.round(np.stack([A, Z, Hd]) if len(A) else np.zeros((3, 0)), 6).tobytes())
        digest.update(str(len(files)).encode())
        return DatasetVehicles(A, Z, Hd, len(files), digest.hexdigest()[:16])

    def __len__(self) -> int:
        return len(self.heading)


@dataclass(frozen=True, eq=False)
class MeshHeadings:
    """What one try of a mesh draws from: candidate headings (mod pi) and their cumulative weights."""

    heading: np.ndarray
    cum_weight: np.ndarray
    spread: float
    """Half-width of the uniform spread around a drawn heading, rad."""


@dataclass(frozen=True, eq=False)
class HeadingPrior:
    """The heading prior of one frame (see the module docstring)."""

    source: str
    """``labels`` or ``dataset``."""
    heading: np.ndarray
    """(K,) prior headings modulo pi, rad."""
    azimuth: np.ndarray
    """(K,) azimuth of each prior vehicle (weights of the ``dataset`` source), rad."""
    spread: float
    """Half-width of the spread around a prior heading, rad."""
    perturb: float
    """Largest viewpoint perturbation, rad (moves the ray)."""
    fov: tuple[float, float]
    """(lo, hi) azimuth ``atan2(x, z)`` of the image's field of view, rad."""
    sigma: float = math.radians(10.0)
    """Gaussian width of the ``dataset`` source's position weights, rad."""

    def for_mesh(self, alpha: float) -> MeshHeadings | None:
        """The prior headings a mesh of viewpoint ``alpha`` can take somewhere in the image
        (with their weights), or None when it can take none."""
        theta = wrap_half_pi(self.heading - alpha)  # the ray azimuth of each prior heading
        slack = self.spread + self.perturb
        ok = (theta >= self.fov[0] - slack) & (theta <= self.fov[1] + slack)
        if not ok.any():
            return None
        if self.source == "dataset":
            w = np.exp(-0.5 * (wrap_half_pi(theta - self.azimuth) / self.sigma) ** 2) * ok
            if w.sum() < 1e-12:
                w = ok.astype(np.float64)
        else:
            w = ok.astype(np.float64)
        idx = np.flatnonzero(w > 0)
        cum = np.cumsum(w[idx])
        return MeshHeadings(self.heading[idx], cum / cum[-1], self.spread)

    def to_json(self) -> dict:
        out = {"source": self.source, "n": int(len(self.heading)), "spread_deg": round(math.degrees(self.spread), 3)}
        if self.source == "labels":
            out["headings_deg"] = [round(float(v), 2) for v in np.degrees(self.heading)]
        return out


def frame_heading_prior(
    mode: str,
    labels,
    vehicles: DatasetVehicles | None,
    fov_rad: tuple[float, float],
    *,
    spread_deg: float,
    perturb_deg: float,
) -> HeadingPrior | None:
    """The heading prior of a frame for ``mode`` (``labels``, ``dataset`` or ``none``: None).

    ``labels``: the frame's vehicles, or the dataset's where it has none (or None when the
    dataset has none either: the frame then gets the paper's uniform rays, recorded).
    """
    if mode == "none":
        return None
    if mode not in ("labels", "dataset"):
        raise ValueError(f"heading prior must be 'labels', 'dataset' or 'none', got {mode!r}")
    kw = dict(spread=math.radians(spread_deg), perturb=math.radians(perturb_deg), fov=tuple(fov_rad))
    if mode == "labels":
        k = np.isin(labels.type, VEHICLE_TYPES)
        if k.any():
            loc = labels.location[k]
            return HeadingPrior("labels", heading_mod_pi(labels.rotation_y[k]), np.arctan2(loc[:, 0], loc[:, 2]), **kw)
    if vehicles is None or not len(vehicles):
        return None
    return HeadingPrior("dataset", vehicles.heading, vehicles.azimuth, **kw)
