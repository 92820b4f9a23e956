"""The arms as trainer configs: the loss each one actually trains with, and the scaled schedules.

The reference for "which loss" is the trainer's own objective, run on a real batch of a bundled
frame: at the last iteration of a run, the baseline's terms are the separate per-component ones
(quaternion, centroid, depth, extents) and the lifting arms' is the lifting loss (ROI-10D 3.2:
separate terms for a warm-up, then the lifting loss). The schedule reference is the paper's
recipe in paper_gpu: the lifting switch at 20k of 200k iterations, lr steps at 120k and 180k.

Planted bugs, each made a test here fail, then reverted: the baseline keeping the preset's
``lift_warmup_iters`` (it then switches to the lifting loss like the lifting arm), the lifting
switch not scaled with ``--max-iters`` (cpu_smoke's 100 > 40: the lifting arm never lifts), the
seed not passed into the arm's config.
"""

from __future__ import annotations

import numpy as np
import pytest

from augkit.experiment import ExperimentError
from augkit.experiment.arms import (
    ARMS,
    CPU_SMOKE_MAX_ITERS,
    arm_config,
    parse_arms,
    scaled_preset,
)
from augkit.train.config import paper_gpu
from tests.conftest import KITTI_ROOT


def test_paper_gpu_unscaled_is_the_paper_recipe_and_scales_in_proportion():
    assert scaled_preset("paper_gpu", None) == paper_gpu()
    c = scaled_preset("paper_gpu", 2000)
    assert (c.max_iters, c.lift_warmup_iters, c.lr_steps, c.warmup_iters) == (2000, 200, (1200, 1800), 10)
    smoke = scaled_preset("cpu_smoke", None)
    assert smoke.max_iters == CPU_SMOKE_MAX_ITERS and 1 <= smoke.lift_warmup_iters < smoke.max_iters
    assert smoke.checkpoint_every <= smoke.max_iters and smoke.log_every <= smoke.max_iters
    with pytest.raises(ExperimentError, match="unknown preset"):
        scaled_preset("big", None)


def test_arm_names_are_checked():
    assert parse_arms("lifting+synthetic, baseline") == ("lifting+synthetic", "baseline")
    for bad in ("lifting,liftin", "", "baseline,baseline"):
        with pytest.raises(ExperimentError, match="--arms"):
            parse_arms(bad)


def _terms_at_last_iteration(cfg):
    import torch

    from augkit.train.data import collate, list_frame_refs, load_sample
    from augkit.train.losses import compute_losses
    from augkit.train.trainer import build_model

    torch.set_num_threads(1)
    ref = next(r for r in list_frame_refs([KITTI_ROOT]) if r.frame_id == "000008")
    sample = load_sample(ref, cfg, np.random.default_rng(0), train=True)
    model = build_model(cfg)
    _, terms = compute_losses(model, [sample], collate([sample]), cfg.max_iters - 1, np.random.default_rng(1))
    return terms


@pytest.mark.parametrize("max_iters", [None, 7])
def test_each_arm_trains_with_its_loss_to_the_end(max_iters):
    base = scaled_preset("cpu_smoke", max_iters)
    per_term = {"quat", "centroid", "depth", "extents"}
    for arm in ARMS:
        cfg = arm_config(base, arm, seed=3)
        assert cfg.seed == 3 and cfg.max_iters == base.max_iters
        terms = _terms_at_last_iteration(cfg)
        if arm == "baseline":
            assert per_term <= set(terms) and "lift" not in terms, terms
        else:
            assert "lift" in terms and not per_term & set(terms), terms
            # the switch happens inside the run: the first iterations are the per-term warm-up
            assert 0 < cfg.lift_warmup_iters < cfg.max_iters
    # the arms differ in the loss switch only (the data differ by the augmented root, not the config)
    a, b = arm_config(base, "lifting", 3).to_dict(), arm_config(base, "baseline", 3).to_dict()
    assert {k for k in a if a[k] != b[k]} == {"lift_warmup_iters"}
    assert arm_config(base, "lifting", 3) == arm_config(base, "lifting+synthetic", 3)
