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
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size % 16:
                raise KittiFormatError(
                    path, f"size {size} bytes is not a multiple of 16 (float32 x, y, z, r per point): truncated file?"
                )
            # Read straight into the (writable, native float32) array: no bytes object to copy.
            pts = np.empty((size // 16, 4), dtype=np.float32)
            n = f.readinto(pts.reshape(-1).view(np.uint8)) if size else 0
    except FileNotFoundError:
        raise KittiFormatError(path, "velodyne file not found") from None
    if n != size:
        raise KittiFormatError(path, f"read {n} of {size} bytes: the file changed while it was read?")
    if np.dtype("<f4") != np.float32:  # big-endian host: the file is little-endian
        pts = pts.view(np.dtype("<f4")).astype(np.float32)
    if not np.isfinite(pts).all():
        i = int(np.argmax(~np.isfinite(pts).all(1)))
        raise KittiFormatError(path, f"point {i} (of {len(pts)}) is not finite: {pts[i].tolist()}")
    return pts


def write_velodyne(path: str | os.PathLike, points: np.ndarray) -> None:
    """Write (N, 4) points as float32 records, atomically."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"points must be (N, 4) x y z r, got {p.shape}")
    atomic_write_bytes(path, np.ascontiguousarray(p, dtype="<f4").tobytes())
