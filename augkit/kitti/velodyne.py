"""KITTI ``velodyne`` scans: little-endian float32 records ``x y z reflectance``."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from augkit.errors import KittiFormatError
from augkit.io import atomic_write_bytes


def read_velodyne(path: str | os.PathLike) -> np.ndarray:
    """Read a scan.

    Returns
    -------
    (N, 4) float32 — ``x, y, z`` in the velodyne frame (metres) and reflectance.

    Raises
    ------
    KittiFormatError : missing file, size not a multiple of 16 bytes (a truncated file),
        or a non-finite value (named by its point index).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise KittiFormatError(path, "velodyne file not found") from None
    if len(data) % 16:
        raise KittiFormatError(
            path, f"size {len(data)} bytes is not a multiple of 16 (float32 x, y, z, r per point): truncated file?"
        )
    pts = np.frombuffer(data, dtype="<f4").reshape(-1, 4)
    bad = ~np.isfinite(pts).all(1)
    if bad.any():
        i = int(np.argmax(bad))
        raise KittiFormatError(path, f"point {i} (of {len(pts)}) is not finite: {pts[i].tolist()}")
    return pts.astype(np.float32)


def write_velodyne(path: str | os.PathLike, points: np.ndarray) -> None:
    """Write (N, 4) points as float32 records, atomically."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"points must be (N, 4) x y z r, got {p.shape}")
    atomic_write_bytes(path, np.ascontiguousarray(p, dtype="<f4").tobytes())
