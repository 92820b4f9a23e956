"""Derived instance masks: LIDAR seeds, GrabCut refinement, nearer objects first."""

import numpy as np

from augkit.annotate.instances import extract_instances
from augkit.annotate.segment import MaskConfig, depth_order, derive_masks, lidar_mask, occluder_pixels


def _derive(f, cfg=MaskConfig()):
    real = [i for i in range(len(f.labels)) if f.labels.type[i] != "DontCare"]
    ev = extract_instances(f.points_velo, f.calib, f.labels, f.image_size, real)
    order = depth_order(f.labels, real)
    return ev, order, derive_masks(f.image, f.calib, f.labels, ev, order, cfg)


def test_masks_disjoint_inside_boxes_and_deterministic(frames):
    f = frames["000008"]
    ev, order, masks = _derive(f)
    assert order[0] == 0 and order[1] == 2  # the truncated cars at 3.7 m and 6.2 m are nearest
    H, W = f.image.shape[:2]
    total = np.zeros((H, W), int)
    for k, (m, src) in masks.items():
        assert src in ("lidar", "lidar+image", "none")
        if m is None:
            continue
        total += m
        x1, y1, x2, y2 = f.labels.bbox[k]
        ys, xs = np.nonzero(m)
        assert (
            xs.min() >= np.floor(x1)
            and xs.max() <= np.ceil(x2)
            and ys.min() >= np.floor(y1)
            and ys.max() <= np.ceil(y2)
        )
        # Every seen point of the object lands in its mask or in a nearer object's: >= 99.5 %
        # (measured 99.87-100 %; GrabCut may drop a point on the outline). Planted bug this
        # catches: masks derived farthest first (the order reversed: car 0 keeps 99.08 %).
        pts = ev[k].points_cam[ev[k].visible]
        if len(pts):
            from augkit.geometry import project

            pix = np.rint(project(pts, f.calib.P2)[0]).astype(int)
            pix = pix[(pix[:, 0] >= 0) & (pix[:, 0] < W) & (pix[:, 1] >= 0) & (pix[:, 1] < H)]
            occ = occluder_pixels(masks, order, k, (H, W))
            assert (m | occ)[pix[:, 1], pix[:, 0]].mean() >= 0.995, k
    assert total.max() == 1
    assert sum(m is not None for m, _ in masks.values()) >= 5
    assert any(src == "lidar+image" for _, src in masks.values())
    _, _, again = _derive(f)
    for k in masks:
        a, b = masks[k][0], again[k][0]
        assert (a is None and b is None) or (a == b).all()


def test_nearer_objects_pixels_are_never_the_cars(frames):
    f = frames["000008"]
    ev, order, masks = _derive(f)
    for k in order:
        m = masks[k][0]
        if m is None:
            continue
        occ = occluder_pixels(masks, order, k, m.shape)
        assert not (m & occ).any()
    # Car 3 (14 m) sits behind the 2D boxes of nearer cars only partly; its occluders are the nearer masks.
    occ3 = occluder_pixels(masks, order, 3, f.image.shape[:2])
    assert occ3.sum() == sum(masks[j][0].sum() for j in order[: order.index(3)] if masks[j][0] is not None)


def test_lidar_mask_covers_the_points_and_fills_windows(frames):
    f = frames["000008"]
    ev, _, _ = _derive(f, MaskConfig(grabcut=False))
    e = ev[1]
    m = lidar_mask(e.points_cam[e.visible], f.calib.P2, f.labels.bbox[1], f.image_size, MaskConfig())
    from augkit.geometry import project

    uv, _ = project(e.points_cam[e.visible], f.calib.P2)
    pix = np.rint(uv).astype(int)
    assert m[pix[:, 1], pix[:, 0]].mean() > 0.99
    # Filled: the mask's area is close to its convex hull's (glass gives no returns; holes are filled).
    import cv2

    hull = cv2.convexHull(np.argwhere(m)[:, ::-1].astype(np.int32))
    assert m.sum() > 0.8 * cv2.contourArea(hull)
