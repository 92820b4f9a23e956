"""Fast PNG encoding of the render outputs (image, depth, mask), with ISA-L's deflate.

A PNG is ``signature, IHDR, IDAT (zlib stream of filtered rows), IEND``. The rows are filtered
with PNG's "sub" filter (each byte minus the byte one pixel to its left, in numpy) and
deflated by ISA-L (``isal.isal_zlib``, level 1), faster than zlib's fastest level and than
OpenCV's encoder for a 1242 x 375 image, at the same size.
The files are ordinary 8-bit RGB, 8-bit grey or 16-bit grey PNGs (any decoder reads them,
tested against OpenCV and Pillow); the bytes depend only on the array (same seed, same
bytes, for any number of workers).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    crc = zlib.crc32(data, zlib.crc32(kind))
    return b"".join((struct.pack(">I", len(data)), kind, data, struct.pack(">I", crc & 0xFFFFFFFF)))


def _deflate(raw: bytes) -> bytes:
    try:
        from isal import isal_zlib
    except ImportError as e:
        from augkit.errors import MissingDependencyError

        raise MissingDependencyError(
            "augkit render needs isal (ISA-L deflate): pip install 'augkit[render]' or pip install isal"
        ) from e
    return isal_zlib.compress(raw, 1)


def encode_png(array: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 RGB image or an (H, W) uint8 / uint16 single-channel array.

    Raises
    ------
    ValueError : another shape or dtype.
    """
    a = np.asarray(array)
    if a.ndim == 3 and a.shape[2] == 3 and a.dtype == np.uint8:
        color_type, depth, bpp = 2, 8, 3
    elif a.ndim == 2 and a.dtype == np.uint8:
        color_type, depth, bpp = 0, 8, 1
    elif a.ndim == 2 and a.dtype == np.uint16:
        color_type, depth, bpp = 0, 16, 2
        a = a.astype(">u2")  # PNG stores 16-bit samples big-endian
    else:
        raise ValueError(f"encode_png takes (H, W, 3) uint8, (H, W) uint8 or (H, W) uint16, got {a.shape} {a.dtype}")
    H, W = a.shape[:2]
    if H == 0 or W == 0:
        raise ValueError(f"encode_png needs a non-empty array, got {a.shape}")
    raw = np.ascontiguousarray(a).view(np.uint8).reshape(H, W * bpp)
    rows = np.empty((H, W * bpp + 1), np.uint8)
    rows[:, 0] = 1  # filter type 1: sub
    rows[:, 1 : bpp + 1] = raw[:, :bpp]
    np.subtract(raw[:, bpp:], raw[:, :-bpp], out=rows[:, bpp + 1 :])  # uint8: modulo 256, as PNG wants
    ihdr = struct.pack(">IIBBBBB", W, H, depth, color_type, 0, 0, 0)
    return (
        _SIGNATURE
        + _chunk(b"IHDR", ihdr)
        + _chunk(b"IDAT", _deflate(memoryview(rows).cast("B")))
        + _chunk(b"IEND", b"")
    )
