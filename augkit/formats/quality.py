r"""The quality verdict of a library mesh: one score in [0, 1] from what decides its use as a texture.

Each *term* maps one recorded figure of the mesh's index record (``docs/pipeline_formats.md``,
"MESHLIB/") linearly from 0 at its *bad* value to 1 at its *good* value (clipped); the
``score`` is the smallest term (a mesh is as good as its worst property). ``render`` draws a
mesh only when ``score >= --min-mesh-quality`` (default :data:`DEFAULT_GATE` = 0.5): at the
default a term fails exactly when its figure is on the bad side of the midpoint of its ramp,
the *threshold* column below. ``--min-mesh-quality 0`` draws every mesh (the old behaviour).

=====================  =========================================  =====  =====  ==========
term                   figure (index field)                       bad    good   threshold
=====================  =========================================  =====  =====  ==========
``resolution``         ``texels_per_m`` (image px per metre at     8      32    >= 20 px/m
                       the source depth: ``fy / z``)                            (z <= ~36 m)
``truncation``         ``truncation`` (measured)                   0.6    0.0   <= 0.3
``occlusion``          ``occluded`` (measured)                     0.8    0.2   <= 0.5
``seen``               ``coverage.filled``                         1.0    0.6   <= 0.8
``contamination``      ``contamination``                           0.6    0.2   <= 0.4
``fit_mask``           ``fit.mask_iou``                            0.3    0.7   >= 0.5
``fit_points``         ``fit.points_to_surface_m``                 0.2    0.04  <= 0.12 m
``fit_ok``             ``fit.ok`` (annotate-shapes' verdict)       false  true  true
=====================  =========================================  =====  =====  ==========

A figure that is null (no mask IoU without a mask, no points-to-surface without LIDAR) gives
no term. The ramps were set on the bundled frames (in-sample: ``bench/bench_meshes.py`` prints
every figure and verdict).
"""

from __future__ import annotations

import math

#: ``render``'s default ``--min-mesh-quality``.
DEFAULT_GATE = 0.5

#: (term, path of the figure in the index record, bad, good).
TERMS = (
    ("resolution", ("texels_per_m",), 8.0, 32.0),
    ("truncation", ("truncation",), 0.6, 0.0),
    ("occlusion", ("occluded",), 0.8, 0.2),
    ("seen", ("coverage", "filled"), 1.0, 0.6),
    ("contamination", ("contamination",), 0.6, 0.2),
    ("fit_mask", ("fit", "mask_iou"), 0.3, 0.7),
    ("fit_points", ("fit", "points_to_surface_m"), 0.2, 0.04),
    ("fit_ok", ("fit", "ok"), 0.0, 1.0),
)


def _get(rec: dict, path):
    v = rec
    for k in path:
        if not isinstance(v, dict) or k not in v:
            return None
        v = v[k]
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)) and math.isfinite(v):
        return float(v)
    return None


def grade(rec: dict) -> dict:
    """``{"score": float, "terms": {term: float}}`` of an index record's figures (rounded to 1e-4)."""
    terms = {}
    for name, path, bad, good in TERMS:
        v = _get(rec, path)
        if v is None:
            continue
        terms[name] = round(min(max((v - bad) / (good - bad), 0.0), 1.0), 4)
    return {"score": min(terms.values()) if terms else 1.0, "terms": terms}


def reasons(rec: dict, gate: float = DEFAULT_GATE) -> str:
    """Why a record fails ``gate``: its failing terms with their figures, e.g.
    ``"resolution 17.6 px/m < 20; occlusion 0.62 > 0.5"``; ``""`` when it passes."""
    q = rec.get("quality")
    if not isinstance(q, dict) or not isinstance(q.get("terms"), dict):
        return ""
    out = []
    for name, path, bad, good in TERMS:
        s = q["terms"].get(name)
        if not isinstance(s, (int, float)) or s >= gate:
            continue
        v = _get(rec, path)
        limit = bad + gate * (good - bad)
        unit = {"resolution": " px/m", "fit_points": " m"}.get(name, "")
        if name == "fit_ok":
            out.append("fit not ok")
        else:
            out.append(f"{name} {v:.3g}{unit} {'<' if good > bad else '>'} {limit:.3g}")
    return "; ".join(out)
