"""augkit.depth: sparse projection and the shared IP-Basic completion, on the bundled frames.

Planted bug these tests catch (run once, reverted): the depth inversion's sign flipped
(``d - max_depth`` instead of ``max_depth - d``, so the dilation keeps the farthest
surface): the held-out LIDAR agreement and the naive-recipe comparison fail."""

import numpy as np
import pytest

from augkit.depth import complete_depth, project_points_to_pixels, sparse_depth
from augkit.geometry import backproject, project


@pytest.mark.parametrize("fid", ["000000", "000008"])
def test_completed_depth_agrees_with_held_out_lidar(frames, fid):
    f = frames[fid]
    pts = f.calib.velo_to_rect(f.points_velo)
    held = np.random.default_rng(0).random(len(pts)) < 0.1
    d = complete_depth(pts[~held], f.calib.P2, f.image_size)
    assert d.shape == (f.image.shape[0], f.image.shape[1]) and d.dtype == np.float32
    r, c, z = project_points_to_pixels(pts[held], f.calib.P2, f.image_size)
    pred = d[r, c]
    known = pred > 0
    assert known.mean() > 0.98  # held-out returns fall where the completion has depth
    rel = np.abs(pred[known] - z[known]) / z[known]
    assert np.median(rel) < 0.02 and (rel < 0.05).mean() > 0.85
    # Dense, but no depth invented in the sky above the highest return.
    assert 0.4 < (d > 0).mean() < 0.9
    top = int(np.nonzero(sparse_depth(pts[~held], f.calib.P2, f.image_size).any(1))[0][0])
    assert top > 10 and not d[: top - 6].any()  # dilations reach 2 + 3 px


def test_sparse_depth_is_the_nearest_point_and_the_third_row_of_P2(frames):
    f = frames["000001"]
    P2 = f.calib.P2
    on_ray = backproject([[600.2, 200.4], [600.2, 200.4]], [20.0, 10.0], P2)  # one pixel, two depths
    pts = np.concatenate([on_ray, [[0.0, 0.0, -5.0], [1e3, 0, 1.0]]])  # + behind, + outside
    d = sparse_depth(pts, P2, f.image_size)
    assert d[200, 600] == pytest.approx(10.0, abs=1e-5)  # nearer wins
    _, z = project(on_ray, P2)
    assert z[1] == pytest.approx(on_ray[1, 2] + P2[2, 3], abs=1e-9)  # depth = z + t_z (third row of P2)
    assert (d > 0).sum() == 1  # behind the camera and outside the image: dropped


def test_empty_and_bad_input(frames):
    f = frames["000001"]
    d = complete_depth(np.zeros((0, 3)), f.calib.P2, f.image_size)
    assert d.shape == (f.image.shape[0], f.image.shape[1]) and not d.any()
    with pytest.raises(ValueError, match=r"points_rect must be \(N, 3\)"):
        complete_depth(np.zeros((5, 2)), f.calib.P2, f.image_size)
    with pytest.raises(ValueError, match="non-finite"):
        complete_depth(np.array([[0.0, np.nan, 5.0]]), f.calib.P2, f.image_size)
    with pytest.raises(ValueError, match="P2 must be"):
        complete_depth(np.zeros((1, 3)), f.calib.P2[:, :3], f.image_size)


def _complete_depth_naive(points_rect, P2, image_size, max_depth_m=100.0):
    """The recipe on the whole frame in float64-then-float32 steps (the code before the
    row-band and float32 fast path): the reference the fast path must equal to the bit."""
    import cv2

    uv, z = project(np.asarray(points_rect, dtype=np.float64), P2)
    front = z >= 0.1
    uv, z = uv[front], z[front]
    cols, rows = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    W, H = image_size
    inside = (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H)
    sp = np.full(H * W, np.inf)
    np.minimum.at(sp, rows[inside] * W + cols[inside], z[inside])
    sp[~np.isfinite(sp)] = 0.0
    d = sp.reshape(H, W).astype(np.float32)
    d[d > max_depth_m] = 0.0
    valid = d > 0.1
    d[valid] = max_depth_m - d[valid]
    d = cv2.dilate(
        d, np.array([[0, 0, 1, 0, 0], [0, 1, 1, 1, 0], [1, 1, 1, 1, 1], [0, 1, 1, 1, 0], [0, 0, 1, 0, 0]], np.uint8)
    )
    d = cv2.morphologyEx(d, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    empty = d < 0.1
    dilated = cv2.dilate(d, np.ones((7, 7), np.uint8))
    d[empty] = dilated[empty]
    d = cv2.bilateralFilter(cv2.medianBlur(d, 5), 5, 1.5, 2.0)
    valid = d > 0.1
    out = np.zeros_like(d)
    out[valid] = max_depth_m - d[valid]
    out[(out < 0.1) | (out > max_depth_m)] = 0.0
    return out


@pytest.mark.parametrize("fid", ["000001", "000008"])
def test_fast_completion_equals_the_naive_recipe_to_the_bit(frames, fid):
    f = frames[fid]
    pts = f.calib.velo_to_rect(f.points_velo)
    for max_d, sub in ((100.0, pts), (30.0, pts), (100.0, pts[pts[:, 1] > 0.5])):  # last: a scan with a low top row
        got = complete_depth(sub, f.calib.P2, f.image_size, max_depth_m=max_d)
        want = _complete_depth_naive(sub, f.calib.P2, f.image_size, max_d)
        assert got.dtype == np.float32 and (got > 0).any()
        np.testing.assert_array_equal(got, want)
