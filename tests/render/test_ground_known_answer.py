"""The road plane render places cars on, against a known answer: a simulated HDL-64E scan
(augkit.lab.lidar_sim, 2 cm range noise, the bundled 000008 calib) of a flat road at a known
camera height, three parked cars and a 15 cm kerb slab, then tilted by a known pitch and
roll. The fitted plane must recover the height to 1 cm and the normal to 0.1 deg.

Planted bugs this catches (each run once through a pytest plugin patching
``augkit.geometry.planes.fit_plane_lstsq``, then dropped): the least-squares offset's sign
flipped (``n @ c``: refused as implausible, camera height -1.65 m); the normal taken from
the second-smallest singular vector (off by one: tilt 90 deg); a 2 cm bias on the offset
(1.670 for 1.650).
"""

import numpy as np
import pytest
import trimesh

from augkit.lab.lidar_sim import scan
from augkit.placement import fit_ground_plane


def _box(center, extents):
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return m


def _rot(pitch_deg, roll_deg):
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return Rz @ Rx


@pytest.mark.parametrize("height, pitch, roll", [(1.65, 0.0, 0.0), (1.90, 1.5, -1.0), (1.45, -2.0, 2.5)])
def test_ground_plane_of_a_simulated_scan(frames, height, pitch, roll):
    f = frames["000008"]
    gy = height  # the road: y = height in the camera frame (y down), camera at the origin
    cars = [_box([-3.5, gy - 0.75, z], [1.8, 1.5, 4.2]) for z in (9.0, 16.0, 24.0)]
    kerb = _box([6.5, gy - 0.075, 20.0], [3.0, 0.15, 30.0])  # a sidewalk to the right
    pts, hid = scan([*cars, kerb], f.calib, gy, np.random.default_rng(0))
    p = f.calib.velo_to_rect(pts[:, :3])
    assert (hid == -1).sum() > 5000 and (hid >= 0).sum() > 1000
    R = _rot(pitch, roll)
    p = p @ R.T  # the whole scene turned about the camera: the road plane is n . X + d = 0
    n_true, d_true = R @ np.array([0.0, -1.0, 0.0]), height
    g = fit_ground_plane(p, rng=np.random.default_rng(1))  # no boxes excluded: RANSAC alone
    n = np.asarray(g.normal)
    angle = np.degrees(np.arccos(np.clip(n @ n_true, -1, 1)))
    assert angle < 0.1, angle
    assert abs(g.offset - d_true) < 0.01, (g.offset, d_true)
    assert g.rms_m < 0.03  # 2 cm range noise
