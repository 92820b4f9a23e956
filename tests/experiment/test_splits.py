"""The bundled Chen et al. split and the experiment's checks of a split against a KITTI root.

References from outside the code: Chen et al.'s split has 3712 train and 3769 val frames and the
two together are KITTI's 7481 object ``training`` frames (KITTI's object benchmark page; the
ImageSets of OpenPCDet / mmdetection3d); the bundled frames are data/kitti/PROVENANCE.md's.

Planted bugs, each made a test here fail, then reverted: ``bundled_split_dir`` returning
``data_dir()`` (the KITTI sample folder's parent: train.txt not found), ``kitti_splits`` added to
setup.py's copytree ignore patterns (the wheel layout misses the lists), ``check_frames_present``
looking at the train ids only (the missing val frame passes), ``velodyne_note`` globbing ``*.png``
in velodyne/ (every frame reported without a scan), the overlap test of ``resolve_split`` removed.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

from augkit.experiment import ExperimentError
from augkit.experiment.splits import (
    bundled_split_dir,
    check_frames_present,
    resolve_split,
    velodyne_note,
)
from augkit.kitti import resolve_root
from tests.conftest import KITTI_PARTIAL, KITTI_ROOT, REPO


def test_bundled_chen_split_is_the_public_one():
    s = resolve_split("chen")
    assert (len(s.train), len(s.val)) == (3712, 3769)
    assert not set(s.train) & set(s.val)
    assert sorted(s.train + s.val) == [f"{i:06d}" for i in range(7481)]  # every KITTI training frame once
    assert s.train[:2] == ("000000", "000003") and s.val[:2] == ("000001", "000002")
    prov = (bundled_split_dir() / "PROVENANCE.md").read_text()
    assert "OpenPCDet" in prov and "Chen et al." in prov and "8cacccec11db6f59bf6934600c9a175dae254806" in prov


def test_split_lists_are_in_the_wheel_layout(tmp_path):
    # setup.py's build_py (what `pip wheel` runs) into a build folder, then the split resolved from
    # that folder alone, as an installed wheel finds it (augkit/_bundled/data/kitti_splits).
    src = tmp_path / "src"
    for name in ("augkit", "cli", "data", "assets_spec"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("setup.py", "pyproject.toml", "MANIFEST.in", "README.md"):
        shutil.copy(REPO / name, src / name)
    lib = tmp_path / "lib"
    r = subprocess.run(
        [sys.executable, "setup.py", "-q", "build_py", "--build-lib", str(lib)],
        check=False,
        cwd=src,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    for f in ("train.txt", "val.txt", "PROVENANCE.md"):
        assert (lib / "augkit" / "_bundled" / "data" / "kitti_splits" / f).read_bytes() == (
            REPO / "data" / "kitti_splits" / f
        ).read_bytes()
    code = (
        "from augkit.experiment.splits import resolve_split\n"
        "s = resolve_split('chen')\n"
        "print(len(s.train), len(s.val), s.train_file)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AUGKIT_DATA")}
    r = subprocess.run(
        [sys.executable, "-c", code],
        check=False,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={**env, "PYTHONPATH": str(lib)},
    )
    assert r.returncode == 0, r.stderr
    n_train, n_val, path = r.stdout.split()
    assert (n_train, n_val) == ("3712", "3769") and path.startswith(str(lib / "augkit" / "_bundled"))


def _write(path, ids):
    path.write_text("".join(f"{i}\n" for i in ids))
    return path


def test_split_files_and_their_errors(tmp_path):
    tr, va = _write(tmp_path / "tr.txt", ["000002", "4", "000008"]), _write(tmp_path / "va.txt", ["000000", "000001"])
    s = resolve_split(f"{tr},{va}")
    assert s.name == "files" and s.train == ("000002", "000004", "000008") and s.val == ("000000", "000001")
    assert s.digest()["n_train"] == 3
    with pytest.raises(ExperimentError, match=r"share 1 frame\(s\) \(000002\)"):
        resolve_split(f"{tr},{_write(tmp_path / 'va2.txt', ['000002', '000001'])}")
    with pytest.raises(ExperimentError, match="expected 'chen' or FILE_TRAIN,FILE_VAL"):
        resolve_split(str(tr))
    with pytest.raises(ExperimentError, match="split file not found"):
        resolve_split(f"{tr},{tmp_path / 'nope.txt'}")
    bad = tmp_path / "bad.txt"
    bad.write_text("000001\nx12\n")
    with pytest.raises(Exception, match=r"bad\.txt:2"):  # augkit.kitti.read_split names file and line
        resolve_split(f"{tr},{bad}")


def test_missing_frames_are_one_error_with_count_and_first_ids(tmp_path):
    root = resolve_root(KITTI_ROOT)
    ok = resolve_split(f"{_write(tmp_path / 'a.txt', ['000002', '000004'])},{_write(tmp_path / 'b.txt', ['000000'])}")
    check_frames_present(root, ok)  # all present: no error
    s = resolve_split(
        f"{_write(tmp_path / 't.txt', ['000002', '000003', '000005'])},"
        f"{_write(tmp_path / 'v.txt', ['000000', '000007'])}"
    )
    with pytest.raises(ExperimentError) as e:
        check_frames_present(root, s)
    msg = str(e.value)
    assert "3 of the split's 5 frames are missing (2 train, 1 val" in msg
    assert "first: 000003, 000005, 000007" in msg and "\n" not in msg


def test_velodyne_note_names_the_frames_and_the_stages():
    assert velodyne_note(resolve_root(KITTI_ROOT), ["000002", "000004", "000008"]) is None
    note = velodyne_note(resolve_root(KITTI_PARTIAL), ["000007"])  # the bundled frame without a scan
    assert note.startswith("1 of 1 train frames have no velodyne scan (000007)")
    for stage in ("annotate-shapes", "extract-meshes", "render", "train"):
        assert stage in note
