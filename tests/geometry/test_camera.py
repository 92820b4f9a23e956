"""Camera geometry on the bundled frames: projection round trips, the scan in the image, label
boxes holding their LIDAR points, projected label boxes against KITTI's 2D boxes.

Planted bugs these tests catch (run once, reverted): ``velo_to_rect`` applying R0_rect
transposed (``q @ R0``: the round trip, the field of view and the points-in-boxes counts
fail); P0 or P3 instead of P2, or the box's y as its centre (checked inside
test_projected_box_matches_label_box)."""

import numpy as np

from augkit.geometry import (
    backproject,
    box_to_corners,
    corners_to_box2d,
    iou_2d,
    points_in_boxes,
    project,
    rect_to_velo,
    velo_to_rect,
)


def test_project_backproject_roundtrip(frames):
    f = frames["000008"]
    pts = f.calib.velo_to_rect(f.points_velo[:500])
    uv, d = project(pts, f.calib.P2)
    np.testing.assert_allclose(backproject(uv, d, f.calib.P2), pts, atol=1e-9)
    v = rect_to_velo(pts, f.calib.Tr_velo_to_cam, f.calib.R0_rect)
    np.testing.assert_allclose(v, f.points_velo[:500, :3], atol=1e-4)


def test_fov_reduced_scan_projects_into_image(frames):
    # PROVENANCE: 100 % of the 000008 scan projects into image_2.
    f = frames["000008"]
    uv, d = project(f.calib.velo_to_rect(f.points_velo), f.calib.P2)
    W, H = f.image_size
    inside = (d > 0) & (uv[:, 0] >= -1) & (uv[:, 0] <= W) & (uv[:, 1] >= -1) & (uv[:, 1] <= H)
    assert inside.mean() > 0.999


def test_every_car_box_contains_its_lidar_points(frames):
    # Counts from data/kitti/PROVENANCE.md, computed independently there.
    expected = {"000001": [9], "000002": [67], "000004": [77, 26], "000008": [1424, 1940, 878, 668, 53, 164]}
    for fid, counts in expected.items():
        f = frames[fid]
        cars = f.labels.select(f.labels.type == "Car")
        n = points_in_boxes(f.calib.velo_to_rect(f.points_velo), cars.boxes).sum(1)
        assert n.tolist() == counts
        # and a box moved 5 m sideways holds (almost) none of them
        moved = cars.boxes.copy()
        moved[:, 0] += 5
        assert (points_in_boxes(f.calib.velo_to_rect(f.points_velo), moved).sum(1) < np.maximum(n, 10)).all()


def test_projected_box_matches_label_box(frames):
    """KITTI's 2D boxes of unoccluded, untruncated cars are (annotator-drawn) boxes of the car
    in image_2: the label's 3D box projected with P2 must match them to IoU > 0.96 (measured
    0.965-0.981 on the 6 such cars of the bundled frames). Planted errors this bound catches,
    checked below on the same cars: projecting with P0 (the left grey camera: IoU 0.93-0.954),
    with P3 (0.57-0.72), the box's y taken as its centre instead of its bottom (~0.35)."""
    n = 0
    for f in frames.values():
        L = f.labels.select(f.labels.type == "Car")
        ok = (L.occluded == 0) & (L.truncated == 0)
        if not ok.any():
            continue
        L = L.select(ok)
        b2, trunc = corners_to_box2d(box_to_corners(L.boxes), f.calib.P2, f.image_size)
        ious = np.diag(iou_2d(b2, L.bbox))
        assert (ious > 0.96).all(), ious
        assert (trunc < 0.05).all()
        centred = L.boxes.copy()
        centred[:, 1] -= centred[:, 3] / 2
        for wrong in (
            corners_to_box2d(box_to_corners(L.boxes), f.calib.P0, f.image_size)[0],
            corners_to_box2d(box_to_corners(L.boxes), f.calib.P3, f.image_size)[0],
            corners_to_box2d(box_to_corners(centred), f.calib.P2, f.image_size)[0],
        ):
            assert (np.diag(iou_2d(wrong, L.bbox)) < 0.96).all()
        n += len(L)
    assert n >= 6


def test_truncated_box_behind_camera():
    P = np.array([[700.0, 0, 600, 0], [0, 700, 180, 0], [0, 0, 1, 0]])
    # A box straddling the camera plane: finite 2D box, clipped to the image, truncated.
    c = box_to_corners(np.array([2.0, 1.5, 1.0, 1.5, 1.8, 4.5, 0.0]))
    b, t = corners_to_box2d(c, P, (1242, 375))
    assert np.isfinite(b).all() and 0 < t < 1 and b[2] == 1241
    # Entirely behind: NaN, truncation 1.
    b, t = corners_to_box2d(box_to_corners(np.array([0.0, 1.5, -10.0, 1.5, 1.8, 4.5, 0.0])), P, (1242, 375))
    assert np.isnan(b).all() and t == 1.0


def test_velo_to_rect_shapes():
    import pytest

    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        velo_to_rect(np.zeros((4, 2)), np.eye(3, 4), np.eye(3))
