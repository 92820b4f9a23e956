r"""Instance masks of a frame: given (``mask_2`` PNG) or derived from the LIDAR and the image.

Derivation, per labelled object, nearest first (distance of the 3D box centre):

1. *lidar*: the object's seen points (:class:`~augkit.annotate.instances.InstanceEvidence`
   ``visible``) projected with ``P2``, each drawn as an ellipse the size of the scan's
   angular spacing (HDL-64E: ~0.4 deg between beams, ~0.18 deg along a beam), closed
   morphologically and hole-filled (glass gives no returns), cut to the 2D label box.
2. *lidar+image*: OpenCV GrabCut on the box (plus a margin) seeded with the lidar mask —
   the points as sure foreground, the lidar mask as probable foreground, the rest of the box
   as probable background, outside the box and the pixels of nearer objects as background.
   A GrabCut result less than half or more than twice the lidar mask's area is rejected
   (the lidar mask is kept).

Pixels already claimed by a nearer labelled object are never the object's. An object with
fewer than :attr:`MaskConfig.min_points` seen points gets no mask (``none``).

The mask term also needs, per object, the pixels it must not be penalised on: those of
nearer labelled objects (:func:`occluder_pixels`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from augkit.geometry import box_center, project

SOURCES = ("given", "lidar", "lidar+image", "none")


@dataclass(frozen=True)
class MaskConfig:
    """How instance masks are derived where no mask file is given."""

    min_points: int = 8
    """Fewer seen points than this: no derived mask."""
    grabcut: bool = True
    """Refine the lidar mask on the image with GrabCut."""
    grabcut_iters: int = 4
    """GrabCut iterations."""
    margin_px: int = 12
    """Context around the 2D box given to GrabCut, pixels."""
    grabcut_max_side: int = 150
    """Larger crops are downscaled to this side for GrabCut (its cost grows with the area)."""
    beam_spacing_deg: float = 0.42
    """Vertical angle between scan lines (HDL-64E, ~26.9 deg / 63)."""
    azimuth_step_deg: float = 0.18
    """Horizontal angle between returns of one beam."""


def depth_order(labels, indices) -> list[int]:
    """Label lines sorted nearest first (distance of the 3D box centre to the camera), ties by line."""
    c = box_center(labels.boxes[list(indices)]) if len(indices) else np.zeros((0, 3))
    d = np.linalg.norm(c, axis=1)
    return [indices[i] for i in np.lexsort((np.asarray(indices), d))]


def _fill_holes(m: np.ndarray) -> np.ndarray:
    import cv2

    h, w = m.shape
    flood = np.zeros((h + 2, w + 2), np.uint8)
    flood[1:-1, 1:-1] = m
    ff = flood.copy()
    cv2.floodFill(ff, None, (0, 0), 2)
    return (m > 0) | (ff[1:-1, 1:-1] == 0)


def lidar_mask(points_cam: np.ndarray, P2: np.ndarray, bbox: np.ndarray, image_size, cfg: MaskConfig) -> np.ndarray:
    """(H, W) bool mask of the seen points of one object, closed, hole-filled, inside its 2D box."""
    import cv2

    W, H = image_size
    m = np.zeros((H, W), np.uint8)
    if len(points_cam) == 0:
        return m.astype(bool)
    uv, _ = project(points_cam, P2)
    f = P2[0, 0]
    rv = max(1, int(np.ceil(0.5 * f * np.radians(cfg.beam_spacing_deg))))
    ru = max(1, int(np.ceil(0.5 * f * np.radians(cfg.azimuth_step_deg))))
    pix = np.rint(uv).astype(np.int64)
    ok = (pix[:, 0] >= 0) & (pix[:, 0] < W) & (pix[:, 1] >= 0) & (pix[:, 1] < H)
    m[pix[ok, 1], pix[ok, 0]] = 1
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ru + 1, 2 * rv + 1))
    m = cv2.dilate(m, k)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (4 * ru + 1, 4 * rv + 1)))
    m = _fill_holes(m)
    x1, y1, x2, y2 = _box_int(bbox, W, H)
    box = np.zeros_like(m)
    box[y1 : y2 + 1, x1 : x2 + 1] = True
    return m & box


def _box_int(bbox, W, H):
    x1 = int(np.clip(np.floor(bbox[0]), 0, W - 1))
    y1 = int(np.clip(np.floor(bbox[1]), 0, H - 1))
    x2 = int(np.clip(np.ceil(bbox[2]), 0, W - 1))
    y2 = int(np.clip(np.ceil(bbox[3]), 0, H - 1))
    return x1, y1, x2, y2


def grabcut_refine(
    image_rgb: np.ndarray,
    seed_mask: np.ndarray,
    point_pix: np.ndarray,
    bbox: np.ndarray,
    forbidden: np.ndarray,
    cfg: MaskConfig,
) -> np.ndarray | None:
    """GrabCut in the 2D box seeded by the lidar mask; None when it fails or is implausible.

    Deterministic: OpenCV's RNG (GrabCut's GMM initialisation) is re-seeded for every call.
    """
    import cv2

    H, W = seed_mask.shape
    x1, y1, x2, y2 = _box_int(bbox, W, H)
    m = cfg.margin_px
    cx1, cy1, cx2, cy2 = max(0, x1 - m), max(0, y1 - m), min(W - 1, x2 + m), min(H - 1, y2 + m)
    crop = np.ascontiguousarray(image_rgb[cy1 : cy2 + 1, cx1 : cx2 + 1, ::-1])
    gc = np.full(crop.shape[:2], cv2.GC_BGD, np.uint8)
    inbox = np.zeros(crop.shape[:2], bool)
    inbox[y1 - cy1 : y2 - cy1 + 1, x1 - cx1 : x2 - cx1 + 1] = True
    gc[inbox] = cv2.GC_PR_BGD
    seed = seed_mask[cy1 : cy2 + 1, cx1 : cx2 + 1]
    gc[seed & inbox] = cv2.GC_PR_FGD
    p = point_pix - [cx1, cy1]
    ok = (p[:, 0] >= 0) & (p[:, 0] < crop.shape[1]) & (p[:, 1] >= 0) & (p[:, 1] < crop.shape[0])
    p = p[ok]
    fg = np.zeros(crop.shape[:2], bool)
    fg[p[:, 1], p[:, 0]] = True
    gc[fg & inbox] = cv2.GC_FGD
    gc[forbidden[cy1 : cy2 + 1, cx1 : cx2 + 1]] = cv2.GC_BGD
    if not (gc == cv2.GC_FGD).any() or min(crop.shape[:2]) < 4:
        return None
    ch, cw = crop.shape[:2]
    scale = min(1.0, cfg.grabcut_max_side / max(ch, cw))
    small, gcs = crop, gc
    if scale < 1.0:
        size = (max(4, int(round(cw * scale))), max(4, int(round(ch * scale))))
        small = cv2.resize(crop, size, interpolation=cv2.INTER_AREA)
        gcs = cv2.resize(gc, size, interpolation=cv2.INTER_NEAREST)
        # Keep every sure-foreground seed (nearest-neighbour resizing may drop some).
        ps = np.minimum((p * scale).astype(np.int64), [size[0] - 1, size[1] - 1])
        inner = gcs[ps[:, 1], ps[:, 0]] != cv2.GC_BGD
        gcs[ps[inner, 1], ps[inner, 0]] = cv2.GC_FGD
    cv2.setRNGSeed(0)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    try:
        cv2.grabCut(small, gcs, None, bgd, fgd, cfg.grabcut_iters, cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return None
    if scale < 1.0:
        gc = cv2.resize(gcs, (cw, ch), interpolation=cv2.INTER_NEAREST)
    else:
        gc = gcs
    res = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)) & inbox
    # Keep the connected pieces that hold seed points (GrabCut can grab look-alike background).
    n, lab = cv2.connectedComponents(res.astype(np.uint8), connectivity=8)
    if n > 2:
        keep = np.unique(lab[fg & res])
        res = np.isin(lab, keep[keep > 0])
    out = np.zeros((H, W), bool)
    out[cy1 : cy2 + 1, cx1 : cx2 + 1] = res
    a_seed, a_out = int(seed_mask.sum()), int(out.sum())
    if a_seed == 0 or not (0.5 * a_seed <= a_out <= 2.0 * a_seed):
        return None
    return out


def derive_masks(
    image_rgb: np.ndarray, calib, labels, evidence: dict, order: list[int], cfg: MaskConfig = MaskConfig()
) -> dict[int, tuple[np.ndarray | None, str]]:
    """Masks of the objects in ``order`` (nearest first) from their evidence.

    Returns
    -------
    {label_index: (mask (H, W) bool or None, source)} with source ``lidar``, ``lidar+image``
    or ``none``.
    """
    H, W = image_rgb.shape[:2]
    claimed = np.zeros((H, W), bool)
    out: dict[int, tuple[np.ndarray | None, str]] = {}
    for k in order:
        ev = evidence.get(k)
        if ev is None or int(ev.visible.sum()) < cfg.min_points:
            out[k] = (None, "none")
            continue
        pts = ev.points_cam[ev.visible]
        m = lidar_mask(pts, calib.P2, labels.bbox[k], (W, H), cfg) & ~claimed
        src = "lidar"
        if cfg.grabcut and m.any():
            uv, _ = project(pts, calib.P2)
            g = grabcut_refine(image_rgb, m, np.rint(uv).astype(np.int64), labels.bbox[k], claimed, cfg)
            if g is not None:
                m, src = g & ~claimed, "lidar+image"
        if not m.any():
            out[k] = (None, "none")
            continue
        out[k] = (m, src)
        claimed |= m
    return out


def occluder_pixels(masks: dict, order: list[int], k: int, shape) -> np.ndarray:
    """(H, W) bool — pixels of the objects nearer than ``k`` (before it in ``order``)."""
    occ = np.zeros(shape, bool)
    for j in order:
        if j == k:
            break
        m = masks.get(j, (None, "none"))[0]
        if m is not None:
            occ |= m
    return occ
