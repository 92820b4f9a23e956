"""The render output's per-frame records (``OUT/.render/NNNNNN.json``) and ``OUT/manifest.jsonl``
(their lines in frame order): the record, its readers and writers. The contract is
``docs/pipeline_formats.md`` ("render: manifest.jsonl" and the sections after it).

A frame's record is one JSON object, keys sorted, on one line: the file a frame's outputs are
complete with (written last), and its line of the manifest. Readers need ``frame`` (6 digits),
``status`` (a string: ``augmented`` / ``unchanged``) and ``cars`` (a list of objects, each with
``mesh``: its MESHLIB file, and ``label_index``: its line in the frame's ``label_2`` file); the
other fields are in ``raw``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from augkit.formats.jsonl import FormatError, is_index, read_jsonl, write_jsonl
from augkit.io import atomic_write_text

MANIFEST = "manifest.jsonl"
#: Folder of OUT holding the per-frame records.
RECORDS = ".render"


class ManifestFormatError(FormatError):
    """A render manifest line or per-frame record breaks the contract."""


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """One frame of a render run. ``cars``: the new cars' objects as written (``mesh``,
    ``label_index``, pose, ...); ``raw``: the whole record."""

    source: str
    line: int
    frame: str
    status: str
    cars: tuple = ()
    raw: dict = field(default_factory=dict, repr=False)

    @property
    def augmented(self) -> bool:
        return self.status == "augmented"


def _check(obj) -> None:
    if not isinstance(obj, dict):
        raise ValueError(f"not a render record (a JSON {type(obj).__name__}, not an object)")
    missing = [k for k in ("frame", "status", "cars") if k not in obj]
    if missing:
        raise ValueError(f"not a render record (missing {', '.join(missing)})")
    fr = obj["frame"]
    if not (isinstance(fr, str) and len(fr) == 6 and fr.isdigit()):
        raise ValueError(f"frame must be a 6-digit string, got {json.dumps(fr)}")
    if not isinstance(obj["status"], str):
        raise ValueError(f"status must be a string, got {json.dumps(obj['status'])}")
    cars = obj["cars"]
    if not isinstance(cars, list):
        raise ValueError(f"cars must be a list, got {json.dumps(cars)[:60]}")
    for k, c in enumerate(cars):
        if not (isinstance(c, dict) and isinstance(c.get("mesh"), str) and is_index(c.get("label_index"))):
            raise ValueError(
                f"cars[{k}] must be an object with a 'mesh' string and a 'label_index' integer >= 0, "
                f"got {json.dumps(c)[:60]}"
            )


def parse_record(obj, source: str | os.PathLike, line: int) -> FrameRecord:
    """One decoded JSON value -> :class:`FrameRecord`; :class:`ManifestFormatError` naming
    ``source:line`` when it breaks the contract."""
    try:
        _check(obj)
    except ValueError as e:
        raise ManifestFormatError(source, str(e), line) from None
    return FrameRecord(os.fspath(source), line, obj["frame"], obj["status"], tuple(obj["cars"]), obj)


def record_text(rec: FrameRecord | dict) -> str:
    """A frame's record as written: one JSON line, keys sorted, trailing newline."""
    return json.dumps(rec.raw if isinstance(rec, FrameRecord) else rec, sort_keys=True) + "\n"


def record_path(out: str | os.PathLike, frame: str) -> Path:
    """``OUT/.render/NNNNNN.json``."""
    return Path(out) / RECORDS / f"{frame}.json"


def write_frame_record(path: str | os.PathLike, rec: FrameRecord | dict) -> None:
    """Write one frame's record atomically (its outputs are complete once it exists)."""
    atomic_write_text(path, record_text(rec))


def read_frame_record(path: str | os.PathLike) -> FrameRecord:
    """The record of ``OUT/.render/NNNNNN.json`` (ManifestFormatError naming ``path:1`` when bad)."""
    lines = read_jsonl(path, what="render record", error=ManifestFormatError)
    if len(lines) != 1:
        raise ManifestFormatError(path, f"a render record is one JSON line, got {len(lines)}")
    i, obj = lines[0]
    return parse_record(obj, path, i)


def read_manifest(path: str | os.PathLike) -> list[FrameRecord]:
    """The records of ``manifest.jsonl`` (``path``: the file or the render output), file order.

    Raises
    ------
    ManifestFormatError : ``manifest.jsonl:LINE: reason`` for the first bad line; ``path:
        reason`` when the file is missing, unreadable or not UTF-8.
    """
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST
    return [
        parse_record(obj, path, i) for i, obj in read_jsonl(path, what="render manifest", error=ManifestFormatError)
    ]


def write_manifest(path: str | os.PathLike, records) -> None:
    """Write ``manifest.jsonl`` atomically: one line per frame record, in the order given
    (frame order: the same bytes for any shard)."""
    write_jsonl(path, records, lambda r: record_text(r)[:-1])
