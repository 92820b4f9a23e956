"""One try's draws (augkit.placement.prior): a fixed count per setting, and the labels prior
puts the ray where the dataset's vehicles stand.

Planted bugs each test was run against and failed on, then reverted: an extra draw in the
heading branch (the spread drawn with ``rng.uniform(size=2)[0]``): test_a_try_draws_a_fixed_count;
the labels prior's azimuth jitter of +-2 rad instead of +-2 deg (``sigma_z`` for ``sigma_az``):
test_labels_prior_draws_where_vehicles_stand.
"""

import math

import numpy as np
import pytest

from augkit.placement import (
    DatasetVehicles,
    GroundPlane,
    MeshChoice,
    PlacementConfig,
    PositionPrior,
    draw_placement,
    frame_heading_prior,
)
from tests.conftest import KITTI_ROOT


@pytest.fixture(scope="module")
def setup(frames):
    f = frames["000008"]
    v = DatasetVehicles.from_root(KITTI_ROOT)
    fov = (-0.7, 0.7)
    hp = frame_heading_prior("labels", f.labels, v, fov, spread_deg=5.0, perturb_deg=10.0)
    mesh = MeshChoice(0, "m.glb", np.array([4.0, 1.5, 1.7]), -1.6)
    return f, v, hp.for_mesh(mesh.alpha), mesh, GroundPlane((0.0, -1.0, 0.0), 1.65, "height")


@pytest.mark.parametrize(
    "heading,position,count", [(False, False, 3), (True, False, 4), (False, True, 4), (True, True, 5)]
)
def test_a_try_draws_a_fixed_count(setup, heading, position, count):
    f, v, mh, mesh, ground = setup
    pos = PositionPrior.from_vehicles(v) if position else None
    for seed in range(20):
        rng = np.random.default_rng(seed)
        draw_placement(
            mesh,
            ground,
            f.calib.P2,
            f.image_size,
            PlacementConfig(),
            rng=rng,
            heading=mh if heading else None,
            heading_source="labels",
            position=pos,
        )
        ref = np.random.default_rng(seed)
        ref.uniform(size=count)
        assert rng.uniform() == ref.uniform(), (heading, position, seed)


def test_labels_prior_draws_where_vehicles_stand(setup):
    f, v, mh, mesh, ground = setup
    pos = PositionPrior.from_vehicles(v)
    rng = np.random.default_rng(0)
    for with_heading in (False, True):
        for _ in range(200):
            p = draw_placement(
                mesh,
                ground,
                f.calib.P2,
                f.image_size,
                PlacementConfig(),
                rng=rng,
                heading=mh if with_heading else None,
                heading_source="labels",
                position=pos,
            )
            x, z = p.box[0], p.box[2]
            az = math.atan2(x, z)
            # within the kernel of a vehicle: +-2 m in depth (+ label rounding) ...
            near_z = np.abs(v.depth - z) <= 2.0 + 0.006
            assert near_z.any(), (x, z)
            if not with_heading:  # ... and +-2 deg in azimuth (rounding of x and z: < 0.05 deg here)
                assert (near_z & (np.abs(v.azimuth - az) <= math.radians(2.05))).any(), (x, z)
