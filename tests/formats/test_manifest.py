"""augkit.formats.manifest: render's per-frame records and manifest.jsonl, on a real render of
two bundled KITTI frames (the library of tests/formats/conftest.py) and on malformed copies.

References: the output's ImageSets/train.txt and label_2 files (read by augkit.kitti) for
which frames and which label lines the records name; ``index.jsonl`` for ``mesh`` /
``mesh_index``; ``json.dumps(sort_keys=True)`` for the bytes.

Planted bugs these tests caught (each run once, then reverted): ``record_text`` without
``sort_keys`` (a record's bytes changed); the manifest writer sorting records by status
instead of keeping frame order; the ``label_index`` check dropped (a car without one passed,
to fail as a KeyError in the trainer); ``read_frame_record`` accepting a second line.
"""

import json
import shutil

import numpy as np
import pytest

from augkit.errors import KittiFormatError
from augkit.formats import FormatError
from augkit.formats.manifest import (
    ManifestFormatError,
    read_frame_record,
    read_manifest,
    record_path,
    record_text,
    write_manifest,
)


def test_real_manifest_is_its_frame_records_in_frame_order(render_dir, meshlib_dir, tmp_path):
    from augkit.kitti import read_label

    recs = read_manifest(render_dir)
    frames = (render_dir / "ImageSets" / "train.txt").read_text().split()
    assert [r.frame for r in recs] == frames == ["000004", "000008"]
    index = [json.loads(line) for line in (meshlib_dir / "index.jsonl").read_text().splitlines()]
    n_cars = 0
    for r in recs:
        one = read_frame_record(record_path(render_dir, r.frame))
        assert one.raw == r.raw and one.line == 1 and one.source == str(record_path(render_dir, r.frame))
        assert record_text(r) == record_path(render_dir, r.frame).read_text()
        assert r.augmented == bool(r.cars) and r.status in ("augmented", "unchanged")
        lab = read_label(render_dir / "training" / "label_2" / f"{r.frame}.txt")
        for c in r.cars:
            assert lab.type[c["label_index"]] == "Car"
            np.testing.assert_allclose(lab.location[c["label_index"]], c["box"][:3], atol=0.006)
            assert index[c["mesh_index"]]["file"] == c["mesh"]
            n_cars += 1
    assert n_cars >= 1
    out = tmp_path / "manifest.jsonl"
    write_manifest(out, recs)
    assert out.read_bytes() == (render_dir / "manifest.jsonl").read_bytes()
    assert out.read_text() == "".join(json.dumps(r.raw, sort_keys=True) + "\n" for r in recs)


def test_the_trainer_reads_the_inserted_cars_latents(render_dir, meshlib_dir, tmp_path):
    from augkit.train.data import read_render_shapes

    root = tmp_path / "ROOT"
    root.mkdir()
    shutil.copy(render_dir / "manifest.jsonl", root)
    shutil.copytree(meshlib_dir, root / "MESHLIB")
    lat = {
        e["file"]: np.asarray(e["latent"])
        for e in map(json.loads, (meshlib_dir / "index.jsonl").read_text().splitlines())
    }
    want = {
        (r.frame, c["label_index"]): lat[c["mesh"]] / np.linalg.norm(lat[c["mesh"]])
        for r in read_manifest(render_dir)
        for c in r.cars
    }
    got = read_render_shapes(root)
    assert set(got) == set(want) and want
    for k in want:
        np.testing.assert_allclose(got[k], want[k], rtol=1e-6)


BAD = [
    ("{", "not JSON (Expecting property name enclosed in double quotes at column 2)"),
    ("7", "not a render record (a JSON int, not an object)"),
    ({"drop": "cars"}, "not a render record (missing cars)"),
    ({"frame": 4}, "frame must be a 6-digit string, got 4"),
    ({"status": None}, "status must be a string, got null"),
    ({"cars": {}}, "cars must be a list, got {}"),
    (
        {"cars": [{"mesh": "meshes/a.glb"}]},
        "cars[0] must be an object with a 'mesh' string and a 'label_index' integer",
    ),
]


@pytest.mark.parametrize("bad, reason", BAD, ids=[f"{i}-{r[:24]}" for i, (_, r) in enumerate(BAD)])
def test_a_bad_line_is_one_error_naming_manifest_and_line(render_dir, meshlib_dir, tmp_path, bad, reason):
    from augkit.train.data import read_render_shapes

    lines = (render_dir / "manifest.jsonl").read_text().splitlines()
    if isinstance(bad, dict):
        rec = json.loads(lines[1])
        bad = json.dumps(
            {k: v for k, v in rec.items() if k != bad.get("drop")} | {k: v for k, v in bad.items() if k != "drop"}
        )
    root = tmp_path / "ROOT"
    root.mkdir()
    shutil.copytree(meshlib_dir, root / "MESHLIB")
    (root / "manifest.jsonl").write_text(lines[0] + "\n" + bad + "\n")
    with pytest.raises(ManifestFormatError) as e:
        read_manifest(root)
    msg = str(e.value)
    assert msg.startswith(f"{root / 'manifest.jsonl'}:2: {reason}"), msg
    assert isinstance(e.value, FormatError) and not isinstance(e.value, KittiFormatError)
    with pytest.raises(ManifestFormatError) as e2:  # the trainer's reader is this one
        read_render_shapes(root)
    assert str(e2.value) == msg


def test_a_frame_record_is_one_line(render_dir, tmp_path):
    p = tmp_path / "000004.json"
    text = record_path(render_dir, "000004").read_text()
    p.write_text(text + text)
    with pytest.raises(ManifestFormatError, match=rf"^{p}: a render record is one JSON line, got 2$"):
        read_frame_record(p)


def test_writer_keeps_the_order_given_and_sorts_keys(render_dir, tmp_path):
    a, b = read_manifest(render_dir)
    unchanged = dict(b.raw, status="unchanged", cars=[], reason="no placement")
    out = tmp_path / "manifest.jsonl"
    write_manifest(out, [unchanged, a])  # a shard's frames, in the order the caller gives
    assert [json.loads(line)["status"] for line in out.read_text().splitlines()] == ["unchanged", a.status]
    assert record_text({"b": 1, "a": {"d": 2, "c": 3}}) == '{"a": {"c": 3, "d": 2}, "b": 1}\n'
