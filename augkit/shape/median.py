r"""Geometric medians of latents on the unit hypersphere (Weiszfeld 1937; ROI-10D section 3.3).

Two variants:

``"riemannian"`` (default) — the *intrinsic* median, the point ``m`` on the sphere that
minimises the sum of great-circle distances ``sum_i w_i arccos(<m, x_i>)``. It is found by
the Riemannian Weiszfeld iteration of Fletcher, Venkatasubramanian & Joshi (NeuroImage
2009): with ``v_i = Log_m(x_i)`` (tangent vectors at ``m``)::

    m <- Exp_m( sum_i (w_i / |v_i|) v_i  /  sum_i (w_i / |v_i|) )

It converges when the points lie in an open hemisphere (the training latents do).

``"extrinsic"`` — the Euclidean Weiszfeld median of the points in R^d, then projected back
onto the sphere: minimises ``sum_i w_i |m' - x_i|`` over ``m'`` in R^d, returns
``m' / |m'|``. Cheaper to reason about, not a minimiser on the sphere itself.

Both are numpy-only. A data point that the iterate lands on is skipped in that step
(the modification of Vardi & Zhang 2000 in its simplest form), so the iteration never
divides by zero.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

_EPS = 1e-12


def _check(points: np.ndarray, weights) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(points, dtype=np.float64)
    if x.ndim != 2 or len(x) == 0 or x.shape[1] < 2:
        raise ValueError(f"points must be (N, d) with N >= 1 and d >= 2, got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("points contain NaN or inf")
    w = np.ones(len(x)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(x),) or (w < 0).any() or w.sum() <= 0:
        raise ValueError(f"weights must be (N,) non-negative with a positive sum, got shape {w.shape}")
    return x, w


def sphere_log(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Log map of the unit sphere at ``m`` (d,) of points ``x`` (N, d): (N, d) tangent vectors.

    Their norms are the great-circle distances ``arccos(<m, x_i>)``.
    """
    c = np.clip(x @ m, -1.0, 1.0)
    perp = x - c[:, None] * m
    n = np.linalg.norm(perp, axis=1)
    theta = np.arccos(c)
    scale = np.where(n > _EPS, theta / np.maximum(n, _EPS), 0.0)
    return perp * scale[:, None]


def sphere_exp(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Exp map of the unit sphere at ``m`` (d,) of one tangent vector ``v`` (d,): a unit (d,) vector."""
    t = np.linalg.norm(v)
    if t < _EPS:
        return m.copy()
    out = np.cos(t) * m + np.sin(t) * (v / t)
    return out / np.linalg.norm(out)


def geodesic_cost(m: np.ndarray, points: np.ndarray, weights=None) -> float:
    """``sum_i w_i arccos(<m, x_i>)`` for unit ``m`` (d,) and unit points (N, d)."""
    x, w = _check(points, weights)
    return float(w @ np.arccos(np.clip(x @ (m / np.linalg.norm(m)), -1.0, 1.0)))


def weiszfeld_sphere(
    points: np.ndarray,
    weights=None,
    *,
    method: Literal["riemannian", "extrinsic"] = "riemannian",
    max_iter: int = 1000,
    tol: float = 1e-12,
) -> np.ndarray:
    """Geometric median of unit vectors on the sphere (see the module docstring for ``method``).

    Parameters
    ----------
    points : (N, d) float — points on the unit sphere (they are renormalised first).
    weights : (N,) non-negative, or None for equal weights.
    method : ``"riemannian"`` (intrinsic, minimises the geodesic cost) or ``"extrinsic"``.
    max_iter, tol : stop after ``max_iter`` steps or when a step moves less than ``tol``.

    Returns
    -------
    (d,) float64 unit vector.
    """
    x, w = _check(points, weights)
    norms = np.linalg.norm(x, axis=1)
    if (norms < _EPS).any():
        raise ValueError("points must be non-zero vectors (they are projected onto the sphere)")
    x = x / norms[:, None]
    mean = w @ x
    if np.linalg.norm(mean) < 1e-9:
        raise ValueError("points are balanced around the origin; their median on the sphere is not defined")
    if method == "extrinsic":
        m = mean / w.sum()
        for _ in range(max_iter):
            d = np.linalg.norm(x - m, axis=1)
            keep = d > _EPS
            if not keep.any():
                break
            coef = w[keep] / d[keep]
            new = coef @ x[keep] / coef.sum()
            step = np.linalg.norm(new - m)
            m = new
            if step < tol:
                break
        if np.linalg.norm(m) < _EPS:
            raise ValueError("the Euclidean median lies at the origin; cannot project it onto the sphere")
        return m / np.linalg.norm(m)
    if method != "riemannian":
        raise ValueError(f"method must be 'riemannian' or 'extrinsic', got {method!r}")
    m = mean / np.linalg.norm(mean)
    for _ in range(max_iter):
        v = sphere_log(m, x)
        d = np.linalg.norm(v, axis=1)
        keep = d > 1e-10
        if not keep.any():
            break
        coef = w[keep] / d[keep]
        step = coef @ v[keep] / coef.sum()
        m = sphere_exp(m, step)
        if np.linalg.norm(step) < tol:
            break
    return m
