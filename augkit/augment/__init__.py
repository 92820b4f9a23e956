"""Synthetic augmentation of KITTI frames (section 3.4 of ROI-10D): compositing with an exact
depth test, labels (new cars and updated real ones), masks, depth, the resumable dataset run
(:func:`render_dataset`); the one-command pipeline is :func:`augkit.build.build_dataset`."""

from augkit.augment.dataset import RenderSummary, render_dataset
from augkit.augment.frame import AugmentConfig, AugmentedFrame, Augmenter, FrameInputs, augment_frame

__all__ = [
    "AugmentConfig",
    "AugmentedFrame",
    "Augmenter",
    "FrameInputs",
    "augment_frame",
    "RenderSummary",
    "render_dataset",
]
