"""extract-meshes on the bundled KITTI frames: the library format, resume, bytes, bad input, the CLI."""

import json
import re
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import augkit
from tests.conftest import KITTI_ROOT
from tests.texture.fixtures import shape_records, write_shapes

INDEX_KEYS = {
    "file",
    "frame",
    "label_index",
    "class",
    "dims_lhw",
    "box",
    "alpha",
    "allo_quat_wxyz",
    "distance_m",
    "latent",
    "space_sha256",
    "coverage",
    "n_faces",
    "height_px",
    "texels_per_m",
    "truncation_label",
    "occlusion_label",
    "truncation",
    "occluded",
    "contamination",
    "texture_crop",
    "fit",
    "quality",
}


@pytest.fixture(scope="module")
def records():
    return shape_records(KITTI_ROOT, ["000002", "000004"])


@pytest.fixture(scope="module")
def library(tmp_path_factory, records):
    from augkit.texture import extract_library

    d = tmp_path_factory.mktemp("lib")
    shapes = write_shapes(d / "SHAPES.jsonl", records)
    res = extract_library(KITTI_ROOT, shapes, d / "MESHLIB", progress=False)
    return d, shapes, res


def test_index_follows_the_contract(library, records):
    from augkit.geometry import box_center, ego_to_allo, quat_to_matrix, yaw_to_matrix
    from augkit.texture import read_index

    d, _, res = library
    idx = read_index(d / "MESHLIB" / "index.jsonl")
    assert len(idx) == len(records) == 3 and not res.errors
    assert [(e["frame"], e["label_index"]) for e in idx] == [(r["frame"], r["label_index"]) for r in records]
    lines = (d / "MESHLIB" / "index.jsonl").read_text().splitlines()
    for line, e, r in zip(lines, idx, records):
        assert INDEX_KEYS <= set(e)
        assert line == json.dumps(e, sort_keys=True, ensure_ascii=False)  # keys sorted
        assert e["file"] == f"meshes/{r['frame']}_{r['label_index']}.glb"
        assert e["box"] == r["box"] and e["dims_lhw"] == r["dims_lhw"] and e["latent"] == r["latent"]
        assert e["space_sha256"] == r["space_sha256"] and e["class"] == "Car"
        x, y, z, h, w, l, ry = e["box"]
        assert e["alpha"] == pytest.approx(np.arctan2(np.sin(ry - np.arctan2(x, z)), np.cos(ry - np.arctan2(x, z))))
        c = box_center(np.array(e["box"]))
        assert e["distance_m"] == pytest.approx(np.linalg.norm(c))
        R_allo = quat_to_matrix(np.array(e["allo_quat_wxyz"]))
        assert np.allclose(R_allo, ego_to_allo(yaw_to_matrix(ry), c), atol=1e-9)
        cov = e["coverage"]
        assert set(cov) == {"seen", "mirrored", "filled"} and sum(cov.values()) == pytest.approx(1.0, abs=1e-5)
        assert cov["seen"] > 0.1


def test_glb_opens_with_texture_in_the_object_frame(library):
    import trimesh

    from augkit.texture import read_index

    d, _, _ = library
    for e in read_index(d / "MESHLIB"):
        m = trimesh.load(d / "MESHLIB" / e["file"], force="mesh")
        assert m.visual.kind == "texture" and m.visual.uv is not None
        tex = np.asarray(m.visual.material.baseColorTexture)
        assert tex.ndim == 3 and tex.shape[0] > 4 and tex.dtype == np.uint8
        assert len(m.faces) == e["n_faces"]
        l, h, w = e["dims_lhw"]
        lo, hi = m.bounds
        # The object frame: x forward (length), y down (height, bottom at 0), z left (width).
        assert np.all(lo >= np.array([-l / 2, -h, -w / 2]) - 0.05) and np.all(
            hi <= np.array([l / 2, 0.0, w / 2]) + 0.05
        )
        assert hi[0] - lo[0] > 0.9 * l and hi[2] - lo[2] > 0.85 * w


def test_rerender_matches_the_label_box_and_the_lidar(library):
    """The mesh re-rendered at its source pose against references from outside the library:
    KITTI's 2D label box (the drawn silhouette's box must match it: IoU > 0.7 for an
    unoccluded car; measured 0.81 and 0.82 on 000004's two) and the car's own LIDAR points
    (those inside its label 3D box, ground returns left out, must project onto the drawn
    silhouette: > 85 %; measured 97 % and 92 %).
    The old test compared the silhouette with itself (IoU 1 by construction). Planted error
    this catches, run below: the mesh posed with the label's y as the box centre instead of
    its bottom (the silhouette half a car too high: IoU 0.30-0.31, 4-17 % of the points)."""
    import cv2

    from augkit.geometry import points_in_boxes
    from augkit.kitti import load_frame
    from augkit.texture import read_index
    from augkit.texture.quality import psnr, reproduce_frame

    d, _, _ = library
    f = load_frame(KITTI_ROOT, "000004")
    entries = [e for e in read_index(d / "MESHLIB") if e["frame"] == "000004"]
    pts = f.calib.velo_to_rect(f.points_velo[:, :3])
    W, H = f.image_size

    def scores(entries):
        out = []
        for r in reproduce_frame(entries, d / "MESHLIB", f):
            k = r["label_index"]
            drawn = r["rgb"].any(2) | r["visible"]
            ys, xs = np.nonzero(drawn)
            box = np.array([xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5])
            lab = f.labels.bbox[k]
            ix = max(0.0, min(box[2], lab[2]) - max(box[0], lab[0])) * max(
                0.0, min(box[3], lab[3]) - max(box[1], lab[1])
            )
            iou = ix / ((box[2] - box[0]) * (box[3] - box[1]) + (lab[2] - lab[0]) * (lab[3] - lab[1]) - ix)
            b = f.labels.boxes[k]
            inside = pts[points_in_boxes(pts, b) & (pts[:, 1] < b[1] - 0.2)]  # y down: 0.2 m above the box bottom
            uv = inside @ f.calib.P2[:, :3].T + f.calib.P2[:, 3]
            u, v = np.round(uv[:, 0] / uv[:, 2]).astype(int), np.round(uv[:, 1] / uv[:, 2]).astype(int)
            ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
            assert ok.sum() >= 20  # 000004's cars are 38 m and 51 m away
            out.append((k, iou, float(drawn[v[ok], u[ok]].mean()), r))
        return out

    got = scores(entries)
    assert len(got) == 2
    for k, iou, on_car, r in got:
        assert f.labels.occluded[k] == 0 and f.labels.truncated[k] == 0
        assert iou > 0.7 and on_car > 0.85, (k, iou, on_car)
        # Round trip only (not a texture figure: the texture was taken from these pixels):
        # away from the outline the re-render is the image's own pixels.
        inner = cv2.erode(r["visible"].astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
        assert r["n_px"] > 300 and psnr(r["rgb"][inner], f.image[inner]) > 25.0
    centred = [{**e, "box": [e["box"][0], e["box"][1] - e["box"][3] / 2, *e["box"][2:]]} for e in entries]
    for k, iou, on_car, _ in scores(centred):
        assert iou < 0.7 or on_car < 0.85, (k, iou, on_car)


def test_resume_and_same_bytes(library, tmp_path):
    from augkit.texture import extract_library

    d, shapes, first = library
    again = extract_library(KITTI_ROOT, shapes, d / "MESHLIB", progress=False)
    assert again.n_reused == 3 and again.entries == first.entries
    fresh = extract_library(KITTI_ROOT, shapes, tmp_path / "other", progress=False)
    assert fresh.n_reused == 0
    a, b = d / "MESHLIB", tmp_path / "other"
    assert (a / "index.jsonl").read_bytes() == (b / "index.jsonl").read_bytes()
    for e in first.entries:
        assert (a / e["file"]).read_bytes() == (b / e["file"]).read_bytes()
    # A changed record (another latent) is recomputed, the others are reused.
    recs = [json.loads(s) for s in shapes.read_text().splitlines()]
    from augkit.shape.space import ShapeSpace

    recs[0]["latent"] = [float(v) for v in ShapeSpace.load().median("car")]
    write_shapes(tmp_path / "S2.jsonl", recs)
    third = extract_library(KITTI_ROOT, tmp_path / "S2.jsonl", b, progress=False)
    # 000002 has one car: its record changed; 000004's two records are untouched.
    assert third.n_reused == 2


def _bad_root(tmp_path):
    root = tmp_path / "kitti" / "training"
    for sub, ext in (("image_2", "png"), ("calib", "txt"), ("label_2", "txt"), ("velodyne", "bin")):
        (root / sub).mkdir(parents=True)
        for fid in ("000001", "000002"):
            shutil.copy(KITTI_ROOT / "training" / sub / f"{fid}.{ext}", root / sub / f"{fid}.{ext}")
    (root / "image_2" / "000001.png").unlink()  # a frame without an image
    return tmp_path / "kitti"


def test_cli_bad_records_one_line_each_rest_written(tmp_path, records):
    root = _bad_root(tmp_path)
    good = dict(records[0])  # 000002, label 1
    missing_frame = dict(good, frame="000123")
    d = len(good["latent"])
    short_latent = dict(
        good,
        latent=good["latent"][:-1],
        label_index=0,
        box=[3.23, 1.59, 8.55, 1.63, 1.48, 2.37, -1.47],
        dims_lhw=[2.37, 1.63, 1.48],
    )
    out_of_range = dict(good, label_index=9)
    no_image = shape_records(KITTI_ROOT, ["000001"])[0]
    lines = [json.dumps(r, sort_keys=True) for r in (good, missing_frame, short_latent, out_of_range, no_image)]
    lines.append("{not json")
    nan_latent = json.dumps(
        dict(good, label_index=0, box=short_latent["box"], dims_lhw=short_latent["dims_lhw"]), sort_keys=True
    )
    lines.append(nan_latent.replace('"latent": [', '"latent": [NaN, ', 1))
    lines.append(
        json.dumps(dict(good, box=[b + (0.5 if i == 2 else 0) for i, b in enumerate(good["box"])]), sort_keys=True)
    )
    shapes = tmp_path / "SHAPES.jsonl"
    shapes.write_text("\n".join(lines) + "\n")
    out = tmp_path / "LIB"
    r = CliRunner().invoke(augkit, ["extract-meshes", "--kitti", str(root), "--shapes", str(shapes), "--out", str(out)])
    assert r.exit_code == 0, r.output
    # (the progress bar shares stderr: take each message from its start)
    err = re.findall(r"augkit: skipped [^\n\r]*", r.stderr)
    assert len(err) == 7, r.stderr
    text = "\n".join(err)
    assert f"{shapes}:2 (frame 000123, label 1): frame 000123 is not in" in text
    assert f"{shapes}:3 (frame 000002, label 0): latent has {d - 1} values, the shape space" in text
    assert f"{shapes}:4 (frame 000002, label 9): label_index 9 is out of range:" in text and "has 2 lines" in text
    assert (
        f"{shapes}:5 (frame 000001, label 1): frame 000001 cannot be loaded:" in text and "image_2/000001.png" in text
    )
    assert f"{shapes}:6: not JSON" in text
    assert f"{shapes}:7 (frame 000002): latent has a non-finite value" in text
    assert f"{shapes}:8 (frame 000002, label 1): a second record of this instance (the first is line 1)" in text
    idx = [json.loads(s) for s in (out / "index.jsonl").read_text().splitlines()]
    assert [(e["frame"], e["label_index"]) for e in idx] == [("000002", 1)]
    assert (out / "meshes" / "000002_1.glb").is_file()
    assert "1 meshes" in r.stdout and "7 records skipped" in r.stdout


def test_cli_exit_2_when_nothing_could_be_written(tmp_path, records):
    root = _bad_root(tmp_path)
    bad = dict(records[0], label_index=7)
    moved = dict(records[0], box=[b + (0.5 if i == 2 else 0.0) for i, b in enumerate(records[0]["box"])])
    misc = dict(bad, label_index=0, box=[3.23, 1.59, 8.55, 1.63, 1.48, 2.37, -1.47], dims_lhw=[2.37, 1.63, 1.48])
    shapes = write_shapes(tmp_path / "SHAPES.jsonl", [bad, dict(misc, space_sha256="0123456789abcdef"), moved])
    out = tmp_path / "LIB"
    r = CliRunner().invoke(augkit, ["extract-meshes", "--kitti", str(root), "--shapes", str(shapes), "--out", str(out)])
    assert r.exit_code == 2
    assert "label_index 7 is out of range" in r.stderr
    assert "the latent lives in shape space '0123456789abcdef'" in r.stderr
    assert "is not the box of" in r.stderr and "labels changed since annotate-shapes?" in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert re.search(r"augkit: error: \S+LIB: no mesh could be written: 3 record\(s\) failed; first: ", last), last
    assert not (out / "index.jsonl").exists()
    # A missing SHAPES file, and one without any usable line: one line, exit 2.
    for path, msg in (
        (tmp_path / "nope.jsonl", "no such SHAPES file"),
        (write_shapes(tmp_path / "e.jsonl", []), "nothing to mesh"),
    ):
        r = CliRunner().invoke(
            augkit, ["extract-meshes", "--kitti", str(root), "--shapes", str(path), "--out", str(out)]
        )
        assert r.exit_code == 2 and msg in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_min_quality_selects(tmp_path, records):
    from augkit.errors import MeshLibraryError
    from augkit.texture import extract_library

    recs = [dict(r, quality={"ok": False, "reason": "few points"}) for r in records[:1]]
    shapes = write_shapes(tmp_path / "S.jsonl", recs)
    with pytest.raises(MeshLibraryError, match="no record with quality ok"):
        extract_library(KITTI_ROOT, shapes, tmp_path / "L", progress=False)
    res = extract_library(KITTI_ROOT, shapes, tmp_path / "L", min_quality="all", progress=False)
    assert len(res.entries) == 1


def test_frame_without_scan_uses_the_labels_only(tmp_path):
    from augkit.texture import extract_library
    from tests.conftest import KITTI_PARTIAL

    recs = shape_records(KITTI_PARTIAL, ["000007"])
    assert recs
    shapes = write_shapes(tmp_path / "S.jsonl", recs)
    res = extract_library(KITTI_PARTIAL, shapes, tmp_path / "L", progress=False)
    assert len(res.entries) == len(recs) and not res.errors
    assert {e["occluders"] for e in res.entries} == {"labels"}


def test_texture_imports_no_gl():
    """augkit.texture draws its own z-buffer: it never imports OpenGL or pyrender (STYLE.md layering)."""
    import subprocess
    import sys

    from tests.conftest import REPO

    code = (
        "import sys\n"
        "for m in ('pyrender', 'OpenGL'):\n"
        "    sys.modules[m] = None\n"
        "import augkit.texture, augkit.texture.library, augkit.texture.sheet, augkit.texture.quality\n"
        "from tests.texture.synthetic import ellipsoid_car, render_scene, P2\n"
        "import numpy as np\n"
        "V, F = ellipsoid_car(2); box = np.array([1.0, 1.6, 9.0, 1.5, 1.7, 4.0, 3.14])\n"
        "tm = augkit.texture.texture_mesh(V, F, box, render_scene(V, F, box), P2)\n"
        "print(round(sum(tm.coverage.values()), 6))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0 and r.stdout.strip() == "1.0", r.stderr


@pytest.mark.slow
def test_workers_give_the_same_bytes(library, tmp_path):
    from augkit.texture import extract_library

    d, shapes, first = library
    res = extract_library(KITTI_ROOT, shapes, tmp_path / "w2", workers=2, progress=False)
    assert res.entries == first.entries
    for e in first.entries:
        assert (tmp_path / "w2" / e["file"]).read_bytes() == (d / "MESHLIB" / e["file"]).read_bytes()


def test_masks_limit_the_seen_pixels_and_bad_masks_are_reported(tmp_path, records):
    from augkit.kitti import load_frame, write_mask
    from augkit.texture import extract_library

    f = load_frame(KITTI_ROOT, "000002", velodyne=False)
    W, H = f.image_size
    x1, y1, x2, y2 = f.labels.bbox[1]
    m = np.zeros((H, W), np.uint8)
    m[int(y1) : int(y2) + 1, int(x1) : int((x1 + x2) / 2)] = 2  # label line 1: the left half of its box
    masks = tmp_path / "masks"
    write_mask(masks / "000002.png", m)
    write_mask(masks / "000004.png", np.zeros((10, 10), np.uint8))  # wrong size
    shapes = write_shapes(tmp_path / "S.jsonl", records)
    plain = extract_library(KITTI_ROOT, shapes, tmp_path / "L0", progress=False)
    errs = []
    res = extract_library(KITTI_ROOT, shapes, tmp_path / "L1", masks_dir=masks, progress=False, on_error=errs.append)
    assert [e["frame"] for e in res.entries] == ["000002"]
    assert res.entries[0]["occluders"] == "labels+lidar+mask"
    assert res.entries[0]["coverage"]["seen"] < 0.8 * plain.entries[0]["coverage"]["seen"]
    assert len(errs) == 2 and all("bad instance mask" in str(e) and "000004.png" in str(e) for e in errs)


def test_glb_is_valid_gltf_for_another_reader(library):
    """pygltflib (independent of trimesh) reads the file: one textured primitive, the unlit
    material, a clamp-to-edge sampler, accessors inside the binary buffer."""
    pygltflib = pytest.importorskip("pygltflib")
    from augkit.texture import read_index

    d, _, _ = library
    e = read_index(d / "MESHLIB")[0]
    g = pygltflib.GLTF2().load_binary(str(d / "MESHLIB" / e["file"]))
    assert g.asset.version == "2.0" and len(g.meshes) == 1 and len(g.meshes[0].primitives) == 1
    prim = g.meshes[0].primitives[0]
    assert prim.attributes.POSITION is not None and prim.attributes.TEXCOORD_0 is not None
    mat = g.materials[prim.material]
    assert "KHR_materials_unlit" in mat.extensions and "KHR_materials_unlit" in g.extensionsUsed
    tex = g.textures[mat.pbrMetallicRoughness.baseColorTexture.index]
    assert g.samplers[tex.sampler].wrapS == 33071 and g.samplers[tex.sampler].wrapT == 33071
    assert g.images[tex.source].mimeType == "image/png"
    blob = g.binary_blob()
    for acc in g.accessors:
        bv = g.bufferViews[acc.bufferView]
        assert bv.byteOffset + bv.byteLength <= len(blob)
    assert g.accessors[prim.indices].count == 3 * e["n_faces"]
