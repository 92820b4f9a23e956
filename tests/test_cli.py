import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from augkit.kitti import read_image
from tests.conftest import KITTI_ROOT, REPO

AUGKIT = [sys.executable, "-m", "cli.main"]


def run(*args, **kw):
    return subprocess.run([*AUGKIT, *args], capture_output=True, text=True, cwd=REPO, **kw)


def test_help_is_fast():
    run("--help")  # warm the file cache
    t = time.perf_counter()
    r = run("--help")
    dt = time.perf_counter() - t
    assert r.returncode == 0 and "inspect" in r.stdout
    assert dt < 1.0, f"augkit --help took {dt:.2f} s"


def test_help_imports_nothing_heavy():
    code = "import sys, cli.main; bad = [m for m in ('numpy', 'torch', 'cv2', 'OpenGL', 'trimesh') if m in sys.modules]; print(bad)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.stdout.strip() == "[]", r.stdout + r.stderr


def test_inspect_picture(tmp_path):
    out = tmp_path / "i.png"
    r = run("inspect", str(KITTI_ROOT), "--frame", "000008", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "10 objects, 17238 points" in r.stdout
    pic = read_image(out)
    assert pic.shape[1] == 1242 and pic.shape[0] > 375 + 300
    top = pic[:375]
    src = read_image(KITTI_ROOT / "training" / "image_2" / "000008.png")
    changed = (np.abs(top.astype(int) - src.astype(int)).sum(2) > 30).mean()
    assert 0.02 < changed < 0.6  # boxes and points drawn, image still visible
    # the car boxes are drawn in the car colour (BGR 0,200,255 -> RGB 255,200,0)
    car = (np.abs(top.astype(int) - [255, 200, 0]).sum(2) < 40).sum()
    assert car > 2000


@pytest.mark.parametrize(
    "mutate, msg",
    [
        (lambda r: (r / "training/velodyne/000008.bin").write_bytes(b"\0" * 17), "is not a multiple of 16"),
        (lambda r: (r / "training/calib/000008.txt").write_text("P0: 1 2 3\n"), "P0: expected 12 values, got 3"),
        (lambda r: (r / "training/label_2/000008.txt").write_text("Car 0 0\n"), "label_2/000008.txt:1: expected 15 columns, got 3"),
        (lambda r: (r / "training/image_2/000008.png").write_bytes(b"nope"), "image does not decode"),
    ],
)
def test_inspect_bad_input_one_line(tmp_path, mutate, msg):
    import shutil

    root = tmp_path / "kitti"
    for sub, ext in (("image_2", "png"), ("calib", "txt"), ("label_2", "txt"), ("velodyne", "bin")):
        (root / "training" / sub).mkdir(parents=True)
        shutil.copy(KITTI_ROOT / "training" / sub / f"000008.{ext}", root / "training" / sub / f"000008.{ext}")
    mutate(root)
    out = tmp_path / "o.png"
    r = run("inspect", str(root), "--frame", "000008", "--out", str(out))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("augkit: error: ") and msg in lines[0], r.stderr
    assert not out.exists() and not list(tmp_path.glob(".o.*"))
