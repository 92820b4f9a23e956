"""The one JSONL reader and writer of the stage contracts (``docs/pipeline_formats.md``).

Every file passed between stages (SHAPES.jsonl, ``MESHLIB/index.jsonl``, the render manifest
and its per-frame records) is UTF-8 text, one JSON value per line. :func:`read_jsonl` reads
one and names ``path:line`` in every error; :func:`write_jsonl` writes one record per line,
atomically (a reader never sees half a file). The format modules (:mod:`augkit.formats.shapes`,
:mod:`augkit.formats.meshlib`, :mod:`augkit.formats.manifest`) check the records on top.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable
from pathlib import Path

from augkit.errors import AugkitError
from augkit.io import atomic_write_text


class FormatError(AugkitError, ValueError):
    """A stage file does not follow its contract. The message is ``path:line: reason`` (``path:
    reason`` for the file as a whole: missing, unreadable, not UTF-8)."""

    def __init__(self, path: str | os.PathLike, reason: str, line: int | None = None):
        self.path = os.fspath(path)
        self.reason = reason
        self.line = line
        super().__init__(f"{self.path}: {reason}" if line is None else f"{self.path}:{line}: {reason}")

    @property
    def where(self) -> str:
        """``path:line`` (``path`` for a file-level error)."""
        return self.path if self.line is None else f"{self.path}:{self.line}"

    def __reduce__(self):
        # Worker processes send exceptions back pickled; the default would call __init__ with
        # the formatted message only.
        return (self.__class__, (self.path, self.reason, self.line), self.__dict__)


def read_jsonl(
    path: str | os.PathLike,
    *,
    what: str = "JSONL file",
    error: type[FormatError] = FormatError,
    allow_partial_tail: bool = False,
    errors: list | None = None,
) -> list[tuple[int, object]]:
    """``(line, value)`` of every non-blank line of ``path`` (1-based file lines).

    ``what`` names the file in file-level errors (``no such SHAPES file``); ``error`` is the
    class raised (a :class:`FormatError`). ``allow_partial_tail``: a last line without its
    newline (what a killed appending writer leaves) is dropped, not read. ``errors``: when a
    list, a line that is not JSON is appended to it as an ``error`` and skipped (readers that
    keep going past a bad line); otherwise it is raised. File-level errors are always raised.
    """
    path = Path(path)
    if not path.is_file():
        raise error(path, f"no such {what}")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(path, f"not a {what} (not UTF-8 text: {e.reason} at byte {e.start})") from None
    except OSError as e:
        raise error(path, f"cannot read the {what} ({e.strerror or e})") from None
    lines = text.split("\n")
    tail = lines.pop()  # "" when the file ends with a newline
    if tail and not allow_partial_tail:
        lines.append(tail)
    out = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            out.append((i, json.loads(line)))
        except json.JSONDecodeError as e:
            err = error(path, f"not JSON ({e.msg} at column {e.colno})", i)
            if errors is None:
                raise err from None
            errors.append(err)
    return out


def json_line(obj, *, ensure_ascii: bool = True, allow_nan: bool = False) -> str:
    """``obj`` as one JSON line, keys sorted, without the newline."""
    return json.dumps(obj, sort_keys=True, ensure_ascii=ensure_ascii, allow_nan=allow_nan)


def write_jsonl(path: str | os.PathLike, records: Iterable, line: Callable[[object], str] = json_line) -> None:
    """Write ``records`` to ``path`` atomically, ``line(record)`` + ``\\n`` each (keys sorted
    by default, as every contract wants)."""
    text = []
    for r in records:
        s = line(r)
        if "\n" in s:
            raise ValueError(f"a JSONL record must be one line, got {s[:60]!r}")
        text.append(s + "\n")
    atomic_write_text(path, "".join(text))


def is_number(v) -> bool:
    """A JSON number (not a bool), finite."""
    import math

    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def is_index(v) -> bool:
    """A JSON integer >= 0 (not a bool)."""
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0
