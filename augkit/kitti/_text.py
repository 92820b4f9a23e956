"""Reading the KITTI text files (labels, calib, splits) with one set of errors."""

from __future__ import annotations

import math
import os
from pathlib import Path

from augkit.errors import KittiFormatError


def read_ascii(path: str | os.PathLike, kind: str) -> str:
    """The text of an ASCII file; a missing or non-ASCII file is a KittiFormatError naming ``kind``."""
    path = Path(path)
    try:
        return path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise KittiFormatError(path, f"{kind} file not found") from None
    except UnicodeDecodeError as e:
        raise KittiFormatError(path, f"not an ASCII text file (byte {e.start})") from None


def parse_finite(tok: str, path, lineno: int, what: str) -> float:
    """``float(tok)``, or a KittiFormatError ``path:line: {what}: ...`` for a non-number or NaN/inf."""
    try:
        v = float(tok)
    except ValueError:
        raise KittiFormatError(path, f"{what}: expected a number, got {tok!r}", lineno) from None
    if not math.isfinite(v):
        raise KittiFormatError(path, f"{what}: value must be finite, got {tok!r}", lineno)
    return v
