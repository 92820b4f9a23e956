"""SHAPES.jsonl (annotate-shapes output; read by extract-meshes and the trainer): the record,
its reader and its writer. The contract is ``docs/pipeline_formats.md`` ("SHAPES.jsonl").

Every reader needs ``frame``, ``label_index``, ``latent`` and ``space_sha256``; extract-meshes
needs ``class``, ``box``, ``dims_lhw`` and ``quality`` too (``for_meshes=True``). A documented
field that is present is checked whoever reads; unknown keys are kept in ``raw`` and ignored.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

import numpy as np

from augkit.formats.jsonl import FormatError, is_index, json_line, read_jsonl, write_jsonl

#: The keys of the contract's table, every one in each record annotate-shapes writes (it also
#: writes ``mean_shape``, an extra key readers ignore).
FIELDS = (
    "frame",
    "label_index",
    "class",
    "box",
    "dims_lhw",
    "latent",
    "space_sha256",
    "start_median",
    "objective",
    "terms",
    "n_points",
    "mask_source",
    "mask_iou",
    "points_to_surface_m",
    "quality",
    "seconds",
)
#: What every reader needs.
REQUIRED = ("frame", "label_index", "latent", "space_sha256")
#: What extract-meshes needs besides (``for_meshes=True``).
FOR_MESHES = ("class", "box", "dims_lhw", "quality")
#: The only field that is not reproducible (wall time of the fit).
TIMING = "seconds"


class ShapesFormatError(FormatError):
    """A SHAPES.jsonl (or its ``.partial`` journal) line or file breaks the contract.
    ``frame``: the record's frame when the line names one (for a person's report)."""

    def __init__(self, path, reason: str, line: int | None = None, frame: str | None = None):
        super().__init__(path, reason, line)
        self.frame = frame


@dataclass(frozen=True, eq=False)
class ShapeRecord:
    """One line of SHAPES.jsonl: a labelled instance and its fitted latent.

    ``latent`` (d,) float64; ``box`` (7,) float64 ``x, y, z, h, w, l, ry`` (rectified camera
    frame, m, rad), ``dims_lhw`` (3,) float64 m, ``cls`` and ``quality_ok`` (``quality.ok``):
    None when the record does not carry them. ``raw`` is the whole parsed JSON object (unknown
    keys and ``seconds`` included: what a resume writes back).
    """

    source: str
    line: int
    frame: str
    label_index: int
    latent: np.ndarray
    space_sha256: str
    cls: str | None = None
    box: np.ndarray | None = None
    dims_lhw: np.ndarray | None = None
    quality_ok: bool | None = None
    raw: dict = field(default_factory=dict, repr=False)

    @property
    def where(self) -> str:
        """``path:line`` of the record."""
        return f"{self.source}:{self.line}"

    @property
    def stem(self) -> str:
        """``NNNNNN_K``: the frame and label index, the name of the record's mesh."""
        return f"{self.frame}_{self.label_index}"

    @property
    def key(self) -> tuple[str, int]:
        """``(frame, label_index)``: the instance."""
        return (self.frame, self.label_index)

    @property
    def reproducible(self) -> dict:
        """``raw`` without ``seconds``: what the record means (resume keys, byte comparisons)."""
        return without_seconds(self.raw)


def without_seconds(rec: dict) -> dict:
    """A record minus its only non-reproducible field."""
    return {k: v for k, v in rec.items() if k != TIMING}


def _floats(v, n: int | None, name: str) -> np.ndarray:
    if not isinstance(v, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise ValueError(f"{name} must be a list of numbers, got {json.dumps(v)[:60]}")
    a = np.asarray(v, dtype=np.float64)
    if n is not None and a.shape != (n,):
        raise ValueError(f"{name} must have {n} values, got {len(v)}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} has a non-finite value: {v}")
    return a


def _parse(obj, for_meshes: bool) -> dict:
    """The checked fields of one record; ValueError with the reason."""
    if not isinstance(obj, dict):
        raise ValueError(f"not a SHAPES record (a JSON {type(obj).__name__}, not an object)")
    need = (
        ("frame", "label_index", "class", "box", "dims_lhw", "latent", "space_sha256", "quality")
        if for_meshes
        else REQUIRED
    )
    missing = [k for k in need if k not in obj]
    if missing:
        raise ValueError(f"not a SHAPES record (missing {', '.join(missing)})")
    frame, k, z, sha = obj["frame"], obj["label_index"], obj["latent"], obj["space_sha256"]
    if not (isinstance(frame, str) and isinstance(sha, str) and is_index(k) and isinstance(z, list)):
        raise ValueError(
            "not a SHAPES record (frame and space_sha256 must be strings, label_index an integer >= 0, latent a list)"
        )
    if not (len(frame) == 6 and frame.isdigit()):
        raise ValueError(f"frame must be a 6-digit string, got {json.dumps(frame)}")
    out = {"frame": frame, "label_index": k, "space_sha256": sha}
    if "class" in obj:
        cls = obj["class"]
        if not isinstance(cls, str) or not cls:
            raise ValueError(f"class must be a non-empty string, got {json.dumps(cls)}")
        out["cls"] = cls
    if "box" in obj:
        out["box"] = _floats(obj["box"], 7, "box")
    if "dims_lhw" in obj:
        dims = _floats(obj["dims_lhw"], 3, "dims_lhw")
        if not (dims > 0).all():
            raise ValueError(f"dims_lhw must be positive, got {obj['dims_lhw']}")
        out["dims_lhw"] = dims
    latent = _floats(z, None, "latent")
    norm = float(np.linalg.norm(latent)) if len(latent) else 0.0
    if not len(latent) or not math.isfinite(norm) or not norm > 0:
        raise ValueError(f"latent must be a non-empty, non-zero list of numbers, got {len(latent)} values")
    out["latent"] = latent
    if "quality" in obj:
        q = obj["quality"]
        if not isinstance(q, dict) or not isinstance(q.get("ok"), bool):
            raise ValueError(f"quality must be an object with a boolean 'ok', got {json.dumps(q)[:60]}")
        out["quality_ok"] = q["ok"]
    return out


def parse_record(obj, source: str | os.PathLike, line: int, *, for_meshes: bool = False) -> ShapeRecord:
    """One decoded JSON value of line ``line`` -> :class:`ShapeRecord`; :class:`ShapesFormatError`
    naming ``source:line`` when it breaks the contract (``for_meshes``: extract-meshes' fields
    are required too)."""
    try:
        f = _parse(obj, for_meshes)
    except ValueError as e:
        fr = obj.get("frame") if isinstance(obj, dict) and isinstance(obj.get("frame"), str) else None
        raise ShapesFormatError(source, str(e), line, fr) from None
    return ShapeRecord(os.fspath(source), line, raw=obj, **f)


def read_shapes(
    path: str | os.PathLike, *, for_meshes: bool = False, allow_partial_tail: bool = False, errors: list | None = None
) -> list[ShapeRecord]:
    """The records of a SHAPES.jsonl (or its ``.partial`` journal), in file order.

    ``allow_partial_tail``: a last line without its newline (a killed writer) is dropped.
    ``errors``: when a list, each bad line is appended to it as a :class:`ShapesFormatError`
    and the others are still read; otherwise the first is raised. Blank lines are skipped.

    Raises
    ------
    ShapesFormatError : ``path:line: reason`` of a bad line; ``path: reason`` when the file is
        missing, unreadable or not UTF-8 (raised whatever ``errors`` is).
    """
    out, bad = [], None if errors is None else []
    for i, obj in read_jsonl(
        path, what="SHAPES file", error=ShapesFormatError, allow_partial_tail=allow_partial_tail, errors=bad
    ):
        try:
            out.append(parse_record(obj, path, i, for_meshes=for_meshes))
        except ShapesFormatError as e:
            if bad is None:
                raise
            bad.append(e)
    if bad is not None:
        errors += sorted(bad, key=lambda e: e.line)  # lines that are not JSON and bad records, in file order
    return out


def _raw(rec) -> dict:
    return rec.raw if isinstance(rec, ShapeRecord) else rec


def record_line(rec: ShapeRecord | dict) -> str:
    """One record as its JSONL line (keys sorted, no NaN, ASCII, trailing newline)."""
    return json_line(_raw(rec)) + "\n"


def write_shapes(path: str | os.PathLike, records) -> None:
    """Write SHAPES.jsonl atomically: one line per record (:class:`ShapeRecord` or dict), in
    the order given (the contract's order is frame, then label line)."""
    write_jsonl(path, (_raw(r) for r in records))
