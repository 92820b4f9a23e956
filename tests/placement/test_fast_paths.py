"""Fast paths of placement and scene preparation against their naive references, to the bit."""

import numpy as np

from augkit.augment.composite import box_entry_depth, pixels_to_points
from augkit.geometry import yaw_to_matrix
from augkit.placement import GroundPlane, PlacementConfig, sort_points


def test_sort_points_is_the_stable_sort_with_and_without_ties(frames):
    f = frames["000001"]
    pts = f.calib.velo_to_rect(f.points_velo)
    ground = GroundPlane((0.0, -1.0, 0.0), 1.65, "height")
    cfg = PlacementConfig()
    tied = np.concatenate([pts, pts[::7] + [0.0, 0.01, 0.0]])  # equal x, other y / z
    for p in (pts, tied, pts[:1], pts[:0]):
        got = sort_points(p, cfg, ground=ground, max_radius_m=2.6)
        # naive: the same filter, then a stable sort by x
        n = np.asarray(ground.normal)
        keep = (p[:, 2] > cfg.depth_range[0] - 5.0) & (p[:, 2] < cfg.depth_range[1] + 5.0)
        keep &= (p @ n + ground.offset) / -n[1] >= cfg.ground_clearance_m - 0.1 - 0.0 * (2.6 + 0.15) - 0.01
        q = p[keep]
        want = q[np.argsort(q[:, 0], kind="stable")]
        np.testing.assert_array_equal(got, want)
    assert (np.diff(sort_points(tied)[:, 0]) >= 0).all()


def test_box_entry_depth_equals_two_back_projections(frames):
    f = frames["000004"]
    P2 = f.calib.P2
    box = f.labels.boxes[0]
    vs, us = np.mgrid[150:260, 300:700]
    us, vs = us.ravel(), vs.ravel()
    got = box_entry_depth(box, us, vs, P2)
    # naive: the rays through depth 1 and 2, slab test with nanmax / nanmin
    X1 = pixels_to_points(us, vs, np.ones(len(us)), P2)
    X2 = pixels_to_points(us, vs, np.full(len(us), 2.0), P2)
    R = yaw_to_matrix(box[6])
    o, d = (X1 - box[:3]) @ R, (X2 - X1) @ R
    h, w, l = box[3:6]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (np.array([-l / 2, -h, -w / 2]) - o) / d, (np.array([l / 2, 0.0, w / 2]) - o) / d
    tn, tf = np.nanmax(np.minimum(t1, t2), 1), np.nanmin(np.maximum(t1, t2), 1)
    want = np.where((tn <= tf) & (tf > 0), 1.0 + np.maximum(tn, 0.0), np.nan)
    assert np.isfinite(got).sum() > 1000
    np.testing.assert_array_equal(got, want)


def test_yaw_to_matrix_equals_stacked_rows():
    rng = np.random.default_rng(0)
    for ry in (0.0, -0.0, 0.3, np.pi, rng.uniform(-7, 7, 50), rng.uniform(-7, 7, (4, 6)), np.zeros(0)):
        r = np.asarray(ry, dtype=np.float64)
        c, s, o, i = np.cos(r), np.sin(r), np.zeros_like(r), np.ones_like(r)
        want = np.stack([np.stack([c, o, s], -1), np.stack([o, i, o], -1), np.stack([-s, o, c], -1)], -2)
        got = yaw_to_matrix(ry)
        assert got.shape == want.shape and got.dtype == np.float64
        np.testing.assert_array_equal(got, want)
        assert (np.signbit(got) == np.signbit(want)).all()
