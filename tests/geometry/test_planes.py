"""The one road-plane fitter (augkit.geometry.planes) against known answers: a synthetic road
plane of known normal and camera height (1 cm range noise, 30 % outliers: cars and a kerb
above it) must come back to 0.1 deg and 1 cm with both presets; the draws are the documented
ones (scoring subset, then the hypothesis triples), so a seed fixes the plane.

Planted bugs this catches (each run once, then reverted): the vertical refit's normal built
as ``[c0, +1, c1]`` (pointing down: the annotate cases fail); the total refit taking the
second-smallest singular vector (off by one: the render cases fail). Swapping the two draws
is not caught (the generator ends in the same state); the bitwise agreement with the two
fitters this one replaced was checked outside the suite (900 fits, commit message).
"""

import numpy as np
import pytest

from augkit.geometry.planes import ANNOTATE_GROUND, RENDER_GROUND, PlaneFitError, fit_road_plane


def _scene(height, pitch_deg, roll_deg, seed=0, n=6000, outliers=0.3):
    """Road points of the plane through ``y = height`` turned by pitch / roll about the camera,
    plus 30 % outliers 0.3 - 1.5 m above the road; (points, true normal)."""
    g = np.random.default_rng(seed)
    x, z = g.uniform(-15, 15, n), g.uniform(3, 35, n)
    y = np.full(n, height) + g.normal(0, 0.01, n)
    out = g.random(n) < outliers
    y[out] -= g.uniform(0.3, 1.5, out.sum())
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    R = Rz @ Rx
    return np.c_[x, y, z] @ R.T, R @ np.array([0.0, -1.0, 0.0])


@pytest.mark.parametrize("settings", [RENDER_GROUND, ANNOTATE_GROUND], ids=["render", "annotate"])
@pytest.mark.parametrize("height, pitch, roll", [(1.65, 0.0, 0.0), (1.9, 2.0, -1.5), (1.4, -3.0, 2.5)])
def test_known_plane_is_recovered(settings, height, pitch, roll):
    pts, n_true = _scene(height, pitch, roll)
    fit = fit_road_plane(pts, settings, rng=np.random.default_rng(1))
    angle = np.degrees(np.arccos(np.clip(fit.normal @ n_true, -1, 1)))
    assert angle < 0.1, angle
    assert abs(fit.offset - height) < 0.01, fit.offset
    assert fit.normal[1] < 0 and abs(np.linalg.norm(fit.normal) - 1) < 1e-12
    assert fit.n_inliers > 0.5 * len(pts) and fit.rms_m < 0.02


def test_presets_differ_where_their_stages_need():
    # A camera 4 m above the road: the render preset refuses it (cars would float), annotate's
    # plane only removes ground points and takes it.
    pts, _ = _scene(4.0, 0.0, 0.0, outliers=0.0)
    with pytest.raises(PlaneFitError, match="0 LIDAR points in the road region"):
        fit_road_plane(pts, RENDER_GROUND, rng=np.random.default_rng(0))
    fit = fit_road_plane(pts, ANNOTATE_GROUND, rng=np.random.default_rng(0))
    assert abs(fit.offset - 4.0) < 0.01
    with pytest.raises(PlaneFitError, match="road region"):
        fit_road_plane(pts[:40], ANNOTATE_GROUND, rng=np.random.default_rng(0))


def test_draws_are_the_documented_ones():
    pts, _ = _scene(1.65, 0.0, 0.0)
    s = RENDER_GROUND
    g = np.random.default_rng(7)
    fit_road_plane(pts, s, rng=g)
    ref = np.random.default_rng(7)
    cand = (
        (pts[:, 2] >= 3) & (pts[:, 2] <= 40) & (np.abs(pts[:, 0]) <= 20) & (pts[:, 1] >= 0.8) & (pts[:, 1] <= 3)
    ).sum()
    ref.choice(cand, s.max_score_points, replace=False)
    ref.integers(0, cand, size=(s.iterations, 3))
    assert g.bit_generator.state == ref.bit_generator.state
    a = fit_road_plane(pts, s, rng=np.random.default_rng(3))
    b = fit_road_plane(pts, s, rng=np.random.default_rng(3))
    assert a.normal.tobytes() == b.normal.tobytes() and a.offset == b.offset
