"""mesh_to_tsdf: known answers (box, sphere), the exact parity reference on watertight cars,
robustness to open / multi-part / mixed-winding meshes, and the grid.py conventions.

Planted bug these tests catch (run once, reverted): the TSDF's sign flipped (positive
inside): the analytic box and sphere distances and the occupancy reference on the
watertight cars fail."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from augkit.errors import ShapeSpaceError
from augkit.shape.assets import QUATERNIUS_MANIFEST, load_asset, read_manifest
from augkit.shape.grid import GridSpec, metric_to_normalised, normalised_to_metric
from augkit.shape.parametric import parametric_asset
from augkit.shape.tsdf import (
    closest_point_on_triangles,
    mesh_to_tsdf,
    parity_occupancy,
    surface_samples,
    winding_number,
)

GRID = GridSpec()


def _on_ground(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Canonical placement: AABB bottom centre at the origin (y down)."""
    lo, hi = mesh.bounds
    mesh = mesh.copy()
    mesh.apply_translation([-0.5 * (lo[0] + hi[0]), -hi[1], -0.5 * (lo[2] + hi[2])])
    return mesh


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def _box_sdf_normalised(p: np.ndarray) -> np.ndarray:
    q = np.abs(p) - 0.5
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


# ----------------------------------------------------------------------------- smoke, shapes, errors


def test_tsdf_shape_dtype_range():
    box = _on_ground(trimesh.creation.box(extents=[4.0, 1.5, 1.8]))
    grid = GridSpec(shape=(24, 12, 16), pad=0.1, truncation=0.05)
    t = mesh_to_tsdf(box, grid)
    assert t.shape == (24, 12, 16) and t.dtype == np.float32
    assert t.min() >= -1.0 and t.max() <= 1.0
    assert t.min() == -1.0 and t.max() == 1.0  # deep inside and far outside are truncated


def test_tsdf_rejects_bad_input():
    with pytest.raises(ShapeSpaceError, match="no triangles"):
        mesh_to_tsdf(trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int)), GRID)
    with pytest.raises(ShapeSpaceError, match="Trimesh"):
        mesh_to_tsdf("not a mesh", GRID)
    box = _on_ground(trimesh.creation.box(extents=[4.0, 1.5, 1.8]))
    with pytest.raises(ShapeSpaceError, match="dims_lhw"):
        mesh_to_tsdf(box, GRID, dims_lhw=(4.0, -1.5, 1.8))


def test_tsdf_deterministic_bytes():
    _, car = parametric_asset("car", 1)
    assert mesh_to_tsdf(car, GRID).tobytes() == mesh_to_tsdf(car, GRID).tobytes()


# ----------------------------------------------------------------------------- known answers


def test_box_matches_analytic_distance_in_normalised_frame():
    # A 4 x 1.5 x 1.8 m box fills the unit cube after the anisotropic normalisation, so its
    # TSDF is the unit cube's signed distance, whatever the metric size (distances are normalised).
    box = _on_ground(trimesh.creation.box(extents=[4.0, 1.5, 1.8]))
    t = mesh_to_tsdf(box, GRID).ravel()
    ref = np.clip(_box_sdf_normalised(GRID.points()), -GRID.truncation, GRID.truncation) / GRID.truncation
    assert np.abs(t - ref).max() < 1e-6


def test_sphere_matches_analytic_distance():
    sphere = _on_ground(trimesh.creation.icosphere(subdivisions=4, radius=1.0))
    t = mesh_to_tsdf(sphere, GRID).ravel()
    d = np.linalg.norm(GRID.points(), axis=1) - 0.5  # radius 0.5 after normalisation by (2, 2, 2)
    ref = np.clip(d, -GRID.truncation, GRID.truncation) / GRID.truncation
    # The icosphere's facets lie up to ~1e-3 inside the sphere: 0.01 normalised is 10x that.
    assert np.abs(t - ref).max() < 0.1
    assert np.abs(t - ref).mean() < 0.005
    wrong_sign = (t < 0) != (d < 0)
    assert np.all(np.abs(d[wrong_sign]) < 2e-3)


def test_dims_lhw_sets_the_normalisation():
    # Normalising by a box twice as long halves the car along x: the zero crossing moves.
    box = _on_ground(trimesh.creation.box(extents=[2.0, 1.0, 1.0]))
    t = mesh_to_tsdf(box, GRID, dims_lhw=(4.0, 1.0, 1.0)).ravel()
    p = GRID.points()
    ref = _box_sdf_normalised(p * np.array([2.0, 1.0, 1.0]))  # box spans x in [-0.25, 0.25]
    inside = ref < -0.02
    outside = ref > 0.02
    assert np.all(t[inside] < 0) and np.all(t[outside] > 0)
    assert np.array_equal(mesh_to_tsdf(box, GRID), mesh_to_tsdf(box, GRID, dims_lhw=(2.0, 1.0, 1.0)))


def test_closest_point_on_triangles_matches_brute_force():
    rng = np.random.default_rng(0)
    a, b, c = (rng.normal(size=(200, 3)) for _ in range(3))
    p = rng.normal(size=(200, 3)) * 2
    q = closest_point_on_triangles(p, a, b, c)
    # Brute force: dense barycentric samples of each triangle.
    u, v = np.meshgrid(np.linspace(0, 1, 151), np.linspace(0, 1, 151))
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    brute = a[:, None] + u[None, :, None] * (b - a)[:, None] + v[None, :, None] * (c - a)[:, None]
    d_brute = np.linalg.norm(brute - p[:, None], axis=2).min(axis=1)
    d = np.linalg.norm(q - p, axis=1)
    assert np.all(d <= d_brute + 1e-9)
    assert np.all(d_brute - d < 0.02)


def test_surface_samples_cover_every_triangle():
    _, car = parametric_asset("suv", 0)
    v = metric_to_normalised(car.vertices, car.extents)
    s = 0.01
    pts, face = surface_samples(v, car.faces, s)
    q = closest_point_on_triangles(pts, *(v[car.faces[face]][:, i] for i in range(3)))
    assert np.abs(q - pts).max() < 1e-9  # every sample lies on its own triangle
    probe, _ = trimesh.sample.sample_surface(trimesh.Trimesh(v, car.faces, process=False), 20000, seed=3)
    from scipy.spatial import cKDTree

    gap, _ = cKDTree(pts).query(probe)
    assert gap.max() < 1.15 * s


# ----------------------------------------------------------------------------- sign vs exact references


def test_parity_reference_on_box():
    box = _on_ground(trimesh.creation.box(extents=[4.0, 1.5, 1.8]))
    occ = parity_occupancy(box, GRID).ravel()
    assert np.array_equal(occ, _box_sdf_normalised(GRID.points()) < 0)


@pytest.mark.parametrize("car_class,index", [("small_car", 3), ("car", 5), ("suv", 2)])
def test_sign_matches_exact_occupancy_on_watertight_car(car_class, index):
    _, car = parametric_asset(car_class, index)
    assert car.is_watertight
    ref = parity_occupancy(car, GRID)
    occ = mesh_to_tsdf(car, GRID) < 0
    # Measured 0.985-0.995: the vote fills the wheel-well pockets open only downwards.
    assert _iou(occ, ref) > 0.97
    assert (ref & ~occ).sum() < 0.002 * ref.sum()  # nothing inside is lost


def test_sign_matches_trimesh_contains_on_watertight_car():
    # trimesh's own inside test (ray parity through rtree) on a coarse grid: 5 s, so one car.
    pytest.importorskip("rtree")
    grid = GridSpec(shape=(32, 16, 16))
    _, car = parametric_asset("car", 5)
    contains = car.contains(normalised_to_metric(grid.points(), car.extents)).reshape(grid.shape)
    assert np.array_equal(contains, parity_occupancy(car, grid))  # the fast reference agrees
    occ = mesh_to_tsdf(car, grid) < 0
    assert _iou(occ, contains) > 0.97  # measured 0.98 here, 0.994 at 64 x 32 x 32


def test_winding_number_reference_on_closed_sphere():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    pts = np.array([[0.0, 0.0, 0.0], [0.5, 0.2, -0.1], [2.0, 0.0, 0.0], [0.0, -1.5, 0.3]])
    wn = winding_number(sphere, pts)
    assert np.allclose(wn, [1, 1, 0, 0], atol=1e-6)


def test_open_mixed_winding_multi_part_mesh():
    # A closed sphere with 5 % of its faces removed, half of the rest flipped, split into
    # its faces (no shared vertices): parity and winding number break; the vote does not.
    rng = np.random.default_rng(1)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    faces = sphere.faces[rng.random(len(sphere.faces)) > 0.05]
    flip = rng.random(len(faces)) < 0.5
    faces[flip] = faces[flip][:, ::-1]
    soup = trimesh.Trimesh(
        sphere.vertices[faces].reshape(-1, 3), np.arange(3 * len(faces)).reshape(-1, 3), process=False
    )
    soup = _on_ground(soup)
    assert not soup.is_watertight
    occ = mesh_to_tsdf(soup, GRID).ravel() < 0
    truth = np.linalg.norm(GRID.points(), axis=1) < 0.5
    assert _iou(occ, truth) > 0.97
    sub = slice(None, None, 17)  # the naive winding number is O(points x faces)
    points_m = GRID.points()[sub] * 2.0 + np.array([0.0, -1.0, 0.0])  # normalised -> metres, dims (2, 2, 2)
    wn_sign = winding_number(soup, points_m) > 0.5
    assert _iou(wn_sign, truth[sub]) < 0.9 < _iou(occ[sub], truth[sub])


def test_overlapping_parts_give_their_union():
    a = trimesh.creation.box(extents=[4.0, 1.0, 1.8])
    b = trimesh.creation.box(extents=[2.0, 1.0, 1.4])
    b.apply_translation([-0.5, -0.7, 0.0])  # cabin, sunk 0.3 m into the body
    both = _on_ground(trimesh.util.concatenate([a, b]))
    occ = mesh_to_tsdf(both, GRID).ravel() < 0
    dims = both.extents
    m = GRID.points() * dims + np.array([0.0, -dims[1] / 2, 0.0])  # normalised -> canonical metres
    in_a = (np.abs(m[:, 0]) < 2.0) & (m[:, 1] > -1.0) & (m[:, 1] < 0) & (np.abs(m[:, 2]) < 0.9)
    in_b = (np.abs(m[:, 0] + 0.5) < 1.0) & (m[:, 1] > -1.7) & (m[:, 1] < -0.7) & (np.abs(m[:, 2]) < 0.7)
    truth = in_a | in_b
    assert _iou(occ, truth) > 0.97


# ----------------------------------------------------------------------------- open CC0 meshes


def test_quaternius_interior_is_sensible():
    for rec in read_manifest(QUATERNIUS_MANIFEST)[:4]:
        mesh = load_asset(rec)
        assert not mesh.is_watertight  # the point of the test: open, multi-part
        t = mesh_to_tsdf(mesh, GRID)
        occ = t < 0
        # Cars fill 60-75 % of their box; the box is 52 x 26 x 26 of the 64 x 32 x 32 samples.
        assert 0.2 < occ.mean() < 0.35, (rec.name, occ.mean())
        # Voxelised fill: voxels holding surface samples, holes filled. Equal up to the shell.
        v = metric_to_normalised(mesh.vertices, mesh.extents)
        pts, _ = surface_samples(v, mesh.faces, 0.25 * GRID.spacing.min())
        ijk = np.rint((pts - GRID.lo) / GRID.spacing).astype(int)
        shell = np.zeros(GRID.shape, dtype=bool)
        shell[tuple(ijk.T)] = True
        fill = ndimage.binary_fill_holes(shell)
        assert _iou(occ | shell, fill) > 0.97, rec.name
        # Interior: the centre column of the cabin is inside, the space under the car is not.
        assert occ[32, 12:20, 16].all(), rec.name
        assert not occ[32, 31, 16], rec.name
