"""Two dataset outputs compared file by file, wall-clock times aside (the same-bytes checks).

:func:`output_tree` reads every file of an output folder: its bytes, or for JSON / JSONL files
their parsed values with the keys that hold timings (:data:`TIMING_KEYS`) removed, so two runs
that wrote the same data at other speeds compare equal. :func:`tree_differences` names the
files that differ; a PNG's entry says how (pixels that differ, the largest difference, where).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["TIMING_KEYS", "output_tree", "tree_differences"]

#: Keys of the outputs' JSON records that hold wall-clock times.
TIMING_KEYS = frozenset({"seconds", "elapsed_s", "timings", "wall_s", "time_s"})


def _strip(o):
    if isinstance(o, dict):
        return {k: _strip(v) for k, v in o.items() if k not in TIMING_KEYS}
    if isinstance(o, list):
        return [_strip(v) for v in o]
    return o


def output_tree(root: str | os.PathLike) -> dict:
    """``{relative path: bytes, or parsed JSON / list of JSONL values without timing keys}`` for
    every file under ``root``."""
    root = Path(root)
    out = {}
    for p in sorted(root.rglob("*")):
        if not p.is_file():
            continue
        b = p.read_bytes()
        if p.suffix == ".jsonl":
            b = [_strip(json.loads(ln)) for ln in b.decode().splitlines() if ln.strip()]
        elif p.suffix == ".json":
            b = _strip(json.loads(b))
        out[str(p.relative_to(root))] = b
    return out


def tree_differences(a: dict, b: dict) -> list[str]:
    """The paths only one of two :func:`output_tree` results holds, then those whose content
    differs; a PNG's entry is followed by how its pixels differ."""
    import cv2
    import numpy as np

    out = sorted(set(a) ^ set(b))
    for k in sorted(k for k in set(a) & set(b) if a[k] != b[k]):
        if k.endswith(".png"):
            ia, ib = (cv2.imdecode(np.frombuffer(x, np.uint8), cv2.IMREAD_UNCHANGED) for x in (a[k], b[k]))
            if ia is not None and ib is not None and ia.shape == ib.shape:
                d = np.abs(ia.astype(np.int64) - ib.astype(np.int64))
                if d.ndim == 3:
                    d = d.max(2)
                ys, xs = np.nonzero(d)
                if len(ys):
                    where = f"rows {ys.min()}-{ys.max()}, cols {xs.min()}-{xs.max()}"
                    k = f"{k} ({len(ys)} px differ, max {d.max()}, {where})"
                else:
                    k = f"{k} (same pixels, other bytes)"
        out.append(k)
    return out
