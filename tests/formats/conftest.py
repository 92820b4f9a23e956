"""Real stage outputs made from the bundled KITTI frames (data/kitti), once per session:
a SHAPES.jsonl (the bundled space's "all" median as every latent, records per
tests/texture/fixtures.py), the MESHLIB extract-meshes makes of frame 000002 from it, and
the render output of frame 000004 with that library."""

from pathlib import Path

import pytest

from tests.conftest import KITTI_ROOT
from tests.texture.fixtures import shape_records
from tests.texture.fixtures import write_shapes as write_test_shapes


@pytest.fixture(scope="session")
def stage_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("formats")


@pytest.fixture(scope="session")
def shapes_path(stage_dir) -> Path:
    # Written by the tests' own writer (json.dumps per line), not by augkit.formats.
    return write_test_shapes(stage_dir / "SHAPES.jsonl", shape_records(KITTI_ROOT, ["000002", "000004"]))


@pytest.fixture(scope="session")
def meshlib_dir(stage_dir, shapes_path) -> Path:
    from augkit.texture import extract_library

    one = stage_dir / "SHAPES_000002.jsonl"
    one.write_text("".join(l + "\n" for l in shapes_path.read_text().splitlines() if '"frame": "000002"' in l))
    extract_library(KITTI_ROOT, one, stage_dir / "MESHLIB", progress=False)
    return stage_dir / "MESHLIB"


@pytest.fixture(scope="session")
def render_dir(stage_dir, meshlib_dir) -> Path:
    from augkit.augment.dataset import render_dataset
    from augkit.augment.frame import AugmentConfig
    from augkit.errors import MissingDependencyError

    out = stage_dir / "OUT"
    try:
        render_dataset(
            KITTI_ROOT,
            meshlib_dir,
            out,
            cfg=AugmentConfig(num_cars=2, min_mesh_quality=0.0),
            seed=1,
            frames=["000004", "000008"],
            progress=False,
        )
    except MissingDependencyError as e:
        pytest.skip(f"no offscreen GL: {e}")
    return out
