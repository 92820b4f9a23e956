"""RoIAlign in torch against a direct per-sample reference of torchvision's aligned=True semantics."""

import numpy as np
import pytest
import torch

from augkit.train.roi_align import roi_align


def _bilinear_ref(f, y, x):
    """torchvision's bilinear_interpolate (roi_align_kernel.cpp), one channel-vector."""
    C, H, W = f.shape
    if y < -1.0 or y > H or x < -1.0 or x > W:
        return np.zeros(C)
    y, x = max(y, 0.0), max(x, 0.0)
    yl, xl = int(y), int(x)
    if yl >= H - 1:
        yh = yl = H - 1
        y = float(yl)
    else:
        yh = yl + 1
    if xl >= W - 1:
        xh = xl = W - 1
        x = float(xl)
    else:
        xh = xl + 1
    ly, lx = y - yl, x - xl
    hy, hx = 1 - ly, 1 - lx
    return hy * hx * f[:, yl, xl] + hy * lx * f[:, yl, xh] + ly * hx * f[:, yh, xl] + ly * lx * f[:, yh, xh]


def _roi_align_ref(feat, rois, oh, ow, scale, s):
    feat = feat.numpy().astype(np.float64)
    out = np.zeros((len(rois), feat.shape[1], oh, ow))
    for r, (b, x1, y1, x2, y2) in enumerate(rois.numpy().astype(np.float64)):
        x1, y1, x2, y2 = x1 * scale - 0.5, y1 * scale - 0.5, x2 * scale - 0.5, y2 * scale - 0.5
        bw, bh = (x2 - x1) / ow, (y2 - y1) / oh
        for i in range(oh):
            for j in range(ow):
                acc = 0
                for iy in range(s):
                    for ix in range(s):
                        acc = acc + _bilinear_ref(
                            feat[int(b)], y1 + i * bh + (iy + 0.5) * bh / s, x1 + j * bw + (ix + 0.5) * bw / s
                        )
                out[r, :, i, j] = acc / (s * s)
    return out


def test_matches_direct_reference_including_borders():
    g = torch.Generator().manual_seed(0)
    feat = torch.randn(2, 3, 9, 13, generator=g, dtype=torch.float64)
    rois = torch.tensor(
        [
            [0, 10.0, 8.0, 60.0, 40.0],
            [1, -20.0, -12.0, 30.0, 20.0],  # sticks out top-left (some samples outside: 0)
            [1, 80.0, 50.0, 120.0, 90.0],  # beyond the bottom-right border
            [0, 33.3, 17.7, 35.1, 19.2],  # smaller than one cell
        ],
        dtype=torch.float64,
    )
    for s in (1, 2, 3):
        got = roi_align(feat, rois, (4, 5), 1 / 8, s).numpy()
        np.testing.assert_allclose(got, _roi_align_ref(feat, rois, 4, 5, 1 / 8, s), atol=1e-12)


def test_linear_field_gives_bin_centres_and_gradients_flow():
    H, W = 30, 30
    yy, xx = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    feat = (2 * xx - 3 * yy + 1)[None, None].clone().requires_grad_(True)
    rois = torch.tensor([[0, 16.0, 24.0, 112.0, 88.0]], dtype=torch.float64)  # stride 4: inside
    out = roi_align(feat, rois, (2, 3), 0.25, 2)
    # bin centre in feature coords: x1/4 - 0.5 + (j + 0.5) * bw
    xc = 16 / 4 - 0.5 + (np.arange(3) + 0.5) * (96 / 4 / 3)
    yc = 24 / 4 - 0.5 + (np.arange(2) + 0.5) * (64 / 4 / 2)
    np.testing.assert_allclose(out[0, 0].detach().numpy(), 2 * xc[None] - 3 * yc[:, None] + 1, atol=1e-10)
    out.sum().backward()
    assert feat.grad.sum().item() == pytest.approx(6.0)  # each output is a convex combination


def test_bad_input():
    with pytest.raises(ValueError, match="rois must be"):
        roi_align(torch.zeros(1, 1, 4, 4), torch.zeros(3, 4), (2, 2), 1.0)
    assert roi_align(torch.zeros(1, 2, 4, 4), torch.zeros(0, 5), (2, 2), 1.0).shape == (0, 2, 2, 2)
