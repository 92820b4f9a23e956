"""Evaluation: the official KITTI object protocol and the ROI-10D recall analysis (numpy only;
matplotlib is imported by the plot function alone)."""

from augkit.eval.kitti_eval import (
    DIFFICULTIES,
    MIN_OVERLAP,
    EvaluationError,
    average_precision,
    evaluate,
    evaluate_labels,
    format_table,
    read_eval_labels,
    thresholds_from_scores,
)
from augkit.eval.recall import RecallBins, plot_recall, recall_by_bins

__all__ = [n for n in dir() if not n.startswith("_")]
