"""RetinaNet parts: anchors, box coding, matching, focal loss, greedy NMS (torch, CPU or GPU).

Boxes are ``(x1, y1, x2, y2)`` in pixels of the network input, pixel centres at integers.
"""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

BBOX_CLIP = math.log(1000.0 / 16)


def make_anchors(feat_shapes, strides, sizes, scales, ratios, device=None) -> torch.Tensor:
    """(A_total, 4) anchors, level by level, row-major cells, then (scale, ratio) per cell.

    The order matches :class:`augkit.train.model.RetinaHead`'s flattening (``h, w, anchor``).
    """
    out = []
    for (h, w), s, base in zip(feat_shapes, strides, sizes):
        wh = []
        for sc in scales:
            for r in ratios:
                area = (base * sc) ** 2
                aw = math.sqrt(area / r)
                wh.append((aw, aw * r))
        wh = torch.tensor(wh, dtype=torch.float32, device=device)  # (k, 2)
        cy = torch.arange(h, dtype=torch.float32, device=device) * s + (s - 1) / 2
        cx = torch.arange(w, dtype=torch.float32, device=device) * s + (s - 1) / 2
        cy, cx = torch.meshgrid(cy, cx, indexing="ij")
        c = torch.stack([cx, cy], -1).reshape(-1, 1, 2)
        half = wh[None] / 2
        out.append(torch.cat([c - half, c + half], -1).reshape(-1, 4))
    return torch.cat(out, 0)


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N, 4) x (M, 4) -> (N, M) IoU (continuous areas, as ``augkit.geometry.iou_2d``)."""
    area_a = (a[:, 2] - a[:, 0]).clamp_min(0) * (a[:, 3] - a[:, 1]).clamp_min(0)
    area_b = (b[:, 2] - b[:, 0]).clamp_min(0) * (b[:, 3] - b[:, 1]).clamp_min(0)
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp_min(0).prod(-1)
    return inter / (area_a[:, None] + area_b[None] - inter).clamp_min(1e-9)


def encode(anchors: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Box deltas ``(dx, dy, log dw, log dh)`` of boxes w.r.t. anchors (both (N, 4))."""
    aw, ah = anchors[:, 2] - anchors[:, 0], anchors[:, 3] - anchors[:, 1]
    ax, ay = anchors[:, 0] + aw / 2, anchors[:, 1] + ah / 2
    bw, bh = (boxes[:, 2] - boxes[:, 0]).clamp_min(1e-3), (boxes[:, 3] - boxes[:, 1]).clamp_min(1e-3)
    bx, by = boxes[:, 0] + bw / 2, boxes[:, 1] + bh / 2
    return torch.stack([(bx - ax) / aw, (by - ay) / ah, torch.log(bw / aw), torch.log(bh / ah)], -1)


def decode(anchors: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`encode` (log sizes clamped at log(1000 / 16))."""
    aw, ah = anchors[:, 2] - anchors[:, 0], anchors[:, 3] - anchors[:, 1]
    ax, ay = anchors[:, 0] + aw / 2, anchors[:, 1] + ah / 2
    x = ax + deltas[:, 0] * aw
    y = ay + deltas[:, 1] * ah
    w = aw * deltas[:, 2].clamp(max=BBOX_CLIP).exp()
    h = ah * deltas[:, 3].clamp(max=BBOX_CLIP).exp()
    return torch.stack([x - w / 2, y - h / 2, x + w / 2, y + h / 2], -1)


def match_anchors(anchors, gt, ignore, pos_iou=0.5, neg_iou=0.4):
    """Anchor labels: index of the matched GT (>= 0), -1 background, -2 ignored.

    RetinaNet's rule (IoU >= 0.5 positive, < 0.4 negative, between ignored), plus each GT's
    best anchor(s) positive so that every car is learnt; anchors whose centre falls in an
    ``ignore`` region (DontCare, vans, too-small cars) are ignored when not positive.
    """
    A = anchors.shape[0]
    lab = torch.full((A,), -1, dtype=torch.long, device=anchors.device)
    if len(gt):
        iou = box_iou(anchors, gt)
        best, idx = iou.max(1)
        lab[best >= neg_iou] = -2
        lab[best >= pos_iou] = idx[best >= pos_iou]
        gbest = iou.max(0).values
        for j in range(len(gt)):
            hit = (iou[:, j] >= gbest[j] - 1e-6) & (iou[:, j] > 0.1)
            lab[hit] = j
    if len(ignore):
        c = (anchors[:, :2] + anchors[:, 2:]) / 2
        inside = (
            (c[:, None, 0] >= ignore[None, :, 0])
            & (c[:, None, 0] <= ignore[None, :, 2])
            & (c[:, None, 1] >= ignore[None, :, 1])
            & (c[:, None, 1] <= ignore[None, :, 3])
        ).any(1)
        lab[inside & (lab == -1)] = -2
    return lab


def focal_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """Sigmoid focal loss (Lin et al.), elementwise, same shapes."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    pt = p * targets + (1 - p) * (1 - targets)
    w = alpha * targets + (1 - alpha) * (1 - targets)
    return w * ce * (1 - pt) ** gamma


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy NMS: indices of kept boxes, by decreasing score."""
    order = scores.argsort(descending=True)
    keep = []
    iou = box_iou(boxes[order], boxes[order])
    suppressed = torch.zeros(len(order), dtype=torch.bool, device=boxes.device)
    for i in range(len(order)):
        if suppressed[i]:
            continue
        keep.append(order[i])
        suppressed |= iou[i] > iou_threshold
    return torch.stack(keep) if keep else torch.zeros(0, dtype=torch.long)
