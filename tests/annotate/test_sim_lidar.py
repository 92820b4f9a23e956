"""The known-answer bench's sensors: simulated HDL-64E scan and pinhole render against analytic answers."""

import numpy as np
import trimesh

from augkit.lab.lidar_sim import Hdl64e, render, scan


def _box(center, extents):
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return m


def test_scan_hits_a_box_face_and_the_ground_exactly(frames):
    f = frames["000008"]
    origin = f.calib.velo_to_rect(np.zeros((1, 3)))[0]
    ground_y = origin[1] + 1.73
    box = _box([0.0, ground_y - 1.0, 15.0], [4.0, 2.0, 2.0])  # its front face is the plane z = 14
    pts, hid = scan([box], f.calib, ground_y, np.random.default_rng(0), Hdl64e(range_noise_m=0.0))
    p = f.calib.velo_to_rect(pts[:, :3])
    on_box = p[hid == 0]
    assert len(on_box) > 300
    # Every return on the box lies on its surface (the face toward the sensor, or its top).
    d_face = np.abs(on_box[:, 2] - 14.0)
    d_top = np.abs(on_box[:, 1] - (ground_y - 2.0))
    assert np.minimum(d_face, d_top).max() < 1e-6
    assert np.abs(p[hid == -1, 1] - ground_y).max() < 1e-6
    # 64 beams between +2 and -24.9 deg, 0.18 deg apart along a beam, 1.73 m above the ground.
    el = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
    assert el.max() <= 2.0 + 1e-6 and el.min() >= -24.9 - 1e-6
    assert len(np.unique(np.round(el[hid == -1], 3))) <= 64
    az = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
    steps = np.diff(np.unique(np.round(az / 0.18)))
    assert steps.min() == 1
    # Range noise: 2 cm by default.
    pts_n, hid_n = scan([box], f.calib, ground_y, np.random.default_rng(0))
    r0 = np.linalg.norm(pts[:, :3], axis=1)
    rn = np.linalg.norm(pts_n[:, :3], axis=1)
    assert len(r0) == len(rn) and 0.015 < np.std(rn - r0) < 0.025


def test_render_depth_and_instances(frames):
    f = frames["000008"]
    P2 = f.calib.P2
    near = _box([0.0, 0.0, 10.0], [2.0, 2.0, 2.0])  # front face at z = 9
    far = _box([0.5, 0.0, 20.0], [6.0, 3.0, 2.0])  # partly behind the near one
    depth, obj, shade = render([near, far], P2, f.image_size)
    t2z = np.linalg.solve(P2[:, :3], P2[:, 3])[2]
    assert np.allclose(depth[obj == 0], 9.0 + t2z, atol=1e-6)
    assert np.allclose(depth[obj == 1], 19.0 + t2z, atol=1e-6)
    # The near box's centre pixel is the near box; its projected square is where it should be.
    from augkit.geometry import project

    uv, _ = project(np.array([[0.0, 0.0, 9.0], [-0.99, -0.99, 9.0], [0.99, 0.99, 9.0]]), P2)
    c = np.rint(uv).astype(int)
    assert obj[c[0, 1], c[0, 0]] == 0 and obj[c[1, 1], c[1, 0]] == 0 and obj[c[2, 1], c[2, 0]] == 0
    assert (obj == 1).sum() > 0 and np.isinf(depth[obj == -1]).all()
    assert ((shade > 0.95) == (obj >= 0)).all()  # only the front faces are seen, nearly head-on
