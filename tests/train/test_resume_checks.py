"""Train config and resume refusals (issue 17).

Planted bugs these tests catch: ``make_optimizer`` / ``override`` taking any optimizer
name but "sgd" as AdamW (the old code: a typo "sdg" trained with AdamW silently); ``train
--resume`` comparing only the config, not the ``--data`` roots and ``--shapes`` files (the
old code resumed a checkpoint on other data without a word).
"""

import json
import shutil

import pytest
from click.testing import CliRunner

from augkit.train.config import TrainConfig, TrainConfigError, override
from tests.train.test_train import TINY


def _cli(*args):
    from cli.main import augkit

    return CliRunner().invoke(augkit, list(args), catch_exceptions=False)


@pytest.mark.parametrize("name", ["sdg", "adamw", "SGD", "rmsprop"])
def test_unknown_optimizer_is_refused(name, tmp_path):
    with pytest.raises(TrainConfigError, match=rf"optimizer must be sgd or adam .*got '{name}'"):
        override(TrainConfig(), {"optimizer": name})
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({**TINY, "optimizer": name}))
    r = _cli("train", "--data", "data/kitti", "--out", str(tmp_path / "run"), "--config", str(cfg))
    assert r.exit_code == 2 and f"optimizer must be sgd or adam (AdamW), got '{name}'" in r.output
    assert len(r.output.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


def test_known_optimizers_build_the_named_torch_optimizer():
    import torch

    from augkit.train.trainer import build_model, make_optimizer

    cfg = override(
        TrainConfig(),
        {
            k: v
            for k, v in TINY.items()
            if k in ("widths", "fpn_channels", "depth_widths", "fusion_channels", "lift_hidden")
        },
    )
    model = build_model(cfg)
    assert type(make_optimizer(model, override(cfg, {"optimizer": "sgd"}))) is torch.optim.SGD
    assert type(make_optimizer(model, override(cfg, {"optimizer": "adam"}))) is torch.optim.AdamW


def test_resume_with_other_data_or_shapes_is_refused(tmp_path, kitti_root):
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps({**TINY, "max_iters": 2, "checkpoint_every": 1}))
    other = tmp_path / "other"
    shutil.copytree(kitti_root, other, ignore=shutil.ignore_patterns("partial"))
    shapes = tmp_path / "S.jsonl"
    shapes.write_text(
        json.dumps({"frame": "000004", "label_index": 0, "latent": [1, 0, 0, 0, 0, 0], "space_sha256": "aaaa"}) + "\n"
    )
    run = tmp_path / "run"
    r = _cli(
        "train",
        "--data",
        str(kitti_root),
        "--out",
        str(run),
        "--config",
        str(cfg),
        "--max-iters",
        "1",
        "--shapes",
        str(shapes),
    )
    assert r.exit_code == 0, r.output
    before = (run / "checkpoint.pt").read_bytes()
    # another root (same frames, another folder): refused, naming both
    r = _cli(
        "train", "--data", str(other), "--out", str(run), "--config", str(cfg), "--resume", "--shapes", str(shapes)
    )
    assert r.exit_code == 2 and "checkpoint was trained on other inputs (--data was" in r.output, r.output
    assert str(other.resolve()) in r.output and len(r.output.strip().splitlines()) == 1
    # a second root added
    r = _cli(
        "train",
        "--data",
        str(kitti_root),
        "--data",
        str(other),
        "--out",
        str(run),
        "--config",
        str(cfg),
        "--resume",
        "--shapes",
        str(shapes),
    )
    assert r.exit_code == 2 and "--data was" in r.output
    # no --shapes, then the same --shapes file with other contents
    r = _cli("train", "--data", str(kitti_root), "--out", str(run), "--config", str(cfg), "--resume")
    assert r.exit_code == 2 and "--shapes was" in r.output and "now none" in r.output
    shapes.write_text(shapes.read_text().replace("[1, 0,", "[0, 1,"))
    r = _cli(
        "train", "--data", str(kitti_root), "--out", str(run), "--config", str(cfg), "--resume", "--shapes", str(shapes)
    )
    assert r.exit_code == 2 and "changed since" in r.output
    assert (run / "checkpoint.pt").read_bytes() == before  # nothing written by a refused resume
    # the same inputs resume
    shapes.write_text(shapes.read_text().replace("[0, 1,", "[1, 0,"))
    r = _cli(
        "train", "--data", str(kitti_root), "--out", str(run), "--config", str(cfg), "--resume", "--shapes", str(shapes)
    )
    assert r.exit_code == 0 and "trained 2 iterations" in r.output, r.output
