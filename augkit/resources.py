"""Where the bundled data lives: the ONE place that knows the paths.

Every module that needs a bundled file (KITTI sample frames, the shape space, the CC0 cars,
``assets_spec/``) asks here instead of walking ``Path(__file__).parents``. The hardening issue
makes these resolve inside an installed wheel too; callers do not change.

Resolution order: the environment variable ``AUGKIT_DATA`` (a folder laid out like the
repository's ``data/``), then the source checkout.
"""

from __future__ import annotations

import os
from pathlib import Path

_REPO = Path(__file__).resolve().parents[1]


def repo_root() -> Path:
    """The source checkout this package was imported from (may not exist for a wheel install)."""
    return _REPO


def data_dir() -> Path:
    """Folder of the bundled data (``data/`` of the checkout, or ``$AUGKIT_DATA``)."""
    env = os.environ.get("AUGKIT_DATA")
    return Path(env) if env else _REPO / "data"


def assets_spec_dir() -> Path:
    """Folder of the asset specifications (``assets_spec/``)."""
    return _REPO / "assets_spec"


def bundled_kitti_root() -> Path:
    """KITTI object root of the bundled sample frames (holds ``training/``)."""
    return data_dir() / "kitti"


def bundled_space_path() -> Path:
    """The bundled shape space file."""
    return data_dir() / "shape_space" / "default.npz"


def quaternius_dir() -> Path:
    """Folder of the bundled CC0 Quaternius cars (meshes + ``manifest.csv``)."""
    return data_dir() / "car_models" / "quaternius_cc0"
