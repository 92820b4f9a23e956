"""The fit objective: trilinear sampling, and each term prefers the true shape.

Planted bugs these tests catch (run once, reverted): the Geman-McClure term inverted
(``s^2 / (v^2 + s^2)``: test_every_term_prefers_the_shape_the_evidence_came_from fails); the
points mirrored across the wrong plane (x -> -x: test_mirrored_points_...)."""

import numpy as np
import pytest

from augkit.annotate.objective import FitConfig, _trilinear_setup, build_problem, sample_tsdf
from augkit.geometry import yaw_to_matrix
from augkit.shape.grid import GridSpec
from augkit.shape.mesh import tsdf_to_mesh


def test_trilinear_is_exact_on_a_linear_field():
    grid = GridSpec((16, 8, 8))
    p = grid.points().reshape(*grid.shape, 3)
    field = (0.3 * p[..., 0] - 0.7 * p[..., 1] + 0.2 * p[..., 2] + 0.1).astype(np.float32)
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.55, 0.55, (500, 3))
    idx, w = _trilinear_setup(q, grid)
    v = sample_tsdf(field.reshape(1, -1), idx, w)[0]
    np.testing.assert_allclose(v, 0.3 * q[:, 0] - 0.7 * q[:, 1] + 0.2 * q[:, 2] + 0.1, atol=1e-5)
    # At voxel centres it returns the voxel values.
    idx, w = _trilinear_setup(p.reshape(-1, 3)[::7], grid)
    np.testing.assert_allclose(sample_tsdf(field.reshape(1, -1), idx, w)[0], field.ravel()[::7], atol=1e-5)


def _two_shapes(space):
    """Two training latents far apart, their TSDFs and the first one's mesh (4.2 x 1.5 x 1.8 m)."""
    lat = space.latents
    i = 0
    j = int(np.argmin(lat @ lat[i]))
    T = space.decode_tsdf(lat[[i, j]])
    dims = np.array([4.2, 1.5, 1.8])
    return lat[[i, j]], T, tsdf_to_mesh(T[0], space.grid, dims), dims


def _facing_scan(f, mesh, box):
    """A "scan" of ``mesh`` placed at ``box``: the scanner origin in the object frame and every
    third mesh vertex on the side facing it (object frame)."""
    origin = f.calib.velo_to_rect(np.zeros((1, 3)))[0]
    o_obj = (origin - box[:3]) @ yaw_to_matrix(box[6])
    v = np.asarray(mesh.vertices)
    n = np.asarray(mesh.vertex_normals)
    return o_obj, v[((o_obj - v) * n).sum(1) > 0][::3]


def test_every_term_prefers_the_shape_the_evidence_came_from(space, frames):
    from augkit.shape.mesh import mesh_silhouette

    f = frames["000008"]
    Z, T, mesh, dims = _two_shapes(space)
    box = np.array([1.0, 1.6, 12.0, dims[1], dims[2], dims[0], -1.2])
    o_obj, pts = _facing_scan(f, mesh, box)
    sil = mesh_silhouette(mesh, box, f.calib.P2, f.image_size)
    ys, xs = np.nonzero(sil)
    bbox = np.array([xs.min(), ys.min(), xs.max(), ys.max()], float)
    prob = build_problem(box, pts, o_obj, np.zeros((0, 3)), sil, None, f.calib.P2, bbox, space.grid, FitConfig())
    obj, terms = prob.evaluate(T, Z, Z[0])
    assert terms["lidar"][0] < terms["lidar"][1]
    assert terms["mask"][0] < terms["mask"][1]
    assert terms["mask"][0] < 0.15
    assert terms["prior"][0] == pytest.approx(0.0, abs=1e-12) and terms["prior"][1] > 0
    assert obj[0] < obj[1]
    # Mirrored points: a car seen from one side is scored on both.
    assert prob.mirrored is not None and prob.n_points == len(pts)


def test_free_space_penalises_a_shape_in_front_of_the_hits(space, frames):
    f = frames["000008"]
    Z, T, mesh, dims = _two_shapes(space)
    box = np.array([0.0, 1.6, 10.0, dims[1], dims[2], dims[0], 0.0])  # side-on to the camera
    origin = f.calib.velo_to_rect(np.zeros((1, 3)))[0]
    o_obj = (origin - box[:3]) @ yaw_to_matrix(box[6])
    # Hits on the far side plane (z = +w/2, away from the sensor): the samples in front lie inside any car.
    g = np.mgrid[-1.5:1.5:0.1, -1.2:-0.4:0.1]
    pts = np.c_[g[0].ravel(), g[1].ravel(), np.full(g[0].size, dims[2] / 2)]
    prob = build_problem(
        box,
        pts,
        o_obj,
        np.zeros((0, 3)),
        None,
        None,
        f.calib.P2,
        np.array([0, 0, 10, 10.0]),
        space.grid,
        FitConfig(free_offsets_m=(0.5, 0.9)),
    )
    _, terms = prob.evaluate(T, Z, Z[0])
    assert (terms["free_space"] > 0.2).all()
    assert prob.mask_vox is None and (terms["mask"] == 0).all()


def test_mirrored_points_are_the_points_across_the_length_height_plane(space, frames):
    """The LIDAR term's mirrored points are the car's points with z -> -z in the object frame
    (README: mirrored across the length-height plane; KITTI sees one side of a car). Read
    through fields linear in one normalised coordinate: a field of z alone must read -z at
    the mirrored stencils, a field of x (length) or y (height) the same value. Planted bug
    this catches: mirroring across the width-height plane (x -> -x, front and back swapped),
    which test_every_term_prefers_the_shape_the_evidence_came_from does not see."""
    f = frames["000008"]
    Z, T, mesh, dims = _two_shapes(space)
    box = np.array([1.0, 1.6, 12.0, dims[1], dims[2], dims[0], -1.2])
    o_obj, pts = _facing_scan(f, mesh, box)
    prob = build_problem(box, pts, o_obj, np.zeros((0, 3)), None, None, f.calib.P2, None, space.grid, FitConfig())
    g = space.grid.points().reshape(-1, 3)
    for axis, sign in ((0, 1.0), (1, 1.0), (2, -1.0)):
        field = g[:, axis].astype(np.float32).reshape(1, -1)
        a = sample_tsdf(field, *prob.pts)[0]
        b = sample_tsdf(field, *prob.mirrored)[0]
        assert np.abs(a).max() > 0.05  # the points spread along this axis
        np.testing.assert_allclose(b, sign * a, atol=1e-5, err_msg=f"axis {axis}")
