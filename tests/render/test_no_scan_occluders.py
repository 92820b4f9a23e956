"""Labelled objects hide what is behind them on a frame without a velodyne scan.

Bug (issue 17): with ``--ground-height`` and no scan there was no scene depth, so no
occluder map, so ``add_object_occluders`` never ran: a new car placed behind a real car was
drawn over it and the real car was then marked as hidden by it. Planted bug these tests
catch: ``prepare_scene`` building no occluder map without scene depth (the old code) -- the
new car shows through the real car and the real car's occlusion is raised.

Reference: KITTI's own label of the real car (its 3D box and 2D box, as written in
``data/kitti/partial/training/label_2/000007.txt``); which pixels it covers is computed
here by intersecting each pixel's ray with that box (slab test written in this file), not
with augkit's ``box_entry_depth``.
"""

import numpy as np
import pytest

from tests.conftest import KITTI_PARTIAL

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def meshlib(tmp_path_factory):
    from augkit.lab.toy_meshlib import make_test_library

    return make_test_library(tmp_path_factory.mktemp("meshlib"), 2)


def _rays_hit_box(box, us, vs, P2):
    """True where the camera ray through pixel centre (u, v) meets the KITTI 3D box
    (x, y, z bottom centre, h, w, l, ry): slab test in the box frame."""
    K, t = P2[:, :3], P2[:, 3]
    c = -np.linalg.solve(K, t)  # camera centre in the rectified frame
    d = np.linalg.solve(K, np.stack([us, vs, np.ones_like(us)]).astype(np.float64)).T
    x, y, z, h, w, l, ry = box
    cr, sr = np.cos(ry), np.sin(ry)
    R = np.array([[cr, 0, sr], [0, 1, 0], [-sr, 0, cr]])  # object -> camera (KITTI ry about y)
    o = (c - [x, y, z]) @ R
    dd = d @ R
    lo, hi = np.array([-l / 2, -h, -w / 2]), np.array([l / 2, 0.0, w / 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / dd, (hi - o) / dd
    tn = np.nanmax(np.minimum(t1, t2), axis=1)
    tf = np.nanmin(np.maximum(t1, t2), axis=1)
    return (tn <= tf) & (tf > 0)


def test_car_behind_labelled_car_hidden_without_scan(meshlib, renderer):
    from augkit.augment import AugmentConfig, Augmenter, FrameInputs, augment_frame
    from augkit.augment.dataset import frame_rng
    from augkit.augment.meshlib import MeshLibrary
    from augkit.kitti import load_frame
    from augkit.placement import GroundPlane, make_placement

    f = load_frame(KITTI_PARTIAL, "000007")
    assert f.points_velo is None  # the condition of the bug: no scan, no scene depth
    lib = MeshLibrary(meshlib)
    g = GroundPlane.from_height(1.65)
    k = 0  # the car 25 m ahead in the middle of the image
    x, _, z = f.labels.location[k]
    s = (z + 8.0) / z
    p = make_placement(lib.choice(0), x * s, z + 8.0, 0.3, g, f.calib.P2, f.image_size)  # 8 m behind it
    renderer.resize(*f.image_size)
    full = renderer.render([(lib.mesh(0), p.T_cam_from_obj)], f.calib.P2).instance == 1
    x1, y1, x2, y2 = f.labels.bbox[k]
    vs, us = np.mgrid[0 : f.image_size[1], 0 : f.image_size[0]]
    in2d = (us >= x1) & (us <= x2) & (vs >= y1) & (vs <= y2)
    behind = full & in2d
    behind[behind] = _rays_hit_box(f.labels.boxes[k], us[behind], vs[behind], f.calib.P2)
    assert behind.sum() > 300  # the new car lies behind the real one in the image
    res = augment_frame(
        FrameInputs(f, None, "none"),
        Augmenter(AugmentConfig(ground_height=1.65), lib, renderer),
        rng=frame_rng(0, "000007"),
        placements=[p],
    )
    car = res.record["cars"][0]
    vis = res.mask == car["label_index"] + 1
    assert not vis[behind].any()  # nowhere drawn over the real car
    assert (res.image[behind] == f.image[behind]).all()
    assert car["occluded"] >= 1 and vis.sum() < full.sum()
    # The real car is not hidden by it: its label line is as written. (Its estimated region
    # without depth is the projected box's hull drawn on rounded corners, which takes in a
    # few edge pixels the rays miss: at most 2 % of it may count as "hidden", no level change.)
    upd = {u["label_index"]: u for u in res.record["updated_labels"]}
    assert k not in upd or (upd[k]["occluded"] == [0, 0] and upd[k]["hidden_px"] < 0.02 * upd[k]["visible_px_before"])
    assert res.label_text.splitlines()[k] == f.path("label_2").read_text().splitlines()[k]
