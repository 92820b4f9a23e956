"""One test per convention written in augkit/geometry/conventions.py.

Planted bug these tests catch (run once, reverted): the sign of sin(ry) in
``yaw_to_matrix`` flipped (``R[0, 2] = -s``): test_convention_yaw_matrix and the
allocentric round trips fail (and, in test_camera.py, the label boxes stop containing their
LIDAR points)."""

import numpy as np
import pytest

from augkit.geometry import (
    allo_to_ego,
    box_to_corners,
    box_to_lift_params,
    corners_to_box,
    ego_to_allo,
    lift_box_corners,
    matrix_to_quat,
    quat_rotate,
    quat_to_matrix,
    ray_rotation,
    yaw_ego_to_allo,
    yaw_to_matrix,
    yaw_to_quat,
)
from augkit.geometry.conventions import BOX_FACES


def test_convention_corner_order():
    # Box at the origin, ry = 0: length along x, height up (-y), width along z.
    c = box_to_corners(np.array([0.0, 0.0, 0.0, 1.5, 2.0, 4.0, 0.0]))
    expect = np.array(
        [[2, 0, 1], [2, 0, -1], [-2, 0, -1], [-2, 0, 1], [2, -1.5, 1], [2, -1.5, -1], [-2, -1.5, -1], [-2, -1.5, 1]]
    )
    np.testing.assert_allclose(c, expect, atol=1e-12)


def test_convention_heading():
    # ry = -pi/2 faces away from the camera (+z): the front face (0, 1) has the larger z.
    c = box_to_corners(np.array([0.0, 0.0, 10.0, 1.5, 2.0, 4.0, -np.pi / 2]))
    assert c[[0, 1], 2].min() > c[[2, 3], 2].max()
    c = box_to_corners(np.array([0.0, 0.0, 10.0, 1.5, 2.0, 4.0, np.pi / 2]))
    assert c[[0, 1], 2].max() < c[[2, 3], 2].min()


def test_convention_faces_outward():
    c = box_to_corners(np.array([1.0, 2.0, 10.0, 1.5, 2.0, 4.0, 0.7]))
    centre = c.mean(0)
    for f in BOX_FACES:
        p = c[f]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        assert np.dot(n, p.mean(0) - centre) > 0


def test_convention_yaw_matrix():
    R = yaw_to_matrix(0.3)
    np.testing.assert_allclose(R @ [1, 0, 0], [np.cos(0.3), 0, -np.sin(0.3)])
    np.testing.assert_allclose(quat_to_matrix(yaw_to_quat(0.3)), R, atol=1e-12)


def test_convention_quaternion_order():
    # (w, x, y, z), Hamilton: 90 deg about +z maps x to y.
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(quat_rotate(q, [1.0, 0, 0]), [0, 1, 0], atol=1e-12)
    assert matrix_to_quat(quat_to_matrix(-q))[0] > 0


def test_convention_alpha_on_real_labels(frames):
    # KITTI's own alpha is ry - atan2(x, z), up to label rounding (worst for near objects).
    d = []
    for f in frames.values():
        L = f.labels.select(f.labels.type != "DontCare")
        a = yaw_ego_to_allo(L.rotation_y, L.location[:, 0], L.location[:, 2])
        d.append(np.abs(np.angle(np.exp(1j * (a - L.alpha)))))
    d = np.concatenate(d)
    assert d.max() < 0.05 and np.median(d) < 0.01
    # the other sign convention (ry + atan2) is clearly wrong on the same labels
    wrong = np.concatenate(
        [
            np.abs(
                np.angle(
                    np.exp(
                        1j
                        * (
                            f.labels.rotation_y
                            + np.arctan2(f.labels.location[:, 0], f.labels.location[:, 2])
                            - f.labels.alpha
                        )
                    )
                )
            )[f.labels.type != "DontCare"]
            for f in frames.values()
        ]
    )
    assert wrong.max() > 0.3


@pytest.mark.parametrize("t", [[3.0, 0.0, 20.0], [-5.0, 1.7, 8.0], [0.0, 0.0, 5.0], [10.0, -2.0, 1.0]])
def test_convention_allocentric_full(t):
    R = quat_to_matrix(matrix_to_quat(yaw_to_matrix(0.8)))
    R_allo = ego_to_allo(R, t)
    np.testing.assert_allclose(allo_to_ego(R_allo, t), R, atol=1e-12)
    Rr = ray_rotation(t)
    np.testing.assert_allclose(Rr @ [0, 0, 1], np.array(t) / np.linalg.norm(t), atol=1e-12)
    if t[1] == 0:  # on the camera's horizontal plane the yaw form agrees
        np.testing.assert_allclose(R_allo, yaw_to_matrix(yaw_ego_to_allo(0.8, t[0], t[2])), atol=1e-12)


def test_convention_allocentric_invariance():
    # Moving an object along its ray with a fixed allocentric rotation keeps its view: the
    # direction to the camera in the object frame is the same.
    R_allo = yaw_to_matrix(0.4)
    for t in ([2.0, 0.5, 10.0], [20.0, 1.0, 10.0], [-15.0, 1.5, 12.0]):
        R = allo_to_ego(R_allo, t)
        view = R.T @ (-np.array(t) / np.linalg.norm(t))
        np.testing.assert_allclose(view, R_allo.T @ [0, 0, -1], atol=1e-12)


def test_convention_lifting(frames):
    # eq. 1 of the paper rebuilds each KITTI box from its components, in the same corner order.
    for f in frames.values():
        L = f.labels.select(f.labels.type == "Car")
        if not len(L):
            continue
        q, uv, z, whl = box_to_lift_params(L.boxes, f.calib.P2)
        np.testing.assert_allclose(lift_box_corners(q, uv, z, whl, f.calib.P2), box_to_corners(L.boxes), atol=1e-9)
    # with the plain K, the centre is in camera-2 coordinates
    K = np.array([[700.0, 0, 600], [0, 700, 180], [0, 0, 1]])
    b = np.array([1.0, 1.5, 20.0, 1.5, 1.6, 4.0, 0.3])
    q, uv, z, whl = box_to_lift_params(b, K)
    np.testing.assert_allclose(lift_box_corners(q, uv, z, whl, K), box_to_corners(b), atol=1e-9)
    np.testing.assert_allclose(corners_to_box(box_to_corners(b)), b, atol=1e-12)
