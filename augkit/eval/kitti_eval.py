"""The KITTI object-detection protocol (2D bbox, AOS, BEV and 3D AP), exact and vectorised.

This reproduces the official devkit (``evaluate_object.cpp``, 3D version with R40) number for
number, with two deliberate differences in *how*, none in *what*:

* rotated BEV / 3D overlaps are exact (:mod:`augkit.geometry.iou`), so identical boxes have
  IoU 1.0 (the widely used numba Python port gets 0 for them);
* the devkit's per-frame, per-threshold loops are replaced by array operations over all
  frames and all score thresholds at once (see :func:`_match`).

Protocol, as the devkit defines it
----------------------------------
Difficulties ``easy / moderate / hard``: ground truth with 2D height ``<= 40 / 25 / 25`` px,
occlusion ``> 0 / 1 / 2`` or truncation ``> 0.15 / 0.3 / 0.5`` is *ignored* (neither TP nor
FN; a detection matched to it is neither TP nor FP). The height test is ``<=`` as in the
devkit's current (R40) C++ code and the common Python port; the older 11-point copy
(``evaluate_object_3d_offline.cpp`` of prclibo/kitti_eval) uses ``<``, which differs only for
a box of exactly 40 or 25 px. The neighbouring class (Van for Car,
Person_sitting for Pedestrian) is ignored the same way. Detections whose integer 2D height
is below the difficulty's minimum height are ignored detections -- whatever their class, as
in the devkit. Unmatched detections covering a DontCare region (intersection over the
detection's area above the metric's minimum overlap) are not false positives; like the
devkit on KITTI data (DontCare boxes sit at ``-1000`` in 3D) this only acts in the image
plane, i.e. for ``bbox`` and ``aos``.

For each class, difficulty and metric the devkit first matches every ground truth, in file
order, to the highest-scoring free detection above the minimum overlap; the scores of the
true positives give 41 score thresholds (``getThresholds``). At each threshold it matches
again, this time to the free detection of greatest overlap (an ignored detection only when
no valid one overlaps), and counts TP / FP. Precision is made monotone by the maximum over
higher recalls; ``R11`` averages it at indices 0, 4, ..., 40 of the 41 points, ``R40`` at
indices 1 .. 40. AOS accumulates ``(1 + cos(alpha_gt - alpha_det)) / 2`` over the TPs; the
heading similarity (AHS) of BEV / 3D does the same with ``rotation_y``.

Minimum overlaps (bbox, BEV, 3D): "strict" Car 0.7 / 0.7 / 0.7, Pedestrian and Cyclist
0.5 / 0.5 / 0.5; "loose" Car 0.7 / 0.5 / 0.5, Pedestrian and Cyclist 0.5 / 0.25 / 0.25.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from augkit.errors import EvaluationError
from augkit.geometry.iou import bev_iou_pairs, box3d_iou_pairs
from augkit.kitti import Labels, read_label

DIFFICULTIES = ("easy", "moderate", "hard")
MIN_HEIGHT = (40, 25, 25)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
N_SAMPLE_PTS = 41
METRICS = ("bbox", "aos", "bev", "3d")
#: Also reported: the heading similarity (AOS's formula) under BEV / 3D matching.
AHS_METRICS = ("bev_ahs", "3d_ahs")
IOU_SETS = ("strict", "loose")
RECALL_SETS = ("R11", "R40")

#: Minimum overlap per class and IoU set, for (bbox, bev, 3d); the devkit's two tables.
MIN_OVERLAP = {
    "Car": {"strict": (0.7, 0.7, 0.7), "loose": (0.7, 0.5, 0.5)},
    "Pedestrian": {"strict": (0.5, 0.5, 0.5), "loose": (0.5, 0.25, 0.25)},
    "Cyclist": {"strict": (0.5, 0.5, 0.5), "loose": (0.5, 0.25, 0.25)},
}
#: The devkit's neighbouring classes: ignored ground truth, never false negatives.
NEIGHBOUR = {"Car": "Van", "Pedestrian": "Person_sitting"}


# --------------------------------------------------------------------------------------------
# Input
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Objects:
    """All objects of all frames, flat, in frame order then file order."""

    frame: np.ndarray  # (N,) int64 index into the frame list
    type: np.ndarray  # (N,) str, lower case (the devkit compares with strcasecmp)
    truncated: np.ndarray  # (N,)
    occluded: np.ndarray  # (N,)
    alpha: np.ndarray  # (N,)
    bbox: np.ndarray  # (N, 4) x1 y1 x2 y2
    boxes: np.ndarray  # (N, 7) x y z h w l ry
    score: np.ndarray  # (N,); zeros for ground truth


def _flatten(labels: Sequence) -> _Objects:
    n = np.array([len(lab) for lab in labels], dtype=np.int64)
    frame = np.repeat(np.arange(len(labels)), n)
    parts = [lab for lab in labels if len(lab)]
    if not parts:
        z = np.zeros(0)
        return _Objects(
            frame, np.zeros(0, dtype="<U16"), z, np.zeros(0, np.int64), z, np.zeros((0, 4)), np.zeros((0, 7)), z
        )

    def cat(name):
        return np.concatenate([getattr(p, name) for p in parts])

    score = np.concatenate([p.score if p.score is not None else np.zeros(len(p)) for p in parts])
    return _Objects(
        frame=frame,
        type=np.char.lower(cat("type").astype(str)),
        truncated=cat("truncated").astype(np.float64),
        occluded=cat("occluded").astype(np.float64),
        alpha=cat("alpha").astype(np.float64),
        bbox=cat("bbox").astype(np.float64),
        boxes=np.concatenate([p.boxes for p in parts]).astype(np.float64),
        score=score.astype(np.float64),
    )


def read_eval_labels(gt_dir, pred_dir, ids: Sequence[str] | None = None, *, allow_no_predictions: bool = False):
    """Read the ground truth and predictions of the frames to evaluate.

    Parameters
    ----------
    gt_dir : directory of KITTI ``label_2`` files (15 columns).
    pred_dir : directory of prediction files (16 columns: a score last). A missing file
        means no detections for that frame.
    ids : frame ids (``"000123"``); None evaluates every ``*.txt`` in ``gt_dir``.
    allow_no_predictions : accept a prediction directory with no file for any frame (all AP
        0). False by default: that is almost always a wrong path or wrong frame ids.

    Returns
    -------
    gt, pred : lists of :class:`augkit.kitti.Labels`, one per frame, in ``ids`` order.
    missing : frame ids without a prediction file.

    Raises
    ------
    EvaluationError : a directory does not exist, there is no frame, or (unless
        ``allow_no_predictions``) no frame has a prediction file.
    KittiFormatError : a bad line (``path:line: ...``), e.g. a prediction without a score, or
        a ground-truth file missing for an id of the split.
    """
    gt_dir, pred_dir = Path(gt_dir), Path(pred_dir)
    for name, d in (("ground-truth", gt_dir), ("prediction", pred_dir)):
        if not d.is_dir():
            raise EvaluationError(f"{name} directory not found: {d}")
    if ids is None:
        ids = sorted(p.stem for p in gt_dir.glob("*.txt"))
    ids = list(ids)
    if not ids:
        raise EvaluationError(f"no frames to evaluate (no *.txt in {gt_dir} or an empty split)")
    # Serial on purpose: a process pool measured slower on 2 cores (the Labels travel by pickle).
    gt, pred, missing = [], [], []
    for i in ids:
        gt.append(read_label(gt_dir / f"{i}.txt", with_score=False))
        p = pred_dir / f"{i}.txt"
        if p.is_file():
            pred.append(read_label(p, with_score=True))
        else:
            pred.append(Labels.empty(with_score=True))
            missing.append(i)
    if len(missing) == len(ids) and not allow_no_predictions:
        raise EvaluationError(
            f"{pred_dir}: no prediction file for any of the {len(ids)} frames (expected e.g. "
            f"{pred_dir / (ids[0] + '.txt')}); check the path and frame ids, or allow it explicitly "
            f"(--allow-no-predictions) to score them all as no detections"
        )
    return gt, pred, missing


# --------------------------------------------------------------------------------------------
# Overlaps
# --------------------------------------------------------------------------------------------


def _frame_pairs(frame_a: np.ndarray, frame_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All (i, j) with ``frame_a[i] == frame_b[j]``; both inputs sorted. Sorted by (i, j)."""
    if len(frame_a) == 0 or len(frame_b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    nf = int(max(frame_a.max(), frame_b.max())) + 1
    nb = np.bincount(frame_b, minlength=nf)
    b_start = np.concatenate([[0], np.cumsum(nb)[:-1]])
    per_a = nb[frame_a]
    i = np.repeat(np.arange(len(frame_a)), per_a)
    block = np.concatenate([[0], np.cumsum(per_a)[:-1]])
    j = np.repeat(b_start[frame_a] - block, per_a) + np.arange(len(i))
    return i, j


def _box_overlap_pairs(det, other, criterion: int) -> np.ndarray:
    """The devkit's ``imageBoxOverlap`` for pairs: -1 IoU, 0 intersection over ``det``'s area."""
    w = np.minimum(det[:, 2], other[:, 2]) - np.maximum(det[:, 0], other[:, 0])
    h = np.minimum(det[:, 3], other[:, 3]) - np.maximum(det[:, 1], other[:, 1])
    inter = w * h
    a = (det[:, 2] - det[:, 0]) * (det[:, 3] - det[:, 1])
    if criterion == -1:
        b = (other[:, 2] - other[:, 0]) * (other[:, 3] - other[:, 1])
        den = a + b - inter
    else:
        den = a
    ok = (w > 0) & (h > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, inter / np.where(ok, den, 1.0), 0.0)


def _rotated_overlap_pairs(gt_boxes, det_boxes) -> tuple[np.ndarray, np.ndarray]:
    """Exact BEV and 3D IoU of pairs; pairs whose BEV circumcircles do not meet stay 0."""
    bev = np.zeros(len(gt_boxes))
    iou3d = np.zeros(len(gt_boxes))
    if len(gt_boxes) == 0:
        return bev, iou3d
    rg = 0.5 * np.hypot(gt_boxes[:, 4], gt_boxes[:, 5])
    rd = 0.5 * np.hypot(det_boxes[:, 4], det_boxes[:, 5])
    d = np.hypot(gt_boxes[:, 0] - det_boxes[:, 0], gt_boxes[:, 2] - det_boxes[:, 2])
    near = np.flatnonzero(d <= rg + rd)
    if len(near):
        with np.errstate(invalid="ignore", divide="ignore"):
            bev[near] = bev_iou_pairs(gt_boxes[near], det_boxes[near])
            hit = near[bev[near] > 0]
            if len(hit):
                iou3d[hit] = box3d_iou_pairs(gt_boxes[hit], det_boxes[hit])
    return bev, iou3d


# --------------------------------------------------------------------------------------------
# Matching
# --------------------------------------------------------------------------------------------


def thresholds_from_scores(scores: np.ndarray, n_gt: int, n_sample_pts: int = N_SAMPLE_PTS) -> np.ndarray:
    """The devkit's ``getThresholds``: scores of the TPs at (about) linearly spaced recall.

    Same floating-point operations as the devkit loop, so the same thresholds.
    """
    v = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    m = len(v)
    if m == 0:
        return v
    if n_gt <= 0:
        raise ValueError(f"n_gt must be positive when there are scores, got {n_gt}")
    i = np.arange(m)
    l_recall = (i + 1) / n_gt
    r_recall = np.where(i < m - 1, (i + 2) / n_gt, l_recall)
    out = []
    current = 0.0
    start = 0
    step = 1.0 / (n_sample_pts - 1.0)
    while start < m:
        take = ~((r_recall[start:] - current) < (current - l_recall[start:]))
        take[-1] = True  # the last score is always taken
        k = start + int(np.argmax(take))
        out.append(v[k])
        current += step
        start = k + 1
    return np.asarray(out)


@dataclass(frozen=True)
class _Edges:
    """Candidate (ground truth, detection) pairs of one evaluation, sorted by (gt, det)."""

    g: np.ndarray  # (E,) ground-truth index (global order = devkit order)
    d: np.ndarray  # (E,) compact detection index 0..U-1
    overlap: np.ndarray  # (E,)
    score: np.ndarray  # (E,) detection score
    ign_det: np.ndarray  # (E,) 0 valid, 1 ignored (too small)
    ign_gt: np.ndarray  # (E,) 0 valid, 1 ignored
    sim: np.ndarray | None  # (E,) orientation similarity, for AOS
    n_det: int  # U
    rounds: list  # per round: (edge positions, segment starts within them, segment lengths)


def _make_edges(g, d_global, overlap, score, ign_det, ign_gt, sim, gt_frame) -> _Edges:
    ud, d = np.unique(d_global, return_inverse=True)
    d = d.ravel()
    if len(g) == 0:
        return _Edges(g, d, overlap, score, ign_det, ign_gt, sim, 0, [])
    seg_first = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    seg_len = np.diff(np.r_[seg_first, len(g)])
    # The devkit visits ground truth in file order and a match takes the detection away from
    # later ground truth. Only ground truth sharing a candidate detection can influence each
    # other; the rest are matched all at once (round 0), the sharing ones of a frame one per
    # round, in file order.
    deg = np.bincount(d)
    shared = np.logical_or.reduceat(deg[d] > 1, seg_first)
    rnd = np.zeros(len(seg_first), dtype=np.int64)
    cs = np.flatnonzero(shared)
    if len(cs):
        fr = gt_frame[g[seg_first[cs]]]
        first = np.r_[True, fr[1:] != fr[:-1]]
        pos = np.arange(len(cs))
        rnd[cs] = pos - np.maximum.accumulate(np.where(first, pos, 0))
    rounds = []
    for r in range(int(rnd.max()) + 1):
        segs = np.flatnonzero(rnd == r)
        lens = seg_len[segs]
        sub_start = np.concatenate([[0], np.cumsum(lens)[:-1]])
        pos = np.repeat(seg_first[segs] - sub_start, lens) + np.arange(int(lens.sum()))
        rounds.append((pos, sub_start, lens))
    return _Edges(g, d, overlap, score, ign_det, ign_gt, sim, len(ud), rounds)


def _match(e: _Edges, thresholds: np.ndarray | None):
    """Run the devkit's ``computeStatistics`` matching for all frames and columns at once.

    ``thresholds`` None: the first pass (highest score wins, one column); returns the
    scores of the true positives. Otherwise one column per threshold (greatest overlap wins,
    valid detections before ignored ones); returns (tp, similarity sum, assigned (U, C)).
    """
    first_pass = thresholds is None
    C = 1 if first_pass else len(thresholds)
    assigned = np.zeros((e.n_det, C), dtype=bool)
    tp = np.zeros(C, dtype=np.int64)
    sim = np.zeros(C)
    tp_scores = []
    for pos, starts, lens in e.rounds:
        E = len(pos)
        dd = e.d[pos]
        score = e.score[pos]
        ign_det = e.ign_det[pos]
        avail = ~assigned[dd]
        at = np.arange(E)[:, None]
        if first_pass:
            avail &= (score > -1e7)[:, None]  # the devkit's NO_DETECTION sentinel
            val = np.where(avail, score[:, None], -np.inf)
            best = np.maximum.reduceat(val, starts, axis=0)
            seg = np.repeat(np.arange(len(starts)), lens)
            chosen = np.minimum.reduceat(np.where(avail & (val == best[seg]), at, E), starts, axis=0)
        else:
            avail &= score[:, None] >= thresholds[None, :]
            valid = avail & (ign_det == 0)[:, None]
            val = np.where(valid, e.overlap[pos][:, None], -np.inf)
            best = np.maximum.reduceat(val, starts, axis=0)
            seg = np.repeat(np.arange(len(starts)), lens)
            pick = np.minimum.reduceat(np.where(valid & (val == best[seg]), at, E), starts, axis=0)
            pick_ign = np.minimum.reduceat(np.where(avail & (ign_det == 1)[:, None], at, E), starts, axis=0)
            chosen = np.where(pick < E, pick, pick_ign)
        s_idx, c_idx = np.nonzero(chosen < E)
        ce = chosen[s_idx, c_idx]
        assigned[dd[ce], c_idx] = True
        is_tp = (e.ign_gt[pos[ce]] == 0) & (ign_det[ce] == 0)
        if first_pass:
            tp_scores.append(score[ce[is_tp]])
        else:
            tp += np.bincount(c_idx[is_tp], minlength=C)
            if e.sim is not None:
                sim += np.bincount(c_idx[is_tp], weights=e.sim[pos[ce[is_tp]]], minlength=C)
    if first_pass:
        return np.concatenate(tp_scores) if tp_scores else np.zeros(0)
    return tp, sim, assigned


def _curves(edges: _Edges, n_gt: int, det_score, det_counted, edge_det_counted, with_aos: bool):
    """Precision (and AOS) at the 41 sample points, made monotone as in the devkit."""
    precision = np.zeros(N_SAMPLE_PTS)
    aos = np.zeros(N_SAMPLE_PTS) if with_aos else None
    thr = thresholds_from_scores(_match(edges, None), n_gt)[:N_SAMPLE_PTS]
    if len(thr):
        tp, sim, assigned = _match(edges, thr)
        # Detections that can be FPs: valid, of the class, not covering a DontCare region.
        counted = np.sort(det_score[det_counted])
        above = len(counted) - np.searchsorted(counted, thr, side="left")
        fp = above - assigned[edge_det_counted].sum(0)
        den = tp + fp
        with np.errstate(divide="ignore", invalid="ignore"):
            precision[: len(thr)] = np.where(den > 0, tp / np.maximum(den, 1), 0.0)
            if with_aos:
                aos[: len(thr)] = np.where(den > 0, sim / np.maximum(den, 1), 0.0)
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    if with_aos:
        aos = np.maximum.accumulate(aos[::-1])[::-1]
    return precision, aos


def average_precision(curve: np.ndarray) -> dict[str, float]:
    """R11 and R40 AP in percent from a 41-point monotone precision (or AOS) curve."""
    return {"R11": float(curve[0::4].sum() / 11 * 100), "R40": float(curve[1:].sum() / 40 * 100)}


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------


def _evaluate_class(gt: _Objects, det: _Objects, cls: str) -> dict:
    name = cls.lower()
    nb = NEIGHBOUR.get(cls, "").lower()
    g_cls = gt.type == name
    g_sel = np.flatnonzero(g_cls | ((gt.type == nb) if nb else False))
    d_cls_all = det.type == name
    # The devkit casts the height to int32; for heights >= 0 `int(h) < N` is `h < N`.
    d_height_all = np.trunc(np.abs(det.bbox[:, 1] - det.bbox[:, 3]))
    d_sel = np.flatnonzero(d_cls_all | (d_height_all < max(MIN_HEIGHT)))
    d_cls = d_cls_all[d_sel]
    d_height = d_height_all[d_sel]
    d_score = det.score[d_sel]
    g_frame = gt.frame[g_sel]

    pi, pj = _frame_pairs(g_frame, det.frame[d_sel])
    gb, db = gt.boxes[g_sel][pi], det.boxes[d_sel][pj]
    ov = {"bbox": _box_overlap_pairs(det.bbox[d_sel][pj], gt.bbox[g_sel][pi], -1)}
    ov["bev"], ov["3d"] = _rotated_overlap_pairs(gb, db)
    sim_alpha = (1.0 + np.cos(gt.alpha[g_sel][pi] - det.alpha[d_sel][pj])) / 2.0
    sim_ry = (1.0 + np.cos(gb[:, 6] - db[:, 6])) / 2.0
    # AOS needs an orientation for every detection (alpha = -10 marks "none" in the devkit).
    with_aos = not np.any(det.alpha[d_cls_all] == -10)

    # Detections of the class covering a DontCare region, per minimum bbox overlap.
    dc = np.flatnonzero(gt.type == "dontcare")
    ci, cj = _frame_pairs(det.frame[d_sel], gt.frame[dc])
    dc_ratio = _box_overlap_pairs(det.bbox[d_sel][ci], gt.bbox[dc][cj], 0)

    def in_dontcare(min_ov):
        out = np.zeros(len(d_sel), dtype=bool)
        out[ci[dc_ratio > min_ov]] = True
        return out

    g_height = gt.bbox[g_sel, 3] - gt.bbox[g_sel, 1]
    result = {s: {r: {m: [0.0, 0.0, 0.0] for m in METRICS + AHS_METRICS} for r in RECALL_SETS} for s in IOU_SETS}
    for k in range(3):
        ignore = (
            (gt.occluded[g_sel] > MAX_OCCLUSION[k])
            | (gt.truncated[g_sel] > MAX_TRUNCATION[k])
            | (g_height <= MIN_HEIGHT[k])
        )
        ign_gt = np.where(g_cls[g_sel] & ~ignore, 0, 1)
        n_gt = int((ign_gt == 0).sum())
        ign_det = np.where(d_height < MIN_HEIGHT[k], 1, np.where(d_cls, 0, -1))
        cache = {}
        for s in IOU_SETS:
            for mi, metric in enumerate(("bbox", "bev", "3d")):
                min_ov = MIN_OVERLAP[cls][s][mi]
                key = (metric, min_ov)
                if key not in cache:
                    m = (ov[metric] > min_ov) & (ign_det[pj] != -1)
                    dc_hit = in_dontcare(min_ov) if metric == "bbox" else np.zeros(len(d_sel), bool)
                    counted = (ign_det == 0) & ~dc_hit
                    edges = _make_edges(
                        pi[m],
                        pj[m],
                        ov[metric][m],
                        d_score[pj[m]],
                        ign_det[pj[m]],
                        ign_gt[pi[m]],
                        (sim_alpha if metric == "bbox" else sim_ry)[m],
                        g_frame,
                    )
                    ud = np.unique(pj[m])
                    cache[key] = _curves(edges, n_gt, d_score, counted, counted[ud], with_aos)
                precision, aos = cache[key]
                # Orientation similarity under the metric's matching: AOS for bbox, AHS otherwise.
                sim_name = "aos" if metric == "bbox" else f"{metric}_ahs"
                for r in RECALL_SETS:
                    result[s][r][metric][k] = average_precision(precision)[r]
                    result[s][r][sim_name][k] = average_precision(aos)[r] if aos is not None else None
    return result


def evaluate_labels(gt: Sequence, pred: Sequence, classes: Sequence[str] = ("Car",)) -> dict:
    """KITTI AP of predictions against ground truth, one :class:`augkit.kitti.Labels` per frame.

    Returns
    -------
    dict ``{class: {"strict"|"loose": {"R11"|"R40": {"bbox"|"aos"|"bev"|"3d": [easy,
    moderate, hard]}}}}``, AP in percent; each innermost dict also has ``"bev_ahs"`` and
    ``"3d_ahs"``: AOS's similarity ``(1 + cos(ry_gt - ry_det)) / 2`` under BEV / 3D matching
    (average heading similarity, as devkit forks report it). AOS and AHS are None where a
    detection of the class has no orientation (``alpha == -10``); the devkit then skips AOS.
    """
    if len(gt) != len(pred):
        raise ValueError(f"gt and pred need one entry per frame, got {len(gt)} and {len(pred)}")
    for c in classes:
        if c not in MIN_OVERLAP:
            raise EvaluationError(f"unknown class {c!r}; valid: {', '.join(MIN_OVERLAP)}")
    g, d = _flatten(gt), _flatten(pred)
    return {c: _evaluate_class(g, d, c) for c in classes}


def evaluate(
    gt_dir,
    pred_dir,
    ids: Sequence[str] | None = None,
    classes: Sequence[str] = ("Car",),
    *,
    allow_no_predictions: bool = False,
) -> dict:
    """Evaluate a prediction directory against a KITTI label directory.

    See :func:`read_eval_labels` for the inputs and :func:`evaluate_labels` for the result.
    """
    gt, pred, _ = read_eval_labels(gt_dir, pred_dir, ids, allow_no_predictions=allow_no_predictions)
    return evaluate_labels(gt, pred, classes)


def format_table(results: dict) -> str:
    """The results as a fixed-width text table, one row per class, IoU set and metric."""
    head = f"{'class':<11}{'iou':<8}{'metric':<7}" + "".join(
        f"{r + ' ' + d[:3]:>9}" for r in RECALL_SETS for d in DIFFICULTIES
    )
    lines = [head, "-" * len(head)]
    for cls, per_set in results.items():
        for s, per_r in per_set.items():
            for m in METRICS:
                vals = [v for r in RECALL_SETS for v in per_r[r][m]]
                cells = "".join(f"{'-':>9}" if v is None else f"{v:9.2f}" for v in vals)
                lines.append(f"{cls:<11}{s:<8}{m:<7}{cells}")
    return "\n".join(lines)
