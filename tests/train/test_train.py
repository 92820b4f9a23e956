"""augkit train / predict end to end on the bundled frames (tiny model, few iterations)."""

import json
import shutil

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from augkit.train.config import TrainConfig, TrainConfigError, load_config, override

TINY = {
    "widths": [8, 8, 16, 16],
    "fpn_channels": 16,
    "depth_widths": [4, 8, 8],
    "fusion_channels": 8,
    "lift_hidden": 32,
    "train_short_side": 64,
    "test_short_side": 64,
    "rois_per_image": 4,
    "max_iters": 4,
    "log_every": 1,
    "checkpoint_every": 2,
    "lift_warmup_iters": 2,
    "warmup_iters": 1,
}


@pytest.fixture()
def tiny_config(tmp_path):
    p = tmp_path / "tiny.json"
    p.write_text(json.dumps(TINY))
    return p


def _cli(*args):
    from cli.main import augkit

    return CliRunner().invoke(augkit, list(args), catch_exceptions=False)


def test_config_presets_and_overrides(tmp_path):
    paper = load_config(None, "paper_gpu")
    assert paper.optimizer == "sgd" and paper.batch_size == 8 and paper.lr == 1e-3
    assert paper.lr_steps == (120_000, 180_000) and paper.max_iters == 200_000 and paper.test_short_side == 600
    assert paper.nms_2d == 0.65 and paper.nms_bev == 0.05
    bad = tmp_path / "bad.json"
    bad.write_text('{"lr": 0.01, "learning_rate": 2}')
    with pytest.raises(TrainConfigError, match="unknown config key.*learning_rate.*valid: preset"):
        load_config(bad)
    with pytest.raises(TrainConfigError, match="widths must be a list"):
        override(TrainConfig(), {"widths": 3})
    with pytest.raises(TrainConfigError, match="max_iters must be an integer"):
        override(TrainConfig(), {"max_iters": 2.5})
    with pytest.raises(TrainConfigError, match="classes must name one class"):
        override(TrainConfig(), {"classes": ["Car", "Van"]})
    from augkit.train.trainer import config_from_dict

    assert config_from_dict(paper.to_dict()) == paper  # a checkpoint's config round-trips
    assert paper.model_signature() != TrainConfig().model_signature()


def test_train_resume_same_numbers_then_predict_and_evaluate(tmp_path, tiny_config, kitti_root):
    torch.set_num_threads(1)
    a, b = tmp_path / "a", tmp_path / "b"
    r = _cli("train", "--data", str(kitti_root), "--out", str(a), "--config", str(tiny_config))
    assert r.exit_code == 0, r.output
    assert "trained 4 iterations on 5 frames" in r.output
    # Interrupted after 2 iterations, then resumed: the same weights as the straight run.
    r = _cli("train", "--data", str(kitti_root), "--out", str(b), "--config", str(tiny_config), "--max-iters", "2")
    assert r.exit_code == 0, r.output
    r = _cli("train", "--data", str(kitti_root), "--out", str(b), "--config", str(tiny_config), "--resume")
    assert r.exit_code == 0, r.output
    sa = torch.load(a / "checkpoint.pt", weights_only=False)
    sb = torch.load(b / "checkpoint.pt", weights_only=False)
    assert sa["iter"] == sb["iter"] == 4
    for k in sa["model"]:
        assert torch.equal(sa["model"][k], sb["model"][k]), k
    ma = [json.loads(l) for l in (a / "metrics.jsonl").read_text().splitlines()]
    mb = [json.loads(l) for l in (b / "metrics.jsonl").read_text().splitlines()]
    assert [r["iter"] for r in ma] == [1, 2, 3, 4]
    assert [r["loss"] for r in ma] == [r["loss"] for r in mb]
    assert (a / "loss_curve.png").stat().st_size > 1000
    # Without --resume the run folder is not overwritten.
    r = _cli("train", "--data", str(kitti_root), "--out", str(a), "--config", str(tiny_config))
    assert r.exit_code == 2 and "pass --resume" in r.output
    # predict: one 16-column file per frame (possibly empty), read by the evaluator.
    pred = tmp_path / "pred"
    r = _cli("predict", "--checkpoint", str(a / "checkpoint.pt"), "--data", str(kitti_root), "--out", str(pred))
    assert r.exit_code == 0, r.output
    files = sorted(p.name for p in pred.iterdir())
    assert files == ["000000.txt", "000001.txt", "000002.txt", "000004.txt", "000008.txt"]
    for p in pred.iterdir():
        for line in p.read_text().splitlines():
            assert len(line.split()) == 16 and line.startswith("Car ")
    r = _cli("evaluate", "--gt", str(kitti_root / "training" / "label_2"), "--pred", str(pred))
    assert r.exit_code == 0, r.output
    # A frame with no detection gets an empty file (a threshold nothing passes).
    ck = torch.load(a / "checkpoint.pt", weights_only=False)
    ck["config"]["score_threshold"] = 1.0
    torch.save(ck, tmp_path / "strict.pt")
    r = _cli(
        "predict",
        "--checkpoint",
        str(tmp_path / "strict.pt"),
        "--data",
        str(kitti_root),
        "--out",
        str(tmp_path / "none"),
        "--frames",
        "4,8",
    )
    assert r.exit_code == 0 and "2 frames, 0 detections" in r.output
    assert [p.stat().st_size for p in sorted((tmp_path / "none").iterdir())] == [0, 0]
    # The LIDAR enters only under the named ablation, and says so.
    r = _cli(
        "predict",
        "--checkpoint",
        str(a / "checkpoint.pt"),
        "--data",
        str(kitti_root),
        "--out",
        str(tmp_path / "oracle"),
        "--frames",
        "000008",
        "--oracle-lidar-depth",
    )
    assert r.exit_code == 0 and "ORACLE LIDAR DEPTH ablation" in r.output, r.output


def test_bad_input_one_line_each(tmp_path, tiny_config, kitti_root):
    # A data root without label_2.
    nolab = tmp_path / "nolab" / "training"
    for sub in ("image_2", "calib"):
        shutil.copytree(kitti_root / "training" / sub, nolab / sub)
    r = _cli("train", "--data", str(tmp_path / "nolab"), "--out", str(tmp_path / "r0"), "--config", str(tiny_config))
    assert r.exit_code == 2 and "no label_2/ folder" in r.output and len(r.output.strip().splitlines()) == 1
    # A checkpoint from another config: resume with other widths.
    run = tmp_path / "r1"
    r = _cli("train", "--data", str(kitti_root), "--out", str(run), "--config", str(tiny_config), "--max-iters", "1")
    assert r.exit_code == 0, r.output
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**TINY, "fpn_channels": 24}))
    r = _cli("train", "--data", str(kitti_root), "--out", str(run), "--config", str(other), "--resume")
    assert r.exit_code == 2 and "checkpoint is from another model config (differs in fpn_channels" in r.output
    assert len(r.output.strip().splitlines()) == 1
    # Frames without a single car: nothing to train, said before any iteration.
    ped = tmp_path / "ped" / "training"
    for sub, ext in (("image_2", "png"), ("calib", "txt"), ("label_2", "txt")):
        (ped / sub).mkdir(parents=True)
        shutil.copy(kitti_root / "training" / sub / f"000000.{ext}", ped / sub)
    r = _cli("train", "--data", str(tmp_path / "ped"), "--out", str(tmp_path / "r2"), "--config", str(tiny_config))
    assert (
        r.exit_code == 2
        and "no Car label in the 1 frames" in r.output
        and not (tmp_path / "r2" / "checkpoint.pt").exists()
    )
    # predict needs neither labels nor LIDAR: the image and the calib only.
    r = _cli(
        "predict",
        "--checkpoint",
        str(run / "checkpoint.pt"),
        "--data",
        str(tmp_path / "nolab"),
        "--out",
        str(tmp_path / "p0"),
    )
    assert r.exit_code == 0 and "5 frames" in r.output, r.output
    # A file that is not a checkpoint.
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    r = _cli("predict", "--checkpoint", str(junk), "--data", str(kitti_root), "--out", str(tmp_path / "p"))
    assert r.exit_code == 2 and "not a readable checkpoint" in r.output
    # A frame whose image size disagrees with its calib.
    bad = tmp_path / "bad" / "training"
    for sub in ("image_2", "calib", "label_2"):
        shutil.copytree(kitti_root / "training" / sub, bad / sub)
    import cv2

    img = cv2.imread(str(bad / "image_2" / "000002.png"))
    cv2.imwrite(str(bad / "image_2" / "000002.png"), cv2.resize(img, (620, 188)))
    r = _cli(
        "predict",
        "--checkpoint",
        str(run / "checkpoint.pt"),
        "--data",
        str(tmp_path / "bad"),
        "--out",
        str(tmp_path / "p2"),
    )
    assert r.exit_code == 2 and "000002.png: image is 620x188 but calib" in r.output
    assert len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "p2").exists() or not any((tmp_path / "p2").iterdir())  # nothing half-written


def _depth2_root(tmp_path, kitti_root):
    """A KITTI-layout root with depth_2 (written by complete_depth) and no velodyne: the shape of
    `augkit build-dataset` output, built from the bundled frames."""
    from augkit.depth import complete_depth
    from augkit.kitti import list_frames, load_frame, write_depth

    out = tmp_path / "aug" / "training"
    for sub in ("image_2", "calib", "label_2"):
        shutil.copytree(kitti_root / "training" / sub, out / sub)
    (out / "depth_2").mkdir()
    for fid in list_frames(kitti_root):
        f = load_frame(kitti_root, fid)
        write_depth(
            out / "depth_2" / f"{fid}.png",
            complete_depth(f.calib.velo_to_rect(f.points_velo), f.calib.P2, f.image_size),
        )
    return tmp_path / "aug"


def test_original_plus_augmented_mix(tmp_path, tiny_config, kitti_root):
    from augkit.kitti import read_depth
    from augkit.train.data import list_frame_refs, load_sample

    aug = _depth2_root(tmp_path, kitti_root)
    cfg = load_config(tiny_config)
    refs = list_frame_refs([kitti_root, aug])
    assert len(refs) == 10 and refs[5].root == aug / "training"
    # The augmented root's supervision is its depth_2 (no velodyne there), resized.
    s = load_sample(
        refs[9], override(cfg, {"flip_prob": 0.0, "scale_jitter": [1.0, 1.0]}), np.random.default_rng(0), train=True
    )
    d2 = read_depth(aug / "training" / "depth_2" / "000008.png")
    import cv2

    ref = cv2.resize(d2, s.size, interpolation=cv2.INTER_NEAREST)
    np.testing.assert_array_equal(s.depth[: s.size[1], : s.size[0]], ref)
    r = _cli(
        "train",
        "--data",
        str(kitti_root),
        "--data",
        str(aug),
        "--out",
        str(tmp_path / "mix"),
        "--config",
        str(tiny_config),
    )
    assert r.exit_code == 0, r.output
    assert "on 10 frames" in r.output
    rec = [json.loads(l) for l in (tmp_path / "mix" / "metrics.jsonl").read_text().splitlines()]
    assert all(np.isfinite(r["loss"]) and r["depth_map"] > 0 for r in rec)


@pytest.mark.render
@pytest.mark.slow
def test_mix_with_build_dataset_output(tmp_path, tiny_config, kitti_root):
    """`augkit build-dataset` output (2 frames, 1 car each) + the originals, end to end."""
    from augkit.train.data import list_frame_refs, load_sample, read_render_shapes

    out = tmp_path / "bd"
    r = _cli(
        "build-dataset", "--kitti", str(kitti_root), "--out", str(out), "--frames", "000004,000008", "--num-cars", "1"
    )
    assert r.exit_code == 0, r.output
    assert (out / "training" / "depth_2" / "000008.png").is_file()
    lat = read_render_shapes(out)
    man = [json.loads(l) for l in (out / "manifest.jsonl").read_text().splitlines()]
    assert len(lat) == sum(len(m["cars"]) for m in man) > 0
    ref = [x for x in list_frame_refs([out]) if any((x.frame_id, k[1]) in lat for k in lat)][0]
    cfg = override(load_config(tiny_config), {"min_box_height": 0.0})
    s = load_sample(ref, cfg, None, train=True, shapes=lat)
    assert s.targets["has_shape"].any()  # the inserted car carries its mesh's latent
    r = _cli(
        "train",
        "--data",
        str(kitti_root),
        "--data",
        str(out),
        "--out",
        str(tmp_path / "mix"),
        "--config",
        str(tiny_config),
        "--shapes",
        str(out / "SHAPES.jsonl"),
    )
    assert r.exit_code == 0, r.output
    assert "on 7 frames" in r.output
    rec = [json.loads(l) for l in (tmp_path / "mix" / "metrics.jsonl").read_text().splitlines()]
    assert any("shape" in x for x in rec)
