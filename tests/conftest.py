from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
KITTI_ROOT = REPO / "data" / "kitti"
KITTI_PARTIAL = REPO / "data" / "kitti" / "partial"
SHARED = REPO.parent / "shared"
FRAMES = ("000000", "000001", "000002", "000004", "000008")


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    return KITTI_ROOT


@pytest.fixture(scope="session")
def frames():
    from augkit.kitti import load_frame

    return {f: load_frame(KITTI_ROOT, f) for f in FRAMES}
