"""Compositing rendered cars into a KITTI frame: exact depth test, 1-pixel soft edge, masks.

All functions are numpy (+ OpenCV) and work in the image's pixel grid (pixel centres at
integer coordinates). A new car's pixel is **visible** when the car's rendered surface is
nearer than the scene's at that pixel. The scene's depth counts only where the scene point
stands more than ``clearance_m`` above the road plane: the road never hides a car standing
on it (dense depth completed from sparse LIDAR rows can be off by a metre on the road at
20 m, which would otherwise eat the bottom rows of every car).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from augkit.geometry import (
    box_dims_lhw,
    box_extents,
    box_to_corners,
    points_in_boxes,
    project,
    ray_box_slabs,
    split_P,
    yaw_to_matrix,
)
from augkit.placement import GroundPlane


def occluder_map(scene_depth, ground: GroundPlane | None, P2, *, clearance_m: float = 0.25) -> np.ndarray:
    """Depth of what can hide a new car, per pixel (computed once per frame).

    Parameters
    ----------
    scene_depth : (H, W) float32 metres (0 = unknown) or None (nothing known: nothing hides).
    ground : the road plane, or None (every known scene point may hide).
    P2 : (3, 4).
    clearance_m : scene points this close above the road (or below it) are road.

    Returns
    -------
    (H, W) float32 — the scene depth where the scene point stands above the road, ``inf``
    elsewhere (road, unknown).
    """
    if scene_depth is None:
        return None
    d = np.asarray(scene_depth, dtype=np.float32)
    occ = np.where(d > 0, d, np.float32(np.inf))  # float32 already: no copy
    if ground is None:
        return occ
    # Rows without depth are inf whatever their height: compute the band from the first row
    # with depth down (completed LIDAR leaves the top third of the image unknown).
    rows = np.flatnonzero(d.any(1))
    if not len(rows):
        return occ
    r0 = int(rows[0])
    d, occ_all = d[r0:], occ
    occ = occ_all[r0:]
    H, W = d.shape
    K, t2 = split_P(P2)
    # Height above the road of the back-projected pixel, without forming the points:
    # X = d K^-1 [u, v, 1] - t2, height = n . X + offset (linear in u and v for each row).
    Kinv = np.linalg.inv(K)
    n = np.asarray(ground.normal)
    a = n @ Kinv  # (3,): height = d (a0 u + a1 v + a2) - n . t2 + offset
    u = np.arange(W, dtype=np.float32)[None, :]
    v = np.arange(r0, r0 + H, dtype=np.float32)[:, None]
    ray = (a[0] * u + a[1] * v + a[2]).astype(np.float32)
    height = d * ray + np.float32(ground.offset - n @ t2)
    np.copyto(occ, np.float32(np.inf), where=height <= clearance_m)
    return occ_all


def visible_instances(instance, depth, occ_depth, window=(slice(None), slice(None))) -> np.ndarray:
    """(H, W) int32 — ``instance`` where the rendered surface is in front of the occluders
    (``occ_depth`` from :func:`occluder_map`; None: nothing hides), else 0. Only ``window``
    (rows, cols slices; the render's window) is looked at: outside it ``instance`` is 0."""
    if occ_depth is None:
        return instance.astype(np.int32)
    out = np.zeros(instance.shape, np.int32)
    i = instance[window]
    out[window] = np.where((i > 0) & (depth[window] < occ_depth[window]), i, 0)
    return out


def grow_window(window, shape, px: int = 1) -> tuple[slice, slice]:
    """``window`` (rows, cols) grown by ``px`` on each side, clipped to ``shape``."""
    H, W = shape[:2]
    rs, cs = window
    r0, r1, _ = rs.indices(H)
    c0, c1, _ = cs.indices(W)
    return slice(max(0, r0 - px), min(H, r1 + px)), slice(max(0, c0 - px), min(W, c1 + px))


def blend_window(image, color, mask, window) -> np.ndarray:
    """``round(image (1 - alpha) + color alpha)`` as uint8 with a 1-pixel soft edge: alpha is 1
    inside ``mask``, the 3 x 3 mean of ``mask`` on its border pixels (4/9 .. 8/9), 0 outside —
    so no pixel outside the mask changes; at the image border the mask's edge is replicated (a
    car cut by the border stays opaque there). Computed on ``window`` grown by one pixel only
    (the rest of the image is copied).

    Parameters
    ----------
    image, color : (H, W, 3) uint8.
    mask : (H, W) bool — the cars' visible pixels, False outside ``window``.
    window : (rows, cols) slices.
    """
    import cv2

    out = image.copy()
    win = grow_window(window, mask.shape, 1)
    m = mask[win]
    if not m.any():
        return out
    a = cv2.blur(m.astype(np.float32), (3, 3), borderType=cv2.BORDER_REPLICATE)
    sel = m  # alpha is 0 outside the mask
    aw = a[sel][:, None]
    ow = out[win]
    ow[sel] = np.clip(np.rint(image[win][sel] * (1.0 - aw) + color[win][sel] * aw), 0, 255).astype(np.uint8)
    return out


def rect_slices(box2d, image_size) -> tuple[slice, slice] | None:
    """Row / column slices of the pixels whose centres lie in ``x1 y1 x2 y2`` (None if empty)."""
    W, H = image_size
    x1, y1 = int(max(0, np.ceil(box2d[0]))), int(max(0, np.ceil(box2d[1])))
    x2, y2 = int(min(W - 1, np.floor(box2d[2]))), int(min(H - 1, np.floor(box2d[3])))
    if x2 < x1 or y2 < y1:
        return None
    return slice(y1, y2 + 1), slice(x1, x2 + 1)


@dataclass(frozen=True, eq=False)
class Region:
    """A pixel set stored in its bounding window: ``sub`` (h, w) bool at rows ``rs``, columns ``cs``."""

    rs: slice
    cs: slice
    sub: np.ndarray
    filled: np.ndarray | None = None
    """(h, w) bool or None — the part of ``sub`` closed in between seen pixels (windows)."""

    @staticmethod
    def empty() -> "Region":
        return Region(slice(0, 0), slice(0, 0), np.zeros((0, 0), bool))

    @staticmethod
    def from_mask(mask) -> "Region":
        ys, xs = np.nonzero(mask)
        if not len(ys):
            return Region.empty()
        rs, cs = slice(int(ys.min()), int(ys.max()) + 1), slice(int(xs.min()), int(xs.max()) + 1)
        return Region(rs, cs, np.asarray(mask[rs, cs], bool))

    @property
    def count(self) -> int:
        return int(self.sub.sum())

    def hidden(self, covered) -> np.ndarray:
        """(h, w) bool — the region's pixels that ``covered`` (H, W) bool covers."""
        return self.sub & covered[self.rs, self.cs]


def real_object_region(box, box2d, scene_depth, ground, P2, image_size, *, margin_m=0.3, clearance_m=0.1) -> Region:
    """Estimated visible pixels of a labelled object: pixels of its 2D box whose scene point
    (from the depth map) lies inside its 3D box grown by ``margin_m`` and above the road; with
    no depth there, the pixels of its 2D box inside the projected 3D box's convex hull.

    Returns
    -------
    :class:`Region` (in the window of the 2D box).
    """
    import cv2

    W, H = image_size
    sl = rect_slices(box2d, image_size)
    if sl is None:
        return Region.empty()
    rs, cs = sl
    out = np.zeros((rs.stop - rs.start, cs.stop - cs.start), bool)
    if scene_depth is not None:
        d = scene_depth[rs, cs]
        vs, us = np.nonzero(d > 0)
        if len(vs):
            # Only pixels whose point lies within the grown box's z range can be inside it
            # (most of a 2D box is background): the same points, a fraction of the work.
            grown = np.asarray(box, dtype=np.float64).copy()
            grown[1] += margin_m
            grown[3:6] += 2 * margin_m
            zc = box_to_corners(grown)[:, 2]
            zz = d[vs, us].astype(np.float64) - float(np.asarray(P2, dtype=np.float64)[2, 3])  # X_z = d - t2_z
            sel = (zz >= zc.min() - 1e-3) & (zz <= zc.max() + 1e-3)
            vs, us = vs[sel], us[sel]
        if len(vs):
            X = pixels_to_points(us + cs.start, vs + rs.start, d[vs, us], P2)
            ok = points_in_boxes(X, box, margin=margin_m)
            if ground is not None:
                ok &= ground.height_of(X) > clearance_m
            if ok.any():
                out[vs[ok], us[ok]] = True
                closed = _enclosed(out)
                return Region(rs, cs, out | closed, closed & ~out)
    uv, z = project(box_to_corners(box), P2)
    if (z > 0.1).all():
        hull = cv2.convexHull(np.round(uv - [cs.start, rs.start]).astype(np.int32))
        poly = np.zeros(out.shape, np.uint8)
        cv2.fillConvexPoly(poly, hull, 1)
        out = poly > 0
    else:
        out[:] = True
    return Region(rs, cs, out)


def pixels_to_points(us, vs, depth, P2) -> np.ndarray:
    """(N, 3) rectified-frame points of pixels ``(us, vs)`` at ``depth`` (third row of ``P2 X``):
    ``X = depth K^-1 [u, v, 1] - t2``, without a linear solve per call (same as
    ``augkit.geometry.backproject`` for ``P2 = K [I | t2]``, to 1e-13 m).

    A measured fast path (no linear solve, no (N, 3) temporaries), kept beside ``backproject``
    and :func:`augkit.geometry.split_P` on purpose. Its last bits differ from
    ``backproject``'s, so swapping one for the other changes the occluder and mask bytes."""
    x, y, (t2x, t2y, t2z) = _rays(us, vs, P2)
    d = np.asarray(depth, dtype=np.float64)
    return np.stack([x * d - t2x, y * d - t2y, d - t2z], 1)


def _rays(us, vs, P2):
    """``x, y`` of ``K^-1 [u, v, 1]`` per pixel and the camera offset ``t2`` of ``P2 = K [I | t2]``."""
    P2 = np.asarray(P2, dtype=np.float64)
    K = P2[:, :3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    t2z = P2[2, 3]
    t2y = (P2[1, 3] - cy * t2z) / fy
    t2x = (P2[0, 3] - cx * t2z - K[0, 1] * t2y) / fx
    y = (np.asarray(vs, dtype=np.float64) - cy) / fy
    x = (np.asarray(us, dtype=np.float64) - cx - K[0, 1] * y) / fx
    return x, y, (t2x, t2y, t2z)


def _points_at_depths_1_and_2(us, vs, P2) -> tuple[np.ndarray, np.ndarray]:
    """``pixels_to_points(us, vs, 1)`` and ``pixels_to_points(us, vs, 2)`` (the same values:
    ``x * 1 = x`` and ``x * 2`` are exact) from one back-projection of the pixels."""
    x, y, (t2x, t2y, t2z) = _rays(us, vs, P2)
    X1 = np.empty((len(x), 3))
    X2 = np.empty((len(x), 3))
    np.subtract(x, t2x, out=X1[:, 0])
    np.subtract(y, t2y, out=X1[:, 1])
    X1[:, 2] = 1.0 - t2z
    np.multiply(x, 2.0, out=X2[:, 0])
    X2[:, 0] -= t2x
    np.multiply(y, 2.0, out=X2[:, 1])
    X2[:, 1] -= t2y
    X2[:, 2] = 2.0 - t2z
    return X1, X2


def _enclosed(m) -> np.ndarray:
    """Pixels lying between pixels of ``m`` both along their row and along their column: the
    windows of a car, which LIDAR sees through (its returns come from behind the glass)."""
    if not m.any():
        return m
    h, w = m.shape
    # Between the first and the last pixel of m in each row and in each column (the same set
    # as running maxima from both ends, from 4 argmax instead of 4 accumulations).
    first_c, last_c = m.argmax(1), w - 1 - m[:, ::-1].argmax(1)
    first_r, last_r = m.argmax(0), h - 1 - m[::-1].argmax(0)
    j, i = np.arange(w)[None, :], np.arange(h)[:, None]
    row = (j >= first_c[:, None]) & (j <= last_c[:, None]) & m.any(1)[:, None]
    col = (i >= first_r[None, :]) & (i <= last_r[None, :]) & m.any(0)[None, :]
    return row & col


def box_entry_depth(box, us, vs, P2) -> np.ndarray:
    """Depth (third row of ``P2 X``) where the rays of pixels ``(us, vs)`` enter the 3D box, NaN on a miss."""
    X1, X2 = _points_at_depths_1_and_2(us, vs, P2)
    R = yaw_to_matrix(box[6])
    o = (X1 - box[:3]) @ R
    d = (X2 - X1) @ R
    lo, hi = box_extents(box_dims_lhw(box))
    tn, tf = ray_box_slabs(o, d, lo, hi)
    hit = (tn <= tf) & (tf > 0)
    # depth is linear along the ray: 1 at t = 0, 2 at t = 1
    return np.where(hit, 1.0 + np.maximum(tn, 0.0), np.nan)


def add_object_occluders(occ, regions: dict, boxes, P2, box2d=None) -> None:
    """Make every labelled object hide what is behind it on its whole 2D box.

    LIDAR misses much of a real car: it sees through the glass (returns from behind the
    windows) and gets few or no returns from dark paint, and depth completion leaves holes
    there. So on every pixel of an object's 2D label box whose ray enters its 3D box, ``occ``
    (H, W) becomes ``min(occ, depth where the ray enters the box)``. A new car behind a real
    one is then never drawn through it; the price is that the box's empty corners (above a
    hood, beside the wheels) hide a little more than the car would. ``box2d`` (N, 4) are the
    label 2D boxes; without them, only the pixels closed in between seen ones
    (``Region.filled``) are used.
    """
    H, W = occ.shape
    for k, reg in regions.items():
        if box2d is not None:
            sl = rect_slices(box2d[k], (W, H))
            if sl is None:
                continue
            rs, cs = sl
            h, w = rs.stop - rs.start, cs.stop - cs.start
            vs, us = np.repeat(np.arange(rs.start, rs.stop), w), np.tile(np.arange(cs.start, cs.stop), h)
            z = box_entry_depth(np.asarray(boxes[k], dtype=np.float64), us, vs, P2).astype(np.float32)
            win = occ[rs, cs]
            np.fmin(win, z.reshape(h, w), out=win)  # NaN (a miss) leaves occ as it is
            continue
        if reg.filled is None:
            continue
        vs, us = np.nonzero(reg.filled)
        vs, us = vs + reg.rs.start, us + reg.cs.start
        if not len(vs):
            continue
        z = box_entry_depth(np.asarray(boxes[k], dtype=np.float64), us, vs, P2)
        ok = np.isfinite(z)
        occ[vs[ok], us[ok]] = np.minimum(occ[vs[ok], us[ok]], z[ok].astype(np.float32))


def instance_stats(vis, n: int, image_size, window=(slice(None), slice(None))) -> tuple[np.ndarray, np.ndarray]:
    """Pixel counts (n,) and boxes (n, 4) of ids 1..n of ``vis`` in one sweep (``vis`` is 0
    outside ``window``). A box is ``x1 y1 x2 y2``, the outer edges of the id's pixels (``min -
    0.5``, ``max + 0.5``: the unbiased estimate of the continuous silhouette's extent, since a
    pixel is drawn when its centre is covered), clipped to ``[0, W-1] x [0, H-1]`` as KITTI
    boxes are; NaN for an id with no pixel."""
    rs, cs = window
    r0 = rs.indices(vis.shape[0])[0]
    c0 = cs.indices(vis.shape[1])[0]
    sub = vis[window]
    ys, xs = np.nonzero(sub)
    ids = sub[ys, xs]
    ys, xs = ys + r0, xs + c0
    counts = np.bincount(ids, minlength=n + 1)[1 : n + 1]
    boxes = np.full((n, 4), np.nan)
    W, H = image_size
    for k in range(n):
        sel = ids == k + 1
        if sel.any():
            x, y = xs[sel], ys[sel]
            boxes[k] = [
                max(0.0, x.min() - 0.5),
                max(0.0, y.min() - 0.5),
                min(W - 1.0, x.max() + 0.5),
                min(H - 1.0, y.max() + 0.5),
            ]
    return counts, boxes


# --------------------------------------------------------------------------------------
# One frame's pixels (the composite side of augkit.augment.frame, which orchestrates)
# --------------------------------------------------------------------------------------
def scene_occlusion(
    labels, real, scene_depth, ground, P2, image_size, *, input_mask=None, clearance_m: float = 0.25
) -> tuple[dict, np.ndarray | None]:
    """What can hide a new car in a frame, computed once per frame: ``(regions, occ)``.

    ``regions``: label index -> :class:`Region`, the visible pixels of each labelled object
    ``real`` (from ``input_mask``, the frame's mask_2, when given, else
    :func:`real_object_region`). ``occ``: the occluder depth map (:func:`occluder_map`, with
    every labelled object hiding what is behind it on its 2D box, :func:`add_object_occluders`;
    without scene depth an all-``inf`` map the objects are drawn into), or None when there is
    neither scene depth nor a labelled object.
    """
    W, H = image_size
    if input_mask is not None:
        regions = {int(k): Region.from_mask(input_mask == k + 1) for k in real}
    else:
        regions = {
            int(k): real_object_region(labels.boxes[k], labels.bbox[k], scene_depth, ground, P2, (W, H)) for k in real
        }
    occ = occluder_map(scene_depth, ground, P2, clearance_m=clearance_m)
    if occ is None and len(real):
        # No scene depth (no scan, no depth_2): the labelled objects still hide what is behind them.
        occ = np.full((H, W), np.inf, np.float32)
    if occ is not None:
        add_object_occluders(occ, regions, labels.boxes, P2, box2d=labels.bbox)
    return regions, occ


@dataclass(frozen=True, eq=False)
class Visible:
    """The new cars' pixels in front of the scene, from one render (:func:`visible_cars`).

    ``ids`` (H, W) int32: ``j + 1`` on the visible pixels of car ``j``, 0 elsewhere (and
    outside ``window``, the render's window); ``covered`` ``ids > 0``; ``counts`` (n,) and
    ``boxes`` (n, 4) each car's visible pixel count and box (:func:`instance_stats`).
    """

    ids: np.ndarray
    covered: np.ndarray
    counts: np.ndarray
    boxes: np.ndarray
    window: tuple


def visible_cars(layers, occ, n: int, image_size) -> Visible:
    """The depth test of a render of ``n`` cars (``layers``: ``instance``, ``depth``, ``window``)
    against the occluder map ``occ`` (None: nothing hides), with the cars' pixel statistics."""
    ids = visible_instances(layers.instance, layers.depth, occ, layers.window)
    counts, boxes = instance_stats(ids, n, image_size, layers.window)
    return Visible(ids, ids > 0, counts, boxes, layers.window)


def fill_noise(image, boxes, rng: np.random.Generator) -> np.ndarray:
    """A copy of ``image`` (H, W, 3) uint8 with the pixels of each 2D box (in order) replaced by
    uniform noise drawn from ``rng`` (DontCare regions, ``--dontcare-noise``)."""
    out = image.copy()
    size = (image.shape[1], image.shape[0])
    for b in boxes:
        sl = rect_slices(b, size)
        if sl is not None:
            out[sl] = rng.integers(0, 256, size=out[sl].shape, dtype=np.uint8)
    return out


def composite_depth(scene_depth, cars: Visible, car_depth) -> np.ndarray:
    """(H, W) float32 depth of the augmented frame: the scene's (0 = unknown; all 0 without
    one) with the rendered depth ``car_depth`` on the cars' visible pixels."""
    H, W = cars.ids.shape
    depth = np.zeros((H, W), np.float32) if scene_depth is None else np.array(scene_depth, np.float32)
    win = cars.window
    cw = cars.covered[win]
    depth[win][cw] = car_depth[win][cw]
    return depth


def frame_mask(
    labels,
    scene_depth,
    ground,
    P2,
    image_size,
    *,
    input_mask=None,
    regions=None,
    cars: Visible | None = None,
    car_id_offset: int = 0,
) -> np.ndarray:
    """mask_2 of a frame, (H, W) int32 with ``k + 1`` on the visible pixels of label line ``k``.

    The labelled objects' pixels are ``input_mask``'s when given, else their estimated regions
    (``regions`` where it has one, else :func:`real_object_region`; far objects first, so
    nearer ones win where estimates overlap), minus the new cars' visible pixels (``cars``;
    None: no new car), where car ``j`` takes ``car_id_offset + j + 1``.
    """
    W, H = image_size
    covered = np.zeros((H, W), bool) if cars is None else cars.covered
    if input_mask is not None:
        mask = np.where(covered, 0, input_mask).astype(np.int32)
    else:
        mask = np.zeros((H, W), np.int32)
        order = [k for k in np.argsort(-labels.location[:, 2], kind="stable") if labels.type[k] != "DontCare"]
        for k in order:  # far first, so nearer objects win where estimates overlap
            if regions is not None and k in regions:
                reg = regions[k]
            else:
                reg = real_object_region(labels.boxes[k], labels.bbox[k], scene_depth, ground, P2, (W, H))
            win = mask[reg.rs, reg.cs]
            win[reg.sub & ~covered[reg.rs, reg.cs]] = k + 1
    if cars is not None:
        win = cars.window
        cw = cars.covered[win]
        mask[win][cw] = cars.ids[win][cw] + car_id_offset
    return mask


def box_after_hiding(box2d, hidden_by_new, image_size) -> np.ndarray:
    """2D box of a labelled object once new cars cover ``hidden_by_new`` (H, W) bool: sides whose
    edge pixels are all covered move inwards to the first uncovered pixel's outer edge."""
    sl = rect_slices(box2d, image_size)
    if sl is None:
        return np.asarray(box2d, dtype=np.float64)
    rs, cs = sl
    free = ~hidden_by_new[rs, cs]
    if not free.any():
        return np.asarray(box2d, dtype=np.float64)
    cols, rows = np.nonzero(free.any(0))[0], np.nonzero(free.any(1))[0]
    b = np.asarray(box2d, dtype=np.float64).copy()
    if cols[0] > 0:
        b[0] = cs.start + cols[0] - 0.5
    if cols[-1] < free.shape[1] - 1:
        b[2] = cs.start + cols[-1] + 0.5
    if rows[0] > 0:
        b[1] = rs.start + rows[0] - 0.5
    if rows[-1] < free.shape[0] - 1:
        b[3] = rs.start + rows[-1] + 0.5
    return b
