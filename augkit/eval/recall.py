"""The ROI-10D recall analysis: recall at BEV IoU 0.5 per depth bin and per orientation bin,
shown over the ground-truth distribution of the same bins (paper, "Pose Recall vs. Training
Data").

A ground-truth object counts as recalled when a detection of its class in the same frame has
a BEV IoU above ``min_iou`` with it. Cars do not overlap in the bird's-eye view, so one
detection cannot recall two of them and no one-to-one matching is needed. Orientation is
``rotation_y`` in degrees, KITTI's convention: 0 faces camera-right (+x).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from augkit.eval.kitti_eval import (
    DIFFICULTIES,
    MAX_OCCLUSION,
    MAX_TRUNCATION,
    MIN_HEIGHT,
    MIN_OVERLAP,
    EvaluationError,
    _flatten,
    _frame_pairs,
)
from augkit.geometry.iou import bev_iou_pairs
from augkit.io import atomic_path

DEPTH_EDGES_M = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, np.inf)
ORIENTATION_EDGES_DEG = tuple(float(a) for a in range(-180, 181, 30))


@dataclass(frozen=True)
class RecallBins:
    """Recall over bins of one ground-truth quantity.

    ``edges`` (B + 1,) bin edges (the last may be ``inf``); ``n_gt`` (B,) int, ground-truth
    objects per bin; ``n_recalled`` (B,) int, of those, the recalled ones; ``quantity`` names
    the binned value and its unit, e.g. ``"depth z [m]"``.
    """

    edges: np.ndarray
    n_gt: np.ndarray
    n_recalled: np.ndarray
    quantity: str

    @property
    def recall(self) -> np.ndarray:
        """(B,) recall in [0, 1]; NaN for bins without ground truth."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.n_gt > 0, self.n_recalled / np.maximum(self.n_gt, 1), np.nan)

    @property
    def labels(self) -> list[str]:
        """Bin names as ``"a…b"``, the open last one as ``"a+"``."""
        e = self.edges
        fmt = lambda v: f"{v:g}"  # noqa: E731
        return [f"{fmt(a)}+" if np.isinf(b) else f"{fmt(a)}\u2026{fmt(b)}" for a, b in zip(e[:-1], e[1:])]


def _bin(values, edges) -> np.ndarray:
    """Bin index of each value, -1 outside; bins are [a, b), the last also takes b."""
    edges = np.asarray(edges, dtype=np.float64)
    idx = np.searchsorted(edges, values, side="right") - 1
    idx = np.where(values == edges[-1], len(edges) - 2, idx)
    return np.where((idx >= 0) & (idx < len(edges) - 1), idx, -1)


def recall_by_bins(
    gt: Sequence,
    pred: Sequence,
    *,
    cls: str = "Car",
    difficulty: str | None = "moderate",
    min_iou: float = 0.5,
    min_score: float | None = None,
    depth_edges_m: Sequence[float] = DEPTH_EDGES_M,
    orientation_edges_deg: Sequence[float] = ORIENTATION_EDGES_DEG,
) -> dict[str, RecallBins]:
    """Recall at BEV IoU ``> min_iou`` per depth bin and per orientation bin.

    Parameters
    ----------
    gt, pred : one :class:`augkit.kitti.Labels` per frame.
    cls : the evaluated class.
    difficulty : "easy" | "moderate" | "hard" selects ground truth with the KITTI filters
        (height, occlusion, truncation) of that level; None takes all of the class.
    min_score : detections below it are dropped; None keeps all.

    Returns
    -------
    ``{"depth": RecallBins, "orientation": RecallBins}``.
    """
    if cls not in MIN_OVERLAP:
        raise EvaluationError(f"unknown class {cls!r}; valid: {', '.join(MIN_OVERLAP)}")
    if difficulty is not None and difficulty not in DIFFICULTIES:
        raise EvaluationError(f"unknown difficulty {difficulty!r}; valid: {', '.join(DIFFICULTIES)} or None")
    if len(gt) != len(pred):
        raise ValueError(f"gt and pred need one entry per frame, got {len(gt)} and {len(pred)}")
    g, d = _flatten(gt), _flatten(pred)
    gsel = g.type == cls.lower()
    if difficulty is not None:
        k = DIFFICULTIES.index(difficulty)
        height = g.bbox[:, 3] - g.bbox[:, 1]
        gsel &= (g.occluded <= MAX_OCCLUSION[k]) & (g.truncated <= MAX_TRUNCATION[k]) & (height > MIN_HEIGHT[k])
    gi = np.flatnonzero(gsel)
    dsel = d.type == cls.lower()
    if min_score is not None:
        dsel &= d.score >= min_score
    di = np.flatnonzero(dsel)

    pi, pj = _frame_pairs(g.frame[gi], d.frame[di])
    a, b = g.boxes[gi][pi], d.boxes[di][pj]
    near = np.hypot(a[:, 0] - b[:, 0], a[:, 2] - b[:, 2]) <= 0.5 * (
        np.hypot(a[:, 4], a[:, 5]) + np.hypot(b[:, 4], b[:, 5])
    )
    hit = np.zeros(len(gi), dtype=bool)
    if near.any():
        with np.errstate(invalid="ignore", divide="ignore"):
            iou = bev_iou_pairs(a[near], b[near])
        hit[pi[near][iou > min_iou]] = True

    boxes = g.boxes[gi]
    depth = boxes[:, 2]
    ry_deg = np.degrees((boxes[:, 6] + np.pi) % (2 * np.pi) - np.pi)
    out = {}
    for key, values, edges, quantity in (
        ("depth", depth, depth_edges_m, "depth z [m]"),
        ("orientation", ry_deg, orientation_edges_deg, "rotation_y [deg]  (0: facing right, -90: driving away)"),
    ):
        edges = np.asarray(edges, dtype=np.float64)
        if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0):
            raise EvaluationError(f"{key} bin edges must increase, got {edges.tolist()}")
        idx = _bin(values, edges)
        nb = len(edges) - 1
        ok = idx >= 0
        out[key] = RecallBins(
            edges=edges,
            n_gt=np.bincount(idx[ok], minlength=nb),
            n_recalled=np.bincount(idx[ok & hit], minlength=nb),
            quantity=quantity,
        )
    return out


def plot_recall(bins: dict[str, RecallBins], path: str | os.PathLike, *, title: str = "", min_iou: float = 0.5) -> None:
    """Save a PNG: per panel, recall (line, left axis) over the ground-truth share (bars, right axis).

    Written atomically: a failed save leaves no file.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.2), dpi=110, layout="constrained")
    panels = [k for k in ("depth", "orientation") if k in bins]
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, key in zip(axes, panels):
        rb = bins[key]
        x = np.arange(len(rb.n_gt))
        share = 100.0 * rb.n_gt / max(int(rb.n_gt.sum()), 1)
        # Bars (the distribution) on a twin axis drawn behind the recall curve.
        ax_gt = ax.twinx()
        ax.set_zorder(ax_gt.get_zorder() + 1)
        ax.patch.set_visible(False)
        ax_gt.bar(
            x,
            share,
            width=0.8,
            color="#c9d3df",
            edgecolor="#8c9bb0",
            label="ground-truth share (count at the bar's foot)",
        )
        for xi, n in zip(x, rb.n_gt):
            ax_gt.text(xi, 0.5, str(int(n)), ha="center", va="bottom", fontsize=7, color="#4a5a70")
        ax_gt.set_ylabel("share of ground truth [%]", color="#4a5a70")
        ax_gt.set_ylim(0, max(float(share.max()) * 1.25, 1.0))
        rec = 100.0 * rb.recall
        ax.plot(x, rec, "-o", color="#c0392b", lw=2, ms=5, label=f"recall (BEV IoU > {min_iou:g})")
        for xi, r in zip(x, rec):
            if np.isfinite(r):
                ax.annotate(
                    f"{r:.0f}",
                    (xi, r),
                    textcoords="offset points",
                    xytext=(0, 6),
                    ha="center",
                    fontsize=7,
                    color="#c0392b",
                )
        ax.set_ylim(0, 112)
        ax.set_ylabel("recall [%]", color="#c0392b")
        ax.set_xticks(x)
        ax.set_xticklabels(rb.labels, rotation=45 if len(x) > 9 else 0, fontsize=8)
        ax.set_xlabel(rb.quantity)
        ax.grid(axis="y", alpha=0.3)
        total = int(rb.n_gt.sum())
        overall = 100.0 * rb.n_recalled.sum() / max(total, 1)
        ax.set_title(
            f"{'Depth' if key == 'depth' else 'Orientation'}: {overall:.1f} % of {total} recalled", fontsize=10
        )
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax_gt.get_legend_handles_labels()
    # One legend for both panels, outside the data.
    fig.legend(h1 + h2, l1 + l2, loc="outside lower center", ncols=2, fontsize=9, frameon=False)
    if title:
        fig.suptitle(title, fontsize=11)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
