"""``image_2`` images and depth maps in the KITTI depth format (uint16 PNG, metres x 256, 0 = none)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from augkit.errors import KittiFormatError
from augkit.io import atomic_path

#: Largest depth a KITTI depth PNG can store.
MAX_DEPTH_M = 65535 / 256.0


def _imread(path: Path, flags: int, kind: str, hint: str = "") -> np.ndarray:
    """``cv2.imread`` with a KittiFormatError for a missing or undecodable file."""
    import cv2

    if not path.is_file():
        raise KittiFormatError(path, f"{kind} file not found")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise KittiFormatError(path, f"{kind} does not decode{hint}")
    return img


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as (H, W, 3) uint8 **RGB**. Raises KittiFormatError if it does not decode."""
    import cv2

    # OpenCV >= 4.10 decodes straight to RGB (no BGR copy to reverse); the same pixels
    # either way.
    rgb_flag = getattr(cv2, "IMREAD_COLOR_RGB", None)
    if rgb_flag is not None:
        return _imread(Path(path), rgb_flag, "image", " (not a valid PNG/JPEG?)")
    img = _imread(Path(path), cv2.IMREAD_COLOR, "image", " (not a valid PNG/JPEG?)")
    return np.ascontiguousarray(img[:, :, ::-1])


def write_image(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write (H, W, 3) uint8 RGB as PNG, atomically."""
    import cv2

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[:, :, ::-1])):
            raise OSError(f"could not write {path}")


def depth_to_png_u16(depth_m: np.ndarray) -> np.ndarray:
    """Metres (0 = none) -> uint16 ``round(depth * 256)``. Raises on NaN, negative or too far."""
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {d.shape}")
    if not np.isfinite(d).all():
        raise ValueError("depth contains NaN or infinity; use 0 for 'no depth'")
    if (d < 0).any() or (d > MAX_DEPTH_M).any():
        raise ValueError(f"depth must lie in [0, {MAX_DEPTH_M:.2f}] m, got [{d.min():.3f}, {d.max():.3f}]")
    return np.round(d * 256.0).astype(np.uint16)


def write_depth(path: str | os.PathLike, depth_m: np.ndarray) -> None:
    """Write a depth map (metres, 0 = none) as a KITTI uint16 PNG, atomically."""
    import cv2

    u16 = depth_to_png_u16(depth_m)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), u16):
            raise OSError(f"could not write {path}")


def read_depth(path: str | os.PathLike) -> np.ndarray:
    """Read a KITTI depth PNG -> (H, W) float32 metres, 0 where there is no depth."""
    import cv2

    path = Path(path)
    u16 = _imread(path, cv2.IMREAD_ANYDEPTH, "depth map")
    if u16.dtype != np.uint16 or u16.ndim != 2:
        raise KittiFormatError(path, f"depth map must be a single-channel uint16 PNG, got {u16.dtype} {u16.shape}")
    return u16.astype(np.float32) / np.float32(256.0)
