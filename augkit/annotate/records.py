"""SHAPES.jsonl as annotate-shapes writes and resumes it (the format and its one reader and
writer: :mod:`augkit.formats.shapes`, ``docs/pipeline_formats.md``).

One JSON object per line, keys sorted, floats as JSON numbers, one line per instance in
frame then label-line order. While a run is going, finished records are appended to
``<out>.partial`` one complete line per ``write`` (a kill leaves only whole lines there, a
trailing fragment is dropped on resume: ``read_shapes(..., allow_partial_tail=True)``); when
every frame is done the records are written to ``<out>`` atomically, in order, and the journal
is removed.
"""

from __future__ import annotations

from augkit.formats.shapes import FIELDS, record_line, without_seconds  # noqa: F401  (the stage's names for them)
from augkit.io import sha256_16 as space_sha256  # noqa: F401  (re-exported: the record field's definition)
