"""Where the bundled data lives: the ONE place that knows the paths.

Every module that needs a bundled file (KITTI sample frames, the shape space, the CC0 cars,
``assets_spec/``) asks here instead of walking ``Path(__file__).parents``.

The bundled files sit under one **bundle root** laid out like the repository: ``data/``
(``kitti/``, ``shape_space/``, ``car_models/``) and ``assets_spec/``. The root is

1. the source checkout, when augkit is imported from one (``make setup``'s editable
   install, or ``PYTHONPATH``);
2. else the package data of an installed wheel, ``augkit/_bundled/`` (``setup.py`` copies
   ``data/`` and ``assets_spec/`` there when it builds the wheel), found with
   :mod:`importlib.resources`.

The environment variable ``AUGKIT_DATA`` (a folder laid out like ``data/``) overrides the
data folder, for a user who keeps the bundled data elsewhere; paths in the bundled manifests
that start with ``data/`` follow it (:func:`resolve_bundled`).

The ApolloScape CAD cars (licence unclear, never bundled) are looked for in
``$AUGKIT_APOLLOSCAPE``, else in ``<data>/car_models/apolloscape_license_unclear``
(:func:`apolloscape_dir`).
"""

from __future__ import annotations

import os
from importlib import resources as _ilr
from pathlib import Path

__all__ = [
    "bundle_root",
    "data_dir",
    "assets_spec_dir",
    "bundled_kitti_root",
    "bundled_space_path",
    "quaternius_dir",
    "apolloscape_dir",
    "resolve_bundled",
]

_CHECKOUT = Path(__file__).resolve().parents[1]


def _installed_root() -> Path:
    # A wheel installs into a plain folder of site-packages, so the Traversable is a Path.
    return Path(os.fspath(_ilr.files("augkit") / "_bundled"))


def bundle_root() -> Path:
    """Folder that holds ``data/`` and ``assets_spec/`` (the checkout, or the wheel's copy).

    Returns
    -------
    Path
        The source checkout when its ``data/`` exists, else ``<site-packages>/augkit/_bundled``
        (which exists for a wheel install). Relative paths in the bundled manifests
        (``data/car_models/...``) resolve against it.
    """
    if (_CHECKOUT / "data").is_dir() and (_CHECKOUT / "pyproject.toml").is_file():
        return _CHECKOUT
    return _installed_root()


def data_dir() -> Path:
    """Folder of the bundled data (``$AUGKIT_DATA``, else ``<bundle root>/data``)."""
    env = os.environ.get("AUGKIT_DATA")
    return Path(env) if env else bundle_root() / "data"


def assets_spec_dir() -> Path:
    """Folder of the asset specifications (``<bundle root>/assets_spec``)."""
    return bundle_root() / "assets_spec"


def bundled_kitti_root() -> Path:
    """KITTI object root of the bundled sample frames (holds ``training/``)."""
    return data_dir() / "kitti"


def bundled_space_path() -> Path:
    """The bundled shape space file."""
    return data_dir() / "shape_space" / "default.npz"


def quaternius_dir() -> Path:
    """Folder of the bundled CC0 Quaternius cars (meshes + ``manifest.csv``)."""
    return data_dir() / "car_models" / "quaternius_cc0"


def apolloscape_dir() -> Path:
    """Folder of the ApolloScape JSON cars, when a user has them (``$AUGKIT_APOLLOSCAPE``, else
    ``<data>/car_models/apolloscape_license_unclear``); it may not exist."""
    env = os.environ.get("AUGKIT_APOLLOSCAPE")
    return Path(env) if env else data_dir() / "car_models" / "apolloscape_license_unclear"


def resolve_bundled(path: str | os.PathLike) -> Path:
    """A path of a bundled manifest as a file: absolute paths as given; ``data/...`` under
    :func:`data_dir` (so ``AUGKIT_DATA`` moves them too); anything else under :func:`bundle_root`."""
    p = Path(path)
    if p.is_absolute():
        return p
    if p.parts[:1] == ("data",):
        return data_dir().joinpath(*p.parts[1:])
    return bundle_root() / p
