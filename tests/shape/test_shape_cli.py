"""``augkit shape-space build | show | decode`` end to end on a tiny space; bad input is one line + exit 2."""

import numpy as np
import pytest
from click.testing import CliRunner

from augkit.shape.space import ShapeSpace
from cli.main import augkit


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 4-asset manifest (one parametric car per class) and a space built from it for 3 steps."""
    from augkit.shape.assets import write_manifest
    from augkit.shape.parametric import sample_family

    d = tmp_path_factory.mktemp("cli")
    write_manifest([r for r, _ in sample_family(1, seed=0)], d / "manifest.csv")
    res = CliRunner().invoke(
        augkit,
        [
            "shape-space",
            "build",
            "--models",
            str(d),
            "--out",
            str(d / "tiny.npz"),
            "--grid",
            "32x16x16",
            "--steps",
            "3",
            "--batch-size",
            "4",
        ],
    )
    assert res.exit_code == 0, res.output
    return d, res


def test_build_writes_a_loadable_space(tiny):
    d, res = tiny
    assert "4 assets (1 small_car, 1 car, 1 large_car, 1 suv), 6-D latent, grid 32x16x16" in res.stdout
    s = ShapeSpace.load(d / "tiny.npz")
    assert s.grid.shape == (32, 16, 16) and s.config.steps == 3
    assert s.names == ("parametric_small_car_00", "parametric_car_00", "parametric_large_car_00", "parametric_suv_00")
    assert len(s.medians) == 5
    np.testing.assert_allclose(np.linalg.norm(s.latents, axis=1), 1.0, rtol=1e-6)


def test_build_is_deterministic(tiny, tmp_path):
    d, _ = tiny
    res = CliRunner().invoke(
        augkit,
        [
            "shape-space",
            "build",
            "--models",
            str(d / "manifest.csv"),
            "--out",
            str(tmp_path / "again.npz"),
            "--grid",
            "32x16x16",
            "--steps",
            "3",
            "--batch-size",
            "4",
        ],
    )
    assert res.exit_code == 0, res.output
    a, b = ShapeSpace.load(d / "tiny.npz"), ShapeSpace.load(tmp_path / "again.npz")
    assert all(a.weights[k].tobytes() == b.weights[k].tobytes() for k in a.weights)
    assert a.latents.tobytes() == b.latents.tobytes()
    assert (d / "tiny.npz").read_bytes() == (tmp_path / "again.npz").read_bytes()  # same seed, same bytes


def test_show_writes_a_png(tiny, tmp_path):
    d, _ = tiny
    out = tmp_path / "fig" / "show.png"
    res = CliRunner().invoke(augkit, ["shape-space", "show", str(d / "tiny.npz"), "--out", str(out), "--steps", "3"])
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    assert "5 medians" in res.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["build", "--models", "/no/such/manifest.csv", "--out", "{tmp}/x.npz"], "no such manifest or folder"),
        (["build", "--models", "{tmp}", "--out", "{tmp}/x.npz"], "no manifest.csv"),
        (["show", "{tmp}/missing.npz", "--out", "{tmp}/x.png"], "no such shape space file"),
        (["show", "{tmp}/junk.npz", "--out", "{tmp}/x.png"], "not a shape space .npz"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
    (tmp_path / "junk.npz").write_text("junk")
    res = CliRunner().invoke(augkit, ["shape-space", *[a.format(tmp=tmp_path) for a in args]])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("augkit: error:") and message in lines[0], res.stderr
    assert "Traceback" not in res.output
    assert not (tmp_path / "x.npz").exists() and not (tmp_path / "x.png").exists()


def test_bad_grid_is_a_usage_error(tmp_path):
    res = CliRunner().invoke(augkit, ["shape-space", "build", "--grid", "30x16x16", "--out", str(tmp_path / "x.npz")])
    assert res.exit_code == 2 and "multiples of 16" in res.stderr
    assert not (tmp_path / "x.npz").exists()


def test_decode_writes_a_metric_mesh_in_the_object_frame(tiny, tmp_path):
    import trimesh

    d, _ = tiny
    out = tmp_path / "car.ply"
    res = CliRunner().invoke(
        augkit,
        ["shape-space", "decode", str(d / "tiny.npz"), "--median", "suv", "--dims", "4.6,1.7,1.9", "--out", str(out)],
    )
    assert res.exit_code == 0, res.output
    mesh = trimesh.load(out, process=False)
    s = ShapeSpace.load(d / "tiny.npz")
    ref = s.decode_mesh(s.median("suv"), (4.6, 1.7, 1.9))
    np.testing.assert_allclose(mesh.vertices, ref.vertices, atol=1e-6)
    lo, hi = mesh.bounds
    # Canonical object frame: box [-l/2, l/2] x [-h, 0] x [-w/2, w/2] (up to the grid margin).
    pad = s.grid.pad
    assert -2.3 - 4.6 * pad <= lo[0] and hi[0] <= 2.3 + 4.6 * pad and lo[1] >= -1.7 * (1 + pad) and hi[1] <= 1.7 * pad
    # A latent given by hand (any norm: it is projected onto the sphere) gives the same mesh as its unit vector.
    z = s.median("car")
    for text in (",".join(f"{v:.17g}" for v in z), ",".join(f"{3 * v:.17g}" for v in z)):
        out2 = tmp_path / "z.obj"
        res = CliRunner().invoke(
            augkit,
            [
                "shape-space",
                "decode",
                str(d / "tiny.npz"),
                "--latent",
                text,
                "--dims",
                "4.5,1.45,1.8",
                "--out",
                str(out2),
            ],
        )
        assert res.exit_code == 0, res.output
        assert len(trimesh.load(out2, process=False).faces) == len(s.decode_mesh(z, (4.5, 1.45, 1.8)).faces)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--latent", "1,0,0", "--dims", "4,1.5,1.8"], "--latent has 3 values, this shape space's latents have 6"),
        (["--latent", "1,0,0,0,0,nan", "--dims", "4,1.5,1.8"], "non-finite"),
        (["--latent", "0,0,0,0,0,0", "--dims", "4,1.5,1.8"], "zero vector"),
        (["--latent", "1,a,0,0,0,0", "--dims", "4,1.5,1.8"], "comma-separated numbers"),
        (["--median", "van", "--dims", "4,1.5,1.8"], "no median 'van'"),
        (["--dims", "4,1.5,1.8"], "exactly one of --latent"),
        (["--median", "car", "--latent", "1,0,0,0,0,0", "--dims", "4,1.5,1.8"], "exactly one of --latent"),
        (["--median", "car", "--dims", "4,1.5"], "--dims must be 3 positive lengths"),
        (["--median", "car", "--dims", "4,-1.5,1.8"], "--dims must be 3 positive lengths"),
        (["--median", "car", "--dims", "4,inf,1.8"], "--dims must be 3 positive lengths"),
    ],
)
def test_decode_bad_input_is_one_line_and_exit_2(tiny, tmp_path, args, message):
    d, _ = tiny
    out = tmp_path / "x.ply"
    res = CliRunner().invoke(augkit, ["shape-space", "decode", str(d / "tiny.npz"), *args, "--out", str(out)])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("augkit: error:") and message in lines[0], res.stderr
    assert not out.exists() and not list(tmp_path.iterdir())


def test_decode_unknown_format(tiny, tmp_path):
    d, _ = tiny
    res = CliRunner().invoke(
        augkit,
        [
            "shape-space",
            "decode",
            str(d / "tiny.npz"),
            "--median",
            "car",
            "--dims",
            "4,1.5,1.8",
            "--out",
            str(tmp_path / "x.fbx"),
        ],
    )
    assert res.exit_code == 2 and "unknown mesh format 'fbx'" in res.stderr
