"""augkit annotate-shapes end to end on the bundled KITTI frames: records, meshes, previews,
workers, resume, and bad input (one line, exit 2, nothing half-written)."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from augkit.annotate.records import FIELDS, space_sha256, without_seconds
from tests.conftest import KITTI_PARTIAL, KITTI_ROOT, REPO

FRAMES = "000001,000002"


class _Result:
    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def run(*args):
    """The command in this process (torch stays imported between tests; a subprocess would
    pay its start-up each time); exit status and stderr as a user sees them."""
    from click.testing import CliRunner

    from cli.main import augkit

    res = CliRunner().invoke(augkit, ["annotate-shapes", *args], catch_exceptions=False)
    return _Result(res.exit_code, res.stdout, res.stderr)


def run_subprocess(*args):
    return subprocess.run(
        [sys.executable, "-m", "cli.main", "annotate-shapes", *args], capture_output=True, text=True, cwd=REPO
    )


def records(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.fixture(scope="module")
def first(tmp_path_factory, space_path):
    d = tmp_path_factory.mktemp("ann")
    out = d / "S.jsonl"
    r = run(
        "--kitti",
        str(KITTI_ROOT),
        "--out",
        str(out),
        "--frames",
        FRAMES,
        "--shape-space",
        str(space_path),
        "--export-meshes",
        str(d / "meshes"),
        "--preview",
        str(d / "prev"),
    )
    assert r.returncode == 0, r.stderr
    return d, out, r


def test_records_follow_the_contract(first, space_path, space):
    d, out, r = first
    assert "2 instances from 2 frames" in r.stdout and "inst/s" in r.stderr  # progress bar with a rate
    lines = out.read_text().splitlines()
    recs = [json.loads(x) for x in lines]
    assert [(x["frame"], x["label_index"]) for x in recs] == [("000001", 1), ("000002", 1)]
    for line, rec in zip(lines, recs):
        assert set(FIELDS) <= set(rec)
        assert list(rec) == sorted(rec)  # keys sorted in the line
        assert json.dumps(rec, sort_keys=True) == line
        assert rec["space_sha256"] == space_sha256(space_path) and len(rec["space_sha256"]) == 16
        assert len(rec["latent"]) == space.latent_dim and abs(np.linalg.norm(rec["latent"]) - 1) < 1e-9
        assert rec["start_median"] in space.medians
        assert set(rec["terms"]) == {"lidar", "free_space", "mask", "prior"}
        w = rec["terms"]
        assert rec["objective"] <= rec["mean_shape"]["objective"] + 1e-9
        assert rec["n_points"] > 0 and 0 <= rec["points_to_surface_m"] < 0.5
        if rec["mask_source"] != "none":
            assert rec["mask_source"] in ("lidar", "lidar+image") and 0 < rec["mask_iou"] <= 1
        h, wd, l = rec["box"][3:6]
        assert rec["dims_lhw"] == [l, h, wd]
        assert set(rec["quality"]) == {"ok", "reason"} and (rec["quality"]["reason"] == "") == rec["quality"]["ok"]
        assert w["prior"] >= 0 and rec["seconds"] > 0
    # The far car of 000001 (58 m) has 9 points: fitted, but flagged.
    assert recs[0]["quality"]["ok"] is False and "too few points (9" in recs[0]["quality"]["reason"]
    assert recs[1]["mask_source"] == "lidar+image"


def test_meshes_in_the_object_frame_and_previews(first):
    import trimesh

    d, out, _ = first
    for rec in records(out):
        m = trimesh.load(d / "meshes" / f"{rec['frame']}_{rec['label_index']}.ply", force="mesh")
        l, h, w = rec["dims_lhw"]
        lo, hi = m.bounds
        # Bottom centre origin, x forward, y down, z left, scaled to the label's box: the mesh
        # lies in the box (+- a voxel) and spans most of each of its extents in the right axis.
        box_lo, box_hi = np.array([-l / 2, -h, -w / 2]), np.array([l / 2, 0.0, w / 2])
        assert (lo >= box_lo - 0.12).all() and (hi <= box_hi + 0.12).all()
        assert ((hi - lo) > 0.85 * (box_hi - box_lo)).all()
        assert np.allclose((lo + hi)[[0, 2]] / 2, 0, atol=0.15) and hi[1] > -0.25
        assert m.is_watertight
    from augkit.kitti import read_image

    for fid in FRAMES.split(","):
        img = read_image(d / "prev" / f"{fid}.png")
        assert img.shape[1] == 1242 and img.shape[0] > 375


def test_same_bytes_for_any_number_of_workers(first, tmp_path, space_path):
    _, out, _ = first
    out2 = tmp_path / "S2.jsonl"
    r = run(
        "--kitti",
        str(KITTI_ROOT),
        "--out",
        str(out2),
        "--frames",
        FRAMES,
        "--shape-space",
        str(space_path),
        "--workers",
        "2",
    )
    assert r.returncode == 0, r.stderr
    assert [without_seconds(x) for x in records(out2)] == [without_seconds(x) for x in records(out)]


def test_resume_keeps_finished_records_and_drops_a_partial_line(first, tmp_path, space_path):
    _, out, _ = first
    lines = out.read_text().splitlines(keepends=True)
    out2 = tmp_path / "S.jsonl"
    journal = tmp_path / "S.jsonl.partial"
    kept = json.loads(lines[0])
    kept["seconds"] = 123.0  # a marker: a refit would overwrite it
    journal.write_text(json.dumps(kept, sort_keys=True) + "\n" + lines[1][:40])  # killed mid-line
    shutil.copy(out.with_name(out.name + ".settings.json"), tmp_path / "S.jsonl.settings.json")
    r = run("--kitti", str(KITTI_ROOT), "--out", str(out2), "--frames", FRAMES, "--shape-space", str(space_path))
    assert r.returncode == 0, r.stderr
    got = records(out2)
    assert got[0]["seconds"] == 123.0
    assert [without_seconds(x) for x in got] == [without_seconds(x) for x in records(out)]
    assert not journal.exists()
    # A second rerun has nothing to do and rewrites the same bytes.
    before = out2.read_bytes()
    r = run("--kitti", str(KITTI_ROOT), "--out", str(out2), "--frames", FRAMES, "--shape-space", str(space_path))
    assert r.returncode == 0 and out2.read_bytes() == before


def test_resume_with_other_settings_is_refused_naming_them(first, tmp_path, space_path):
    """Planted bug this catches: a resume that compares only the shape space (the old code),
    so records made with another --seed, --refine, --masks, class list or objective weights
    were kept silently."""
    from augkit.annotate.pipeline import AnnotateConfig, annotate_frames, with_weights
    from augkit.errors import AnnotateError

    _, out, _ = first
    settings = json.loads(out.with_name(out.name + ".settings.json").read_text())
    assert settings["seed"] == 0 and settings["refine"] is False and settings["masks"] is None
    assert settings["classes"] == ["Car"] and settings["fit.w_mask"] == 1.0
    out2 = tmp_path / "S.jsonl"
    shutil.copy(out, out2)
    shutil.copy(out.with_name(out.name + ".settings.json"), tmp_path / "S.jsonl.settings.json")
    masks = tmp_path / "masks"
    masks.mkdir()
    base = ("--kitti", str(KITTI_ROOT), "--out", str(out2), "--frames", FRAMES, "--shape-space", str(space_path))
    for extra, needle in (
        (("--seed", "1"), "seed was 0, now 1"),
        (("--refine",), "refine was False, now True"),
        (("--classes", "Car,Van"), "classes was ['Car'], now ['Car', 'Van']"),
        (("--masks", str(masks)), "masks was None, now"),
    ):
        r = run(*base, *extra)
        _bad(r, "S.jsonl.settings.json", "other settings", needle, "use another --out")
        assert out2.read_bytes() == out.read_bytes() and not (tmp_path / "S.jsonl.partial").exists()
    cfg = with_weights(AnnotateConfig(), w_mask=2.0)
    with pytest.raises(AnnotateError, match=r"fit\.w_mask was 1\.0, now 2\.0"):
        annotate_frames(KITTI_ROOT, FRAMES.split(","), out2, space_path=space_path, cfg=cfg, progress=False)
    # records without their settings file cannot be told apart: refused too
    (tmp_path / "S.jsonl.settings.json").unlink()
    _bad(run(*base), "S.jsonl.settings.json: missing")
    assert out2.read_bytes() == out.read_bytes()


def _bad(r, *needles):
    assert r.returncode == 2, (r.stdout, r.stderr)
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("augkit: error: "), r.stderr
    for n in needles:
        assert n in err[0], err[0]


def test_bad_masks_fail_with_one_line(tmp_path, space_path):
    import cv2

    masks = tmp_path / "masks"
    masks.mkdir()
    cv2.imwrite(str(masks / "000004.png"), np.zeros((100, 100), np.uint8))
    out = tmp_path / "S.jsonl"
    r = run_subprocess(
        "--kitti",
        str(KITTI_ROOT),
        "--out",
        str(out),
        "--frames",
        "000004",
        "--masks",
        str(masks),
        "--shape-space",
        str(space_path),
    )
    _bad(r, "000004.png", "100 x 100")
    assert not out.exists() and not list(tmp_path.glob("*.partial"))
    m = np.zeros((375, 1242), np.uint8)
    m[200:210, 300:310] = 9  # 000004 has 7 label lines
    cv2.imwrite(str(masks / "000004.png"), m)
    r = run(
        "--kitti",
        str(KITTI_ROOT),
        "--out",
        str(out),
        "--frames",
        "000004",
        "--masks",
        str(masks),
        "--shape-space",
        str(space_path),
    )
    _bad(r, "000004.png", "mask value 9", "7 lines")
    assert not out.exists()


def test_space_of_another_latent_size_fails_with_one_line(first, tmp_path, space_path):
    from augkit.io import save_npz

    with np.load(space_path, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    d = a["latents"].shape[1] + 1
    a["latents"] = np.pad(a["latents"], ((0, 0), (0, 1)))
    a["median_latents"] = np.pad(a["median_latents"], ((0, 0), (0, 1)))
    bad = tmp_path / "bad.npz"
    save_npz(bad, a)
    out = tmp_path / "S.jsonl"
    r = run("--kitti", str(KITTI_ROOT), "--out", str(out), "--frames", "000002", "--shape-space", str(bad))
    _bad(r, "bad.npz")
    assert not out.exists()
    # Resuming records made with another space is refused too (their latents live elsewhere).
    _, good_out, _ = first
    shutil.copy(good_out, out)
    other = tmp_path / "other.npz"
    b = dict(np.load(space_path, allow_pickle=False))
    b["meta_json"] = np.array('{"note": "another space"}')
    save_npz(other, b)
    r = run("--kitti", str(KITTI_ROOT), "--out", str(out), "--frames", "000002", "--shape-space", str(other))
    _bad(r, "S.jsonl:1", "record made with shape space")
    assert d == a["latents"].shape[1]


def test_out_holding_a_non_object_line_fails_with_one_line(tmp_path, space_path):
    out = tmp_path / "S.jsonl"
    out.write_text("5\n")
    r = run("--kitti", str(KITTI_ROOT), "--out", str(out), "--frames", "000002", "--shape-space", str(space_path))
    _bad(r, "S.jsonl:1", "not a SHAPES record")
    assert out.read_text() == "5\n" and not list(tmp_path.glob("*.partial"))
    bad = '{"frame": "000002", "label_index": "x", "latent": 5, "space_sha256": "%s"}\n' % space_sha256(space_path)
    out.write_text(bad)
    r = run("--kitti", str(KITTI_ROOT), "--out", str(out), "--frames", "000002", "--shape-space", str(space_path))
    _bad(r, "S.jsonl:1", "label_index an integer")
    assert out.read_text() == bad and not list(tmp_path.glob("*.partial"))
    out.write_bytes(b"\xff\xfe\n")
    r = run("--kitti", str(KITTI_ROOT), "--out", str(out), "--frames", "000002", "--shape-space", str(space_path))
    _bad(r, "S.jsonl", "not UTF-8")


def test_frame_without_velodyne_is_fitted_from_the_mask_or_flagged(tmp_path, space_path):
    from augkit.kitti import load_frame, write_mask

    out = tmp_path / "S.jsonl"
    r = run("--kitti", str(KITTI_PARTIAL), "--out", str(out), "--frames", "000007", "--shape-space", str(space_path))
    assert r.returncode == 0, r.stderr
    recs = records(out)
    assert [x["label_index"] for x in recs] == [0, 1, 2]  # never dropped
    for x in recs:
        assert x["quality"]["ok"] is False and "no velodyne scan" in x["quality"]["reason"]
        assert "no LIDAR points and no mask" in x["quality"]["reason"]
        assert x["n_points"] == 0 and x["mask_source"] == "none" and x["mask_iou"] is None
        assert x["points_to_surface_m"] is None and x["start_median"] == "all"
    # With a given mask (here: the 2D box of the nearest car), the car is fitted from it alone.
    f = load_frame(KITTI_PARTIAL, "000007")
    m = np.zeros(f.image.shape[:2], np.int32)
    x1, y1, x2, y2 = np.rint(f.labels.bbox[0]).astype(int)
    m[y1:y2, x1:x2] = 1
    write_mask(tmp_path / "masks" / "000007.png", m)
    out2 = tmp_path / "S2.jsonl"
    r = run(
        "--kitti",
        str(KITTI_PARTIAL),
        "--out",
        str(out2),
        "--frames",
        "000007",
        "--masks",
        str(tmp_path / "masks"),
        "--shape-space",
        str(space_path),
    )
    assert r.returncode == 0, r.stderr
    x = records(out2)[0]
    assert x["mask_source"] == "given" and x["mask_iou"] > 0.3
    assert x["quality"]["reason"].startswith("no velodyne scan: fit from the mask alone")
