"""``augkit inspect``: the image with projected 3D label boxes and LIDAR points coloured by
depth, above a bird's-eye view of the points and boxes."""

from __future__ import annotations

import numpy as np

from augkit.geometry.boxes import box_to_corners, points_in_boxes
from augkit.geometry.camera import project
from augkit.geometry.conventions import BOX_EDGES
from augkit.kitti.dataset import Frame

#: BGR colours per class for drawing.
CLASS_COLORS = {
    "Car": (0, 200, 255),
    "Van": (0, 140, 255),
    "Truck": (0, 80, 255),
    "Pedestrian": (255, 80, 80),
    "Person_sitting": (255, 140, 80),
    "Cyclist": (80, 255, 80),
    "Tram": (200, 0, 200),
    "Misc": (160, 160, 160),
}


def _depth_colors(depth: np.ndarray, near: float = 2.0, far: float = 60.0) -> np.ndarray:
    import cv2

    t = np.clip((depth - near) / (far - near), 0, 1)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0]
    return lut[(255 * (1 - t)).astype(np.uint8)]  # near = red, far = blue


def render_inspect(
    frame: Frame, *, bev_range=(0.0, 80.0), bev_lateral=20.0, px_per_m: float | None = None
) -> np.ndarray:
    """Compose the inspection picture of a frame.

    Returns
    -------
    (H', W, 3) uint8 BGR — top: image with points and boxes; bottom: bird's-eye view
    (forward = right, left of the car = up), with a depth colour bar.
    """
    import cv2

    img = np.ascontiguousarray(frame.image[:, :, ::-1]).copy()
    W, H = frame.image_size
    labels = frame.labels
    keep = labels.type != "DontCare"
    objs = labels.select(keep)
    corners = box_to_corners(objs.boxes) if len(objs) else np.zeros((0, 8, 3))
    P2 = frame.calib.P2

    pts_rect = None
    if frame.points_velo is not None and len(frame.points_velo):
        pts_rect = frame.calib.velo_to_rect(frame.points_velo)
        uv, d = project(pts_rect, P2)
        vis = (d > 0.5) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
        order = np.argsort(-d[vis])  # far first, near drawn on top
        uvv, cols = uv[vis][order], _depth_colors(d[vis][order])
        for (u, v), c in zip(np.round(uvv).astype(int), cols):
            img[max(v - 1, 0) : v + 1, max(u - 1, 0) : u + 1] = c

    for i in range(len(objs)):
        col = CLASS_COLORS.get(str(objs.type[i]), (255, 255, 255))
        x1, y1, x2, y2 = objs.bbox[i]
        cv2.rectangle(
            img, (int(round(x1)), int(round(y1))), (int(round(x2)), int(round(y2))), (255, 255, 255), 1, cv2.LINE_AA
        )
        c = corners[i]
        dep = c @ P2[2, :3] + P2[2, 3]
        if (dep <= 0.1).any():
            continue  # boxes reaching behind the camera: skip the wireframe
        uv, _ = project(c, P2)
        for k, (a, b) in enumerate(BOX_EDGES):
            th = 2 if k in (0, 4, 8, 9) else 1  # front face thicker
            cv2.line(img, tuple(np.round(uv[a]).astype(int)), tuple(np.round(uv[b]).astype(int)), col, th, cv2.LINE_AA)
        # cross on the front face shows the heading
        f = uv[[0, 1, 5, 4]]
        cv2.line(img, tuple(np.round(f[0]).astype(int)), tuple(np.round(f[2]).astype(int)), col, 1, cv2.LINE_AA)
        cv2.line(img, tuple(np.round(f[1]).astype(int)), tuple(np.round(f[3]).astype(int)), col, 1, cv2.LINE_AA)

    # Bird's-eye view: z forward -> u right, x right -> v down (left is up).
    z0, z1 = bev_range
    s = px_per_m or W / (z1 - z0)
    bh = int(round(2 * bev_lateral * s))
    bev = np.full((bh, W, 3), 24, np.uint8)
    to_bev = lambda x, z: np.stack([(z - z0) * s, (x + bev_lateral) * s], -1)  # noqa: E731
    for zz in range(int(z0), int(z1) + 1, 10):
        u = int((zz - z0) * s)
        cv2.line(bev, (u, 0), (u, bh - 1), (60, 60, 60), 1)
        cv2.putText(bev, f"{zz} m", (u + 3, bh - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (150, 150, 150), 1, cv2.LINE_AA)
    cv2.line(bev, (0, bh // 2), (W - 1, bh // 2), (60, 60, 60), 1)
    if pts_rect is not None:
        m = (
            (pts_rect[:, 2] > z0)
            & (pts_rect[:, 2] < z1)
            & (np.abs(pts_rect[:, 0]) < bev_lateral)
            & (pts_rect[:, 1] > -3.0)
        )
        p = pts_rect[m]
        uvb = np.round(to_bev(p[:, 0], p[:, 2])).astype(int)
        cols = _depth_colors(p[:, 2])
        inside = points_in_boxes(p, objs.boxes).any(0) if len(objs) else np.zeros(len(p), bool)
        cols[~inside] = (cols[~inside] * 0.45).astype(np.uint8)
        bev[np.clip(uvb[:, 1], 0, bh - 1), np.clip(uvb[:, 0], 0, W - 1)] = cols
        ii = np.nonzero(inside)[0]
        for (u, v), c in zip(uvb[ii], cols[ii]):
            cv2.circle(bev, (int(u), int(v)), 1, tuple(int(x) for x in c), -1)
    for i in range(len(objs)):
        col = CLASS_COLORS.get(str(objs.type[i]), (255, 255, 255))
        c = corners[i][:4]
        q = np.round(to_bev(c[:, 0], c[:, 2])).astype(np.int32)
        cv2.polylines(bev, [q], True, col, 2, cv2.LINE_AA)
        cv2.line(bev, tuple(q[0]), tuple(q[1]), (255, 255, 255), 2, cv2.LINE_AA)  # front edge
        cv2.putText(bev, f"{objs.type[i]} {i}", tuple(q.max(0) + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4, col, 1, cv2.LINE_AA)
    cv2.putText(
        bev,
        "bird's-eye view (camera frame; forward ->, left ^); white edge = front; bright points lie in a box",
        (8, 16),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (220, 220, 220),
        1,
        cv2.LINE_AA,
    )
    # colour bar
    bar = _depth_colors(np.linspace(2, 60, 200))
    bev[24:34, W - 210 : W - 10] = bar[None]
    cv2.putText(bev, "2 m", (W - 240, 33), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (200, 200, 200), 1, cv2.LINE_AA)
    cv2.putText(bev, "60 m", (W - 40, 48), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (200, 200, 200), 1, cv2.LINE_AA)
    title = f"KITTI {frame.frame_id} | {W} x {H} px | {len(objs)} objects"
    cv2.putText(img, title, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, title, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([img, bev], 0)
