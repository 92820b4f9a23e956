"""``MESHLIB/index.jsonl`` (extract-meshes output; read by render and the trainer): the record,
its reader and its writer. The contract is ``docs/pipeline_formats.md`` ("MESHLIB/").

Every reader needs ``file`` (a GLB path relative to the library), ``dims_lhw`` (3 positive
numbers) and ``alpha`` (a finite number). ``latent``, ``space_sha256`` and ``quality`` are
checked when present; a record without ``quality`` is *ungraded* (a format-1 library); a
``box`` that is not 7 finite numbers with ``z > 0`` gives no source depth. Unknown keys stay in
``raw``. Whether the GLBs exist and load is the mesh library's business
(:class:`augkit.augment.meshlib.MeshLibrary`), not the index's.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from augkit.errors import MeshLibraryError
from augkit.formats.jsonl import FormatError, is_number, json_line, read_jsonl, write_jsonl

INDEX = "index.jsonl"


class MeshlibFormatError(FormatError, MeshLibraryError):
    """A ``MESHLIB/index.jsonl`` line or file breaks the contract (a :class:`MeshLibraryError`
    too: the error of the mesh library stages, extract-meshes and render's library)."""


@dataclass(frozen=True, eq=False)
class MeshRecord:
    """One record of ``index.jsonl``; ``raw`` is the parsed JSON object."""

    source: str
    line: int
    position: int
    """0-based position among the records of ``index.jsonl`` (the manifest's ``mesh_index``)."""
    file: str
    dims_lhw: np.ndarray
    alpha: float
    source_depth: float | None = None
    """Depth z (m) of the source label box (``box[2]``), or None when the record has no usable ``box``."""
    latent: np.ndarray | None = None
    """The shape latent (d,) float64, or None when absent."""
    space_sha256: str | None = None
    quality_score: float | None = None
    """``quality.score``, or None for an ungraded record (no ``quality``)."""
    raw: dict = field(default_factory=dict, repr=False)

    @property
    def where(self) -> str:
        return f"{self.source}:{self.line}"


def index_path(path: str | os.PathLike) -> Path:
    """``path`` itself, or ``path/index.jsonl`` when ``path`` is a folder (the library)."""
    path = Path(path)
    return path / INDEX if path.is_dir() else path


def _parse(obj) -> dict:
    if not isinstance(obj, dict):
        raise ValueError("a record must be a JSON object")
    missing = [k for k in ("file", "dims_lhw", "alpha") if k not in obj]
    if missing:
        raise ValueError(f"missing {', '.join(missing)}")
    f = obj["file"]
    if not isinstance(f, str) or not f or os.path.isabs(f) or ".." in Path(f).parts:
        raise ValueError(f"'file' must be a path relative to the library, got {json.dumps(f)}")
    dims = obj["dims_lhw"]
    if not (isinstance(dims, list) and len(dims) == 3 and all(is_number(v) and v > 0 for v in dims)):
        raise ValueError(f"'dims_lhw' must be 3 positive numbers, got {json.dumps(dims)}")
    if not is_number(obj["alpha"]):
        raise ValueError(f"'alpha' must be a finite number, got {json.dumps(obj['alpha'])}")
    out = {"file": f, "dims_lhw": np.asarray(dims, dtype=np.float64), "alpha": float(obj["alpha"])}
    b = obj.get("box")
    if isinstance(b, list) and len(b) == 7 and all(is_number(v) for v in b) and b[2] > 0:
        out["source_depth"] = float(b[2])
    if "latent" in obj:
        z = obj["latent"]
        if not (isinstance(z, list) and z and all(is_number(v) for v in z)):
            raise ValueError(f"'latent' must be a non-empty list of finite numbers, got {json.dumps(z)[:60]}")
        out["latent"] = np.asarray(z, dtype=np.float64)
    if "space_sha256" in obj:
        if not isinstance(obj["space_sha256"], str):
            raise ValueError(f"'space_sha256' must be a string, got {json.dumps(obj['space_sha256'])}")
        out["space_sha256"] = obj["space_sha256"]
    if "quality" in obj:
        q = obj["quality"]
        score = q.get("score") if isinstance(q, dict) else None
        if not is_number(score):
            raise ValueError(f"'quality' must be an object with a numeric 'score', got {json.dumps(q)[:60]}")
        out["quality_score"] = float(score)
    return out


def parse_record(obj, source: str | os.PathLike, line: int, position: int) -> MeshRecord:
    """One decoded JSON value of line ``line`` -> :class:`MeshRecord`; :class:`MeshlibFormatError`
    naming ``source:line`` when it breaks the contract."""
    try:
        f = _parse(obj)
    except ValueError as e:
        raise MeshlibFormatError(source, str(e), line) from None
    return MeshRecord(os.fspath(source), line, position, raw=obj, **f)


def read_index(path: str | os.PathLike) -> list[MeshRecord]:
    """The records of ``MESHLIB/index.jsonl`` (``path``: the file or the library folder), in
    file order (blank lines skipped; ``position`` counts the records).

    Raises
    ------
    MeshlibFormatError : ``index.jsonl:LINE: reason`` for the first bad line; ``path: reason``
        when the index is missing, unreadable or not UTF-8.
    """
    path = index_path(path)
    if not path.is_file():
        raise MeshlibFormatError(path, "no mesh library index (run `augkit extract-meshes` first)")
    lines = read_jsonl(path, what="mesh library index", error=MeshlibFormatError)
    return [parse_record(obj, path, i, k) for k, (i, obj) in enumerate(lines)]


def record_line(rec: MeshRecord | dict) -> str:
    """One record as its line of ``index.jsonl`` (keys sorted, UTF-8 as is, no NaN, no newline)."""
    return json_line(rec.raw if isinstance(rec, MeshRecord) else rec, ensure_ascii=False)


def write_index(path: str | os.PathLike, records) -> None:
    """Write ``index.jsonl`` (``path``) atomically, one line per record (:class:`MeshRecord` or
    dict) in the order given (the contract's: SHAPES.jsonl order)."""
    write_jsonl(path, records, record_line)
