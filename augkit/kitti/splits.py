"""``ImageSets`` split files: one frame id per line (``000123``)."""

from __future__ import annotations

import os
from pathlib import Path

from augkit.errors import KittiFormatError, OptionError
from augkit.io import atomic_write_text
from augkit.kitti._text import read_ascii
from augkit.kitti.dataset import list_frames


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


def parse_frame_ids(
    spec: str | None, root: str | os.PathLike | None = None, *, option: str = "--frames"
) -> list[str] | None:
    """A ``--frames`` value -> 6-digit frame ids: a split file (:func:`read_split`) or a
    comma-separated list (``4,000008``). None: every frame of ``root``
    (:func:`~augkit.kitti.list_frames`), or None when no root is given (the caller's default).

    Raises :class:`~augkit.errors.OptionError` (one line) for anything else; a malformed
    split file is a :class:`~augkit.errors.KittiFormatError` naming its line.
    """
    if spec is None:
        if root is None:
            return None

        return list_frames(root)
    p = Path(spec)
    if p.is_file():
        return read_split(p)
    ids = [s.strip() for s in str(spec).split(",") if s.strip()]
    if not ids or not all(s.isdigit() for s in ids):
        raise OptionError(f"{option}: expected comma-separated frame ids or a split file, got {spec!r}")
    return [f"{int(s):06d}" for s in ids]
