"""Greedy search from every median: never worse than the medians, deterministic, finds a known shape."""

from dataclasses import replace

import numpy as np
import pytest

from augkit.annotate.objective import FitConfig, build_problem
from augkit.annotate.search import greedy_search, refine_gradient
from augkit.shape.mesh import chamfer_distance, tsdf_to_mesh

FAST = FitConfig(outer=3, inner_rounds=6, rounds=5)


def _problem(space, target, cfg):
    dims = np.array([4.2, 1.5, 1.8])
    mesh = tsdf_to_mesh(space.decode_tsdf(target)[0], space.grid, dims)
    pts = np.asarray(mesh.vertices)[::4]
    box = np.array([0.0, 1.6, 10.0, dims[1], dims[2], dims[0], 0.4])
    origin = np.array([0.0, -0.08, -0.27])
    o_obj = origin - box[:3]
    return (
        build_problem(box, pts, o_obj, np.zeros((0, 3)), None, None, np.eye(3, 4), np.zeros(4), space.grid, cfg),
        mesh,
        dims,
    )


@pytest.mark.parametrize("mode", ["linearised", "plain"])
def test_search_recovers_a_known_shape_and_is_deterministic(space, mode):
    # A training latent far from the overall median, its whole surface as points.
    all_ = space.medians["all"]
    target = space.latents[int(np.argmin(space.latents @ all_))]
    cfg = replace(FAST, search=mode, w_prior=0.05)
    prob, mesh, dims = _problem(space, target, cfg)
    res = greedy_search(prob, space, dict(space.medians), np.random.default_rng(0))
    assert res.objective <= min(res.start_objectives.values())
    assert res.objective < res.start_objectives["all"]
    assert abs(np.linalg.norm(res.latent) - 1) < 1e-9
    fit = chamfer_distance(tsdf_to_mesh(res.tsdf, space.grid, dims), mesh, 1500)
    med = chamfer_distance(tsdf_to_mesh(space.decode_tsdf(all_)[0], space.grid, dims), mesh, 1500)
    assert fit < med
    again = greedy_search(prob, space, dict(space.medians), np.random.default_rng(0))
    np.testing.assert_array_equal(res.latent, again.latent)
    assert res.n_decodes == again.n_decodes
    if mode == "linearised":
        assert res.n_decodes < 120


def test_refine_never_makes_the_fit_worse(space):
    target = space.latents[0]
    prob, _, _ = _problem(space, target, FAST)
    res = greedy_search(prob, space, dict(space.medians), np.random.default_rng(1))
    ref = refine_gradient(prob, space, res, space.medians[res.start], steps=3)
    assert ref.objective <= res.objective
