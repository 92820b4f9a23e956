r"""Reading SHAPES.jsonl (annotate-shapes' output) as extract-meshes needs it.

The format is ``docs/pipeline_formats.md`` ("SHAPES.jsonl"): one JSON object per line;
unknown keys are ignored. A line that cannot be used (not JSON, a field missing or of the
wrong type) is a :class:`RecordError` naming ``path:line``; the other lines are still read, so
one bad record never costs the rest of the library. A file that cannot be read at all is a
:class:`~augkit.errors.MeshLibraryError`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from augkit.errors import MeshLibraryError
from augkit.io import sha256_16 as file_sha256_16  # noqa: F401  (re-exported)


@dataclass(frozen=True, eq=False)
class ShapeRecord:
    """One line of SHAPES.jsonl: a labelled instance and its fitted latent.

    ``box`` (7,) float64 ``x, y, z, h, w, l, ry`` (rectified camera frame, m, rad);
    ``dims_lhw`` (3,) float64 metres; ``latent`` (d,) float64. ``raw`` is the parsed JSON
    object without ``seconds`` (what the record means, for resume keys).
    """

    source: str
    line: int
    frame: str
    label_index: int
    cls: str
    box: np.ndarray
    dims_lhw: np.ndarray
    latent: np.ndarray
    space_sha256: str
    quality_ok: bool
    raw: dict = field(repr=False)

    @property
    def where(self) -> str:
        """``path:line`` of the record."""
        return f"{self.source}:{self.line}"

    @property
    def stem(self) -> str:
        """``NNNNNN_K``: the frame and label index, the name of the record's mesh."""
        return f"{self.frame}_{self.label_index}"


@dataclass(frozen=True)
class RecordError:
    """A record that cannot be meshed, with the reason (one line for a person)."""

    where: str
    reason: str
    frame: str | None = None
    label_index: int | None = None

    def __str__(self) -> str:
        who = "" if self.frame is None else f" (frame {self.frame}" + (
            "" if self.label_index is None else f", label {self.label_index}") + ")"
        return f"{self.where}{who}: {self.reason}"


def _floats(v, n: int | None, name: str) -> np.ndarray:
    if not isinstance(v, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise ValueError(f"{name} must be a list of numbers, got {json.dumps(v)[:60]}")
    a = np.asarray(v, dtype=np.float64)
    if n is not None and a.shape != (n,):
        raise ValueError(f"{name} must have {n} values, got {len(v)}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} has a non-finite value: {v}")
    return a


def parse_record(obj, source: str, line: int) -> ShapeRecord:
    """One decoded JSON value -> :class:`ShapeRecord`; ValueError with the reason when unusable."""
    if not isinstance(obj, dict):
        raise ValueError(f"a record must be a JSON object, got {type(obj).__name__}")
    missing = [k for k in ("frame", "label_index", "class", "box", "dims_lhw", "latent", "space_sha256", "quality")
               if k not in obj]
    if missing:
        raise ValueError(f"missing {', '.join(missing)}")
    frame = obj["frame"]
    if not isinstance(frame, str) or not (len(frame) == 6 and frame.isdigit()):
        raise ValueError(f"frame must be a 6-digit string, got {json.dumps(frame)}")
    k = obj["label_index"]
    if not isinstance(k, int) or isinstance(k, bool) or k < 0:
        raise ValueError(f"label_index must be an integer >= 0, got {json.dumps(k)}")
    cls = obj["class"]
    if not isinstance(cls, str) or not cls:
        raise ValueError(f"class must be a non-empty string, got {json.dumps(cls)}")
    box = _floats(obj["box"], 7, "box")
    dims = _floats(obj["dims_lhw"], 3, "dims_lhw")
    if not (dims > 0).all():
        raise ValueError(f"dims_lhw must be positive, got {obj['dims_lhw']}")
    latent = _floats(obj["latent"], None, "latent")
    if latent.ndim != 1 or len(latent) == 0 or not math.isfinite(float(np.linalg.norm(latent))) or not np.linalg.norm(latent) > 0:
        raise ValueError(f"latent must be a non-empty, non-zero list of numbers, got {len(latent)} values")
    sha = obj["space_sha256"]
    if not isinstance(sha, str):
        raise ValueError(f"space_sha256 must be a string, got {json.dumps(sha)}")
    q = obj["quality"]
    if not isinstance(q, dict) or not isinstance(q.get("ok"), bool):
        raise ValueError(f"quality must be an object with a boolean 'ok', got {json.dumps(q)[:60]}")
    raw = {key: val for key, val in obj.items() if key != "seconds"}
    return ShapeRecord(source, line, frame, k, cls, box, dims, latent, sha, q["ok"], raw)


def read_shapes(path: str | os.PathLike) -> tuple[list[ShapeRecord], list[RecordError]]:
    """Read SHAPES.jsonl -> (usable records in file order, one :class:`RecordError` per unusable line).

    Blank lines are skipped. Two records of the same ``(frame, label_index)``: the later is an
    error (a library has one mesh per instance).

    Raises
    ------
    MeshLibraryError : the file is missing, unreadable or not UTF-8.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshLibraryError(f"{path}: no such SHAPES file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise MeshLibraryError(f"{path}: cannot read the SHAPES file ({e})") from e
    records, errors, seen = [], [], {}
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        where = f"{path}:{i}"
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as e:
            errors.append(RecordError(where, f"not JSON ({e.msg} at column {e.colno})"))
            continue
        try:
            rec = parse_record(obj, str(path), i)
        except ValueError as e:
            fr = obj.get("frame") if isinstance(obj, dict) and isinstance(obj.get("frame"), str) else None
            errors.append(RecordError(where, str(e), fr))
            continue
        key = (rec.frame, rec.label_index)
        if key in seen:
            errors.append(RecordError(where, f"a second record of this instance (the first is line {seen[key]})",
                                      rec.frame, rec.label_index))
            continue
        seen[key] = i
        records.append(rec)
    return records, errors
