"""A naive, loop-for-loop transliteration of the KITTI devkit (``evaluate_object.cpp``:
``cleanData``, ``computeStatistics``, ``getThresholds``, ``eval_class``), frame by frame and
threshold by threshold, as the reference the vectorised :mod:`augkit.eval.kitti_eval` is
tested against. Overlaps come from :mod:`augkit.geometry` (exact), DontCare acts in the image
plane only (see the module docstring of ``kitti_eval``).

The protocol's limits are written here from the devkit's source, **not imported** from the code
under test, so that a wrong limit there fails the comparison.
"""

from __future__ import annotations

import math

import numpy as np

from augkit.geometry import bev_iou, box3d_iou

# evaluate_object.cpp (asharakeh/kitti_native_evaluation, the R40 copy), cleanData():
MIN_HEIGHT = (40, 25, 25)  # ground truth ignored when height <= MIN_HEIGHT (the R40 copy's test)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
# MIN_OVERLAP[metric][class] in the devkit, here per class and set as (bbox, bev, 3d). "loose"
# is the alternative line left commented out in prclibo/kitti_eval.
MIN_OVERLAP = {
    "Car": {"strict": (0.7, 0.7, 0.7), "loose": (0.7, 0.5, 0.5)},
    "Pedestrian": {"strict": (0.5, 0.5, 0.5), "loose": (0.5, 0.25, 0.25)},
    "Cyclist": {"strict": (0.5, 0.5, 0.5), "loose": (0.5, 0.25, 0.25)},
}
NEIGHBOUR = {"Car": "Van", "Pedestrian": "Person_sitting"}

NO_DETECTION = -10000000


def get_thresholds(v, n_gt, n_sample_pts=41):
    v = sorted(v, reverse=True)
    t = []
    current_recall = 0.0
    for i in range(len(v)):
        l_recall = (i + 1) / n_gt
        r_recall = (i + 2) / n_gt if i < len(v) - 1 else l_recall
        if (r_recall - current_recall) < (current_recall - l_recall) and i < len(v) - 1:
            continue
        t.append(v[i])
        current_recall += 1.0 / (n_sample_pts - 1.0)
    return t


def image_box_overlap(a, b, criterion=-1):
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    w, h = x2 - x1, y2 - y1
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    a_area = (a[2] - a[0]) * (a[3] - a[1])
    b_area = (b[2] - b[0]) * (b[3] - b[1])
    if criterion == -1:
        return inter / (a_area + b_area - inter)
    return inter / a_area if criterion == 0 else inter / b_area


def clean_data(cls, gt, det, k):
    name = cls.lower()
    nb = NEIGHBOUR.get(cls, "").lower()
    ignored_gt, dc, ignored_det, n_gt = [], [], [], 0
    for i in range(len(gt)):
        t = str(gt.type[i]).lower()
        height = gt.bbox[i, 3] - gt.bbox[i, 1]
        if t == name:
            valid = 1
        elif nb and t == nb:
            valid = 0
        else:
            valid = -1
        ignore = gt.occluded[i] > MAX_OCCLUSION[k] or gt.truncated[i] > MAX_TRUNCATION[k] or height <= MIN_HEIGHT[k]
        if valid == 1 and not ignore:
            ignored_gt.append(0)
            n_gt += 1
        elif valid == 0 or (ignore and valid == 1):
            ignored_gt.append(1)
        else:
            ignored_gt.append(-1)
    for i in range(len(gt)):
        if str(gt.type[i]).lower() == "dontcare":
            dc.append(gt.bbox[i])
    for j in range(len(det)):
        valid = 1 if str(det.type[j]).lower() == name else -1
        height = int(abs(det.bbox[j, 1] - det.bbox[j, 3]))
        if height < MIN_HEIGHT[k]:
            ignored_det.append(1)
        elif valid == 1:
            ignored_det.append(0)
        else:
            ignored_det.append(-1)
    return ignored_gt, dc, ignored_det, n_gt


def compute_statistics(
    gt, det, dc, ignored_gt, ignored_det, overlaps, dc_overlaps, min_ov, sim, compute_fp, thresh=0.0
):
    """``overlaps[j][i]`` det j vs gt i; ``dc_overlaps[j][i]`` det j vs DontCare i (criterion 0)
    or None; ``sim[j][i]`` orientation similarity of det j and gt i."""
    tp = fp = fn = 0
    similarity = 0.0
    v = []
    sims = []
    nd = len(det)
    assigned = [False] * nd
    ignored_threshold = [compute_fp and det.score[j] < thresh for j in range(nd)]
    for i in range(len(gt)):
        if ignored_gt[i] == -1:
            continue
        det_idx = -1
        valid_detection = NO_DETECTION
        max_overlap = 0.0
        assigned_ignored_det = False
        for j in range(nd):
            if ignored_det[j] == -1 or assigned[j] or ignored_threshold[j]:
                continue
            overlap = overlaps[j][i]
            if not compute_fp and overlap > min_ov and det.score[j] > valid_detection:
                det_idx = j
                valid_detection = det.score[j]
            elif (
                compute_fp
                and overlap > min_ov
                and (overlap > max_overlap or assigned_ignored_det)
                and ignored_det[j] == 0
            ):
                max_overlap = overlap
                det_idx = j
                valid_detection = 1
                assigned_ignored_det = False
            elif compute_fp and overlap > min_ov and valid_detection == NO_DETECTION and ignored_det[j] == 1:
                det_idx = j
                valid_detection = 1
                assigned_ignored_det = True
        if valid_detection == NO_DETECTION and ignored_gt[i] == 0:
            fn += 1
        elif valid_detection != NO_DETECTION and (ignored_gt[i] == 1 or ignored_det[det_idx] == 1):
            assigned[det_idx] = True
        elif valid_detection != NO_DETECTION:
            tp += 1
            v.append(det.score[det_idx])
            sims.append(sim[det_idx][i])
            assigned[det_idx] = True
    if compute_fp:
        for j in range(nd):
            if not (assigned[j] or ignored_det[j] == -1 or ignored_det[j] == 1 or ignored_threshold[j]):
                fp += 1
        nstuff = 0
        if dc_overlaps is not None:
            for i in range(len(dc)):
                for j in range(nd):
                    if assigned[j] or ignored_det[j] in (-1, 1) or ignored_threshold[j]:
                        continue
                    if dc_overlaps[j][i] > min_ov:
                        assigned[j] = True
                        nstuff += 1
        fp -= nstuff
        if tp > 0 or fp > 0:
            similarity = float(sum(sims))
        else:
            similarity = -1
    return tp, fp, fn, similarity, v


def eval_class(gts, dets, cls, k, metric, min_ov):
    """Precision and similarity curves (41 points, monotone) of one class / difficulty / metric."""
    frames = []
    v_all, n_gt = [], 0
    for gt, det in zip(gts, dets):
        ig, dc, idet, n = clean_data(cls, gt, det, k)
        n_gt += n
        if metric == "bbox":
            ov = [[image_box_overlap(det.bbox[j], gt.bbox[i]) for i in range(len(gt))] for j in range(len(det))]
            dco = [[image_box_overlap(det.bbox[j], d, 0) for d in dc] for j in range(len(det))]
            sim = [[(1 + math.cos(gt.alpha[i] - det.alpha[j])) / 2 for i in range(len(gt))] for j in range(len(det))]
        else:
            fn = bev_iou if metric == "bev" else box3d_iou
            ov = (
                fn(gt.boxes, det.boxes).T.tolist()
                if len(gt) and len(det)
                else [[0.0] * len(gt) for _ in range(len(det))]
            )
            dco = None
            sim = [
                [(1 + math.cos(gt.rotation_y[i] - det.rotation_y[j])) / 2 for i in range(len(gt))]
                for j in range(len(det))
            ]
        frames.append((gt, det, dc, ig, idet, ov, dco, sim))
        v_all += compute_statistics(gt, det, dc, ig, idet, ov, dco, min_ov, sim, False)[4]
    thresholds = get_thresholds(v_all, n_gt)
    tp = np.zeros(len(thresholds))
    fp = np.zeros(len(thresholds))
    similarity = np.zeros(len(thresholds))
    for gt, det, dc, ig, idet, ov, dco, sim in frames:
        for t, th in enumerate(thresholds):
            a, b, _, s, _ = compute_statistics(gt, det, dc, ig, idet, ov, dco, min_ov, sim, True, th)
            tp[t] += a
            fp[t] += b
            if s != -1:
                similarity[t] += s
    precision = np.zeros(41)
    aos = np.zeros(41)
    for t in range(len(thresholds)):
        precision[t] = tp[t] / (tp[t] + fp[t]) if tp[t] + fp[t] > 0 else 0.0
        aos[t] = similarity[t] / (tp[t] + fp[t]) if tp[t] + fp[t] > 0 else 0.0
    for t in range(len(thresholds)):
        precision[t] = precision[t:].max()
        aos[t] = aos[t:].max()
    return precision, aos


def evaluate_reference(gts, dets, cls):
    """Same layout as :func:`augkit.eval.evaluate_labels` for one class."""
    out = {}
    for s in ("strict", "loose"):
        out[s] = {r: {} for r in ("R11", "R40")}
        for mi, metric in enumerate(("bbox", "bev", "3d")):
            sim_name = "aos" if metric == "bbox" else f"{metric}_ahs"
            for r in ("R11", "R40"):
                out[s][r][metric] = [0.0] * 3
                out[s][r][sim_name] = [0.0] * 3
            for k in range(3):
                p, a = eval_class(gts, dets, cls, k, metric, MIN_OVERLAP[cls][s][mi])
                out[s]["R11"][metric][k] = p[0::4].sum() / 11 * 100
                out[s]["R40"][metric][k] = p[1:].sum() / 40 * 100
                out[s]["R11"][sim_name][k] = a[0::4].sum() / 11 * 100
                out[s]["R40"][sim_name][k] = a[1:].sum() / 40 * 100
    return out
