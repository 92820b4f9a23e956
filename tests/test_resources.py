"""Bundled data is found from a checkout and from an installed wheel's layout (augkit/_bundled)."""

import os
import shutil
import subprocess
import sys

from augkit import resources
from tests.conftest import REPO


def test_checkout_paths():
    assert resources.bundle_root() == REPO
    assert (resources.bundled_kitti_root() / "training" / "calib" / "000008.txt").is_file()
    assert resources.bundled_space_path().is_file()
    assert (resources.quaternius_dir() / "manifest.csv").is_file()
    assert (resources.assets_spec_dir() / "parametric_cars.json").is_file()


def test_installed_layout_outside_the_checkout(tmp_path):
    # What setup.py's build_py puts into the wheel: the package, plus data/ and assets_spec/
    # under augkit/_bundled/ (linked here instead of copied, to stay fast).
    site = tmp_path / "site"
    shutil.copytree(REPO / "augkit", site / "augkit", ignore=shutil.ignore_patterns("__pycache__"))
    (site / "augkit" / "_bundled").mkdir()
    for name in ("data", "assets_spec"):
        os.symlink(REPO / name, site / "augkit" / "_bundled" / name)
    code = (
        "import augkit, augkit.resources as r\n"
        "from augkit.kitti import load_frame\n"
        "from augkit.shape import assets, parametric\n"
        "print(augkit.__file__)\n"
        "print(r.bundle_root())\n"
        "print(len(load_frame(r.bundled_kitti_root(), '000008').labels), r.bundled_space_path().is_file(),\n"
        "      assets.QUATERNIUS_MANIFEST.is_file(), parametric.SPEC_PATH.is_file(), assets.REPO_ROOT == r.bundle_root())\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AUGKIT_DATA")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                       env={**env, "PYTHONPATH": str(site)})
    assert r.returncode == 0, r.stderr
    mod, root, checks = r.stdout.splitlines()
    assert mod.startswith(str(site)) and root == str(site / "augkit" / "_bundled")
    assert checks == "10 True True True True"


def test_augkit_data_overrides_the_data_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("AUGKIT_DATA", str(tmp_path))
    assert resources.bundled_kitti_root() == tmp_path / "kitti"
    assert resources.bundled_space_path() == tmp_path / "shape_space" / "default.npz"
