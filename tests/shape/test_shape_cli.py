"""``augkit shape-space build | show`` end to end on a tiny space; bad input is one line + exit 2."""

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
    res = CliRunner().invoke(augkit, ["shape-space", "build", "--models", str(d), "--out", str(d / "tiny.npz"),
                                      "--grid", "32x16x16", "--steps", "3", "--batch-size", "4"])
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
    res = CliRunner().invoke(augkit, ["shape-space", "build", "--models", str(d / "manifest.csv"), "--out",
                                      str(tmp_path / "again.npz"), "--grid", "32x16x16", "--steps", "3",
                                      "--batch-size", "4"])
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


@pytest.mark.parametrize("args, message", [
    (["build", "--models", "/no/such/manifest.csv", "--out", "{tmp}/x.npz"], "no such manifest or folder"),
    (["build", "--models", "{tmp}", "--out", "{tmp}/x.npz"], "no manifest.csv"),
    (["show", "{tmp}/missing.npz", "--out", "{tmp}/x.png"], "no such shape space file"),
    (["show", "{tmp}/junk.npz", "--out", "{tmp}/x.png"], "not a shape space .npz"),
])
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
