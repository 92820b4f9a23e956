"""``--road-masks``: a car's footprint must project onto the road mask of its frame.

Planted bugs each test was run against and failed on, then reverted: the on-road share
compared the wrong way (``on > min_on_road`` rejects): test_off_road_footprints_are_rejected;
the mask's rows and columns swapped in ``_on_road``: test_off_road_footprints_are_rejected;
a missing mask read as all road: test_cli_missing_or_bad_mask_is_one_line; the masks' sizes checked per frame
when a frame is reached, not all before the run (frames 000000-000004 written before 000008's 100 x 100
mask failed): the same test; build-dataset checking the masks only in its render stage (the old
code: annotate-shapes and extract-meshes ran first): test_build_dataset_checks_the_masks_before_annotating.
"""

import subprocess
import sys

import numpy as np
from PIL import Image

from tests.conftest import KITTI_ROOT, REPO
from tests.placement.conftest import empty_scene_checks


def test_off_road_footprints_are_rejected(frames):
    from augkit.geometry import project
    from augkit.placement import GroundPlane, MeshChoice, PlacementConfig, check_placement, sample_placement
    from augkit.placement.support import footprint_points

    f = frames["000004"]
    W, H = f.image_size
    road = np.zeros((H, W), bool)
    road[:, : W // 2] = True  # the left half of the image is "road"
    ground = GroundPlane((0.0, -1.0, 0.0), 1.65, "height")
    cfg = PlacementConfig()
    mesh = MeshChoice(0, "m.glb", np.array([4.2, 1.5, 1.7]), 1.6)
    rng = np.random.default_rng(0)
    kw = empty_scene_checks(f, cfg)
    passed, off = [], 0
    for _ in range(300):
        p = sample_placement(mesh, ground, f.calib.P2, f.image_size, cfg, rng=rng)
        if check_placement(p, **kw):
            continue  # rejected without the mask already
        why = check_placement(p, road_mask=road, **kw)
        if why:
            assert why.startswith("off the road mask"), why
            off += 1
        else:
            passed.append(p)
    assert off >= 20 and len(passed) >= 20
    for p in passed:  # every footprint that passes projects (90 % of its points at least) left of the middle
        xz = footprint_points(p.box, (5, 3))
        uv, _ = project(np.stack([xz[:, 0], np.full(15, p.box[1]), xz[:, 1]], 1), f.calib.P2)
        inside = (uv[:, 0] >= -0.5) & (uv[:, 0] < W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < H - 0.5)
        assert (uv[inside, 0] < W // 2 - 0.5).mean() >= 0.9


def _cli(args):
    return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=REPO, capture_output=True, text=True)


def test_cli_missing_or_bad_mask_is_one_line(tmp_path):
    from augkit.lab.toy_meshlib import make_test_library

    lib = make_test_library(tmp_path / "lib", 2)
    masks = tmp_path / "masks"
    masks.mkdir()
    for fid in ("000000", "000001", "000002", "000004"):  # 000008 has none
        Image.open(KITTI_ROOT / "training" / "image_2" / f"{fid}.png").convert("L").point(lambda v: 0).save(
            masks / f"{fid}.png"
        )
    out = tmp_path / "out"
    r = _cli(
        ["render", "--kitti", str(KITTI_ROOT), "--meshes", str(lib), "--out", str(out), "--road-masks", str(masks)]
    )
    assert r.returncode == 2, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("augkit: error:") and "000008.png" in last and "--road-masks has no mask" in last, r.stderr
    assert not (out / ".render").exists() or not list((out / ".render").glob("*.json"))  # nothing half-written
    # with all five (all zero: no road anywhere) every footprint is rejected for the mask
    Image.new("L", (1242, 375)).save(masks / "000008.png")
    r = _cli(
        [
            "render",
            "--kitti",
            str(KITTI_ROOT),
            "--meshes",
            str(lib),
            "--out",
            str(out),
            "--road-masks",
            str(masks),
            "--frames",
            "000004,000008",
            "--heading-prior",
            "none",
        ]
    )
    assert r.returncode == 0, r.stderr
    import json

    for line in (out / "manifest.jsonl").read_text().splitlines():
        rec = json.loads(line)
        assert rec["cars"] == [] and rec["placement"]["road_mask_px"] == 0
        assert any(j["reason"].startswith("off the road mask") for j in rec["rejected"])
    # A wrong-sized mask of the last frame fails the run before the first frame is rendered
    # (the old code found it when it reached 000008, after writing 000000-000004).
    bad = tmp_path / "bad"
    bad.mkdir()
    for fid in ("000000", "000001", "000002", "000004"):
        (bad / f"{fid}.png").write_bytes((masks / f"{fid}.png").read_bytes())
    Image.new("L", (100, 100)).save(bad / "000008.png")
    o2 = tmp_path / "o2"
    r = _cli(["render", "--kitti", str(KITTI_ROOT), "--meshes", str(lib), "--out", str(o2), "--road-masks", str(bad)])
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 2 and "000008.png" in last and "100 x 100, the image is 1242 x 375" in last, r.stderr
    assert not o2.exists() or not [p for p in o2.rglob("*") if p.is_file()], sorted(o2.rglob("*"))
    # a mask file that is not a PNG: named, before anything is written
    (bad / "000008.png").write_bytes(b"not a png")
    r = _cli(["render", "--kitti", str(KITTI_ROOT), "--meshes", str(lib), "--out", str(o2), "--road-masks", str(bad)])
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 2 and "000008.png" in last and "does not decode" in last, r.stderr
    assert not o2.exists() or not [p for p in o2.rglob("*") if p.is_file()]


def test_build_dataset_checks_the_masks_before_annotating(tmp_path):
    """build-dataset checks --road-masks before annotate-shapes and extract-meshes (minutes on
    a real dataset); the old code ran both and failed only at the render stage, even for a
    folder that does not exist."""
    import pytest

    from augkit.augment import AugmentConfig
    from augkit.build import build_dataset
    from augkit.errors import KittiFormatError, RenderError

    masks = tmp_path / "masks"
    masks.mkdir()
    Image.new("L", (100, 100)).save(masks / "000004.png")
    kw = dict(frames=["000004"], progress=False, echo=lambda m: None)
    out = tmp_path / "out"
    with pytest.raises(KittiFormatError, match=r"000004\.png.*100 x 100, the image is 1242 x 375"):
        build_dataset(KITTI_ROOT, out, cfg=AugmentConfig(road_masks=str(masks)), **kw)
    with pytest.raises(RenderError, match="not a directory"):
        build_dataset(KITTI_ROOT, out, cfg=AugmentConfig(road_masks=str(tmp_path / "none")), **kw)
    assert not out.exists() or not [p for p in out.rglob("*") if p.is_file()]  # no SHAPES.jsonl, no MESHLIB


def test_build_dataset_checks_its_inputs_once(tmp_path, monkeypatch):
    """build-dataset checks the root, OUT, the frames and every road mask once, before its first
    stage, and renders with them checked (render's own checks are not run a second time: a road
    mask folder is read once). A frame without its files stops it before annotate-shapes.
    Planted: build_dataset not passing ``checked`` (render_dataset checks again): 2 reads of the masks."""
    import pytest

    import augkit.augment.frame as frame_mod
    from augkit.augment import AugmentConfig
    from augkit.build import build_dataset
    from augkit.errors import KittiFormatError

    kw = dict(progress=False, echo=lambda m: None)
    out = tmp_path / "out"
    with pytest.raises(KittiFormatError, match="frame 999999 has no image / calib / label file"):
        build_dataset(KITTI_ROOT, out, frames=["000004", "999999"], **kw)
    assert not out.exists() or not [p for p in out.rglob("*") if p.is_file()]  # nothing annotated

    masks = tmp_path / "masks"
    masks.mkdir()
    size = Image.open(KITTI_ROOT / "training" / "image_2" / "000008.png").size
    Image.new("L", size, 255).save(masks / "000008.png")  # all road
    calls = []
    real = frame_mod.check_road_masks
    monkeypatch.setattr(frame_mod, "check_road_masks", lambda *a, **k: calls.append(a) or real(*a, **k))
    s = build_dataset(KITTI_ROOT, out, cfg=AugmentConfig(road_masks=str(masks)), frames=["000008"], **kw)
    assert s.complete and s.n_frames == 1
    assert len(calls) == 1, calls
