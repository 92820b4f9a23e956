"""Preview of one annotated frame: fitted silhouettes over the masks, and a bird's-eye view.

Top: the image, each instance's mask tinted in its colour and the fitted shape's silhouette
outlined (white when ``quality.ok``, red otherwise), its label line and points-to-surface
distance written above its box. Bottom: bird's-eye view (x right, z up the page,
scaled to span the fitted cars) of the scan in grey, each car's points in its colour, the label box in grey and the
fitted mesh's footprint outline in its colour.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from augkit.geometry import box_to_corners, points_in_boxes, yaw_to_matrix
from augkit.io import atomic_path
from augkit.kitti import load_frame
from augkit.shape.mesh import mesh_silhouette

_COLOURS = [
    (230, 25, 75),
    (60, 180, 75),
    (255, 225, 25),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
    (240, 50, 230),
    (210, 245, 60),
    (250, 190, 212),
]


def draw_preview(
    root, frame_id: str, fits, out_png: str | Path, px_per_m: float | None = None, depth_m: float | None = None
) -> None:
    """Write the preview PNG of one frame (atomically).

    The bird's-eye view spans the fitted cars (plus 5 m) unless ``px_per_m`` / ``depth_m`` are given.
    """
    frame = load_frame(root, frame_id)
    img = frame.image[:, :, ::-1].copy()
    W, H = frame.image_size
    over = img.copy()
    for n, f in enumerate(fits):
        col = _COLOURS[f.record["label_index"] % len(_COLOURS)][::-1]
        if f.mask is not None:
            over[f.mask] = col
    img = cv2.addWeighted(img, 0.55, over, 0.45, 0)
    for f in fits:
        ok = f.record["quality"]["ok"]
        if f.mesh is not None:
            sil = mesh_silhouette(f.mesh, f.box, frame.calib.P2, (W, H)).astype(np.uint8)
            cs, _ = cv2.findContours(sil, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(img, cs, -1, (255, 255, 255) if ok else (0, 0, 255), 2)
        x1, y1 = frame.labels.bbox[f.record["label_index"]][:2]
        p2s = f.record["points_to_surface_m"]
        txt = f"#{f.record['label_index']} " + ("" if p2s is None else f"{100 * p2s:.1f}cm")
        cv2.putText(
            img, txt, (int(x1), max(12, int(y1) - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
        )
    xs = [float(f.box[0]) for f in fits] or [0.0]
    far = max([float(f.box[2]) for f in fits] or [40.0])
    x0 = 0.5 * (min(xs) + max(xs))
    depth_m = depth_m or min(80.0, far + 6.0)
    px_per_m = px_per_m or float(np.clip(min(W / (max(xs) - min(xs) + 14), 600 / depth_m), 4, 40))
    bh = int(depth_m * px_per_m)
    bev = np.zeros((bh, W, 3), np.uint8)

    def to_px(x, z):
        return np.stack([W / 2 + (x - x0) * px_per_m, bh - 1 - z * px_per_m], -1)

    if frame.points_velo is not None:
        p = frame.calib.velo_to_rect(frame.points_velo)
        q = np.rint(to_px(p[:, 0], p[:, 2])).astype(np.int64)
        ok = (q[:, 0] >= 0) & (q[:, 0] < W) & (q[:, 1] >= 0) & (q[:, 1] < bh)
        bev[q[ok, 1], q[ok, 0]] = (90, 90, 90)

        for f in fits:
            col = _COLOURS[f.record["label_index"] % len(_COLOURS)][::-1]
            ins = points_in_boxes(p, f.box, margin=0.1)
            qq = q[ins & ok]
            for u, v in qq:
                cv2.circle(bev, (int(u), int(v)), 1, col, -1)
    for f in fits:
        col = _COLOURS[f.record["label_index"] % len(_COLOURS)][::-1]
        c = box_to_corners(f.box)[:4]
        cv2.polylines(bev, [np.rint(to_px(c[:, 0], c[:, 2])).astype(np.int32)], True, (160, 160, 160), 1)
        if f.mesh is not None:
            v = np.asarray(f.mesh.vertices) @ yaw_to_matrix(f.box[6]).T + f.box[:3]
            hull = cv2.convexHull(np.rint(to_px(v[:, 0], v[:, 2]) * 4).astype(np.int32))
            cv2.polylines(bev, [hull], True, col, 1, cv2.LINE_AA, shift=2)
    cv2.putText(
        bev,
        f"{frame_id}: BEV 0-{depth_m:.0f} m ({px_per_m:.0f} px/m): scan grey, label boxes grey, "
        "fitted footprints coloured",
        (8, 18),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        (220, 220, 220),
        1,
        cv2.LINE_AA,
    )
    out = np.concatenate([img, bev], 0)
    with atomic_path(out_png) as tmp:
        cv2.imwrite(str(tmp), out, [cv2.IMWRITE_PNG_COMPRESSION, 9])
