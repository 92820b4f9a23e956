"""ShapeSpace: one pickle-free file, round trips, slerp / cap sampling, the bundled space."""

import zipfile

import numpy as np
import pytest

from augkit.errors import EmptyIsosurfaceError, ShapeSpaceError
from augkit.shape.autoencoder import AutoencoderConfig
from augkit.shape.mesh import ground_contact, largest_component_fraction
from augkit.shape.space import (
    FORMAT_VERSION,
    ShapeSpace,
    build_space,
    bundled_space_path,
    sample_cap,
    sample_sphere,
    slerp,
)

from ._space_helpers import SMALL_GRID, car_family


@pytest.fixture(scope="module")
def tiny_space():
    t, n, c, d = car_family(SMALL_GRID, n=8)
    return build_space(t, n, c, d, SMALL_GRID, AutoencoderConfig(steps=5, batch_size=8), seed=1, progress=False)


def test_build_contents(tiny_space):
    s = tiny_space
    assert s.latents.shape == (8, 6)
    np.testing.assert_allclose(np.linalg.norm(s.latents, axis=1), 1.0, rtol=1e-6)
    assert list(s.medians) == ["small_car", "car", "large_car", "suv", "all"]
    for m in s.medians.values():
        assert np.linalg.norm(m) == pytest.approx(1.0)
    np.testing.assert_allclose(s.class_dims("suv"), [4.7, 1.75, 1.9])


def test_save_load_round_trip_without_pickle(tiny_space, tmp_path):
    p = tiny_space.save(tmp_path / "s.npz")
    assert not list(tmp_path.glob(".*"))  # no temporary left behind
    with np.load(p, allow_pickle=False) as z:  # would raise on any object array
        assert all(z[k].dtype != object for k in z.files)
        assert int(z["format_version"]) == FORMAT_VERSION == 2
    s = ShapeSpace.load(p)
    assert s.names == tiny_space.names and s.classes == tiny_space.classes and s.grid == tiny_space.grid
    assert s.config == tiny_space.config
    np.testing.assert_array_equal(s.latents, tiny_space.latents)
    z = sample_sphere(6, 3, np.random.default_rng(0))
    np.testing.assert_array_equal(s.decode_tsdf(z), tiny_space.decode_tsdf(z))
    t = car_family(SMALL_GRID, n=2, seed=9)[0]
    np.testing.assert_array_equal(s.encode(t), tiny_space.encode(t))


def test_load_errors_name_the_problem(tiny_space, tmp_path):
    with pytest.raises(ShapeSpaceError, match="no such shape space"):
        ShapeSpace.load(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip")
    with pytest.raises(ShapeSpaceError, match="not a shape space"):
        ShapeSpace.load(junk)
    p = tiny_space.save(tmp_path / "s.npz")
    with np.load(p) as z:
        a = {k: z[k] for k in z.files}
    np.savez(tmp_path / "v9.npz", **{**a, "format_version": np.array(9)})
    with pytest.raises(ShapeSpaceError, match="format version 9"):
        ShapeSpace.load(tmp_path / "v9.npz")
    np.savez(tmp_path / "v1.npz", **{**a, "format_version": np.array(1)})
    with pytest.raises(
        ShapeSpaceError, match=r"v1\.npz: shape space format version 1, .*only version 2.*mirrors.*rebuild it"
    ):
        ShapeSpace.load(tmp_path / "v1.npz")
    np.savez(tmp_path / "nolat.npz", **{k: v for k, v in a.items() if k != "latents"})
    with pytest.raises(ShapeSpaceError, match="missing latents"):
        ShapeSpace.load(tmp_path / "nolat.npz")
    np.savez(tmp_path / "noweights.npz", **{k: v for k, v in a.items() if not k.startswith("decoder/")})
    with pytest.raises(ShapeSpaceError, match="weights"):
        ShapeSpace.load(tmp_path / "noweights.npz").decode_tsdf(a["latents"][:1])
    with pytest.raises(ShapeSpaceError, match="no median 'van'"):
        tiny_space.median("van")


def test_slerp_endpoints_unit_norm_constant_speed():
    rng = np.random.default_rng(0)
    a, b = sample_sphere(6, 2, rng)
    path = slerp(a, b, np.linspace(0, 1, 21))
    np.testing.assert_allclose(path[0], a, atol=1e-12)
    np.testing.assert_allclose(path[-1], b, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(path, axis=1), 1.0)
    steps = np.arccos(np.clip(np.sum(path[1:] * path[:-1], axis=1), -1, 1))
    np.testing.assert_allclose(steps, np.arccos(a @ b) / 20, rtol=1e-6)
    with pytest.raises(ValueError, match="antipodal"):
        slerp(a, -a, [0.5])


def test_cap_samples_stay_in_the_cap_and_fill_it():
    rng = np.random.default_rng(0)
    c = sample_sphere(6, 1, rng)[0]
    x = sample_cap(c, 0.6, 4000, rng)
    ang = np.arccos(np.clip(x @ c, -1, 1))
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0)
    assert ang.max() <= 0.6 + 1e-9 and ang.max() > 0.58
    # Uniform on the cap: P(angle < t) = int_0^t sin^4 / int_0^0.6 sin^4 (d = 6).
    th = np.linspace(0, 0.6, 10001)
    f = np.sin(th) ** 4
    expected = np.trapezoid(f[th < 0.4], th[th < 0.4]) / np.trapezoid(f, th)
    assert (ang < 0.4).mean() == pytest.approx(expected, abs=0.03)
    # On the whole sphere, the cap test of a uniform sample agrees too.
    y = sample_sphere(6, 20000, rng)
    assert (y @ c > np.cos(np.pi / 2)).mean() == pytest.approx(0.5, abs=0.02)


def test_decode_mesh_and_empty_error(tiny_space):
    class AllOutside(ShapeSpace):
        def decode_tsdf(self, latents):
            return np.ones((1, *self.grid.shape), np.float32)

    s = AllOutside(
        **{
            k: getattr(tiny_space, k)
            for k in ("grid", "config", "names", "classes", "dims_lhw", "latents", "medians", "weights", "meta")
        }
    )
    with pytest.raises(EmptyIsosurfaceError, match="no zero crossing"):
        s.decode_mesh(tiny_space.medians["all"], (4.0, 1.5, 1.8))


def test_bundled_space_medians_decode_to_cars():
    s = ShapeSpace.load()  # shipped in the repository; rebuilt by `make shape-space`
    assert s.grid.shape == (64, 32, 32) and s.latent_dim == 6
    assert {"small_car", "car", "large_car", "suv", "all"} <= set(s.medians)
    assert len(s.names) == 108 and sum(n.startswith("quaternius_") for n in s.names) == 8
    # Real CAD cars weigh more than generated ones (they would be drowned out 8 to 100).
    assert s.asset_weights is not None and s.asset_weights[:8].min() > s.asset_weights[8:].max()
    assert not any("apollo" in n.lower() for n in s.names)  # never trained on licence-unclear models
    assert bundled_space_path().stat().st_size < 5_000_000
    with zipfile.ZipFile(bundled_space_path()) as z:
        assert all(not n.endswith(".pkl") for n in z.namelist())
    for name, z in s.medians.items():
        dims = s.class_dims(name)
        mesh = s.decode_mesh(z, dims)
        assert largest_component_fraction(mesh) >= 0.95, name
        np.testing.assert_allclose(mesh.extents[:2], dims[:2], rtol=0.05)
        # The width is the body's: mirrors may stick out of the box, by at most the grid's margin.
        assert dims[2] * 0.9 < mesh.extents[2] < dims[2] * (1 + 2 * s.grid.pad), name
        # Standing on the ground: the wheels reach the box bottom, with a gap under the body.
        gc = ground_contact(mesh, dims)
        assert gc["standing"] and gc["gap_m"] <= 0.02 and gc["clearance_m"] > 0.12, (name, gc)


def test_bundled_space_training_cars_stand_on_their_wheels():
    s = ShapeSpace.load()
    standing = [ground_contact(s.decode_mesh(z, dims), dims) for z, dims in zip(s.latents, s.dims_lhw)]
    assert all(g["standing"] for g in standing), [n for n, g in zip(s.names, standing) if not g["standing"]]
    assert max(g["gap_m"] for g in standing) <= 0.02


def test_fit_improves_on_the_encoder_and_is_deterministic(tiny_space):
    t = car_family(SMALL_GRID, n=3, seed=7)[0]
    z0 = tiny_space.encode(t)
    z1 = tiny_space.fit(t, steps=15)
    np.testing.assert_allclose(np.linalg.norm(z1, axis=1), 1.0, rtol=1e-6)
    err = [np.abs(tiny_space.decode_tsdf(z) - t).mean() for z in (z0, z1)]
    assert err[1] < err[0]
    assert tiny_space.fit(t, steps=15).tobytes() == z1.tobytes()


def test_only_the_autoencoder_needs_torch(tiny_space, tmp_path):
    import subprocess
    import sys

    p = tiny_space.save(tmp_path / "s.npz")
    code = (
        "import sys\n"
        "sys.modules['torch'] = None\n"
        "from augkit.shape import median, mesh, space\n"
        "from augkit.lab import pca_space\n"
        f"s = space.ShapeSpace.load({str(p)!r})\n"
        "print(len(s.names), s.latent_dim, s.cap()[1] > 0)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.split() == ["8", "6", "True"], r.stderr
