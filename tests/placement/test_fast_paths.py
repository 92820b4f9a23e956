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


def test_bev_overlap_decides_what_bev_iou_decides():
    """The separating-axis shortcut of check_placement gives argmax(bev_iou) when an IoU is
    > 0 and -1 otherwise, on random boxes, touching ones, contained and identical ones."""
    from augkit.geometry import bev_iou
    from augkit.placement.sampling import _bev_overlap

    rng = np.random.default_rng(3)
    n_hit = n_none = 0
    for trial in range(3000):
        B = int(rng.integers(1, 6))
        others = np.column_stack(
            [
                rng.uniform(-8, 8, B),
                np.full(B, 1.7),
                rng.uniform(5, 25, B),
                np.full(B, 1.5),
                rng.uniform(1.5, 2.5, B),
                rng.uniform(3.5, 5.5, B),
                rng.uniform(-np.pi, np.pi, B),
            ]
        )
        mine = np.array(
            [
                rng.uniform(-8, 8),
                1.7,
                rng.uniform(5, 25),
                1.5,
                rng.uniform(1.5, 2.5),
                rng.uniform(3.5, 5.5),
                rng.uniform(-np.pi, np.pi),
            ]
        )
        kind = trial % 4
        if kind == 1:  # axis-aligned neighbour exactly touching, or a hair apart / into it
            j = int(rng.integers(B))
            others[j, 6] = mine[6] = 0.0
            others[j, 2] = mine[2]
            others[j, 0] = mine[0] + (mine[5] + others[j, 5]) / 2 + rng.choice([0.0, 1e-9, -1e-9, 1e-3, -1e-3])
        elif kind == 2:  # identical or contained
            j = int(rng.integers(B))
            others[j] = mine
            if rng.random() < 0.5:
                others[j, 4:6] *= 0.5
        ov = bev_iou(mine[None], others)[0]
        want = int(np.argmax(ov)) if (ov > 0).any() else -1
        assert _bev_overlap(mine, others) == want, (mine, others)
        n_hit += want >= 0
        n_none += want < 0
    assert n_hit > 500 and n_none > 500


def _box2d_naive(c, P, image_size, near=0.1):
    """corners_to_box2d without its all-in-front shortcut (every edge clipped), one box."""
    from augkit.geometry import project
    from augkit.geometry.conventions import BOX_EDGES

    a, b = c[BOX_EDGES[:, 0]], c[BOX_EDGES[:, 1]]
    da, db = a @ P[2, :3] + P[2, 3], b @ P[2, :3] + P[2, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip((near - da) / (db - da), 0.0, 1.0)
    a2 = np.where((da < near)[:, None], a + s[:, None] * (b - a), a)
    b2 = np.where((db < near)[:, None], a + s[:, None] * (b - a), b)
    keep = ~((da < near) & (db < near))
    uv, _ = project(np.concatenate([a2, b2], 0), P)
    k2 = np.concatenate([keep, keep])
    box = np.concatenate([np.where(k2[:, None], uv, np.inf).min(0), np.where(k2[:, None], uv, -np.inf).max(0)])
    W, H = image_size
    cl = box.copy()
    cl[[0, 2]] = np.clip(box[[0, 2]], 0, W - 1)
    cl[[1, 3]] = np.clip(box[[1, 3]], 0, H - 1)
    area, carea = (box[2] - box[0]) * (box[3] - box[1]), (cl[2] - cl[0]) * (cl[3] - cl[1])
    if carea <= 0 or not keep.any():
        return np.full(4, np.nan), 1.0
    return cl, (1.0 - carea / area) if area > 0 else 1.0


def test_corners_to_box2d_equals_the_clipped_edges(frames):
    from augkit.geometry import box_to_corners, corners_to_box2d

    f = frames["000002"]
    rng = np.random.default_rng(5)
    boxes = np.column_stack(
        [
            rng.uniform(-15, 15, 400),
            rng.uniform(1.0, 2.0, 400),
            rng.uniform(-3, 45, 400),
            rng.uniform(1.3, 1.8, 400),
            rng.uniform(1.5, 2.0, 400),
            rng.uniform(3.5, 5.0, 400),
            rng.uniform(-np.pi, np.pi, 400),
        ]
    )
    n_front = 0
    for box in boxes:
        c = box_to_corners(box)
        got, trunc = corners_to_box2d(c, f.calib.P2, f.image_size)
        want, wtrunc = _box2d_naive(c, f.calib.P2, f.image_size)
        np.testing.assert_array_equal(got, want)
        assert trunc == wtrunc
        n_front += bool((c[:, 2] > 1).all())
    assert 100 < n_front < 390  # both paths taken
    allc = box_to_corners(boxes)
    got, trunc = corners_to_box2d(allc, f.calib.P2, f.image_size)  # (N, 8, 3): the same per box
    for k in (0, 1, 7, 100, 399):
        want, wtrunc = corners_to_box2d(allc[k], f.calib.P2, f.image_size)
        np.testing.assert_array_equal(got[k], want)
        assert trunc[k] == wtrunc
    front = (allc[..., 2] > 1).all(1)
    got_f, _ = corners_to_box2d(allc[front], f.calib.P2, f.image_size)  # all in front: the shortcut
    np.testing.assert_array_equal(got_f, got[front])


def test_occluder_map_equals_the_full_frame_computation(frames):
    from augkit.augment.composite import occluder_map
    from augkit.depth import complete_depth

    f = frames["000000"]
    d = complete_depth(f.calib.velo_to_rect(f.points_velo), f.calib.P2, f.image_size)
    ground = GroundPlane((0.02, -0.999, 0.03), 1.7, "lidar")
    got = occluder_map(d, ground, f.calib.P2, clearance_m=0.25)
    K = f.calib.P2[:, :3]
    t2 = np.linalg.solve(K, f.calib.P2[:, 3])
    a = np.asarray(ground.normal) @ np.linalg.inv(K)
    H, W = d.shape
    ray = (
        a[0] * np.arange(W, dtype=np.float32)[None, :] + a[1] * np.arange(H, dtype=np.float32)[:, None] + a[2]
    ).astype(np.float32)
    want = np.where(d > 0, d, np.inf).astype(np.float32)
    want[d * ray + np.float32(ground.offset - np.asarray(ground.normal) @ t2) <= 0.25] = np.inf
    assert np.isfinite(got).any() and not d[0].any()
    np.testing.assert_array_equal(got, want)


def test_enclosed_equals_running_maxima():
    from augkit.augment.composite import _enclosed

    rng = np.random.default_rng(2)
    for trial in range(300):
        h, w = int(rng.integers(1, 40)), int(rng.integers(1, 40))
        m = rng.random((h, w)) < rng.choice([0.01, 0.1, 0.5, 0.95])
        row = np.maximum.accumulate(m, 1) & np.maximum.accumulate(m[:, ::-1], 1)[:, ::-1]
        col = np.maximum.accumulate(m, 0) & np.maximum.accumulate(m[::-1], 0)[::-1]
        want = row & col if m.any() else m
        got = _enclosed(m)
        assert got.dtype == bool and got.shape == m.shape
        np.testing.assert_array_equal(got, want)
