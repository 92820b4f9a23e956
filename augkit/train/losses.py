"""The training objective: focal loss + box regression (2D), depth map, lifting (3D), shape.

During the first ``lift_warmup_iters`` iterations the lifting components get separate terms
(quaternion L1, centroid L1 in RoI units, log-depth L1, extents L1 in metres), then the lifting
loss (eq. 2, metres) replaces them (section 3.2: "we train with separate terms until we reach a
stable 3D box instantiation and switch then to our lifting loss").
"""

from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional as F

from augkit.train.detection import encode, focal_loss, make_anchors, match_anchors
from augkit.train.lifting import lift_allocentric, lifting_loss, quat_distance, shape_loss

STRIDES = (8, 16, 32)


def anchors_for(model, out) -> torch.Tensor:
    c = model.cfg
    return make_anchors(
        out["feat_shapes"], STRIDES, c.anchor_sizes, c.anchor_scales, c.anchor_ratios, device=out["logits"].device
    )


def lift_rois(cfg, res: dict, rois: torch.Tensor, P: torch.Tensor) -> dict:
    """The lifted boxes of RoIs from the lifting heads' outputs (eq. 1).

    ``uv = RoI centre + centroid x RoI size``, ``log_z = roi_log_depth + depth``,
    ``whl = cfg.class_mean_whl x exp(extents)``.

    Parameters
    ----------
    res : :meth:`augkit.train.model.ROI10D.lift`'s output for ``rois``.
    rois : (R, 5) ``batch, x1, y1, x2, y2`` input pixels. P : (R, 3, 4) each RoI's ``P2``.

    Returns
    -------
    dict with ``centre``, ``size``, ``uv`` (R, 2) px, ``log_z`` (R,) log metres, ``whl`` (R, 3) m,
    ``corners`` (R, 8, 3) m (camera frame).
    """
    size = rois[:, 3:5] - rois[:, 1:3]
    centre = (rois[:, 1:3] + rois[:, 3:5]) / 2
    uv = centre + res["centroid"] * size
    log_z = res["roi_log_depth"] + res["depth"][:, 0]
    whl = torch.tensor(cfg.class_mean_whl, device=rois.device) * res["extents"].exp()
    corners = lift_allocentric(res["quat"], uv, log_z.exp(), whl, P)
    return {"centre": centre, "size": size, "uv": uv, "log_z": log_z, "whl": whl, "corners": corners}


def sample_rois(samples, cfg, rng: np.random.Generator):
    """Training RoIs around the GT cars: every GT once as is, the rest jittered copies.

    Returns rois (R, 5) float32 ``batch, x1, y1, x2, y2`` and, per RoI, (image, GT index).
    """
    rois, owner = [], []
    for b, s in enumerate(samples):
        n = len(s.boxes2d)
        if n == 0:
            continue
        idx = np.concatenate([np.arange(n), rng.integers(0, n, max(0, cfg.rois_per_image - n))])
        box = s.boxes2d[idx].copy()
        wh = np.repeat(box[:, 2:] - box[:, :2], 2, 0).reshape(-1, 4)
        jit = rng.uniform(-cfg.roi_jitter, cfg.roi_jitter, box.shape) * wh
        jit[:n] = 0
        box = box + jit
        box[:, 2:] = np.maximum(box[:, 2:], box[:, :2] + 2)
        rois.append(np.concatenate([np.full((len(idx), 1), b), box], 1))
        owner += [(b, int(i)) for i in idx]
    if not rois:
        return torch.zeros(0, 5), owner
    return torch.from_numpy(np.concatenate(rois).astype(np.float32)), owner


def compute_losses(model, samples, batch, it: int, rng: np.random.Generator) -> tuple[torch.Tensor, dict]:
    """Total loss and its terms (floats) for one batch at iteration ``it``."""
    cfg = model.cfg
    w = cfg.loss_weights
    images, P2, depth = batch
    out = model(images, P2)
    anchors = anchors_for(model, out)
    dev = images.device
    terms = {}
    cls_l, box_l, npos = 0.0, 0.0, 0
    for i, s in enumerate(samples):
        gt = torch.as_tensor(s.boxes2d, dtype=torch.float32, device=dev)
        ign = torch.as_tensor(s.ignore2d, dtype=torch.float32, device=dev)
        lab = match_anchors(anchors, gt, ign)
        valid = lab != -2
        tgt = torch.zeros_like(out["logits"][i])
        pos = lab >= 0
        tgt[pos, 0] = 1.0
        cls_l = cls_l + focal_loss(out["logits"][i][valid], tgt[valid]).sum()
        if pos.any():
            d = encode(anchors[pos], gt[lab[pos]])
            box_l = box_l + F.smooth_l1_loss(out["deltas"][i][pos], d, beta=1 / 9, reduction="sum")
        npos += int(pos.sum())
    norm = max(1, npos)
    terms["cls"] = cls_l / norm
    terms["box"] = box_l / norm if torch.is_tensor(box_l) else torch.zeros((), device=dev)
    # Depth stream: L1 in log-depth on the pixels with supervision, sampled at the stride-4 cell centres.
    tgt_d = depth[:, :, 2::4, 2::4][..., : out["log_depth"].shape[-2], : out["log_depth"].shape[-1]]
    ok = tgt_d > 0.5
    terms["depth_map"] = (
        (out["log_depth"][ok] - tgt_d[ok].log()).abs().mean() if ok.any() else torch.zeros((), device=dev)
    )
    rois, owner = sample_rois(samples, cfg, rng)
    if len(owner):
        rois = rois.to(dev)
        res = model.lift(out, rois)
        cat = lambda k: torch.as_tensor(np.stack([samples[b].targets[k][j] for b, j in owner]), device=dev)
        q_gt, uv_gt, z_gt, whl_gt, corners_gt = cat("q_allo"), cat("uv"), cat("depth"), cat("dims_whl"), cat("corners")
        lifted = lift_rois(cfg, res, rois, P2[rois[:, 0].long()])
        centre, size, log_z, whl = lifted["centre"], lifted["size"], lifted["log_z"], lifted["whl"]
        err = lifting_loss(lifted["corners"], corners_gt)
        terms["lift_m"] = err.mean().detach()  # always logged: metres
        if it < cfg.lift_warmup_iters:
            terms["quat"] = quat_distance(res["quat"], q_gt).mean()
            terms["centroid"] = (res["centroid"] - (uv_gt - centre) / size).abs().sum(-1).mean()
            terms["depth"] = (log_z - z_gt.log()).abs().mean()
            terms["extents"] = (whl - whl_gt).abs().sum(-1).mean()
        else:
            terms["lift"] = err.mean()
        has = cat("has_shape").bool()
        if has.any():
            terms["shape"] = shape_loss(res["shape"][has], cat("shape")[has]).mean()
        target_conf = torch.exp(-err.detach())  # 1 at a perfect box, 0.37 at 1 m mean corner error
        terms["conf3d"] = F.binary_cross_entropy_with_logits(res["conf3d"][:, 0], target_conf)
    total = sum(w.get(k, 1.0) * v for k, v in terms.items() if k != "lift_m")
    return total, {k: float(v.detach()) for k, v in terms.items()}
