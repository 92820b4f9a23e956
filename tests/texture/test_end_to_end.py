"""annotate-shapes -> extract-meshes -> (pyrender) re-render, on a real bundled frame."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import augkit
from tests.conftest import KITTI_ROOT


@pytest.fixture(scope="module")
def real_library(tmp_path_factory):
    d = tmp_path_factory.mktemp("e2e")
    shapes = d / "SHAPES.jsonl"
    r = CliRunner().invoke(
        augkit, ["annotate-shapes", "--kitti", str(KITTI_ROOT), "--out", str(shapes), "--frames", "000002"]
    )
    assert r.exit_code == 0, r.output
    sheet = d / "sheet.png"
    r = CliRunner().invoke(
        augkit,
        [
            "extract-meshes",
            "--kitti",
            str(KITTI_ROOT),
            "--shapes",
            str(shapes),
            "--out",
            str(d / "LIB"),
            "--min-quality",
            "all",
            "--contact-sheet",
            str(sheet),
        ],
    )
    assert r.exit_code == 0, r.output
    return d, shapes, sheet


def test_annotated_car_becomes_a_textured_mesh(real_library):
    from augkit.kitti import load_frame
    from augkit.texture import read_index
    from augkit.texture.quality import reproduce_frame

    d, shapes, sheet = real_library
    recs = [json.loads(s) for s in shapes.read_text().splitlines()]
    idx = read_index(d / "LIB")
    assert [(e["frame"], e["label_index"]) for e in idx] == [(r["frame"], r["label_index"]) for r in recs]
    for e, r in zip(idx, recs):
        assert e["latent"] == r["latent"] and e["space_sha256"] == r["space_sha256"]
    f = load_frame(KITTI_ROOT, "000002")
    res = reproduce_frame(idx, d / "LIB", f)
    # The UVs are right: away from the outline (whose pixels the texture no longer takes, they
    # mix in the background) the re-render at the source pose gives the image's pixels.
    import cv2

    from augkit.texture.quality import psnr

    for x in res:
        inner = cv2.erode(x["visible"].astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
        assert inner.sum() > 50 and psnr(x["rgb"][inner], f.image[inner]) > 25.0
    import cv2

    img = cv2.imread(str(sheet))
    assert img is not None and img.shape[0] > 50 and img.std() > 10


@pytest.mark.render
def test_glb_renders_in_pyrender_like_the_cpu_raster(real_library):
    """The GLB through augkit.render (pyrender, the render stage's loader) gives the same picture
    as the CPU raster of the same file: frame, UV convention and texture survive the round trip."""
    import trimesh

    from augkit.errors import MissingDependencyError
    from augkit.kitti import load_frame
    from augkit.render import T_from_box, get_renderer  # an import error here is a bug: no skip
    from augkit.texture import read_index
    from augkit.texture.glb import read_glb
    from augkit.texture.quality import cpu_render_fn

    d, _, _ = real_library
    f = load_frame(KITTI_ROOT, "000002")
    W, H = f.image_size
    try:
        renderer = get_renderer(W, H)
    except MissingDependencyError as e:  # the one reason to skip: no offscreen GL backend here
        pytest.skip(f"no offscreen GL: {e}")
    for e in read_index(d / "LIB"):
        path = d / "LIB" / e["file"]
        box = np.array(e["box"])
        layers = renderer.render([(trimesh.load(path, force="mesh"), T_from_box(box))], f.calib.P2)
        rgb_cpu, depth_cpu = cpu_render_fn(read_glb(path), box, f.calib.P2, f.image_size)
        a, b = layers.mask, depth_cpu > 0
        assert (a & b).sum() / (a | b).sum() > 0.97
        both = a & b
        # (at silhouette edges another triangle may win a pixel: compare the bulk)
        assert np.percentile(np.abs(layers.depth[both] - depth_cpu[both]), 99) < 0.01
        err = np.abs(layers.color[both].astype(float) - rgb_cpu[both]).mean()
        assert err < 4.0, err
