"""Adversarial label sets for the matcher: crowded frames where one detection overlaps several
ground-truth objects (in 2D and in BEV), exact duplicates (IoU exactly 1, equal overlaps),
tied scores, heights on the difficulty limits, small detections of other classes, neighbour
classes and DontCare regions over detections. Not physically consistent (2D and 3D boxes are
drawn independently), which the protocol does not need."""

from __future__ import annotations

import numpy as np

from augkit.kitti import Labels

DIMS = {
    "Car": (1.5, 1.6, 3.9),
    "Van": (2.1, 1.9, 5.0),
    "Pedestrian": (1.75, 0.6, 0.8),
    "Person_sitting": (1.2, 0.6, 0.8),
    "Cyclist": (1.7, 0.6, 1.8),
    "Truck": (3.2, 2.5, 9.0),
}


def _labels(types, trunc, occ, alpha, bbox, boxes, score=None):
    return Labels(
        np.asarray(types, dtype="<U16"),
        np.asarray(trunc, float),
        np.asarray(occ, np.int64),
        np.asarray(alpha, float),
        np.asarray(bbox, float).reshape(-1, 4),
        boxes[:, 3:6].copy(),
        boxes[:, 0:3].copy(),
        boxes[:, 6].copy(),
        None if score is None else np.asarray(score, float),
    )


def stress_frames(rng: np.random.Generator, n_frames: int, cls: str = "Car"):
    neighbour = {"Car": "Van", "Pedestrian": "Person_sitting"}.get(cls, "Truck")
    others = [t for t in ("Car", "Pedestrian", "Cyclist") if t != cls]
    gts, dets = [], []
    for _ in range(n_frames):
        n = int(rng.integers(0, 8))
        types = rng.choice([cls, cls, cls, neighbour, others[0], "DontCare"], n)
        # Clustered 2D boxes: heavy mutual overlap.
        cx, cy = rng.uniform(100, 1100), rng.uniform(150, 250)
        w = rng.choice([30.0, 50.0, 80.0, 120.0], n)
        h = rng.choice([24.0, 25.0, 30.0, 39.9, 40.0, 45.0, 60.0], n)
        x1 = cx + rng.normal(0, 15, n)
        y1 = cy + rng.normal(0, 6, n)
        bbox = np.c_[x1, y1, x1 + w, y1 + h]
        # Clustered BEV boxes, sometimes overlapping.
        bx, bz = rng.uniform(-15, 15), rng.uniform(5, 50)
        dims = np.array([DIMS.get(t, (1.5, 1.6, 3.9)) for t in types]).reshape(-1, 3)
        boxes = np.c_[
            bx + rng.normal(0, 0.8, n),
            1.6 + rng.normal(0, 0.1, n),
            bz + rng.normal(0, 1.0, n),
            dims,
            rng.uniform(-np.pi, np.pi, n),
        ]
        trunc = rng.choice([0.0, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6], n)
        occ = rng.choice([0, 1, 2, 3], n)
        alpha = rng.uniform(-np.pi, np.pi, n)
        dc = types == "DontCare"
        trunc[dc], occ[dc] = -1, -1
        gts.append(_labels(types, trunc, occ, alpha, bbox, boxes))

        # Detections: perturbed copies, exact copies, duplicates, other classes, false positives.
        src = np.flatnonzero(rng.random(n) < 0.85)
        exact = rng.random(len(src)) < 0.3
        d_bbox = bbox[src] + np.where(exact[:, None], 0.0, rng.normal(0, 4, (len(src), 4)))
        d_boxes = boxes[src] + np.where(
            exact[:, None], 0.0, rng.normal(0, 1, (len(src), 7)) * [0.3, 0.05, 0.5, 0.05, 0.05, 0.2, 0.2]
        )
        d_alpha = alpha[src] + np.where(exact, 0.0, rng.normal(0, 0.3, len(src)))
        d_types = np.where(rng.random(len(src)) < 0.8, cls, rng.choice(others + [neighbour], len(src)))
        dup = rng.random(len(src)) < 0.3
        nfp = int(rng.integers(0, 3))
        fx1 = cx + rng.normal(0, 30, nfp)
        fp_bbox = np.c_[
            fx1, cy + rng.normal(0, 8, nfp), fx1 + rng.choice([20.0, 60.0], nfp), cy + rng.choice([20.0, 50.0], nfp)
        ]
        fp_boxes = np.c_[
            bx + rng.normal(0, 2, nfp),
            np.full(nfp, 1.6),
            bz + rng.normal(0, 2, nfp),
            np.tile(DIMS[cls], (nfp, 1)),
            rng.uniform(-np.pi, np.pi, nfp),
        ]
        all_bbox = np.concatenate([d_bbox, d_bbox[dup], fp_bbox])
        all_boxes = np.concatenate([d_boxes, d_boxes[dup], fp_boxes])
        all_alpha = np.concatenate([d_alpha, d_alpha[dup], rng.uniform(-np.pi, np.pi, nfp)])
        all_types = np.concatenate([d_types, d_types[dup], np.full(nfp, cls)])
        m = len(all_bbox)
        # Few distinct scores: ties in the first pass and at the thresholds.
        score = rng.choice([0.2, 0.4, 0.5, 0.7, 0.9], m)
        order = rng.permutation(m)
        all_bbox = np.c_[np.minimum(all_bbox[:, :2], all_bbox[:, 2:]), np.maximum(all_bbox[:, :2], all_bbox[:, 2:])]
        dets.append(
            _labels(
                all_types[order],
                -np.ones(m),
                -np.ones(m),
                all_alpha[order],
                all_bbox[order],
                all_boxes[order],
                score[order],
            )
        )
    return gts, dets
