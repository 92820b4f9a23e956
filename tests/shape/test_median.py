"""Weiszfeld medians on the sphere against brute-force minimisers."""

import numpy as np
import pytest
from scipy.optimize import minimize

from augkit.shape.median import geodesic_cost, sphere_exp, sphere_log, weiszfeld_sphere


def cap_points(rng, n, d, spread=0.6):
    c = np.zeros(d)
    c[0] = 1.0
    x = c + spread * rng.normal(size=(n, d))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def fibonacci_sphere(n):
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], axis=1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_riemannian_median_beats_brute_force_on_s2(seed):
    rng = np.random.default_rng(seed)
    x = cap_points(rng, 25, 3)
    m = weiszfeld_sphere(x)
    cand = fibonacci_sphere(200_000)
    costs = np.arccos(np.clip(cand @ x.T, -1, 1)).sum(axis=1)
    best = cand[costs.argmin()]
    assert np.linalg.norm(m) == pytest.approx(1.0)
    assert geodesic_cost(m, x) <= costs.min() + 1e-9  # at least as good as the densest search
    assert np.arccos(np.clip(m @ best, -1, 1)) < 0.01  # and at the same place (grid step ~ 0.008 rad)


@pytest.mark.parametrize("d", [4, 6])
def test_riemannian_median_beats_multistart_optimiser_in_6d(d):
    rng = np.random.default_rng(d)
    x = cap_points(rng, 40, d, spread=0.5)
    w = rng.uniform(0.2, 2.0, len(x))
    m = weiszfeld_sphere(x, w)

    def cost(v):
        return geodesic_cost(v / np.linalg.norm(v), x, w)

    best = min(
        (minimize(cost, x0, method="Powell", options={"xtol": 1e-10, "ftol": 1e-13}) for x0 in x[:6]),
        key=lambda r: r.fun,
    )
    assert geodesic_cost(m, x, w) <= best.fun + 1e-7
    b = best.x / np.linalg.norm(best.x)
    assert np.arccos(np.clip(m @ b, -1, 1)) < 1e-3


def test_extrinsic_median_minimises_euclidean_cost_then_projects():
    rng = np.random.default_rng(5)
    x = cap_points(rng, 30, 6)
    m = weiszfeld_sphere(x, method="extrinsic")
    r = minimize(lambda v: np.linalg.norm(x - v, axis=1).sum(), x.mean(0), method="BFGS", options={"gtol": 1e-10})
    np.testing.assert_allclose(m, r.x / np.linalg.norm(r.x), atol=1e-4)


def test_median_of_one_point_and_of_symmetric_points():
    p = np.array([[0.0, 0.6, 0.8]])
    np.testing.assert_allclose(weiszfeld_sphere(p), p[0])
    # Symmetric about e0 -> the median is e0 (it even coincides with a data point).
    e = np.eye(4)
    x = np.stack([e[0], *(np.cos(0.3) * e[0] + s * np.sin(0.3) * e[k] for k in (1, 2) for s in (1, -1))])
    np.testing.assert_allclose(weiszfeld_sphere(x), e[0], atol=1e-9)


def test_log_exp_round_trip():
    rng = np.random.default_rng(3)
    m = cap_points(rng, 1, 6)[0]
    x = cap_points(rng, 10, 6)
    v = sphere_log(m, x)
    np.testing.assert_allclose(v @ m, 0, atol=1e-12)
    np.testing.assert_allclose(np.stack([sphere_exp(m, vi) for vi in v]), x, atol=1e-10)


def test_bad_input():
    with pytest.raises(ValueError, match=r"\(N, d\)"):
        weiszfeld_sphere(np.zeros(3))
    with pytest.raises(ValueError, match="balanced"):
        weiszfeld_sphere(np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
    with pytest.raises(ValueError, match="method"):
        weiszfeld_sphere(np.eye(3), method="mean")
    with pytest.raises(ValueError, match="weights"):
        weiszfeld_sphere(np.eye(3), weights=[1, -1, 1])
