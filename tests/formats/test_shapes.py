"""augkit.formats.shapes: SHAPES.jsonl's record, reader and writer, on a SHAPES.jsonl of the
bundled KITTI frames and on malformed copies of its lines.

References: the field table of docs/pipeline_formats.md ("SHAPES.jsonl"); the frames' own
label_2 files (read by augkit.kitti) for which instance a record is; ``json.dumps`` (the
tests' fixture writer) for the bytes.

Planted bugs these tests caught (each run once, then reverted): ``is_index`` accepting
``True`` as a label index (bool is an int in Python); the 6-digit frame check dropped;
``for_meshes`` ignored (a record without ``box`` passed extract-meshes' reader); the
collected errors left in discovery order (the JSON error of line 5 listed after line 6's
record error); the writer with ``ensure_ascii=False`` (bytes of a record holding "ü" changed).
"""

import json

import numpy as np
import pytest

from augkit.errors import KittiFormatError
from augkit.formats import FormatError
from augkit.formats.shapes import FIELDS, ShapesFormatError, read_shapes, write_shapes
from tests.conftest import KITTI_ROOT, REPO


def _doc_table(section: str) -> set:
    text = (REPO / "docs" / "pipeline_formats.md").read_text()
    body = text.split(f"## {section}", 1)[1].split("\n## ", 1)[0]
    keys = set()
    for row in body.splitlines():
        if row.startswith("| `"):
            keys |= {k.strip(" `") for k in row.split("|")[1].split(",")}
    return keys


def test_fields_are_the_documented_table():
    assert set(FIELDS) == _doc_table("SHAPES.jsonl (annotate-shapes output)")


def test_real_records_are_the_label_files_instances_and_round_trip_to_the_same_bytes(shapes_path, tmp_path):
    from augkit.kitti import read_label

    recs = read_shapes(shapes_path, for_meshes=True)
    want = []
    for fid in ("000002", "000004"):
        lab = read_label(KITTI_ROOT / "training" / "label_2" / f"{fid}.txt")
        want += [(fid, k, lab.boxes[k]) for k in range(len(lab)) if lab.type[k] == "Car"]
    assert [r.key for r in recs] == [(f, k) for f, k, _ in want] and len(recs) >= 3
    for r, (_, _, box) in zip(recs, want):
        np.testing.assert_allclose(r.box, box)
        np.testing.assert_allclose(r.dims_lhw, box[[5, 3, 4]])
        assert r.cls == "Car" and r.quality_ok is True and r.latent.shape == (6,) and r.where.endswith(f":{r.line}")
        assert r.raw == json.loads(shapes_path.read_text().splitlines()[r.line - 1])  # seconds and all
        assert "seconds" in r.raw and "seconds" not in r.reproducible
    out = tmp_path / "S.jsonl"
    write_shapes(out, recs)
    assert out.read_bytes() == shapes_path.read_bytes()
    odd = dict(recs[0].raw, mask_source="Fahrzeug \u00fc")  # not ASCII: written as \u escapes, as annotate does
    write_shapes(out, [odd])
    assert out.read_text() == json.dumps(odd, sort_keys=True) + "\n" and read_shapes(out)[0].raw == odd


def _good(shapes_path) -> dict:
    return json.loads(shapes_path.read_text().splitlines()[0])


BAD = [
    ("{not json", "not JSON (Expecting property name enclosed in double quotes at column 2)"),
    ("[1, 2]", "not a SHAPES record (a JSON list, not an object)"),
    ({"drop": "space_sha256"}, "not a SHAPES record (missing space_sha256)"),
    ({"label_index": "x"}, "not a SHAPES record (frame and space_sha256 must be strings, label_index an integer >= 0"),
    ({"label_index": True}, "not a SHAPES record (frame and space_sha256 must be strings, label_index an integer"),
    ({"frame": "4"}, 'frame must be a 6-digit string, got "4"'),
    ({"latent": [0.0] * 6}, "latent must be a non-empty, non-zero list of numbers, got 6 values"),
    ({"latent": [1.0, "x"]}, 'latent must be a list of numbers, got [1.0, "x"]'),
    ({"box": [1.0] * 6}, "box must have 7 values, got 6"),
    ({"dims_lhw": [4.0, -1.5, 1.6]}, "dims_lhw must be positive"),
    ({"quality": {"ok": "yes"}}, "quality must be an object with a boolean 'ok'"),
]


def _line(good, bad):
    if isinstance(bad, str):
        return bad
    rec = {k: v for k, v in good.items() if k != bad.get("drop")}
    rec.update({k: v for k, v in bad.items() if k != "drop"})
    return json.dumps(rec, sort_keys=True)


@pytest.mark.parametrize("bad, reason", BAD, ids=[f"{i}-{r[:24]}" for i, (_, r) in enumerate(BAD)])
def test_a_bad_line_is_one_error_naming_path_and_line(shapes_path, tmp_path, bad, reason):
    good = _good(shapes_path)
    p = tmp_path / "SHAPES.jsonl"
    p.write_text(json.dumps(good) + "\n\n" + _line(good, bad) + "\n")
    with pytest.raises(ShapesFormatError) as e:
        read_shapes(p)
    assert str(e.value).startswith(f"{p}:3: {reason}"), str(e.value)
    assert isinstance(e.value, FormatError) and not isinstance(e.value, KittiFormatError) and e.value.line == 3


def test_extract_meshes_fields_are_required_only_for_meshes(shapes_path, tmp_path):
    good = _good(shapes_path)
    p = tmp_path / "SHAPES.jsonl"
    p.write_text(json.dumps({k: good[k] for k in ("frame", "label_index", "latent", "space_sha256")}) + "\n")
    (r,) = read_shapes(p)  # the trainer's minimum
    assert r.box is None and r.cls is None and r.quality_ok is None
    with pytest.raises(
        ShapesFormatError, match=rf"^{p}:1: not a SHAPES record \(missing class, box, dims_lhw, quality\)"
    ):
        read_shapes(p, for_meshes=True)


def test_collecting_mode_reports_every_bad_line_in_file_order(shapes_path, tmp_path):
    good = _good(shapes_path)
    lines = [
        json.dumps(good),
        _line(good, {"frame": "12"}),
        json.dumps(dict(good, label_index=5)),
        "{oops",
        _line(good, {"latent": []}),
    ]
    p = tmp_path / "SHAPES.jsonl"
    p.write_text("\n".join(lines) + "\n")
    errors = []
    recs = read_shapes(p, errors=errors)
    assert [r.line for r in recs] == [1, 3]
    assert [(e.line, e.frame) for e in errors] == [(2, "12"), (4, None), (5, good["frame"])]
    assert all(isinstance(e, ShapesFormatError) and str(e).startswith(f"{p}:{e.line}: ") for e in errors)


def test_journal_tail_is_accepted_only_in_tail_mode(shapes_path, tmp_path):
    text = shapes_path.read_text()
    journal = tmp_path / "SHAPES.jsonl.partial"
    journal.write_text(text + text.splitlines()[0][:57])  # annotate-shapes killed while appending
    n = len(text.splitlines())
    assert len(read_shapes(journal, allow_partial_tail=True)) == n
    with pytest.raises(ShapesFormatError, match=rf"^{journal}:{n + 1}: not JSON"):
        read_shapes(journal)


def test_the_stages_read_it_with_the_same_error(shapes_path, tmp_path):
    # train's and extract-meshes' readers are this reader: the same line, the same reason.
    from augkit.texture.records import read_shapes as texture_read
    from augkit.train.data import read_shapes as train_read

    good = _good(shapes_path)
    p = tmp_path / "SHAPES.jsonl"
    p.write_text(json.dumps(good) + "\n" + _line(good, {"latent": [1.0, float("nan")]}) + "\n")
    with pytest.raises(ShapesFormatError) as e:
        train_read(p)
    assert str(e.value) == f"{p}:2: latent has a non-finite value: [1.0, nan]"
    recs, errors = texture_read(p)
    assert [r.line for r in recs] == [1] and [str(x) for x in errors] == [
        f"{p}:2 (frame {good['frame']}): latent has a non-finite value: [1.0, nan]"
    ]
