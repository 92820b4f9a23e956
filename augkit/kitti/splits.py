"""``ImageSets`` split files: one frame id per line (``000123``)."""

from __future__ import annotations

import os
from pathlib import Path

from augkit.errors import KittiFormatError
from augkit.kitti._text import read_ascii
from augkit.io import atomic_write_text


def read_split(path: str | os.PathLike) -> list[str]:
    """Frame ids of a split file, in file order, as 6-digit strings. Duplicates are an error."""
    path = Path(path)
    text = read_ascii(path, "split")
    ids, seen = [], {}
    for lineno, line in enumerate(text.split("\n"), 1):
        tok = line.strip()
        if not tok:
            continue
        if not tok.isdigit() or len(tok) > 6:
            raise KittiFormatError(path, f"expected a frame id of up to 6 digits, got {tok!r}", lineno)
        fid = tok.zfill(6)
        if fid in seen:
            raise KittiFormatError(path, f"frame id {fid} repeats line {seen[fid]}", lineno)
        seen[fid] = lineno
        ids.append(fid)
    return ids


def write_split(path: str | os.PathLike, ids) -> None:
    """Write frame ids (ints or strings) one per line, zero-padded to 6 digits, atomically."""
    atomic_write_text(path, "".join(f"{int(i):06d}\n" for i in ids))
