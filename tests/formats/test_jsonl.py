"""augkit.formats.jsonl: the one JSONL reader (``path:line`` errors, the journal's tail mode)
and the atomic one-record-per-line writer.

References: the standard ``json`` module writes the expected lines; line numbers are counted
by hand in the literal files below.

Planted bugs these tests caught (each run once, then reverted): the reader numbering lines
from 0 (``enumerate(lines)``: every ``path:line`` one short); the tail kept in tail mode
(``if tail:`` instead of ``if tail and not allow_partial_tail:``: the killed writer's fragment
became a JSON error); the writer writing ``path`` in place instead of through
``atomic_write_text`` (a record that cannot be written left the old file truncated);
``__reduce__`` dropped (a worker's error came back pickled with another message).
"""

import json
import pickle

import pytest

from augkit.formats.jsonl import FormatError, read_jsonl, write_jsonl
from augkit.formats.shapes import ShapesFormatError

RECORDS = [{"b": 1, "a": [0.1, -2.5e-07, None], "name": "Fahrzeug ü"}, {"nested": {"z": 1, "y": True}}, [1, 2], 3]


def test_round_trip_writes_sorted_lines_and_reads_them_back(tmp_path):
    p = tmp_path / "x.jsonl"
    write_jsonl(p, RECORDS)
    assert p.read_text(encoding="utf-8") == "".join(json.dumps(r, sort_keys=True) + "\n" for r in RECORDS)
    assert read_jsonl(p) == list(enumerate(RECORDS, 1))
    write_jsonl(p, [])
    assert p.read_bytes() == b"" and read_jsonl(p) == []


def test_blank_lines_are_skipped_and_lines_keep_their_file_numbers(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_text('{"a": 1}\n\n   \n{"a": 2}\n')
    assert read_jsonl(p) == [(1, {"a": 1}), (4, {"a": 2})]


def test_a_line_that_is_not_json_names_path_and_line(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_text('{"a": 1}\n\n{"a": \n{"a": 3}\n')
    with pytest.raises(FormatError) as e:
        read_jsonl(p)
    assert str(e.value).startswith(f"{p}:3: not JSON (") and e.value.line == 3 and e.value.path == str(p)
    # the collecting mode keeps going: the bad line is reported, the others are read
    bad = []
    assert read_jsonl(p, error=ShapesFormatError, errors=bad) == [(1, {"a": 1}), (4, {"a": 3})]
    assert [(type(b), b.where) for b in bad] == [(ShapesFormatError, f"{p}:3")]


def test_partial_tail_is_dropped_only_in_tail_mode(tmp_path):
    p = tmp_path / "journal.partial"
    p.write_text('{"a": 1}\n{"a": 2}\n{"a": 3, "b')  # a writer killed mid-line
    with pytest.raises(FormatError, match=rf"^{p}:3: not JSON"):
        read_jsonl(p)
    assert read_jsonl(p, allow_partial_tail=True) == [(1, {"a": 1}), (2, {"a": 2})]
    # a whole last record without its newline is read normally, dropped in tail mode (not yet committed)
    p.write_text('{"a": 1}\n{"a": 2}')
    assert read_jsonl(p) == [(1, {"a": 1}), (2, {"a": 2})]
    assert read_jsonl(p, allow_partial_tail=True) == [(1, {"a": 1})]


def test_file_level_errors_name_the_file(tmp_path):
    with pytest.raises(FormatError, match=rf"^{tmp_path / 'no.jsonl'}: no such render manifest$"):
        read_jsonl(tmp_path / "no.jsonl", what="render manifest")
    p = tmp_path / "latin1.jsonl"
    p.write_bytes('{"a": "\u00e9"}\n'.encode("latin-1"))
    with pytest.raises(FormatError, match=rf"^{p}: not a SHAPES file \(not UTF-8 text: invalid continuation byte"):
        read_jsonl(p, what="SHAPES file")


def test_writer_is_atomic_and_one_line_per_record(tmp_path):
    p = tmp_path / "x.jsonl"
    write_jsonl(p, RECORDS[:2])
    before = p.read_bytes()
    with pytest.raises(ValueError):  # NaN is not JSON (allow_nan=False): nothing is written
        write_jsonl(p, [{"a": 1}, {"a": float("nan")}])
    with pytest.raises(ValueError, match="one line"):
        write_jsonl(p, [{"a": 1}], line=lambda r: json.dumps(r, indent=1))
    assert p.read_bytes() == before and sorted(x.name for x in tmp_path.iterdir()) == ["x.jsonl"]


def test_errors_survive_pickling_as_from_a_worker_process():
    e = ShapesFormatError("/d/SHAPES.jsonl", "latent has a non-finite value", 7, "000002")
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is ShapesFormatError and str(back) == "/d/SHAPES.jsonl:7: latent has a non-finite value"
    assert (back.path, back.line, back.reason, back.frame) == (
        "/d/SHAPES.jsonl",
        7,
        "latent has a non-finite value",
        "000002",
    )
    assert str(FormatError("/d/x", "no such file")) == "/d/x: no such file"
