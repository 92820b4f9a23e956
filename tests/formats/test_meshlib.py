"""augkit.formats.meshlib: ``MESHLIB/index.jsonl``'s record, reader and writer, on the library
extract-meshes makes of a bundled KITTI frame and on malformed copies of its lines.

References: the field table of docs/pipeline_formats.md ("MESHLIB/"); the SHAPES.jsonl the
library was made from and the frame's label_2 file (read by augkit.kitti) for what a record
must hold; ``json.dumps(..., ensure_ascii=False)`` for the bytes.

Planted bugs these tests caught (each run once, then reverted): ``position`` counted over file
lines (a blank line shifted every later ``mesh_index``); ``source_depth`` read from ``box[1]``
(the label's y, not its depth); the writer with ``ensure_ascii=True`` (a record holding "ü"
written as an escape, not as extract-meshes writes it); the ``quality`` check dropped (a
record whose quality has no score passed, to fail later in render's gate).
"""

import json
import shutil

import pytest

from augkit.errors import KittiFormatError, MeshLibraryError
from augkit.formats import FormatError
from augkit.formats.meshlib import MeshlibFormatError, read_index, write_index
from tests.conftest import KITTI_ROOT
from tests.formats.test_shapes import _doc_table


def test_the_fields_read_are_documented():
    table = _doc_table("MESHLIB/ (extract-meshes output, render input)")
    assert {"file", "dims_lhw", "alpha", "box", "latent", "space_sha256", "quality"} <= table


def test_real_library_records(meshlib_dir, shapes_path, tmp_path):
    from augkit.kitti import read_label

    recs = read_index(meshlib_dir)
    assert [r.where for r in recs] == [r.where for r in read_index(meshlib_dir / "index.jsonl")]
    shapes = {(s["frame"], s["label_index"]): s for s in map(json.loads, shapes_path.read_text().splitlines())}
    lab = read_label(KITTI_ROOT / "training" / "label_2" / "000002.txt")
    assert len(recs) >= 1 and [r.position for r in recs] == list(range(len(recs)))
    for r in recs:
        s = shapes[(r.raw["frame"], r.raw["label_index"])]
        assert (meshlib_dir / r.file).is_file() and r.file == f"meshes/000002_{s['label_index']}.glb"
        assert r.dims_lhw.tolist() == s["dims_lhw"] and r.latent.tolist() == s["latent"]
        assert r.source_depth == pytest.approx(lab.location[s["label_index"], 2])
        assert r.space_sha256 == s["space_sha256"] and r.quality_score == r.raw["quality"]["score"]
        assert r.alpha == r.raw["alpha"] and r.where == f"{meshlib_dir / 'index.jsonl'}:{r.line}"
    out = tmp_path / "index.jsonl"
    write_index(out, recs)
    assert out.read_bytes() == (meshlib_dir / "index.jsonl").read_bytes()
    odd = dict(recs[0].raw, occluders="Fahrzeug \u00fc")
    write_index(out, [odd])
    assert out.read_text(encoding="utf-8") == json.dumps(odd, sort_keys=True, ensure_ascii=False) + "\n"


def test_positions_count_records_not_lines(meshlib_dir, tmp_path):
    lines = (meshlib_dir / "index.jsonl").read_text().splitlines()
    p = tmp_path / "index.jsonl"
    p.write_text("\n" + "\n\n".join([lines[0]] * 3) + "\n")
    assert [(r.line, r.position) for r in read_index(p)] == [(2, 0), (4, 1), (6, 2)]


def test_ungraded_and_boxless_records_read(meshlib_dir, tmp_path):
    rec = json.loads((meshlib_dir / "index.jsonl").read_text().splitlines()[0])
    p = tmp_path / "index.jsonl"
    p.write_text(json.dumps({k: v for k, v in rec.items() if k not in ("quality", "latent")} | {"box": [1, 2]}) + "\n")
    (r,) = read_index(p)
    assert r.quality_score is None and r.latent is None and r.source_depth is None


BAD = [
    ("{x", "not JSON (Expecting property name enclosed in double quotes at column 2)"),
    ("[]", "a record must be a JSON object"),
    ({"drop": "alpha"}, "missing alpha"),
    ({"file": "/abs/car.glb"}, "'file' must be a path relative to the library, got \"/abs/car.glb\""),
    ({"file": "../car.glb"}, "'file' must be a path relative to the library"),
    ({"dims_lhw": [4.0, 1.5]}, "'dims_lhw' must be 3 positive numbers, got [4.0, 1.5]"),
    ({"alpha": "x"}, "'alpha' must be a finite number, got \"x\""),
    ({"latent": [0.1, "a"]}, "'latent' must be a non-empty list of finite numbers"),
    ({"quality": {"terms": {}}}, "'quality' must be an object with a numeric 'score', got {\"terms\": {}}"),
]


@pytest.mark.parametrize("bad, reason", BAD, ids=[f"{i}-{r[:24]}" for i, (_, r) in enumerate(BAD)])
def test_a_bad_line_is_one_error_naming_index_and_line(meshlib_dir, tmp_path, bad, reason):
    lib = tmp_path / "MESHLIB"
    shutil.copytree(meshlib_dir, lib)
    good = json.loads((lib / "index.jsonl").read_text().splitlines()[0])
    if isinstance(bad, dict):
        bad = json.dumps(
            {k: v for k, v in good.items() if k != bad.get("drop")} | {k: v for k, v in bad.items() if k != "drop"}
        )
    (lib / "index.jsonl").write_text(json.dumps(good) + "\n" + bad + "\n")
    with pytest.raises(MeshlibFormatError) as e:
        read_index(lib)
    msg = str(e.value)
    assert msg.startswith(f"{lib / 'index.jsonl'}:2: {reason}"), msg
    assert isinstance(e.value, FormatError) and isinstance(e.value, MeshLibraryError)
    assert not isinstance(e.value, KittiFormatError)
    # render's library and the trainer read it with this reader: the same line, the same reason
    from augkit.augment.meshlib import MeshLibrary
    from augkit.train.data import read_render_shapes

    with pytest.raises(MeshlibFormatError) as e2:
        MeshLibrary(lib)
    assert str(e2.value) == msg
    (tmp_path / "manifest.jsonl").write_text("")
    with pytest.raises(MeshlibFormatError) as e3:
        read_render_shapes(tmp_path)
    assert str(e3.value) == msg


def test_missing_index_is_one_line(tmp_path):
    with pytest.raises(
        MeshlibFormatError,
        match=rf"^{tmp_path / 'index.jsonl'}: no mesh library index \(run `augkit "
        r"extract-meshes` first\)$",
    ):
        read_index(tmp_path)
