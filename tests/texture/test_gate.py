"""The quality fields of a mesh library and render's gate on them (issue 16, item 1).

Planted bugs these tests caught (each run once, then reverted): the gate comparing with ``>``
instead of ``>=`` (``--min-mesh-quality 0`` dropped the score-0 mesh); the resolution term's
ramp read the wrong way round (bad and good swapped: the 14 px/m car passed, the 21 px/m one
failed); ``source_figures`` taking ``fx / x`` instead of ``fy / z`` (texels_per_m off);
``MeshLibrary`` ignoring its ``min_quality`` (the render test: excluded meshes were drawn).
"""

import json
import shutil
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from tests.conftest import KITTI_ROOT
from tests.texture.fixtures import shape_records, write_shapes


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    from augkit.texture import extract_library

    d = tmp_path_factory.mktemp("gate")
    shapes = write_shapes(d / "SHAPES.jsonl", shape_records(KITTI_ROOT, ["000002", "000004"]))
    res = extract_library(KITTI_ROOT, shapes, d / "MESHLIB", progress=False)
    return d / "MESHLIB", res


def test_quality_fields_are_written_and_read_back(graded):
    from augkit.formats.quality import grade
    from augkit.kitti import load_frame
    from augkit.texture import read_index

    lib, res = graded
    idx = read_index(lib)
    assert idx == res.entries and len(idx) == 3
    for e in idx:
        f = load_frame(KITTI_ROOT, e["frame"], velodyne=False)
        k = e["label_index"]
        # Independent of the code: focal length over depth, and the label file's own values.
        assert e["texels_per_m"] == pytest.approx(f.calib.P2[1, 1] / f.labels.location[k, 2], rel=1e-4)
        assert e["truncation_label"] == pytest.approx(float(f.labels.truncated[k]))
        assert e["occlusion_label"] == int(f.labels.occluded[k])
        # The projected box height is about fy * h / z (a box seen from a few metres above).
        h = f.labels.dims_hwl[k, 0]
        assert e["height_px"] == pytest.approx(f.calib.P2[1, 1] * h / f.labels.location[k, 2], rel=0.25)
        for key in ("truncation", "occluded", "contamination"):
            assert 0.0 <= e[key] <= 1.0
        assert e["fit"] == {"mask_iou": None, "points_to_surface_m": None, "ok": True}
        x0, y0, x1, y1 = e["texture_crop"]
        assert 0 <= x0 < x1 <= f.image_size[0] and 0 <= y0 < y1 <= f.image_size[1] and e["texture_wh"][1] >= y1 - y0
        # The verdict is the grading of the record's own figures (what a reader can recompute).
        assert e["quality"] == grade(e)
        assert set(e["quality"]["terms"]) == {
            "resolution",
            "truncation",
            "occlusion",
            "seen",
            "contamination",
            "fit_ok",
        }


def test_gate_excludes_low_quality_and_zero_keeps_all(graded, tmp_path):
    from augkit.augment.meshlib import MeshLibrary
    from augkit.texture import read_index

    lib, _ = graded
    idx = read_index(lib)
    tpm = {(e["frame"], e["label_index"]): e["texels_per_m"] for e in idx}
    # The three bundled cars are 34-54 m away: 21.0, 18.9 and 14.1 px/m against the 20 px/m
    # threshold of the default gate.
    assert sorted(round(v, 1) for v in tpm.values()) == [14.1, 18.9, 21.0]
    gated = MeshLibrary(lib, 0.5)
    kept = {r.file for r in gated.records}
    assert kept == {e["file"] for e in idx if e["texels_per_m"] >= 20.0} and len(kept) == 1
    assert [why.split(" (")[1].startswith("resolution") for _, _, why in gated.excluded] == [True, True]
    assert len(MeshLibrary(lib, 0.0).records) == 3
    # A mesh graded 0 is still drawn at --min-mesh-quality 0.
    d = tmp_path / "lib0"
    shutil.copytree(lib, d)
    recs = [json.loads(s) for s in (d / "index.jsonl").read_text().splitlines()]
    recs[0]["quality"] = {"score": 0.0, "terms": {"resolution": 0.0}}
    (d / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    assert len(MeshLibrary(d, 0.0).records) == 3
    assert d.joinpath("meshes").is_dir() and recs[0]["file"] not in {r.file for r in MeshLibrary(d, 0.01).records}


def test_gate_on_old_and_bad_indexes(graded, tmp_path):
    from augkit.augment.meshlib import MeshLibrary
    from augkit.errors import MeshLibraryError

    lib, _ = graded
    d = tmp_path / "old"
    shutil.copytree(lib, d)
    recs = [json.loads(s) for s in (d / "index.jsonl").read_text().splitlines()]
    old = [{k: v for k, v in r.items() if k != "quality"} for r in recs]
    (d / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in old))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the library itself is silent: the CLI prints the line
        old_lib = MeshLibrary(d, 0.5)
        assert len(old_lib.records) == 3 and old_lib.n_ungraded == 3  # ungraded: passes
        assert "3 of 3 meshes have no quality verdict" in old_lib.ungraded_message()
        assert MeshLibrary(d, 0.0).ungraded_message() == ""  # no gate, nothing to say
        assert MeshLibrary(lib, 0.5).ungraded_message() == ""
    bad = [dict(r, quality="good") for r in recs]
    (d / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in bad))
    with pytest.raises(MeshLibraryError, match=r"index.jsonl:1: 'quality' must be an object"):
        MeshLibrary(d, 0.5)
    with pytest.raises(MeshLibraryError, match=r"no mesh passes --min-mesh-quality 0.99 \(3 excluded; line 1"):
        MeshLibrary(lib, 0.99)


def test_render_cli_min_mesh_quality_option(graded, tmp_path):
    """--min-mesh-quality: bad values are one line, exit 2; every excluded mesh fails the run at
    the start with the reason, nothing written."""
    from cli.main import augkit

    lib, _ = graded
    out = tmp_path / "out"
    r = CliRunner().invoke(
        augkit,
        ["render", "--kitti", str(KITTI_ROOT), "--meshes", str(lib), "--out", str(out), "--min-mesh-quality", "1.5"],
    )
    assert r.exit_code == 2 and "--min-mesh-quality" in r.output
    r = CliRunner().invoke(
        augkit,
        ["render", "--kitti", str(KITTI_ROOT), "--meshes", str(lib), "--out", str(out), "--min-mesh-quality", "0.99"],
    )
    assert r.exit_code == 2 and "no mesh passes --min-mesh-quality 0.99" in r.output
    assert not (out / "training").exists()


def test_render_config_records_the_gate():
    from augkit.augment import AugmentConfig

    assert AugmentConfig().min_mesh_quality == 0.5
    with pytest.raises(ValueError, match="min_mesh_quality"):
        AugmentConfig(min_mesh_quality=-0.1)
    np.testing.assert_equal(AugmentConfig(min_mesh_quality=0.0).min_mesh_quality, 0.0)


@pytest.mark.render
def test_render_draws_only_meshes_that_pass_and_records_the_gate(graded, tmp_path):
    """A real render (augkit.render) of the bundled frames: with the default gate every inserted
    car comes from the one mesh that passes, render_config.json names the two left out and why;
    --min-mesh-quality 0 leaves none out."""
    try:
        from augkit.render import get_renderer

        get_renderer(1242, 375)
    except Exception as e:  # noqa: BLE001 — no offscreen GL on this machine
        pytest.skip(f"no offscreen GL: {e}")
    from augkit.augment import AugmentConfig, render_dataset
    from augkit.texture import read_index

    lib, _ = graded
    passing = {e["file"] for e in read_index(lib) if e["quality"]["score"] >= 0.5}
    frames = ["000002", "000004", "000008"]
    cars, cfgs = {}, {}
    for q in (0.5, 0.0):
        out = tmp_path / f"q{q}"
        render_dataset(
            KITTI_ROOT, lib, out, cfg=AugmentConfig(num_cars=3, min_mesh_quality=q), frames=frames, progress=False
        )
        cars[q] = [
            c["mesh"] for line in (out / "manifest.jsonl").read_text().splitlines() for c in json.loads(line)["cars"]
        ]
        cfgs[q] = json.loads((out / "render_config.json").read_text())
    assert cars[0.5] and set(cars[0.5]) == passing
    assert cfgs[0.5]["config"]["min_mesh_quality"] == 0.5 and len(cfgs[0.5]["meshes_excluded"]) == 2
    assert all("resolution" in s for s in cfgs[0.5]["meshes_excluded"])
    assert cfgs[0.0]["meshes_excluded"] == [] and cars[0.0]
    assert len(set(cars[0.0])) > 1  # the others are drawn again


def test_manifest_mesh_index_is_the_index_jsonl_position(graded, tmp_path):
    """A placed car's ``mesh_index`` (manifest) is its record's position in index.jsonl, also
    when the gate leaves earlier records out: consumers read ``index[mesh_index]`` and
    ``MeshLibrary(lib).mesh(mesh_index)`` (bench_render, bench_render_labels). The old code
    wrote the position in the gated library: with the first record gated out, every car
    pointed at the record before its own (11 of 13 cars of a default bundled render)."""
    from augkit.augment.meshlib import MeshLibrary
    from augkit.kitti import load_frame
    from augkit.placement import GroundPlane, make_placement

    lib, _ = graded
    d = tmp_path / "lib"
    shutil.copytree(lib, d)
    recs = [json.loads(s) for s in (d / "index.jsonl").read_text().splitlines()]
    for r, score in zip(recs, (0.0, 1.0, 1.0)):
        r["quality"] = {"score": score, "terms": {}}
    (d / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    gated = MeshLibrary(d, 0.5)
    assert [r.file for r in gated.records] == [recs[1]["file"], recs[2]["file"]]
    f = load_frame(KITTI_ROOT, "000004", velodyne=False)
    ground = GroundPlane((0.0, -1.0, 0.0), 1.65, "height")
    for i in range(len(gated)):
        j = make_placement(gated.choice(i), 0.0, 20.0, -1.57, ground, f.calib.P2, f.image_size).to_json()
        assert recs[j["mesh_index"]]["file"] == j["mesh"], (i, j["mesh_index"], j["mesh"])
        ungated = MeshLibrary(d, 0.0)
        assert ungated.records[j["mesh_index"]].file == j["mesh"]
