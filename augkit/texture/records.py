r"""SHAPES.jsonl (annotate-shapes' output) as extract-meshes reads it.

The format and its reader are :mod:`augkit.formats.shapes` (``docs/pipeline_formats.md``,
"SHAPES.jsonl"); extract-meshes reads it with ``for_meshes=True`` (``class``, ``box``,
``dims_lhw`` and ``quality`` required) and keeps going past a bad line: each line that cannot
be used (not JSON, a field missing or of the wrong type, a second record of an instance) is a
:class:`RecordError` naming ``path:line``, so one bad record never costs the rest of the
library. A file that cannot be read at all is a
:class:`~augkit.formats.shapes.ShapesFormatError`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from augkit.formats.shapes import ShapeRecord
from augkit.formats.shapes import read_shapes as read_shape_records
from augkit.io import sha256_16 as file_sha256_16  # (re-exported: tests and the library use it)

__all__ = ["RecordError", "ShapeRecord", "file_sha256_16", "read_shapes"]


@dataclass(frozen=True)
class RecordError:
    """A record that cannot be meshed, with the reason (one line for a person)."""

    where: str
    reason: str
    frame: str | None = None
    label_index: int | None = None

    def __str__(self) -> str:
        who = (
            ""
            if self.frame is None
            else f" (frame {self.frame}" + ("" if self.label_index is None else f", label {self.label_index}") + ")"
        )
        return f"{self.where}{who}: {self.reason}"


def read_shapes(path: str | os.PathLike) -> tuple[list[ShapeRecord], list[RecordError]]:
    """Read SHAPES.jsonl -> (usable records in file order, one :class:`RecordError` per unusable
    line, in file order).

    Blank lines are skipped. Two records of the same ``(frame, label_index)``: the later is an
    error (a library has one mesh per instance).

    Raises
    ------
    ShapesFormatError : the file is missing, unreadable or not UTF-8.
    """
    bad: list = []
    records = read_shape_records(path, for_meshes=True, errors=bad)
    errors = [(e.line, RecordError(e.where, e.reason, e.frame)) for e in bad]
    kept, seen = [], {}
    for rec in records:
        if rec.key in seen:
            errors.append(
                (
                    rec.line,
                    RecordError(
                        rec.where,
                        f"a second record of this instance (the first is line {seen[rec.key]})",
                        rec.frame,
                        rec.label_index,
                    ),
                )
            )
            continue
        seen[rec.key] = rec.line
        kept.append(rec)
    return kept, [e for _, e in sorted(errors, key=lambda t: t[0])]
