"""The three arms of the ablation (ROI-10D Table 3 / the recall figure) as trainer configs and data.

=====================  ==========================================  ============================
arm                    loss (augkit.train.losses.compute_losses)   data
=====================  ==========================================  ============================
``baseline``           separate per-term losses for every          the train frames
                       iteration (``lift_warmup_iters = max_iters``)
``lifting``            separate terms for the warm-up, then the    the train frames
                       lifting loss (the preset's switch point)
``lifting+synthetic``  as ``lifting``                              the train frames + their
                                                                   augmented copies
=====================  ==========================================  ============================

Every arm gets the same shape latents (the annotation of the train frames, ``SHAPES.jsonl`` of
the augmented set's build), the same preset, seed and length: the loss variant and the data are
the only differences. A run shorter or longer than its preset (``--max-iters``) keeps the
preset's schedule in proportion: warm-up, learning-rate steps and the lifting switch scale with
``max_iters / preset.max_iters`` (``paper_gpu``'s 20k of 200k stays a tenth of the run).
"""

from __future__ import annotations

import dataclasses

from augkit.experiment.errors import ExperimentError
from augkit.train.config import PRESETS, TrainConfig, override

__all__ = ["ARMS", "CPU_SMOKE_MAX_ITERS", "arm_config", "parse_arms", "scaled_preset", "uses_synthetic"]

ARMS = ("baseline", "lifting", "lifting+synthetic")

#: ``--max-iters`` default of ``--preset cpu_smoke``: a smoke test of the whole chain in minutes on a
#: CPU (the preset's own 300 is its overfit demo). ``paper_gpu`` runs its 200k unless told otherwise.
CPU_SMOKE_MAX_ITERS = 40


def parse_arms(text: str) -> tuple[str, ...]:
    """``--arms``: comma-separated names of :data:`ARMS`, no repeats; run in the given order."""
    arms = tuple(a.strip() for a in text.split(",") if a.strip())
    bad = [a for a in arms if a not in ARMS]
    if bad or not arms:
        raise ExperimentError(f"--arms: unknown arm(s) {', '.join(bad) or repr(text)}; valid: {', '.join(ARMS)}")
    if len(set(arms)) != len(arms):
        raise ExperimentError(f"--arms: an arm is named twice in {text!r}")
    return arms


def uses_synthetic(arm: str) -> bool:
    return arm == "lifting+synthetic"


def scaled_preset(preset: str, max_iters: int | None) -> TrainConfig:
    """The preset with ``max_iters`` and its schedule scaled to it (see the module docstring)."""
    if preset not in PRESETS:
        raise ExperimentError(f"unknown preset {preset!r}; valid: {', '.join(PRESETS)}")
    base = PRESETS[preset]()
    n = max_iters if max_iters is not None else (CPU_SMOKE_MAX_ITERS if preset == "cpu_smoke" else base.max_iters)
    if n < 1:
        raise ExperimentError(f"--max-iters must be at least 1, got {n}")
    f = n / base.max_iters
    return dataclasses.replace(
        base,
        max_iters=n,
        warmup_iters=round(base.warmup_iters * f),
        lr_steps=tuple(max(1, round(s * f)) for s in base.lr_steps),
        lift_warmup_iters=min(n - 1, max(1, round(base.lift_warmup_iters * f))) if n > 1 else 0,
        checkpoint_every=min(base.checkpoint_every, n),
        log_every=min(base.log_every, n),
    )


def arm_config(base: TrainConfig, arm: str, seed: int) -> TrainConfig:
    """The trainer config of one arm and seed (``base`` from :func:`scaled_preset`)."""
    if arm not in ARMS:
        raise ExperimentError(f"unknown arm {arm!r}; valid: {', '.join(ARMS)}")
    values = {"seed": seed}
    if arm == "baseline":  # the lifting loss never takes over
        values["lift_warmup_iters"] = base.max_iters
    return override(base, values, f"arm {arm}")
