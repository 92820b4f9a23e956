"""max_magnification: a car's texture is never drawn more than that much larger than it was seen."""

import numpy as np
import pytest

from augkit.placement import GroundPlane, MeshChoice, PlacementConfig, check_placement, sample_placement
from tests.placement.conftest import empty_scene_checks


def _tries(f, mesh, cfg, n=400):
    ground = GroundPlane((0.0, -1.0, 0.0), 1.65, "height")
    rng = np.random.default_rng(0)
    return [sample_placement(mesh, ground, f.calib.P2, f.image_size, cfg, rng=rng) for _ in range(n)]


def test_sampling_respects_the_source_depth(frames):
    f = frames["000004"]
    mesh = MeshChoice(0, "m.glb", np.array([4.0, 1.5, 1.7]), 1.6, source_depth=40.0)
    z = np.array([p.box[2] for p in _tries(f, mesh, PlacementConfig(max_magnification=2.0))])
    assert z.min() >= 20.0 - 0.005 and z.max() <= 45.0
    z_free = np.array([p.box[2] for p in _tries(f, mesh, PlacementConfig(max_magnification=None))])
    assert z_free.min() < 10.0  # without the limit the near range is drawn (the test can fail)
    unknown = MeshChoice(0, "m.glb", np.array([4.0, 1.5, 1.7]), 1.6)  # no source box: no limit
    assert min(p.box[2] for p in _tries(f, unknown, PlacementConfig())) < 10.0


def test_a_mesh_too_far_for_the_range_is_rejected_with_its_reason(frames):
    f = frames["000004"]
    cfg = PlacementConfig(max_magnification=1.5)
    mesh = MeshChoice(0, "m.glb", np.array([4.0, 1.5, 1.7]), 1.6, source_depth=80.0)  # nearest 53.3 m > 45
    p = _tries(f, mesh, cfg, 1)[0]
    why = check_placement(p, **empty_scene_checks(f, cfg))
    assert why.startswith("texture magnified") and "> 1.5x" in why and "80.0 m" in why, why


def test_bad_value():
    with pytest.raises(ValueError, match="max_magnification"):
        PlacementConfig(max_magnification=0.0)
