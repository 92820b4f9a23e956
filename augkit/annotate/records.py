"""SHAPES.jsonl records (``docs/pipeline_formats.md``): building, reading, resuming.

One JSON object per line, keys sorted, floats as JSON numbers, one line per instance in
frame then label-line order. While a run is going, finished records are appended to
``<out>.partial`` one complete line per ``write`` (a kill leaves only whole lines there, a
trailing fragment is dropped on resume); when every frame is done the records are written
to ``<out>`` atomically, in order, and the journal is removed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from augkit.errors import AnnotateError
from augkit.io import sha256_16 as space_sha256  # noqa: F401  (re-exported: the record field's definition)

#: Keys every record carries (docs/pipeline_formats.md), plus ``mean_shape`` (extra, readers ignore it).
FIELDS = ("frame", "label_index", "class", "box", "dims_lhw", "latent", "space_sha256", "start_median",
          "objective", "terms", "n_points", "mask_source", "mask_iou", "points_to_surface_m", "quality", "seconds")


def record_line(rec: dict) -> str:
    """One record as its JSONL line (keys sorted, trailing newline)."""
    return json.dumps(rec, sort_keys=True, allow_nan=False) + "\n"


def read_records(path: str | os.PathLike, *, allow_partial_tail: bool = False, line_numbers: bool = False) -> list:
    """Records of a SHAPES.jsonl (or its journal); raise AnnotateError naming ``path:line`` on a bad line.

    ``allow_partial_tail``: a last line without its newline (a killed writer) is dropped.
    ``line_numbers``: return ``(line, record)`` pairs (1-based file lines), for callers that
    check more and must name the line.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise AnnotateError(f"{path}: not a SHAPES file (not UTF-8 text: {e.reason} at byte {e.start})") from None
    lines = text.split("\n")
    tail = lines.pop()  # "" when the file ends with a newline
    if tail and not allow_partial_tail:
        lines.append(tail)
    out = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as e:
            raise AnnotateError(f"{path}:{i}: not a JSON record ({e.msg})") from None
        if not isinstance(rec, dict):
            raise AnnotateError(f"{path}:{i}: not a SHAPES record (a JSON {type(rec).__name__}, not an object)")
        missing = [k for k in ("frame", "label_index", "latent", "space_sha256") if k not in rec]
        if missing:
            raise AnnotateError(f"{path}:{i}: not a SHAPES record (missing {', '.join(missing)})")
        k, z = rec["label_index"], rec["latent"]
        if not (isinstance(rec["frame"], str) and isinstance(rec["space_sha256"], str)
                and isinstance(k, int) and not isinstance(k, bool) and k >= 0 and isinstance(z, list)):
            raise AnnotateError(f"{path}:{i}: not a SHAPES record (frame and space_sha256 must be strings, "
                                "label_index an integer >= 0, latent a list)")
        out.append((i, rec) if line_numbers else rec)
    return out


def without_seconds(rec: dict) -> dict:
    """The record minus its only non-reproducible field."""
    return {k: v for k, v in rec.items() if k != "seconds"}
