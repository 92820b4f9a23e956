"""Every rotation conversion of :mod:`augkit.geometry.rotations` against scipy's
``Rotation`` (the well-kept reference), on hypothesis-drawn rotations that exercise all four
branches of ``matrix_to_quat`` (Shepperd's method picks the largest of w, x, y, z)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from augkit.geometry import rotations as rot

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def quats(draw, branch=None):
    """A unit quaternion (w, x, y, z), any signs; with ``branch``, its largest |component| is that one."""
    q = np.array([draw(finite) for _ in range(4)])
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    if branch is not None:
        a = np.abs(q)
        big = int(np.argmax(a))
        q[[big, branch]] = q[[branch, big]]
        # a clear margin, so the branch is not decided by a rounding tie
        q[branch] = np.copysign(max(abs(q[branch]), np.max(np.delete(np.abs(q), branch)) + 0.05), q[branch] or 1.0)
    return q / np.linalg.norm(q)


def _scipy(q_wxyz) -> Rotation:
    return Rotation.from_quat(np.roll(q_wxyz, -1))  # scipy stores (x, y, z, w)


def _branch(R) -> int:
    # the case matrix_to_quat takes: argmax of (trace, R00, R11, R22) = argmax of (w2, x2, y2, z2)
    return int(np.argmax([np.trace(R), R[0, 0], R[1, 1], R[2, 2]]))


@settings(max_examples=60, deadline=None)
@given(data=st.data(), branch=st.integers(0, 3))
def test_matrix_to_quat_matches_scipy_in_every_branch(data, branch):
    q = data.draw(quats(branch))
    R = _scipy(q).as_matrix()
    assert _branch(R) == branch
    got = rot.matrix_to_quat(R)
    want = np.roll(Rotation.from_matrix(R).as_quat(canonical=True), 1)
    # both are the same rotation with w >= 0 (for w == 0 the sign is free: compare as rotations)
    assert got[0] >= 0
    assert np.allclose(got, want, atol=1e-12) or np.allclose(got, -want, atol=1e-12) and abs(got[0]) < 1e-12
    assert np.allclose(rot.quat_to_matrix(got), R, atol=1e-12)


@pytest.mark.parametrize("branch", range(4))
def test_matrix_to_quat_batched_branches_match_scipy(branch):
    # A batch mixing all four branches goes through the per-branch masks together.
    rng = np.random.default_rng(branch)
    R = Rotation.random(400, random_state=rng).as_matrix()
    cases = np.array([_branch(m) for m in R])
    assert set(cases) == {0, 1, 2, 3}
    got = rot.matrix_to_quat(R)
    want = np.roll(Rotation.from_matrix(R).as_quat(canonical=True), 1, axis=-1)
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert rot.matrix_to_quat(R.reshape(20, 20, 3, 3)).shape == (20, 20, 4)


@settings(max_examples=60, deadline=None)
@given(q=quats(), scale=st.floats(0.1, 10.0))
def test_quat_to_matrix_matches_scipy(q, scale):
    np.testing.assert_allclose(rot.quat_to_matrix(q * scale), _scipy(q).as_matrix(), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(a=quats(), b=quats(), v=st.tuples(finite, finite, finite))
def test_product_conjugate_rotate_match_scipy(a, b, v):
    ab = rot.quat_multiply(a, b)
    np.testing.assert_allclose(rot.quat_to_matrix(ab), (_scipy(a) * _scipy(b)).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rot.quat_to_matrix(rot.quat_conjugate(a)), _scipy(a).inv().as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rot.quat_rotate(a, np.array(v)), _scipy(a).apply(v), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(ry=st.floats(-10.0, 10.0))
def test_yaw_conversions_match_scipy(ry):
    ref = Rotation.from_rotvec([0.0, ry, 0.0])  # about +y
    np.testing.assert_allclose(rot.yaw_to_matrix(ry), ref.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rot.yaw_to_quat(ry), np.roll(ref.as_quat(canonical=True), 1), atol=1e-12)
    wrapped = float(rot.wrap_angle(ry))
    assert -np.pi <= wrapped < np.pi
    got = float(rot.matrix_to_yaw(ref.as_matrix()))
    assert abs(np.angle(np.exp(1j * (got - ry)))) < 1e-9
    assert abs(np.angle(np.exp(1j * (got - ref.as_euler("YXZ")[0])))) < 1e-9


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-50, 50), y=st.floats(-5, 5), z=st.floats(0.5, 80))
def test_ray_rotation_is_scipys_shortest_arc(x, y, z):
    t = np.array([x, y, z])
    d = t / np.linalg.norm(t)
    ref, _ = Rotation.align_vectors(d[None], np.array([[0.0, 0.0, 1.0]]))
    R = rot.ray_rotation(t)
    np.testing.assert_allclose(R, ref.as_matrix(), atol=1e-9)
    # the shortest arc: its angle is the angle between the optical axis and the ray
    # (atan2, not arccos: arccos loses half the digits for rays near the optical axis)
    assert np.isclose(Rotation.from_matrix(R).magnitude(), np.arctan2(np.hypot(d[0], d[1]), d[2]), atol=1e-9)
    # ego <-> allo round trip with a yaw
    R_ego = rot.yaw_to_matrix(0.4)
    np.testing.assert_allclose(rot.allo_to_ego(rot.ego_to_allo(R_ego, t), t), R_ego, atol=1e-12)


def test_bad_shapes_name_the_shape():
    with pytest.raises(ValueError, match=r"quaternions must have shape \(\.\.\., 4\), got \(3,\)"):
        rot.quat_to_matrix(np.zeros(3))
    with pytest.raises(ValueError, match=r"must have shape \(\.\.\., 3, 3\), got \(2, 3\)"):
        rot.matrix_to_quat(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="zero length"):
        rot.ray_rotation(np.zeros(3))
