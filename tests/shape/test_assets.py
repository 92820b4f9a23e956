"""Assets: manifest format, importers, the canonical car frame, bundled and ApolloScape sets."""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from augkit.errors import ShapeSpaceError
from augkit.shape.assets import (
    APOLLOSCAPE_DIR,
    CAR_CLASSES,
    MANIFEST_COLUMNS,
    QUATERNIUS_DIR,
    QUATERNIUS_MANIFEST,
    REPO_ROOT,
    AssetRecord,
    apolloscape_manifest,
    body_box,
    bundled_manifest,
    front_score,
    load_apolloscape_json,
    load_asset,
    load_mesh,
    read_manifest,
    to_canonical,
    write_manifest,
)
from augkit.shape.parametric import parametric_asset

SHARED_MANIFEST = REPO_ROOT.parent / "shared" / "data" / "car_models" / "MANIFEST.csv"


def _record(**kw) -> AssetRecord:
    base = dict(
        name="a1",
        source="test",
        licence="CC0-1.0",
        car_class="car",
        dims_lhw=(4.5, 1.45, 1.8),
        path="data/x.obj",
        notes="n, with comma",
        units="cm",
        up_axis="+z",
        length_axis="y",
        forward_sign=-1,
    )
    base.update(kw)
    return AssetRecord(**base)


def _write_rows(path: Path, rows: list[list[str]]) -> None:
    with path.open("w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows(rows)


# ----------------------------------------------------------------------------- manifest


def test_manifest_round_trip(tmp_path):
    recs = [
        _record(),
        _record(
            name="b.2",
            car_class="suv",
            dims_lhw=(4.123456789, 1.7, 1.9),
            notes="",
            forward_sign=1,
            path="parametric:suv/3?seed=0",
            units="m",
            up_axis="-y",
            length_axis="x",
        ),
    ]
    p = tmp_path / "m.csv"
    write_manifest(recs, p)
    assert read_manifest(p) == recs
    assert p.read_text().splitlines()[0] == ",".join(MANIFEST_COLUMNS)


def test_bundled_manifest_round_trip(tmp_path):
    recs = bundled_manifest(n_per_class=2)
    write_manifest(recs, tmp_path / "m.csv")
    assert read_manifest(tmp_path / "m.csv") == recs


@pytest.mark.parametrize(
    "bad_row,line_msg",
    [
        (
            ["x", "s", "l", "truck", "4", "1.5", "1.8", "1.9", "p.obj", "m", "-y", "x", "+1", ""],
            r":3: .*car_class.*'truck'",
        ),
        (
            ["x", "s", "l", "car", "4m", "1.5", "1.8", "1.9", "p.obj", "m", "-y", "x", "+1", ""],
            r":3: length_m must be a number, got '4m'",
        ),
        (
            ["x", "s", "l", "car", "4", "-1.5", "1.8", "1.9", "p.obj", "m", "-y", "x", "+1", ""],
            r":3: height_m must be > 0",
        ),
        (["x", "s", "l", "car", "4", "1.5", "1.8", "1.9", "p.obj", "ft", "-y", "x", "+1", ""], r":3: .*units.*'ft'"),
        (["x", "s", "l", "car", "4", "1.5", "1.8", "1.9", "p.obj", "m", "up", "x", "+1", ""], r":3: .*up_axis.*'up'"),
        (
            ["x", "s", "l", "car", "4", "1.5", "1.8", "1.9", "p.obj", "m", "-y", "y", "+1", ""],
            r":3: .*cannot be the up axis",
        ),
        (
            ["x", "s", "l", "car", "4", "1.5", "1.8", "1.9", "p.obj", "m", "-y", "x", "0", ""],
            r":3: forward_sign must be \+1 or -1, got '0'",
        ),
        (["x", "s", "l", "car", "4", "1.5"], r":3: expected 14 fields, got 6"),
        (
            ["a1", "s", "l", "car", "4", "1.5", "1.8", "1.9", "p.obj", "m", "-y", "x", "+1", ""],
            r":3: duplicate name 'a1' \(first on line 2\)",
        ),
        (
            ["bad name", "s", "l", "car", "4", "1.5", "1.8", "1.9", "p.obj", "m", "-y", "x", "+1", ""],
            r":3: bad name 'bad name'",
        ),
    ],
)
def test_bad_manifest_names_file_and_line(tmp_path, bad_row, line_msg):
    p = tmp_path / "bad.csv"
    good = ["a1", "s", "l", "car", "4", "1.5", "1.8", "1.9", "p.obj", "m", "-y", "x", "+1", ""]
    _write_rows(p, [list(MANIFEST_COLUMNS), good, bad_row])
    with pytest.raises(ShapeSpaceError, match=str(p).replace(".", r"\.") + line_msg):
        read_manifest(p)


def test_manifest_mirror_width(tmp_path):
    p = tmp_path / "m.csv"
    bad = ["a1", "s", "l", "car", "4", "1.5", "1.8", "1.7", "p.obj", "m", "-y", "x", "+1", ""]
    _write_rows(p, [list(MANIFEST_COLUMNS), bad])
    with pytest.raises(ShapeSpaceError, match=r"m\.csv:2: width_mirrors_m '1.7' < width_m '1.8'"):
        read_manifest(p)
    # The header without width_mirrors_m (before mirrors were split off) still reads: no mirrors.
    old_cols = [c for c in MANIFEST_COLUMNS if c != "width_mirrors_m"]
    _write_rows(p, [old_cols, ["a1", "s", "l", "car", "4", "1.5", "1.8", "p.obj", "m", "-y", "x", "+1", ""]])
    (rec,) = read_manifest(p)
    assert rec.dims_lhw == (4.0, 1.5, 1.8) and rec.width_mirrors == 1.8


def test_body_box_excludes_mirrors():
    # A box body 4.5 x 1.5 x 1.8 with two mirror blocks at 70 % of the height sticking out 0.12 m a side.
    body = trimesh.creation.box(extents=[4.5, 1.5, 1.8])
    body.apply_translation([0.0, -0.75, 0.0])
    parts = [body]
    for side in (1, -1):
        m = trimesh.creation.box(extents=[0.1, 0.1, 0.12])
        m.apply_translation([0.6, -1.05, side * 0.96])
        parts.append(m)
    car = to_canonical(trimesh.util.concatenate(parts))
    shifted, dims, wm = body_box(car)
    assert np.allclose(dims, (4.5, 1.5, 1.8)) and np.isclose(wm, 2.04)
    # Without mirrors the body box is the AABB.
    assert np.allclose(body_box(to_canonical(body))[1], (4.5, 1.5, 1.8))
    # A shoulder along the whole length is body, not mirror.
    wide = trimesh.creation.box(extents=[4.5, 0.3, 2.0])
    wide.apply_translation([0.0, -1.0, 0.0])
    assert np.isclose(body_box(to_canonical(trimesh.util.concatenate([body, wide])))[1][2], 2.0)


@pytest.mark.skipif(not APOLLOSCAPE_DIR.is_dir(), reason="ApolloScape models not present")
def test_apolloscape_mirrors_found():
    recs = apolloscape_manifest()
    extra = np.array([r.width_mirrors - r.dims_lhw[2] for r in recs])
    # Mirrors add 0.1-0.36 m to most real cars (KITTI widths exclude them); a few models have none.
    assert np.median(extra) > 0.15 and (extra > 0.05).mean() > 0.8 and extra.max() < 0.4


def test_bad_manifest_header_and_missing_file(tmp_path):
    p = tmp_path / "h.csv"
    _write_rows(p, [["name", "source"], ["a"]])
    with pytest.raises(ShapeSpaceError, match=r"h\.csv:1: header"):
        read_manifest(p)
    with pytest.raises(ShapeSpaceError, match="cannot read manifest"):
        read_manifest(tmp_path / "nope.csv")


def test_record_validates():
    with pytest.raises(ShapeSpaceError, match="car_class"):
        _record(car_class="van")
    with pytest.raises(ShapeSpaceError, match="dims_lhw"):
        _record(dims_lhw=(4.0, 0.0, 1.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        _record().name = "x"


# ----------------------------------------------------------------------------- canonical frame


def _marker_car_native() -> trimesh.Trimesh:
    """A 'car' in Quaternius Realistic axes (cm, +z up, length along y, front at +y): a long
    box with a small cube on the front-left-top corner so the frame is fully identifiable."""
    body = trimesh.creation.box(extents=[180.0, 450.0, 140.0])  # x width, y length, z height
    body.apply_translation([0.0, 0.0, 70.0 + 20.0])  # sits 20 cm above the ground plane z = 0
    marker = trimesh.creation.box(extents=[10.0, 10.0, 10.0])
    # Front (+y), car's left, top. With +z up and +y forward the left is -x (z x y = -x).
    marker.apply_translation([-80.0, 220.0, 160.0 + 5.0])
    return trimesh.util.concatenate([body, marker])


def test_to_canonical_axes_units_origin():
    m = to_canonical(_marker_car_native(), units="cm", up_axis="+z", length_axis="y", forward_sign=1)
    lo, hi = m.bounds
    assert np.allclose(m.extents, [4.5, 1.5, 1.8])  # (l, h, w) along x, y, z; 1.5 = 1.4 + marker
    assert np.isclose(hi[1], 0.0) and np.isclose(lo[0], -hi[0]) and np.isclose(lo[2], -hi[2])
    marker = m.vertices[-8:].mean(axis=0)
    assert marker[0] > 2.0  # front at +x
    assert marker[1] < -1.4  # top is -y
    assert marker[2] > 0.7  # the car's left is +z
    # A proper rotation keeps the winding: volume stays positive.
    assert m.volume > 0


def test_to_canonical_rejects_bad_frames():
    box = trimesh.creation.box()
    with pytest.raises(ShapeSpaceError, match="up_axis"):
        to_canonical(box, up_axis="z+")
    with pytest.raises(ShapeSpaceError, match="cannot be the up axis"):
        to_canonical(box, up_axis="+z", length_axis="z")
    with pytest.raises(ShapeSpaceError, match="units"):
        to_canonical(box, units="ft")
    with pytest.raises(ShapeSpaceError, match="forward_sign"):
        to_canonical(box, forward_sign=0)


@pytest.mark.parametrize("ext", ["ply", "glb", "obj"])
def test_load_mesh_formats_round_trip(tmp_path, ext):
    _, car = parametric_asset("car", 0)
    # Write it in glTF axes (+y up, +z forward), millimetres: canonical (x, y, z) -> (-z, -y, x).
    native = car.copy()
    native.vertices = np.column_stack([-car.vertices[:, 2], -car.vertices[:, 1], car.vertices[:, 0]]) * 1000.0
    path = tmp_path / f"car.{ext}"
    native.export(path)
    back = load_mesh(path, units="mm", up_axis="+y", length_axis="z", forward_sign=1)
    assert len(back.faces) == len(car.faces)
    assert np.allclose(np.sort(back.vertices, axis=0), np.sort(car.vertices, axis=0), atol=1e-4)


def test_load_mesh_errors(tmp_path):
    with pytest.raises(ShapeSpaceError, match="no such mesh file"):
        load_mesh(tmp_path / "missing.obj")
    bad = tmp_path / "bad.ply"
    bad.write_text("this is not a ply file\n")
    with pytest.raises(ShapeSpaceError, match="bad.ply"):
        load_mesh(bad)


# ----------------------------------------------------------------------------- bundled CC0 cars


def test_quaternius_bundle_and_licence():
    recs = read_manifest(QUATERNIUS_MANIFEST)
    assert len(recs) == 8
    assert (QUATERNIUS_DIR / "LICENSE_Quaternius.txt").read_text().count("CC0 1.0") >= 1
    for rec in recs:
        f = REPO_ROOT / rec.path
        assert f.is_file() and f.stat().st_size < 500_000, rec.path
        assert rec.licence.startswith("CC0-1.0")
        mesh = load_asset(rec)
        # The box is the body's: l and h are the mesh's, w leaves out the mirrors.
        l, h, w = rec.dims_lhw
        assert np.allclose(mesh.extents, (l, h, rec.width_mirrors), atol=2e-3), rec.name
        assert 0.05 < rec.width_mirrors - w < 0.2, rec.name  # all 8 have mirrors (measured 0.07-0.15 m)
        assert np.isclose(mesh.bounds[1, 1], 0.0) and np.isclose(mesh.bounds[:, 0].sum(), 0.0)
        assert abs(mesh.bounds[:, 2].sum()) < 0.02  # centred on the body; mirrors nearly symmetric
        assert 3.0 < rec.dims_lhw[0] < 4.6 and 1.0 < rec.dims_lhw[1] < 1.8, rec.name


def test_quaternius_front_is_plus_x():
    """The known asset check: the Headlights material is at the front (+x), TailLights at the rear."""
    recs = read_manifest(QUATERNIUS_MANIFEST)
    for rec in recs:
        scene = trimesh.load(REPO_ROOT / rec.path, process=False)
        lights = {}
        for g in scene.geometry.values():
            name = getattr(getattr(g.visual, "material", None), "name", None)
            if name in ("Headlights", "TailLights"):
                lights[name] = g.vertices
        # Canonicalise the lights with the same frame as the whole mesh.
        mesh = load_asset(rec)
        whole = trimesh.load(REPO_ROOT / rec.path, force="mesh", process=False)
        head = to_canonical(
            trimesh.Trimesh(np.vstack([whole.vertices, lights["Headlights"]]), whole.faces, process=False),
            units=rec.units,
            up_axis=rec.up_axis,
            length_axis=rec.length_axis,
            forward_sign=rec.forward_sign,
        )
        head_x = head.vertices[len(whole.vertices) :, 0]
        tail = to_canonical(
            trimesh.Trimesh(np.vstack([whole.vertices, lights["TailLights"]]), whole.faces, process=False),
            units=rec.units,
            up_axis=rec.up_axis,
            length_axis=rec.length_axis,
            forward_sign=rec.forward_sign,
        )
        tail_x = tail.vertices[len(whole.vertices) :, 0]
        assert head_x.mean() > 0.3 * mesh.extents[0] and tail_x.mean() < -0.2 * mesh.extents[0], rec.name
        assert front_score(mesh) > 0, rec.name


def test_bundled_manifest_lists_cc0_and_parametric():
    recs = bundled_manifest()
    assert len(recs) == 8 + 100
    assert len({r.name for r in recs}) == len(recs)
    assert {r.car_class for r in recs} == set(CAR_CLASSES)
    par = [r for r in recs if r.path.startswith("parametric:")]
    assert len(par) == 100
    rec, mesh = parametric_asset("large_car", 5)
    assert rec in par and load_asset(rec).vertices.tobytes() == mesh.vertices.tobytes()
    with pytest.raises(ShapeSpaceError, match="bad parametric path"):
        load_asset(dataclasses.replace(rec, path="parametric:large_car/x"))


def test_no_apolloscape_file_is_in_the_repository():
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO_ROOT, capture_output=True, text=True).stdout.split()
    names = {p.name for p in APOLLOSCAPE_DIR.glob("*.json")} if APOLLOSCAPE_DIR.is_dir() else set()
    assert not [t for t in tracked if Path(t).name in names or "apolloscape" in t.lower() and t.endswith(".json")]


# ----------------------------------------------------------------------------- ApolloScape (when present)


def test_apolloscape_json_errors(tmp_path):
    p = tmp_path / "car.json"
    p.write_text(json.dumps({"car_type": "3x", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "faces": [[0, 1, 2]]}))
    with pytest.raises(ShapeSpaceError, match="1-based"):
        load_apolloscape_json(p)
    p.write_text(json.dumps({"vertices": [], "faces": []}))
    with pytest.raises(ShapeSpaceError, match="car_type"):
        load_apolloscape_json(p)
    p.write_text('{"car_type": "3x",\n "vertices": [1, 2,\n}')
    with pytest.raises(ShapeSpaceError, match=r"car\.json:3: invalid JSON"):
        load_apolloscape_json(p)


def _apollo_or_skip():
    if not APOLLOSCAPE_DIR.is_dir() or not any(APOLLOSCAPE_DIR.glob("*.json")):
        pytest.skip(f"ApolloScape cars not present at {APOLLOSCAPE_DIR}")


def test_apolloscape_import_when_present():
    _apollo_or_skip()
    shared = {}
    if SHARED_MANIFEST.is_file():
        for row in csv.DictReader(SHARED_MANIFEST.open()):
            shared[Path(row["file"]).name] = row
    files = sorted(APOLLOSCAPE_DIR.glob("*.json"))
    wrong_front = []
    for f in files:
        mesh = load_apolloscape_json(f)
        assert mesh.metadata["car_type"] in ("2x", "3x", "SUV")
        lo, hi = mesh.bounds
        assert np.isclose(hi[1], 0.0) and np.isclose(lo[0], -hi[0]) and np.isclose(lo[2], -hi[2])
        l, h, w = mesh.extents
        assert 3.3 < l < 5.8 and 1.2 < h < 2.0 and 1.5 < w < 2.5, (f.name, l, h, w)
        if f.name in shared:  # MANIFEST.csv: length along native z, height along y, width along x
            assert np.allclose(
                [l, h, w], [float(shared[f.name][k]) for k in ("length_m", "height_m", "width_m")], atol=0.01
            )
        if front_score(mesh) <= 0:
            wrong_front.append(f.name)
    assert len(wrong_front) <= 1, wrong_front  # measured: none of the 67 (all scores > 0.1)


def test_apolloscape_manifest_when_present():
    _apollo_or_skip()
    recs = apolloscape_manifest()
    assert len(recs) == len(list(APOLLOSCAPE_DIR.glob("*.json")))
    assert all(r.path.startswith("../shared/") and r.licence.startswith("UNCLEAR") for r in recs)
    by_type = {}
    for r in recs:
        by_type.setdefault(r.notes, set()).add(r.car_class)
    assert by_type["car_type=SUV"] == {"suv"}
    assert "suv" not in by_type.get("car_type=3x", set())
    mesh = load_asset(recs[0])
    l, h, w = recs[0].dims_lhw
    assert np.allclose(mesh.extents, (l, h, recs[0].width_mirrors), atol=1e-3)
    assert all(r.width_mirrors >= r.dims_lhw[2] for r in recs)
