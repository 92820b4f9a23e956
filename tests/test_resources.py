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
        "      assets.QUATERNIUS_MANIFEST.is_file(), parametric.SPEC_PATH.is_file(), assets.REPO_ROOT == "
        "r.bundle_root())\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AUGKIT_DATA")}
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env={**env, "PYTHONPATH": str(site)}
    )
    assert r.returncode == 0, r.stderr
    mod, root, checks = r.stdout.splitlines()
    assert mod.startswith(str(site)) and root == str(site / "augkit" / "_bundled")
    assert checks == "10 True True True True"


def test_augkit_data_overrides_the_data_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("AUGKIT_DATA", str(tmp_path))
    assert resources.bundled_kitti_root() == tmp_path / "kitti"
    assert resources.bundled_space_path() == tmp_path / "shape_space" / "default.npz"


def test_augkit_data_moves_the_cc0_cars_and_their_manifest_paths(tmp_path, monkeypatch):
    # A user's data folder holding one CC0 car, moved and changed (scaled x2) so that only a
    # load from there gives its extents. Planted: resolve_bundled joining `data/...` to the
    # bundle root (AUGKIT_DATA ignored, as shape/assets.py's own paths did): the load reads the
    # bundled car and the extents check fails.
    import numpy as np
    import trimesh

    from augkit.shape import assets

    src = REPO / "data" / "car_models" / "quaternius_cc0"
    dst = tmp_path / "car_models" / "quaternius_cc0"
    dst.mkdir(parents=True)
    shutil.copy(src / "manifest.csv", dst / "manifest.csv")
    rec = assets.read_manifest(dst / "manifest.csv")[0]
    name = rec.path.split("/")[-1]
    m = trimesh.load(src / name, force="mesh", process=False)
    m.apply_scale(2.0)
    m.export(dst / name)
    monkeypatch.setenv("AUGKIT_DATA", str(tmp_path))
    assert resources.quaternius_dir() == dst
    assert resources.resolve_bundled(rec.path) == dst / name
    assert resources.resolve_bundled("assets_spec/x.json") == REPO / "assets_spec" / "x.json"
    assert resources.resolve_bundled(str(tmp_path / "a.obj")) == tmp_path / "a.obj"
    ext = np.ptp(np.asarray(assets.load_asset(rec).vertices), axis=0)
    monkeypatch.delenv("AUGKIT_DATA")
    ext0 = np.ptp(np.asarray(assets.load_asset(rec).vertices), axis=0)
    assert np.allclose(ext, 2 * ext0, rtol=1e-6), (ext, ext0)


def test_apolloscape_folder_is_configured_not_named(tmp_path, monkeypatch):
    monkeypatch.setenv("AUGKIT_APOLLOSCAPE", str(tmp_path / "apollo"))
    assert resources.apolloscape_dir() == tmp_path / "apollo"
    monkeypatch.delenv("AUGKIT_APOLLOSCAPE")
    monkeypatch.setenv("AUGKIT_DATA", str(tmp_path))
    assert resources.apolloscape_dir() == tmp_path / "car_models" / "apolloscape_license_unclear"
    # The product code does not name the development workspace (../shared) any more.
    for f in [*REPO.glob("augkit/**/*.py"), *REPO.glob("cli/*.py")]:
        assert '"shared"' not in f.read_text(), f
