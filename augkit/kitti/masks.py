"""Instance masks (``mask_2/NNNNNN.png``): the format annotate-shapes reads and render writes.

A mask is a single-channel PNG of the image's size. Pixel value ``k + 1`` marks the
*visible* pixels of the object on line ``k`` (0-based) of the frame's ``label_2`` file;
0 is "no labelled object". uint8 when every value fits (< 256), uint16 otherwise; readers
accept both.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from augkit.errors import KittiFormatError
from augkit.io import atomic_path


def read_mask(
    path: str | os.PathLike, image_size: tuple[int, int] | None = None, n_labels: int | None = None
) -> np.ndarray:
    """Read an instance mask -> (H, W) int32, 0 = background, k + 1 = label line k.

    Parameters
    ----------
    image_size : (width, height) the mask must have (the frame's image), or None.
    n_labels : number of lines in the frame's label file; a value above it is an error.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise KittiFormatError(path, "no such mask file")
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise KittiFormatError(path, "cannot decode the mask PNG")
    if m.ndim != 2 or m.dtype not in (np.uint8, np.uint16):
        raise KittiFormatError(path, f"mask must be single-channel uint8 or uint16, got shape {m.shape} {m.dtype}")
    if image_size is not None and (m.shape[1], m.shape[0]) != tuple(image_size):
        raise KittiFormatError(
            path, f"mask is {m.shape[1]} x {m.shape[0]}, its image is {image_size[0]} x {image_size[1]}"
        )
    m = m.astype(np.int32)
    if n_labels is not None and m.size and int(m.max()) > n_labels:
        bad = int(m.max())
        raise KittiFormatError(
            path, f"mask value {bad} names label line {bad - 1}, but the label file has {n_labels} lines"
        )
    return m


def write_mask(path: str | os.PathLike, mask: np.ndarray) -> None:
    """Write an (H, W) integer instance mask atomically (uint8 if it fits, else uint16)."""
    import cv2

    mask = np.asarray(mask)
    if mask.ndim != 2 or not np.issubdtype(mask.dtype, np.integer):
        raise ValueError(f"mask must be a 2-D integer array, got {mask.shape} {mask.dtype}")
    if mask.size and (mask.min() < 0 or mask.max() > 65535):
        raise ValueError(f"mask values must lie in [0, 65535], got [{mask.min()}, {mask.max()}]")
    out = mask.astype(np.uint8 if (mask.size == 0 or mask.max() < 256) else np.uint16)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), out):
            raise OSError(f"{path}: cannot write the mask PNG")
