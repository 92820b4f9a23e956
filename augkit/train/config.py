"""Trainer configuration: one frozen dataclass, two presets, JSON overrides.

Presets: :func:`cpu_smoke` (a compact model on small images that overfits a handful of
frames in minutes on 2 CPU cores) and :func:`paper_gpu` (section 3 / implementation details
of ROI-10D: SGD with momentum, batch 8, lr 0.001 with linear warm-up, x0.1 at 120k and 180k
of 200k iterations, scale jitter and horizontal flips, shorter side 600 at test). A config
file overrides fields of a preset and rejects unknown keys.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from augkit.errors import TrainConfigError

__all__ = ["PRESETS", "TrainConfig", "TrainConfigError", "cpu_smoke", "load_config", "override", "paper_gpu"]


#: The fields that decide the shapes of the weights (:meth:`TrainConfig.model_signature`).
MODEL_KEYS = (
    "widths",
    "blocks",
    "fpn_channels",
    "head_convs",
    "anchor_sizes",
    "anchor_scales",
    "anchor_ratios",
    "depth_widths",
    "fusion_channels",
    "roi_size",
    "lift_hidden",
    "shape_dim",
    "classes",
)


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run (the data roots and the output folder excepted)."""

    preset: str = "cpu_smoke"
    """Name of the preset this config started from (informational)."""
    # --- model -------------------------------------------------------------------------
    widths: tuple[int, ...] = (16, 32, 64, 128)
    """Channels of the four ResNet stages (strides 4, 8, 16, 32); ResNet-34 is (64, 128, 256, 512)."""
    blocks: tuple[int, ...] = (1, 1, 1, 1)
    """Basic blocks per stage; ResNet-34 is (3, 4, 6, 3)."""
    fpn_channels: int = 48
    """Channels of the FPN levels P3-P5 and of the heads."""
    head_convs: int = 1
    """3x3 conv layers in each RetinaNet subnet (4 in RetinaNet)."""
    anchor_sizes: tuple[float, ...] = (16.0, 32.0, 64.0)
    """Anchor base size in input pixels on P3, P4, P5."""
    anchor_scales: tuple[float, ...] = (1.0, 1.41)
    """Anchor size multipliers per level."""
    anchor_ratios: tuple[float, ...] = (0.5, 1.0)
    """Anchor height / width ratios (cars are wider than tall)."""
    depth_widths: tuple[int, ...] = (8, 16, 32)
    """Channels of the depth stream's encoder stages (strides 4, 8, 16); its output is at stride 4."""
    fusion_channels: int = 16
    """Channels of each modality after its fusion block (two 3x3 convs with GroupNorm)."""
    roi_size: int = 7
    """RoIAlign output size (square)."""
    roi_sampling_ratio: int = 2
    """RoIAlign samples per bin and axis (fixed)."""
    lift_hidden: int = 256
    """Width of the lifting heads' shared fully connected layer."""
    shape_dim: int = 6
    """Dimension of the shape latent (the shape space's)."""
    class_mean_whl: tuple[float, float, float] = (1.63, 1.53, 3.88)
    """Car mean extents w, h, l (m); the extent head regresses the log-ratio to it."""
    # --- data --------------------------------------------------------------------------
    classes: tuple[str, ...] = ("Car",)
    """Classes trained and predicted (one 3D class: the paper's Car)."""
    train_short_side: int = 160
    """Shorter image side at training (before scale jitter), pixels."""
    test_short_side: int = 160
    """Shorter image side at test, pixels (600 in the paper)."""
    scale_jitter: tuple[float, float] = (0.9, 1.1)
    """Uniform range of the training scale factor."""
    flip_prob: float = 0.5
    """Probability of a horizontal flip (3D labels mirrored)."""
    depth_source: Literal["auto", "lidar", "depth_2", "folder"] = "auto"
    """Depth supervision: ``auto`` = ``depth_2`` when the frame has one, else the LIDAR completed
    by :func:`augkit.depth.complete_depth`; ``folder`` reads ``depth_folder`` (any monocular model)."""
    depth_folder: str = ""
    """Folder of precomputed depth PNGs ``NNNNNN.png`` (with ``depth_source = folder``)."""
    min_box_height: float = 10.0
    """Ground-truth cars with a 2D box lower than this (input pixels, after resizing) are ignored."""
    # --- optimisation ------------------------------------------------------------------
    optimizer: Literal["sgd", "adam"] = "adam"
    """``sgd``: SGD with momentum (the paper); ``adam``: AdamW (converges in few iterations on a CPU).
    Any other value is an error (:func:`override`)."""
    lr: float = 1e-3
    """Base learning rate."""
    momentum: float = 0.9
    """SGD momentum."""
    weight_decay: float = 1e-4
    """L2 weight decay."""
    batch_size: int = 2
    """Images per iteration."""
    max_iters: int = 300
    """Iterations of the run."""
    warmup_iters: int = 20
    """Linear learning-rate warm-up from 1/10 of ``lr``."""
    lr_steps: tuple[int, ...] = (220, 280)
    """Iterations at which the learning rate is multiplied by ``lr_gamma``."""
    clip_grad_norm: float = 100.0
    """Gradient clipping (total norm); a guard against the first lifting steps, not a regulariser."""
    lr_gamma: float = 0.1
    """Learning-rate decay factor."""
    lift_warmup_iters: int = 100
    """Iterations with separate per-component losses before the lifting loss takes over."""
    rois_per_image: int = 16
    """RoIs sampled around the ground-truth boxes for the lifting heads per image."""
    roi_jitter: float = 0.1
    """RoI jitter: corners moved by up to this fraction of the box size."""
    loss_weights: dict = field(
        default_factory=lambda: {
            "cls": 1.0,
            "box": 1.0,
            "depth_map": 1.0,
            "lift": 1.0,
            "quat": 1.0,
            "centroid": 1.0,
            "depth": 1.0,
            "extents": 1.0,
            "shape": 0.1,
        }
    )
    """Weights of the loss terms (separate terms during the lift warm-up, ``lift`` afterwards)."""
    checkpoint_every: int = 100
    """Iterations between checkpoints (and at the end)."""
    log_every: int = 10
    """Iterations between metrics records."""
    seed: int = 0
    """Seed of the data order, augmentation and initialisation."""
    # --- inference ---------------------------------------------------------------------
    score_threshold: float = 0.05
    """Minimum 2D score kept before NMS."""
    nms_2d: float = 0.65
    """2D NMS IoU before lifting (the paper's 0.65)."""
    nms_bev: float = 0.05
    """Bird's-eye-view NMS IoU after lifting (the paper's 0.05)."""
    max_detections: int = 50
    """Detections kept per image after the 2D NMS."""
    score_with_3d: bool = False
    """Multiply the 2D score by the 3D confidence head's output."""

    def model_signature(self) -> str:
        """Hash of the fields that decide the shapes of the weights (a checkpoint must match it)."""
        text = json.dumps({k: getattr(self, k) for k in MODEL_KEYS}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def cpu_smoke() -> TrainConfig:
    """Compact model (1.35 M parameters), 160-pixel images, AdamW: overfits a few frames in minutes on 2 cores."""
    return TrainConfig()


def paper_gpu() -> TrainConfig:
    """The paper's recipe (ResNet-34-FPN, SGD + momentum, batch 8, 200k iterations)."""
    return TrainConfig(
        preset="paper_gpu",
        widths=(64, 128, 256, 512),
        blocks=(3, 4, 6, 3),
        fpn_channels=256,
        head_convs=4,
        anchor_sizes=(32.0, 64.0, 128.0),
        anchor_scales=(1.0, 1.26, 1.59),
        anchor_ratios=(0.5, 1.0, 2.0),
        depth_widths=(32, 64, 128),
        fusion_channels=128,
        roi_size=7,
        lift_hidden=1024,
        train_short_side=600,
        test_short_side=600,
        scale_jitter=(0.8, 1.2),
        optimizer="sgd",
        lr=1e-3,
        momentum=0.9,
        batch_size=8,
        max_iters=200_000,
        warmup_iters=1000,
        lr_steps=(120_000, 180_000),
        lift_warmup_iters=20_000,
        rois_per_image=64,
        checkpoint_every=5000,
        log_every=50,
    )


PRESETS = {"cpu_smoke": cpu_smoke, "paper_gpu": paper_gpu}


def _coerce(name: str, value, default, path):
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise TrainConfigError(f"{path}: {name} must be a list, got {value!r}")
        return tuple(value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise TrainConfigError(f"{path}: {name} must be true or false, got {value!r}")
        return value
    if isinstance(default, (int, float)) and not isinstance(value, bool) and isinstance(value, (int, float)):
        if isinstance(default, int) and not float(value).is_integer():
            raise TrainConfigError(f"{path}: {name} must be an integer, got {value!r}")
        return type(default)(value)
    if isinstance(default, dict):
        if not isinstance(value, dict) or set(value) - set(default):
            raise TrainConfigError(f"{path}: {name} keys must be among {sorted(default)}, got {value!r}")
        return {**default, **{k: float(v) for k, v in value.items()}}
    if type(value) is not type(default):
        raise TrainConfigError(f"{path}: {name} must be {type(default).__name__}, got {value!r}")
    return value


def override(cfg: TrainConfig, values: dict, source: str = "<overrides>") -> TrainConfig:
    """``cfg`` with ``values`` replaced; unknown keys raise, listing the valid ones."""
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise TrainConfigError(f"{source}: unknown config key(s) {', '.join(unknown)}; valid: {', '.join(names)}")
    out = dataclasses.replace(cfg, **{k: _coerce(k, v, getattr(cfg, k), source) for k, v in values.items()})
    if len(out.classes) != 1:
        raise TrainConfigError(
            f"{source}: classes must name one class (the 3D heads and class mean are per class), got "
            f"{list(out.classes)}"
        )
    if out.depth_source == "folder" and not out.depth_folder:
        raise TrainConfigError(f"{source}: depth_source 'folder' needs depth_folder")
    if out.optimizer not in ("sgd", "adam"):
        raise TrainConfigError(f"{source}: optimizer must be sgd or adam (AdamW), got {out.optimizer!r}")
    if out.depth_source not in ("auto", "lidar", "depth_2", "folder"):
        raise TrainConfigError(
            f"{source}: depth_source must be auto, lidar, depth_2 or folder, got {out.depth_source!r}"
        )
    return out


def load_config(path: str | os.PathLike | None, preset: str = "cpu_smoke") -> TrainConfig:
    """A preset, overridden by a JSON file (``"preset": NAME`` in the file picks the base)."""
    if preset not in PRESETS:
        raise TrainConfigError(f"unknown preset {preset!r}; valid: {', '.join(PRESETS)}")
    if path is None:
        return PRESETS[preset]()
    path = Path(path)
    if not path.is_file():
        raise TrainConfigError(f"{path}: config file not found")
    text = path.read_text(encoding="utf-8")
    try:
        values = json.loads(text)
    except json.JSONDecodeError as e:
        raise TrainConfigError(f"{path}:{e.lineno}: not valid JSON: {e.msg}") from None
    if not isinstance(values, dict):
        raise TrainConfigError(f"{path}: expected a mapping of config keys, got {type(values).__name__}")
    base = values.pop("preset", preset)
    if base not in PRESETS:
        raise TrainConfigError(f"{path}: unknown preset {base!r}; valid: {', '.join(PRESETS)}")
    return override(PRESETS[base](), values, str(path))
