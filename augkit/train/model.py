"""The compact ROI-10D network (section 3.1): ResNet-FPN + RetinaNet head, a depth stream, a
2D coordinate map, per-modality fusion, RoIAlign and the lifting heads.

Frames and units: images are (B, 3, H, W) float in [0, 1] (RGB, normalised inside); pixel
centres at integer coordinates; a feature map of stride ``s`` has cell ``(i, j)`` centred
on pixel ``(s j + (s - 1) / 2, s i + (s - 1) / 2)``. Depth is metres (third row of ``P2 X``).

The lifting heads regress, per RoI: the allocentric quaternion (4, normalised in the
lifting), the RoI-relative 2D centroid (2: offset from the RoI centre in RoI widths /
heights), the depth as a log-ratio to the depth stream's estimate pooled over the RoI, the
extents as the deviation from the class mean (a log-ratio, ``whl = mean * exp(e)``, so that
they stay positive: with signed extents the lifting has degenerate optima, a negative length
with the car turned by 180 degrees builds the same 8 points), a 6-D shape latent, and a 3D
confidence logit.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from augkit.train.config import TrainConfig
from augkit.train.roi_align import roi_align

_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def _gn(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, c), c)


def conv_gn(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), _gn(cout), nn.ReLU(inplace=True))


class BasicBlock(nn.Module):
    """ResNet basic block (two 3x3 convs), GroupNorm instead of BatchNorm (batches of 2 on a CPU)."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.c1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.n1 = _gn(cout)
        self.c2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.n2 = _gn(cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _gn(cout))

    def forward(self, x):
        y = F.relu(self.n1(self.c1(x)), inplace=True)
        y = self.n2(self.c2(y))
        return F.relu(y + (x if self.down is None else self.down(x)), inplace=True)


class ResNetFPN(nn.Module):
    """ResNet (4 stages, strides 4-32) with an FPN giving P3, P4, P5 (strides 8, 16, 32)."""

    def __init__(self, widths, blocks, fpn_channels: int):
        super().__init__()
        self.stem = nn.Sequential(conv_gn(3, widths[0], 2, 7), nn.MaxPool2d(3, 2, 1))
        stages, cin = [], widths[0]
        for i, (w, n) in enumerate(zip(widths, blocks)):
            layers = [BasicBlock(cin, w, 1 if i == 0 else 2)] + [BasicBlock(w, w, 1) for _ in range(n - 1)]
            stages.append(nn.Sequential(*layers))
            cin = w
        self.stages = nn.ModuleList(stages)
        self.lateral = nn.ModuleList([nn.Conv2d(w, fpn_channels, 1) for w in widths[1:]])
        self.output = nn.ModuleList([nn.Conv2d(fpn_channels, fpn_channels, 3, 1, 1) for _ in widths[1:]])

    def forward(self, x):
        feats = []
        x = self.stem(x)
        for s in self.stages:
            x = s(x)
            feats.append(x)
        lat = [l(f) for l, f in zip(self.lateral, feats[1:])]
        outs = [lat[-1]]
        for l in reversed(lat[:-1]):
            outs.insert(0, l + F.interpolate(outs[0], size=l.shape[-2:], mode="nearest"))
        return [o(p) for o, p in zip(self.output, outs)]  # P3, P4, P5


class RetinaHead(nn.Module):
    """Shared classification and box subnets over the FPN levels (RetinaNet)."""

    def __init__(self, channels: int, n_anchors: int, n_classes: int, n_convs: int):
        super().__init__()

        def subnet(out):
            layers = []
            for _ in range(n_convs):
                layers += [nn.Conv2d(channels, channels, 3, 1, 1), _gn(channels), nn.ReLU(inplace=True)]
            return nn.Sequential(*layers, nn.Conv2d(channels, out, 3, 1, 1))

        self.cls = subnet(n_anchors * n_classes)
        self.box = subnet(n_anchors * 4)
        nn.init.normal_(self.cls[-1].weight, std=0.01)
        nn.init.constant_(self.cls[-1].bias, -math.log((1 - 0.01) / 0.01))
        nn.init.normal_(self.box[-1].weight, std=0.01)
        nn.init.zeros_(self.box[-1].bias)
        self.n_classes = n_classes

    def forward(self, feats):
        """-> logits (B, sum_l H_l W_l A, n_classes), deltas (B, sum_l H_l W_l A, 4), level order as anchors."""
        cls, box = [], []
        for f in feats:
            B = f.shape[0]
            cls.append(self.cls(f).permute(0, 2, 3, 1).reshape(B, -1, self.n_classes))
            box.append(self.box(f).permute(0, 2, 3, 1).reshape(B, -1, 4))
        return torch.cat(cls, 1), torch.cat(box, 1)


class DepthStream(nn.Module):
    """Small encoder-decoder predicting per-pixel depth at stride 4 (the role of SuperDepth).

    A separate stream on the image (not a head on the detection backbone), as in the paper;
    to stay cheap on a CPU it starts from the image at half resolution (encoder strides 4, 8,
    16 of the input; decoder back to 4). Output: log-depth (B, 1, H/4, W/4), depth =
    exp(log-depth) metres.
    """

    def __init__(self, widths):
        super().__init__()
        w0, w1, w2 = widths
        self.e0 = nn.Sequential(nn.AvgPool2d(2), conv_gn(3, w0, 2), conv_gn(w0, w0))
        self.e1 = nn.Sequential(conv_gn(w0, w1, 2), conv_gn(w1, w1))
        self.e2 = nn.Sequential(conv_gn(w1, w2, 2), conv_gn(w2, w2), conv_gn(w2, w2))
        self.d1 = nn.Sequential(conv_gn(w2 + w1 + w0, w1), nn.Conv2d(w1, 1, 3, 1, 1))
        nn.init.zeros_(self.d1[-1].weight)
        nn.init.constant_(self.d1[-1].bias, math.log(15.0))

    def forward(self, x):
        f0 = self.e0(x)  # stride 4
        f1 = self.e1(f0)  # 8
        f2 = self.e2(f1)  # 16
        up = lambda f: F.interpolate(f, size=f0.shape[-2:], mode="bilinear", align_corners=False)
        return self.d1(torch.cat([up(f2), up(f1), f0], 1))


def coordinate_map(P2: torch.Tensor, shape: tuple[int, int], stride: int) -> torch.Tensor:
    """(B, 2, h, w) normalised image coordinates ``((u - cx) / fx, (v - cy) / fy)`` of the cell centres.

    Through the intrinsics rather than raw pixel indices, so the map stays meaningful under
    scale jitter and flips (both change ``K``).
    """
    h, w = shape
    u = torch.arange(w, dtype=P2.dtype, device=P2.device) * stride + (stride - 1) / 2
    v = torch.arange(h, dtype=P2.dtype, device=P2.device) * stride + (stride - 1) / 2
    fx, fy, cx, cy = P2[:, 0, 0], P2[:, 1, 1], P2[:, 0, 2], P2[:, 1, 2]
    xu = (u[None, :] - cx[:, None]) / fx[:, None]
    yv = (v[None, :] - cy[:, None]) / fy[:, None]
    return torch.stack([xu[:, None, :].expand(-1, h, -1), yv[:, :, None].expand(-1, -1, w)], 1)


class Fusion(nn.Module):
    """Per-modality fusion (two 3x3 convs with GroupNorm each), then concatenation."""

    def __init__(self, in_channels, out_channels: int):
        super().__init__()
        self.branches = nn.ModuleList(
            [nn.Sequential(conv_gn(c, out_channels), conv_gn(out_channels, out_channels)) for c in in_channels]
        )

    def forward(self, inputs):
        return torch.cat([b(x) for b, x in zip(self.branches, inputs)], 1)


class LiftHeads(nn.Module):
    """Separate branches after a shared FC trunk: quaternion, centroid, depth, extents, shape, 3D confidence."""

    SIZES = {"quat": 4, "centroid": 2, "depth": 1, "extents": 3, "conf3d": 1}

    def __init__(self, in_features: int, hidden: int, shape_dim: int):
        super().__init__()
        self.trunk = nn.Sequential(
            nn.Linear(in_features, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, hidden), nn.ReLU(inplace=True)
        )
        sizes = {**self.SIZES, "shape": shape_dim}
        self.heads = nn.ModuleDict(
            {
                k: nn.Sequential(nn.Linear(hidden, hidden // 2), nn.ReLU(inplace=True), nn.Linear(hidden // 2, n))
                for k, n in sizes.items()
            }
        )
        for k, h in self.heads.items():
            nn.init.normal_(h[-1].weight, std=0.01)
            nn.init.zeros_(h[-1].bias)
        with torch.no_grad():
            self.heads["quat"][-1].bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0]))

    def forward(self, x):
        t = self.trunk(x.flatten(1))
        return {k: h(t) for k, h in self.heads.items()}


class ROI10D(nn.Module):
    """The whole network. ``forward(images, P2)`` returns the dense outputs; :meth:`lift` runs
    RoIAlign + the lifting heads on given RoIs."""

    FUSION_STRIDE = 8

    def __init__(self, cfg: TrainConfig):
        super().__init__()
        self.cfg = cfg
        self.n_anchors = len(cfg.anchor_scales) * len(cfg.anchor_ratios)
        self.backbone = ResNetFPN(cfg.widths, cfg.blocks, cfg.fpn_channels)
        self.head = RetinaHead(cfg.fpn_channels, self.n_anchors, len(cfg.classes), cfg.head_convs)
        self.depth = DepthStream(cfg.depth_widths)
        self.fusion = Fusion((cfg.fpn_channels, 1, 2), cfg.fusion_channels)
        self.lift_heads = LiftHeads(3 * cfg.fusion_channels * cfg.roi_size**2, cfg.lift_hidden, cfg.shape_dim)
        self.register_buffer("mean", torch.tensor(_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: torch.Tensor, P2: torch.Tensor, log_depth_override: torch.Tensor | None = None) -> dict:
        """images (B, 3, H, W) in [0, 1], H and W multiples of 32; P2 (B, 3, 4) of the resized images.

        ``log_depth_override`` (B, 1, H/4, W/4), NaN where absent, replaces the depth stream's
        log-depth (the oracle-depth ablation of ``augkit predict --oracle-lidar-depth`` only).

        Returns ``logits`` (B, A_total, C), ``deltas`` (B, A_total, 4), ``log_depth`` (B, 1, H/4, W/4),
        ``fused`` (B, 3 F, H/8, W/8), ``feat_shapes`` [(h, w) per FPN level].
        """
        x = (images - self.mean) / self.std
        feats = self.backbone(x)
        logits, deltas = self.head(feats)
        log_depth = self.depth(x)
        if log_depth_override is not None:
            log_depth = torch.where(torch.isnan(log_depth_override), log_depth, log_depth_override)
        p3 = feats[0]
        d8 = F.avg_pool2d(log_depth, 2)
        if d8.shape[-2:] != p3.shape[-2:]:
            d8 = F.interpolate(d8, size=p3.shape[-2:], mode="bilinear", align_corners=False)
        coords = coordinate_map(P2.to(p3.dtype), p3.shape[-2:], self.FUSION_STRIDE)
        fused = self.fusion([p3, d8, coords])
        return {
            "logits": logits,
            "deltas": deltas,
            "log_depth": log_depth,
            "fused": fused,
            "feat_shapes": [tuple(f.shape[-2:]) for f in feats],
        }

    def lift(self, out: dict, rois: torch.Tensor) -> dict:
        """Lifting-head outputs for RoIs (R, 5) ``batch, x1, y1, x2, y2`` (resized-image pixels).

        Adds ``roi_log_depth`` (R,): the depth stream's log-depth averaged over the central
        half of the RoI, the base the depth head's log-ratio is added to.
        """
        c = self.cfg
        pooled = roi_align(out["fused"], rois, (c.roi_size, c.roi_size), 1 / self.FUSION_STRIDE, c.roi_sampling_ratio)
        res = self.lift_heads(pooled)
        cx, cy = (rois[:, 1] + rois[:, 3]) / 2, (rois[:, 2] + rois[:, 4]) / 2
        hw, hh = (rois[:, 3] - rois[:, 1]) / 4, (rois[:, 4] - rois[:, 2]) / 4
        centre = torch.stack([rois[:, 0], cx - hw, cy - hh, cx + hw, cy + hh], 1)
        res["roi_log_depth"] = roi_align(out["log_depth"], centre, (2, 2), 1 / 4, 2).mean((1, 2, 3))
        return res
