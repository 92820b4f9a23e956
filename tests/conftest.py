import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
KITTI_ROOT = REPO / "data" / "kitti"
KITTI_PARTIAL = REPO / "data" / "kitti" / "partial"
SHARED = REPO.parent / "shared"
# The ApolloScape CAD cars (licence unclear, never in the repository) of the development
# workspace; the tests that need them skip when they are absent.
os.environ.setdefault("AUGKIT_APOLLOSCAPE", str(SHARED / "data" / "car_models" / "apolloscape_license_unclear"))
FRAMES = ("000000", "000001", "000002", "000004", "000008")


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    return KITTI_ROOT


@pytest.fixture(scope="session")
def frames():
    from augkit.kitti import load_frame

    return {f: load_frame(KITTI_ROOT, f) for f in FRAMES}


# Hypothesis draws fixed examples (derandomize): a test run gives the same verdict on every
# machine and every rerun. (A draw once found two nearly identical boxes where shapely's IoU
# sits 1.1e-9 from the clipper's exact 1.0; a run with pytest-xdist drew it again, so
# tests/geometry/test_iou.py now allows the 1e-6 that the clipper's on-edge tolerance permits,
# and keeps that pair as an @example.)
from hypothesis import settings as _hyp_settings  # noqa: E402 (after the comment that explains it)

_hyp_settings.register_profile("augkit", derandomize=True, database=None)  # same examples every run, none replayed
_hyp_settings.load_profile("augkit")
