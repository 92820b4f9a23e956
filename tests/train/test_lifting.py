"""Torch lifting against the numpy geometry it mirrors, on the bundled frames' cars.

Planted bug these tests catch (run once, reverted): the sign of the y component of
``ray_quat`` flipped (``+d_y``): test_ray_quat_and_allo_to_ego_match_numpy and the
allocentric lifting round trip fail."""

import numpy as np
import pytest
import torch

from augkit import geometry as G
from augkit.train import lifting as L


@pytest.fixture(scope="module")
def cars(frames):
    out = []
    for f in frames.values():
        lab = f.labels.select(f.labels.type == "Car")
        out += [(b, f.calib.P2) for b in lab.boxes]
    return out


def test_lift_matches_numpy_and_reproduces_boxes(cars):
    for box, P2 in cars:
        q, uv, z, whl = G.box_to_lift_params(box, P2)
        ref = G.lift_box_corners(q, uv, z, whl, P2)
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)
        got = L.lift_box_corners(t(q), t(uv), t(z), t(whl), t(P2)).numpy()
        np.testing.assert_allclose(got, ref, atol=1e-9)
        np.testing.assert_allclose(got, G.box_to_corners(box), atol=1e-9)


def test_allocentric_lifting_round_trip(cars):
    boxes = np.stack([b for b, _ in cars[:6]])
    P2 = cars[0][1]
    for b in boxes:  # per box: its own P2 would also do, the frames share K nearly
        tg = L.box_to_allo_targets(b[None], P2)
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)
        # allocentric q is generally not a pure yaw when the car is off the horizon plane
        got = L.lift_allocentric(t(tg["q_allo"]), t(tg["uv"]), t(tg["depth"]), t(tg["dims_whl"]), t(P2))
        np.testing.assert_allclose(got.numpy(), tg["corners"], atol=1e-8)
        np.testing.assert_allclose(L.corners_to_kitti_box(tg["corners"]), b[None], atol=1e-8)


def test_ray_quat_and_allo_to_ego_match_numpy():
    rng = np.random.default_rng(0)
    c = rng.normal(size=(50, 3)) * [10, 2, 5] + [0, 1, 20]
    Rq = G.quat_to_matrix(L.ray_quat(torch.as_tensor(c)).numpy())
    np.testing.assert_allclose(Rq, G.ray_rotation(c), atol=1e-10)
    qa = rng.normal(size=(50, 4))
    qa /= np.linalg.norm(qa, axis=1, keepdims=True)
    qe = L.allo_to_ego(torch.as_tensor(qa), torch.as_tensor(c)).numpy()
    np.testing.assert_allclose(G.quat_to_matrix(qe), G.allo_to_ego(G.quat_to_matrix(qa), c), atol=1e-10)
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(
        L.quat_rotate(torch.as_tensor(qa), torch.as_tensor(v)).numpy(), G.quat_rotate(qa, v), atol=1e-12
    )


def test_losses_known_answers():
    a = torch.zeros(1, 8, 3)
    assert L.lifting_loss(a, a + torch.tensor([0.0, 3.0, 4.0])).item() == pytest.approx(5.0)
    s = torch.tensor([[1.0, 0, 0, 0, 0, 0]])
    assert L.shape_loss(s, s).item() == pytest.approx(0.0, abs=3e-3)
    assert L.shape_loss(s, -s).item() == pytest.approx(0.0, abs=3e-3)  # antipodal: same as eq. 4 says
    # orthogonal latents: arccos(-1) = pi
    assert L.shape_loss(s, torch.tensor([[0.0, 1, 0, 0, 0, 0]])).item() == pytest.approx(np.pi, abs=3e-3)
    q = torch.tensor([[1.0, 0, 0, 0]])
    assert L.quat_distance(q, -q).item() == 0.0
