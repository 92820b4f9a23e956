"""Synthetic KITTI-like ground truth and noisy detections, for tests and benchmarks.

Objects are placed in the rectified camera frame of a KITTI-like camera, projected with a
KITTI ``P2`` to get their 2D boxes and truncation, and get occlusion codes so that all three
difficulties are populated. Detections are the ground truth seen through a detector's
errors: misses that grow with depth, depth noise that grows with depth, orientation noise
with occasional flips, duplicates, and false positives. Deterministic for a given ``rng``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from augkit.geometry import box_to_corners, corners_to_box2d
from augkit.kitti import Labels, format_labels

#: P2 of KITTI training frame 000000.
P2_KITTI = np.array(
    [
        [7.215377e02, 0.0, 6.095593e02, 4.485728e01],
        [0.0, 7.215377e02, 1.728540e02, 2.163791e-01],
        [0.0, 0.0, 1.0, 2.745884e-03],
    ]
)
IMAGE_SIZE = (1242, 375)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _project(boxes, P=P2_KITTI):
    box2d, trunc = corners_to_box2d(box_to_corners(boxes), P, IMAGE_SIZE)
    return box2d, trunc


def _labels(types, trunc, occ, boxes, box2d, score=None):
    alpha = _wrap(boxes[:, 6] - np.arctan2(boxes[:, 0], boxes[:, 2]))
    # KITTI files keep two decimals; rounding here makes a written and re-read set identical.
    r = lambda a: np.round(a, 2)  # noqa: E731
    return Labels(
        type=np.asarray(types, dtype="<U16"),
        truncated=r(trunc),
        occluded=np.asarray(occ, dtype=np.int64),
        alpha=r(alpha),
        bbox=r(box2d),
        dims_hwl=r(boxes[:, 3:6]),
        location=r(boxes[:, 0:3]),
        rotation_y=r(boxes[:, 6]),
        score=None if score is None else np.round(score, 4),
    )


def make_ground_truth(n_frames: int, rng: np.random.Generator, *, objects_per_frame: float = 5.8):
    """KITTI-like ground truth: Car (about 87 %), Van, Pedestrian, plus one DontCare per frame.

    Returns
    -------
    list of :class:`augkit.kitti.Labels`, one per frame.
    """
    n = rng.poisson(objects_per_frame, n_frames)
    total = int(n.sum())
    z = 4.0 + rng.gamma(2.0, 9.0, total)  # metres; more near than far, as in KITTI
    x = z * np.tan(rng.uniform(-0.75, 0.75, total))  # some beyond the 41 deg half field of view
    y = 1.65 + rng.normal(0, 0.15, total)
    # Orientations cluster along the road (facing away / towards) with a spread, as in KITTI.
    road = rng.random(total) < 0.75
    ry = np.where(
        road, rng.choice([-np.pi / 2, np.pi / 2], total) + rng.normal(0, 0.25, total), rng.uniform(-np.pi, np.pi, total)
    )
    u = rng.random(total)
    kind = np.where(u < 0.87, "Car", np.where(u < 0.95, "Van", "Pedestrian"))
    hwl = np.where(
        (kind == "Car")[:, None],
        np.c_[rng.normal(1.53, 0.1, total), rng.normal(1.63, 0.08, total), rng.normal(3.9, 0.35, total)],
        np.where(
            (kind == "Van")[:, None],
            np.c_[rng.normal(2.2, 0.2, total), rng.normal(1.9, 0.1, total), rng.normal(5.1, 0.4, total)],
            np.c_[rng.normal(1.75, 0.1, total), rng.normal(0.65, 0.08, total), rng.normal(0.85, 0.1, total)],
        ),
    )
    boxes = np.c_[x, y, z, hwl, _wrap(ry)]
    box2d, trunc = _project(boxes)
    keep = np.isfinite(box2d).all(1) & (trunc < 0.9)
    occ = rng.choice([0, 1, 2], total, p=[0.55, 0.3, 0.15])
    occ = np.where(z > 45, np.maximum(occ, 1), occ)
    frame = np.repeat(np.arange(n_frames), n)[keep]
    boxes, box2d, trunc, occ, kind = boxes[keep], box2d[keep], trunc[keep], occ[keep], kind[keep]
    # One DontCare region per frame, in the devkit's form (no 3D box).
    dc_x1 = rng.uniform(0, 1100, n_frames)
    dc_y1 = rng.uniform(150, 200, n_frames)
    dc_box = np.c_[dc_x1, dc_y1, dc_x1 + rng.uniform(20, 120, n_frames), dc_y1 + rng.uniform(10, 40, n_frames)]
    out = []
    starts = np.searchsorted(frame, np.arange(n_frames + 1))
    for f in range(n_frames):
        s = slice(starts[f], starts[f + 1])
        lab = _labels(kind[s], trunc[s], occ[s], boxes[s], box2d[s])
        out.append(_append_dontcare(lab, dc_box[f]))
    return out


def _append_dontcare(lab, box):
    dc = Labels(
        np.array(["DontCare"], dtype="<U16"),
        np.array([-1.0]),
        np.array([-1]),
        np.array([-10.0]),
        np.round(box[None], 2),
        -np.ones((1, 3)),
        np.full((1, 3), -1000.0),
        np.array([-10.0]),
    )
    return Labels.concatenate([lab, dc])


def make_detections(gt: list, rng: np.random.Generator, *, fp_per_frame: float = 2.0):
    """Noisy detections of ``gt`` (16-column labels with scores), one Labels per frame."""
    out = []
    for lab in gt:
        sel = np.flatnonzero(np.isin(lab.type, ("Car", "Van")))
        b = lab.boxes[sel]
        z = b[:, 2]
        found = rng.random(len(sel)) < np.clip(0.97 - 0.006 * z, 0.5, 1.0)
        b = b[found]
        n = len(b)
        quality = 0.45 + 0.5 * np.exp(-0.03 * b[:, 2]) * rng.uniform(0.6, 1.0, n)
        noisy = b.copy()
        noisy[:, 2] += rng.normal(0, 0.02 * b[:, 2] + 0.05, n)
        noisy[:, 0] += rng.normal(0, 0.15, n)
        noisy[:, 1] += rng.normal(0, 0.05, n)
        noisy[:, 3:6] *= rng.normal(1, 0.05, (n, 3))
        noisy[:, 6] += rng.normal(0, 0.12, n) + np.pi * (rng.random(n) < 0.05)
        # Duplicates a little off, with lower scores.
        dup = rng.random(n) < 0.06
        d = noisy[dup].copy()
        d[:, [0, 2]] += rng.normal(0, 0.4, (len(d), 2))
        # False positives anywhere in view, mostly low scores.
        nfp = rng.poisson(fp_per_frame)
        zf = rng.uniform(5, 60, nfp)
        fp = np.c_[
            zf * np.tan(rng.uniform(-0.6, 0.6, nfp)),
            rng.normal(1.65, 0.2, nfp),
            zf,
            rng.normal(1.5, 0.1, nfp),
            rng.normal(1.6, 0.1, nfp),
            rng.normal(3.9, 0.3, nfp),
            rng.uniform(-np.pi, np.pi, nfp),
        ]
        boxes = np.concatenate([noisy, d, fp])
        boxes[:, 6] = _wrap(boxes[:, 6])
        score = np.concatenate([quality + rng.normal(0, 0.1, n), quality[dup] * 0.5, rng.beta(2, 5, nfp)])
        box2d, _ = _project(boxes)
        # A detector's 2D box is better than the projection of its 3D guess: start from the
        # true box of the detected objects, with pixel noise.
        box2d[:n] = lab.bbox[sel][found]
        box2d[n : n + len(d)] = lab.bbox[sel][found][dup]
        size = np.hypot(box2d[:, 2] - box2d[:, 0], box2d[:, 3] - box2d[:, 1])[:, None]
        box2d = box2d + rng.normal(0, 1, box2d.shape) * (0.3 + 0.015 * np.nan_to_num(size))
        ok = np.isfinite(box2d).all(1)
        box2d = np.c_[np.minimum(box2d[:, :2], box2d[:, 2:]), np.maximum(box2d[:, :2], box2d[:, 2:])]
        m = len(boxes)
        pred = _labels(np.full(m, "Car"), -np.ones(m), -np.ones(m, np.int64), boxes, box2d, np.clip(score, 0, 1))
        out.append(pred.select(ok))
    return out


def write_dirs(root, gt: list, pred: list | None = None, ids: list[str] | None = None) -> list[str]:
    """Write ``root/gt/<id>.txt`` (and ``root/pred/<id>.txt``); returns the ids.

    Plain writes (no fsync): these are scratch sets for tests and benchmarks.
    """
    root = Path(root)
    ids = ids or [f"{i:06d}" for i in range(len(gt))]
    (root / "gt").mkdir(parents=True, exist_ok=True)
    for i, lab in zip(ids, gt):
        (root / "gt" / f"{i}.txt").write_text(format_labels(lab))
    if pred is not None:
        (root / "pred").mkdir(parents=True, exist_ok=True)
        for i, lab in zip(ids, pred):
            (root / "pred" / f"{i}.txt").write_text(format_labels(lab))
    return ids
