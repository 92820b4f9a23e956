"""KITTI's box of a car mesh: the body without its side mirrors (numpy only)."""

from __future__ import annotations

import numpy as np


def car_body_box(vertices) -> tuple[tuple[float, float, float], float, float]:
    """KITTI's box of a canonical car (x forward, y down, z left, origin at the AABB bottom
    centre, metres): its ``(l, h, w)``, the z centre of the body and the width with mirrors.

    KITTI label widths exclude the mirrors; CAD meshes (CC0, ApolloScape) include them, and
    they add up to 0.3 m. Mirrors are found per side: the vertices between 40 % and 95 % of
    the height that stick out more than 1 cm past the widest point of the lower body (below
    45 % of the height), kept only within 0.25 m along x of the outermost one (a mirror is
    short; a wide shoulder runs the car's length), and only when they reach at least 2 cm
    past everything else on that side.

    Returns
    -------
    dims_lhw : (l, h, w) float
        Length and height of the whole car, width of the body without mirrors, metres.
    z_centre : float
        z of the body box's centre (the car's mirrors may make the AABB's centre another).
    width_mirrors : float
        Full width with the mirrors (the AABB's z extent), metres; equals ``w`` without mirrors.
    """
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    H = hi[1] - lo[1]
    hf = (hi[1] - v[:, 1]) / H  # height above the ground, fraction of H
    lower = hf < 0.45
    if not lower.any():
        lower = np.ones(len(v), bool)
    keep = np.ones(len(v), bool)
    for side, bound in ((1.0, v[lower, 2].max()), (-1.0, v[lower, 2].min())):
        s = side * v[:, 2]
        cand = (hf >= 0.4) & (hf <= 0.95) & (s > side * bound + 0.01)
        if not cand.any():
            continue
        tip = np.argmax(np.where(cand, s, -np.inf))
        mirror = cand & (np.abs(v[:, 0] - v[tip, 0]) < 0.25)
        rest = s[~mirror].max()
        if s[tip] - rest >= 0.02:
            keep &= ~mirror
    zlo, zhi = v[keep, 2].min(), v[keep, 2].max()
    return (float(hi[0] - lo[0]), float(H), float(zhi - zlo)), float(0.5 * (zlo + zhi)), float(hi[2] - lo[2])
