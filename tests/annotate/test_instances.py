"""LIDAR evidence per instance: points in the box, ground removed, occlusion by nearer points."""

import numpy as np

from augkit.annotate.instances import ExtractConfig, extract_instances, ground_plane, height_above
from augkit.geometry import points_in_boxes, project, rect_to_velo
from augkit.kitti import Labels


def _cars(frame):
    return [i for i in range(len(frame.labels)) if frame.labels.type[i] == "Car"]


def test_points_inside_box_and_above_ground(frames):
    f = frames["000008"]
    cfg = ExtractConfig()
    ev = extract_instances(f.points_velo, f.calib, f.labels, f.image_size, _cars(f), cfg)
    plane = ground_plane(f.calib.velo_to_rect(f.points_velo))
    assert plane is not None and abs(plane[1]) > 0.99  # roughly horizontal, y-down frame
    for k, e in ev.items():
        b = f.labels.boxes[k]
        assert points_in_boxes(e.points_cam, b, margin=cfg.box_margin + 1e-9).all()
        assert (height_above(plane, e.points_cam) >= cfg.ground_clearance).all()
        assert (e.points_obj[:, 1] < -cfg.ground_clearance).all()
        # Object frame round trip: X_cam = R_y(ry) X_obj + t.
        from augkit.geometry import yaw_to_matrix

        np.testing.assert_allclose(e.points_obj @ yaw_to_matrix(b[6]).T + b[:3], e.points_cam, atol=1e-9)
    # The 1.6 m-high car 8 m away has many points; most of them are seen by the camera.
    assert len(ev[1].points_cam) > 500 and ev[1].visible.mean() > 0.9


def test_ground_points_are_removed(frames):
    f = frames["000008"]
    pts = f.calib.velo_to_rect(f.points_velo)
    k = 1
    raw = points_in_boxes(pts, f.labels.boxes[k], margin=0.1)
    ev = extract_instances(f.points_velo, f.calib, f.labels, f.image_size, [k])[k]
    low = raw & (pts[:, 1] > f.labels.location[k, 1] - 0.05)  # within 5 cm of the box bottom
    assert low.sum() > 10 and len(ev.points_cam) < raw.sum() - low.sum() + 1


def test_points_behind_a_nearer_object_are_hidden(frames):
    """Synthetic scan: a wall of points of a near box in front of part of a far box."""
    f = frames["000008"]
    near = [0.0, 1.6, 8.0, 1.5, 1.6, 4.0, 0.0]
    far = [0.0, 1.6, 16.0, 1.5, 1.6, 4.0, 0.0]
    labels = Labels(
        np.array(["Car", "Car"]),
        np.zeros(2),
        np.zeros(2, np.int64),
        np.zeros(2),
        np.array([[500.0, 150, 700, 250], [550, 160, 650, 220]]),
        np.array([near[3:6], far[3:6]]),
        np.array([near[:3], far[:3]]),
        np.zeros(2),
    )
    g = np.mgrid[-1.5:1.5:0.05, 0.3:1.3:0.05]
    xs, ys = g[0].ravel(), g[1].ravel()
    wall_near = np.c_[xs * 0.5, ys, np.full(len(xs), 8.0 - 0.7)]  # front face of the near box, |x| < 0.75
    wall_far = np.c_[xs, ys, np.full(len(xs), 16.0 - 0.7)]  # |x| < 1.5
    pts_rect = np.concatenate([wall_near, wall_far])
    velo = np.c_[rect_to_velo(pts_rect, f.calib.Tr_velo_to_cam, f.calib.R0_rect), np.zeros(len(pts_rect))]
    ev = extract_instances(velo.astype(np.float32), f.calib, labels, f.image_size, [0, 1])
    e = ev[1]
    # In the image: far points well inside the near wall's pixel extent are hidden, far ones are not.
    uv_near, _ = project(wall_near, f.calib.P2)
    lo, hi = uv_near.min(0), uv_near.max(0)
    uv, _ = project(e.points_cam, f.calib.P2)
    behind = ((uv > lo + 5) & (uv < hi - 5)).all(1)
    clear = ((uv < lo - 10) | (uv > hi + 10)).any(1)
    assert behind.sum() > 30 and clear.sum() > 30
    assert not e.visible[behind].any()
    assert e.visible[clear].all()
    assert ev[0].visible.all()


def test_no_scan_gives_empty_evidence(frames):
    f = frames["000008"]
    ev = extract_instances(None, f.calib, f.labels, f.image_size, [0, 1])
    assert set(ev) == {0, 1} and all(len(e.points_obj) == 0 for e in ev.values())
