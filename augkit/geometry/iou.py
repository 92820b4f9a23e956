"""Exact IoU of 2D boxes, rotated bird's-eye-view boxes and 3D boxes (y-rotated).

Rotated overlaps are exact: the intersection polygon of two rectangles comes from
Sutherland–Hodgman clipping, vectorised over all pairs at once (no Monte Carlo, no
rasterisation). Vertices lying on a clip edge within rounding are kept as they are, so two
identical boxes give an intersection polygon made of the very same vertices and an IoU of
exactly 1.0.

BEV is the (x, z) plane of the rectified camera frame; 3D boxes span ``y in [y - h, y]``.
"""

from __future__ import annotations

import numpy as np


def _boxes7(b, name) -> np.ndarray:
    b = np.asarray(b, dtype=np.float64)
    if b.ndim == 1:
        b = b[None]
    if b.ndim != 2 or b.shape[1] != 7:
        raise ValueError(f"{name} must be (N, 7) as (x, y, z, h, w, l, ry), got {b.shape}")
    return b


def iou_2d(a, b) -> np.ndarray:
    """IoU of axis-aligned boxes ``(x1, y1, x2, y2)``, (N, 4) x (M, 4) -> (N, M).

    Areas are ``(x2 - x1) * (y2 - y1)`` (continuous coordinates, as the KITTI devkit).
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def bev_polygons(boxes) -> np.ndarray:
    """(N, 7) boxes -> (N, 4, 2) BEV rectangles in the (x, z) plane, counter-clockwise."""
    b = _boxes7(boxes, "boxes")
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    hl, hw = b[:, 5] / 2, b[:, 4] / 2
    # Object-frame (x, z) of bottom corners 3, 2, 1, 0: counter-clockwise in the (x, z) plane.
    lx = np.stack([-hl, -hl, hl, hl], 1)
    lz = np.stack([hw, -hw, -hw, hw], 1)
    x = b[:, None, 0] + c[:, None] * lx + s[:, None] * lz
    z = b[:, None, 2] - s[:, None] * lx + c[:, None] * lz
    return np.stack([x, z], -1)


def _shoelace(poly, valid) -> np.ndarray:
    """Area of polygons given as (P, K, 2) with a (P, K) valid prefix mask.

    Summed slot by slot in a fixed order (not ``np.sum``, whose pairwise order depends on
    the array's length), so a polygon and its unclipped copy give bit-identical areas.
    """
    cnt = valid.sum(1)
    k = np.arange(poly.shape[1])
    nxt = np.where(k[None, :] + 1 < cnt[:, None], k[None, :] + 1, 0)
    poly = np.where(valid[..., None], poly, 0.0)
    q = np.take_along_axis(poly, nxt[..., None], 1)
    cross = np.where(valid, poly[..., 0] * q[..., 1] - poly[..., 1] * q[..., 0], 0.0)
    acc = np.zeros(len(poly))
    for j in range(poly.shape[1]):
        acc = acc + cross[:, j]
    return 0.5 * acc


def _clip(poly, valid, e0, e1):
    """Clip convex polygons (P, K, 2) by the half-planes left of the edges e0 -> e1 (P, 2)."""
    P, K, _ = poly.shape
    cnt = valid.sum(1)
    prev = (np.arange(K)[None, :] - 1) % np.maximum(cnt, 1)[:, None]
    pp = np.take_along_axis(poly, prev[..., None], 1)
    e = e1 - e0
    elen = np.sqrt((e * e).sum(1))
    eps = 1e-9 * elen * (elen + 1.0)

    def side(p):
        return e[:, None, 0] * (p[..., 1] - e0[:, None, 1]) - e[:, None, 1] * (p[..., 0] - e0[:, None, 0])

    with np.errstate(invalid="ignore"):
        dc, dp = side(poly), side(pp)
    ic, ip = dc >= -eps[:, None], dp >= -eps[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = dp / (dp - dc)
        inter = pp + t[..., None] * (poly - pp)
    out = np.stack([inter, poly], 2).reshape(P, 2 * K, 2)
    m = np.stack([(ic != ip) & valid, ic & valid], 2).reshape(P, 2 * K)
    order = np.argsort(~m, axis=1, kind="stable")
    out = np.take_along_axis(out, order[..., None], 1)[:, : K + 1]
    m = np.take_along_axis(m, order, 1)[:, : K + 1]
    return out, m


def _bev_inter_pairs(pa, pb) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intersection area and the two areas of BEV polygon pairs (P, 4, 2) x (P, 4, 2)."""
    # Work relative to each pair's first box centre: small coordinates, small rounding.
    ref = pa.mean(1, keepdims=True)
    pa = pa - ref
    pb = pb - ref
    full = np.ones(pa.shape[:2], dtype=bool)
    area_a = _shoelace(pa, full)
    area_b = _shoelace(pb, full)
    poly, valid = pa, full
    for k in range(4):
        poly, valid = _clip(poly, valid, pb[:, k], pb[:, (k + 1) % 4])
    inter = np.where(valid.sum(1) >= 3, _shoelace(poly, valid), 0.0)
    return np.clip(inter, 0.0, None), area_a, area_b


def _pairs_overlap(a, b, mode):
    pa, pb = bev_polygons(a), bev_polygons(b)
    inter, aa, ab = _bev_inter_pairs(pa, pb)
    if mode == "bev":
        union = aa + ab - inter
    else:
        top = np.maximum(a[:, 1] - a[:, 3], b[:, 1] - b[:, 3])
        bottom = np.minimum(a[:, 1], b[:, 1])
        inter = inter * np.clip(bottom - top, 0.0, None)
        aa, ab = aa * a[:, 3], ab * b[:, 3]
        union = aa + ab - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def bev_iou_pairs(a, b) -> np.ndarray:
    """Rotated BEV IoU of box pairs: (P, 7) and (P, 7) -> (P,)."""
    a, b = _boxes7(a, "a"), _boxes7(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"pairs need equal shapes, got {a.shape} and {b.shape}")
    return _pairs_overlap(a, b, "bev")


def box3d_iou_pairs(a, b) -> np.ndarray:
    """3D IoU of box pairs: (P, 7) and (P, 7) -> (P,)."""
    a, b = _boxes7(a, "a"), _boxes7(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"pairs need equal shapes, got {a.shape} and {b.shape}")
    return _pairs_overlap(a, b, "3d")


def _matrix(a, b, mode) -> np.ndarray:
    a, b = _boxes7(a, "a"), _boxes7(b, "b")
    out = np.zeros((len(a), len(b)))
    if len(a) == 0 or len(b) == 0:
        return out
    # Only pairs whose BEV circumcircles meet can overlap; the rest stay exactly 0.
    ra = 0.5 * np.hypot(a[:, 4], a[:, 5])
    rb = 0.5 * np.hypot(b[:, 4], b[:, 5])
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 2] - b[None, :, 2])
    i, j = np.nonzero(d <= ra[:, None] + rb[None, :])
    if len(i):
        out[i, j] = _pairs_overlap(a[i], b[j], mode)
    return out


def bev_iou(a, b) -> np.ndarray:
    """Rotated BEV IoU, (N, 7) x (M, 7) -> (N, M)."""
    return _matrix(a, b, "bev")


def box3d_iou(a, b) -> np.ndarray:
    """3D IoU of y-rotated boxes, (N, 7) x (M, 7) -> (N, M)."""
    return _matrix(a, b, "3d")
