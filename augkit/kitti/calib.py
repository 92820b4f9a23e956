"""KITTI object ``calib`` files: ``KEY: v1 v2 ...`` lines.

Required keys: ``P0 P1 P2 P3`` (3 x 4), ``R0_rect`` (3 x 3), ``Tr_velo_to_cam`` (3 x 4),
``Tr_imu_to_velo`` (3 x 4).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from augkit.errors import KittiFormatError
from augkit.geometry.camera import velo_to_rect
from augkit.io import atomic_write_text
from augkit.kitti._text import parse_finite, read_ascii

CALIB_KEYS = {
    "P0": (3, 4),
    "P1": (3, 4),
    "P2": (3, 4),
    "P3": (3, 4),
    "R0_rect": (3, 3),
    "Tr_velo_to_cam": (3, 4),
    "Tr_imu_to_velo": (3, 4),
}


@dataclass(frozen=True, eq=False)
class Calib:
    """Calibration of one frame. Matrices are float64; ``P2`` projects the rectified frame
    into ``image_2``; ``R0_rect @ Tr_velo_to_cam`` maps velodyne points into it."""

    P0: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    P3: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    Tr_imu_to_velo: np.ndarray
    source: str | None = None

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics of camera 2."""
        return self.P2[:, :3].copy()

    def velo_to_rect(self, points_velo: np.ndarray) -> np.ndarray:
        """(N, 3+) velodyne points -> (N, 3) rectified camera frame."""
        return velo_to_rect(np.asarray(points_velo)[:, :3], self.Tr_velo_to_cam, self.R0_rect)


def parse_calib(text: str, path: str | os.PathLike | None = None) -> Calib:
    """Parse calib text strictly: every required key once, the right number of finite values."""
    mats: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(text.split("\n"), 1):
        if not line.strip():
            continue
        if ":" not in line:
            raise KittiFormatError(path, f"expected 'KEY: values', got {line.strip()[:40]!r}", lineno)
        key, rest = line.split(":", 1)
        key = key.strip()
        if key not in CALIB_KEYS:
            continue  # other keys (e.g. from raw calibs) are allowed and ignored
        if key in mats:
            raise KittiFormatError(path, f"key {key!r} appears twice", lineno)
        shape = CALIB_KEYS[key]
        toks = rest.split()
        if len(toks) != shape[0] * shape[1]:
            raise KittiFormatError(path, f"{key}: expected {shape[0] * shape[1]} values, got {len(toks)}", lineno)
        vals = [parse_finite(t, path, lineno, key) for t in toks]
        mats[key] = np.array(vals, dtype=np.float64).reshape(shape)
    missing = [k for k in CALIB_KEYS if k not in mats]
    if missing:
        raise KittiFormatError(path, f"missing calib key(s) {', '.join(missing)}; expected {', '.join(CALIB_KEYS)}")
    K = mats["P2"][:, :3]
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1 and K[1, 0] == 0 and K[2, 0] == 0 and K[2, 1] == 0):
        raise KittiFormatError(path, f"P2 is not a rectified projection K [I | t] (got K = {K.tolist()})")
    return Calib(**mats, source=None if path is None else os.fspath(path))


def read_calib(path: str | os.PathLike) -> Calib:
    """Read a calib file; see :func:`parse_calib`."""
    path = Path(path)
    text = read_ascii(path, "calib")
    return parse_calib(text, path)


def format_calib(calib: Calib) -> str:
    """KITTI text (``%.12e``, a blank last line, as the KITTI files)."""
    lines = [f"{k}: " + " ".join(f"{v:.12e}" for v in getattr(calib, k).ravel()) for k in CALIB_KEYS]
    return "\n".join(lines) + "\n\n"


def write_calib(path: str | os.PathLike, calib: Calib) -> None:
    """Write ``calib`` atomically."""
    atomic_write_text(path, format_calib(calib))
