"""RoIAlign (He et al., Mask R-CNN) in plain torch, with a fixed sampling ratio.

torchvision cannot be imported beside the pinned torch, so this is a vectorised version of
``torchvision.ops.roi_align(..., aligned=True, sampling_ratio=s)``: the RoI ``(x1, y1, x2, y2)``
in input pixels is scaled by ``spatial_scale`` and shifted by -0.5 (feature-cell centres at
half-integers of the scaled grid), split into ``out_h x out_w`` bins, each bin sampled at
``s x s`` regularly spaced points, each point bilinearly interpolated (a point more than one
cell outside the map contributes 0; points within that margin are clamped to the border,
torchvision's rule) and the samples averaged. ``tests/train/test_roi_align.py`` checks it
against a direct per-sample loop of the same semantics.
"""

from __future__ import annotations

import torch


def _axis_weights(start: torch.Tensor, bin_size: torch.Tensor, n_bins: int, s: int, size: int):
    """Sample coordinates along one axis -> (R, n_bins * s) low index, high index, weights, valid."""
    k = torch.arange(n_bins * s, device=start.device, dtype=start.dtype)
    pos = start[:, None] + (torch.div(k, s, rounding_mode="floor") + (k % s + 0.5) / s) * bin_size[:, None]
    valid = (pos >= -1.0) & (pos <= size)
    pos = pos.clamp(min=0.0)
    lo = pos.floor().long().clamp(max=size - 1)
    hi = (lo + 1).clamp(max=size - 1)
    pos = torch.where(lo >= size - 1, lo.to(pos.dtype), pos)
    frac = pos - lo.to(pos.dtype)
    return lo, hi, frac, valid


def roi_align(
    features: torch.Tensor,
    rois: torch.Tensor,
    output_size: tuple[int, int],
    spatial_scale: float,
    sampling_ratio: int = 2,
) -> torch.Tensor:
    """Pool features of regions.

    Parameters
    ----------
    features : (N, C, H, W) float — a feature map of stride ``1 / spatial_scale``.
    rois : (R, 5) float — ``batch_index, x1, y1, x2, y2`` in input-image pixels.
    output_size : (out_h, out_w).
    spatial_scale : float — feature cells per input pixel (1/8 for a stride-8 map).
    sampling_ratio : int >= 1 — samples per bin along each axis (fixed, unlike torchvision's
        adaptive 0).

    Returns
    -------
    (R, C, out_h, out_w) float — differentiable in ``features`` (and in the RoI coordinates).
    """
    if features.ndim != 4:
        raise ValueError(f"features must be (N, C, H, W), got {tuple(features.shape)}")
    if rois.ndim != 2 or rois.shape[1] != 5:
        raise ValueError(f"rois must be (R, 5) [batch, x1, y1, x2, y2], got {tuple(rois.shape)}")
    if sampling_ratio < 1:
        raise ValueError(f"sampling_ratio must be >= 1, got {sampling_ratio}")
    N, C, H, W = features.shape
    oh, ow = output_size
    R = rois.shape[0]
    if R == 0:
        return features.new_zeros((0, C, oh, ow))
    s = sampling_ratio
    b = rois[:, 0].long()
    x1 = rois[:, 1] * spatial_scale - 0.5
    y1 = rois[:, 2] * spatial_scale - 0.5
    x2 = rois[:, 3] * spatial_scale - 0.5
    y2 = rois[:, 4] * spatial_scale - 0.5
    xl, xh, fx, vx = _axis_weights(x1, (x2 - x1) / ow, ow, s, W)
    yl, yh, fy, vy = _axis_weights(y1, (y2 - y1) / oh, oh, s, H)
    flat = features.permute(0, 2, 3, 1).reshape(N * H * W, C)
    base = (b * H * W)[:, None, None]

    def gather(yi, xi):  # (R, Sy), (R, Sx) -> (R, Sy, Sx, C)
        idx = base + yi[:, :, None] * W + xi[:, None, :]
        return flat.index_select(0, idx.reshape(-1)).reshape(R, yi.shape[1], xi.shape[1], C)

    wy1, wx1 = fy[:, :, None, None], fx[:, None, :, None]
    val = (
        gather(yl, xl) * (1 - wy1) * (1 - wx1)
        + gather(yl, xh) * (1 - wy1) * wx1
        + gather(yh, xl) * wy1 * (1 - wx1)
        + gather(yh, xh) * wy1 * wx1
    )
    val = val * (vy[:, :, None] & vx[:, None, :])[..., None].to(val.dtype)
    val = val.reshape(R, oh, s, ow, s, C).mean((2, 4))
    return val.permute(0, 3, 1, 2).contiguous()
