"""tsdf_to_mesh: known answers (ellipsoid extents, area, volume), the index->metric mapping, errors."""

import numpy as np
import pytest
import trimesh

from augkit.errors import EmptyIsosurfaceError
from augkit.shape.grid import GridSpec
from augkit.shape.mesh import (
    chamfer_distance,
    largest_component_fraction,
    point_to_mesh_distance,
    tsdf_iou,
    tsdf_to_mesh,
)
from augkit.shape.tsdf import closest_point_on_triangles

GRID = GridSpec()
DIMS = np.array([4.0, 1.5, 1.8])  # l, h, w metres


def ellipsoid_tsdf(grid, centre_n=(0.0, 0.0, 0.0), radii_n=(0.5, 0.5, 0.5)):
    """Normalised-frame ellipsoid; its zero set is exact, values ~ signed distance near it."""
    p = (grid.points() - np.asarray(centre_n)) / np.asarray(radii_n)
    d = (np.linalg.norm(p, axis=1) - 1.0) * min(radii_n)
    return np.clip(d / grid.truncation, -1, 1).reshape(grid.shape).astype(np.float32)


def ellipsoid_area(a, b, c, n=1500):
    """Surface area of an ellipsoid by dense midpoint quadrature of |r_u x r_v| (reference)."""
    u = (np.arange(n) + 0.5) / n * np.pi
    v = (np.arange(2 * n) + 0.5) / (2 * n) * 2 * np.pi
    U, V = np.meshgrid(u, v, indexing="ij")
    su, cu, sv, cv = np.sin(U), np.cos(U), np.sin(V), np.cos(V)
    cross = np.stack([b * c * su**2 * cv, a * c * su**2 * sv, a * b * su * cu])
    return np.linalg.norm(cross, axis=0).sum() * (np.pi / n) * (np.pi / n)


def test_ellipsoid_fills_the_box_metric_extents_area_volume():
    mesh = tsdf_to_mesh(ellipsoid_tsdf(GRID), GRID, DIMS)
    l, h, w = DIMS
    lo, hi = mesh.bounds
    # The unit cube of the normalised frame is the box: x in [-l/2, l/2], y in [-h, 0], z in [-w/2, w/2].
    np.testing.assert_allclose(lo, [-l / 2, -h, -w / 2], atol=0.02)
    np.testing.assert_allclose(hi, [l / 2, 0.0, w / 2], atol=0.02)
    a, b, c = l / 2, h / 2, w / 2
    assert mesh.area == pytest.approx(ellipsoid_area(a, b, c), rel=0.03)
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * a * b * c, rel=0.03)  # > 0: outward normals
    assert mesh.is_watertight
    assert largest_component_fraction(mesh) == 1.0


def test_offset_sphere_lands_where_grid_formulas_put_it():
    grid = GridSpec((32, 16, 16), pad=0.2)
    centre_n = np.array([0.2, -0.1, 0.15])
    mesh = tsdf_to_mesh(ellipsoid_tsdf(grid, centre_n, (0.25, 0.3, 0.3)), grid, DIMS)
    l, h, w = DIMS
    expected = np.array([0.2 * l, -0.1 * h - h / 2, 0.15 * w])
    np.testing.assert_allclose(mesh.bounds.mean(axis=0), expected, atol=1e-3)  # a voxel is ~18 cm


def test_vertices_follow_index_to_normalised_exactly():
    # A field linear in x crosses zero on the plane n_x = 0.123 exactly; MC interpolation is exact there.
    grid = GridSpec((16, 8, 8))
    n = grid.points()
    tsdf = np.clip((n[:, 0] - 0.123), -1, 1).reshape(grid.shape).astype(np.float32)
    mesh = tsdf_to_mesh(tsdf, grid, DIMS)
    plane = np.abs(mesh.vertices[:, 0] - 0.123 * DIMS[0]) < 1e-5
    assert plane.sum() > 20
    # The padded border closes the box at the grid's outer edge, lo and the far end in y/z.
    assert mesh.vertices[:, 0].min() < 0.123 * DIMS[0]


@pytest.mark.parametrize("value", [0.7, -0.4])
def test_no_zero_crossing_raises_empty_isosurface(value):
    with pytest.raises(EmptyIsosurfaceError, match="no zero crossing"):
        tsdf_to_mesh(np.full(GRID.shape, value, np.float32), GRID, DIMS)


def test_bad_input_messages():
    with pytest.raises(ValueError, match=r"grid's shape \(64, 32, 32\)"):
        tsdf_to_mesh(np.zeros((8, 8, 8)), GRID, DIMS)
    with pytest.raises(ValueError, match="dims_lhw"):
        tsdf_to_mesh(ellipsoid_tsdf(GRID), GRID, [4.0, -1.0, 1.0])
    bad = ellipsoid_tsdf(GRID)
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        tsdf_to_mesh(bad, GRID, DIMS)


def test_largest_component_fraction_of_two_spheres():
    big, small = trimesh.creation.icosphere(3, radius=2.0), trimesh.creation.icosphere(3, radius=1.0)
    small.apply_translation([5, 0, 0])
    both = trimesh.util.concatenate([big, small])
    assert largest_component_fraction(both) == pytest.approx(big.area / (big.area + small.area))


def test_point_to_mesh_matches_all_triangles_and_chamfer_of_concentric_spheres():
    inner = trimesh.creation.icosphere(4, radius=1.0)
    outer = trimesh.creation.icosphere(4, radius=1.05)
    p = np.random.default_rng(1).normal(size=(300, 3))
    tris = np.asarray(inner.triangles)
    brute = np.array(
        [
            np.linalg.norm(
                q - closest_point_on_triangles(np.repeat(q[None], len(tris), 0), *tris.transpose(1, 0, 2)), axis=1
            ).min()
            for q in p
        ]
    )
    np.testing.assert_allclose(point_to_mesh_distance(p, inner), brute, atol=1e-12)
    assert chamfer_distance(inner, outer, n_points=2000) == pytest.approx(0.05, abs=0.003)
    assert chamfer_distance(inner, inner, n_points=2000) < 1e-3


def test_tsdf_iou_known_answers():
    a = ellipsoid_tsdf(GRID)
    assert tsdf_iou(a, a) == 1.0
    far = np.ones_like(a)
    assert tsdf_iou(a, far) == 0.0
    half = a.copy()
    half[32:] = 1.0
    inside = (a < 0).sum()
    assert tsdf_iou(a, half) == pytest.approx((half < 0).sum() / inside)
