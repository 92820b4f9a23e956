r"""Measure a real car mesh in the terms of the parametric family (:class:`~augkit.shape.parametric.CarParams`).

Used to calibrate ``assets_spec/parametric_cars.json`` against real CAD cars (the ApolloScape
models in ``../shared``, locally): only the per-class percentiles of these measures enter the
repository, never a model or a per-model number.

All measures are taken on a mesh in the canonical frame (x forward, y down, z left, origin at
the bottom centre of its body box: :func:`augkit.shape.assets.body_box`), metres, with the box
``(l, h, w)`` (``w`` without mirrors):

* wheels: vertices within 3 % of the height of the ground on the outer quarters of the width,
  split at ``x = 0``; their x mid-ranges are the axles -> ``wheelbase_frac`` and
  ``front_overhang_share``; the chord of the tyre 10 cm above the ground gives its radius.
* ``ground_clearance``: the lowest vertex on the outer sides (``|z| > 0.4 w``) within 15 % of
  the length of the middle between the axles — the sills, the body's lower edge the TSDF sees.
* side profile: the highest of 40,000 area-uniform surface samples in each of 60 slices along
  x, fitted (least squares, 7 starts) with the family's own profile model (``_profiles``),
  which gives hood / windscreen / rear window / deck lengths and nose / hood / cowl / deck /
  tail heights; ``prof_rms`` is the fit's rms residual over the height.
* ``tumblehome``: width of the top 7 % over ``w``; ``plan_end_frac``: width of the end 3 % of
  the length (between 20 % and 55 % of the height) over ``w``; ``belt_height_frac``: the
  lowest height above 45 % where the body is narrower than 93 % of ``w``.
* mirrors: ``mirror_width`` = how far they stick out a side past the body, ``mirror_x_frac`` =
  their mean x over the length.
"""

from __future__ import annotations

import numpy as np

from augkit.shape.mesh import sample_surface

PROFILE_PARAMS = (
    "hood_frac",
    "windshield_frac",
    "rear_window_frac",
    "deck_frac",
    "nose_height_frac",
    "hood_front_height_frac",
    "cowl_height_frac",
    "deck_height_frac",
    "tail_height_frac",
)
_LO = (0.12, 0.08, 0.04, 0.02, 0.25, 0.35, 0.5, 0.45, 0.3)
_HI = (0.35, 0.25, 0.30, 0.25, 0.7, 0.8, 0.85, 0.95, 0.85)


def measure_car(mesh, dims_lhw, width_mirrors: float | None = None) -> dict[str, float] | None:
    """Proportions of one canonical car mesh (see the module docstring); None when no wheels are found.

    Parameters
    ----------
    mesh : trimesh.Trimesh — canonical frame, metres, centred on its body box.
    dims_lhw : (3,) float — the body box (l, h, w), metres.
    width_mirrors : float, optional — full width with mirrors (default: the mesh's z extent).
    """
    from scipy.optimize import least_squares

    from augkit.shape.parametric import CarParams, _profiles

    L, H, W = (float(v) for v in dims_lhw)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    x, hgt, z = v[:, 0], -v[:, 1], v[:, 2]
    wm = float(np.ptp(z)) if width_mirrors is None else float(width_mirrors)
    ground = (hgt < 0.03 * H) & (np.abs(z) > 0.25 * W)
    xf, xr = x[ground & (x > 0)], x[ground & (x < 0)]
    if len(xf) == 0 or len(xr) == 0:
        return None
    xfc, xrc = 0.5 * (xf.min() + xf.max()), 0.5 * (xr.min() + xr.max())
    wb = xfc - xrc
    radii = []
    h0 = 0.10
    for xc in (xfc, xrc):
        s = (hgt < h0) & (np.abs(x - xc) < 0.5) & (np.abs(z) > 0.25 * W)
        c = 0.5 * np.ptp(x[s])
        radii.append((c * c + h0 * h0) / (2 * h0))
    sill = (np.abs(x - 0.5 * (xfc + xrc)) < 0.15 * L) & (np.abs(z) > 0.4 * W)
    out = {
        "wheelbase_frac": wb / L,
        "front_overhang_share": (L / 2 - xfc) / (L - wb),
        "wheel_radius": float(np.mean(radii)),
        "ground_clearance": float(hgt[sill].min()) if sill.any() else np.nan,
    }

    pts = sample_surface(mesh, 40000, np.random.default_rng(0))
    sx, sh = pts[:, 0], -pts[:, 1]
    edges = np.linspace(-L / 2, L / 2, 61)
    xc = 0.5 * (edges[1:] + edges[:-1])
    top = np.array(
        [
            sh[(sx >= a) & (sx < b)].max() if ((sx >= a) & (sx < b)).any() else np.nan
            for a, b in zip(edges[:-1], edges[1:])
        ]
    )
    ok = np.isfinite(top)

    def residual(p):
        try:
            t = _profiles(CarParams(length=L, height=H, width=W, **dict(zip(PROFILE_PARAMS, p))))[0]
        except Exception:  # a draw with no roof: a flat penalty
            return np.ones(int(ok.sum()))
        return (t(xc[ok]) - top[ok]) / H

    rng = np.random.default_rng(0)
    best = least_squares(residual, [0.22, 0.15, 0.12, 0.12, 0.45, 0.56, 0.66, 0.69, 0.5], bounds=(_LO, _HI))
    for _ in range(6):
        f = least_squares(residual, rng.uniform(_LO, _HI), bounds=(_LO, _HI))
        if f.cost < best.cost:
            best = f
    out.update(zip(PROFILE_PARAMS, map(float, best.x)))
    out["prof_rms"] = float(np.sqrt(np.mean(best.fun**2)))

    roof = hgt > 0.93 * H
    out["tumblehome"] = float(np.ptp(z[roof]) / W)
    ends = (np.abs(x) > 0.47 * L) & (hgt > 0.2 * H) & (hgt < 0.55 * H)
    out["plan_end_frac"] = float(np.ptp(z[ends]) / W) if ends.any() else np.nan
    out["belt_height_frac"] = np.nan
    hb = np.linspace(0.45, 1.0, 23)
    for a, b in zip(hb[:-1], hb[1:]):
        s = (hgt >= a * H) & (hgt < b * H) & (np.abs(z) <= W / 2 + 0.005)
        if s.any() and np.ptp(z[s]) < 0.93 * W:
            out["belt_height_frac"] = float(a)
            break
    beyond = np.abs(z) > W / 2 + 0.02
    out["mirror_width"] = 0.5 * (wm - W)
    out["mirror_x_frac"] = float(x[beyond].mean() / L) if beyond.any() else np.nan
    return out


def class_percentiles(measures: list[dict], classes, q=(10, 50, 90)) -> dict[str, dict[str, list[float]]]:
    """``{class: {measure: [p10, p50, p90]}}`` over the cars of each class (NaNs left out)."""
    classes = np.asarray(classes)
    out: dict[str, dict[str, list[float]]] = {}
    for c in sorted(set(classes)):
        rows = [m for m, k in zip(measures, classes) if k == c and m is not None]
        out[c] = {}
        for key in rows[0]:
            a = np.array([r[key] for r in rows], dtype=np.float64)
            a = a[np.isfinite(a)]
            if len(a):
                out[c][key] = [float(np.percentile(a, p)) for p in q]
    return out
